"""The shipped Foxglove layout refers to topics, fields and frames a recording really has."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

LAYOUT = Path(__file__).resolve().parents[2] / "recordings" / "foxglove" / "dp-hil-layout.json"


def _panels(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _panels(node["first"]) + _panels(node["second"])


def _resolve(msg: Any, path: str) -> Any:
    for part in path.split("."):
        m = re.fullmatch(r"(\w+)(?:\[(\d+)\])?", part)
        assert m, part
        msg = getattr(msg, m.group(1))
        if m.group(2) is not None:
            msg = msg[int(m.group(2))]
    return msg


def test_layout_panels_topics_and_fields_exist_in_a_reference_recording(
    reference_files: list[Path], read_mcap: Any
) -> None:
    doc = json.loads(LAYOUT.read_text())
    assert set(_panels(doc["layout"])) == set(doc["configById"])
    d = read_mcap(next(p for p in reference_files if p.stem == "schedule"))
    first = {}
    for topic, _, _, m in d.messages:
        first.setdefault(topic, m)
    n_paths = 0
    for panel, cfg in doc["configById"].items():
        if panel.startswith("Plot!"):
            for p in cfg["paths"]:
                topic, _, field = p["value"].partition(".")
                assert isinstance(_resolve(first[topic], field), float), p["value"]
                n_paths += 1
        elif panel.startswith("RawMessages!"):
            assert cfg["topicPath"] in first
    assert n_paths == 16
    three_d = doc["configById"]["3D!dp-hil-vehicle"]
    # every frame the 3D panel shows is in the recording's transform tree
    frames = {
        (t.header.frame_id, t.child_frame_id)
        for topic in ("/tf", "/tf_static")
        for _, _, m in d.on(topic)
        for t in m.transforms
    }
    assert frames == {
        ("map", "ned"),
        ("base_link_frd", "base_link"),
        ("ned", "base_link_frd"),
        ("ned", "setpoint"),
    }
    shown = {k.removeprefix("frame:") for k in three_d["transforms"]}
    assert shown == {"map", "ned", "base_link_frd", "base_link", "setpoint"}
    assert three_d["followTf"] == "base_link_frd"
    assert (
        "/hil/bluerov2/state" in three_d["topics"] and "/hil/bluerov2/setpoint/scheduled" in first
    )
    # the schedule's five steps appear as the controller applies them
    assert [round(pub / 1e9, 2) for _, pub, _ in d.on("/hil/bluerov2/setpoint/scheduled")] == [
        0.0,
        12.0,
        24.0,
        36.0,
        45.0,
    ]
