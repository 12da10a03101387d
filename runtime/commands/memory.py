"""`dynam3d memory inspect map.d3m [--png out.png]`: counts per layer, bounds, fingerprint; optional top-down PNG."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HELP = "inspect a saved memory: counts, bounds, top-down PNG"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", choices=["inspect"], help="inspect: print counts per layer and bounds")
    parser.add_argument("path", type=Path, help="the saved memory (.d3m)")
    parser.add_argument("--png", type=Path, default=None, help="also draw a top-down picture into this PNG")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def main(args: argparse.Namespace) -> int:

    from runtime.atomic_io import check_file_target
    from runtime.memory.persist import MemoryFileError, read_d3m

    if args.png is not None:
        check_file_target(args.png, "PNG file")
    header, arrays = read_d3m(args.path)
    try:
        return _inspect(args, header, arrays)
    except (KeyError, IndexError, ValueError, TypeError) as exc:
        raise MemoryFileError(f"{args.path}: memory arrays are inconsistent ({exc}); the file is damaged") from None


def _inspect(args: argparse.Namespace, header: dict, arrays: dict) -> int:
    import numpy as np

    alive = arrays["store.alive"].astype(bool)
    pos = arrays["store.positions"][alive]
    fp = header.get("fingerprint", {})
    summary = {
        "file": str(args.path),
        "format_version": header.get("version"),
        "profile": fp.get("profile", {}).get("name"),
        "feature_dim": fp.get("feature_dim"),
        "networks": fp.get("networks"),
        "frames": int(arrays["memory.frame_count"][0]),
        "points": int(alive.sum()),
        "slots": int(arrays["store.meta"][0]),
        "instances": int(arrays["instances.alive"].sum()),
        "zones": int(arrays["zones.alive"].sum()),
        "bounds_min_m": [round(float(v), 3) for v in pos.min(axis=0)] if pos.size else None,
        "bounds_max_m": [round(float(v), 3) for v in pos.max(axis=0)] if pos.size else None,
        "path_length_m": round(float(np.linalg.norm(np.diff(arrays["memory.trajectory"], axis=0), axis=1).sum()), 3),
    }
    if args.png is not None:
        from runtime.memory.topdown import render_topdown

        zone_m = fp.get("config", {}).get("zone_size_m", 2.0)
        try:
            summary["png"] = str(render_topdown(arrays, args.png, zone_m=zone_m))
        except OSError as exc:
            from runtime.errors import StorageError

            raise StorageError(f"{args.png}: could not write the PNG ({exc}); check the folder and free space") from exc
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        for k, v in summary.items():
            print(f"{k:>15}: {v}")
    return 0
