"""A host process for the freeze scenarios: opens a base and runs motions asked for on stdin, one JSON line out per
request, so a test can SIGSTOP / SIGCONT this process mid-motion (a swap storm, a long GC) many times in a row.

`python -m tests.bridge_scenarios.freeze_host --channel /dev/pts/N --interface slcan` then stdin lines:
`forward METRES`, `turn DEGREES`, `reset`, `status`, `quit`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from firmware_bridge.errors import BridgeError
from firmware_bridge.factory import open_base


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="host side of the freeze scenarios")
    p.add_argument("--backend", default="agilex")
    p.add_argument("--channel", required=True)
    p.add_argument("--interface", default=None)
    p.add_argument("--limits", default="test")
    args = p.parse_args(argv)
    with open_base(args.backend, channel=args.channel, interface=args.interface, limits=args.limits) as base:
        print(json.dumps({"ready": True}), flush=True)
        for line in sys.stdin:
            cmd, *rest = line.split() or [""]
            try:
                if cmd == "quit":
                    break
                if cmd == "forward":
                    out = base.forward(float(rest[0])).as_dict()
                elif cmd == "turn":
                    out = base.turn(math.radians(float(rest[0]))).as_dict()
                elif cmd == "reset":
                    base.reset()
                    out = {"reset": True}
                else:
                    out = {"status": base.status().as_dict()}
            except BridgeError as exc:
                out = {"error": str(exc)}
            print(json.dumps(out, default=str), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
