"""`Navigator`: one episode of the loop. Frame in, perception, memory, policy, safety gate, motion out, all timed.

The loop is stop-and-go: the base is at rest while a frame is read and the models decide, then the action's motions
run closed-loop on odometry, gated before and watched by the collision monitor while they run (`runtime/loop/drive.py`).
So a stalled LLM call or a signal never leaves the base moving, a camera that stops sending during a motion stops it,
and the bridge's deadman zeroes the base within `command_timeout_s` if the process dies mid-motion. A decision made
while the LLM call overran its bound is discarded (its frame is old by then) and the next step reads a fresh frame;
after a motion only frames captured after the base came to rest are used. Components are injected, so tests drive the
real loop with the sim, recordings or a base on a virtual CAN bus.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from runtime.errors import EndOfStream, FrameError, FrameTimeout
from runtime.frames import Frame
from runtime.loop.drive import Driver
from runtime.loop.shutdown import StopRequest
from runtime.loop.step_provider import LocalStepProvider, StepHalted, StepProvider
from runtime.profiling import StageTimer
from runtime.safety.collision_monitor import STOP_KINDS, CollisionMonitor
from runtime.safety.gate import ObstacleGate
from runtime.sources import FrameSource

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
    safety: list[dict] = field(default_factory=list)  # collision-monitor interventions
    gate_decisions: int = 0  # gate shortenings or refusals in this step
    contacts: int = 0  # contacts of a simulated body during this step (a test fails on any)

    def line(self) -> str:
        """One human-readable line per step for the console."""
        moved = ", ".join(
            f"{m['kind']} {m['achieved']:+.3f}/{m['commanded']:+.3f} {m['reason']}" for m in self.motions
        ) or ("dry-run" if self.note == "dry-run" else "no motion")
        extra = f" | {self.gate}" if self.gate else ""
        extra += f" | {self.note}" if self.note and self.note != "dry-run" else ""
        stops = [i["kind"] for i in self.safety if i["kind"] in STOP_KINDS]
        extra += f" | monitor: {', '.join(stops)}" if stops else ""
        extra += f" | CONTACT x{self.contacts}" if self.contacts else ""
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
    stale_frames: int = 0  # frames dropped because they were captured before the base came to rest

    @property
    def contacts(self) -> int:
        return sum(s.contacts for s in self.steps)

    @property
    def gate_interventions(self) -> int:
        return sum(s.gate_decisions for s in self.steps)

    @property
    def monitor_interventions(self) -> int:
        return sum(1 for s in self.steps for i in s.safety if i["kind"] in STOP_KINDS)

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
        monitor: CollisionMonitor | None = None,
        max_invalid_depth_frames: int = 10,
        contacts: Callable[[], dict] | None = None,
        capture_time: Callable[[Frame], float | None] | None = None,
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
        self._ros_views = None  # made on the first recorded step
        self.dry_run = dry_run or base is None
        if not self.dry_run:
            # a signal mid-motion stops the base now, not after the motion; the handler only sets the bridge's flag
            self.stop.on_request(getattr(base, "request_stop", base.stop))
        self.frame_timeout_s = frame_timeout_s
        self.max_frame_timeouts = max_frame_timeouts
        self.on_step = on_step
        self.on_halt = on_halt  # called with the reason when the base latched; True = it was reset, go on
        self.viz = viz
        self.max_invalid_depth_frames = max_invalid_depth_frames
        self.contacts = contacts  # a simulator's contact counter: {"contacts": n, ...}
        self.capture_time = capture_time or _host_monotonic  # a frame's capture time on time.monotonic, or None
        self._result: EpisodeResult | None = None
        # per step, the control thread's CPU time (ms): decide (a remote run: encode glue, the wait, the reply's
        # decode), gate, record and the whole step (not the frame read before it); other threads (readers, Zenoh, the
        # monitor) are not in it, except `gate_ahead`: the gate's worker thread's on the step's frame
        self.cpu_ms: list[dict[str, float]] = []
        self._cpu: dict[str, float] = {}
        self._rest_since_s: float | None = None
        self._gated_last = True  # the last decision was gated: make the gate's work ahead on the next frame
        self.driver = Driver(gate, None if self.dry_run else base, monitor, self._memory_points, self._read_after,
                             pose_of)

    # ------------------------------------------------------------------------------------------------ frames
    def _read_after(self, t_s: float) -> Frame | None:
        assert self._result is not None
        return self._read_frame(self._result, after_s=t_s)

    def _read_frame(self, result: EpisodeResult, after_s: float | None = None) -> Frame | None:
        """The next usable frame (captured after monotonic `after_s` when given); None when the episode must end.
        Timeouts are reported and retried; `max_invalid_depth_frames` in a row without depth end the episode."""
        misses = 0
        invalid = 0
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
            captured = self.capture_time(frame) if after_s is not None else None
            if captured is not None and captured < after_s:
                result.stale_frames += 1
                continue  # captured while the base was still moving: its pose would be wrong
            try:
                if self.pose_of is not None and frame.T_world_cam is None:
                    with self.timer.stage("pose_join"):
                        frame = self.pose_of(frame)
                frame.require_depth()
            except FrameError as exc:
                invalid += 1
                log.warning("frame %d skipped (%d/%d in a row): %s", frame.index, invalid,
                            self.max_invalid_depth_frames, exc)
                if invalid >= self.max_invalid_depth_frames:
                    result.ended_by = "halted:depth_invalid"
                    return None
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
        # the gate's work on this frame on its worker while the networks decide; after a step that was not gated
        # (a stop) the plan makes it itself, so a policy that stops wastes no CPU on it
        if self._gated_last:
            self.driver.prepare(frame)
        self._gated_last = False
        cpu = self._cpu = {"decide": -time.thread_time()}  # this thread's CPU per part (ms), into `cpu_ms`
        decided = self.provider.decide(frame, self.instruction, index, timer)
        cpu["decide"] += time.thread_time()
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
        before = self.contacts()["contacts"] if self.contacts is not None else 0
        if decided.policy.get("stalled"):  # decided on a frame that is old by now: discard, read a fresh one next
            record.note = (f"LLM call exceeded its bound ({decided.policy.get('llm_ms', 0):.0f} ms); the decision was "
                           "discarded and the base held at rest")
        elif not action.stop:
            self._gated_last = True
            cpu["gate"] = -time.thread_time()
            with timer.stage("safety_gate"):
                plan = self.driver.plan(float(action.turn_rad), float(action.forward_m), frame)
            cpu["gate"] += time.thread_time()
            cpu["gate_ahead"] = self.driver.ahead_cpu_s  # the gate's worker thread, on this frame
            with timer.stage("motion"):
                self.driver.execute(plan, record)
            if self.dry_run:
                record.note = "dry-run"
        if self.contacts is not None:
            record.contacts = self.contacts()["contacts"] - before
            if record.contacts:
                log.error("the simulated body touched something %d time(s) in step %d", record.contacts, index)
        record.step_ms = (time.perf_counter() - t0) * 1e3
        return record

    def _memory_points(self) -> np.ndarray | None:
        return self.provider.memory_points()

    @staticmethod
    def _T_world_base(frame: Frame) -> np.ndarray | None:
        return frame.T_world_base

    # ------------------------------------------------------------------------------------------------ episode
    def partial_result(self, why: str) -> EpisodeResult:
        """What the episode did before it raised (for the run folder), `ended_by` set to `why`."""
        result = self._result or EpisodeResult(steps=[], ended_by=why)
        result.ended_by = why
        return result

    def run(self, max_steps: int, stop_on_action: bool = True) -> EpisodeResult:
        """Run until `stop.`, the step limit, the end of a recording, a signal or a latched base.

        `stop_on_action=False` keeps going after a `stop.` decision (profiling a recording for N steps).
        """
        result = EpisodeResult(steps=[], ended_by="step_limit")
        self._result = result
        try:
            self._episode(result, max_steps, stop_on_action)
        finally:
            self.driver.close()
            self.close_views()  # the queued ROS views go into the recording before it is closed, on error too
        return result

    def _episode(self, result: EpisodeResult, max_steps: int, stop_on_action: bool) -> None:
        with self.stop:
            for index in range(max_steps):
                if self.stop.requested:
                    result.ended_by = f"signal:{self.stop.signal_name}"
                    break
                frame = self._read_frame(result, after_s=self._rest_since_s)
                if frame is None:
                    break
                step_cpu_s = time.thread_time()
                try:
                    record = self.step(frame, index)
                except StepHalted as exc:  # the provider cannot decide (server lost): nothing moves, the run is saved
                    log.error("%s", exc)
                    result.ended_by = f"halted:{exc.reason}"
                    break
                self._rest_since_s = time.monotonic() if record.motions else None
                result.steps.append(record)
                if record.policy.get("stalled"):
                    result.stalls += 1
                cpu = dict(self._cpu)
                if self.recorder is not None:
                    cpu["record"] = -time.thread_time()
                    with self.timer.stage("record"):  # the step's own: the frame, its records, the ROS views
                        self._record(frame, index, record)
                    cpu["record"] += time.thread_time()
                cpu["step"] = time.thread_time() - step_cpu_s
                self.cpu_ms.append({k: round(v * 1e3, 4) for k, v in cpu.items()})
                self.timer.next_step()
                if self.viz is not None:  # a snapshot into the view's bounded queue: never waits for the viewer
                    self.viz.log_step(index, frame, self.memory, record,
                                      segments=getattr(self.provider, "last_segments", None),
                                      stage_ms=self.timer.step_ms(self.timer.step - 1))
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

    def _record(self, frame: Frame, index: int, record: StepRecord) -> None:
        """The step into the recording: the frame, tf and the action (and every 10 steps the memory) for ROS tools,
        the step record, the monitor's interventions, the base's status."""
        self.recorder.write_frame(frame)
        if hasattr(self.recorder, "write_cdr"):  # tf, memory, action for ROS tools (ros_views)
            if self._ros_views is None:
                from runtime.sources.ros_views import RosViews

                self._ros_views = RosViews(self.recorder, background=True)  # the cloud off this thread
            self._ros_views.step(index, frame, self.memory, record.action)
        self.recorder.write_json("/dynam3d/step", frame.stamp_s, vars(record))
        for intervention in record.safety:
            self.recorder.write_json("/dynam3d/safety", frame.stamp_s, intervention)
        if self.base is not None:
            self.recorder.write_json("/dynam3d/base_status", frame.stamp_s, _status_dict(self.base))

    def close_views(self) -> None:
        """Write the ROS views still queued into the recording (before the recorder closes)."""
        if self._ros_views is not None:
            self._ros_views.close()
            self._ros_views = None


def _host_monotonic(frame: Frame) -> float | None:
    """A frame's capture time on this host's `time.monotonic`, when its source says (extras `host_monotonic_s`)."""
    value = frame.extras.get("host_monotonic_s")
    return None if value is None else float(value)


def _status_dict(base: Any) -> dict:
    """The base status as plain JSON (link health included)."""
    status = base.status()
    out = {k: v for k, v in vars(status).items() if k != "link"}
    out["link"] = dict(vars(status.link))
    return out

