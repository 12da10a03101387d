"""Committed bench results are current: each carries its provenance and was produced after the last commit to the
code it times (`provenance.code_paths`, written by `bench.common.BenchRun.write`), on a clean tree.

A result that fails here is rerun with `make bench-NAME` on a committed tree and its JSON committed. Results that
have not been rerun since provenance was introduced are listed in `NOT_RERUN` with the reason: they are expected to
fail (strict xfail), so the day one is rerun the list must shrink, and a new stale result fails outright.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from bench.common import BenchRun

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
NOT_RERUN: dict[str, str] = {}  # every committed result has been rerun with provenance


def _git(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, timeout=60)


def staleness_problem(result: dict, name: str) -> str | None:
    """Why a result cannot be trusted as the numbers of the current code, or None when it can."""
    prov = result.get("provenance")
    if not isinstance(prov, dict):
        return f"{name}.json has no provenance block: rerun `make bench-{name}` (bench/common.py BenchRun.write)"
    for key in ("git_rev", "dirty", "code_paths", "command", "started_utc", "machine", "versions"):
        if key not in prov:
            return f"{name}.json provenance lacks {key!r}: rerun the bench with the current bench/common.py"
    rev, paths = prov["git_rev"], prov["code_paths"]
    if prov["dirty"]:
        return f"{name}.json was measured on a dirty tree ({', '.join(prov.get('dirty_paths', [])[:5])}): rerun it " \
               "after committing"
    if not paths:
        return f"{name}.json lists no code_paths: pass the code the bench times to BenchRun.write"
    if _git("cat-file", "-e", f"{rev}^{{commit}}").returncode != 0:
        return f"{name}.json: git_rev {rev} is not in this clone's history (shallow clone? `git fetch --unshallow`)"
    last = _git("log", "-1", "--format=%H", "--", *paths).stdout.strip()
    if last and _git("merge-base", "--is-ancestor", last, rev).returncode != 0:
        return f"{name}.json was measured at {rev[:10]}, before {last[:10]} changed {', '.join(paths)}: rerun " \
               f"the bench (make bench) and commit its JSON"
    return None


def _results() -> list[Path]:
    return sorted(RESULTS.glob("*.json"))


@pytest.mark.parametrize("path", [
    pytest.param(p, id=p.stem, marks=[pytest.mark.xfail(strict=True, reason=NOT_RERUN[p.stem])]
                 if p.stem in NOT_RERUN else []) for p in _results()
])
def test_committed_result_is_current(path: Path) -> None:
    problem = staleness_problem(json.loads(path.read_text()), path.stem)
    assert problem is None, problem


def test_results_are_tracked_by_git() -> None:
    """The README cites them, so they must be in the repository, not only on the machine that ran the bench."""
    tracked = set(_git("ls-files", "bench/results").stdout.split())
    untracked = [p.name for p in _results() if f"bench/results/{p.name}" not in tracked]
    assert not untracked, f"bench results not committed: {untracked} (`git add bench/results/`)"


def test_not_rerun_names_only_existing_results() -> None:
    assert set(NOT_RERUN) <= {p.stem for p in _results()}


def test_a_result_older_than_its_code_is_stale() -> None:
    """The check can fail: a result claimed at the first commit, for code changed since, is reported stale."""
    first = _git("rev-list", "--max-parents=0", "HEAD").stdout.split()[0]
    result = {"provenance": {"git_rev": first, "dirty": False, "code_paths": ["bench/common.py"], "command": "x",
                             "started_utc": "x", "machine": {}, "versions": {}}}
    problem = staleness_problem(result, "fake")
    assert problem is not None and "rerun" in problem
    head = _git("rev-parse", "HEAD").stdout.strip()
    result["provenance"]["git_rev"] = head
    assert staleness_problem(result, "fake") is None
    result["provenance"]["dirty"] = True
    assert "dirty" in staleness_problem(result, "fake")


def test_bench_run_writes_provenance(tmp_path: Path) -> None:
    run = BenchRun.start([str(REPO / "bench" / "memory.py"), "--x", "/tmp/elsewhere"])
    out = run.write(tmp_path / "r.json", {"value_ms_p50": 1.0}, ["bench/common.py"])
    prov = json.loads(out.read_text())["provenance"]
    # the script as `python -m bench.memory` gives it (absolute), recorded relative to the repository
    assert prov["command"].split(" ", 1)[1] == "bench/memory.py --x /tmp/elsewhere"
    assert str(REPO) not in prov["command"] and prov["code_paths"] == ["bench/common.py"]
    assert prov["git_rev"] and isinstance(prov["dirty"], bool)
    assert prov["machine"]["cores"] >= 1 and "load_before" in prov["machine"] and "load_after" in prov["machine"]
    assert "numpy" in prov["versions"] and "onnxruntime" in prov["versions"]
    with pytest.raises(ValueError, match="not in the repository"):
        run.write(tmp_path / "s.json", {}, ["bench/no_such_file.py"])
    assert not (tmp_path / "s.json").exists()
