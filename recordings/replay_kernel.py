"""Replay's usual steps compiled: a run of decoded states answered in one call of the law's kernel.

``ControllerLoop.answer`` on a new state of the current timeline, with no scheduled setpoint and
no recorded input due, does four things: dt from the stamps (clamped), the state's quaternion
normalised, one ``dp_service.kernel.law`` step on the estimates and eta_d it carries, and the
bookkeeping. ``answer_run`` does exactly that, in the same order of operations (so bit for bit),
for consecutive states of ``recordings.batch.StateArrays``, and stops at the first state that
needs the loop itself (one that did not decode, an implausible one, a stamp off the timeline, a
scheduled setpoint due) or after the state a recorded input follows; ``recordings.replay`` hands
those to ``ControllerLoop`` as before. A re-sent state (same stamp as the last) is answered with
the last wrench without a step, as ``answer`` answers it.

The loop state S is ``kernel.answer_odometry``'s layout (``dp_service.kernel``): the law's outputs
(Theta_hat+ and tau_d_hat+ are read), then eta_d (unit quaternion) and the squared plausibility
bounds.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

from dp_service import kernel
from dp_service.kernel import ESTIMATES, N_OUT, TAU, law
from runtime import wirekernel

__all__ = ["BY_STAMP", "BY_STEPS", "NO_INPUT", "answer_run", "warm"]

_F64 = npt.NDArray[np.float64]
_I64 = npt.NDArray[np.int64]

NO_INPUT = -1
"""``input_mode`` when no recorded input is pending."""
BY_STAMP, BY_STEPS = 0, 1
"""``input_mode``: the next input may apply by stamp (none has matched yet), or by step count."""


@njit(cache=True)
def answer_run(  # pragma: no cover - compiled
    P: _F64,
    off: _I64,
    S: _F64,
    stamp_ns: _I64,
    eta: _F64,
    nu: _F64,
    valid: npt.NDArray[np.bool_],
    start: int,
    stop: int,
    last_ns: int,
    t0_ns: int,
    steps: int,
    gap_ns: float,
    dt_min: float,
    dt_max: float,
    schedule_t: float,
    input_mode: int,
    input_stamp_ns: int,
    input_steps: int,
    tau: _F64,
    fresh: npt.NDArray[np.bool_],
) -> tuple[int, _F64, int, int, float, float, bool]:
    """Answer states ``start`` .. at most ``stop - 1`` as ``ControllerLoop.answer`` does.

    Args:
        P, off: the controller's kernel parameters (``ControllerConfig._kernel``).
        S: the loop's state before ``start`` (not changed).
        stamp_ns (N,), eta (N, 7), nu (N, 6), valid (N,): the decoded states.
        last_ns, t0_ns, steps: the loop's last answered stamp, its timeline origin (ns) and steps.
        gap_ns, dt_min, dt_max: the timeline's gap bound (ns) and dt's clamp (s).
        schedule_t: when the next scheduled setpoint applies, s on the timeline (inf: none).
        input_mode, input_stamp_ns, input_steps: the next recorded input (``NO_INPUT``: none).
            It may apply after a state stamped ``input_stamp_ns``; and after a state later on
            the timeline (by stamp while no input has matched, ``BY_STAMP``; by the step count
            ``input_steps`` once one has, ``BY_STEPS``). The run stops after such a state.
        tau (N, 6), fresh (N,): written at each new state answered (its wrench, True).

    Returns:
        (next, S+, last stamp, steps, last dt, t_rel of the last new state, last was new):
        ``next`` is the first state not answered.
    """
    S = S.copy()
    d = N_OUT
    last_dt = 0.0
    t_rel = 0.0
    was_fresh = False
    X = np.empty(38)
    i = start
    while i < stop:
        if not valid[i]:
            break
        x, y, z = eta[i, 0], eta[i, 1], eta[i, 2]
        u, v, w, p, q, r = nu[i, 0], nu[i, 1], nu[i, 2], nu[i, 3], nu[i, 4], nu[i, 5]
        if not (x * x + y * y + z * z <= S[d + 7] and u * u + v * v + w * w <= S[d + 8]
                and p * p + q * q + r * r <= S[d + 9]):  # fmt: skip
            break
        stamp = stamp_ns[i]
        if stamp == last_ns:
            was_fresh = False  # a re-sent state: the same wrench, no step
            i += 1
            continue
        jump = stamp - last_ns
        if jump <= 0 or jump > gap_ns:
            break
        tr = (stamp - t0_ns) / 1e9
        if not schedule_t > tr + 1e-9:
            break
        dt = min(max(jump / 1e9, dt_min), dt_max)
        qw, qx, qy, qz = eta[i, 3], eta[i, 4], eta[i, 5], eta[i, 6]
        norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        X[0:18] = S[12:30]
        X[18], X[19], X[20] = x, y, z
        X[21], X[22], X[23], X[24] = qw / norm, qx / norm, qy / norm, qz / norm
        X[25:31] = nu[i]
        X[31:38] = S[d : d + 7]
        o = law(P, off, X, dt)
        S[:d] = o
        tau[i] = o[0:6]
        fresh[i] = True
        last_ns, last_dt, t_rel, was_fresh = stamp, dt, tr, True
        steps += 1
        i += 1
        if input_mode != NO_INPUT and (
            stamp == input_stamp_ns
            or (stamp > input_stamp_ns if input_mode == BY_STAMP else steps > input_steps)
        ):
            break
    return i, S, last_ns, steps, last_dt, t_rel, was_fresh


def warm() -> None:
    """Compile (or load) ``answer_run`` and make sure it steps today's law (see ``_agrees``)."""
    kernel.warm()
    wirekernel.refresh(answer_run, _agrees, "recordings.replay_kernel.answer_run")


def _agrees() -> bool:
    """``answer_run`` over probe states gives what ``kernel.law`` gives step by step: numba's disk
    cache notices changes in this file only, not in the law it calls."""
    P = np.zeros(kernel.P_SIZE + 1)
    P[0:6] = 2.0
    P[6:12] = 1.0
    P[12:18] = 3.0
    P[18:30] = 0.7
    P[30:36] = 0.5
    P[78] = 0.05
    off = np.zeros((1, 2), dtype=np.int64)
    for a in (P, off):
        a.setflags(write=False)
    S = np.zeros(kernel.LOOP_SIZE)
    S[ESTIMATES] = 0.25
    S[N_OUT : N_OUT + 7] = [0.5, -0.2, 1.0, math.cos(0.3), 0.0, math.sin(0.3), 0.0]
    S[N_OUT + 7 : N_OUT + 11] = (1e8, 400.0, 400.0, 1e-3)
    n = 4
    stamps = np.arange(1, n + 1, dtype=np.int64) * 10_000_000
    eta = np.array([[1.0 + k, 2.0, 3.0, 0.9, 0.3, -0.2, math.sqrt(0.06)] for k in range(n)])
    nu = np.array([[0.1, 0.2, 0.3, 0.01, 0.02, 0.03 * k] for k in range(n)])
    tau = np.zeros((n, 6))
    fresh = np.zeros(n, dtype=np.bool_)
    ok = np.ones(n, dtype=np.bool_)
    _, S_run, *_ = answer_run(P, off, S, stamps, eta, nu, ok, 0, n, 0, 0, 0, 1e9, 0.002, 0.05,
                              math.inf, NO_INPUT, 0, 0, tau, fresh)  # fmt: skip
    expected = S
    for k in range(n):
        e = eta[k]
        norm = math.sqrt(e[3] * e[3] + e[4] * e[4] + e[5] * e[5] + e[6] * e[6])
        pose = [e[0], e[1], e[2], e[3] / norm, e[4] / norm, e[5] / norm, e[6] / norm]
        X = np.array([*expected[ESTIMATES].tolist(), *pose, *nu[k], *S[N_OUT : N_OUT + 7]])
        o = law(P, off, X, 0.01)
        if tau[k].tolist() != o[TAU].tolist():
            return False
        expected = np.concatenate([o, expected[N_OUT:]])
    return bool(fresh.all()) and S_run.tolist() == expected.tolist()
