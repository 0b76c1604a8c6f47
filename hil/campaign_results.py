"""A campaign's results: the Parquet table (one row per run), the summary, the figure, and per
failed run its scenario file (and recording).

The table's schema metadata holds what ``hil campaign --rerun`` needs to draw any row again
exactly: the campaign file as read, the overrides given on the command line, and the base
scenario's table as the campaign used it.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from hil.campaign import Campaign, campaign_from_dict, dump_toml
from interfaces.errors import ConfigError

__all__ = ["META_KEY", "RunSettings", "load_results", "summary", "write_failures", "write_figure",
           "write_table"]  # fmt: skip

META_KEY: Final = b"dp_hil_campaign"


@dataclass(frozen=True, slots=True)
class RunSettings:
    """How the campaign was run and what the command line overrode (kept for --rerun)."""

    config: str | None = None
    runs: int | None = None
    seed: int | None = None
    duration: float | None = None
    separate_processes: bool = False


def _meta(camp: Campaign, settings: RunSettings) -> bytes:
    return json.dumps({
        "source": camp.source, "path": camp.path, "base": camp.base, "base_path": camp.base_path,
        "config": settings.config, "runs": settings.runs, "seed": settings.seed,
        "duration": settings.duration, "separate_processes": settings.separate_processes,
    }).encode()  # fmt: skip


def write_table(camp: Campaign, rows: list[dict[str, Any]], path: Path,
                settings: RunSettings) -> None:  # fmt: skip
    """One row per run, sorted by run; columns in a fixed order (run, pass, metrics, derived,
    drawn inputs)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = sorted(rows, key=lambda r: int(r["run"]))
    names: list[str] = []
    for r in rows:
        names.extend(k for k in r if k not in names and not k.startswith("_"))
    draws = sorted(n for n in names if n.startswith("draw."))
    names = [n for n in names if not n.startswith("draw.")] + draws
    columns: dict[str, Any] = {}
    for n in names:
        values = [r.get(n) for r in rows]
        present = [v for v in values if v is not None]
        if n == "run":
            columns[n] = pa.array(values, pa.int64())
        elif all(isinstance(v, bool) for v in present):
            columns[n] = pa.array(values, pa.bool_())
        elif all(isinstance(v, int | float) for v in present):
            columns[n] = pa.array([math.nan if v is None else float(v) for v in values],
                                  pa.float64())  # fmt: skip
        else:
            columns[n] = pa.array([None if v is None else str(v) for v in values], pa.string())
    table = pa.table(columns).replace_schema_metadata({META_KEY: _meta(camp, settings)})
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".parquet.tmp")
    pq.write_table(table, tmp)
    tmp.replace(path)


def load_results(path: Path) -> tuple[Campaign, RunSettings, list[dict[str, Any]]]:
    """The campaign of a results table (as it was run) and its rows; ConfigError if the file is
    not a campaign's table."""
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except FileNotFoundError:
        msg = f"{path}: results file not found"
        raise ConfigError(msg) from None
    except (OSError, ValueError) as e:  # pyarrow's ArrowInvalid is a ValueError
        msg = f"{path}: not a Parquet file: {e}"
        raise ConfigError(msg) from None
    raw = (table.schema.metadata or {}).get(META_KEY)
    if raw is None:
        msg = f"{path}: not a campaign's results table (no {META_KEY.decode()} metadata)"
        raise ConfigError(msg)
    m = json.loads(raw)
    settings = RunSettings(
        config=m["config"],
        runs=m["runs"],
        seed=m["seed"],
        duration=m["duration"],
        separate_processes=m["separate_processes"],
    )
    camp = campaign_from_dict(
        m["source"],
        path=m["path"],
        config=settings.config,
        runs=settings.runs,
        seed=settings.seed,
        duration=settings.duration,
    )
    if camp.base != m["base"]:
        import dataclasses

        camp = dataclasses.replace(camp, base=m["base"])
    return camp, settings, table.to_pylist()


def _pct(values: list[float], q: float) -> str:
    return f"{np.percentile(values, q):.2f}" if values else "-"


def summary(camp: Campaign, rows: list[dict[str, Any]], worst: int = 5) -> str:
    """Pass rate, settling-time percentiles, and the worst runs with what they drew."""
    n = len(rows)
    passed = sum(bool(r["pass"]) for r in rows)
    errors = [r for r in rows if r.get("error")]
    lines = [f"  {passed} of {n} runs passed ({100.0 * passed / n if n else 0.0:.1f} %)"
             + (f"; {len(errors)} could not be run" if errors else "")]  # fmt: skip
    for key, what in (("position_settling_s", "position"), ("attitude_settling_s", "attitude")):
        vals = [float(r[key]) for r in rows if not math.isnan(float(r[key]))]
        lines.append(
            f"  {what} settling (s): p50 {_pct(vals, 50)}, p90 {_pct(vals, 90)}, "
            f"p99 {_pct(vals, 99)}, max {_pct(vals, 100)}; never {n - len(vals)}"
        )

    def badness(r: dict[str, Any]) -> tuple[bool, float]:
        e = float(r["final_position_error_m"])
        return (bool(r["pass"]), -(math.inf if math.isnan(e) else e))

    bad = sorted(rows, key=badness)[:worst]
    if bad and not all(r["pass"] for r in bad):
        lines.append(
            f"  worst runs (failed first, by final position error; pass within "
            f"{camp.time_limit_s if camp.time_limit_s is not None else 'the run'} s):"
        )
    for r in bad:
        if r["pass"]:
            break
        drawn = ", ".join(f"{k} {_short(v)}" for k, v in camp.draw(int(r["run"])).values.items())
        lines.append(
            f"    run {r['run']}: final {float(r['final_position_error_m']) * 100:.2f} cm,"
            f" {float(r['final_attitude_error_deg']):.2f} deg; settled "
            f"{_s(r['position_settling_s'])} / {_s(r['attitude_settling_s'])}"
            + (f"; {r['error']}" if r.get("error") else "")
            + f"\n      drew {drawn}"
        )
    return "\n".join(lines)


def _s(v: Any) -> str:
    return "never" if v is None or math.isnan(float(v)) else f"{float(v):.2f} s"


def _short(v: Any) -> str:
    if isinstance(v, list):
        return "[" + " ".join(_short(x) for x in v) + "]"
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def write_figure(camp: Campaign, rows: list[dict[str, Any]], path: Path) -> None:
    """Settling-time histograms, and pass/fail against the drawn goal distance, goal pitch and
    current speed (its direction when every run has the same speed)."""
    from matplotlib.figure import Figure  # no pyplot: no GUI backend, no global figure state

    fig = Figure(figsize=(11, 8))
    axes = fig.subplots(2, 2)
    ax = axes[0][0]
    for key, label in (("position_settling_s", "position"), ("attitude_settling_s", "attitude")):
        vals = [float(r[key]) for r in rows if not math.isnan(float(r[key]))]
        if vals:
            ax.hist(vals, bins=30, alpha=0.6, label=f"{label} ({len(vals)} settled)")
    if camp.time_limit_s is not None:
        ax.axvline(camp.time_limit_s, color="k", linestyle="--", label="time limit")
    ax.set_xlabel("settling time after the last setpoint, s")
    ax.set_ylabel("runs")
    ax.legend()
    speeds = {round(float(r.get("current_speed_m_s", 0.0)), 9) for r in rows}
    current = (("current_speed_m_s", "current speed, m/s") if len(speeds) > 1 else
               ("current_direction_deg", f"current direction (towards, from north), deg; "
                f"{speeds.pop() if speeds else 0:g} m/s"))  # fmt: skip
    for ax, key, label in ((axes[0][1], "goal_distance_m", "goal distance, m"),
                           (axes[1][0], "goal_pitch_deg", "goal pitch, deg"),
                           (axes[1][1], *current)):  # fmt: skip
        for ok, colour, name in ((True, "tab:green", "pass"), (False, "tab:red", "fail")):
            sel = [r for r in rows if bool(r["pass"]) == ok and key in r]
            x = [float(r[key]) for r in sel]
            y = [float(r["position_settling_s"]) for r in sel]
            y = [camp.base.get("duration", 0.0) if math.isnan(v) else v for v in y]
            ax.scatter(x, y, s=12, c=colour, label=f"{name} ({len(sel)})")
        ax.set_xlabel(label)
        ax.set_ylabel("position settling, s (never: at the duration)")
        ax.legend()
    fig.suptitle(f"campaign {camp.name}: {sum(bool(r['pass']) for r in rows)} of {len(rows)} "
                 "passed")  # fmt: skip
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)


def write_failures(camp: Campaign, rows: list[dict[str, Any]], folder: Path) -> list[Path]:
    """Per failed run: ``run-NNNNNN.toml`` (the scenario it ran, with a scaled vehicle file
    beside it) and, if it was recorded, ``run-NNNNNN.mcap``."""
    from hil.campaign_run import plant_of

    out: list[Path] = []
    for r in sorted(rows, key=lambda r: int(r["run"])):
        if r["pass"]:
            continue
        folder.mkdir(parents=True, exist_ok=True)
        run = int(r["run"])
        draw = camp.draw(run)
        data = dict(
            draw.scenario,
            name=f"{camp.name}-run-{run:06d}",
            description=f"campaign {camp.name} (seed {camp.seed}), run {run}",
        )
        if draw.plant_scale:
            try:
                _, vdata = plant_of(str(data.get("vehicle", "bluerov2_heavy")), draw.plant_scale,
                                    camp.path)  # fmt: skip
            except ConfigError:
                vdata = None
            if vdata is not None:
                vfile = folder / f"run-{run:06d}-vehicle.toml"
                vfile.write_text(dump_toml(vdata))
                data["vehicle"] = str(vfile.resolve())
        p = folder / f"run-{run:06d}.toml"
        p.write_text(f"# campaign {camp.name}, seed {camp.seed}, run {run}: failed\n"
                     + dump_toml(data))  # fmt: skip
        out.append(p)
        if "_mcap" in r:
            m = folder / f"run-{run:06d}.mcap"
            m.write_bytes(r["_mcap"])
            out.append(m)
    return out
