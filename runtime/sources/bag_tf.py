"""The tf tree of a bag (`/tf_static` and `/tf`), looked up at a frame stamp the way tf2 does, but never extrapolated.

Each child frame has one parent (tf is a tree). Static edges hold one transform; dynamic edges are a `PoseSource`
history interpolated at the stamp (lerp + slerp) that raises `PoseError` outside it. A frame that is not in the tree,
or a chain that stops short of the world frame (REP 105: map or odom), is a `PoseError` naming the frame.
"""

from __future__ import annotations

import numpy as np

from runtime.errors import PoseError
from runtime.poses.poses import OutsideHistory, PoseSource, history_from_ns, pose_inside

WORLD_FRAMES = ("map", "odom")
__all__ = ["WORLD_FRAMES", "OutsideHistory", "TfTree"]


class TfTree:
    """Transforms T_parent_child by child frame: added from the bag's messages, then looked up."""

    def __init__(self, where: str) -> None:
        self.where = where
        self._parent: dict[str, str] = {}
        self._static: dict[str, np.ndarray] = {}
        self._samples: dict[str, list[tuple[int, np.ndarray]]] = {}
        self._dynamic: dict[str, PoseSource] = {}

    def add(self, parent: str, child: str, stamp_ns: int, T: np.ndarray, static: bool, where: str) -> None:
        parent, child = parent.lstrip("/"), child.lstrip("/")
        known = self._parent.get(child)
        if known is not None and known != parent:
            raise PoseError(f"{where}: frame {child!r} has two parents ({known!r} and {parent!r}); a tf tree gives "
                            "each frame one parent: fix the publishers' frame ids")
        self._parent[child] = parent
        if static:
            self._static[child] = T
        else:
            self._samples.setdefault(child, []).append((stamp_ns, T))

    def finish(self) -> None:
        """Sort the dynamic histories (duplicates of a stamp keep the first) once every message is in."""
        for child, samples in self._samples.items():
            if child not in self._static:
                self._dynamic[child] = history_from_ns(samples, f"{self.where} /tf {self._parent[child]} -> {child}")
        self._samples.clear()

    @property
    def frames(self) -> set[str]:
        return set(self._parent) | set(self._parent.values())

    def __contains__(self, frame: str) -> bool:
        return frame.lstrip("/") in self.frames

    def chain(self, frame: str) -> list[str]:
        """`frame` and its ancestors up to the root of its tree."""
        out = [frame.lstrip("/")]
        while out[-1] in self._parent:
            out.append(self._parent[out[-1]])
            if len(out) > 64:
                raise PoseError(f"{self.where}: the tf tree has a cycle through {out[-1]!r}")
        return out

    def root(self, frame: str) -> str:
        return self.chain(frame)[-1]

    def is_static(self, frame: str, up_to: str) -> bool:
        chain = self.chain(frame)
        return all(c in self._static for c in chain[: chain.index(up_to)])

    def lookup(self, target: str, frame: str, stamp_s: float) -> np.ndarray:
        """T_target_frame at `stamp_s`, through the two frames' common ancestor."""
        a, b = self.chain(target), self.chain(frame)
        common = next((f for f in b if f in a), None)
        if common is None:
            raise PoseError(f"{self.where}: no transform between {target!r} and {frame!r}: {target!r}'s tf chain "
                            f"{' -> '.join(a)} and {frame!r}'s {' -> '.join(b)} do not meet; record the missing "
                            "transform (e.g. the camera's /tf_static or odom -> base_link on /tf)")
        return np.linalg.inv(self._up(a, common, stamp_s)) @ self._up(b, common, stamp_s)

    def _up(self, chain: list[str], ancestor: str, stamp_s: float) -> np.ndarray:
        T = np.eye(4)
        for child in chain[: chain.index(ancestor)]:
            edge = self._static.get(child)
            if edge is None:
                edge = pose_inside(self._dynamic[child], stamp_s)
            T = edge @ T
        return T

    def world_of(self, frame: str) -> str:
        """The REP 105 world frame above `frame` (map before odom); `PoseError` naming where the chain stops."""
        frame = frame.lstrip("/")
        if frame not in self:
            known = ", ".join(sorted(self.frames)) or "none"
            raise PoseError(f"{self.where}: frame {frame!r} is not in the bag's tf tree (frames: {known}); give "
                            "the camera's optical frame with --camera-frame")
        chain = self.chain(frame)
        for world in WORLD_FRAMES:
            if world in chain:
                return world
        raise PoseError(f"{self.where}: missing transform: the tf chain {' -> '.join(chain)} stops at {chain[-1]!r}"
                        f" with no parent (no transform with child {chain[-1]!r} on /tf or /tf_static), so the "
                        "camera cannot be placed in map or odom; record it, or give odometry with --odom-topic")
