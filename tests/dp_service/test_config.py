"""dp_service.config: ControllerConfig from keywords and from TOML, and its errors."""

from __future__ import annotations

import pickle
import shutil
from dataclasses import FrozenInstanceError
from pathlib import Path

import numpy as np
import pytest

from dp_service.config import DEFAULT_CONFIG_PATH, DEFAULT_ETA_E_MIN, ControllerConfig
from interfaces.errors import ConfigError
from physics.vehicle import load_vehicle, vehicle_path

HEAVY = load_vehicle("bluerov2_heavy")
WU = load_vehicle("bluerov2_heavy_wu2018")
GAINS = (
    "[gains]\nK1 = 2.0\nK2 = [60.0, 60.0, 60.0, 6.0, 6.0, 6.0]\ngamma_theta = 0.2\ngamma_d = 20.0\n"
)


def kwargs(**kw: object) -> dict[str, object]:
    args: dict[str, object] = {"M": HEAVY.M, "K1": 2.0, "K2": 60.0, "gamma_theta": 0.2,
                               "gamma_d": 20.0}  # fmt: skip
    args.update(kw)
    return args


def write(tmp_path: Path, text: str, name: str = "ctrl.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


# --- the shipped file ---------------------------------------------------------------------------


def test_shipped_config_has_the_briefed_gains_and_guards() -> None:
    cfg = ControllerConfig.from_toml(DEFAULT_CONFIG_PATH)
    np.testing.assert_array_equal(cfg.K1, np.full(6, 2.0))
    np.testing.assert_array_equal(cfg.K2, [60.0, 60.0, 60.0, 6.0, 6.0, 6.0])
    np.testing.assert_array_equal(cfg.gamma_theta, np.full(12, 0.2))
    np.testing.assert_array_equal(cfg.gamma_d, np.full(6, 20.0))
    np.testing.assert_array_equal(cfg.M, HEAVY.M)  # one source of truth: the vehicle file
    assert cfg.tau_min is not None and cfg.tau_max is not None
    np.testing.assert_array_equal(cfg.tau_min, HEAVY.tau_min)
    np.testing.assert_array_equal(cfg.tau_max, HEAVY.tau_max)
    np.testing.assert_allclose(cfg.tau_max[:3], [129.173, 129.173, 159.613], atol=1e-3)
    assert cfg.freeze_on_saturation is True
    assert cfg.eta_e_min == DEFAULT_ETA_E_MIN == 0.05
    assert cfg.theta_min is None and cfg.theta_max is None and cfg.tau_d_max is None
    assert cfg.has_guards
    assert cfg.source == str(DEFAULT_CONFIG_PATH)
    assert cfg.vehicle == str(vehicle_path("bluerov2_heavy"))


def test_vehicle_override_takes_m_and_limits_from_that_vehicle() -> None:
    for override in ("bluerov2_heavy_wu2018", WU, vehicle_path("bluerov2_heavy_wu2018")):
        cfg = ControllerConfig.from_toml(DEFAULT_CONFIG_PATH, vehicle=override)
        np.testing.assert_array_equal(cfg.M, WU.M)
        np.testing.assert_array_equal(cfg.tau_max, WU.tau_max)
        np.testing.assert_array_equal(cfg.K2, [60.0, 60.0, 60.0, 6.0, 6.0, 6.0])
    assert cfg.M[0, 4] == pytest.approx(0.23)  # m z_g: the Wu vehicle's CG is 2 cm low


def test_explicit_m_in_the_file_overrides_the_vehicle(tmp_path: Path) -> None:
    M = np.diag([10.0, 11.0, 12.0, 1.0, 2.0, 3.0])
    M[0, 4] = M[4, 0] = 0.1
    rows = ", ".join(str(r.tolist()) for r in M)
    p = write(tmp_path, f'vehicle = "bluerov2_heavy"\nM = [{rows}]\n{GAINS}'
                        '[guards]\ntau_limits = "vehicle"\n')  # fmt: skip
    cfg = ControllerConfig.from_toml(p)
    np.testing.assert_array_equal(cfg.M, M)
    np.testing.assert_array_equal(cfg.tau_min, HEAVY.tau_min)
    assert cfg.vehicle == ""
    only_m = ControllerConfig.from_toml(write(tmp_path, f"M = [{rows}]\n{GAINS}", "m.toml"))
    np.testing.assert_array_equal(only_m.M, M)
    assert only_m.tau_min is None and not only_m.has_guards


def test_vehicle_path_is_relative_to_the_config_file(tmp_path: Path) -> None:
    (tmp_path / "vehicles").mkdir()
    shutil.copy(vehicle_path("bluerov2_heavy_wu2018"), tmp_path / "vehicles" / "mine.toml")
    p = write(tmp_path, f'vehicle = "vehicles/mine.toml"\n{GAINS}')
    np.testing.assert_array_equal(ControllerConfig.from_toml(p).M, WU.M)


def test_toml_guards_and_vector_gains(tmp_path: Path) -> None:
    p = write(tmp_path, 'vehicle = "bluerov2_heavy"\n[gains]\nK1 = [1, 2, 3, 4, 5, 6]\nK2 = 6\n'
                        'gamma_theta = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11]\n'
                        'gamma_d = [1.0, 1.0, 1.0, 0.0, 0.0, 0.0]\n'
                        '[guards]\ntau_min = -5.0\ntau_max = [5, 5, 5, 1, 1, 1]\n'
                        'theta_min = 0.0\ntheta_max = 500\ntau_d_max = [1, 1, 1, 0.1, 0.1, 0.1]\n'
                        'freeze_on_saturation = true\neta_e_min = 0.02\n')  # fmt: skip
    cfg = ControllerConfig.from_toml(p)
    np.testing.assert_array_equal(cfg.K1, [1, 2, 3, 4, 5, 6])
    np.testing.assert_array_equal(cfg.K2, np.full(6, 6.0))
    np.testing.assert_array_equal(cfg.gamma_theta, np.arange(12.0))
    np.testing.assert_array_equal(cfg.tau_min, np.full(6, -5.0))
    np.testing.assert_array_equal(cfg.theta_min, np.zeros(12))
    np.testing.assert_array_equal(cfg.theta_max, np.full(12, 500.0))
    np.testing.assert_array_equal(cfg.tau_d_max, [1, 1, 1, 0.1, 0.1, 0.1])
    assert cfg.freeze_on_saturation and cfg.eta_e_min == 0.02


# --- keyword construction -----------------------------------------------------------------------


def test_keyword_config_broadcasts_scalars_and_copies() -> None:
    K2 = np.array([60.0, 60.0, 60.0, 6.0, 6.0, 6.0])
    cfg = ControllerConfig(M=HEAVY.M, K1=2, K2=K2, gamma_theta=0.2, gamma_d=[20] * 6)
    K2[0] = -1.0
    assert cfg.K2[0] == 60.0
    np.testing.assert_array_equal(cfg.K1, np.full(6, 2.0))
    assert cfg.K1.dtype == np.float64 and cfg.gamma_theta.shape == (12,)
    assert cfg.tau_min is None and not cfg.freeze_on_saturation and not cfg.has_guards
    assert cfg.eta_e_min == 0.05 and cfg.source == "" and cfg.vehicle == ""


def test_config_is_immutable() -> None:
    cfg = ControllerConfig(**kwargs())  # type: ignore[arg-type]
    with pytest.raises(FrozenInstanceError):
        cfg.K1 = np.ones(6)  # type: ignore[misc]
    for arr in (cfg.M, cfg.K1, cfg.K2, cfg.gamma_theta, cfg.gamma_d):
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 0.0


def test_config_pickles_to_an_equal_read_only_copy() -> None:
    cfg = ControllerConfig.from_toml(DEFAULT_CONFIG_PATH)
    copy = pickle.loads(pickle.dumps(cfg))
    for name in ("M", "K1", "K2", "gamma_theta", "gamma_d", "tau_min", "tau_max"):
        np.testing.assert_array_equal(getattr(copy, name), getattr(cfg, name))
        assert not getattr(copy, name).flags.writeable
    assert (
        copy.freeze_on_saturation
        and copy.source == cfg.source
        and all(np.array_equal(a, b) for a, b in zip(copy._kernel, cfg._kernel, strict=True))
    )


def test_infinite_tau_limits_mean_no_limit_on_that_axis() -> None:
    inf = float("inf")
    cfg = ControllerConfig(**kwargs(tau_min=[-1, -inf, -inf, -inf, -inf, -inf],  # type: ignore[arg-type]
                                    tau_max=[1, inf, inf, inf, inf, inf]))  # fmt: skip
    assert cfg.tau_max is not None and cfg.tau_max[0] == 1.0 and cfg.tau_max[1] == inf


# --- errors -------------------------------------------------------------------------------------

BAD_KWARGS: list[tuple[dict[str, object], str]] = [
    ({"M": np.diag([1.0, 1, 1, 1, 1, -1])}, r"^ControllerConfig: M: expected a positive definite"),
    ({"M": np.eye(6) + np.triu(np.ones((6, 6)), 1)}, r"^ControllerConfig: M: expected a symmetric"),
    ({"M": np.eye(5)}, r"^ControllerConfig: M: expected a 6x6 matrix of finite numbers, got shape"),
    ({"M": np.full((6, 6), np.nan)}, r"^ControllerConfig: M: expected a 6x6 matrix of finite"),
    ({"K1": 0.0}, r"^ControllerConfig: K1: expected values > 0, got \[0.0, "),
    ({"K2": [60, 60, 60, 6, 6, -6]}, r"^ControllerConfig: K2: expected values > 0, got \[60.0"),
    ({"K2": [60, 60, 60, 6, 6]}, r"^ControllerConfig: K2: expected a number or a list of 6"),
    ({"gamma_theta": [0.2] * 11}, r"^ControllerConfig: gamma_theta: expected .* list of 12"),
    ({"gamma_d": -1.0}, r"^ControllerConfig: gamma_d: expected values >= 0, got \[-1.0"),
    ({"K1": "2"}, r"^ControllerConfig: K1: expected a number or a list of 6 numbers, got '2'"),
    ({"K1": True}, r"^ControllerConfig: K1: expected a number .*, got True"),
    ({"tau_min": -1.0}, r"^ControllerConfig: tau_max: expected tau_min and tau_max together"),
    ({"tau_min": 1.0, "tau_max": 1.0}, r"^ControllerConfig: tau_max: expected tau_max > tau_min"),
    ({"tau_min": -1.0, "tau_max": [1.0, np.nan, 1, 1, 1, 1]},
     r"^ControllerConfig: tau_max: expected .* \(no NaN\)"),
    ({"freeze_on_saturation": True}, r"^ControllerConfig: freeze_on_saturation: expected tau"),
    ({"freeze_on_saturation": "yes"}, r"^ControllerConfig: freeze_on_saturation: expected true"),
    ({"theta_min": 1.0, "theta_max": 0.0}, r"^ControllerConfig: theta_max: expected theta_max >="),
    ({"theta_max": [1.0] * 6}, r"^ControllerConfig: theta_max: expected .* list of 12 numbers"),
    ({"tau_d_max": -1.0}, r"^ControllerConfig: tau_d_max: expected values >= 0"),
    ({"eta_e_min": 0.0}, r"^ControllerConfig: eta_e_min: expected a number with 0 < eta_e_min < 1"),
    ({"eta_e_min": 1.5}, r"^ControllerConfig: eta_e_min: expected .*, got 1.5"),
]  # fmt: skip


@pytest.mark.parametrize(("kw", "match"), BAD_KWARGS)
def test_bad_keyword_config_raises_naming_the_field(kw: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        ControllerConfig(**kwargs(**kw))  # type: ignore[arg-type]


BAD_FILES: list[tuple[str, str]] = [
    (f'vehicle = "nowhere.toml"\n{GAINS}',
     r"ctrl.toml: vehicle: .*nowhere.toml: vehicle file not found"),
    (f'vehicle = "bluerov2_heavy"\nM = [[1.0, 0, 0, 0, 0, 0]]\n{GAINS}',
     r"ctrl.toml: M: expected a 6x6 matrix of finite numbers, got shape \(1, 6\)"),
    (f'vehicle = "bluerov2_heavy"\nM = [[-1.0, 0, 0, 0, 0, 0], [0, 1.0, 0, 0, 0, 0], '
     f'[0, 0, 1.0, 0, 0, 0], [0, 0, 0, 1.0, 0, 0], [0, 0, 0, 0, 1.0, 0], [0, 0, 0, 0, 0, 1.0]]\n'
     f'{GAINS}', r"ctrl.toml: M: expected a positive definite matrix .* got eigenvalues \[-1.0"),
    (GAINS,
     r"ctrl.toml: vehicle: missing \(expected a vehicle name or file, or an explicit 6x6 M\)"),
    ('vehicle = 3\n' + GAINS, r"ctrl.toml: vehicle: expected a built-in vehicle name .* got 3"),
    ('vehicle = "bluerov2_heavy"\n', r"ctrl.toml: \[gains\]: missing table"),
    ('vehicle = "bluerov2_heavy"\n[gains]\nK1 = 2.0\nK2 = 60.0\ngamma_theta = 0.2\n',
     r"ctrl.toml: \[gains\] gamma_d: missing"),
    ('vehicle = "bluerov2_heavy"\n' + GAINS.replace("K2 = [60.0, 60.0, 60.0, 6.0, 6.0, 6.0]",
                                                    "K2 = [60.0, 60.0, 60.0, 6.0, 6.0]"),
     r"ctrl.toml: \[gains\] K2: expected a number or a list of 6 numbers \(finite\), got \[60.0"),
    ('vehicle = "bluerov2_heavy"\n' + GAINS.replace("gamma_d = 20.0", "gamma_d = -20.0"),
     r"ctrl.toml: \[gains\] gamma_d: expected values >= 0, got \[-20.0"),
    ('vehicle = "bluerov2_heavy"\n' + GAINS.replace("K1 = 2.0", "K1 = true"),
     r"ctrl.toml: \[gains\] K1: expected a number or a list of 6 numbers, got True"),
    ('vehicle = "bluerov2_heavy"\n' + GAINS + "K3 = 1.0\n",
     r"ctrl.toml: \[gains\] K3: unknown key \(expected one of K1, K2, gamma_d, gamma_theta\)"),
    ('vehicle = "bluerov2_heavy"\ngain = 1\n' + GAINS, r"ctrl.toml: gain: unknown key"),
    ('vehicle = "bluerov2_heavy"\n' + GAINS + '[guards]\ntau_limits = "thrusters"\n',
     r"ctrl.toml: \[guards\] tau_limits: expected 'vehicle' or 'none', got 'thrusters'"),
    ('vehicle = "bluerov2_heavy"\n' + GAINS + '[guards]\ntau_limits = "vehicle"\ntau_min = -1\n',
     r"ctrl.toml: \[guards\] tau_limits: expected either tau_limits or tau_min/tau_max, got both"),
    ('M = [[1.0, 0, 0, 0, 0, 0], [0, 1.0, 0, 0, 0, 0], [0, 0, 1.0, 0, 0, 0], [0, 0, 0, 1.0, 0, 0],'
     ' [0, 0, 0, 0, 1.0, 0], [0, 0, 0, 0, 0, 1.0]]\n' + GAINS
     + '[guards]\ntau_limits = "vehicle"\n',
     r"ctrl.toml: \[guards\] tau_limits: expected a vehicle to take the limits from, got none"),
    ('vehicle = "bluerov2_heavy"\n' + GAINS + '[guards]\nfreeze_on_saturation = true\n',
     r"ctrl.toml: \[guards\] freeze_on_saturation: expected tau limits"),
    ('vehicle = "bluerov2_heavy"\n' + GAINS + '[guards]\nfreeze_on_saturation = "on"\n'
     'tau_limits = "vehicle"\n', r"ctrl.toml: \[guards\] freeze_on_saturation: expected true"),
    ('vehicle = "bluerov2_heavy"\n' + GAINS + '[guards]\neta_e_min = 0\n',
     r"ctrl.toml: \[guards\] eta_e_min: expected a number with 0 < eta_e_min < 1, got 0"),
    ('vehicle = "bluerov2_heavy"\n' + GAINS + '[guards]\ntheta_min = [0.0, 1.0]\n',
     r"ctrl.toml: \[guards\] theta_min: expected a number or a list of 12 numbers"),
    ('vehicle = "bluerov2_heavy"\n' + GAINS + '[guards]\ntau_max = 1.0\n',
     r"ctrl.toml: \[guards\] tau_min: expected tau_min and tau_max together"),
    ('vehicle = "bluerov2_heavy"\n' + GAINS + '[guards]\nsaturate = true\n',
     r"ctrl.toml: \[guards\] saturate: unknown key"),
    ('vehicle = "bluerov2_heavy"\ngains = 3\n', r"ctrl.toml: \[gains\]: expected a table, got int"),
    ('vehicle = "bluerov2_heavy"\n[gains\n', r"ctrl.toml: not valid TOML"),
]  # fmt: skip


@pytest.mark.parametrize(("text", "match"), BAD_FILES)
def test_bad_config_file_raises_naming_file_and_field(tmp_path: Path, text: str,
                                                      match: str) -> None:  # fmt: skip
    p = write(tmp_path, text)
    with pytest.raises(ConfigError, match=rf"^{tmp_path!s}/{match}"):
        ControllerConfig.from_toml(p)


def test_missing_config_file_and_missing_override_vehicle(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"absent.toml: controller config file not found"):
        ControllerConfig.from_toml(tmp_path / "absent.toml")
    msg = r"bluerov2_heavy.toml: vehicle \(from_toml argument\): .*no_such_vehicle: vehicle file"
    with pytest.raises(ConfigError, match=msg):
        ControllerConfig.from_toml(DEFAULT_CONFIG_PATH, vehicle="no_such_vehicle")
