"""The docs match the repository: every path README.md and docs/*.md cite exists here (none outside it), every
measured figure (a number with ms, s, MB or x) is in a committed JSON (bench/results, docs/history) or allowed below
with its reason, and no doc speaks of "issue N" or "session N", which a user cannot look up.

The JSONs are read at test time, so when the benches are rerun the docs must be regenerated from them (or this fails
naming the stale figure)."""

from __future__ import annotations

import json
import re

import pytest

from tests.conftest import REPO

DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
ROOTS = "runtime|firmware_bridge|formats|export|models|sim|bench|tests|tools|docs|shared|\\.ci"
PATH = re.compile(r"(?<![\w/.~-])((?:" + ROOTS + r")/[\w./*-]*[\w*/])")
ABSOLUTE = re.compile(r"(?<![\w.])(/(?:work|tmp|home|root|Users|opt)/[\w./-]+)")
FIGURE = re.compile(r"(?<![\w.])(\d+(?:\.\d+)?)\s?(ms|s|MB|x)\b(?!\s?\d)")  # `612 x 580` is a size, not a ratio
PLACEHOLDER = re.compile(r"/[A-Z][A-Z_]*\.")  # bench/results/NAME.json

# paths that are outputs, not inputs: written by a command, never committed
NOT_COMMITTED = {"bench/results/gpu.json": "written by `make bench-gpu` on a GPU machine; none has run it yet"}
# (doc, figure) -> why it is not in a committed JSON
FIGURES_ALLOWED = {
    ("docs/gpu.md", "816 s"): "the export time of the GPU check's build on the 2-core CPU, timed once by hand",
    ("docs/gpu.md", "275 MB"): "host copies per decoder call, computed from the tensor sizes (an estimate)",
    ("docs/remote.md", "120 s"): "a configuration default ([remote] step_timeout_s), not a measurement",
    ("docs/viz.md", "120 s"): "how long the browser test takes under load, a wall-clock observation of the test run",
    ("docs/robustness.md", "517 MB"): "an uncapped soak before the memory bounds existed (history)",
    ("docs/robustness.md", "338 s"): "the duration of that uncapped soak (history)",
    ("docs/robustness.md", "161.2 ms"): "a probe run before the arena fix (history)",
    ("docs/robustness.md", "180 ms"): "a probe run before the scratch fix (history)",
    **{("docs/memory-update.md", f): "paired A/B runs under load while the change was made (not a bench run); "
                                     "the idle bench-memory run is the committed JSON"
       for f in ("5.92 ms", "5.78 ms", "8.89 ms")},
    **{("docs/performance.md", f): "earlier runs of a bench, at the commits the text names (history; their JSON "
                                   "was replaced by later reruns)"
       for f in ("159.8 ms", "68.6 ms", "101.8 ms", "4.13 x", "7.33 x", "23.7 ms", "329 ms", "2341 ms", "2028 ms",
                 "119 ms", "1685 ms", "1791 ms", "1768 ms", "10.3 ms", "13.2 ms")},
}
UNIT_SCALES = {"ms": (1.0, 1000.0), "s": (1.0, 1e-3), "MB": (1.0, 1e-6, 1 / 2**20, 1e-3), "x": (1.0,)}


def _numbers(obj: object, out: list[float]) -> list[float]:
    if isinstance(obj, bool):
        return out
    if isinstance(obj, int | float):
        out.append(float(obj))
    elif isinstance(obj, dict):
        for v in obj.values():
            _numbers(v, out)
    elif isinstance(obj, list):
        for v in obj:
            _numbers(v, out)
    return out


def committed_numbers() -> list[float]:
    out: list[float] = []
    folders = (REPO / "bench" / "results", REPO / "docs" / "history")
    for p in [path for folder in folders for path in sorted(folder.glob("*.json"))]:
        _numbers(json.loads(p.read_text()), out)
    return out


def figure_in(number: str, unit: str, values: list[float]) -> bool:
    """`number unit` as written equals some committed value at the written precision (in its unit or a neighbour)."""
    decimals = len(number.split(".")[1]) if "." in number else 0
    x, half = float(number), 0.5 * 10**-decimals + 1e-12
    return any(abs(v * s - x) <= half for v in values for s in UNIT_SCALES[unit])


def _lines():
    for doc in DOCS:
        for i, line in enumerate(doc.read_text().splitlines(), 1):
            yield doc.relative_to(REPO).as_posix(), i, line


def test_every_cited_path_exists_in_the_repository() -> None:
    missing = []
    for doc, i, line in _lines():
        for m in PATH.finditer(line):
            path = m.group(1)
            if PLACEHOLDER.search(path) or path in NOT_COMMITTED:
                continue
            found = any(REPO.glob(path)) if "*" in path else (REPO / path).exists()
            if not found or path.startswith("shared/"):
                missing.append(f"{doc}:{i}: {path}")
        missing += [f"{doc}:{i}: {m.group(1)} is outside the repository" for m in ABSOLUTE.finditer(line)]
    assert not missing, "paths the docs cite that the repository lacks:\n" + "\n".join(missing)


def test_every_measured_figure_is_in_a_committed_json() -> None:
    values = committed_numbers()
    assert len(values) > 100
    stale = []
    for doc, i, line in _lines():
        for m in FIGURE.finditer(line):
            number, unit = m.groups()
            if len(number.replace(".", "").lstrip("0")) < 2:  # 2 s, 0.3 s: settings and round numbers, not results
                continue
            if (doc, f"{number} {unit}") in FIGURES_ALLOWED or figure_in(number, unit, values):
                continue
            stale.append(f"{doc}:{i}: {number} {unit}")
    assert not stale, "figures in no committed JSON (rerun the bench and regenerate, or allow with a reason):\n" + \
        "\n".join(stale)


def test_the_figure_check_can_fail() -> None:
    values = committed_numbers()
    offload = json.loads((REPO / "bench" / "results" / "offload.json").read_text())
    reconnect_s = offload["faults"]["reconnect_s"]
    assert figure_in(f"{reconnect_s:.2f}", "s", values)
    assert figure_in(f"{reconnect_s * 1000:.0f}", "ms", values)
    assert not figure_in("987654.3", "ms", values)


def test_no_doc_speaks_of_issue_or_session_numbers() -> None:
    bad = [f"{doc}:{i}: {m.group(0)}" for doc, i, line in _lines()
           for m in re.finditer(r"\b(issue|session)s?\s+#?\d+", line, flags=re.IGNORECASE)]
    assert not bad, "docs name internal issue/session numbers:\n" + "\n".join(bad)


@pytest.mark.parametrize("doc", ["docs/remote.md"])
def test_remote_doc_reconnect_time_is_the_committed_one(doc) -> None:
    offload = json.loads((REPO / "bench" / "results" / "offload.json").read_text())
    assert f"**{offload['faults']['reconnect_s']:.2f} s**" in (REPO / doc).read_text()
