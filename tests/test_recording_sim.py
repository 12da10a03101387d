"""Acceptance: `dynam3d record --source sim` -> `dynam3d export-tum` -> TumFolder reproduces the frames bit-exactly.

The sim quantises depth to 1 mm (depth_scale_m 0.001), a multiple of TUM's 0.2 mm unit, so depth survives both
formats exactly: the frames read from the TUM folder equal those read from the MCAP bit for bit (rgb, float32 depth,
masks, K, stamps, poses). Against the sim's own frames depth is equal in raw millimetres (the sim's float32 of a
millimetre value can differ by one ulp from raw / 1000) and poses to 1e-12 (files store quaternions).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from runtime.cli import main
from runtime.sources.mcap_recording import McapRecording
from runtime.sources.tum import TumFolder
from tests.conftest import DATA


def test_record_export_read_is_bit_exact(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    pytest.importorskip("pybullet", reason="needs the [sim] extra")
    from sim.source import SimFrameSource

    mcap, tum = tmp_path / "dyn.mcap", tmp_path / "dyn"
    args = ["--source", "sim", "--scenario", "dynamic", "--frames", "30", "--width", "160", "--height", "120"]
    assert main(["record", *args, "--out", str(mcap)]) == 0
    assert main(["export-tum", str(mcap), "--out", str(tum)]) == 0
    from_mcap = list(McapRecording(mcap))
    from_tum = list(TumFolder(tum))
    sim = list(SimFrameSource("dynamic", width=160, height=120, num_frames=30))
    assert len(from_mcap) == len(from_tum) == len(sim) == 30
    for a, b, s in zip(from_tum, from_mcap, sim):
        for f in (a, b):
            assert np.array_equal(f.rgb, s.rgb)
            # same raw millimetres; the sim's own float32 of them may differ by one ulp from raw / 1000
            assert np.array_equal(np.rint(f.depth_m * 1000.0), np.rint(s.depth_m * 1000.0))
            assert np.allclose(f.depth_m, s.depth_m, rtol=1e-6, atol=0)
            assert np.array_equal(f.instance_mask, s.instance_mask)
            assert np.array_equal(f.K, s.K)
            assert abs(f.stamp_s - s.stamp_s) < 1e-9
            assert np.allclose(f.T_world_cam, s.T_world_cam, atol=1e-12)
            assert np.allclose(f.T_world_base, s.T_world_base, atol=1e-12)
        assert np.array_equal(a.depth_m, b.depth_m)  # MCAP and TUM readers: bit-identical float32 metres
        assert a.stamp_s == b.stamp_s
        assert np.array_equal(a.T_world_cam, b.T_world_cam)
    assert np.allclose(TumFolder(tum).calibration.T_base_cam, sim[0].extras["T_base_cam"])
    edits = list(McapRecording(mcap).iter_json("/sim/edits"))
    assert edits, "the dynamic scenario's edits are logged in the recording"
    assert main(["replay", str(tum)]) == 0
    assert "30 frames" in capsys.readouterr().out


@pytest.mark.parametrize("name", ["static", "dynamic"])
def test_committed_fixtures_read_with_the_real_reader(name: str) -> None:
    src = TumFolder(DATA / name, min_valid_depth=0.05)
    frames = list(src)
    assert len(frames) >= 30
    assert all(f.T_world_cam is not None and f.instance_mask is not None for f in frames)
    assert all(f.T_world_base is not None for f in frames)
    assert len({int(i) for f in frames for i in np.unique(f.instance_mask)} - {0}) >= 4
    assert frames[0].depth_scale_m == 0.001
