"""Record the structure test's decisions on the fixtures -> tests/data/background/decisions.npz.

Every call the memory makes to `background_segments` while it maps the recorded fixtures (tests/data/static and
dynamic with ground-truth segments and with the weight-free segmenter's, the synthetic room of the background tests,
the memory bench's sequence; both compat profiles) is captured with its inputs, the per-segment decisions and the
per-point structure masks, plus hand-made point sets (noisy planes, L-shaped corners, random clouds, tiny sets).
tests/test_memory_background_record.py feeds the recorded inputs to the current code and asserts the same outputs.

The committed file was made with the per-segment, per-hypothesis implementation (before the vectorised pass);
re-running this tool with the current code records what the current code decides, which tests nothing:

    .venv/bin/python -m tools.record_background_decisions --out tests/data/background/decisions.npz
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

import runtime.memory.memory as memory_module
from runtime.memory import Memory, MemoryConfig
from runtime.memory.background import background_segments, structure_mask

CALLS: list[dict] = []


def _recording(point_sets, dz, cam_z_world, floor_z_m, *args, **kwargs):
    out = background_segments(point_sets, dz, cam_z_world, floor_z_m, *args, **kwargs)
    masks = []
    for pts in point_sets:
        pw = np.asarray(pts, np.float64).copy()
        pw[:, 2] += dz
        masks.append(structure_mask(pw, cam_z_world, floor_z_m) if len(pts) else np.zeros(0, bool))
    CALLS.append({"sets": [np.asarray(p, np.float32).copy() for p in point_sets], "dz": dz, "cam_z": cam_z_world,
                  "floor_z": floor_z_m, "decisions": out.copy(), "masks": masks})
    return out


def _run(frames, features, segments, profile: str, d: int, networks) -> None:
    mem = Memory(networks, profile, MemoryConfig(feature_dim=d))
    for frame, f, s in zip(frames, features, segments):
        mem.update(frame, f, s)


def record_tum(networks_cls) -> None:
    from runtime.geometry.crop import CropGeometry
    from runtime.perception.gt_masks import gt_segments
    from runtime.perception.segmenter import DepthColorSegmenter
    from runtime.sources.tum import TumFolder

    d = 32
    seg = DepthColorSegmenter()
    for name in ("static", "dynamic"):
        src = TumFolder(Path("tests/data") / name)
        frames = [f for i, f in enumerate(src) if f.T_world_cam is not None and i % 2 == 0]
        src.close()
        geo = CropGeometry.for_image(frames[0].width, frames[0].height, grid=24)
        for kind in ("gt", "segmenter"):
            if kind == "gt":
                segs = [gt_segments(f) for f in frames]
            else:
                segs = [seg.cells(f.rgb, f.depth_m, geo, f.K).astype(np.int64) for f in frames]
            feats = [np.eye(d, dtype=np.float32)[(s.reshape(-1) % d)] for s in segs]
            for profile in ("paper", "reference"):
                _run(frames, feats, segs, profile, d, networks_cls(d))


def record_room(networks_cls) -> None:
    from tests.test_memory_support import cell_labels, make_frame, onehot_features, pose_looking, room_boxes

    d = 32
    frames, feats, segs = [], [], []
    for i in range(8):
        T = pose_looking(0, 0, 1.0, yaw=math.pi / 4 + math.pi / 4 * i, pitch_down=0.35)
        frame = make_frame(room_boxes(), T, i)
        labels = cell_labels(frame)
        frames.append(frame)
        segs.append(labels)
        feats.append(onehot_features(labels, d))
    for profile in ("paper", "reference"):
        _run(frames, feats, segs, profile, d, networks_cls(d))


def record_bench() -> None:
    from bench.memory import StubNetworks, sequence

    seq = sequence(12)
    for profile in ("paper", "reference"):
        mem = Memory(StubNetworks(), profile, MemoryConfig(feature_dim=768))
        for frame, f, s in seq:
            mem.update(frame, f, s)


def record_made() -> None:
    """Point sets built to reach each branch: two walls (second RANSAC round), small sets, clutter."""
    rng = np.random.default_rng(7)
    for _ in range(60):
        sets = []
        for _ in range(int(rng.integers(1, 8))):
            kind = int(rng.integers(0, 6))
            n = int(rng.integers(0, 300)) if kind else int(rng.integers(0, 9))
            if kind <= 1:  # random clutter (or a tiny set)
                p = rng.uniform([-2, -2, 0.1], [2, 2, 2.0], (n, 3))
            elif kind == 2:  # one noisy vertical plane of random extent
                a = rng.uniform(0, math.pi)
                s = rng.uniform(0, rng.uniform(0.5, 3.0), n)
                p = np.stack([s * math.cos(a), s * math.sin(a), rng.uniform(0.1, rng.uniform(0.5, 2.6), n)], 1)
                p[:, :2] += rng.normal(0, 0.02, (n, 2))
            elif kind == 3:  # a corner: two planes
                s = rng.uniform(0, 2.0, n)
                z = rng.uniform(0.1, 2.4, n)
                first = rng.random(n) < 0.5
                p = np.stack([np.where(first, s, 0.0), np.where(first, 0.0, s), z], 1) + rng.normal(0, 0.01, (n, 3))
            elif kind == 4:  # floor and ceiling bands with clutter
                p = rng.uniform([-2, -2, -0.05], [2, 2, 2.6], (n, 3))
            else:  # plane plus clutter near the share threshold
                m = n // 2
                s = rng.uniform(0, 2.0, m)
                wall = np.stack([s, np.full(m, 1.0), rng.uniform(0.1, 2.2, m)], 1)
                p = np.vstack([wall, rng.uniform([-1, -1, 0.2], [1, 0.5, 1.5], (n - m, 3))])
            sets.append(p.astype(np.float32))
        dz = float(rng.choice([0.0, 1.2]))
        sets = [s - np.array([0, 0, dz], np.float32) for s in sets]
        memory_module.background_segments(sets, dz, 1.2 + float(rng.uniform(-0.3, 0.3)), 0.0)


def save(out: Path) -> None:
    arrays: dict[str, np.ndarray] = {}
    lengths, calls = [], []
    pts, decisions, masks = [], [], []
    for c in CALLS:
        calls.append([len(c["sets"]), c["dz"], c["cam_z"], c["floor_z"]])
        for s, m in zip(c["sets"], c["masks"]):
            lengths.append(len(s))
            pts.append(s.reshape(-1, 3))
            masks.append(m)
        decisions.append(c["decisions"])
    arrays["calls"] = np.array(calls, np.float64)  # per call: number of segments, dz, cam_z_world, floor_z_m
    arrays["lengths"] = np.array(lengths, np.int64)  # per segment: its number of points
    arrays["points"] = np.concatenate(pts).astype(np.float32)  # memory-frame positions, segments in order
    arrays["decisions"] = np.concatenate(decisions).astype(bool)  # per segment
    arrays["masks"] = np.concatenate(masks).astype(bool)  # per point: floor / ceiling / wall
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **arrays)
    print(f"{out}: {len(CALLS)} calls, {len(lengths)} segments ({int(arrays['decisions'].sum())} background), "
          f"{arrays['points'].shape[0]} points")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("tests/data/background/decisions.npz"))
    args = ap.parse_args(argv)
    from tests.test_memory_support import OracleNetworks

    memory_module.background_segments = _recording
    record_tum(OracleNetworks)
    record_room(OracleNetworks)
    record_bench()
    record_made()
    save(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
