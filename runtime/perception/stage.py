"""The perception stage of a step: Frame -> CLIP patch features, the 24x24 segment map and the vision-tower input.

CLIP (`memory_clip`, the compat profile picks `ln_post` or not, §11 row 6) runs on the calling thread while the
segmenter (FastSAM when the build has it, else the weight-free depth+colour segmenter) runs on a worker thread:
onnxruntime and OpenCV release the GIL, so neither waits for the other. The LLaVA tower (`vlm_vision`) is a second
ViT pass on the same pixel values (§8.4): the policy runs it from `vision_pixel_values`.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from runtime.artifacts.sessions import SessionFactory
from runtime.compat import CompatProfile
from runtime.errors import FrameError
from runtime.frames.frame import Frame
from runtime.geometry.crop import CropGeometry
from runtime.half import to_float16
from runtime.perception import fastsam
from runtime.perception.clip_input import GRID, make_clip_input, prepare_clip_input, prepared_clip_input
from runtime.perception.preprocess import fastsam_input
from runtime.perception.segmenter import DepthColorSegmenter

log = logging.getLogger(__name__)


@dataclass
class PerceptionResult:
    """What memory and policy read from one frame."""

    patch_features: np.ndarray  # [24, 24, D] float16, cell (r, c) = CLIP token 24 r + c
    segments: np.ndarray  # [24, 24] int32 labels 0..K-1
    vision_pixel_values: np.ndarray  # [1, 3, 336, 336] float32, input of `vlm_vision`
    geometry: CropGeometry
    segment_source: str  # "fastsam" or "depth_color"
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def num_segments(self) -> int:
        return int(self.segments.max()) + 1


class Perception:
    """Runs the perception models of a build on frames; `overlap=False` runs everything sequentially (for the bench)."""

    def __init__(
        self,
        sessions: SessionFactory,
        profile: CompatProfile,
        segmenter: Any | None = None,
        use_fastsam: bool | None = None,
        overlap: bool = True,
    ) -> None:
        self.sessions = sessions
        self.compat = profile
        build = sessions.build
        self.use_fastsam = build.has("fastsam") if use_fastsam is None else bool(use_fastsam)
        self.segmenter = segmenter or DepthColorSegmenter()
        self.overlap = overlap
        self.clip_output = "patch_features_ln_post" if profile.clip_ln_post else "patch_features_no_ln"
        self._clip = sessions.session("memory_clip")
        self._fastsam = sessions.session("fastsam") if self.use_fastsam else None
        self._fastsam_size = 576
        if self._fastsam is not None:
            s = self._fastsam.get_inputs()[0].shape[2]
            self._fastsam_size = s if isinstance(s, int) and s > 0 else 576
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="perception") if overlap else None

    def _segment(self, frame: Frame, crop: np.ndarray, geometry: CropGeometry) -> tuple[np.ndarray, float]:
        t0 = time.perf_counter()
        if self._fastsam is not None:
            x, lb = fastsam_input(crop, self._fastsam_size, bgr=self.compat.fastsam_bgr)
            out0, out1 = self._fastsam.run(["output0", "output1"], {"images": x})
            grid = fastsam.segment_grid(fastsam.postprocess(out0, out1, lb), GRID)
        else:
            grid = self.segmenter.cells(frame.rgb, frame.depth_m, geometry, frame.K)
        return grid, (time.perf_counter() - t0) * 1e3

    @staticmethod
    def prepare(frame: Frame) -> Frame:
        """Make the frame's CLIP input ahead of its step (for a reader thread; see `clip_input`)."""
        return prepare_clip_input(frame)

    def __call__(self, frame: Frame) -> PerceptionResult:
        t0 = time.perf_counter()
        made = prepared_clip_input(frame) or make_clip_input(frame.rgb)
        geometry, crop, pixel_values = made.geometry, made.crop, made.pixel_values
        t_pre = time.perf_counter()
        seg_f: Future | None = None
        if self._pool is not None:
            seg_f = self._pool.submit(self._segment, frame, crop, geometry)
        (feats,) = self._clip.run([self.clip_output], {"pixel_values": pixel_values})
        clip_ms = (time.perf_counter() - t_pre) * 1e3
        segments, seg_ms = seg_f.result() if seg_f is not None else self._segment(frame, crop, geometry)
        if feats.shape[:2] != (1, GRID * GRID):
            raise FrameError(f"memory_clip returned {feats.shape}; expected [1, {GRID * GRID}, D]")
        result = PerceptionResult(
            patch_features=to_float16(feats[0].reshape(GRID, GRID, -1)),
            segments=segments,
            vision_pixel_values=pixel_values,
            geometry=geometry,
            segment_source="fastsam" if self._fastsam is not None else getattr(self.segmenter, "name", "custom"),
        )
        result.timings_ms = {
            "preprocess": (t_pre - t0) * 1e3,
            "clip": clip_ms,
            "segment": seg_ms,
            "total": (time.perf_counter() - t0) * 1e3,
        }
        return result

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __enter__(self) -> Perception:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
