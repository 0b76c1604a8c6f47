"""The plant model as plain numpy matrices: the readable statement the compiled kernel transcribes.

``plant_service.kernel.derivative`` (which ``plant_service.model.derivative`` and the integrators
run) writes the same equations as scalar float code; the tests hold the two equal to rounding.
The pieces (C_rb, C_a by Fossen 2021 Thm 3.2, D, g(q) by Eq. 4.6, q_dot) are the matrix
functions of ``plant_service.model``. Nothing here is on a hot path.
"""

from __future__ import annotations

import numpy as np

from interfaces.arrays import Vec
from physics.quaternion import rotation_matrix
from physics.vehicle import VehicleParams
from plant_service.model import (
    NU,
    Q,
    added_mass_coriolis,
    damping,
    quaternion_rate,
    restoring_forces,
    rigid_body_coriolis,
)

__all__ = ["reference_derivative"]


def reference_derivative(x: Vec, tau: Vec, p: VehicleParams, v_c_n: Vec) -> Vec:
    """x_dot (13,) of the model in ``plant_service.model``'s docstring, as matrices:
    M nu_dot = tau - C_rb(nu) nu - C_a(nu_r) nu_r - D(nu_r) nu_r - g(q) + M_a nu_c_dot solved
    with np.linalg.solve, p_n_dot = R(q) v, q_dot = 1/2 q (x) [0, omega].

    x = [p_n (NED m), q (unit, body to NED), nu (body m/s, rad/s)], tau (6,) body N and N m,
    v_c_n (3,) the NED current, m/s. A new array; nothing is checked or mutated.
    """
    q, nu = x[Q], x[NU]
    R = rotation_matrix(q)
    v_c_b = R.T @ v_c_n
    nu_r = nu - np.concatenate([v_c_b, np.zeros(3)])
    nu_c_dot = np.concatenate([-np.cross(nu[3:], v_c_b), np.zeros(3)])
    rhs = (
        tau
        - rigid_body_coriolis(nu, p) @ nu
        - added_mass_coriolis(nu_r, p) @ nu_r
        - damping(nu_r, p)
        - restoring_forces(q, p)
        + p.M_a @ nu_c_dot
    )
    out: Vec = np.concatenate([R @ nu[:3], quaternion_rate(q, nu[3:]), np.linalg.solve(p.M, rhs)])
    return out
