"""Statistics of bench-offload: the paired remote - local step difference with a confidence interval of its median,
and each process's CPU time per step split by stage (`robot_cpu_split_ms`).

A step's wall time is mostly the models' (1.6 s for the demo build on one CPU core), whose run-to-run spread on a
shared machine is tens of ms, so the difference of two p50s over a few steps says little. The bench pairs each remote
step with the local step of the same index over the same frames (same memory state, same prompt, so the same model
work), alternating which side runs first and which core each side gets, and takes the median of the per-pair
differences. Its 95 % confidence interval is the wider of two: the distribution-free one of order statistics (the
binomial ranks around the median; it assumes the pairs' differences are independent draws around one median) and a
bootstrap that resamples whole rounds (the pairs of one round share its load and drift: under load a round's first
run is often the slow one, so pairs of a round are alike).
"""

from __future__ import annotations

import math

import numpy as np


def _p(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def median_ci(values: list[float], confidence: float = 0.95) -> tuple[float, float, float]:
    """(lower, upper, coverage) of the order-statistic confidence interval of the median of `values`: ranks k and
    n + 1 - k with P(Binomial(n, 1/2) < k) <= (1 - confidence) / 2; (nan, nan, 0) below 6 values (too few for 95 %)."""
    n = len(values)
    alpha = (1.0 - confidence) / 2.0
    k, tail = 0, 0.0
    while k < n:  # the largest k whose lower tail P(X <= k - 1) stays within alpha
        nxt = tail + math.comb(n, k) / 2.0 ** n
        if nxt > alpha:
            break
        tail, k = nxt, k + 1
    if k == 0:
        return float("nan"), float("nan"), 0.0
    ordered = sorted(values)
    return float(ordered[k - 1]), float(ordered[n - k]), 1.0 - 2.0 * tail


def round_bootstrap_ci(rounds: list[list[float]], confidence: float = 0.95, resamples: int = 2000,
                       seed: int = 0) -> tuple[float, float]:
    """Percentile CI of the median of the pooled pairs, resampling whole rounds (pairs of one round share its load
    and drift, so they are not independent draws); (nan, nan) with fewer than 3 rounds."""
    rounds = [r for r in rounds if r]
    if len(rounds) < 3:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(rounds), size=(resamples, len(rounds)))
    medians = [float(np.median(np.concatenate([rounds[i] for i in pick]))) for pick in picks]
    alpha = (1.0 - confidence) / 2.0
    return float(np.quantile(medians, alpha)), float(np.quantile(medians, 1.0 - alpha))


def paired_overhead(rounds: list[list[float]], goal_ms: float, confidence: float = 0.95) -> dict:
    """The goal's figure (median of the per-pair remote - local step ms, `rounds` = each round's pairs) with two CIs
    of it: the order-statistic one (pairs independent) and the round bootstrap (pairs of a round alike); the verdict
    takes the wider span of the two."""
    pairs = [d for r in rounds for d in r]
    lo, hi, coverage = median_ci(pairs, confidence)
    blo, bhi = round_bootstrap_ci(rounds, confidence)
    median = _p(pairs, 50)
    span_lo = lo if math.isnan(blo) else min(lo, blo)
    span_hi = hi if math.isnan(bhi) else max(hi, bhi)
    ci = f"the {confidence:.0%} CI [{span_lo:.1f}, {span_hi:.1f}] ms of the median"
    if math.isnan(lo):
        verdict = f"too few pairs ({len(pairs)}) for a {confidence:.0%} interval"
    elif span_hi <= goal_ms:
        verdict = f"met: {ci} is within {goal_ms:g} ms"
    elif span_lo > goal_ms:
        verdict = f"missed: {ci} is above {goal_ms:g} ms"
    else:
        verdict = f"not shown: {ci} straddles {goal_ms:g} ms (more rounds or a quieter machine would decide it)"
    return {"pairs": len(pairs), "rounds": len(rounds), "median_ms": median, "ci95_ms": [span_lo, span_hi],
            "ci95_ms_order_statistic": [lo, hi], "ci_coverage_order_statistic": coverage,
            "ci95_ms_round_bootstrap": [blo, bhi], "iqr_ms": [_p(pairs, 25), _p(pairs, 75)], "p95_ms": _p(pairs, 95),
            "verdict": verdict}


def stat(values: list[float], step_ms_p50: float) -> dict:
    return {"p50": _p(values, 50), "p95": _p(values, 95),
            "share_of_one_core_p50": _p(values, 50) / max(1e-9, step_ms_p50)}


def cpu_split(robot: list[dict], robot_local: list[dict], server_cpu: list[float], control: list[dict],
              encode_ms: list[float], step_ms_p50: float) -> dict:
    """Each process's CPU time per step (p50/p95, ms and as a share of one core at the remote step's p50), and the
    robot's split by thread and stage. `robot`/`robot_local`: per step, CPU ms by thread group (`control`,
    `transport`, `other`: bench.proc_cpu) between two step lines; `control`: the control thread's own parts per step
    (summary.json's `control_thread_cpu_ms`: `decide` = the frame message's packing, the wait and the reply's decode;
    `gate`; `record`; `step`); `encode_ms`: the frame's JPEG + zstd depth, made on the reader thread, measured on the
    same frames. The monitor runs only while a base drives, so not in a dry run: bench-loop's `monitor_cpu_ms_*`
    measures it."""
    n = min(len(robot), len(control))
    rows = control[:n]
    split = {k: stat([r.get(k, 0.0) for r in rows], step_ms_p50) for k in ("decide", "gate", "record")}
    split["control_other"] = stat([r["step"] - r["decide"] - r.get("gate", 0.0) - r.get("record", 0.0) for r in rows],
                                  step_ms_p50)
    # the control thread between steps: the frame read's hand-over, the step line, the timer's bookkeeping
    split["control_between_steps"] = stat([max(0.0, robot[i]["control"] - rows[i]["step"]) for i in range(n)],
                                          step_ms_p50)
    split["transport"] = stat([r["transport"] for r in robot[:n]], step_ms_p50)  # Zenoh's threads, measured
    split["reader_and_other_threads"] = stat([r["other"] for r in robot[:n]], step_ms_p50)
    split["frame_encode"] = stat(encode_ms, step_ms_p50)  # of which (on the reader thread): JPEG + zstd depth
    split["monitor"] = "not run: a dry run has no base (bench-loop's full variant measures it)"
    total = [sum(r.values()) for r in robot]
    gate = split["gate"]["p50"]
    return {"robot_cpu_ms": stat(total, step_ms_p50),
            "robot_cpu_ms_local": stat([sum(r.values()) for r in robot_local], step_ms_p50),
            "server_cpu_ms": stat(server_cpu, step_ms_p50), "robot_cpu_split_ms": split,
            "robot_cpu_ms_p50_without_gate": _p(total, 50) - gate}
