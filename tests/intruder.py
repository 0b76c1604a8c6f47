"""A hostile peer for the hijack tests: ``python -m tests.intruder states|wrenches NS ENDPOINT``.

It behaves as a naive intruder with the project's own tools would: it declares the role tokens of
the part it impersonates (``{ns}/alive/<role>`` and ``{ns}/alive/<role>/<its zid>``), attaches its
own source info, and

- ``states``: publishes plausible states at 200 Hz stamped ``--ahead`` seconds after the newest
  real state it has seen (a later timeline), for ``--seconds``;
- ``wrenches``: answers every real state with its own wrench (``--tau``), for ``--seconds``.

It prints ``ready`` once its tokens and publisher are declared, ``sent N`` at the end.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

from interfaces.keys import Keys, Role
from interfaces.messages import VehicleState, Wrench
from runtime.session import SessionSettings, zenoh_config
from runtime.sources import sample_source, source_info


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("what", choices=("states", "wrenches"))
    p.add_argument("namespace")
    p.add_argument("endpoint")
    p.add_argument("--seconds", type=float, default=3.0)
    p.add_argument("--ahead", type=float, default=5.0)
    p.add_argument("--tau", type=float, nargs=6, default=[77.0, 0, 0, 0, 0, 0])
    args = p.parse_args()
    import zenoh

    keys = Keys(args.namespace)
    role = Role.PLANT if args.what == "states" else Role.CONTROLLER
    out_key = keys.state if args.what == "states" else keys.wrench
    newest = {"stamp": -1}
    own: list[str] = []
    got = threading.Event()
    with zenoh.open(zenoh_config(SessionSettings(connect=(args.endpoint,)))) as s:
        pub = s.declare_publisher(out_key, congestion_control=zenoh.CongestionControl.BLOCK)
        info = source_info(pub)
        own.append(str(s.zid()))
        sent = [0]
        lock = threading.Lock()
        stopped = [False]  # after "sent N" is printed, nothing more is sent

        def on_state(sample: object) -> None:
            if sample_source(sample) in own:
                return
            st = VehicleState.from_bytes(bytes(sample.payload))  # type: ignore[attr-defined]
            newest["stamp"] = max(newest["stamp"], st.stamp_ns)
            got.set()
            if args.what == "wrenches":
                with lock:
                    if stopped[0]:
                        return
                    pub.put(Wrench(stamp_ns=st.stamp_ns, tau=args.tau).to_bytes(), source_info=info)
                    sent[0] += 1

        _sub = s.declare_subscriber(keys.state, on_state)
        _t1 = s.liveliness().declare_token(keys.alive_source(role, s.zid()))
        _t2 = s.liveliness().declare_token(keys.alive(role))
        print("ready", flush=True)
        if not got.wait(30):
            print("no state seen", flush=True)
            return 1
        end = time.monotonic() + args.seconds
        k = 0
        while time.monotonic() < end:
            if args.what == "states":
                stamp = newest["stamp"] + round(args.ahead * 1e9) + k * 5_000_000
                st = VehicleState(stamp_ns=stamp, eta=[3.0, -2.0, 0.5, 1.0, 0.0, 0.0, 0.0],
                                  nu=[0.5, 0.0, 0.0, 0.0, 0.0, 0.0])  # fmt: skip
                pub.put(st.to_bytes(), source_info=info)
                sent[0] += 1
                k += 1
            time.sleep(0.005)
        with lock:
            stopped[0] = True
            print(f"sent {sent[0]}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
