"""`run_at_idle_priority`: put the calling thread on otherwise idle CPU only (Linux SCHED_IDLE).

Work done ahead of the loop (decoding the next recorded frame, preparing a camera frame's model input) must never take
a core from the loop's thread or an onnxruntime worker. If that work is not done when the loop needs it, the loop does
it or waits, a core goes idle, and the idle thread runs then: never later than doing it on the loop's thread would.
"""

from __future__ import annotations

import logging
import os

log = logging.getLogger(__name__)


def run_at_idle_priority() -> bool:
    """Switch the calling thread to SCHED_IDLE; False (and normal priority) where the OS does not allow it."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        return True
    except (AttributeError, OSError) as exc:  # not Linux, or a sandbox that forbids it
        log.debug("thread keeps normal CPU priority (%s)", exc)
        return False
