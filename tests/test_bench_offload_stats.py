"""bench-offload's statistics: the median's order-statistic CI, the verdict it gives, and the rounds' balance."""

from __future__ import annotations

import math

from bench.offload import round_setup
from bench.offload_stats import median_ci, paired_overhead


def test_median_ci_has_the_textbook_ranks() -> None:
    # n = 10: ranks 2 and 9 (P(Bin(10, 1/2) <= 1) = 11/1024), coverage 1 - 22/1024; n = 36: ranks 12 and 25
    lo, hi, coverage = median_ci([float(v) for v in (7, 1, 10, 3, 9, 2, 5, 8, 4, 6)])
    assert (lo, hi) == (2.0, 9.0)
    assert math.isclose(coverage, 1 - 22 / 1024)
    lo, hi, coverage = median_ci([float(v) for v in range(1, 37)])
    assert (lo, hi) == (12.0, 25.0)
    assert coverage >= 0.95


def test_median_ci_refuses_too_few_values() -> None:
    lo, hi, coverage = median_ci([1.0, 2.0, 3.0, 4.0, 5.0])
    assert math.isnan(lo) and math.isnan(hi) and coverage == 0.0
    assert paired_overhead([[1.0] * 5], 15.0)["verdict"].startswith("too few pairs (5)")


def test_verdict_says_met_missed_or_not_shown() -> None:
    assert paired_overhead([[float(v) for v in range(0, 12)]], 15.0)["verdict"].startswith("met")
    assert paired_overhead([[float(v) for v in range(20, 32)]], 15.0)["verdict"].startswith("missed")
    straddling = paired_overhead([[float(v) for v in range(5, 29, 2)]], 15.0)
    assert straddling["verdict"].startswith("not shown") and "straddles 15 ms" in straddling["verdict"]
    assert straddling["ci95_ms"][0] < 15.0 < straddling["ci95_ms"][1]


def test_four_rounds_see_each_order_on_each_core_once() -> None:
    halves = ({0}, {1})
    seen = set()
    for j in range(4):
        order, robot, server = round_setup(j, halves)
        assert robot.isdisjoint(server) and robot | server == {0, 1}
        seen.add((order[0], min(robot)))
    assert seen == {("local", 0), ("remote", 0), ("local", 1), ("remote", 1)}
    assert round_setup(0, None)[1:] == (None, None)


def test_rounds_that_disagree_widen_the_interval() -> None:
    # six rounds whose pairs sit near 0, 10, ..., 50 ms: taken as 36 independent pairs the order-statistic CI is
    # [10.5, 40]; resampling whole rounds says the median could be nearer either end, and the verdict takes the wider
    rounds = [[10.0 * k + 0.1 * i for i in range(6)] for k in range(6)]
    got = paired_overhead(rounds, 15.0)
    lo_os, hi_os = got["ci95_ms_order_statistic"]
    lo_bs, hi_bs = got["ci95_ms_round_bootstrap"]
    assert (lo_os, hi_os) == (10.5, 40.0)
    assert lo_bs < lo_os and hi_bs > hi_os
    assert got["ci95_ms"] == [lo_bs, hi_bs] and got["verdict"].startswith("not shown")
    calm = [[5.0 + 0.1 * i for i in range(6)] for _ in range(6)]
    assert paired_overhead(calm, 15.0)["verdict"].startswith("met")
