"""scripts/check_layers.py: the import contracts hold on the tree, and a broken one is named."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "check_layers.py"


def _module() -> ModuleType:
    spec = importlib.util.spec_from_file_location("check_layers", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_tree_keeps_every_contract() -> None:
    out = subprocess.run([sys.executable, str(SCRIPT)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "contracts hold" in out.stdout


def test_a_broken_contract_is_named_with_file_and_line(tmp_path: Path) -> None:
    for package in _module().PROJECT:
        (tmp_path / package).mkdir()
    (tmp_path / "interfaces" / "keys.py").write_text("import numpy\nfrom hil.run import x\n")
    (tmp_path / "interfaces" / "cdr.py").write_text("from interfaces import x\nimport runtime\n")
    (tmp_path / "physics" / "t200.py").write_text(
        "from interfaces.arrays import Vec\nfrom runtime.cli import x\n"
    )
    (tmp_path / "physics" / "link.py").write_text("def f():\n    from recordings import tf\n")
    (tmp_path / "runtime" / "cli.py").write_text("from interfaces import x\nimport physics.t200\n")
    (tmp_path / "runtime" / "session.py").write_text("import zenoh\nfrom dp_service import loop\n")
    (tmp_path / "dp_service" / "loop.py").write_text("def f():\n    import plant_service.model\n")
    (tmp_path / "recordings" / "r.py").write_text("from recordings import tf\nimport hil\n")
    (tmp_path / "bridge" / "b.py").write_text("from . import dp_service\n")  # relative: its own
    (tmp_path / "hil" / "h.py").write_text("import runtime, physics, bridge, recordings\n")
    found = _module().violations(tmp_path)
    assert found == [
        "interfaces/cdr.py:2: interfaces imports runtime (the contract package imports nothing of "
        "the project)",
        "interfaces/keys.py:2: interfaces imports hil (the contract package imports nothing of "
        "the project)",
        "physics/link.py:2: physics imports recordings (physics imports only interfaces)",
        "physics/t200.py:2: physics imports runtime (physics imports only interfaces)",
        "runtime/cli.py:2: runtime imports physics (runtime imports only interfaces)",
        "runtime/session.py:2: runtime imports dp_service (runtime imports only interfaces)",
        "dp_service/loop.py:2: dp_service imports plant_service (dp_service, plant_service and "
        "bridge never import each other)",
        "recordings/r.py:2: recordings imports hil (recordings never imports hil)",
    ]
