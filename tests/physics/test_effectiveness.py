"""physics.effectiveness and physics.vehicle.configuration_matrix: B, B+, null space, rank."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from interfaces.errors import ConfigError
from physics.effectiveness import Effectiveness, effectiveness, effectiveness_from_vehicle
from physics.vehicle import Thruster, VehicleParams, configuration_matrix

H = 1.0 / math.sqrt(2.0)  # 0.707 in the vehicle file, normalised on load


def test_configuration_matrix_columns_are_direction_and_moment(heavy: VehicleParams) -> None:
    B = configuration_matrix(heavy.thrusters)
    assert B.shape == (6, 8)
    # Thruster 1 at [0.156, 0.111, 0.085], e = [H, -H, 0]: r x e = [0.085 H, 0.085 H, -0.267 H].
    np.testing.assert_allclose(B[:, 0], [H, -H, 0.0, 0.085 * H, 0.085 * H, -(0.156 + 0.111) * H],
                               rtol=0, atol=1e-12)  # fmt: skip
    # Thruster 5 at [0.120, 0.218, 0], e = [0, 0, -1]: r x e = [-0.218, 0.120, 0].
    np.testing.assert_allclose(B[:, 4], [0.0, 0.0, -1.0, -0.218, 0.120, 0.0], rtol=0, atol=1e-12)
    # Thruster 8 at [-0.120, -0.218, 0]: r x e = [0.218, -0.120, 0].
    np.testing.assert_allclose(B[:, 7], [0.0, 0.0, -1.0, 0.218, -0.120, 0.0], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(B, heavy.B_config)


def test_configuration_matrix_of_no_thrusters_is_6_by_0() -> None:
    assert configuration_matrix(()).shape == (6, 0)


def test_heavy_has_rank_6_and_exact_pseudo_inverse(heavy: VehicleParams) -> None:
    eff = effectiveness_from_vehicle(heavy)
    assert eff.rank == 6
    assert eff.n_thrusters == 8
    assert np.linalg.matrix_rank(eff.B) == 6
    np.testing.assert_allclose(eff.B @ eff.B_pinv, np.eye(6), rtol=0, atol=1e-12)
    np.testing.assert_allclose(eff.B_pinv, np.linalg.pinv(heavy.B_config), rtol=0, atol=1e-12)


def test_null_space_is_the_mixers_two_missing_directions(heavy: VehicleParams) -> None:
    eff = effectiveness(heavy.thrusters)
    N = eff.null_space
    assert N.shape == (8, 2)
    np.testing.assert_allclose(eff.B @ N, np.zeros((6, 2)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(N.T @ N, np.eye(2), rtol=0, atol=1e-12)
    # Equal forces on the four horizontal thrusters, and +-+- ... on the vertical ones, cancel:
    # exactly the two output patterns ArduSub's VECTORED_6DOF mixer cannot produce.
    h = np.array([1, 1, 1, 1, 0, 0, 0, 0]) / 2.0
    v = np.array([0, 0, 0, 0, 1, -1, -1, 1]) / 2.0
    P = N @ N.T  # projector onto the null space
    np.testing.assert_allclose(P @ h, h, rtol=0, atol=1e-12)
    np.testing.assert_allclose(P @ v, v, rtol=0, atol=1e-12)


def test_arrays_are_read_only(heavy: VehicleParams) -> None:
    eff = effectiveness(heavy.thrusters)
    for a in (eff.B, eff.B_pinv, eff.null_space):
        with pytest.raises(ValueError, match="read-only"):
            a[0, 0] = 1.0


def test_from_matrix_does_not_keep_a_reference_to_its_input(heavy: VehicleParams) -> None:
    B = np.array(heavy.B_config)
    eff = Effectiveness.from_matrix(B)
    B[0, 0] = 99.0
    assert eff.B[0, 0] == pytest.approx(H)


def test_rank_deficient_layout_is_rejected() -> None:
    fwd = [Thruster(position=np.array([0.0, y, 0.0]), direction=np.array([1.0, 0.0, 0.0]),
                    f_min=-40.0, f_max=50.0) for y in (-0.2, -0.1, 0.1, 0.2, 0.3, 0.4)]  # fmt: skip
    with pytest.raises(ConfigError, match="expected rank 6"):
        effectiveness(fwd)
    eff = effectiveness(fwd, require_full_rank=False)
    assert eff.rank == 2  # X, and N from the lever arms
    assert eff.null_space.shape == (6, 4)


@pytest.mark.parametrize(
    ("B", "match"),
    [(np.zeros((5, 8)), r"B: expected shape \(6, n\)"), (np.zeros((6, 0)), r"B: expected shape"),
     (np.full((6, 8), np.nan), "B: expected finite")],
)  # fmt: skip
def test_from_matrix_rejects_bad_shapes(B: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Effectiveness.from_matrix(B)


def test_no_thrusters_is_rejected(heavy: VehicleParams) -> None:
    with pytest.raises(ValueError, match="thrusters: expected at least one"):
        effectiveness(())
    bare = dataclasses.replace(heavy, thrusters=())
    with pytest.raises(ConfigError, match=r"\[thrusters\]: expected a thruster layout"):
        effectiveness_from_vehicle(bare)
