"""The vehicle and allocator shared by the physics tests."""

from __future__ import annotations

import pytest

from physics.allocation import Allocator
from physics.vehicle import VehicleParams, load_vehicle


@pytest.fixture(scope="session")
def heavy() -> VehicleParams:
    """BlueROV2 Heavy (8 x T200 at 16 V), the default vehicle."""
    return load_vehicle("bluerov2_heavy")


@pytest.fixture(scope="session")
def alloc(heavy: VehicleParams) -> Allocator:
    """Allocator with the vehicle file's limits: f_i in [-39.90, +51.44] N along e_i."""
    return Allocator.from_vehicle(heavy)
