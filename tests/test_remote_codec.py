"""The robot <-> server messages: frames survive the wire (depth bit-exact), versions and damage are caught."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.config.robot import robot_config_from_dict
from runtime.errors import ConfigError
from runtime.policy.actions import Action
from runtime.remote.codec import DecisionReply, decode_decision, decode_frame, encode_decision, encode_frame
from runtime.remote.schema import DECISION, FRAME, SCHEMA_VERSION, RemoteError, SchemaMismatch, pack, unpack
from runtime.remote.transport import (
    LOOPBACK_CONFIG,
    check_endpoint,
    describe,
    is_loopback_only,
    make_config,
    scouting_off,
)
from runtime.sources.open import open_recording
from tests.conftest import DATA


@pytest.fixture(scope="module")
def frame():
    with open_recording(str(DATA / "static")) as source:
        return source.read(1.0)


def _reply(**kw) -> DecisionReply:
    values = dict(server_id="ws", robot_id="r1", seq=3, frame_stamp_s=1.2,
                  action=Action(stop=False, turn_rad=0.26, forward_m=0.5, turn_steps=1, move_steps=2, text="t"),
                  text="turn left 1 steps, move 2 steps.", policy={"prompt_tokens": 12, "stalled": False},
                  memory={"inserted": 5}, stages_ms=[["clip", 1.0, 2.0]], server_ms=9.5, received_wall_s=10.0,
                  replied_wall_s=10.01, memory_summary={"frames": 1}, history=["none\n"] * 4)
    values.update(kw)
    return DecisionReply(**values)


def test_frame_round_trip_keeps_depth_pose_and_stamp_exact(frame) -> None:
    data = encode_frame(frame, {"robot_id": "r1", "seq": 7}, jpeg_quality=90)
    msg = unpack(data, me="server", peer="robot r1")
    assert msg.kind == FRAME and msg.header["seq"] == 7 and msg.nbytes == len(data)
    back = decode_frame(msg)
    assert np.array_equal(back.depth_m, frame.depth_m), "depth must be lossless"
    assert back.stamp_s == frame.stamp_s and back.index == frame.index
    np.testing.assert_array_equal(back.K, frame.K)
    np.testing.assert_array_equal(back.T_world_cam, frame.T_world_cam)
    assert back.rgb.shape == frame.rgb.shape
    err = np.abs(back.rgb.astype(int) - frame.rgb.astype(int)).mean()
    assert 0 < err < 4, f"JPEG 90 should be close to the original, mean error {err}"
    assert len(data) < frame.rgb.nbytes + frame.depth_m.size * 2, "the frame is not compressed"


def test_jpeg_quality_changes_the_size_and_is_checked(frame) -> None:
    low, high = (len(encode_frame(frame, {}, jpeg_quality=q)) for q in (30, 95))
    assert low < high
    with pytest.raises(ConfigError, match="jpeg_quality"):
        encode_frame(frame, {}, jpeg_quality=0)


def test_decision_round_trip() -> None:
    reply = _reply()
    back = decode_decision(unpack(encode_decision(reply), me="robot", peer="server"))
    assert back == reply


@pytest.mark.parametrize("me,peer", [("robot", "server"), ("server", "robot r1")])
def test_schema_mismatch_names_both_versions(me, peer) -> None:
    data = pack(DECISION, {"x": 1}, version=SCHEMA_VERSION + 1)
    with pytest.raises(SchemaMismatch) as info:
        unpack(data, me=me, peer=peer)
    text = str(info.value)
    assert f"the {peer} speaks remote schema {SCHEMA_VERSION + 1}, this {me} {SCHEMA_VERSION}" in text
    assert "same dynam3d-edge version" in text and info.value.theirs == SCHEMA_VERSION + 1


def test_foreign_and_damaged_messages_are_refused(frame) -> None:
    with pytest.raises(SchemaMismatch, match="not a dynam3d remote message"):
        unpack(b"hello world, not ours", me="robot", peer="server")
    data = encode_frame(frame, {"robot_id": "r1"})
    with pytest.raises(RemoteError, match="cut short"):
        unpack(data[:-10], me="server", peer="robot r1")
    msg = unpack(data, me="server", peer="robot r1")
    msg.header["width"] = 17
    with pytest.raises(RemoteError, match="damaged frame message from robot 'r1'"):
        decode_frame(msg)
    bad = unpack(encode_decision(_reply()), me="robot", peer="server")
    del bad.header["action"]
    with pytest.raises(RemoteError, match="damaged decision"):
        decode_decision(bad)


def test_robot_file_remote_section_is_validated() -> None:
    settings = robot_config_from_dict({"remote": {"robot_id": "scout1", "server_lost_s": 2.5}}).remote
    assert settings.robot_id == "scout1" and settings.server_lost_s == 2.5 and settings.jpeg_quality == 90
    for bad, key in (({"server_lost_s": 0}, "server_lost_s"), ({"jpeg_quality": 101}, "jpeg_quality"),
                     ({"robot_id": "a/b"}, "robot_id"), ({"server": "x"}, "unknown key")):
        with pytest.raises(ConfigError, match=key):
            robot_config_from_dict({"remote": bad})


def test_endpoints_are_checked() -> None:
    assert check_endpoint("tcp/127.0.0.1:7447", "--listen") == "tcp/127.0.0.1:7447"
    for bad in ("127.0.0.1:7447", "tcp/127.0.0.1", "tcp/127.0.0.1:99999", "http/host:80"):
        with pytest.raises(ConfigError, match="--remote"):
            check_endpoint(bad, "--remote")


def test_shipped_configs_never_scout() -> None:
    """Every config a session can start from has multicast scouting and gossip off; the default one, as tests,
    benchmarks and the demo fill it in, talks to 127.0.0.1 only. The LAN example is not loopback."""
    test_config = make_config(listen=["tcp/127.0.0.1:17447"])
    assert scouting_off(test_config) and is_loopback_only(test_config)
    assert "multicast scouting off, gossip off" in describe(test_config)
    robot_config = make_config(connect=["tcp/127.0.0.1:17447"], config_file=LOOPBACK_CONFIG)
    assert is_loopback_only(robot_config)
    lan = make_config(connect=["tls/192.168.1.10:7447"], config_file=LOOPBACK_CONFIG.parent / "lan.json5")
    assert scouting_off(lan) and not is_loopback_only(lan)
    assert not is_loopback_only(make_config(listen=["tcp/0.0.0.0:7447"]))


def test_missing_zenoh_config_is_a_clear_error(tmp_path) -> None:
    with pytest.raises(ConfigError, match="--zenoh-config .* not found"):
        make_config(listen=["tcp/127.0.0.1:7447"], config_file=tmp_path / "nope.json5")


def test_blobs_made_ahead_are_used_only_for_their_own_frame(frame) -> None:
    import dataclasses

    from runtime.remote.codec import PREPARED_KEY, prepare_frame_blobs

    mine = dataclasses.replace(frame, prepared={})
    prepare_frame_blobs(mine, 90)
    fake = {"rgb": b"not a jpeg", "depth": b"x"}
    mine.prepared[PREPARED_KEY] = (*mine.prepared[PREPARED_KEY][:3], fake)
    assert unpack(encode_frame(mine, {}, 90), me="server", peer="robot").blobs == fake, "made ahead: reused"
    assert unpack(encode_frame(mine, {}, 80), me="server", peer="robot").blobs != fake, "other quality: made again"
    mine.rgb = mine.rgb.copy()
    back = decode_frame(unpack(encode_frame(mine, {}, 90), me="server", peer="robot"))
    assert np.array_equal(back.depth_m, frame.depth_m), "a new colour array: the blobs are made again"
