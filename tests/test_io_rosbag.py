"""ROS 1 / ROS 2 bag reading: bags written with rosbags' own writers, read back."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.rosbag1 import Writer as Ros1Writer  # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer as Ros2Writer  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from probseg.errors import InvalidInputError, ParseError, TopicError  # noqa: E402
from probseg.io import (  # noqa: E402
    detect_format,
    list_topics,
    read_carmen,
    read_npz,
    read_rosbag,
    read_scans,
    write_carmen,
    write_npz,
)
from probseg.io.results import result_to_json, validate_result  # noqa: E402
from probseg.pipeline import segment  # noqa: E402
from probseg.scan import BeamStatus  # noqa: E402

ROS1 = get_typestore(Stores.ROS1_NOETIC)
ROS2 = get_typestore(Stores.ROS2_HUMBLE)
LASER = "sensor_msgs/msg/LaserScan"


def _laserscan(store, ranges, stamp=(10, 250_000_000), angle_min=-1.0, increment=0.25, range_min=0.1, range_max=20.0):
    t = store.types
    header_fields = dict(stamp=t["builtin_interfaces/msg/Time"](sec=stamp[0], nanosec=stamp[1]), frame_id="laser")
    if store is ROS1:
        header_fields["seq"] = 0
    ranges = np.asarray(ranges, dtype=np.float32)
    return t[LASER](
        header=t["std_msgs/msg/Header"](**header_fields),
        angle_min=angle_min,
        angle_max=angle_min + increment * (len(ranges) - 1),
        angle_increment=increment,
        time_increment=0.0,
        scan_time=0.1,
        range_min=range_min,
        range_max=range_max,
        ranges=ranges,
        intensities=np.zeros(0, dtype=np.float32),
    )


def _string(store, text):
    return store.types["std_msgs/msg/String"](data=text)


def _write(kind, path, topics):
    """Write a bag. ``topics`` maps topic -> list of (msgtype, message)."""
    if kind == "ros1":
        with Ros1Writer(path) as writer:
            for topic, messages in topics.items():
                conn = writer.add_connection(topic, messages[0][0], typestore=ROS1)
                for k, (msgtype, msg) in enumerate(messages):
                    writer.write(conn, 1_000 + k, ROS1.serialize_ros1(msg, msgtype))
        return path
    plugin = StoragePlugin.SQLITE3 if kind == "sqlite3" else StoragePlugin.MCAP
    with Ros2Writer(path, version=8, storage_plugin=plugin) as writer:
        for topic, messages in topics.items():
            conn = writer.add_connection(topic, messages[0][0], typestore=ROS2)
            for k, (msgtype, msg) in enumerate(messages):
                writer.write(conn, 1_000 + k, ROS2.serialize_cdr(msg, msgtype))
    return path


KINDS = ["ros1", "sqlite3", "mcap"]


def _store(kind):
    return ROS1 if kind == "ros1" else ROS2


def _bag_path(tmp_path, kind):
    return tmp_path / ("scans.bag" if kind == "ros1" else f"scans_{kind}")


@pytest.mark.parametrize("kind", KINDS)
def test_read_back_with_rep117(tmp_path, kind):
    store = _store(kind)
    ranges = [1.0, np.nan, np.inf, -np.inf, 2.5, 0.05, 25.0, 3.0]
    scans_in = [
        _laserscan(store, ranges, stamp=(10, 250_000_000)),
        _laserscan(store, [4.0] * 8, stamp=(11, 0)),
    ]
    path = _write(kind, _bag_path(tmp_path, kind), {"/scan": [(LASER, m) for m in scans_in]})
    reader = read_rosbag(path)
    assert reader.topic == "/scan"
    scans = list(reader)
    assert len(scans) == 2
    s = scans[0]
    assert s.timestamp == pytest.approx(10.25, abs=1e-9)
    assert s.range_min == pytest.approx(0.1) and s.range_max == 20.0
    np.testing.assert_allclose(s.angles, np.float32(-1.0) + np.float64(np.float32(0.25)) * np.arange(8))
    assert s.status.tolist() == [
        BeamStatus.VALID, BeamStatus.NAN, BeamStatus.NO_RETURN, BeamStatus.TOO_CLOSE,
        BeamStatus.VALID, BeamStatus.BELOW_MIN, BeamStatus.ABOVE_MAX, BeamStatus.VALID,
    ]
    assert s.ranges.dtype == np.float64 and s.ranges[4] == 2.5
    assert s.pose is None and s.odom_pose is None
    assert not any(scan.beams_reversed for scan in scans)
    summary = reader.summary
    assert summary.reversed_scans == 0
    assert summary.complete and summary.scans == 2 and summary.beams == 16
    assert summary.invalid_beams == {"nan": 1, "no_return": 1, "too_close": 1, "below_min": 1, "above_max": 1}


@pytest.mark.parametrize("kind", KINDS)
def test_topic_selection_and_errors(tmp_path, kind):
    store = _store(kind)
    path = _write(
        kind,
        _bag_path(tmp_path, kind),
        {
            "/front/scan": [(LASER, _laserscan(store, [1.0, 2.0]))],
            "/rear/scan": [(LASER, _laserscan(store, [3.0, 4.0, 5.0]))],
            "/chatter": [("std_msgs/msg/String", _string(store, "hi"))],
        },
    )
    assert list_topics(path)["/rear/scan"] == (LASER, 1)
    with pytest.raises(TopicError, match="2 LaserScan topics") as info:
        read_rosbag(path)
    for name in ("/front/scan", "/rear/scan", "/chatter", "std_msgs/msg/String"):
        assert name in str(info.value)
    with pytest.raises(TopicError, match="no topic '/scan'.*/chatter"):
        read_rosbag(path, "/scan")
    with pytest.raises(TopicError, match="carries std_msgs/msg/String"):
        read_rosbag(path, "/chatter")
    (rear,) = list(read_rosbag(path, "/rear/scan"))
    assert rear.ranges.tolist() == [3.0, 4.0, 5.0]


def test_no_laser_topic(tmp_path):
    path = _write("mcap", tmp_path / "talk", {"/chatter": [("std_msgs/msg/String", _string(ROS2, "hi"))]})
    with pytest.raises(TopicError, match="no sensor_msgs/LaserScan topic.*/chatter"):
        read_rosbag(path)


def test_negative_increment_reversed_to_counter_clockwise(tmp_path):
    msg = _laserscan(ROS2, [1.0, 2.0, 3.0], angle_min=0.5, increment=-0.25)
    path = _write("sqlite3", tmp_path / "cw", {"/scan": [(LASER, msg)]})
    reader = read_rosbag(path)
    (scan,) = list(reader)
    np.testing.assert_allclose(scan.angles, [0.0, 0.25, 0.5])
    assert scan.ranges.tolist() == [3.0, 2.0, 1.0]  # the beam at 0 rad read 3 m
    assert scan.beams_reversed
    assert reader.summary.reversed_scans == 1


def _clockwise_wall(n=61, step=0.02, distance=2.0):
    """A clockwise LaserScan of a wall at x = distance, and the message's own beam angles."""
    angle_min = step * (n - 1) / 2
    angles = angle_min - step * np.arange(n)
    ranges = distance / np.cos(angles)
    ranges[[5, 40]] = np.nan  # invalid beams must map back too
    return _laserscan(ROS2, ranges, angle_min=angle_min, increment=-step), angles


def test_clockwise_indices_map_back_to_the_message(tmp_path):
    msg, msg_angles = _clockwise_wall()
    path = _write("mcap", tmp_path / "cw", {"/scan": [(LASER, msg), (LASER, _laserscan(ROS2, [2.0] * 9))]})
    scan, plain = list(read_rosbag(path))
    obj = result_to_json(segment(scan, "split_merge"), 0, scan=scan)
    validate_result(obj)
    assert obj["beams_reversed"] is True and obj["n_beams"] == len(msg.ranges) == 61
    assert obj["segments"]
    message = np.asarray(msg.ranges, dtype=np.float64)
    for seg in obj["segments"]:
        k = np.asarray(seg["indices"])
        j = obj["n_beams"] - 1 - k  # the documented mapping back to the message
        np.testing.assert_array_equal(message[j], scan.ranges[k])
        np.testing.assert_allclose(msg_angles[j], scan.angles[k], atol=1e-6)
    assert np.flatnonzero(np.isnan(message)).tolist() == [5, 40]
    assert np.flatnonzero(~scan.valid).tolist() == [60 - 40, 60 - 5]
    assert result_to_json(segment(plain, "split_merge"), 1, scan=plain)["beams_reversed"] is False


def test_beams_reversed_survives_npz_and_carmen(tmp_path):
    msg, _ = _clockwise_wall()
    path = _write("sqlite3", tmp_path / "cw", {"/scan": [(LASER, msg), (LASER, _laserscan(ROS2, [2.0] * 9))]})
    scans = [s.replace(pose=np.zeros(3), odom_pose=np.zeros(3)) for s in read_rosbag(path)]
    assert [s.beams_reversed for s in scans] == [True, False]
    write_npz(tmp_path / "scans.npz", scans)
    assert [s.beams_reversed for s in read_npz(tmp_path / "scans.npz")] == [True, False]
    # a version 1 archive predates the flag: it reads as not reversed; a version 2 one must have it
    with np.load(tmp_path / "scans.npz") as data:
        arrays = {k: data[k] for k in data.files if k != "beams_reversed"}
    np.savez(tmp_path / "v1.npz", **dict(arrays, version=np.array(1)))
    assert [s.beams_reversed for s in read_npz(tmp_path / "v1.npz")] == [False, False]
    np.savez(tmp_path / "v2.npz", **arrays)
    with pytest.raises(ParseError, match="version 2 archive without beams_reversed"):
        read_npz(tmp_path / "v2.npz")
    log = tmp_path / "scans.log"
    write_carmen(log, scans, precision=None)
    reader = read_carmen(log)
    back = list(reader)
    assert [s.beams_reversed for s in back] == [True, False]
    assert reader.summary.reversed_scans == 1
    for a, b in zip(scans, back):
        np.testing.assert_array_equal(b.valid, a.valid)
        assert (b.range_min, b.range_max) == (a.range_min, a.range_max)


def test_bad_message_geometry_is_a_parse_error(tmp_path):
    msg = _laserscan(ROS2, [1.0, 2.0], range_min=5.0, range_max=5.0)
    path = _write("mcap", tmp_path / "bad", {"/scan": [(LASER, msg)]})
    with pytest.raises(ParseError, match="message 0.*range_max"):
        list(read_rosbag(path))


def test_storage_files_and_dispatch(tmp_path):
    msgs = [(LASER, _laserscan(ROS2, [1.0, 2.0, 3.0]))]
    sql = _write("sqlite3", tmp_path / "a", {"/scan": msgs})
    mcap = _write("mcap", tmp_path / "b", {"/scan": msgs})
    ros1 = _write("ros1", tmp_path / "c.bag", {"/scan": [(LASER, _laserscan(ROS1, [1.0, 2.0, 3.0]))]})
    for path in (sql, sql / "a.db3", mcap, mcap / "b.mcap", ros1):
        assert detect_format(path) == "rosbag"
        (scan,) = list(read_scans(path))
        assert scan.ranges.tolist() == [1.0, 2.0, 3.0]
    (scan,) = list(read_scans(ros1, topic="/scan"))
    assert scan.n_valid == 3


def test_missing_and_corrupt_bag(tmp_path):
    with pytest.raises(InvalidInputError, match="not found"):
        read_rosbag(tmp_path / "none.bag")
    broken = tmp_path / "broken.bag"
    broken.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 20)
    with pytest.raises(ParseError, match="cannot open bag"):
        read_rosbag(broken)
