"""Vehicles shared by the plant tests."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from physics.vehicle import VehicleParams, load_vehicle


@pytest.fixture(scope="session")
def heavy() -> VehicleParams:
    """BlueROV2 Heavy, von Benzon et al. 2022 (the default vehicle)."""
    return load_vehicle("bluerov2_heavy")


@pytest.fixture(scope="session")
def wu() -> VehicleParams:
    """BlueROV2 Heavy, Wu 2018 parameter set (r_g 2 cm below the CO, positively buoyant)."""
    return load_vehicle("bluerov2_heavy_wu2018")


@pytest.fixture(scope="session")
def neutral(heavy: VehicleParams) -> VehicleParams:
    """The default vehicle made neutrally buoyant (B = W): no vertical drift."""
    return dataclasses.replace(heavy, B=heavy.W, thrusters=())


@pytest.fixture(scope="session")
def conservative(heavy: VehicleParams) -> VehicleParams:
    """No damping, g(q) = 0 (W = B, r_g = r_b), an off-centre CG so M_rb is fully coupled."""
    r = np.array([0.01, -0.02, 0.03])
    return dataclasses.replace(
        heavy, D_lin=np.zeros(6), D_quad=np.zeros(6), B=heavy.W, r_g=r, r_b=r.copy(), thrusters=()
    )
