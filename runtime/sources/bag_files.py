"""Tell a ROS 2 bag from the project's own MCAP and from a RealSense SDK file, and check a bag folder's files.

- a folder with `metadata.yaml` is a rosbag2 bag (a folder without one is a TUM folder);
- an `.mcap` is the project's own recording when its header names the dynam3d writer, else a ROS 2 bag;
- a `.db3` with a `metadata.yaml` beside it, or whose topics are not librealsense's `/device_N/...`, is a bag
  written by `ros2 bag record`; otherwise it is a RealSense SDK recording (pyrealsense2 >= 2.58 writes rosbag2
  sqlite3 too, but with its own device topics and no metadata.yaml).
"""

from __future__ import annotations

import sqlite3
import struct
from pathlib import Path

from runtime.errors import RecordingError

OWN_MCAP_LIBRARY = "dynam3d"


def mcap_library(path: Path) -> str | None:
    """The `library` string of an MCAP file's header record, or None when the header cannot be read."""
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
        if head[:8] != b"\x89MCAP0\r\n" or head[8] != 0x01:
            return None
        (n,) = struct.unpack_from("<I", head, 17)
        (m,) = struct.unpack_from("<I", head, 21 + n)
        return head[25 + n: 25 + n + m].decode("utf-8", "replace")
    except (OSError, struct.error, IndexError):
        return None


def is_own_mcap(path: Path) -> bool:
    """True for recordings written by `McapWriter` (and for files too damaged to tell: its reader explains)."""
    library = mcap_library(path)
    return library is None or library.startswith(OWN_MCAP_LIBRARY)


def is_ros_db3(path: Path) -> bool:
    """True for a .db3 written by ros2 bag record, False for a RealSense SDK recording."""
    if (path.parent / "metadata.yaml").exists():
        return True
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            names = [r[0] for r in con.execute("SELECT name FROM topics")]
        finally:
            con.close()
    except sqlite3.Error:
        return False  # not readable as a bag: the RealSense reader gives its own error
    return not any(n.startswith("/device_") for n in names)


def check_counts(root: Path) -> None:
    """A bag folder's metadata.yaml must list files that exist and per-topic counts that its files hold."""
    from ruamel.yaml import YAML

    try:
        meta = YAML(typ="safe").load((root / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        names = meta["relative_file_paths"]
        topics = meta["topics_with_message_count"]
        if not (isinstance(names, list) and all(isinstance(p, str) for p in names) and isinstance(topics, list)):
            raise ValueError("relative_file_paths and topics_with_message_count must be lists (of file names)")
        files = [root / p for p in names]
        said = {}
        for t in topics:
            name, count = t["topic_metadata"]["name"], t["message_count"]
            if not (isinstance(name, str) and isinstance(count, int) and not isinstance(count, bool) and count >= 0):
                raise ValueError(f"topic {name!r} with message_count {count!r}: need a name and a count >= 0")
            said[name] = count
    except Exception as exc:
        raise RecordingError(f"{root / 'metadata.yaml'}: not a rosbag2 metadata file ({type(exc).__name__}: {exc}); "
                             "regenerate it with `ros2 bag reindex`") from exc
    held: dict[str, int] = {}
    for f in files:
        if not f.exists():
            raise RecordingError(f"{root / 'metadata.yaml'} lists {f.name}, which is not in the folder; copy the "
                                 "whole bag folder, or regenerate metadata.yaml with `ros2 bag reindex`")
        for topic, n in _file_counts(f).items():
            held[topic] = held.get(topic, 0) + n
    for topic, n in sorted(said.items()):
        if held.get(topic, 0) != n:
            raise RecordingError(f"{root / 'metadata.yaml'} says {topic} has {n} messages, the bag's files hold "
                                 f"{held.get(topic, 0)}: the bag was cut or its metadata edited; regenerate it with "
                                 "`ros2 bag reindex` (nothing was read)")


def _file_counts(path: Path) -> dict[str, int]:
    try:
        if path.suffix == ".mcap":
            from mcap.reader import make_reader

            with open(path, "rb") as f:
                summary = make_reader(f).get_summary()
            if summary is None or summary.statistics is None:
                raise RecordingError(f"{path}: the MCAP has no summary (cut short or still being written); "
                                     "recover it with `mcap recover` or `ros2 bag reindex`")
            return {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            rows = con.execute("SELECT t.name, COUNT(m.id) FROM topics t LEFT JOIN messages m ON m.topic_id = t.id "
                               "GROUP BY t.id").fetchall()
        finally:
            con.close()
        return {name: n for name, n in rows}
    except RecordingError:
        raise
    except Exception as exc:  # sqlite3.DatabaseError, mcap's parse errors: the file is damaged
        raise RecordingError(f"{path}: unreadable bag file ({type(exc).__name__}: {exc}); it was cut short or is "
                             "damaged: re-record it or restore a copy") from exc
