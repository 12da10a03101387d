"""The stdin/stdout control channel of a simulated firmware run as its own process (used by the fault tests)."""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from typing import Any


def serve_commands(sim: Any, channel: str, actions: dict[str, Callable[[], None]]) -> int:
    """Print `{"channel": ...}`, then per stdin line run the named injection and reply with the sim's state as JSON.

    `quit` or end of input stops the simulated firmware.
    """
    print(json.dumps({"channel": channel}), flush=True)
    try:
        for line in sys.stdin:
            cmd = line.strip()
            if cmd == "quit":
                break
            if cmd in actions:
                actions[cmd]()
            print(json.dumps(sim.state()), flush=True)
    finally:
        sim.stop()
    return 0
