"""Vehicle, curve, allocators and mixer shared by the bridge tests."""

from __future__ import annotations

import pytest

from bridge.ardusub import Mixer
from physics.allocation import Allocator
from physics.t200 import T200Curve, t200_curve
from physics.vehicle import VehicleParams, load_vehicle


@pytest.fixture(scope="session")
def heavy() -> VehicleParams:
    """BlueROV2 Heavy (8 x T200 at 16 V), the default vehicle."""
    return load_vehicle("bluerov2_heavy")


@pytest.fixture(scope="session")
def curve() -> T200Curve:
    """The T200 at 16 V (the vehicle file's voltage)."""
    return t200_curve(16.0)


@pytest.fixture(scope="session")
def alloc(heavy: VehicleParams) -> Allocator:
    """Allocator with the vehicle file's limits: f_i in [-39.90, +51.44] N along e_i."""
    return Allocator.from_vehicle(heavy)


@pytest.fixture(scope="session")
def mixer(heavy: VehicleParams) -> Mixer:
    """VECTORED_6DOF with the sense derived from the Heavy's geometry."""
    return Mixer.vectored_6dof(heavy.B_config)


@pytest.fixture(scope="session")
def ardusub_alloc(heavy: VehicleParams, mixer: Mixer, curve: T200Curve) -> Allocator:
    """Allocator with the limits reached through ArduSub: f_i in [-51.44, +39.90] N along e_i."""
    f_min, f_max = mixer.force_limits(curve)
    return Allocator.from_vehicle(heavy, f_min=f_min, f_max=f_max)
