"""Goals that cannot slip: every goal of `bench/goals.py` against the committed figure, the docs' "Goals not met"
table current, and the README citing no missed figure without saying so."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from bench.goals import GOALS, NOT_MET, RESULTS, Goal, all_goals, declared_goals, fmt, judge, not_met_table, verdicts
from tools.bench_summary import DOCS, generated_block, results_table, write_docs

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("verdict", verdicts(), ids=lambda v: v.goal.id)
def test_goal_met_or_named_as_not_met(verdict) -> None:
    goal = verdict.goal
    if verdict.met:
        assert goal.id not in NOT_MET, (
            f"{goal.id} is met again ({verdict.measured}): remove it from bench/goals.py NOT_MET and rerun "
            "`python -m tools.bench_summary --write-docs`")
        return
    assert verdict.value is not None, (
        f"{goal.id}: bench/results/{goal.result}.json has no figure {goal.figure!r}: rerun `make bench-{goal.result}` "
        "(or fix the key in bench/goals.py)")
    assert goal.id in NOT_MET, (
        f"{goal.label}: {verdict.measured} misses its goal ({goal.op} {fmt(goal.target, goal.unit)}); fix it, or "
        f"name it in bench/goals.py NOT_MET with the reason and what would close it")
    why, close = NOT_MET[goal.id]
    assert why.strip() and close.strip(), f"NOT_MET[{goal.id!r}] needs both a reason and what would close it"


def test_not_met_names_only_known_goals() -> None:
    assert set(NOT_MET) <= {g.id for g in all_goals()}, "NOT_MET names a goal that no table or JSON declares"


def test_goal_ids_are_unique_and_files_exist() -> None:
    ids = [g.id for g in all_goals()]
    assert len(ids) == len(set(ids))
    missing = sorted({g.result for g in GOALS if not (RESULTS / f"{g.result}.json").exists()})
    assert not missing, f"goals name results that are not committed: {missing}"


def test_docs_tables_are_generated_from_the_committed_json() -> None:
    text = DOCS.read_text()
    assert generated_block("goals-not-met", text) == not_met_table(), (
        "docs/performance.md's Goals not met table is not the one the JSON gives: run "
        "`.venv/bin/python -m tools.bench_summary --write-docs`")
    assert generated_block("current-results", text) == results_table(), (
        "docs/performance.md's current-results table is out of date: run `python -m tools.bench_summary --write-docs`")


def test_readme_says_missed_when_it_cites_a_missed_figure() -> None:
    readme = (REPO / "README.md").read_text().splitlines()
    bad = []
    for v in verdicts():
        if v.met or v.value is None:
            continue
        value = fmt(v.value, v.goal.unit).split()[0].rstrip("x")
        pattern = re.compile(rf"(?<![\d.]){re.escape(value)}(?![\d])")
        for line in readme:
            if pattern.search(line) and not re.search(r"not met|missed|misses", line, flags=re.I):
                bad.append(f"{v.goal.id} = {value}: {line.strip()[:100]}")
    assert not bad, "the README cites figures that miss their goal without saying so:\n" + "\n".join(bad)


def test_the_check_can_fail(tmp_path: Path) -> None:
    """A figure past its goal is not met, a relative goal uses its reference, a missing figure is not measured, and
    the generated table names an unexplained miss."""
    goal = Goal("g", "r", "a.p95", "<=", 1.5, "ms", "spread", per="a.p50")
    assert judge(goal, {"a": {"p50": 10.0, "p95": 14.0}}).met
    assert not judge(goal, {"a": {"p50": 10.0, "p95": 16.0}}).met
    assert judge(goal, {"a": {"p50": 10.0}}).value is None
    absolute = Goal("h", "r", "x", ">=", 10, "x", "ratio")
    assert not judge(absolute, {"x": 9.9}).met and judge(absolute, {"x": 10}).met
    for name in {g.result for g in GOALS}:
        (tmp_path / f"{name}.json").write_text(json.dumps({}))
    table = not_met_table(tmp_path)
    assert "not measured" in table and "not explained" in table
    # a result that declares its own goals is judged by them
    (tmp_path / "decl.json").write_text(json.dumps({"fast_ms": 7.0, "big_ratio": 12.0, "goals": {
        "fast_ms": 5.0, "big_ratio": 10.0}, "goal_kinds": {"fast_ms": "at_most", "big_ratio": "at_least"}}))
    declared = {g.id: judge(g, json.loads((tmp_path / "decl.json").read_text())) for g in declared_goals(tmp_path)}
    assert not declared["decl.fast_ms"].met and declared["decl.big_ratio"].met
    assert "decl.fast_ms" in not_met_table(tmp_path) and "decl.big_ratio" not in not_met_table(tmp_path)
    (tmp_path / "bad.json").write_text(json.dumps({"x": 1, "goals": {"x": 1}, "goal_kinds": {"x": "roughly"}}))
    with pytest.raises(ValueError, match="at_most or at_least"):
        declared_goals(tmp_path)
    (tmp_path / "bad.json").unlink()
    docs = tmp_path / "performance.md"
    docs.write_text("x\n<!-- generated: current-results -->\nold\n<!-- end: current-results -->\n"
                    "<!-- generated: goals-not-met -->\nold\n<!-- end: goals-not-met -->\n")
    write_docs(docs, tmp_path)
    assert generated_block("goals-not-met", docs.read_text()) == not_met_table(tmp_path)
