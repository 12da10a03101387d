"""The generated tables of docs/performance.md, from the committed bench JSON: "Current results" (every figure with
the file and key it comes from and the commit and machine that produced it, so the docs cite only what a JSON holds)
and "Goals not met" (every goal of `bench/goals.py` a committed figure misses, with the reason and the remedy).

    .venv/bin/python -m tools.bench_summary               # print the current-results table
    .venv/bin/python -m tools.bench_summary --goals       # print the goals-not-met table
    .venv/bin/python -m tools.bench_summary --write-docs  # rewrite both tables in docs/performance.md
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

from bench.goals import lookup, not_met_table

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
DOCS = REPO / "docs" / "performance.md"
# each generated table sits between its two markers in docs/performance.md
MARKERS = {"current-results": ("<!-- generated: current-results -->", "<!-- end: current-results -->"),
           "goals-not-met": ("<!-- generated: goals-not-met -->", "<!-- end: goals-not-met -->")}

# (file, dotted key, label, unit)
FIGURES = [
    ("memory", "update_ms_p50_at_1e5_paper", "memory update p50, 1e5 points, paper (Scout bounds, stubbed nets)", "ms"),
    ("memory", "update_ms_p50_at_1e5_reference", "memory update p50, 1e5 points, reference (Scout bounds)", "ms"),
    ("memory", "profiles.paper.map_100000.update_ms_p95", "memory update p95, 1e5 points, paper", "ms"),
    ("memory", "profiles.reference.map_100000.update_ms_p95", "memory update p95, 1e5 points, reference", "ms"),
    ("memory", "update_ms_p50_at_1e6_paper", "memory update p50, 1e6 points, paper", "ms"),
    ("memory", "update_ms_p50_at_1e6_reference", "memory update p50, 1e6 points, reference", "ms"),
    ("memory", "outside_scaling_reference", "update time with 10x more points outside the view (reference)", "x"),
    ("memory", "like_for_like_ratio_at_1e5_reference",
     "public code's cull + append / our cull + insert + density bound (reference)", "x"),
    ("memory", "whole_update_ratio_at_1e5_reference", "public code's cull + append / our whole update (reference)",
     "x"),
    ("loop", "overhead_ms_p95_tiny_full", "tiny step overhead p95 (recorder + active gate)", "ms"),
    ("loop", "gate_ms_p95_tiny_full", "tiny gate with its local map p95 (recorder + active gate)", "ms"),
    ("loop", "overhead_ms_p95_demo_full", "demo step overhead p95 (recorder + active gate)", "ms"),
    ("loop", "gate_ms_p95_demo_full", "demo gate with its local map p95 (recorder + active gate)", "ms"),
    ("loop", "builds.tiny.plain.overhead_ms_p50", "tiny step overhead p50 (plain)", "ms"),
    ("loop", "builds.tiny.plain.overhead_ms_p95", "tiny step overhead p95 (plain)", "ms"),
    ("loop", "builds.tiny.recorder.overhead_ms_p50", "tiny step overhead p50 (recorder on)", "ms"),
    ("loop", "builds.tiny.gate_active.overhead_ms_p50", "tiny step overhead p50 (gate active)", "ms"),
    ("loop", "builds.demo.plain.step_ms_p50", "demo step p50 (plain)", "ms"),
    ("loop", "builds.demo.plain.step_ms_p95", "demo step p95 (plain)", "ms"),
    ("loop", "builds.demo.plain.overhead_ms_p50", "demo step overhead p50 (plain)", "ms"),
    ("loop", "builds.demo.plain.overhead_ms_p95", "demo step overhead p95 (plain)", "ms"),
    ("loop", "builds.demo.recorder.overhead_ms_p50", "demo step overhead p50 (recorder on)", "ms"),
    ("loop", "builds.demo.recorder.overhead_ms_p95", "demo step overhead p95 (recorder on)", "ms"),
    ("loop", "builds.demo.gate_active.overhead_ms_p50", "demo step overhead p50 (gate active)", "ms"),
    ("loop", "builds.demo.gate_active.overhead_ms_p95", "demo step overhead p95 (gate active)", "ms"),
    ("perception", "segmenter_iou_heldout_primitives", "weight-free segmenter mean best-match IoU (held-out seeds, "
     "primitives family)", ""),
    ("perception", "segmenter_iou_heldout_looks", "weight-free segmenter mean best-match IoU (held-out seeds, looks "
     "family)", ""),
    ("perception", "segmenter_cpu_ms_p50", "weight-free segmenter CPU p50 per 640x480 frame", "ms"),
    ("perception", "segmenter_cpu_ms_p95", "weight-free segmenter CPU p95 per 640x480 frame", "ms"),
    ("perception", "builds.demo.stage_sequential_ms_p50", "demo perception stage p50, sequential", "ms"),
    ("perception", "builds.demo.stage_overlapped_ms_p50", "demo perception stage p50, CLIP and segmenter overlapped",
     "ms"),
    ("perception", "paper_clip_random.fp32_ms_p50", "paper-size ViT-L/14@336 CLIP p50, fp32", "ms"),
    ("perception", "paper_clip_random.int8_ms_p50", "paper-size ViT-L/14@336 CLIP p50, int8", "ms"),
    ("bridge", "deadman_stop_ms.p50", "host killed -> simulated base stopped, p50", "ms"),
    ("bridge", "deadman_stop_ms.max", "host killed -> simulated base stopped, max", "ms"),
    ("bridge", "baseline_base_timeout_ms.p50", "baseline: base firmware's own timeout from its last command, p50",
     "ms"),
    ("bridge", "stale_abort_ms.agilex.p50", "stale feedback -> abort (AgileX), p50", "ms"),
    ("bridge", "estop_abort_ms.p50", "e-stop -> abort, p50", "ms"),
    ("sim", "cases.640x480.scene.median_ms", "sim render 640x480, full scene, p50", "ms"),
    ("sim", "cases.640x480.objects_overhead_ratio", "sim render, full scene / rooms only", "x"),
    ("safety", "episodes", "safety: randomized sim episodes", ""),
    ("safety", "contacts_total", "safety: body contacts, all episodes (goal 0)", ""),
    ("safety", "contacts_never_in_view", "safety: of those, with an object no frame had shown", ""),
    ("safety", "baseline_old_gate.contacts_total", "safety baseline: contacts with the old gate, same episodes", ""),
    ("safety", "popup_stop.latency_ms.max", "pop-up obstacle: first frame showing it -> zero command, max", "ms"),
    ("safety", "popup_stop.margin_m.min", "pop-up obstacle: distance left at rest, min", "m"),
    ("safety", "camera_loss_stop_ms.max", "camera silent during a motion -> zero command, max", "ms"),
    ("offload", "builds.tiny.sim_640x480.offload_overhead_ms_p50",
     "offload: remote - local step, median of paired steps, tiny, 640x480", "ms"),
    ("offload", "builds.tiny.sim_640x480.offload_in_step_ms_p50", "offload: split's own spans per step p50, tiny, "
     "640x480", "ms"),
    ("offload", "real_d435_640x480.jpeg90.bytes_up_per_step", "offload: bytes up per real D435 640x480 frame", "B"),
    ("offload", "faults.server_lost_to_halt_ms", "offload: server killed -> robot halted", "ms"),
    ("offload", "faults.reconnect_s", "offload: server restarted -> first answer", "s"),
    ("soak", "frames", "soak: frames of lifelong memory (tiny build, Scout bounds)", ""),
    ("soak", "rss_mb.ratio", "soak: RSS last 1k / first 1k frames (goal <= 1.1)", "x"),
    ("soak", "rss_minus_map_mb.ratio", "soak: RSS minus the map's own bytes, last 1k / first 1k frames", "x"),
    ("soak", "update_ms_p99.ratio", "soak: update p99 last 1k / first 1k frames (goal <= 1.2)", "x"),
    ("soak", "update_ms_p99.last_1k", "soak: update p99, last 1k frames", "ms"),
    ("soak", "update_ms_p99_sequential.ratio", "soak: update p99 last 1k / first 1k frames, in time (no goal)", "x"),
    ("soak_capped", "rss_mb.ratio", "soak, max_points alone (20,000, no density bound): RSS last 1k / first 1k", "x"),
    ("soak_capped", "update_ms_p99.ratio", "soak, max_points alone: update p99 last 1k / first 1k", "x"),
    ("soak_capped", "update_ms_p99_sequential.ratio", "soak, max_points alone: update p99 last 1k / first 1k, in time",
     "x"),
]


def _fmt(value: object, unit: str) -> str:
    if isinstance(value, float):
        text = f"{value:.3g}" if abs(value) < 10 else f"{value:.0f}"
    else:
        text = str(value)
    return f"{text} {unit}".strip() if unit != "x" else f"{text}x"


def results_table(results: Path = RESULTS) -> str:
    rows = ["| figure | value | from | commit, machine |", "|---|---|---|---|"]
    for name, key, label, unit in FIGURES:
        path = results / f"{name}.json"
        if not path.exists():
            continue
        data = json.loads(path.read_text())
        value = lookup(data, key)
        if value is None:
            continue
        prov = data.get("provenance") or {}
        machine = prov.get("machine", {})
        where = (f"{prov.get('git_rev', '')[:10]}, {machine.get('model', '?')} x{machine.get('cores', '?')}, "
                 f"others {machine.get('others_cpu_share', '?')}") if prov else "old run, no provenance"
        rows.append(f"| {label} | {_fmt(value, unit)} | `bench/results/{name}.json` → `{key}` | {where} |")
    return "\n".join(rows)


def generated_block(name: str, text: str) -> str | None:
    """The table between `name`'s markers in `text`, or None when the markers are missing."""
    start, end = MARKERS[name]
    m = re.search(re.escape(start) + r"\n(.*?)\n" + re.escape(end), text, flags=re.S)
    return m.group(1) if m else None


def write_docs(docs: Path = DOCS, results: Path = RESULTS) -> None:
    text = docs.read_text()
    for name, table in (("current-results", results_table(results)), ("goals-not-met", not_met_table(results))):
        start, end = MARKERS[name]
        if generated_block(name, text) is None:
            raise SystemExit(f"{docs}: markers {start} ... {end} not found; add them where the table belongs")
        block = f"{start}\n{table}\n{end}"
        text = re.sub(re.escape(start) + r"\n.*?\n" + re.escape(end), lambda _m, b=block: b, text, flags=re.S)
    docs.write_text(text)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--goals", action="store_true", help="print the goals-not-met table instead")
    p.add_argument("--write-docs", action="store_true", help="rewrite both tables in docs/performance.md")
    args = p.parse_args(argv)
    if args.write_docs:
        write_docs()
    else:
        print(not_met_table() if args.goals else results_table())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
