"""``hil report FILE.mcap``: score a recorded run and draw it.

Errors are per axis, from the recorded states and the setpoint the controller was holding at each
(rebuilt as ``ControllerLoop`` does it: the recorded scenario's schedule from the first state's
stamp, replaced by any operator setpoint from its log time on, and the first pose held while
there is none):

- position error p - p_d, NED, m (axes x, y, z);
- attitude error 2 eps_e of dq = q_d* (x) q with eta_e >= 0 (the controller's z1[3:6]; about
  the rotation vector for small errors), body frame, shown in deg (axes roll, pitch, yaw), and
  the total angle 2 acos(eta_e).

Per axis, after the last setpoint change (t_from): settling time (the error stays inside the
scenario's band: ``criteria.position_m``, ``criteria.attitude_deg``; defaults 1 cm, 0.5 deg),
overshoot (the largest excursion past zero on the other side of the error at t_from, also as a
percentage of it), RMS error over the run and the final error. Also: time with any axis
saturated (from the controller status), first/last/min/max of every adaptive estimate,
state-to-wrench latency (log time of a wrench minus that of the state with its stamp, both as
the recorder received them), message counts per topic and rejections.

When the recording carries the plant's true state (``{ns}/plant/truth``: a run with sensors or a
link that are not ideal), also (``TruthMetrics``): the same per-axis errors of the true state
against the same setpoints (what the vehicle did, rather than what the controller saw), and the
measurement error, what the controller saw minus what the vehicle was at the same stamp (noise,
bias, the hold between sensor samples and the state path's delay together), per component:
position (m, NED), attitude (the rotation vector of q_true* (x) q_meas, deg, body), velocity
(m/s, body) and rates (deg/s, body): its mean, RMS and largest magnitude; and how many true
states reached the controller as no state at all (lost on the link).
"""

from __future__ import annotations

import argparse
import math
import sys
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
import numpy.typing as npt

from interfaces.errors import ConfigError
from physics.quaternion import quat_conj, quat_multiply
from physics.scenario import Scenario, SetpointStep, due_steps
from recordings import metadata as meta
from recordings.mcap_scan import McapScanError
from recordings.recording import Recording, load_recording
from runtime import cli

__all__ = [
    "ERROR_AXES",
    "AxisMetrics",
    "RunReport",
    "TruthMetrics",
    "add_arguments",
    "compute_report",
    "default_png_path",
    "errors",
    "format_report",
    "plot_report",
    "report_file",
    "run_args",
    "setpoint_track",
    "truth_metrics",
]

ERROR_AXES: Final = ("x", "y", "z", "roll", "pitch", "yaw")
_ERROR_UNITS: Final = ("m", "m", "m", "deg", "deg", "deg")
MEASURED_COMPONENTS: Final = ("x", "y", "z", "roll", "pitch", "yaw", "u", "v", "w", "p", "q", "r")
_MEASURED_UNITS: Final = ("m",) * 3 + ("deg",) * 3 + ("m/s",) * 3 + ("deg/s",) * 3
_THETA_NAMES: Final = tuple(f"{kind}_{i}" for i in range(1, 7) for kind in ("d_lin", "d_quad"))
F64 = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class AxisMetrics:
    """One error axis (units: m, or deg for attitude).

    Attributes:
        settling_s: time after t_from from which |error| stays below the band; None if never.
        overshoot: largest excursion past zero opposite to the error at t_from (>= 0).
        overshoot_pct: overshoot as % of |error at t_from| (None when that is inside the band).
        rms: RMS error over the whole run; final: the last error; max_abs: largest |error|.
    """

    settling_s: float | None
    overshoot: float
    overshoot_pct: float | None
    rms: float
    final: float
    max_abs: float


@dataclass(frozen=True, slots=True)
class TruthMetrics:
    """The true state's figures (module docstring).

    Attributes:
        axes: per error axis (``ERROR_AXES``), the true state's errors against the setpoints.
        final_attitude_deg: the true state's last total attitude error, deg.
        measured: per component (``MEASURED_COMPONENTS``), (mean, RMS, max |.|) of the measured
            minus the true state at the same stamp, in m, deg, m/s or deg/s.
        compared: states compared (measured ones with a true state at their stamp).
        true_states: true states recorded; lost: those with no measured state at their stamp.
    """

    axes: dict[str, AxisMetrics]
    final_attitude_deg: float
    measured: dict[str, tuple[float, float, float]]
    compared: int
    true_states: int
    lost: int


@dataclass(frozen=True, slots=True)
class RunReport:
    """The figures of one recorded run (see the module docstring for each definition)."""

    path: Path
    complete: bool
    scenario_name: str
    mode: str
    duration_s: float
    wall_s: float
    t_from: float
    position_band_m: float
    attitude_band_deg: float
    axes: dict[str, AxisMetrics]
    final_attitude_deg: float
    saturated_s: float
    saturated_axis_pct: dict[str, float]
    estimates: dict[str, tuple[float, float, float, float]]
    latency_us: tuple[float, float, float] | None
    latency_pairs: int
    counts: dict[str, int]
    rejected_total: int
    rejected: dict[str, int]
    undecodable: dict[str, int]
    truth: TruthMetrics | None = None


def _scenario(rec: Recording) -> Scenario | None:
    sc = rec.metadata.get(meta.SCENARIO)
    if not sc:
        return None
    try:
        return Scenario.from_dict(tomllib.loads(sc["text"]), path=sc.get("path", "<recorded>"))
    except (ConfigError, tomllib.TOMLDecodeError, KeyError):
        return None


def _unique_states(rec: Recording) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.intp]]:
    """Stamps of the states in order with re-sends dropped, and their row indices."""
    stamps = rec.state_stamp_ns
    keep = np.ones(len(stamps), dtype=bool)
    if len(stamps) > 1:
        keep[1:] = stamps[1:] > np.maximum.accumulate(stamps)[:-1]
    idx = np.nonzero(keep)[0]
    return stamps[idx], idx


def setpoint_track(
    rec: Recording, schedule: Sequence[SetpointStep], idx: npt.NDArray[np.intp]
) -> tuple[F64, float]:
    """(N, 7) eta_d held at each state of ``idx``, and the time of the last change, s.

    As ``ControllerLoop``: scheduled steps apply from their t after the first state's stamp, an
    operator setpoint (by log time) replaces the pose and cancels the rest of the schedule, and
    with neither the first state's pose is held.
    """
    stamps = rec.state_stamp_ns[idx]
    logs = rec.state_log_ns[idx]
    out = np.empty((len(idx), 7))
    if not len(idx):
        return out, 0.0
    t_rel = (stamps - stamps[0]) / 1e9
    pending = list(schedule)
    eta_d = None
    t_change = 0.0
    sp_logs, sp_eta = rec.setpoint_log_ns, rec.eta_d
    j = 0
    for k in range(len(idx)):
        while j < len(sp_logs) and sp_logs[j] <= logs[k]:
            eta_d = sp_eta[j]
            pending.clear()
            t_change = float(t_rel[k])
            j += 1
        due = due_steps(pending, float(t_rel[k]))
        if due:
            eta_d = due[-1].eta_d
            t_change = float(t_rel[k])
        if eta_d is None:
            eta_d = rec.eta[idx[0]]
        out[k] = eta_d
    return out, t_change


def errors(eta: F64, eta_d: F64) -> tuple[F64, F64]:
    """(N, 6) [p - p_d (m); 2 eps_e (deg)] and (N,) total attitude error, deg.

    dq = q_d* (x) q, sign chosen so that eta_e >= 0 (shortest rotation), as the controller.
    """
    n = len(eta)
    e = np.empty((n, 6))
    angle = np.empty(n)
    e[:, :3] = eta[:, :3] - eta_d[:, :3]
    for k in range(n):
        dq = quat_multiply(quat_conj(eta_d[k, 3:]), eta[k, 3:])
        if dq[0] < 0:
            dq = -dq
        e[k, 3:] = np.degrees(2.0 * dq[1:])
        angle[k] = math.degrees(2.0 * math.acos(min(1.0, float(dq[0]))))
    return e, angle


def _settling(t: F64, err: F64, band: float, t_from: float) -> float | None:
    mask = t >= t_from - 1e-12
    tt, ee = t[mask], np.abs(err[mask])
    if not len(ee) or ee[-1] >= band:
        return None
    above = np.nonzero(ee >= band)[0]
    return float((tt[above[-1] + 1] if len(above) else tt[0]) - t_from)


def _axis(t: F64, err: F64, band: float, t_from: float) -> AxisMetrics:
    after = err[t >= t_from - 1e-12]
    e0 = float(after[0]) if len(after) else 0.0
    if len(after) and e0 != 0.0:
        past = -np.sign(e0) * after
        overshoot = max(0.0, float(past.max()))
    else:
        overshoot = 0.0
    pct = 100.0 * overshoot / abs(e0) if abs(e0) > band else None
    return AxisMetrics(
        settling_s=_settling(t, err, band, t_from),
        overshoot=overshoot,
        overshoot_pct=pct,
        rms=float(np.sqrt(np.mean(err * err))) if len(err) else math.nan,
        final=float(err[-1]) if len(err) else math.nan,
        max_abs=float(np.abs(err).max()) if len(err) else math.nan,
    )


def truth_metrics(rec: Recording, schedule: Sequence[SetpointStep], pos_band: float,
                  att_band: float) -> TruthMetrics | None:  # fmt: skip
    """The true state's figures (``TruthMetrics``); None without a true state."""
    if not len(rec.truth_stamp_ns):
        return None
    stamps, idx = _unique_states(rec)
    eta_d, t_from = setpoint_track(rec, schedule, idx)
    t0 = int(stamps[0])
    tt = (rec.truth_stamp_ns - t0) / 1e9
    held = np.clip(np.searchsorted(stamps, rec.truth_stamp_ns, side="right") - 1, 0, None)
    e, angle = errors(rec.eta_true, eta_d[held])
    axes = {
        ax: _axis(tt, e[:, i], pos_band if i < 3 else att_band, t_from)
        for i, ax in enumerate(ERROR_AXES)
    }
    at = np.searchsorted(rec.truth_stamp_ns, stamps)
    ok = at < len(rec.truth_stamp_ns)
    ok[ok] = rec.truth_stamp_ns[at[ok]] == stamps[ok]
    meas, true = idx[ok], at[ok]
    d = np.empty((len(meas), 12))
    d[:, :3] = rec.eta[meas, :3] - rec.eta_true[true, :3]
    d[:, 3:6] = errors(rec.eta[meas], rec.eta_true[true])[0][:, 3:]
    d[:, 6:9] = rec.nu[meas, :3] - rec.nu_true[true, :3]
    d[:, 9:] = np.degrees(rec.nu[meas, 3:] - rec.nu_true[true, 3:])
    measured = {
        c: ((float(d[:, i].mean()), float(np.sqrt(np.mean(d[:, i] ** 2))),
             float(np.abs(d[:, i]).max())) if len(d) else (math.nan,) * 3)
        for i, c in enumerate(MEASURED_COMPONENTS)
    }  # fmt: skip
    seen = np.isin(rec.truth_stamp_ns, stamps)
    return TruthMetrics(
        axes=axes, final_attitude_deg=float(angle[-1]), measured=measured,
        compared=len(meas), true_states=len(tt), lost=int((~seen).sum()),
    )  # fmt: skip


def _latency(rec: Recording) -> tuple[F64, F64]:
    """(t of the state s, latency us) for each wrench whose state was recorded."""
    first_state: dict[int, int] = {}
    for s, lg in zip(rec.state_stamp_ns.tolist(), rec.state_log_ns.tolist(), strict=True):
        first_state.setdefault(s, lg)
    seen: set[int] = set()
    t, lat = [], []
    t0 = int(rec.state_stamp_ns[0]) if len(rec.state_stamp_ns) else 0
    for s, lg in zip(rec.wrench_stamp_ns.tolist(), rec.wrench_log_ns.tolist(), strict=True):
        if s in seen or s not in first_state:
            continue
        seen.add(s)
        t.append((s - t0) / 1e9)
        lat.append((lg - first_state[s]) / 1e3)
    return np.array(t), np.array(lat)


def compute_report(rec: Recording) -> RunReport:
    """Every figure of :class:`RunReport` for ``rec``."""
    sc = _scenario(rec)
    run = rec.metadata.get(meta.RUN, {})
    stamps, idx = _unique_states(rec)
    t = (stamps - stamps[0]) / 1e9 if len(stamps) else np.zeros(0)
    eta_d, t_from = setpoint_track(rec, sc.setpoints if sc else (), idx)
    e, angle = errors(rec.eta[idx], eta_d)
    pos_band = sc.position_tol_m if sc else 0.01
    att_band = sc.attitude_tol_deg if sc else 0.5
    axes = {
        ax: _axis(t, e[:, i], pos_band if i < 3 else att_band, t_from)
        for i, ax in enumerate(ERROR_AXES)
    }
    st = rec.status
    if len(st.stamp_ns) > 1:
        dt = np.diff(st.stamp_ns) / 1e9
        period = float(np.median(dt))
        sat_any = st.saturated.any(axis=1)
        saturated_s = float(sat_any.sum()) * period
        sat_pct = {
            ax: 100.0 * float(st.saturated[:, i].mean())
            for i, ax in enumerate(("X", "Y", "Z", "K", "M", "N"))
        }
    else:
        saturated_s, sat_pct = 0.0, {}
    est: dict[str, tuple[float, float, float, float]] = {}
    for name, series in [
        (f"theta_hat[{i}] {n}", st.theta_hat[:, i]) for i, n in enumerate(_THETA_NAMES)
    ] + [
        (f"tau_d_hat[{i}] {ax}", st.tau_d_hat[:, i])
        for i, ax in enumerate(("X", "Y", "Z", "K", "M", "N"))
    ]:
        if len(series):
            est[name] = (
                float(series[0]),
                float(series[-1]),
                float(series.min()),
                float(series.max()),
            )
    _, lat = _latency(rec)
    latency = (
        (float(np.percentile(lat, 50)), float(np.percentile(lat, 99)), float(lat.max()))
        if len(lat)
        else None
    )
    counts = {c.topic: rec.contents.counts.get(c.id, 0) for c in rec.contents.channels.values()}
    last = st.last
    rejected = dict(zip(last.reject_reasons, last.reject_counts, strict=True)) if last else {}
    logs = rec.state_log_ns
    return RunReport(
        path=rec.path,
        complete=rec.contents.complete,
        scenario_name=run.get("scenario_name", sc.name if sc else "?"),
        mode=run.get("mode", "?"),
        duration_s=float(t[-1]) if len(t) else 0.0,
        wall_s=float(logs[-1] - logs[0]) / 1e9 if len(logs) else 0.0,
        t_from=t_from,
        position_band_m=pos_band,
        attitude_band_deg=att_band,
        axes=axes,
        final_attitude_deg=float(angle[-1]) if len(angle) else math.nan,
        saturated_s=saturated_s,
        saturated_axis_pct=sat_pct,
        estimates=est,
        latency_us=latency,
        latency_pairs=len(lat),
        counts=counts,
        rejected_total=last.rejected_total if last else 0,
        rejected=rejected,
        undecodable=dict(rec.undecodable),
        truth=truth_metrics(rec, sc.setpoints if sc else (), pos_band, att_band),
    )


def _fmt(v: float | None, unit: str = "s") -> str:
    return "never" if v is None else f"{v:.2f} {unit}"


def format_report(r: RunReport) -> str:
    """The printed report."""
    lines = [
        f"report of {r.path}" + ("" if r.complete else " (file not finished: recorder killed?)"),
        f"  {r.scenario_name}, {r.mode}: {r.duration_s:.2f} s of run time in {r.wall_s:.2f} s "
        f"wall; metrics after the last setpoint change at t = {r.t_from:.2f} s",
        f"  bands: position {r.position_band_m * 100:g} cm, attitude {r.attitude_band_deg:g} deg",
        "  axis     settling    overshoot            RMS error     final error",
    ]
    for ax, unit in zip(ERROR_AXES, _ERROR_UNITS, strict=True):
        m = r.axes[ax]
        pct = f" ({m.overshoot_pct:5.1f} %)" if m.overshoot_pct is not None else "          "
        lines.append(
            f"  {ax:6s} {_fmt(m.settling_s):>10s}  {m.overshoot:9.4f} {unit:3s}{pct} "
            f"{m.rms:9.4f} {unit:3s}  {m.final:+10.5f} {unit}"
        )
    lines.append(f"  final attitude error {r.final_attitude_deg:.4f} deg (total angle)")
    if r.truth is not None:
        lines += _format_truth(r.truth)
    sat = ", ".join(f"{k} {v:.1f} %" for k, v in r.saturated_axis_pct.items() if v > 0) or "none"
    lines.append(f"  saturated (any axis) {r.saturated_s:.2f} s; per axis: {sat}")
    if r.latency_us is not None:
        p50, p99, mx = r.latency_us
        lines.append(
            f"  state-to-wrench latency p50 {p50:.0f} us, p99 {p99:.0f} us, "
            f"max {mx:.0f} us ({r.latency_pairs} pairs, recorder receive times)"
        )
    lines.append("  adaptive estimates       first        last         min         max")
    for name, (first, last, lo, hi) in r.estimates.items():
        lines.append(f"    {name:22s} {first:10.4g}  {last:10.4g}  {lo:10.4g}  {hi:10.4g}")
    lines.append("  messages: " + ", ".join(f"{t} {n}" for t, n in sorted(r.counts.items())))
    rej = ", ".join(f"{k} {v}" for k, v in r.rejected.items())
    lines.append(f"  rejected by the controller: {r.rejected_total}" + (f" ({rej})" if rej else ""))
    if r.undecodable:
        lines.append(
            "  undecodable in the file: " + ", ".join(f"{t} {n}" for t, n in r.undecodable.items())
        )
    return "\n".join(lines)


def _format_truth(tm: TruthMetrics) -> list[str]:
    lines = ["  the true state ({ns}/plant/truth); errors against the same setpoints:",
             "  axis     settling    overshoot            RMS error     final error"]  # fmt: skip
    for ax, unit in zip(ERROR_AXES, _ERROR_UNITS, strict=True):
        m = tm.axes[ax]
        pct = f" ({m.overshoot_pct:5.1f} %)" if m.overshoot_pct is not None else "          "
        lines.append(
            f"  {ax:6s} {_fmt(m.settling_s):>10s}  {m.overshoot:9.4f} {unit:3s}{pct} "
            f"{m.rms:9.4f} {unit:3s}  {m.final:+10.5f} {unit}"
        )
    lines.append(f"  final true attitude error {tm.final_attitude_deg:.4f} deg (total angle)")
    lines.append(
        f"  measured minus true at the same stamp ({tm.compared} states; "
        f"{tm.lost} of {tm.true_states} true states not seen by the controller):"
    )
    lines.append("  component        mean          RMS          max")
    for c, unit in zip(MEASURED_COMPONENTS, _MEASURED_UNITS, strict=True):
        mean, rms, mx = tm.measured[c]
        lines.append(f"  {c:6s} {mean:+12.5f} {rms:12.5f} {mx:12.5f} {unit}")
    return lines


def default_png_path(recording: Path) -> Path:
    """``reports/<recording stem>.png`` (relative to the working directory)."""
    return Path("reports") / f"{recording.stem}.png"


def plot_report(rec: Recording, report: RunReport, png: Path) -> Path:
    """Draw position, attitude error, wrench, estimates and latency into ``png`` (Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sc = _scenario(rec)
    stamps, idx = _unique_states(rec)
    t = (stamps - stamps[0]) / 1e9 if len(stamps) else np.zeros(0)
    t0 = int(stamps[0]) if len(stamps) else 0
    eta_d, _ = setpoint_track(rec, sc.setpoints if sc else (), idx)
    e, angle = errors(rec.eta[idx], eta_d)
    fig, ax = plt.subplots(3, 2, figsize=(14, 11), sharex=False)
    fig.suptitle(f"{rec.path.name}: {report.scenario_name} ({report.mode})")
    colors = ("tab:blue", "tab:orange", "tab:green")
    a = ax[0, 0]
    truth = len(rec.truth_stamp_ns) > 0
    if truth:  # measured (solid) against true (dotted), errors of both from the same setpoints
        tt = (rec.truth_stamp_ns - t0) / 1e9
        eta_d_true = (
            eta_d[
                np.clip(
                    np.searchsorted(stamps, rec.truth_stamp_ns, side="right") - 1,
                    0,
                    max(len(stamps) - 1, 0),
                )
            ]
            if len(stamps)
            else eta_d
        )
        _, angle_true = errors(rec.eta_true, eta_d_true)
    for i, name in enumerate(("x (north)", "y (east)", "z (down)")):
        a.plot(t, rec.eta[idx, i], color=colors[i], label=name)
        a.plot(t, eta_d[:, i], color=colors[i], ls="--", lw=1)
        if truth:
            a.plot(tt, rec.eta_true[:, i], color=colors[i], ls=":", lw=1.5)
    a.set(title="position (NED; dashed: setpoint" + ("; dotted: true)" if truth else ")"),
          ylabel="m", xlabel="t (s)")  # fmt: skip
    a.legend(loc="best", fontsize=8)
    a = ax[0, 1]
    for i, name in enumerate(("roll", "pitch", "yaw")):
        a.plot(t, e[:, 3 + i], label=f"2 eps_e {name}")
    a.plot(t, angle, color="k", lw=1, label="total angle" + (" (measured)" if truth else ""))
    if truth:
        a.plot(tt, angle_true, color="k", ls=":", lw=1.5, label="total angle (true)")
    a.set(title="attitude error", ylabel="deg", xlabel="t (s)")
    a.legend(loc="best", fontsize=8)
    tw = (rec.wrench_stamp_ns - t0) / 1e9
    for a, rng, title, unit in (
        (ax[1, 0], range(3), "force (body)", "N"),
        (ax[1, 1], range(3, 6), "torque (body)", "N m"),
    ):
        for j, i in enumerate(rng):
            a.plot(tw, rec.tau[:, i], color=colors[j], label="XYZKMN"[i])
            if len(rec.tau_applied):
                ta = (rec.applied_stamp_ns - t0) / 1e9
                a.plot(ta, rec.tau_applied[:, i], color=colors[j], ls=":", lw=1)
        a.set(
            title=f"commanded {title}" + (" (dotted: applied)" if len(rec.tau_applied) else ""),
            ylabel=unit,
            xlabel="t (s)",
        )
        a.legend(loc="best", fontsize=8)
    a = ax[2, 0]
    st = rec.status
    ts = (st.stamp_ns - t0) / 1e9
    for i in range(12):
        a.plot(
            ts,
            st.theta_hat[:, i],
            lw=1,
            label=_THETA_NAMES[i] if st.theta_hat[:, i].any() else None,
        )
    a.set(
        title="adaptive estimates (theta_hat: solid; tau_d_hat: dashed, right axis)",
        xlabel="t (s)",
        ylabel="theta_hat",
    )
    a2 = a.twinx()
    for i in range(6):
        a2.plot(ts, st.tau_d_hat[:, i], ls="--", lw=1, label=f"tau_d_hat {'XYZKMN'[i]}")
    a2.set_ylabel("tau_d_hat (N, N m)")
    h1, l1 = a.get_legend_handles_labels()
    h2, l2 = a2.get_legend_handles_labels()
    a.legend(h1 + h2, l1 + l2, loc="best", fontsize=6, ncol=3)
    a = ax[2, 1]
    tl, lat = _latency(rec)
    a.plot(tl, lat, ".", ms=2)
    if report.latency_us is not None:
        a.axhline(report.latency_us[0], color="k", lw=1, label=f"p50 {report.latency_us[0]:.0f} us")
        a.axhline(report.latency_us[1], color="r", lw=1, label=f"p99 {report.latency_us[1]:.0f} us")
        a.legend(loc="best", fontsize=8)
    a.set(title="state-to-wrench latency (recorder receive times)", ylabel="us", xlabel="t (s)")
    for a in ax.flat:
        a.grid(True, alpha=0.3)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=90)
    plt.close(fig)
    return png


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Flags of ``hil report``."""
    p.add_argument("recording", metavar="FILE.mcap", help="a recording made by the recorder")
    p.add_argument(
        "--png",
        metavar="FILE.png",
        help="where to write the figure (default: reports/<recording name>.png)",
    )
    p.add_argument("--no-png", action="store_true", help="print the metrics only")


DESCRIPTION: Final = (
    "Print the metrics of a recorded run (per-axis settling time, overshoot, RMS and final "
    "errors; saturation time; adaptive estimates; state-to-wrench latency p50/p99; message "
    "counts and rejections; with the plant's true state, its errors and the measured-minus-true "
    "errors per component) and draw a PNG figure: position, attitude error, wrench, estimates "
    "and latency."
)


def run_args(args: argparse.Namespace) -> int:
    """``hil report`` with parsed flags; exit 2 if the file cannot be read or the figure
    cannot be written."""
    try:
        rec = load_recording(args.recording)
    except (McapScanError, ValueError, OSError) as e:  # ValueError: a namespace in the metadata
        print(f"hil report: {args.recording}: {e}", file=sys.stderr)
        return 2
    if not len(rec.state_stamp_ns):
        print(f"hil report: {args.recording}: no states recorded", file=sys.stderr)
        return 2
    png = Path(args.png) if args.png else default_png_path(rec.path)
    if not args.no_png:
        try:
            cli.writable_file(png, "--png")
        except ConfigError as e:
            print(f"hil report: {e}", file=sys.stderr)
            return 2
    report = compute_report(rec)
    print(format_report(report))
    if not args.no_png:
        print(f"  figure: {plot_report(rec, report, png)}")
    return 0


def report_file(recording: str | Path, png: str | Path | None = None) -> tuple[RunReport, Path]:
    """Read, score and draw one recording (what ``hil run`` does at its end).

    Raises:
        recordings.mcap_scan.McapScanError, OSError: the file cannot be read;
        ValueError: it holds no states.
    """
    rec = load_recording(recording)
    if not len(rec.state_stamp_ns):
        msg = f"{recording}: no states recorded"
        raise ValueError(msg)
    report = compute_report(rec)
    return report, plot_report(rec, report, Path(png) if png else default_png_path(rec.path))


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m recordings.report FILE.mcap``."""
    p = cli.ArgumentParser(prog="python -m recordings.report", description=DESCRIPTION)
    add_arguments(p)
    return run_args(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
