"""`make demo-remote`: the closed-loop sim demo with the workstation and the robot as two processes on 127.0.0.1.

A `dynam3d serve` process (perception, memory, policy) and a `dynam3d run --remote --source sim` process (the sim
world, the AgileX simulated firmware on a virtual CAN bus, the safety gate, the run folder) talk over Zenoh on a free
loopback port with scouting off. The robot's exit code is the demo's.

    python -m tools.demo_remote [--build build/demo] [--max-steps N]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from tools.serve_process import REPO, ServeProcess, free_port

ROBOT_ID = "sim-scout-mini"  # the name in runtime/config/robots/sim.toml, the robot id by default


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--build", default="build/demo")
    parser.add_argument("--max-steps", type=int, default=None)
    parser.add_argument("--memory-dir", default="runs/remote-memory", help="the server's memory folder")
    args = parser.parse_args(argv)
    with ServeProcess(Path(args.build), free_port(), Path(args.memory_dir), ROBOT_ID) as server:
        print(f"demo-remote: server up at {server.endpoint} (log below after the episode)", flush=True)
        cmd = [sys.executable, "-m", "runtime.cli", "run", "--remote", server.endpoint, "--robot", "sim",
               "--source", "sim"]
        if args.max_steps:
            cmd += ["--max-steps", str(args.max_steps)]
        rc = subprocess.call(cmd, cwd=REPO)
    print("\nserver log (tail):\n" + "".join(server.lines[-8:]), flush=True)
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
