"""Every benchmark goal in one table, compared with the committed figures (`tests/test_bench_goals.py`).

A goal names the result file and the dotted key of its figure, how it compares and with what target; `per` makes the
target relative to another figure of the same file (p95 <= 1.5 x p50). A goal that a committed JSON misses fails the
test unless `NOT_MET` names it with the reason and what would close it; `docs/performance.md`'s "Goals not met"
table is generated from this module and the JSON (`python -m tools.bench_summary --write-docs`), so a missed goal is
always written down beside its measured value, and an entry of `NOT_MET` whose goal is met again fails too (remove it).
"""

from __future__ import annotations

import json
import math
import operator
from dataclasses import dataclass
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"

_OPS = {"<=": operator.le, ">=": operator.ge, "==": operator.eq}


@dataclass(frozen=True)
class Goal:
    """One goal: `figure OP target` (or `figure OP target x per` when `per` names a figure)."""

    id: str
    result: str
    figure: str
    op: str
    target: float
    unit: str
    label: str
    per: str | None = None

    def __post_init__(self) -> None:
        if self.op not in _OPS:
            raise ValueError(f"goal {self.id}: op must be one of {sorted(_OPS)}, not {self.op!r}")


@dataclass(frozen=True)
class Verdict:
    goal: Goal
    value: float | None  # None: the figure is missing from the JSON (rerun the bench)
    bound: float | None
    met: bool

    @property
    def measured(self) -> str:
        if self.value is None:
            return "not measured"
        per = f" (bound {fmt(self.bound, self.goal.unit)})" if self.goal.per else ""
        return f"{fmt(self.value, self.goal.unit)}{per}"


def fmt(value: float | None, unit: str) -> str:
    if value is None:
        return "?"
    if isinstance(value, bool):
        text = str(value).lower()
    elif isinstance(value, int) or float(value).is_integer() and abs(value) >= 10:
        text = f"{value:.0f}"
    elif abs(value) < 10:
        text = f"{value:.3g}"
    else:
        text = f"{value:.1f}"
    return f"{text}x" if unit == "x" else f"{text} {unit}".strip()


def lookup(data: dict, dotted: str) -> object:
    """`data["a"]["b"]` for "a.b"; a level may itself hold dots only where it is a number ("update_ms_p50.100000")."""
    node: object = data
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


GOALS: tuple[Goal, ...] = (
    # memory (bench/memory.py), the loop's full variant (bench/loop.py) and the offload overhead (bench/offload.py)
    # declare their goals in the JSON itself (`goals` + `goal_kinds`, each the figure of the same key): see
    # `declared_goals`
    # offload (bench/offload.py): the figures its `goals` block does not declare
    Goal("offload_bytes_up_d435", "offload", "real_d435_640x480.jpeg90.bytes_up_per_step", "<=", 300000, "B",
         "offload: bytes up per real D435 640x480 frame"),
    Goal("offload_server_lost_to_halt", "offload", "faults.server_lost_to_halt_ms", "<=", 1100.0, "ms",
         "offload: server killed -> robot halted"),
    # the web view must not slow the step (bench/loop.py viz_web row: the steps with and without --viz web, paired)
    Goal("loop_viz_web_p95_delta", "loop", "builds.tiny.viz_web.viz_overhead_p95_delta_ms", "<=", 3.0, "ms",
         "step overhead p95 with --viz web minus without, tiny"),
    # ROS 2 bags (bench/sources.py): reading a bag against the project's own MCAP, same frames, 640x480
    Goal("bag_extra_ms_p50_mcap", "sources", "bag_extra_ms.bag_mcap.p50", "<=", 5.0, "ms",
         "ROS 2 bag (MCAP storage) read minus own MCAP read, p50 per frame"),
    Goal("bag_extra_ms_p50_sqlite3", "sources", "bag_extra_ms.bag_sqlite3.p50", "<=", 5.0, "ms",
         "ROS 2 bag (sqlite3 storage) read minus own MCAP read, p50 per frame"),
    # perception (bench/perception.py)
    Goal("segmenter_iou_heldout_mean", "perception", "segmenter_iou_heldout_mean", ">=", 0.75, "",
         "weight-free segmenter mean best-match IoU, held-out seeds of both families"),
    Goal("segmenter_iou_heldout_min_family", "perception", "segmenter_iou_heldout_min_family", ">=", 0.72, "",
         "weight-free segmenter mean best-match IoU, held-out seeds, weakest family"),
    Goal("segmenter_cpu_ms_p50", "perception", "segmenter_cpu_ms_p50", "<=", 15.0, "ms",
         "weight-free segmenter CPU p50 per 640x480 frame"),
    # soak (bench/soak.py)
    Goal("soak_rss_ratio", "soak", "rss_mb.ratio", "<=", 1.1, "x", "soak: RSS last 1k / first 1k frames"),
    Goal("soak_update_p99_ratio", "soak", "update_ms_p99.ratio", "<=", 1.2, "x",
         "soak: update p99 last 1k / first 1k frames"),
    Goal("soak_capped_rss_ratio", "soak_capped", "rss_mb.ratio", "<=", 1.1, "x",
         "soak, max_points alone: RSS last 1k / first 1k"),
    Goal("soak_capped_update_p99_ratio", "soak_capped", "update_ms_p99.ratio", "<=", 1.2, "x",
         "soak, max_points alone: update p99 last 1k / first 1k"),
    # safety (bench/safety.py)
    Goal("safety_contacts", "safety", "contacts_total", "==", 0, "", "safety: body contacts, all episodes"),
    Goal("safety_anywhere_lidar_contacts", "safety", "start_anywhere.lidar.contacts_total", "==", 0, "",
         "safety, starting anywhere with the lidar: body contacts"),
    Goal("safety_popup_stop_ms", "safety", "popup_stop.latency_ms.max", "<=", 183.3, "ms",
         "pop-up obstacle: first frame showing it -> zero command, max"),
    Goal("safety_camera_loss_ms", "safety", "camera_loss_stop_ms.max", "<=", 320.0, "ms",
         "camera silent during a motion -> zero command, max"),
)

# goal id -> (why it is not met, what would close it). Only goals a committed JSON misses may be listed.
NOT_MET: dict[str, tuple[str, str]] = {
}


_KINDS = {"at_most": "<=", "at_least": ">="}


def load_result(name: str, results: Path = RESULTS) -> dict | None:
    path = results / f"{name}.json"
    return json.loads(path.read_text()) if path.exists() else None


def _unit(key: str) -> str:
    return "ms" if "_ms" in key else "x" if ("ratio" in key or "scaling" in key or "_over_" in key) else ""


def declared_goals(results: Path = RESULTS) -> list[Goal]:
    """The goals a result declares itself: `goals` {key: target} with `goal_kinds` {key: at_most|at_least}, each
    the figure of the same top-level key (bench/memory.py, loop.py, offload.py write them so). A kind that is not
    one of those two is an error, so a bench cannot declare a goal that is never checked."""
    out = []
    for path in sorted(results.glob("*.json")):
        data = json.loads(path.read_text())
        kinds = data.get("goal_kinds")
        if not isinstance(kinds, dict):
            continue
        for key, target in (data.get("goals") or {}).items():
            if key not in kinds or kinds[key] not in _KINDS:
                raise ValueError(f"{path.name}: goal {key!r} has no goal_kinds entry at_most or at_least")
            out.append(Goal(f"{path.stem}.{key}", path.stem, key, _KINDS[kinds[key]], float(target), _unit(key),
                            f"{path.stem}: {key}"))
    return out


def all_goals(results: Path = RESULTS) -> list[Goal]:
    return [*GOALS, *declared_goals(results)]


def judge(goal: Goal, data: dict | None) -> Verdict:
    """Compare one goal with its figure; a missing file or figure is not met (there is nothing to trust)."""
    value = lookup(data, goal.figure) if data is not None else None
    if not isinstance(value, int | float) or (isinstance(value, float) and math.isnan(value)):
        return Verdict(goal, None, None, False)
    bound: float | None = float(goal.target)
    if goal.per is not None:
        ref = lookup(data, goal.per)
        if not isinstance(ref, int | float):
            return Verdict(goal, float(value), None, False)
        bound = goal.target * float(ref)
    return Verdict(goal, float(value), bound, bool(_OPS[goal.op](value, bound)))


def verdicts(results: Path = RESULTS) -> list[Verdict]:
    cache: dict[str, dict | None] = {}
    out = []
    for goal in all_goals(results):
        if goal.result not in cache:
            cache[goal.result] = load_result(goal.result, results)
        out.append(judge(goal, cache[goal.result]))
    return out


def not_met_table(results: Path = RESULTS) -> str:
    """The "Goals not met" table of docs/performance.md: every missed goal with its value, reason and remedy."""
    rows = ["| goal | target | measured | from | why | what would close it |", "|---|---|---|---|---|---|"]
    for v in verdicts(results):
        if v.met:
            continue
        why, close = NOT_MET.get(v.goal.id, ("**not explained**", "**add it to bench/goals.py NOT_MET**"))
        target = f"{v.goal.op} {fmt(v.goal.target, v.goal.unit)}" + (f" x `{v.goal.per}`" if v.goal.per else "")
        rows.append(f"| {v.goal.label} (`{v.goal.id}`) | {target} | {v.measured} | "
                    f"`bench/results/{v.goal.result}.json` → `{v.goal.figure}` | {why} | {close} |")
    if len(rows) == 2:
        rows.append("| (none: every goal in `bench/goals.py` is met by the committed JSON) | | | | | |")
    return "\n".join(rows)
