"""`--viz` values and their errors, and the view's logging thread: it never holds the loop up (the browser test is
tests/test_viz_browser.py)."""

from __future__ import annotations

import argparse
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from runtime.errors import ConfigError
from runtime.loop.viz_web import WebSpec, viz_mode, web_port_of, web_spec
from runtime.loop.viz_worker import VizWorker
from tests.conftest import REPO


def test_viz_values_parse_and_bad_ones_say_what_to_write() -> None:
    assert [viz_mode(v) for v in ("save", "connect", "web", "web:8080")] == ["save", "connect", "web", "web:8080"]
    assert (web_port_of("web"), web_port_of("web:8080"), web_port_of("save"), web_port_of(None)) == (9090, 8080,
                                                                                                      None, None)
    for bad, says in (("web:0", "1..65534"), ("web:65535", "1..65534"), ("web:x", "e.g. --viz web:9090"),
                      ("browser", "save, connect, web or web:PORT")):
        with pytest.raises(argparse.ArgumentTypeError, match=says.replace(".", r"\.").replace("(", r"\(")):
            viz_mode(bad)
    with pytest.raises(ConfigError, match="--viz-bind 'robot' is not an IP address"):
        WebSpec(bind="robot")
    with pytest.raises(ConfigError, match=r"need --viz web\[:PORT\]"):
        web_spec(argparse.Namespace(viz="save", viz_bind="0.0.0.0", viz_hold=False))
    assert web_spec(argparse.Namespace(viz="web:7000", viz_bind="127.0.0.1", viz_hold=True)) == WebSpec(7000)


def test_a_bad_viz_bind_fails_at_start_with_the_flag_named(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "runtime.cli", "run", "--build", str(tmp_path / "nothing"),
                          "--source", str(REPO / "tests" / "data" / "static"), "--runs-dir", str(tmp_path / "runs"),
                          "--viz", "save", "--viz-bind", "0.0.0.0"], cwd=REPO, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 1, out.stderr
    assert "--viz-bind and --viz-hold need --viz web[:PORT]" in out.stderr
    assert not (tmp_path / "runs").exists(), "nothing is written before the arguments are good"


def test_a_slow_viewer_drops_steps_and_never_blocks_the_loop() -> None:
    release = threading.Event()
    drawn: list[int] = []

    def slow_draw(item: int) -> None:
        release.wait(10)
        drawn.append(item)

    worker = VizWorker(slow_draw, capacity=2)
    t0 = time.perf_counter()
    accepted = [worker.submit(i) for i in range(20)]
    elapsed_s = time.perf_counter() - t0
    assert elapsed_s < 0.5, "submit never waits for the logging thread"
    assert sum(accepted) <= 3 and worker.dropped == 20 - sum(accepted) >= 17
    release.set()
    worker.close()
    assert drawn == [i for i, ok in enumerate(accepted) if ok]
    stats = worker.stats()
    assert {k: stats[k] for k in ("submitted", "logged", "dropped", "failed")} == {
        "submitted": 20, "logged": len(drawn), "dropped": worker.dropped, "failed": 0}


def test_a_failing_draw_is_counted_and_the_thread_goes_on() -> None:
    def draw(item: int) -> None:
        if item == 1:
            raise ValueError("bad image")

    worker = VizWorker(draw, capacity=8)
    for i in range(4):
        worker.submit(i)
    worker.close()
    assert worker.stats()["failed"] == 1 and worker.stats()["logged"] == 3


def test_memory_view_writes_a_saved_map_into_a_rerun_file(tmp_path: Path) -> None:
    pytest.importorskip("rerun", reason="needs the [viz] extra")
    from rerun.chunk import RrdReader

    from tests.test_loop_viz import _memory

    mem, _ = _memory()
    mem.save(tmp_path / "map.d3m")
    out = subprocess.run([sys.executable, "-m", "runtime.cli", "memory", "view", str(tmp_path / "map.d3m"), "--rrd",
                          str(tmp_path / "map.rrd"), "--json"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert '"instances": ' in out.stdout and '"zones": ' in out.stdout
    entities = {c.entity_path for c in RrdReader(tmp_path / "map.rrd").stream()}
    assert {"/world/memory/points", "/world/memory/instances", "/world/memory/zones", "/map/points",
            "/world/path"} <= entities, sorted(entities)


def test_memory_view_of_a_damaged_file_says_so_and_writes_nothing(tmp_path: Path) -> None:
    bad = tmp_path / "map.d3m"
    bad.write_bytes(b"D3MEMORY" + b"\0" * 40)
    out = subprocess.run([sys.executable, "-m", "runtime.cli", "memory", "view", str(bad), "--rrd",
                          str(tmp_path / "map.rrd")], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 1 and "map.d3m" in out.stderr, out.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.d3m"]


def test_a_taken_port_is_refused_naming_it_and_the_flag() -> None:
    import socket

    from runtime.loop.viz_web import WebViewer

    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        says = rf"port {port} on 127\.0\.0\.1 \(the web viewer\) is in use.*--viz web:PORT"
        with pytest.raises(ConfigError, match=says):
            WebViewer(WebSpec(web_port=port))
