"""Which topics and which reader a ROS 2 bag gets: the drivers' default names, the flags, and bag vs RealSense SDK
files (no sim needed)."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from runtime.errors import ConfigError, RecordingError
from runtime.sources.bag_files import is_own_mcap, is_ros_db3, mcap_library
from runtime.sources.bag_topics import COMPRESSED, IMAGE, INFO, ODOMETRY, TF, BagOptions, find_topics, info_beside
from runtime.sources.mcap_recording import McapWriter


def test_driver_defaults():
    # depthai-ros: /oak/rgb/image_raw and /oak/stereo/image_raw (registered to rgb with its camera_info)
    oak = {"/oak/rgb/image_raw": IMAGE, "/oak/rgb/camera_info": INFO, "/oak/stereo/image_raw": IMAGE,
           "/oak/stereo/camera_info": INFO, "/tf": TF}
    t = find_topics(oak, BagOptions(), "oak")
    assert (t.rgb, t.depth, t.info, t.depth_info, t.odom) == (
        "/oak/rgb/image_raw", "/oak/stereo/image_raw", "/oak/rgb/camera_info", "/oak/stereo/camera_info", None)
    # ZED: rectified colour and depth registered to it; odometry on /odom
    zed = {"/zed/zed_node/rgb/image_rect_color": IMAGE, "/zed/zed_node/rgb/camera_info": INFO,
           "/zed/zed_node/depth/depth_registered": IMAGE, "/odom": ODOMETRY}
    t = find_topics(zed, BagOptions(), "zed")
    assert (t.rgb, t.depth, t.odom) == ("/zed/zed_node/rgb/image_rect_color", "/zed/zed_node/depth/depth_registered",
                                        "/odom")
    # realsense-ros 4.x: aligned depth preferred over the raw depth, compressed colour found at <topic>/compressed
    rs = {"/camera/camera/color/image_raw/compressed": COMPRESSED, "/camera/camera/color/camera_info": INFO,
          "/camera/camera/depth/image_rect_raw": IMAGE, "/camera/camera/aligned_depth_to_color/image_raw": IMAGE}
    t = find_topics(rs, BagOptions(), "rs")
    assert (t.rgb, t.rgb_type, t.depth) == ("/camera/camera/color/image_raw/compressed", COMPRESSED,
                                            "/camera/camera/aligned_depth_to_color/image_raw")
    assert info_beside("/a/b/image_raw/compressed") == "/a/b/camera_info"


def test_flags_and_names_found_by_type():
    types = {"/front/rgb_img": IMAGE, "/front/depth_img": IMAGE, "/front/intrinsics": INFO}
    with pytest.raises(RecordingError, match=r"no sensor_msgs/msg/CameraInfo at /front/camera_info.*--info-topic"):
        find_topics(types, BagOptions(), "bag")
    t = find_topics(types, BagOptions(info_topic="/front/intrinsics"), "bag")
    assert (t.rgb, t.depth) == ("/front/rgb_img", "/front/depth_img")
    with pytest.raises(RecordingError, match=r"--rgb-topic /front/intrinsics is a sensor_msgs/msg/CameraInfo"):
        find_topics(types, BagOptions(rgb_topic="/front/intrinsics"), "bag")
    two = {**types, "/rear/rgb_img": IMAGE}
    with pytest.raises(RecordingError, match=r"several colour image topics \(/front/rgb_img, /rear/rgb_img\)"):
        find_topics(two, BagOptions(info_topic="/front/intrinsics"), "bag")
    with pytest.raises(RecordingError, match=r"no depth image topic found; name it with --depth-topic. The bag's "
                                             r"topics: /rgb \(sensor_msgs/msg/Image\)"):
        find_topics({"/rgb": IMAGE}, BagOptions(), "bag")
    with pytest.raises(ConfigError, match="--odom-topic 'odom': a ROS topic name starts with '/'"):
        BagOptions(odom_topic="odom")


def test_own_mcap_bag_mcap_and_realsense_db3_are_told_apart(tmp_path: Path):
    own = tmp_path / "own.mcap"
    McapWriter(own).close()
    assert mcap_library(own) == "dynam3d-edge" and is_own_mcap(own)
    from mcap.writer import Writer

    other = tmp_path / "bag.mcap"
    with open(other, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="rosbag2")
        w.finish()
    assert mcap_library(other) == "rosbag2" and not is_own_mcap(other)
    sdk = tmp_path / "rs.db3"  # pyrealsense2 >= 2.58 writes rosbag2 sqlite3 with its device topics
    con = sqlite3.connect(sdk)
    con.execute("CREATE TABLE topics (id INTEGER PRIMARY KEY, name TEXT, type TEXT)")
    con.execute("INSERT INTO topics (name, type) VALUES ('/device_0/sensor_0/Depth_0/image/data', 'x')")
    con.commit()
    con.close()
    assert not is_ros_db3(sdk)
    ros = tmp_path / "ros.db3"
    con = sqlite3.connect(ros)
    con.execute("CREATE TABLE topics (id INTEGER PRIMARY KEY, name TEXT, type TEXT)")
    con.execute("INSERT INTO topics (name, type) VALUES ('/camera/camera/color/image_raw', 'x')")
    con.commit()
    con.close()
    assert is_ros_db3(ros)
    junk = tmp_path / "junk.db3"
    junk.write_bytes(b"not a database")
    assert not is_ros_db3(junk)  # the RealSense reader then says what it is not
