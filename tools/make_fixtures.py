"""Regenerate the recorded fixtures in tests/data with the product's own `record` and `export-tum` commands.

`python -m tools.make_fixtures --out tests/data` (what `make fixtures` runs) records the static and dynamic sim
scenarios
at 320x240 into MCAP, converts each into a TUM folder and removes the MCAP.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from runtime.cli import main as dynam3d

SCENARIOS = {"static": 40, "dynamic": 40}


def make(out: Path, width: int = 320, height: int = 240, seed: int = 0) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        for name, frames in SCENARIOS.items():
            mcap = Path(tmp) / f"{name}.mcap"
            rc = dynam3d(["record", "--source", "sim", "--scenario", name, "--frames", str(frames), "--seed", str(seed),
                          "--width", str(width), "--height", str(height), "--out", str(mcap)])
            if rc:
                raise SystemExit(rc)
            rc = dynam3d(["export-tum", str(mcap), "--out", str(out / name), "--force"])
            if rc:
                raise SystemExit(rc)


def cli(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.make_fixtures", description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("tests/data"), help="folder for static/ and dynamic/")
    parser.add_argument("--width", type=int, default=320, help="image width")
    parser.add_argument("--height", type=int, default=240, help="image height")
    parser.add_argument("--seed", type=int, default=0, help="sim layout seed")
    args = parser.parse_args(argv)
    make(args.out, args.width, args.height, args.seed)
    return 0


if __name__ == "__main__":
    sys.exit(cli())
