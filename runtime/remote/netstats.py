"""Network time and bytes per remote step, as profiler spans and as the `network` section of `profile.json`.

Each step's round trip is split into `net_send` (robot -> server), the server's own stages (`frame_decode`, then
perception, memory and policy under their usual names) plus `server_other` (its bookkeeping and encode), and
`net_receive`; the robot adds `frame_encode` (what its reader thread did not do) and `reply_decode`. The one-way
split uses both machines' wall clocks; when they disagree with the round trip (clocks not in step), the network
time is split evenly instead and `clock_split` says so.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from runtime.profiling import StageTimer


@dataclass
class NetworkStats:
    """Per-step network numbers of one run."""

    steps: list[dict] = field(default_factory=list)
    reconnects_s: list[float] = field(default_factory=list)  # server found lost -> its next answer
    reconnected_wall_s: list[float] = field(default_factory=list)  # wall clock of those answers
    lost_wall_s: float | None = None  # wall clock when the server was last found lost
    halted_wall_s: float | None = None  # wall clock when the episode ended with halted:server_lost

    def record(self, timer: StageTimer, reply: Any, t_send: float, t_back: float, wall_send: float,
               wall_back: float, bytes_up: int, bytes_down: int) -> None:
        """Add one step's spans to `timer` (perf_counter readings `t_send`/`t_back`) and keep its numbers."""
        rtt = t_back - t_send
        server = min(reply.server_ms / 1e3, rtt)
        send, receive = reply.received_wall_s - wall_send, wall_back - reply.replied_wall_s
        clock_split = send >= 0 and receive >= 0 and send + receive <= rtt - server + 0.002
        if not clock_split:
            send = receive = max(rtt - server, 0.0) / 2
        timer.add_interval("net_send", t_send, t_send + send)
        t_server, parts = t_send + send, 0.0
        for name, start_ms, duration_ms in reply.stages_ms:
            begin = t_server + start_ms / 1e3
            timer.add_interval(name, begin, begin + duration_ms / 1e3)
            parts += duration_ms / 1e3
        if server > parts:
            timer.add_interval("server_other", t_server + parts, t_server + server)
        timer.add_interval("net_receive", t_back - receive, t_back)
        self.steps.append({"send_ms": send * 1e3, "server_ms": server * 1e3, "receive_ms": receive * 1e3,
                           "rtt_ms": rtt * 1e3, "bytes_up": bytes_up, "bytes_down": bytes_down,
                           "clock_split": clock_split})

    def summary(self, skip_steps: int = 0) -> dict:
        """p50/p95 of each per-step number (after `skip_steps`), bytes in total, reconnect times."""
        rows = self.steps[skip_steps:] or self.steps
        out: dict = {"steps": len(self.steps), "reconnects_s": self.reconnects_s,
                     "reconnected_wall_s": self.reconnected_wall_s, "lost_wall_s": self.lost_wall_s,
                     "halted_wall_s": self.halted_wall_s,
                     "bytes_up_total": int(sum(r["bytes_up"] for r in self.steps)),
                     "bytes_down_total": int(sum(r["bytes_down"] for r in self.steps))}
        for key in ("send_ms", "server_ms", "receive_ms", "rtt_ms", "bytes_up", "bytes_down"):
            values = np.array([r[key] for r in rows], dtype=float)
            if values.size:
                out[key] = {"p50": float(np.percentile(values, 50)), "p95": float(np.percentile(values, 95))}
        out["clock_split"] = all(r["clock_split"] for r in rows) if rows else None
        return out
