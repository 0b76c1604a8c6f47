"""Thruster geometry -> actuator effectiveness: the configuration matrix B and its pseudo-inverse.

tau = B f maps thruster forces f (n,), N along each thruster's direction e_i, to the body-frame
wrench tau (6,) = [X, Y, Z, K, M, N] (N, N m) about the CO. The one formula for B lives in
``physics.vehicle.configuration_matrix`` (floor 1, read by every process); this module adds what
allocation needs on top of it, computed once per geometry: B+, the null space of B and the rank.
Build a new ``Effectiveness`` when the geometry changes; nothing here is recomputed per call.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from interfaces.errors import ConfigError
from physics.vehicle import Thruster, VehicleParams, configuration_matrix

__all__ = ["RANK_TOL", "Effectiveness", "effectiveness", "effectiveness_from_vehicle"]

RANK_TOL = 1e-6
"""Singular values of B below this (relative to the largest) count as zero."""


@dataclass(frozen=True, slots=True)
class Effectiveness:
    """The configuration matrix of one thruster layout and what is derived from it (read-only).

    Attributes:
        B: configuration matrix (6, n); column i is [e_i; r_i x e_i], body frame at the CO.
        B_pinv: Moore-Penrose pseudo-inverse B+ (n, 6): f = B+ tau is the minimum-norm solution
            of B f = tau (exact for every tau when rank 6).
        null_space: orthonormal basis (n, n - rank) of {f : B f = 0}: force combinations that
            produce no wrench (2 columns for the BlueROV2 Heavy).
        rank: rank of B (6 for a fully actuated vehicle).
    """

    B: npt.NDArray[np.float64]
    B_pinv: npt.NDArray[np.float64]
    null_space: npt.NDArray[np.float64]
    rank: int

    @property
    def n_thrusters(self) -> int:
        """Number of thrusters n."""
        return int(self.B.shape[1])

    @classmethod
    def from_matrix(cls, B: npt.ArrayLike, *, require_full_rank: bool = True) -> Effectiveness:
        """Derive B+, the null space and the rank from a configuration matrix B (6, n).

        Raises:
            ValueError: ``B`` is not a finite (6, n) matrix with n >= 1.
            ConfigError: ``require_full_rank`` and rank(B) < 6 (some wrench cannot be produced).
        """
        arr = np.array(B, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[0] != 6 or arr.shape[1] < 1:
            msg = f"B: expected shape (6, n) with n >= 1, got {arr.shape}"
            raise ValueError(msg)
        if not np.isfinite(arr).all():
            msg = "B: expected finite numbers"
            raise ValueError(msg)
        U, s, Vt = np.linalg.svd(arr)
        rank = int((s > RANK_TOL * s[0]).sum()) if s.size and s[0] > 0 else 0
        if require_full_rank and rank < 6:
            msg = (f"configuration matrix: expected rank 6 (every wrench producible), got rank "
                   f"{rank} (singular values {np.round(s, 6).tolist()})")  # fmt: skip
            raise ConfigError(msg)
        s_inv = np.zeros_like(s)
        s_inv[:rank] = 1.0 / s[:rank]
        B_pinv = (Vt[: s.size].T * s_inv) @ U.T  # B+ = V S^-1 U^T on the non-zero singular values
        null_space = Vt[rank:].T.copy()
        for a in (arr, B_pinv, null_space):
            a.setflags(write=False)
        return cls(B=arr, B_pinv=B_pinv, null_space=null_space, rank=rank)


def effectiveness(
    thrusters: Sequence[Thruster], *, require_full_rank: bool = True
) -> Effectiveness:
    """Effectiveness of a thruster layout (positions and directions, body frame at the CO).

    Raises:
        ValueError: no thrusters.
        ConfigError: ``require_full_rank`` and the layout cannot produce every wrench.
    """
    if not thrusters:
        msg = "thrusters: expected at least one thruster, got none"
        raise ValueError(msg)
    return Effectiveness.from_matrix(configuration_matrix(thrusters),
                                     require_full_rank=require_full_rank)  # fmt: skip


def effectiveness_from_vehicle(vehicle: VehicleParams) -> Effectiveness:
    """Effectiveness of a loaded vehicle, reusing its ``B_config`` (already rank-checked on load).

    Raises:
        ConfigError: the vehicle file has no thrusters.
    """
    if vehicle.B_config.shape[1] == 0:
        where = vehicle.path or vehicle.name
        msg = f"{where}: [thrusters]: expected a thruster layout for allocation, got none"
        raise ConfigError(msg)
    return Effectiveness.from_matrix(vehicle.B_config)
