"""Headless Chromium driven over the DevTools protocol (websocket-client): load a page, keep taking screenshots until
a check on the picture passes. WebGL comes from SwiftShader (CPU): there is no GPU here."""

from __future__ import annotations

import base64
import json
import shutil
import socket
import subprocess
import tempfile
import time
import urllib.request
from collections.abc import Callable

import numpy as np

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
                  "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--no-first-run", "--mute-audio",
                  "--disable-background-timer-throttling", "--disable-renderer-backgrounding"]


def chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def free_port(count: int = 1) -> int:
    """A loopback port P with P..P+count-1 free now."""
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port + count > 65535:
            continue
        ok = True
        for p in range(port, port + count):
            with socket.socket() as s:
                try:
                    s.bind(("127.0.0.1", p))
                except OSError:
                    ok = False
        if ok:
            return port
    raise RuntimeError("no free loopback ports")


def decode_png(data: bytes) -> np.ndarray:
    import cv2

    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    return image[:, :, ::-1].copy()  # RGB


def screenshot_until(url: str, accept: Callable[[np.ndarray], bool], timeout_s: float = 60.0,
                     size: tuple[int, int] = (1600, 900), settle_s: float = 0.0) -> tuple[bytes, np.ndarray, bool]:
    """Open `url`, screenshot every second until `accept(rgb)` or `timeout_s`; then, after `settle_s` more (the rest
    of the stream drawn), the last picture, checked again; (png, rgb, accepted)."""
    import websocket

    port = free_port()
    with tempfile.TemporaryDirectory() as profile:
        proc = subprocess.Popen([chromium(), *CHROMIUM_FLAGS, f"--remote-debugging-port={port}",
                                 f"--user-data-dir={profile}", f"--window-size={size[0]},{size[1]}", "about:blank"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + timeout_s
            targets = None
            while targets is None:
                try:
                    with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=1) as r:
                        targets = [t for t in json.load(r) if t.get("type") == "page"]
                except OSError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.2)
            ws = websocket.create_connection(targets[0]["webSocketDebuggerUrl"], timeout=90,
                                             suppress_origin=True)
            ids = iter(range(1, 1_000_000))

            def call(method: str, **params) -> dict:
                n = next(ids)
                ws.send(json.dumps({"id": n, "method": method, "params": params}))
                while True:
                    msg = json.loads(ws.recv())
                    if msg.get("id") == n:
                        return msg.get("result", {})

            call("Emulation.setDeviceMetricsOverride", width=size[0], height=size[1], deviceScaleFactor=1,
                 mobile=False)
            call("Page.navigate", url=url)
            png, rgb = b"", np.zeros((1, 1, 3), np.uint8)
            while time.monotonic() < deadline:
                time.sleep(1.0)
                png = base64.b64decode(call("Page.captureScreenshot", format="png")["data"])
                rgb = decode_png(png)
                if accept(rgb):
                    time.sleep(settle_s)
                    png = base64.b64decode(call("Page.captureScreenshot", format="png")["data"])
                    rgb = decode_png(png)
                    ws.close()
                    return png, rgb, accept(rgb)
            ws.close()
            return png, rgb, False
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
