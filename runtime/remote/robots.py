"""The server's per-robot state: one memory per robot id, kept on disk, and the policy of the robot's episode.

A robot's memory lives in `<memory-dir>/<robot_id>.d3m`, written atomically after every step (like `--keep-memory`),
and is read back when the robot is first seen, so a restarted server goes on with the map it had. The policy's
episode state (step counter, the last four answers) comes with every frame, so a restarted server resumes the
episode where the robot is rather than where the server was.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from runtime.loop.step_provider import LocalStepProvider

log = logging.getLogger(__name__)


@dataclass
class RobotState:
    """One robot's memory, policy and episode as the server holds them."""

    robot_id: str
    memory: Any
    policy: Any
    provider: LocalStepProvider
    memory_path: Path
    episode: str = ""
    frames: int = 0


class RobotTable:
    """Creates a robot's state on first contact (loading its memory file when there is one)."""

    def __init__(self, build: Any, profile: Any, sessions: Any, perception: Any, memory_dir: Path) -> None:
        self.build, self.profile, self.sessions, self.perception = build, profile, sessions, perception
        self.memory_dir = Path(memory_dir)
        self.memory_dir.mkdir(parents=True, exist_ok=True)
        self.robots: dict[str, RobotState] = {}

    def get(self, robot_id: str) -> RobotState:
        """The robot's state, made (and its memory loaded from disk) the first time it is asked for."""
        state = self.robots.get(robot_id)
        if state is None:
            state = self.robots[robot_id] = self._make(robot_id)
        return state

    def _make(self, robot_id: str) -> RobotState:
        from runtime.memory.memory import Memory
        from runtime.memory.onnx_networks import OnnxMemoryNetworks
        from runtime.policy.policy import Policy, PolicyConfig

        memory = Memory(OnnxMemoryNetworks.from_build(self.build, self.sessions), self.profile)
        path = self.memory_dir / f"{robot_id}.d3m"
        if path.exists():
            memory.load(path)
            log.info("memory of robot %s loaded from %s: %s", robot_id, path, memory.summary())
        else:
            log.info("robot %s is new: empty memory, kept in %s", robot_id, path)
        policy = Policy(self.build, self.sessions, PolicyConfig())
        return RobotState(robot_id, memory, policy, LocalStepProvider(self.perception, memory, policy), path)

    def sync_episode(self, state: RobotState, header: dict) -> None:
        """Match the policy to the robot's episode: a new episode resets it, a resumed one reloads its history."""
        policy = state.policy
        episode, step = str(header.get("episode", "")), int(header.get("step", 0))
        policy.config.step_limit = int(header.get("max_steps", policy.config.step_limit))
        if episode != state.episode:
            if state.episode:
                log.info("robot %s: new episode %s", state.robot_id, episode)
            state.episode = episode
            policy.reset()
        if policy.step_index != step:  # the server restarted mid-episode (or missed a step): take the robot's view
            history = header.get("history") or []
            if len(history) == policy.history.length:
                policy.history.load(list(history))
            policy.step_index = step
            log.info("robot %s: episode %s resumed at step %d", state.robot_id, episode, step)

    def save(self, state: RobotState) -> None:
        """Write the robot's memory to its file (atomically)."""
        state.memory.save(state.memory_path)
