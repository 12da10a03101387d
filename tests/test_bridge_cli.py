"""`dynam3d base` bring-up command: dry-run prints the real frames without opening anything; --sim runs a motion;
gentle limits by default, `--robot` applies a robot file's limits, `reset` clears a base."""

from __future__ import annotations

import json
import struct
import subprocess
import sys

from tests.conftest import REPO


def _base(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "runtime.cli", "base", *args], cwd=REPO, capture_output=True, text=True, timeout=60
    )


def test_dry_run_prints_frames_and_clipping_without_a_link() -> None:
    out = _base("forward", "5", "--backend", "agilex", "--channel", "can-does-not-exist", "--dry-run", "--json")
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert d["dry_run"] and d["clipped"] and d["commanded"] == 1.0  # gentle bring-up: 1 m per command
    frames = {f["id"]: f["data"] for f in d["frames"]}
    assert frames["0x421"] == struct.pack(">B7x", 1).hex()
    assert frames["0x111"] == struct.pack(">hhhh", 200, 0, 0, 0).hex()  # cruise at the gentle 0.2 m/s
    out = _base("forward", "5", "--channel", "can-does-not-exist", "--dry-run", "--json", "--full-speed")
    d = json.loads(out.stdout)
    assert d["commanded"] == 2.0 and d["limits"] == "scout_mini"  # scout_mini: 2 m per command, 0.8 m/s
    assert {f["id"]: f["data"] for f in d["frames"]}["0x111"] == struct.pack(">hhhh", 800, 0, 0, 0).hex()


def test_robot_file_limits_reach_the_bridge(tmp_path) -> None:
    out = _base("forward", "0.5", "--robot", "scout_mini_d435i", "--dry-run", "--json", "--full-speed")
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert d["backend"] == "agilex" and d["peak_speed"] == 0.4  # the file's max_linear_mps override, not 0.8
    out = _base("turn", "30", "--robot", "scout_mini_d435i", "--dry-run", "--json")
    assert json.loads(out.stdout)["peak_speed"] == 0.5  # gentle caps the file's 0.8 rad/s
    bad = tmp_path / "bad.toml"
    bad.write_text("[base]\nlimits = { max_linear_mps = 1.6 }\n")
    before = bad.read_text()
    out = _base("forward", "0.5", "--robot", str(bad), "--dry-run")
    assert out.returncode != 0 and "max_linear_mps" in out.stderr and "0x111" in out.stderr
    assert "Traceback" not in out.stderr and bad.read_text() == before
    out = _base("forward", "0.5", "--robot", "scout_mini_d435i", "--limits", "test", "--dry-run")
    assert out.returncode != 0 and "not both" in out.stderr


def test_sim_reset_action() -> None:
    out = _base("reset", "--sim", "--json")
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout.strip().splitlines()[-1])
    assert d["reset"] and d["status"]["latched"] is None and d["status"]["mode"] == "can"


def test_sim_forward_and_status() -> None:
    out = _base("forward", "0.2", "--sim", "--limits", "test", "--json")
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["ok"] and abs(r["achieved"] - 0.2) <= 0.005
    out = _base("status", "--sim", "--backend", "kobuki", "--json")
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout.strip().splitlines()[-1])
    assert s["link"]["up"] and s["battery_v"] > 10 and s["latched"] is None


def test_bad_invocations_fail_with_one_line_errors() -> None:
    out = _base("forward", "--sim")
    assert out.returncode != 0 and "needs a finite amount" in out.stderr and "Traceback" not in out.stderr
    out = _base("status", "--interface", "slcan", "--channel", "/dev/does-not-exist")
    assert out.returncode != 0 and "cannot open CAN slcan channel" in out.stderr and "Traceback" not in out.stderr
