"""The server's per-robot state: one memory per robot id, kept on disk, and the policy of the robot's episode.

A robot's memory lives in `<memory-dir>/<robot_id>.d3m`, written atomically after every step (like `--keep-memory`),
and is read back when the robot is first seen, so a restarted server goes on with the map it had. The write (with
its fsync) runs on a saver thread from a copy of the memory's arrays taken after the reply, so the next frame does
not wait for the disk; a crash can lose at most the step being written. The policy's
episode state (step counter, the last four answers) comes with every frame, so a restarted server resumes the
episode where the robot is rather than where the server was.
"""

from __future__ import annotations

import logging
import queue
import threading
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from runtime.config.robot import MemoryLimits
from runtime.errors import ConfigError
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
    limits: MemoryLimits = field(default_factory=MemoryLimits)


def parse_memory_limits(raw: Any) -> MemoryLimits:
    """A robot's `[memory]` section as sent in its frame header (a dict; absent or empty = no bounds)."""
    if raw is None:
        return MemoryLimits()
    if not isinstance(raw, dict):
        raise ConfigError(f"memory_limits must be a table of [memory] keys, got {type(raw).__name__}")
    known = {f.name for f in fields(MemoryLimits)}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise ConfigError(f"memory_limits: unknown [memory] key(s) {unknown}; known: {sorted(known)}")
    return MemoryLimits(**raw)


class RobotTable:
    """Creates a robot's state on first contact (loading its memory file when there is one)."""

    def __init__(self, build: Any, profile: Any, sessions: Any, perception: Any, memory_dir: Path) -> None:
        self.build, self.profile, self.sessions, self.perception = build, profile, sessions, perception
        self.memory_dir = Path(memory_dir)
        self.memory_dir.mkdir(parents=True, exist_ok=True)
        self.robots: dict[str, RobotState] = {}
        self.saver = MemorySaver()

    def get(self, robot_id: str, memory_limits: Any = None) -> RobotState:
        """The robot's state, made (and its memory loaded from disk) the first time it is asked for, its memory
        bounded by the robot file's `[memory]` section as the robot sent it (`memory_limits`; none: the reference's
        unbounded memory). Bad limits are a ConfigError, and the robot's state is then left as it was."""
        limits = parse_memory_limits(memory_limits)
        state = self.robots.get(robot_id)
        if state is None:
            state = self.robots[robot_id] = self._make(robot_id, limits)
        elif limits != state.limits:  # the bounds apply from this update (max_points evicts the excess in it)
            state.memory.config = limits.memory_config(self.build.feature_dim)
            if limits.max_points_per_encoding != state.limits.max_points_per_encoding:
                state.memory.warm_up()
            log.info("robot %s: memory bounds %s (the robot's [memory] section)", robot_id, limits)
            state.limits = limits
        return state

    def _make(self, robot_id: str, limits: MemoryLimits) -> RobotState:
        from runtime.memory.memory import Memory
        from runtime.memory.onnx_networks import OnnxMemoryNetworks
        from runtime.policy.policy import Policy, PolicyConfig

        memory = Memory(OnnxMemoryNetworks.from_build(self.build, self.sessions), self.profile,
                        limits.memory_config(self.build.feature_dim))
        memory.warm_up()  # as the robot's own loop does: the largest encoding's scratch is reserved up front
        path = self.memory_dir / f"{robot_id}.d3m"
        if path.exists():
            memory.load(path)
            log.info("memory of robot %s loaded from %s: %s", robot_id, path, memory.summary())
        else:
            log.info("robot %s is new: empty memory, kept in %s", robot_id, path)
        policy = Policy(self.build, self.sessions, PolicyConfig())
        log.info("robot %s: memory bounds %s", robot_id, limits)
        return RobotState(robot_id, memory, policy, LocalStepProvider(self.perception, memory, policy), path,
                          limits=limits)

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
        """Write the robot's memory to its file (atomically, on the saver thread, from a copy taken now)."""
        memory = state.memory
        header = {"fingerprint": memory.fingerprint(), "summary": memory.summary()}
        self.saver.submit(state.memory_path, header, {k: np.array(v, copy=True) for k, v in memory.state().items()})


class MemorySaver:
    """One thread writing memory files in the order they were handed in; `flush()` waits until all are on disk."""

    def __init__(self) -> None:
        self._queue: queue.Queue = queue.Queue()
        threading.Thread(target=self._run, name="memory-saver", daemon=True).start()

    def submit(self, path: Path, header: dict, arrays: dict[str, np.ndarray]) -> None:
        self._queue.put((path, header, arrays))

    def flush(self) -> None:
        self._queue.join()

    def _run(self) -> None:
        from runtime.memory.persist import write_d3m

        while True:
            path, header, arrays = self._queue.get()
            try:
                write_d3m(path, header, arrays)
            except Exception as exc:  # a full disk must not stop the server answering; say so loudly
                log.error("memory file %s could not be written: %s", path, exc)
            finally:
                self._queue.task_done()
