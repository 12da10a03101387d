"""`RemoteStepProvider`: the robot half. Sends each frame to `dynam3d serve` and returns the decision it answers.

The robot keeps the camera, odometry, the bridge, the safety gate and the run folder; only the decision is remote.
The loop is stop-and-go, so while the robot waits for an answer the base is at rest. Rules for an answer:

- only from the configured `server_id` (any other server's reply is refused and logged);
- tagged with this frame's sequence number and stamp (an answer to another frame is discarded);
- not older than `decision_max_age_s` since the frame was taken (else discarded: the loop reads a fresh frame);
- no answer (the server died, the link dropped): the same frame is sent again until the server is back; after
  `server_lost_s` without one the episode ends with `halted:server_lost`.
"""

from __future__ import annotations

import logging
import queue
import time
import uuid
from typing import Any

import numpy as np

from runtime.errors import Dynam3DError
from runtime.frames import Frame
from runtime.loop.step_provider import Decision, StepHalted
from runtime.profiling import StageTimer
from runtime.remote.codec import DecisionReply, decode_decision, encode_frame, prepare_frame_blobs
from runtime.remote.netstats import NetworkStats
from runtime.remote.schema import DECISION, HELLO, REFUSED, WELCOME, RemoteError, SchemaMismatch, pack, unpack
from runtime.remote.settings import RemoteConfig
from runtime.remote.transport import describe, hello_key, open_session, step_key

log = logging.getLogger(__name__)
RETRY_PAUSE_S = 0.05  # between attempts while the server is away (a query without a server ends at once)
QUERY_END_GRACE_S = 1.0  # past its timeout, how long to wait for a query's end before taking it as no answer


class RemoteStepProvider:
    """Decides frames on the server at `config`'s endpoint for robot `robot_id`, trusting only `settings.server_id`."""

    def __init__(self, config: Any, robot_id: str, settings: RemoteConfig, max_steps: int = 50,
                 memory_limits: dict | None = None) -> None:
        self.robot_id, self.settings, self.max_steps = robot_id, settings, max_steps
        self.memory_limits = dict(memory_limits or {})  # the robot file's [memory]: the server bounds our map with it
        self.episode = uuid.uuid4().hex[:12]
        self.seq = 0
        self.history: list[str] = []
        self.stats = NetworkStats()
        self.memory_summary: dict = {}
        self.server_zid = ""
        log.info("%s", describe(config))
        self.session = open_session(config)

    def close(self) -> None:
        self.session.close()

    def prepare(self, frame: Frame) -> Frame:
        """Compress the frame on the reader thread, ahead of its step (recordings and the live camera)."""
        return prepare_frame_blobs(frame, self.settings.jpeg_quality)

    def memory_points(self) -> np.ndarray | None:
        """The memory is on the server: the robot's gate checks the corridor on its own depth only."""
        return None

    # ------------------------------------------------------------------------------------------------ exchange
    def _ask(self, key: str, payload: bytes, timeout_s: float, want: int, match: dict) -> tuple[str, Any]:
        """One query: ("ok", message), ("stale", reason) or ("none", reason). Raises on a refusal or a mismatch."""
        import zenoh

        # the replies come through a callback into a queue, and the end of the query (every answer in, or the
        # timeout) as None: a blocking queue get sleeps, where the channel's recv() wakes every few ms (~0.5 ms of
        # CPU a second of waiting, 1 ms a demo step)
        replies: queue.SimpleQueue = queue.SimpleQueue()
        self.session.get(key, zenoh.handlers.Callback(replies.put, lambda: replies.put(None), indirect=False),
                         payload=payload, timeout=timeout_s, consolidation=zenoh.ConsolidationMode.NONE)
        outcome: tuple[str, Any] = ("none", "no answer")
        while True:
            try:
                reply = replies.get(timeout=timeout_s + QUERY_END_GRACE_S)
            except queue.Empty:  # the query's end never came (the session closed under it): as no answer
                return outcome
            if reply is None:  # the query ended: every answer (or none) is in
                return outcome
            if reply.ok is None:
                outcome = ("none", f"no answer ({reply.err.payload.to_string()})")
                continue
            data = reply.ok.payload.to_bytes()
            msg = unpack(data, me="robot", peer="server")  # SchemaMismatch propagates: the user must fix it
            server_id = msg.header.get("server_id")
            if server_id != self.settings.server_id:
                log.warning("refused a %s from server %r (zenoh id %s): this robot trusts only %r", msg.kind_name,
                            server_id, _zid(reply), self.settings.server_id)
                continue
            if msg.kind == REFUSED:
                raise RemoteError(f"server {server_id} refused robot {self.robot_id}: {msg.header.get('reason')}; "
                                  f"fix what it names (an unknown robot: add it to the server's `dynam3d serve "
                                  f"--robots`, or correct [remote] robot_id)")
            if msg.kind != want or any(msg.header.get(k) != v for k, v in match.items()):
                got = {k: msg.header.get(k) for k in match}
                log.warning("discarded a %s made for another frame (%s, expected %s)", msg.kind_name, got, match)
                outcome = ("stale", f"decision made from another frame ({got}) discarded")
                continue
            self.server_zid = _zid(reply)
            msg.nbytes = len(data)
            return "ok", msg

    def hello(self) -> dict:
        """Handshake before the base is enabled: the right server, the same schema. Waits up to `server_lost_s`."""
        payload = pack(HELLO, {"robot_id": self.robot_id, "episode": self.episode})
        deadline = time.monotonic() + self.settings.server_lost_s
        while True:
            status, got = self._ask(hello_key(self.robot_id), payload, self.settings.server_lost_s, WELCOME, {})
            if status == "ok":
                log.info("server %s (zenoh id %s) answers robot %s: %s build, %s profile", got.header["server_id"],
                         self.server_zid, self.robot_id, got.header.get("preset"), got.header.get("compat"))
                return got.header
            if time.monotonic() > deadline:
                raise RemoteError(f"no dynam3d server {self.settings.server_id!r} answered robot {self.robot_id} "
                                  f"within [remote] server_lost_s = {self.settings.server_lost_s} s ({got}); start "
                                  "`dynam3d serve` on the workstation and check --remote")
            time.sleep(RETRY_PAUSE_S)

    def decide(self, frame: Frame, instruction: str, index: int, timer: StageTimer) -> Decision:
        """Send `frame`, wait for its decision (retrying a lost server), and record the network time per step."""
        t_taken = time.monotonic()
        self.seq += 1
        with timer.stage("frame_encode"):
            payload = encode_frame(frame, {
                "robot_id": self.robot_id, "episode": self.episode, "seq": self.seq, "step": index,
                "instruction": instruction, "max_steps": self.max_steps, "history": self.history,
                "memory_limits": self.memory_limits,
            }, self.settings.jpeg_quality)
        match = {"seq": self.seq, "frame_stamp_s": float(frame.stamp_s)}
        lost_since: float | None = None
        bound_s = self.settings.server_lost_s
        while True:
            t_send, wall_send = time.perf_counter(), time.time()
            # while the server is lost, no attempt may outlast the bound
            wait_s = self.settings.step_timeout_s if lost_since is None else max(
                0.01, bound_s - (time.monotonic() - lost_since))
            try:
                status, got = self._ask(step_key(self.robot_id), payload, wait_s, DECISION, match)
            except Dynam3DError as exc:  # the run is saved; the message says what to fix
                reason = "schema_mismatch" if isinstance(exc, SchemaMismatch) else "server_refused"
                raise StepHalted(reason, str(exc)) from None
            t_back = time.perf_counter()
            if status == "ok":
                break
            if status == "stale":
                return Decision(None, note=got)
            now = time.monotonic()
            if lost_since is None:
                lost_since = now
                self.stats.lost_wall_s = time.time()
                log.warning("server %s: %s; base at rest, waiting up to %.1f s", self.settings.server_id, got,
                            bound_s)
            left_s = bound_s - (now - lost_since)
            if left_s <= 0:
                self.stats.halted_wall_s = time.time()
                raise StepHalted("server_lost", f"server {self.settings.server_id} lost for "
                                 f"{now - lost_since:.1f} s (bound [remote] server_lost_s = {bound_s} s); the base "
                                 "is at rest, the run is saved")
            time.sleep(min(RETRY_PAUSE_S, left_s))
        if lost_since is not None:
            log.info("server %s is back after %.2f s", self.settings.server_id, time.monotonic() - lost_since)
            self.stats.reconnects_s.append(time.monotonic() - lost_since)
            self.stats.reconnected_wall_s.append(time.time())
        with timer.stage("reply_decode"):
            reply = decode_decision(got)
        self.stats.record(timer, reply, t_send, t_back, wall_send, time.time(), len(payload), got.nbytes)
        self.memory_summary, self.history = reply.memory_summary, list(reply.history)
        age_s = time.monotonic() - t_taken
        if age_s > self.settings.decision_max_age_s:
            log.warning("discarded a decision %.2f s after its frame (bound [remote] decision_max_age_s = %s s)",
                        age_s, self.settings.decision_max_age_s)
            return Decision(None, policy=reply.policy,
                            note=f"stale decision discarded ({age_s:.2f} s > {self.settings.decision_max_age_s} s)")
        return Decision(reply.action, reply.text, reply.policy, reply.memory)


def _zid(reply: Any) -> str:
    replier = getattr(reply, "replier_id", None)
    return str(getattr(replier, "zid", "?")) if replier is not None else "?"


__all__ = ["DecisionReply", "RemoteStepProvider"]
