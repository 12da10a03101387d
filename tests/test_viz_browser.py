"""`--viz web` in a real browser: a run serves rerun's web viewer on a free loopback port, headless Chromium
(SwiftShader WebGL, no GPU) draws it, and rerun's own CLI reads the stream back. Slow tier: one test, ~75 s on two
shared cores, most of it the software-rendered viewer starting."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from tests.browser_support import chromium, free_port, screenshot_until
from tests.conftest import REPO

SCREENSHOT = REPO / "docs" / "images" / "viz-web.png"  # DYNAM3D_SAVE_SCREENSHOT=1 refreshes the README's picture
ENTITIES = ("/camera/image/rgb", "/camera/image/segments", "/camera/depth/image", "/world/camera", "/world/path",
            "/world/memory/points", "/world/memory/instances", "/world/memory/zones", "/map/points", "/map/path",
            "/map/zones", "/decision/now", "/log/decision", "/latency")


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
                    with warnings.catch_warnings():  # the saved stream has no footer yet: read as a stream
                        warnings.simplefilter("ignore")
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
        steps = summary["steps"]
        assert steps >= 3 and summary["viz"]["submitted"] == steps, "every step is handed to the view"
        assert summary["viz"]["logged"] + summary["viz"]["dropped"] == steps and summary["viz"]["failed"] == 0

        entities = _read_stream(port + 1, tmp_path / "stream.rrd")
        assert set(ENTITIES) <= entities, sorted(set(ENTITIES) - entities)

        colours = _instance_colours(run)
        assert len(colours) >= 2, "the fixture's room has several objects"
        png, rgb, drawn = screenshot_until(url, lambda im: sum(n >= 30 for n in _shows(colours, im)) >= 2,
                                           timeout_s=150, settle_s=8.0)
        (tmp_path / "viz-web.png").write_bytes(png)
        if os.environ.get("DYNAM3D_SAVE_SCREENSHOT"):  # refresh the README's picture (128 colours: ~80 KB)
            from PIL import Image

            SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
            Image.open(tmp_path / "viz-web.png").convert("RGB").quantize(
                colors=128, method=Image.Quantize.MEDIANCUT).save(SCREENSHOT, optimize=True)
        assert rgb.std() > 10, "the page is not blank"
        assert drawn, f"instance colours in the 3D view: {_shows(colours, rgb)} px (screenshot {tmp_path})"
    finally:
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, rest[-2000:]
    assert "the view stays up" not in rest


def test_serve_draws_its_robots_steps_into_the_web_view(tiny_build, tmp_path: Path) -> None:
    """`dynam3d serve --viz web`: the workstation draws the robot's steps (its memory lives there); the stream holds
    them while the robot's run goes on as without the view."""
    pytest.importorskip("rerun", reason="needs the [viz] extra")
    pytest.importorskip("zenoh", reason="needs the [remote] extra")
    from tests.remote_procs import ServeProcess, robot_file, run_robot, the_run
    from tests.remote_procs import free_port as zenoh_port

    web = free_port(count=2)
    robot = robot_file(tmp_path, "r1")
    with ServeProcess(tiny_build, zenoh_port(), tmp_path / "mem", "r1", "--viz", f"web:{web}") as server:
        out = run_robot(server.endpoint, robot, tmp_path / "runs", steps=2)
        assert out.returncode == 0, out.stderr[-3000:]
        entities = _read_stream(web + 1, tmp_path / "stream.rrd")
    assert f"http://127.0.0.1:{web}/?url=" in server.log
    assert {"/camera/image/rgb", "/world/memory/points", "/world/memory/instances", "/decision/now",
            "/latency"} <= entities, sorted(entities)
    _, summary = the_run(tmp_path / "runs")
    assert summary["steps"] == 3 and "viz" not in summary, "the robot side has no view of its own"
    assert (tmp_path / "mem" / "viz-workstation.rrd").stat().st_size > 1000
