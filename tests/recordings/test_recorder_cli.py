"""recordings.recorder_cli: the recorder's flags become its RecorderConfig; the recorder's
process priority (recordings.priority) is lowered per thread."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from interfaces.keys import DEFAULT_NAMESPACE
from recordings.recorder_cli import build_parser, config_from_args


def test_flags_to_config(tmp_path: Path) -> None:
    args = build_parser().parse_args(["-o", str(tmp_path / "r.mcap"), "--scenario", "pitch90",
                                      "--nice", "10", "--receive-nice", "4", "--sim-time",
                                      "--meta", "who=test"])  # fmt: skip
    cfg = config_from_args(args)
    assert cfg.output == tmp_path / "r.mcap"
    assert cfg.keys.namespace == DEFAULT_NAMESPACE
    assert cfg.writer_nice == 6 and cfg.sim_time
    assert cfg.schedule and cfg.schedule[0].t == 0.0
    with pytest.raises(ValueError, match="--meta: expected KEY=VALUE"):
        config_from_args(build_parser().parse_args(["--meta", "novalue"]))


def test_lower_priority_makes_every_thread_nicer() -> None:
    code = ("import os, threading\n"
            "from recordings.priority import lower_priority\n"
            "before = os.getpriority(os.PRIO_PROCESS, 0)\n"
            "lower_priority(3)\n"
            "print(os.getpriority(os.PRIO_PROCESS, 0) - before)\n")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).parents[2], env={**os.environ},
                         timeout=60)  # fmt: skip
    assert int(out.stdout) == min(3, 19 - os.getpriority(os.PRIO_PROCESS, 0))
