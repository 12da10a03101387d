"""Step providers: what turns one frame into one decision (perception, memory, policy), behind one interface.

The `Navigator` keeps the frame source, the safety gate and the base; a provider only decides. `LocalStepProvider`
runs the stages in this process (today's loop); `runtime.remote.client.RemoteStepProvider` sends the frame to a
`dynam3d serve` workstation and returns its answer. A provider that can no longer decide (the server is gone past
its bound) raises `StepHalted`, and the loop ends with `halted:<reason>` with the base at rest.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from runtime.errors import Dynam3DError
from runtime.frames import Frame
from runtime.policy.actions import Action
from runtime.profiling import StageTimer


class StepHalted(Dynam3DError):
    """The provider cannot decide any more; `reason` becomes the episode's `halted:<reason>`."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass
class Decision:
    """One step's decision: the action, the generated text, the policy's and the memory's stats (plain dicts).

    `action` None means no usable decision this step (a stale answer was discarded): the base stays at rest and
    the loop reads a fresh frame."""

    action: Action | None
    text: str = ""
    policy: dict = field(default_factory=dict)
    memory: dict = field(default_factory=dict)
    note: str = ""


class StepProvider(Protocol):
    """Decides one frame; timings go into `timer` as spans of the current step."""

    def decide(self, frame: Frame, instruction: str, index: int, timer: StageTimer) -> Decision: ...

    def memory_points(self) -> np.ndarray | None: ...


class LocalStepProvider:
    """Perception, memory update and readout, and the policy, run here on the frame."""

    def __init__(self, perception: Any, memory: Any, policy: Any) -> None:
        self.perception = perception
        self.memory = memory
        self.policy = policy
        self.last_segments: np.ndarray | None = None  # the latest frame's patch labels, for the view

    def decide(self, frame: Frame, instruction: str, index: int, timer: StageTimer) -> Decision:
        """Run the stages on `frame` and return the policy's decision; `index` is the episode's step."""
        start = timer.now_s()
        perceived = self.perception(frame)
        self.last_segments = perceived.segments
        add_parts(timer, start, perceived.timings_ms, "")
        start = timer.now_s()
        stats = self.memory.update(frame, perceived.patch_features, perceived.segments)
        add_parts(timer, start, stats.stage_ms, "memory_")
        with timer.stage("readout"):
            readout = self.memory.readout(frame)
            policy_input = self._policy_input(instruction, perceived, readout)
        start = timer.now_s()
        decided = self.policy.step(policy_input)
        ps = decided.stats
        if ps.spans_s:  # where the parts really ran (the prompt's text side sits around the token heads)
            for name, t_begin, t_end in ps.spans_s:
                timer.add_interval(name, t_begin, t_end)
        else:
            add_parts(timer, start, {"tokens": ps.tokens_ms, "prefill": ps.prefill_ms, "decode": ps.decode_ms}, "")
        return Decision(action=decided.action, text=decided.text, policy=ps.as_dict(),
                        memory={k: v for k, v in vars(stats).items() if k != "stage_ms"})

    def _policy_input(self, instruction: str, perceived: Any, readout: Any) -> Any:
        from runtime.policy.policy import PolicyInput

        geometry = self.memory.last_geometry
        return PolicyInput(
            instruction=instruction,
            pixel_values=perceived.vision_pixel_values,
            patch_pos=geometry.patch_pos_features(),
            instance_features=readout.instance_features,
            instance_positions=readout.instance_positions,
            zone_features=readout.zone_features,
            zone_positions=readout.zone_positions,
        )

    def memory_points(self) -> np.ndarray | None:
        """The memory's world points for the safety gate (None when the memory keeps none)."""
        points = getattr(self.memory, "points_world", None)
        return points() if callable(points) else None


def add_parts(timer: StageTimer, start_s: float, parts_ms: dict[str, float], prefix: str) -> None:
    """Record a stage's own sub-timings as consecutive spans from `start_s` ("total" overlaps its parts: skipped)."""
    t = start_s
    for name, ms in parts_ms.items():
        if name == "total" or ms <= 0:
            continue
        timer.add(prefix + name, t, ms / 1e3)
        t += ms / 1e3
