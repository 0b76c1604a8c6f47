"""Rigid-body kinetics shared by the controller and the plant (Fossen 2021, Ch. 3).

nu = [u, v, w, p, q, r] is the body-frame velocity (m/s, rad/s).
"""

from __future__ import annotations

import numpy as np

from interfaces.arrays import Mat6, Vec6
from physics.quaternion import skew

__all__ = ["coriolis_matrix", "coriolis_times_nu"]


def coriolis_matrix(M: Mat6, nu: Vec6) -> Mat6:
    """C(nu) from a 6x6 inertia matrix M, velocity-independent of the frame origin.

    Fossen 2021, Thm 3.2 (Eq. 3.46): with M = [[M11, M12], [M21, M22]] (symmetrised),
    C(nu) = [[0, -S(M11 nu1 + M12 nu2)], [-S(M11 nu1 + M12 nu2), -S(M21 nu1 + M22 nu2)]].
    C(nu) is skew-symmetric for every nu, so nu^T C(nu) nu = 0.
    """
    Ms = 0.5 * (M + M.T)
    a = Ms[:3, :3] @ nu[:3] + Ms[:3, 3:] @ nu[3:]
    b = Ms[3:, :3] @ nu[:3] + Ms[3:, 3:] @ nu[3:]
    Sa = skew(a)
    C = np.zeros((6, 6))
    C[:3, 3:] = -Sa
    C[3:, :3] = -Sa
    C[3:, 3:] = -skew(b)
    return C


def coriolis_times_nu(M: Mat6, nu: Vec6) -> Vec6:
    """C(nu) nu of Thm 3.2 without forming C: [nu2 x a; nu1 x a + nu2 x b] (M symmetric).

    a = M11 nu1 + M12 nu2, b = M21 nu1 + M22 nu2; -S(a) nu2 = nu2 x a and so on.
    """
    Mnu = M @ nu
    a, b = Mnu[:3], Mnu[3:]
    nu1, nu2 = nu[:3], nu[3:]
    out = np.empty(6)
    out[:3] = np.cross(nu2, a)
    out[3:] = np.cross(nu1, a) + np.cross(nu2, b)
    return out
