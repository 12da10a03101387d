"""`dynam3d memory inspect map.d3m` (counts, bounds, background share, top-down PNG), `dynam3d memory view map.d3m`
(the map in rerun's web viewer, or `--rrd`) and `dynam3d memory eval REC` (quality against ground-truth masks and
object boxes: docs/memory-quality.md)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from runtime.errors import Dynam3DError

HELP = "inspect or view a saved memory, or evaluate one (or a build) against a recording's ground truth"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from runtime.commands.arg_types import positive_int

    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    formatter = parser.formatter_class
    ins = sub.add_parser("inspect", help="counts per layer, bounds, background share and fingerprint of a .d3m",
                         description="Counts per layer, bounds, background share and network fingerprint of a saved "
                                     "memory; a top-down picture with --png.", formatter_class=formatter)
    ins.add_argument("path", type=Path, help="the saved memory (.d3m)")
    vw = sub.add_parser("view", help="a saved memory in rerun's web viewer (or a .rrd file with --rrd)",
                        description="Serve a saved memory in rerun's web viewer on 127.0.0.1 (points by instance, "
                                    "instance boxes with ids, zones, the top-down map) until Ctrl-C, or write it to a "
                                    "rerun file with --rrd.", formatter_class=formatter)
    vw.add_argument("path", type=Path, help="the saved memory (.d3m)")
    vw.add_argument("--rrd", type=Path, default=None, help="write the view to this rerun file instead of serving it")
    vw.add_argument("--port", type=positive_int, default=9090,
                    help="web viewer port (TCP port; the stream takes PORT+1); served until Ctrl-C")
    vw.add_argument("--viz-bind", default="127.0.0.1",
                    help="address the view listens on (127.0.0.1: this machine only; the view has no authentication)")
    vw.add_argument("--json", action="store_true", help="print the summary as JSON")
    vw.set_defaults(png=None)
    ev = sub.add_parser("eval", help="memory quality against a recording's ground truth (docs/memory-quality.md)",
                        description="Purity, coverage and the rest against the recording's ground-truth masks and "
                                    "object boxes, for a saved memory (--memory) or one built now (--build).",
                        formatter_class=formatter)
    ev.add_argument("path", type=Path, help="the recording with ground-truth masks (.mcap or TUM folder)")
    ev.add_argument("--memory", type=Path, default=None, help="eval a saved memory (.d3m) built from the recording")
    ev.add_argument("--build", type=Path, default=None, help="or build one from the recording with this build")
    ev.add_argument("--masks", choices=["auto", "gt"], default="auto",
                    help="with --build: segments from the build's segmenter (auto) or the ground-truth masks (gt)")
    ev.add_argument("--compat", default=None, help="with --build: must be the build's compat profile (a check)")
    ev.add_argument("--providers", default="cpu",
                    help="with --build: onnxruntime providers in order of preference, comma separated: cpu, cuda, "
                         "tensorrt")
    ev.add_argument("--objects", type=Path, default=None,
                    help="JSON with object boxes and scene changes (docs/memory-quality.md)")
    ev.add_argument("--stride", type=positive_int, default=1, help="use every N-th frame (frames; as explore did)")
    ev.add_argument("--max-frames", type=positive_int, default=None,
                    help="stop after this many frames (as explore did; default: all)")
    ev.add_argument("--out", type=Path, default=None, help="write the eval report JSON here")
    for p in (ins, ev):
        p.add_argument("--png", type=Path, default=None, help="also draw a top-down picture into this PNG")
        p.add_argument("--json", action="store_true", help="print the summary as JSON")
        p.add_argument("--force", action="store_true", help="overwrite an existing --png (and --out) file")


def main(args: argparse.Namespace) -> int:
    if args.action == "view":
        from runtime.commands.memory_view import view

        summary = view(args)
    else:
        summary = inspect(args) if args.action == "inspect" else evaluate(args)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        for k, v in summary.items():
            print(f"{k:>24}: {v}")
    return 0


def inspect(args: argparse.Namespace) -> dict:
    from runtime.atomic_io import check_file_target
    from runtime.memory.persist import MemoryFileError, read_d3m

    if args.png is not None:
        check_file_target(args.png, "PNG file")
        _refuse_overwrite(args.png, "--png", args.force)
    header, arrays = read_d3m(args.path)
    try:
        return _inspect(args, header, arrays)
    except (KeyError, IndexError, ValueError, TypeError) as exc:
        raise MemoryFileError(f"{args.path}: memory arrays are inconsistent ({exc}); the file is damaged: restore "
                              f"a copy or build the map again with `dynam3d explore`") from None


def _inspect(args: argparse.Namespace, header: dict, arrays: dict) -> dict:
    import numpy as np

    alive = arrays["store.alive"].astype(bool)
    pos = arrays["store.positions"][alive]
    fp = header.get("fingerprint", {})
    background = arrays.get("store.background")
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
        "background_share": (round(float(background[alive].mean()), 4) if background is not None and alive.any()
                             else None),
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
    return summary


def _refuse_overwrite(path: Path | None, flag: str, force: bool) -> None:
    """An existing output file is replaced only with --force."""
    if path is not None and path.exists() and not force:
        raise Dynam3DError(f"{flag} {path} exists; pass --force to overwrite it, or give another path")


def _truth(path: Path | None):
    from runtime.memory.evaluation import SceneTruth

    if path is None:
        return None
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise Dynam3DError(f"--objects {path}: not a readable JSON file ({exc}); fix the JSON or give the objects "
                           f"file written with the recording") from None
    return SceneTruth.from_json(data, str(path))


def evaluate(args: argparse.Namespace) -> dict:
    from runtime.memory.eval_run import posed_frames, run_and_score, score_saved, write_labelled_topdown
    from runtime.memory.evaluation import light_state
    from runtime.sources import open_recording

    if (args.memory is None) == (args.build is None):
        raise Dynam3DError("memory eval needs exactly one of --memory MAP.d3m or --build BUILD; give one of them")
    for path, flag in ((args.png, "--png"), (args.out, "--out")):
        _refuse_overwrite(path, flag, args.force)
    truth = _truth(args.objects)
    with open_recording(args.path) as source:
        frames = posed_frames(source, args.stride, args.max_frames)
    if args.memory is not None:
        from runtime.memory.evaluation import match_frames
        from runtime.memory.persist import read_d3m

        header, st = read_d3m(args.memory)
        match_frames(st, frames)
        report = {"memory": str(args.memory), "profile": header.get("fingerprint", {}).get("profile", {}).get("name"),
                  **score_saved(st, frames, truth)}
    else:
        report, mem = _run_build(args, frames, truth, run_and_score)
        st = light_state(mem)
    report = {"recording": str(args.path), "frames": len(frames), **report}
    if args.png is not None:
        report["png"] = str(write_labelled_topdown(st, frames, truth, args.png))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2))
    return report


def _run_build(args: argparse.Namespace, frames: list, truth, run_and_score) -> tuple[dict, object]:
    from runtime.artifacts.manifest import load_build
    from runtime.artifacts.sessions import SessionFactory
    from runtime.compat import announce_compat, compat_origin, get_compat
    from runtime.memory import MemoryConfig
    from runtime.memory.onnx_networks import OnnxMemoryNetworks
    from runtime.perception.gt_masks import gt_segments
    from runtime.perception.stage import Perception

    build = load_build(args.build)
    profile = get_compat(args.compat or build.compat)
    announce_compat(profile, compat_origin(args.compat, build.weights_source))
    sessions = SessionFactory(build, providers=[p.strip() for p in args.providers.split(",") if p.strip()])
    nets = OnnxMemoryNetworks.from_build(build, sessions)
    feats, segs = [], []
    with Perception(sessions, profile) as perception:
        for frame in frames:
            result = perception(frame)
            feats.append(result.patch_features)
            segs.append(gt_segments(frame) if args.masks == "gt" else result.segments)
    report, mem = run_and_score(frames, feats, segs, nets, profile, truth,
                                MemoryConfig(feature_dim=build.feature_dim))
    return {"build": str(args.build), "masks": args.masks, **report}, mem
