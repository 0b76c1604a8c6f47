"""Run a service with its Zenoh callbacks under cProfile, in place (``bench_hil_loop --profile``).

``python bench/profile_service.py OUT.prof plant_service|dp_service|bridge ARGS...`` runs the
service as ``python -m`` would, with the callbacks that carry its loop (plant-service's
``_on_wrench``, dp-service's ``_on_state``, mavlink-bridge's ``_on_wrench``) each profiled on the
thread it runs on; at exit the stats of every call are written to OUT.prof (read it with
``pstats``).
"""

from __future__ import annotations

import atexit
import cProfile
import functools
import runpy
import sys
import threading
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

CALLBACKS = {"plant_service": ("plant_service.service", "PlantService", "_on_wrench"),
             "dp_service": ("dp_service.service", "DpService", "_on_state"),
             "bridge": ("bridge.service", "BridgeService", "_on_wrench")}  # fmt: skip


def main() -> None:
    out, module, *args = sys.argv[1:]
    mod_name, cls_name, meth = CALLBACKS[module]
    mod = __import__(mod_name, fromlist=[cls_name])
    cls = getattr(mod, cls_name)
    inner = getattr(cls, meth)
    profiles: list[cProfile.Profile] = []
    local = threading.local()

    @functools.wraps(inner)
    def profiled(self: Any, sample: Any) -> None:
        prof = getattr(local, "prof", None)
        if prof is None:
            prof = local.prof = cProfile.Profile()
            profiles.append(prof)
        prof.enable()
        try:
            inner(self, sample)
        finally:
            prof.disable()

    setattr(cls, meth, profiled)

    def dump() -> None:
        import pstats

        if profiles:
            stats = pstats.Stats(profiles[0])
            for p in profiles[1:]:
                stats.add(p)
            stats.dump_stats(out)

    atexit.register(dump)
    sys.argv = [module, *args]
    runpy.run_module(module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
