"""Guard scenarios against the simulated firmwares, shared by the tests (which assert) and `bench.bridge` (which
reports): an exception injected into a control tick, and a stop landing during a motion's admission."""

from __future__ import annotations

import math
import threading
import time

from tests.bridge_scenarios.scenarios import _in_background, _wait_moving, rig


class InjectedFault(RuntimeError):
    """The exception the fault injection raises inside a control tick."""


def _commands_after(sim, t: float) -> list[tuple[float, float, float]]:
    return [c for c in list(sim.commands) if c[0] > t]


def tick_exception(backend: str = "agilex") -> dict:
    """Mid-forward, the next control tick raises. Returns the motion result, ms from the raise to the first zero the
    simulated base received, and how many non-zero commands it received after the raise."""
    sim, base = rig(backend)
    try:
        pool, fut = _in_background(lambda: base.forward(1.5))
        _wait_moving(sim)
        raised: dict = {}
        original = base._tick

        def faulty_tick(*args, **kwargs):
            if "t" not in raised:
                raised["t"] = time.monotonic()
                raise InjectedFault("injected into a control tick")
            return original(*args, **kwargs)

        base._tick = faulty_tick
        out = fut.result(timeout=10)
        pool.shutdown()
        time.sleep(0.2)
        after = _commands_after(sim, raised["t"])
        zeros = [t for t, v, w in after if v == 0.0 and w == 0.0]
        return {
            "result": out["result"],
            "zero_ms": (zeros[0] - raised["t"]) * 1000 if zeros else math.inf,
            "nonzero_after": sum(1 for _, v, w in after if v != 0.0 or w != 0.0),
            "true_velocity": sim.true_velocity(),
            "latched": base.status().latched,
            "thread_alive": base._thread is not None and base._thread.is_alive(),
        }
    finally:
        base.close()
        sim.stop()


def stop_during_admission(backend: str = "agilex", how: str = "stop") -> dict:
    """`stop()` (or the signal-safe `request_stop()`) lands after forward()'s latch check, before the job is
    installed, as a signal handler in the caller's thread would. Returns the result and what reached the base."""
    sim, base = rig(backend)
    try:
        x0 = sim.true_pose()[0]
        t0 = time.monotonic()
        original = base._preempt_locked
        fired = threading.Event()

        def preempt_then_stop(*args, **kwargs):
            if not fired.is_set():
                fired.set()
                base.stop() if how == "stop" else base.request_stop()
            return original(*args, **kwargs)

        base._preempt_locked = preempt_then_stop
        result = base.forward(0.5)
        time.sleep(0.3)
        after = _commands_after(sim, t0)
        return {
            "result": result,
            "fired": fired.is_set(),
            "nonzero_after": sum(1 for _, v, w in after if v != 0.0 or w != 0.0),
            "moved_m": abs(sim.true_pose()[0] - x0),
            "latched": base.status().latched,
        }
    finally:
        base.close()
        sim.stop()
