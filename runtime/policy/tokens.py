"""The 3D-VLM's input tokens from the build's ONNX heads (reference §7.2, Appendix A step 8).

patch tokens  = vlm_vision(pixel_values) + patch_position_head([x_cam, y_cam, z_cam, sin, cos, s])   [576, H]
instance tok. = instance_head(feature, agent-frame xyz)                                               [Ni, H]
zone tokens   = zone_head(feature, agent-frame xyz)                                                    [Nz, H]

in that order in the prompt (POL:452-456). `embed_tokens` is the text-embedding table the prompt's ids are looked up
in.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from runtime.errors import ConfigError

N_PATCH = 576  # 24 x 24 cells of one 336 x 336 view


@dataclass
class TokenTimes:
    """Milliseconds spent in each head during one step."""

    vision_ms: float = 0.0
    patch_pos_ms: float = 0.0
    instance_ms: float = 0.0
    zone_ms: float = 0.0

    @property
    def total_ms(self) -> float:
        return self.vision_ms + self.patch_pos_ms + self.instance_ms + self.zone_ms


def _f32(a: np.ndarray, shape_tail: tuple[int, ...], what: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float32)
    if a.ndim != len(shape_tail) + 1 or tuple(a.shape[1:]) != shape_tail:
        raise ConfigError(f"{what} must have shape [N, {', '.join(map(str, shape_tail))}], got {list(a.shape)}")
    if not np.all(np.isfinite(a)):
        raise ConfigError(f"{what} contains NaN or inf; drop those rows before the policy")
    return np.ascontiguousarray(a)


class TokenEncoder:
    """Runs the token heads of a build. `sessions` has `.session(name) -> InferenceSession` (a SessionFactory)."""

    def __init__(self, sessions, hidden_size: int, feature_dim: int) -> None:
        self.sessions = sessions
        self.hidden_size = hidden_size
        self.feature_dim = feature_dim
        self.times = TokenTimes()

    def patch_tokens(self, pixel_values: np.ndarray, patch_pos: np.ndarray) -> np.ndarray:
        """[576, H] patch tokens of the current view: LLaVA image tokens + the 6-d position code."""
        img, code = self.patch_token_parts(pixel_values, patch_pos)
        return np.add(img, code, out=img) if img.flags.writeable else img + code  # the output is ours: no new buffer

    def patch_token_parts(self, pixel_values: np.ndarray, patch_pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The two [576, H] terms of the patch tokens, (image tokens, position code), for a caller that adds them
        where the tokens go (`assemble_embeds` writes the sum straight into the prompt: one pass, not two)."""
        pv = np.asarray(pixel_values, dtype=np.float32)
        if pv.ndim == 3:
            pv = pv[None]
        if pv.shape != (1, 3, 336, 336):
            raise ConfigError(f"pixel_values must be [1, 3, 336, 336] (CLIP-normalised), got {list(pv.shape)}")
        pos = _f32(patch_pos, (6,), "patch_pos")
        if pos.shape[0] != N_PATCH:
            raise ConfigError(f"patch_pos must have {N_PATCH} rows (24x24 cells), got {pos.shape[0]}")
        t0 = time.perf_counter()
        img = self.sessions.session("vlm_vision").run(["patch_embeds"], {"pixel_values": pv})[0][0]
        t1 = time.perf_counter()
        code = self.sessions.session("patch_position_head").run(["embeds"], {"patch_pos": pos})[0]
        t2 = time.perf_counter()
        self.times.vision_ms += (t1 - t0) * 1e3
        self.times.patch_pos_ms += (t2 - t1) * 1e3
        if img.shape != code.shape:
            raise ConfigError(f"vlm_vision gives {list(img.shape)} but patch_position_head {list(code.shape)}; the "
                              "build's heads do not match its vision tower")
        return img, code

    def _head(self, name: str, features: np.ndarray, positions: np.ndarray) -> np.ndarray:
        feats = _f32(features, (self.feature_dim,), f"{name} features")
        pos = _f32(positions, (3,), f"{name} positions")
        if feats.shape[0] != pos.shape[0]:
            raise ConfigError(f"{name}: {feats.shape[0]} features but {pos.shape[0]} positions")
        if feats.shape[0] == 0:
            return np.zeros((0, self.hidden_size), dtype=np.float32)
        return self.sessions.session(name).run(["tokens"], {"features": feats, "positions": pos})[0]

    def instance_tokens(self, features: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """[Ni, H] tokens of instances (feature [Ni, D], agent-frame position [Ni, 3])."""
        t0 = time.perf_counter()
        out = self._head("instance_head", features, positions)
        self.times.instance_ms += (time.perf_counter() - t0) * 1e3
        return out

    def zone_tokens(self, features: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """[Nz, H] tokens of zones (feature [Nz, D], agent-frame position [Nz, 3])."""
        t0 = time.perf_counter()
        out = self._head("zone_head", features, positions)
        self.times.zone_ms += (time.perf_counter() - t0) * 1e3
        return out
