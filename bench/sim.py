"""Sim render benchmark -> bench/results/sim.json: `sim.benchmark.run` (ms per frame of the full scene against the
same rooms with no objects, measured in the same run) written with the provenance every bench result carries.

    .venv/bin/python -m bench.sim [--repeats N]
"""

from __future__ import annotations

import argparse
import json

from bench.common import BenchRun

NAME = "sim"
CODE_PATHS = ("bench/sim.py", "sim")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20, help="renders per case (default 20)")
    args = ap.parse_args(argv)
    from sim.benchmark import run as run_sim

    run = BenchRun.start()
    results = run_sim(args.repeats)
    results.pop("host", None)  # the provenance names the machine
    path = run.write(NAME, results, CODE_PATHS, extra_versions=("pybullet",))
    print(json.dumps({k: v for k, v in results.items() if k != "provenance"}, indent=2))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
