"""physics.link: delays exact in steps, noise and bias statistics, sensor rates, dropouts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from interfaces.errors import ConfigError
from physics.link import (
    LinkSpec,
    PathSpec,
    QuantitySpec,
    SensorSpec,
    StateChannel,
    WrenchChannel,
    channels,
    link_from_dict,
    sensors_from_dict,
)
from physics.quaternion import quat_angle, quat_from_euler
from physics.scenario import Scenario, load_scenario

RATE = 100.0


def _state(k: int) -> np.ndarray:
    """A distinct, valid true state for step k."""
    x = np.zeros(13)
    x[0:3] = [0.01 * k, -0.02 * k, 0.5]
    x[3:7] = quat_from_euler(0.0, 0.001 * k, 0.0)
    x[7:13] = [0.1, 0.0, 0.0, 0.0, 0.1, 0.0]
    return x


def _rng(seed: int = 1) -> np.random.Generator:
    return np.random.default_rng(seed)


def test_the_default_channels_return_their_input_itself_and_draw_nothing() -> None:
    s, w = channels(LinkSpec(), SensorSpec(), RATE, 7)
    assert s.ideal and w.ideal
    x, tau = _state(3), np.arange(6.0)
    assert s.measure(0, x) is x
    assert w.deliver(0, tau) is tau


def test_a_state_delay_is_exactly_its_periods_and_the_first_state_fills_the_start() -> None:
    ch = StateChannel(SensorSpec(), PathSpec(delay=0.05), RATE, _rng())
    out = [ch.measure(k, _state(k)) for k in range(20)]
    for k, y in enumerate(out):
        assert y is not None
        assert np.array_equal(y, _state(max(0, k - 5)))


def test_a_wrench_delay_is_exactly_its_periods_zero_before_the_first() -> None:
    ch = WrenchChannel(PathSpec(delay=0.03), RATE, _rng())
    got = [ch.deliver(k, np.full(6, float(k + 1))).copy() for k in range(10)]
    assert all(np.array_equal(got[k], np.full(6, 1.0)) for k in range(4))  # k - 3 < 0: the first
    assert all(np.array_equal(got[k], np.full(6, float(k - 2))) for k in range(3, 10))


def test_jitter_keeps_order_and_stays_within_delay_plus_jitter() -> None:
    ch = StateChannel(SensorSpec(), PathSpec(delay=0.02, jitter=0.05), RATE, _rng())
    ages, last = [], -1
    for k in range(2000):
        y = ch.measure(k, np.concatenate([[float(k)], _state(k)[1:]]))
        assert y is not None
        j = int(y[0])
        assert j >= last  # never an older sample after a newer one
        last = j
        if k > 10:
            ages.append(k - j)
    assert min(ages) >= 2 and max(ages) <= 7
    assert len(set(ages)) >= 4  # it does vary


def test_position_held_at_its_rate_attitude_and_rates_every_period() -> None:
    sensors = SensorSpec(position=QuantitySpec(rate_hz=5.0), attitude=QuantitySpec(noise=0.1))
    ch = StateChannel(sensors, PathSpec(), RATE, _rng())
    for k in range(60):
        y = ch.measure(k, _state(k))
        assert y is not None
        assert np.array_equal(y[0:3], _state(20 * (k // 20))[0:3])  # 5 Hz: a new fix every 20
        assert np.array_equal(y[7:13], _state(k)[7:13])  # not configured: exact
        assert not np.array_equal(y[3:7], _state(k)[3:7])  # noisy, every period
        assert math.isclose(float(np.linalg.norm(y[3:7])), 1.0, rel_tol=1e-12)


def test_white_noise_has_the_configured_sigma_and_no_mean() -> None:
    sensors = SensorSpec(position=QuantitySpec(noise=0.03), rate=QuantitySpec(noise=0.5),
                         attitude=QuantitySpec(noise=0.3))  # fmt: skip
    ch = StateChannel(sensors, PathSpec(), RATE, _rng(3))
    x = _state(0)
    n = 5_000
    e_p, e_w, e_q = np.empty((n, 3)), np.empty((n, 3)), np.empty(n)
    for k in range(n):
        y = ch.measure(k, x)
        assert y is not None
        e_p[k], e_w[k] = y[0:3] - x[0:3], np.degrees(y[10:13] - x[10:13])
        e_q[k] = math.degrees(quat_angle(y[3:7], x[3:7]))
    # 4 sigma bounds of the sample mean and the sample std of n draws
    for e, sigma in ((e_p, 0.03), (e_w, 0.5)):
        assert np.all(np.abs(e.mean(axis=0)) < 4 * sigma / math.sqrt(n))
        assert np.all(np.abs(e.std(axis=0) / sigma - 1.0) < 4 / math.sqrt(2 * n))
    # the angle of a 3-axis isotropic error: RMS = sqrt(3) sigma
    assert abs(math.sqrt(float(np.mean(e_q**2))) / (math.sqrt(3) * 0.3) - 1.0) < 0.04


def test_a_random_walk_bias_grows_as_the_square_root_of_time() -> None:
    walk, runs, steps = 0.01, 200, 100  # m/sqrt(s), 1 s at 100 Hz
    finals = np.empty((runs, 3))
    for r in range(runs):
        ch = StateChannel(SensorSpec(velocity=QuantitySpec(bias_walk=walk)), PathSpec(), RATE,
                          _rng(100 + r))  # fmt: skip
        x = _state(0)
        for k in range(steps):
            y = ch.measure(k, x)
        assert y is not None
        finals[r] = y[7:10] - x[7:10]
    expected = walk * math.sqrt(steps / RATE)  # steps samples of walk sqrt(1/RATE) each
    assert abs(finals.std() / expected - 1.0) < 0.15  # 4 sigma of a std of 600 draws: 0.12
    assert abs(finals.mean()) < 4 * expected / math.sqrt(finals.size)


def test_dropouts_lose_about_their_share_and_the_rest_arrive_in_order() -> None:
    ch = StateChannel(SensorSpec(), PathSpec(dropout=0.1), RATE, _rng(5))
    got = [ch.measure(k, _state(k)) for k in range(10_000)]
    lost = sum(y is None for y in got)
    assert abs(lost / 10_000 - 0.1) < 4 * math.sqrt(0.1 * 0.9 / 10_000)
    for k, y in enumerate(got):
        assert y is None or np.array_equal(y, _state(k))


def test_a_lost_or_missing_wrench_leaves_the_last_one_held() -> None:
    ch = WrenchChannel(PathSpec(dropout=0.3), RATE, _rng(9))
    held = np.zeros(6)
    for k in range(500):
        cmd = None if k % 7 == 3 else np.full(6, float(k))
        out = ch.deliver(k, cmd)
        assert np.array_equal(out, held) or (cmd is not None and np.array_equal(out, cmd))
        held = out.copy()


def test_channels_are_deterministic_per_seed_and_do_not_mutate_their_input() -> None:
    link = LinkSpec(state=PathSpec(delay=0.01, jitter=0.02, dropout=0.1),
                    wrench=PathSpec(jitter=0.02, dropout=0.1))  # fmt: skip
    sensors = SensorSpec(position=QuantitySpec(rate_hz=10.0, noise=0.02, bias_walk=0.01))

    def run(seed: int) -> list[object]:
        s, w = channels(link, sensors, RATE, seed)
        out: list[object] = []
        for k in range(300):
            x, tau = _state(k), np.full(6, float(k))
            x0, tau0 = x.copy(), tau.copy()
            y = s.measure(k, x)
            out += [None if y is None else y.tolist(), w.deliver(k, tau).tolist()]
            assert np.array_equal(x, x0) and np.array_equal(tau, tau0)
        return out

    assert run(1) == run(1)
    assert run(1) != run(2)


@pytest.mark.parametrize(("table", "message"), [
    ({"state": {"delay": -0.1}}, "link.state.delay: expected a number in [0, 10]"),
    ({"state": {"dely": 0.1}}, "link.state.dely: unknown key"),
    ({"wrench": {"dropout": 1.0}}, "link.wrench.dropout: expected a number in [0, 1)"),
    ({"uplink": {}}, "link.uplink: unknown key"),
    ({"state": 3}, "link.state: expected a table"),
])  # fmt: skip
def test_bad_link_tables_are_refused_naming_the_file_and_field(
    table: dict[str, object], message: str
) -> None:
    with pytest.raises(ConfigError, match=r"^f\.toml: " + message.replace("[", r"\[")
                       .replace(")", r"\)").replace("(", r"\(")):  # fmt: skip
        link_from_dict(table, "f.toml")


@pytest.mark.parametrize(("table", "message"), [
    ({"position": {"rate_hz": 0}}, "sensors.position.rate_hz: expected a rate > 0 Hz"),
    ({"position": {"rate_hz": 200.0}}, "sensors.position.rate_hz: expected a number in"),
    ({"attitude": {"noize": 0.1}}, "sensors.attitude.noize: unknown key"),
    ({"heading": {}}, "sensors.heading: unknown key"),
    ({"rate": {"bias_walk": True}}, "sensors.rate.bias_walk: expected a finite number"),
])  # fmt: skip
def test_bad_sensor_tables_are_refused_naming_the_file_and_field(
    table: dict[str, object], message: str
) -> None:
    with pytest.raises(ConfigError, match=r"^f\.toml: " + message):
        sensors_from_dict(table, "f.toml", RATE)


def test_scenario_link_and_sensors_round_trip_and_default_files_are_unchanged(tmp_path) -> None:  # type: ignore[no-untyped-def]
    sc = load_scenario("pitch90")
    assert sc.link == LinkSpec() and sc.sensors == SensorSpec() and sc.seed == 0
    assert "link" not in sc.to_toml() and "sensors" not in sc.to_toml()
    import dataclasses

    sc2 = dataclasses.replace(
        sc,
        seed=42,
        link=LinkSpec(state=PathSpec(0.05, 0.01, 0.02)),
        sensors=SensorSpec(position=QuantitySpec(5.0, 0.03, 0.001)),
    )
    p = tmp_path / "s.toml"
    p.write_text(sc2.to_toml())
    back = Scenario.from_toml(p)
    assert (back.seed, back.link, back.sensors) == (42, sc2.link, sc2.sensors)
    p.write_text(sc.to_toml().replace("[criteria]", "seed = -1\n[criteria]", 1))
    with pytest.raises(ConfigError, match="seed"):
        Scenario.from_toml(p)
