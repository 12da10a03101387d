"""`--viz web`: rerun's web viewer and its stream, served by a run, looked at in a real browser (headless Chromium
with SwiftShader WebGL) and read back with rerun's own API; the view's logging never holds the loop up."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from runtime.errors import ConfigError
from runtime.loop.viz_web import WebSpec, viz_mode, web_port_of, web_spec
from runtime.loop.viz_worker import VizWorker
from tests.browser_support import chromium, free_port, screenshot_until
from tests.conftest import REPO

SCREENSHOT = REPO / "docs" / "images" / "viz-web.png"
ENTITIES = ("/camera/image/rgb", "/camera/image/segments", "/camera/depth/image", "/world/camera", "/world/path",
            "/world/memory/points", "/world/memory/instances", "/world/memory/zones", "/map/points", "/map/path",
            "/map/zones", "/decision/now", "/log/decision", "/latency/clip", "/latency/prefill")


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
    assert worker.stats() == {"submitted": 20, "logged": len(drawn), "dropped": worker.dropped, "failed": 0}


def test_a_failing_draw_is_counted_and_the_thread_goes_on() -> None:
    def draw(item: int) -> None:
        if item == 1:
            raise ValueError("bad image")

    worker = VizWorker(draw, capacity=8)
    for i in range(4):
        worker.submit(i)
    worker.close()
    assert worker.stats()["failed"] == 1 and worker.stats()["logged"] == 3


def _read_stream(grpc_port: int, out: Path) -> set[str]:
    """Connect rerun's own CLI to the run's stream as a viewer would, save what it receives, read it with
    `rerun.chunk.RrdReader`."""
    from rerun.chunk import RrdReader

    from runtime.loop.viz_web import rerun_executable

    saver = subprocess.Popen([str(rerun_executable()), f"rerun+http://127.0.0.1:{grpc_port}/proxy", "--save", str(out),
                              "--bind", "127.0.0.1", "--port", str(free_port())], stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, env=dict(os.environ, RERUN_APP_ONLY="true"))
    try:
        deadline = time.monotonic() + 30
        entities: set[str] = set()
        while time.monotonic() < deadline and not set(ENTITIES) <= entities:
            time.sleep(1.0)
            if out.exists() and out.stat().st_size > 100:
                try:
                    entities = {c.entity_path for c in RrdReader(out).stream()}
                except Exception:  # still being written: read again
                    continue
        return entities
    finally:
        saver.terminate()
        saver.wait(10)


def _instance_colours(run: Path) -> np.ndarray:
    """The colours of the saved memory's biggest instances, as the view paints them."""
    from runtime.memory.persist import read_d3m
    from runtime.memory.topdown import _colour

    _, arrays = read_d3m(run / "memory.d3m")
    ids = arrays["store.instance"][arrays["store.alive"].astype(bool)].astype(np.int64)
    owned, counts = np.unique(ids[ids >= 0], return_counts=True)
    top = owned[np.argsort(-counts)][:4]
    return _colour(top)[:, ::-1].astype(np.int16)


def _shows(colours: np.ndarray, rgb: np.ndarray, min_px: int = 30, tol: int = 10) -> list[int]:
    """How many pixels of the 3D view (the middle panel) match each colour within `tol`."""
    h, w = rgb.shape[:2]
    view = rgb[int(h * 0.08):int(h * 0.95), int(w * 0.26):int(w * 0.74)].astype(np.int16).reshape(-1, 3)
    return [int((np.abs(view - c).max(axis=1) <= tol).sum()) for c in colours]


@pytest.mark.skipif(chromium() is None, reason="needs Debian's chromium (make setup installs it)")
def test_the_web_view_draws_the_memory_in_a_browser_and_streams_the_entities(tiny_build, tmp_path: Path) -> None:
    """`--viz web` end to end: a run serves the viewer on a free loopback port, headless Chromium draws it, rerun's
    CLI reads the stream back. The run is `dynam3d profile` over the static TUM fixture on the tiny build rather
    than `dynam3d demo`: the same loop and the same `--viz web` (run, profile and demo share run_from_args), but
    three steps take seconds where the demo build's LLM takes far longer on two cores; the browser is the slow part."""
    pytest.importorskip("rerun", reason="needs the [viz] extra")
    pytest.importorskip("websocket", reason="needs websocket-client (the dev extra)")
    port = free_port(count=2)
    runs = tmp_path / "runs"
    proc = subprocess.Popen([sys.executable, "-m", "runtime.cli", "profile", "--build", str(tiny_build), "--source",
                             str(REPO / "tests" / "data" / "static"), "--steps", "3", "--runs-dir", str(runs),
                             "--viz", f"web:{port}", "--viz-hold"], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        url = None
        for line in proc.stdout:
            if "the view stays up at " in line:
                url = line.split("the view stays up at ")[1].split(";")[0]
                break
        assert url and url.startswith(f"http://127.0.0.1:{port}/?url="), "the view is on loopback by default"
        (run,) = list(runs.iterdir())
        summary = json.loads((run / "summary.json").read_text())
        assert summary["viz"]["submitted"] == summary["steps"] == 3
        assert summary["viz"]["logged"] + summary["viz"]["dropped"] == 3 and summary["viz"]["failed"] == 0

        entities = _read_stream(port + 1, tmp_path / "stream.rrd")
        assert set(ENTITIES) <= entities, sorted(set(ENTITIES) - entities)

        colours = _instance_colours(run)
        assert len(colours) >= 2, "the fixture's room has several objects"
        png, rgb, drawn = screenshot_until(url, lambda im: sum(n >= 30 for n in _shows(colours, im)) >= 2,
                                           timeout_s=150)
        (tmp_path / "viz-web.png").write_bytes(png)
        if os.environ.get("DYNAM3D_SAVE_SCREENSHOT"):  # refresh the README's picture from this test
            shutil.copyfile(tmp_path / "viz-web.png", SCREENSHOT)
        assert rgb.std() > 10, "the page is not blank"
        assert drawn, f"instance colours in the 3D view: {_shows(colours, rgb)} px (screenshot {tmp_path})"
    finally:
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, rest[-2000:]
    assert "the view stays up" not in rest
