"""`StageTimer`: nvblox-style named timers. Each `with timer.stage("clip"):` records one span of the current step.

Spans feed three outputs: the p50/p95/max table that `dynam3d profile` and `make demo` print, a Chrome trace JSON
(opens in Perfetto or chrome://tracing), and a stacked-bar PNG of per-step stage times.
"""

from __future__ import annotations

import json
import threading
import time
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import NamedTuple

import numpy as np

# Tableau-20 in BGR order: neighbouring stages get clearly different colours
PALETTE_BGR = [
    (180, 119, 31), (14, 127, 255), (44, 160, 44), (40, 39, 214), (189, 103, 148), (75, 86, 140), (194, 119, 227),
    (127, 127, 127), (34, 189, 188), (207, 190, 23), (232, 199, 174), (120, 187, 255), (138, 223, 152),
    (150, 152, 255), (213, 176, 197), (148, 156, 196), (210, 182, 247), (199, 199, 199), (141, 219, 219),
    (229, 218, 158),
]


class Span(NamedTuple):
    """One timed stage: which step, which stage, start (monotonic s, relative to the timer's origin), duration.

    A named tuple: the loop records about fifteen a step, and a frozen dataclass costs several times more to make."""

    step: int
    stage: str
    start_s: float
    duration_s: float
    thread: int


class StageTimer:
    """Collects spans per step; thread-safe so perception threads can time their own stages."""

    def __init__(self) -> None:
        self._origin = time.perf_counter()
        self._spans: list[Span] = []
        self._lock = threading.Lock()
        self.step = 0

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time the enclosed block as stage `name` of the current step (also when it raises)."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            t1 = time.perf_counter()
            self.add(name, t0 - self._origin, t1 - t0)

    def now_s(self) -> float:
        """Seconds since the timer's origin, the time base of `add`'s `start_s`."""
        return time.perf_counter() - self._origin

    def add_interval(self, name: str, start_perf_s: float, end_perf_s: float) -> None:
        """Record a span measured elsewhere with `time.perf_counter` readings (the policy's parts)."""
        self.add(name, start_perf_s - self._origin, end_perf_s - start_perf_s)

    def add(self, name: str, start_s: float, duration_s: float) -> None:
        """Record a span measured elsewhere (for example inside a worker thread)."""
        span = Span(self.step, name, start_s, duration_s, threading.get_ident())
        with self._lock:
            self._spans.append(span)

    def next_step(self) -> None:
        """Close the current step; later spans belong to the next one."""
        self.step += 1

    def step_ms(self, step: int) -> dict[str, float]:
        """Milliseconds per stage of one step (a stage run twice is summed); scans back from the newest span, so a
        step just closed costs its own spans, not the run's."""
        out: dict[str, float] = {}
        with self._lock:
            for span in reversed(self._spans):
                if span.step < step:
                    break
                if span.step == step:
                    out[span.stage] = out.get(span.stage, 0.0) + span.duration_s * 1e3
        return dict(reversed(out.items()))

    @property
    def spans(self) -> list[Span]:
        with self._lock:
            return list(self._spans)

    def stage_names(self) -> list[str]:
        """Stages in the order they first appeared."""
        seen: dict[str, None] = {}
        for s in self.spans:
            seen.setdefault(s.stage, None)
        return list(seen)

    def per_step_ms(self) -> dict[str, np.ndarray]:
        """Milliseconds per stage per step (a stage run twice in a step is summed; absent = 0)."""
        steps = sorted({s.step for s in self.spans})
        index = {st: i for i, st in enumerate(steps)}
        out: dict[str, np.ndarray] = defaultdict(lambda: np.zeros(len(steps)))
        for s in self.spans:
            out[s.stage][index[s.step]] += s.duration_s * 1e3
        return {name: out[name] for name in self.stage_names()}

    def summary(self, skip_steps: int = 0) -> dict[str, dict[str, float]]:
        """p50 / p95 / max (ms) and share of the per-step total for each stage, ignoring the first `skip_steps`."""
        table = {name: v[skip_steps:] for name, v in self.per_step_ms().items()}
        total = sum(float(v.sum()) for v in table.values()) or 1.0
        out = {}
        for name, v in table.items():
            if v.size == 0:
                continue
            out[name] = {
                "p50_ms": float(np.percentile(v, 50)),
                "p95_ms": float(np.percentile(v, 95)),
                "max_ms": float(v.max()),
                "share": float(v.sum()) / total,
            }
        return out

    def format_table(self, skip_steps: int = 0) -> str:
        """The summary as an aligned text table, one row per stage."""
        rows = self.summary(skip_steps)
        lines = [f"{'stage':<22}{'p50 ms':>10}{'p95 ms':>10}{'max ms':>10}{'share':>8}"]
        for name, r in rows.items():
            lines.append(f"{name:<22}{r['p50_ms']:>10.2f}{r['p95_ms']:>10.2f}{r['max_ms']:>10.2f}{r['share']:>8.1%}")
        return "\n".join(lines)

    def write_chrome_trace(self, path: Path) -> Path:
        """Write the spans as Chrome trace events ("X" complete events, microseconds)."""
        events = [
            {
                "name": s.stage,
                "cat": "step",
                "ph": "X",
                "ts": s.start_s * 1e6,
                "dur": s.duration_s * 1e6,
                "pid": 1,
                "tid": s.thread,
                "args": {"step": s.step},
            }
            for s in self.spans
        ]
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"traceEvents": events, "displayTimeUnit": "ms"}))
        return path

    def write_png(self, path: Path, width_px: int = 960, height_px: int = 480) -> Path:
        """Stacked bars of per-step stage times with a legend, drawn with OpenCV (no matplotlib on the robot)."""
        import cv2

        per = self.per_step_ms()
        img = np.full((height_px, width_px, 3), 255, np.uint8)
        if not per:
            cv2.imwrite(str(path), img)
            return Path(path)
        names = list(per)
        n_steps = len(next(iter(per.values())))
        totals = np.sum(np.stack(list(per.values())), axis=0)
        top = max(float(totals.max()), 1e-3)
        left, right, bottom, head = 60, 200, 40, 20
        plot_w, plot_h = width_px - left - right, height_px - bottom - head
        bar_w = max(1, plot_w // max(n_steps, 1))
        colours = [PALETTE_BGR[i % len(PALETTE_BGR)] for i in range(len(names))]
        for i in range(n_steps):
            y = height_px - bottom
            for name, colour in zip(names, colours):
                h = int(round(per[name][i] / top * plot_h))
                if h > 0:
                    cv2.rectangle(img, (left + i * bar_w, y - h), (left + (i + 1) * bar_w - 1, y), colour, -1)
                y -= h
        cv2.line(img, (left, head), (left, height_px - bottom), (0, 0, 0), 1)
        cv2.line(img, (left, height_px - bottom), (left + plot_w, height_px - bottom), (0, 0, 0), 1)
        cv2.putText(img, f"{top:.0f} ms", (2, head + 10), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
        cv2.putText(img, "step", (left + plot_w // 2, height_px - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
        for i in range(0, n_steps, max(1, n_steps // 10)):
            cv2.putText(img, str(i), (left + i * bar_w + 2, height_px - bottom + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                        (0, 0, 0), 1)
        for k, (name, colour) in enumerate(zip(names, colours)):
            y = head + 18 * k + 10
            cv2.rectangle(img, (width_px - right + 10, y - 9), (width_px - right + 22, y + 1), colour, -1)
            cv2.putText(img, name, (width_px - right + 28, y), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1)
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(path), img):
            raise OSError(f"could not write {path}")
        return path
