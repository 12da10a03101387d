"""`Server`: the workstation half. Answers robots' frames with decisions over Zenoh, one robot at a time.

A Zenoh queryable on `dynam3d/robot/*/*` takes each robot's HELLO and FRAME messages into a queue; the main thread
decodes the frame, runs perception, memory and policy (the same `LocalStepProvider` a local run uses) and replies
with the decision, tagged with the frame's stamp and sequence number, the token counts and its stage timings. Only
robot ids given with `--robots` are answered; any other is refused and logged, as is a peer of another schema.
The robot's memory is saved after each reply.
"""

from __future__ import annotations

import logging
import os
import queue
import time
from dataclasses import dataclass
from typing import Any

from runtime.errors import Dynam3DError
from runtime.profiling import StageTimer
from runtime.remote.codec import DecisionReply, decode_frame, encode_decision
from runtime.remote.robots import RobotTable
from runtime.remote.schema import FRAME, HELLO, REFUSED, SCHEMA_VERSION, WELCOME, Message, pack, unpack
from runtime.remote.transport import KEY_PREFIX, describe, open_session

log = logging.getLogger(__name__)


@dataclass
class Faults:
    """Injected faults for the two-process tests (hidden serve options); all off by default."""

    exit_at_frame: int = 0  # exit the process, without replying, when this many frames have arrived
    fail_at_frame: int = 0  # raise inside the step when this many frames have arrived (once)
    delay_s: float = 0.0  # wait this long before each reply
    stamp_offset_s: float = 0.0  # tag replies with a stamp this far off the frame's
    schema_version: int = SCHEMA_VERSION  # speak another schema version


class Server:
    """Serves decisions for the robots in `robots` as `server_id` over the session opened from `config`."""

    def __init__(self, table: RobotTable, server_id: str, robots: list[str], config: Any,
                 faults: Faults | None = None, viz: Any = None, viz_robot: str | None = None) -> None:
        self.table, self.server_id, self.robots = table, server_id, set(robots)
        self.viz, self.viz_robot = viz, viz_robot  # `--viz`: one robot's steps drawn (after its reply is sent)
        self.faults = faults or Faults()
        self.frames_seen = 0
        self._queue: queue.Queue = queue.Queue()
        log.info("%s", describe(config))
        self.session = open_session(config)
        self.zid = str(self.session.zid())
        self._queryable = self.session.declare_queryable(f"{KEY_PREFIX}/*/*", self._queue.put)

    def serve_forever(self, stop: Any) -> None:
        """Answer queries until `stop.requested` (a `StopRequest`)."""
        print(f"serving as {self.server_id} (zenoh id {self.zid}) for robots {', '.join(sorted(self.robots))}",
              flush=True)
        while not stop.requested:
            try:
                query = self._queue.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                self.handle(query)
            except Exception as exc:  # one bad step must not take the server down for every robot
                log.exception("answering %s failed", query.key_expr)
                self._refuse(query, str(query.key_expr).split("/")[2], f"server error: {exc}")
            finally:
                query.drop()

    def close(self) -> None:
        self._queryable.undeclare()
        self.session.close()
        self.table.saver.flush()

    # ------------------------------------------------------------------------------------------------ one query
    def handle(self, query: Any) -> None:
        """Answer one query (HELLO or FRAME); refusals are replied as REFUSED and logged."""
        t_recv, wall_recv = time.perf_counter(), time.time()
        key = str(query.key_expr)
        robot_id = key.split("/")[2]
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            msg = unpack(payload, me="server", peer=f"robot {robot_id}", version=self.faults.schema_version)
        except Dynam3DError as exc:
            self._refuse(query, robot_id, str(exc))
            return
        if robot_id not in self.robots or msg.header.get("robot_id") != robot_id:
            self._refuse(query, robot_id, f"robot id {msg.header.get('robot_id')!r} is not known to server "
                                          f"{self.server_id}; start it with --robots {robot_id}")
            return
        if msg.kind == HELLO:
            self._reply(query, WELCOME, {"server_id": self.server_id, "robot_id": robot_id, "zid": self.zid,
                                         "preset": self.table.build.preset, "compat": self.table.profile.name})
        elif msg.kind == FRAME:
            self._step(query, robot_id, msg, t_recv, wall_recv)
        else:
            self._refuse(query, robot_id, f"unexpected {msg.kind_name} message")

    def _step(self, query: Any, robot_id: str, msg: Message, t_recv: float, wall_recv: float) -> None:
        self.frames_seen += 1
        if self.faults.exit_at_frame and self.frames_seen >= self.faults.exit_at_frame:
            log.error("fault injection: exiting at frame %d without replying", self.frames_seen)
            self.table.saver.flush()  # the crash comes after the last step's memory is on disk (deterministic tests)
            os._exit(3)
        if self.faults.fail_at_frame and self.frames_seen == self.faults.fail_at_frame:
            raise RuntimeError(f"fault injection: step failed at frame {self.frames_seen}")
        try:
            state = self.table.get(robot_id, msg.header.get("memory_limits"))
        except Dynam3DError as exc:  # the robot's [memory] section is refused: say so to the robot, serve the others
            self._refuse(query, robot_id, f"robot {robot_id}'s [memory] section: {exc}")
            return
        timer = StageTimer()
        base_s = timer.now_s() - (time.perf_counter() - t_recv)  # the frame's receipt in the timer's time base
        try:
            with timer.stage("frame_decode"):
                frame = decode_frame(msg)
        except Dynam3DError as exc:
            self._refuse(query, robot_id, str(exc))
            return
        self.table.sync_episode(state, msg.header)
        decided = state.provider.decide(frame, str(msg.header.get("instruction", "")), int(msg.header["step"]), timer)
        state.frames += 1
        if self.faults.delay_s:
            time.sleep(self.faults.delay_s)
        stages = [[s.stage, (s.start_s - base_s) * 1e3, s.duration_s * 1e3] for s in timer.spans]
        reply = DecisionReply(
            server_id=self.server_id, robot_id=robot_id, seq=int(msg.header["seq"]),
            frame_stamp_s=frame.stamp_s + self.faults.stamp_offset_s, action=decided.action, text=decided.text,
            policy=decided.policy, memory=decided.memory, stages_ms=stages,
            server_ms=(time.perf_counter() - t_recv) * 1e3, received_wall_s=wall_recv, replied_wall_s=time.time(),
            memory_summary=state.memory.summary(), history=state.policy.history.entries,
        )
        self._send(query, encode_decision(reply, version=self.faults.schema_version))
        if self.viz is not None and robot_id == self.viz_robot:
            action = decided.action.describe() if decided.action is not None else "hold"
            self.viz.log_step(int(msg.header["step"]), frame, state.memory,
                              f"{robot_id}: {action}" + (f" ({decided.text.strip()})" if decided.text else ""),
                              segments=getattr(state.provider, "last_segments", None), stage_ms=timer.step_ms(0))
        self.table.save(state)
        log.info("robot %s step %s: %s (%.0f ms)", robot_id, msg.header["step"], decided.action.describe(),
                 reply.server_ms)

    def _reply(self, query: Any, kind: int, header: dict) -> None:
        self._send(query, pack(kind, header, version=self.faults.schema_version))

    def _send(self, query: Any, data: bytes) -> None:
        query.reply(query.key_expr, data)

    def _refuse(self, query: Any, robot_id: str, reason: str) -> None:
        log.warning("refused a message on %s (robot %s): %s", query.key_expr, robot_id, reason)
        self._reply(query, REFUSED, {"server_id": self.server_id, "robot_id": robot_id, "reason": reason})
