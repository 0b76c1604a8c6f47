"""plant_service.reference: the matrix statement of the model, and the compiled x_dot held
equal to it."""

from __future__ import annotations

import numpy as np
import pytest

from physics.vehicle import load_vehicle
from plant_service.model import derivative
from plant_service.reference import reference_derivative


@pytest.mark.parametrize("name", ["bluerov2_heavy", "bluerov2_heavy_wu2018"])
def test_the_compiled_derivative_is_the_reference_to_rounding(name: str) -> None:
    p = load_vehicle(name)
    rng = np.random.default_rng(14)
    for _ in range(50):
        q = rng.normal(size=4)
        x = np.concatenate([rng.uniform(-50, 50, 3), q / np.linalg.norm(q), rng.uniform(-2, 2, 6)])
        tau, current = rng.uniform(-200, 200, 6), rng.uniform(-1, 1, 3)
        args = (x.copy(), tau.copy(), current.copy())
        want = reference_derivative(x, tau, p, current)
        for a, b in zip(args, (x, tau, current), strict=True):
            np.testing.assert_array_equal(a, b)  # not mutated
        np.testing.assert_allclose(derivative(x, tau, p, current), want, rtol=1e-10, atol=1e-9)
