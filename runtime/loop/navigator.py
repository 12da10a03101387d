"""`Navigator`: one episode of the loop. Frame in, perception, memory, policy, safety gate, motion out, all timed.

The loop is stop-and-go: the base is at rest while a frame is read and the models decide, then one discrete motion
runs closed-loop on odometry. So a camera that stops sending, a stalled LLM call or a signal never leaves the base
moving: no motion is in flight while the loop waits, and the bridge's deadman zeroes the base within
`command_timeout_s` if the process dies mid-motion. Components are injected, so tests drive the real loop with the
sim, recordings or a base on a virtual CAN bus.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from runtime.errors import EndOfStream, FrameError, FrameTimeout
from runtime.frames import Frame, FrameSource
from runtime.loop.shutdown import StopRequest
from runtime.loop.step_provider import LocalStepProvider, StepHalted, StepProvider
from runtime.profiling import StageTimer
from runtime.safety.gate import ObstacleGate

log = logging.getLogger(__name__)

# motion results after which the loop stops deciding until the base is reset (the bridge latches them)
HALTING_REASONS = frozenset(
    {"e-stopped", "rc_override", "link_down", "feedback_stale", "stalled", "timeout", "bumper", "hazard",
     "base_error", "deadman", "not_ready", "latched"}
)


@dataclass
class StepRecord:
    """What one step did, as the loop prints it and writes it into the run's recording."""

    step: int
    stamp_s: float
    action: str
    action_text: str
    motions: list[dict] = field(default_factory=list)
    gate: str = ""
    policy: dict = field(default_factory=dict)
    memory: dict = field(default_factory=dict)
    step_ms: float = 0.0
    note: str = ""
    is_stop: bool = False

    def line(self) -> str:
        """One human-readable line per step for the console."""
        moved = ", ".join(
            f"{m['kind']} {m['achieved']:+.3f}/{m['commanded']:+.3f} {m['reason']}" for m in self.motions
        ) or ("dry-run" if self.note == "dry-run" else "no motion")
        extra = f" | {self.gate}" if self.gate else ""
        extra += f" | {self.note}" if self.note and self.note != "dry-run" else ""
        return (
            f"step {self.step:3d}  {self.action:<28} -> {moved:<44} {self.step_ms:8.0f} ms"
            f"  [{self.policy.get('prompt_tokens', 0)} tok, {self.policy.get('decode_calls', 0)} dec]{extra}"
        )


@dataclass
class EpisodeResult:
    """How the episode ended and what it did."""

    steps: list[StepRecord]
    ended_by: str  # "stop" | "step_limit" | "end_of_stream" | "signal:SIGINT" | "halted:<reason>" | "frames_lost"
    frame_timeouts: int = 0
    stalls: int = 0

    @property
    def exit_code(self) -> int:
        return 1 if self.ended_by.startswith(("halted", "frames_lost")) else 0


class Navigator:
    """Runs an episode over injected stages.

    `perception(frame) -> PerceptionResult`, `memory.update(frame, features, segments)` / `memory.readout(frame)`,
    `policy.step(PolicyInput) -> PolicyStep`, `base` a `firmware_bridge.MotionBase` or None (replay / dry run),
    `pose_of(frame) -> Frame` joins a pose onto frames that lack one, `recorder.write_json(topic, stamp, dict)`.
    `provider` decides each frame instead of the three stages (`runtime.loop.step_provider`; remote: a server).
    """

    def __init__(
        self,
        source: FrameSource,
        perception: Any,
        memory: Any,
        policy: Any,
        gate: ObstacleGate,
        instruction: str,
        base: Any | None = None,
        timer: StageTimer | None = None,
        stop: StopRequest | None = None,
        pose_of: Callable[[Frame], Frame] | None = None,
        recorder: Any | None = None,
        dry_run: bool = False,
        frame_timeout_s: float = 1.0,
        max_frame_timeouts: int = 30,
        on_step: Callable[[StepRecord], None] | None = None,
        on_halt: Callable[[str], bool] | None = None,
        viz: Any | None = None,
        provider: StepProvider | None = None,
    ) -> None:
        self.source = source
        self.perception = perception
        self.memory = memory
        self.policy = policy
        self.provider = provider or LocalStepProvider(perception, memory, policy)  # or remote (runtime.remote)
        self.gate = gate
        self.instruction = instruction
        self.base = base
        self.timer = timer or StageTimer()
        self.stop = stop or StopRequest()
        self.pose_of = pose_of
        self.recorder = recorder
        self.dry_run = dry_run or base is None
        if not self.dry_run:
            self.stop.on_request(base.stop)  # a signal mid-motion stops the base now, not after the motion
        self.frame_timeout_s = frame_timeout_s
        self.max_frame_timeouts = max_frame_timeouts
        self.on_step = on_step
        self.on_halt = on_halt  # called with the reason when the base latched; True = it was reset, go on
        self.viz = viz

    # ------------------------------------------------------------------------------------------------ frames
    def _read_frame(self, result: EpisodeResult) -> Frame | None:
        """The next usable frame; None when the episode must end. Timeouts are reported and retried."""
        misses = 0
        while not self.stop.requested:
            try:
                with self.timer.stage("frame_read"):
                    frame = self.source.read(self.frame_timeout_s)
            except FrameTimeout as exc:
                misses += 1
                result.frame_timeouts += 1
                log.warning("no frame (%s); base held at rest, retry %d/%d", exc, misses, self.max_frame_timeouts)
                self._hold_base()
                if misses >= self.max_frame_timeouts:
                    result.ended_by = "frames_lost"
                    return None
                continue
            except EndOfStream:
                result.ended_by = "end_of_stream"
                return None
            if misses:
                log.info("frames are back after %d timeouts; the memory is intact", misses)
            try:
                if self.pose_of is not None and frame.T_world_cam is None:
                    with self.timer.stage("pose_join"):
                        frame = self.pose_of(frame)
                frame.require_depth()
            except FrameError as exc:
                log.warning("frame %d skipped: %s", frame.index, exc)
                continue
            return frame
        result.ended_by = f"signal:{self.stop.signal_name}"
        return None

    def _hold_base(self) -> None:
        """Nothing is in flight between motions; renew nothing, so the bridge's deadman keeps the base at zero."""
        if self.base is not None and not self.dry_run:
            status = self.base.status()
            if status.moving:
                self.base.stop()

    # ------------------------------------------------------------------------------------------------ one step
    def step(self, frame: Frame, index: int) -> StepRecord:
        """Decide and act on one frame."""
        t0 = time.perf_counter()
        timer = self.timer
        decided = self.provider.decide(frame, self.instruction, index, timer)
        action = decided.action
        if action is None:  # no usable decision (a stale answer was discarded): stay at rest, read a fresh frame
            return StepRecord(step=index, stamp_s=frame.stamp_s, action="hold", action_text="", note=decided.note,
                              policy=decided.policy, step_ms=(time.perf_counter() - t0) * 1e3)
        record = StepRecord(
            step=index,
            stamp_s=frame.stamp_s,
            action=action.describe(),
            action_text=decided.text,
            is_stop=action.stop,
            policy=decided.policy,
            memory=decided.memory,
            note=decided.note,
        )
        with timer.stage("safety_gate"):
            forward_m = 0.0 if action.stop else float(action.forward_m)
            if forward_m > 0:
                decision = self.gate.check_forward(forward_m, frame, self.provider.memory_points(),
                                                  self._T_world_base(frame))
                if decision.shortened:
                    record.gate = decision.reason
                    log.warning("safety gate: %s", decision.reason)
                forward_m = decision.allowed_m
        with timer.stage("motion"):
            if self.dry_run:
                record.note = "dry-run"
            elif not action.stop:
                if abs(action.turn_rad) > 1e-9:
                    record.motions.append(self.base.turn(action.turn_rad).as_dict())
                if forward_m > 0 and (not record.motions or record.motions[-1]["ok"]):
                    record.motions.append(self.base.forward(forward_m).as_dict())
        record.step_ms = (time.perf_counter() - t0) * 1e3
        if decided.policy.get("stalled"):
            record.note = (f"LLM call exceeded its bound ({decided.policy.get('llm_ms', 0):.0f} ms); the base was "
                           "held at rest")
        return record

    @staticmethod
    def _T_world_base(frame: Frame) -> np.ndarray | None:
        return frame.T_world_base

    # ------------------------------------------------------------------------------------------------ episode
    def run(self, max_steps: int, stop_on_action: bool = True) -> EpisodeResult:
        """Run until `stop.`, the step limit, the end of a recording, a signal or a latched base.

        `stop_on_action=False` keeps going after a `stop.` decision (profiling a recording for N steps).
        """
        result = EpisodeResult(steps=[], ended_by="step_limit")
        with self.stop:
            for index in range(max_steps):
                if self.stop.requested:
                    result.ended_by = f"signal:{self.stop.signal_name}"
                    break
                frame = self._read_frame(result)
                if frame is None:
                    break
                try:
                    record = self.step(frame, index)
                except StepHalted as exc:  # the provider cannot decide (server lost): nothing moves, the run is saved
                    log.error("%s", exc)
                    result.ended_by = f"halted:{exc.reason}"
                    break
                self.timer.next_step()
                result.steps.append(record)
                if record.policy.get("stalled"):
                    result.stalls += 1
                if self.recorder is not None:
                    self.recorder.write_frame(frame)
                    self.recorder.write_json("/dynam3d/step", frame.stamp_s, vars(record))
                    if self.base is not None:
                        self.recorder.write_json("/dynam3d/base_status", frame.stamp_s, _status_dict(self.base))
                if self.viz is not None:
                    self.viz.log_step(index, frame, self.memory, record.action)
                if self.on_step is not None:
                    self.on_step(record)
                if self.stop.requested:  # a signal during the step wins over what the step decided
                    result.ended_by = f"signal:{self.stop.signal_name}"
                    break
                if record.is_stop and stop_on_action:
                    result.ended_by = "stop"
                    break
                halted = next((m["reason"] for m in record.motions if m["reason"] in HALTING_REASONS), None)
                if halted is not None:
                    log.error("base halted (%s): no more decisions until it is reset", halted)
                    if self.on_halt is None or not self.on_halt(halted):
                        result.ended_by = f"halted:{halted}"
                        break
        if self.base is not None:
            try:
                self.base.stop()
            except Exception as exc:  # the base may already be gone (link down); stopping must not mask the result
                log.warning("stopping the base at the end failed: %s", exc)
        return result


def _status_dict(base: Any) -> dict:
    """The base status as plain JSON (link health included)."""
    status = base.status()
    out = {k: v for k, v in vars(status).items() if k != "link"}
    out["link"] = dict(vars(status.link))
    return out

