"""Frames and decisions as messages: colour as JPEG (quality configurable), depth lossless (uint16 raw units, zstd).

Depth goes as the integer units of the frame's `depth_scale_m` (the sensor's own units), so a D435 or a recording
arrives bit-identical; a float depth that is not a whole number of units (a renderer's) is rounded to one unit.
The pose (`T_world_cam`, `T_world_base`), intrinsics and stamp travel in the JSON header.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import zstandard

from runtime.errors import ConfigError
from runtime.frames import Frame
from runtime.frames.depth_units import depth_m_to_raw, raw_to_depth_m
from runtime.policy.actions import Action
from runtime.remote.schema import DECISION, FRAME, SCHEMA_VERSION, Message, RemoteError, pack

ZSTD_LEVEL = 1  # depth compresses ~3x at level 1; higher levels cost milliseconds for a few percent
_ZSTD_C = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
_ZSTD_D = zstandard.ZstdDecompressor()


def check_jpeg_quality(quality: int, where: str = "[remote] jpeg_quality") -> int:
    """The quality as an int in 1..100, else a `ConfigError` naming `where`."""
    if isinstance(quality, bool) or not isinstance(quality, int) or not 1 <= quality <= 100:
        raise ConfigError(f"{where} must be a whole number from 1 to 100, got {quality!r}")
    return quality


def _matrix(value: np.ndarray | None) -> list | None:
    return None if value is None else np.asarray(value, dtype=np.float64).tolist()


PREPARED_KEY = "remote_blobs"


def frame_blobs(frame: Frame, jpeg_quality: int = 90) -> dict[str, bytes]:
    """The frame's colour as JPEG and its depth as zstd'd uint16 raw units: the heavy part of a FRAME message."""
    ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_JPEG_QUALITY, check_jpeg_quality(jpeg_quality)])
    if not ok:
        raise RemoteError(f"JPEG encoding of frame {frame.index} failed")
    raw = depth_m_to_raw(frame.depth_m, frame.depth_scale_m, frame.source or "frame")
    return {"rgb": jpeg.tobytes(), "depth": _ZSTD_C.compress(np.ascontiguousarray(raw, dtype="<u2").tobytes())}


def prepare_frame_blobs(frame: Frame, jpeg_quality: int = 90) -> Frame:
    """Compress the frame ahead of its step (for a reader thread); `encode_frame` uses it if made from this frame."""
    frame.prepared[PREPARED_KEY] = (frame.rgb, frame.depth_m, jpeg_quality, frame_blobs(frame, jpeg_quality))
    return frame


def encode_frame(frame: Frame, header: dict, jpeg_quality: int = 90, version: int = SCHEMA_VERSION) -> bytes:
    """The frame as a FRAME message; `header` adds the exchange's fields (robot id, sequence, instruction...).

    The pose is read now (a live frame gets it from odometry in the loop, after the reader thread made the blobs)."""
    made = frame.prepared.get(PREPARED_KEY)
    if made is not None and made[0] is frame.rgb and made[1] is frame.depth_m and made[2] == jpeg_quality:
        blobs = made[3]
    else:
        blobs = frame_blobs(frame, jpeg_quality)
    head = dict(header)
    head.update({
        "stamp_s": float(frame.stamp_s), "index": int(frame.index), "source": frame.source,
        "width": frame.width, "height": frame.height, "K": _matrix(frame.K),
        "depth_scale_m": float(frame.depth_scale_m), "T_world_cam": _matrix(frame.T_world_cam),
        "T_world_base": _matrix(frame.T_world_base), "rgb_codec": "jpeg", "jpeg_quality": jpeg_quality,
        "depth_codec": "zstd-u16le",
    })
    return pack(FRAME, head, blobs, version=version)


def decode_frame(msg: Message) -> Frame:
    """The `Frame` of a FRAME message (colour decoded from JPEG, depth restored from its raw units)."""
    h = msg.header
    try:
        width, height = int(h["width"]), int(h["height"])
        bgr = cv2.imdecode(np.frombuffer(msg.blobs["rgb"], np.uint8), cv2.IMREAD_COLOR)
        if bgr is None or bgr.shape[:2] != (height, width):
            raise ValueError(f"colour image does not decode to {width}x{height}")
        raw = np.frombuffer(_ZSTD_D.decompress(msg.blobs["depth"]), dtype="<u2")
        if raw.size != width * height:
            raise ValueError(f"depth holds {raw.size} pixels, expected {width * height}")
        return Frame(
            rgb=cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth_m=raw_to_depth_m(raw.reshape(height, width),
                                                                               h["depth_scale_m"]),
            K=np.asarray(h["K"]), stamp_s=float(h["stamp_s"]), depth_scale_m=float(h["depth_scale_m"]),
            T_world_cam=None if h["T_world_cam"] is None else np.asarray(h["T_world_cam"]),
            T_world_base=None if h["T_world_base"] is None else np.asarray(h["T_world_base"]),
            index=int(h["index"]), source=f"remote:{h.get('robot_id', '?')}",
        )
    except (KeyError, ValueError, TypeError, zstandard.ZstdError) as exc:
        raise RemoteError(f"damaged frame message from robot {h.get('robot_id', '?')!r} ({exc})") from None


@dataclass
class DecisionReply:
    """The server's answer to one frame, tagged with the frame's stamp and sequence number."""

    server_id: str
    robot_id: str
    seq: int
    frame_stamp_s: float
    action: Action
    text: str
    policy: dict  # the policy's StepStats (token counts, prefill/decode ms, stalled)
    memory: dict  # the memory update's counts
    stages_ms: list  # [[stage, start_ms, duration_ms], ...] relative to the server's receipt of the frame
    server_ms: float  # receipt of the frame to the reply leaving, on the server's clock
    received_wall_s: float  # the server's wall clock at receipt / at reply (for the one-way split)
    replied_wall_s: float
    memory_summary: dict
    history: list  # the policy's last answers after this step, sent back with the next frame (resume on restart)


def encode_decision(reply: DecisionReply, version: int = SCHEMA_VERSION) -> bytes:
    """A DECISION message (JSON only: the answer is a few hundred bytes)."""
    head = dict(vars(reply))
    head["action"] = dict(vars(reply.action))
    return pack(DECISION, head, version=version)


def decode_decision(msg: Message) -> DecisionReply:
    """The `DecisionReply` of a DECISION message."""
    h = dict(msg.header)
    try:
        h["action"] = Action(**h["action"])
        return DecisionReply(**h)
    except (KeyError, TypeError) as exc:
        raise RemoteError(f"damaged decision message from server {h.get('server_id', '?')!r} ({exc})") from None
