"""ROS 1 and ROS 2 bags: ``sensor_msgs/LaserScan`` messages as scans.

Bags are read with the pure-Python ``rosbags`` package, so no ROS install is
needed: ROS 1 ``.bag`` files, ROS 2 bag directories, and their ``.db3``
(sqlite3) or ``.mcap`` storage files. ``rosbags`` is imported when a bag is
opened, not when probseg is imported.

Ranges follow REP 117: NaN is an invalid reading, ``+inf`` means no return
within range, ``-inf`` an object closer than ``range_min``; readings outside
``[range_min, range_max]`` are invalid too. All of them stay in the scan,
marked with their :class:`~probseg.scan.BeamStatus`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InvalidInputError, ParseError, ProbsegError, TopicError
from ..scan import BeamStatus, Scan, SensorModel

__all__ = ["RosbagSummary", "RosbagReader", "read_rosbag", "list_topics", "LASERSCAN_TYPE"]

#: The message type read, in rosbags' normalised spelling.
LASERSCAN_TYPE = "sensor_msgs/msg/LaserScan"


def _is_laserscan(msgtype: str) -> bool:
    # ROS 1 spells it sensor_msgs/LaserScan; rosbags normalises to /msg/, but
    # accept both spellings so that a change there cannot hide the topic.
    return msgtype.replace("/msg/", "/") == "sensor_msgs/LaserScan"


def _bag_errors() -> tuple[type[BaseException], ...]:
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Ros1ReaderError
    from rosbags.rosbag2 import ReaderError as Ros2ReaderError

    return (AnyReaderError, Ros1ReaderError, Ros2ReaderError)


def _open(path: Path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    # The default typestore only serves ROS 2 bags that lack message
    # definitions; ROS 1 bags and newer ROS 2 bags carry their own.
    return AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))


def _topics(reader: Any) -> dict[str, tuple[str, int]]:
    return {name: (info.msgtype or "?", int(info.msgcount)) for name, info in sorted(reader.topics.items())}


def _listing(topics: dict[str, tuple[str, int]]) -> str:
    if not topics:
        return "the bag has no topics"
    return "available topics: " + ", ".join(f"{name} [{t}, {n} msgs]" for name, (t, n) in topics.items())


def list_topics(path: str | os.PathLike) -> dict[str, tuple[str, int]]:
    """Topics of a bag: ``{topic: (message type, message count)}``.

    Raises
    ------
    InvalidInputError
        When the path does not exist.
    ParseError
        When the bag cannot be opened.
    """
    path = _check_path(path)
    try:
        with _open(path) as reader:
            return _topics(reader)
    except _bag_errors() as exc:
        raise ParseError(f"cannot open bag: {exc}", str(path)) from None


def _check_path(path: str | os.PathLike) -> Path:
    p = Path(path)
    if not p.exists():
        raise InvalidInputError(f"bag not found: {p}")
    return p


@dataclass(frozen=True)
class RosbagSummary:
    """What a :class:`RosbagReader` has read so far.

    Attributes
    ----------
    path, topic, msgtype : str
    complete : bool
        Whether the last iteration reached the end of the topic.
    scans, beams : int
        Scans yielded and their beams.
    reversed_scans : int
        Scans with a negative ``angle_increment``; their beams were put in
        counter-clockwise order (beam 0 is then the message's last beam) and
        their :attr:`~probseg.scan.Scan.beams_reversed` is True.
    invalid_beams : dict of str to int
        Invalid beams by :class:`BeamStatus` name.
    """

    path: str
    topic: str
    msgtype: str
    complete: bool
    scans: int
    beams: int
    reversed_scans: int
    invalid_beams: dict[str, int] = field(default_factory=dict)


class RosbagReader:
    """A lazy, re-iterable reader of one LaserScan topic. Build it with :func:`read_rosbag`.

    The topic is chosen, and checked, when the reader is built; the messages
    are read, one at a time, when it is iterated.
    """

    def __init__(self, path: str | os.PathLike, topic: str | None = None, *, sensor: SensorModel | None = None):
        self.path = _check_path(path)
        self.sensor = sensor
        try:
            with _open(self.path) as reader:
                self.topics = _topics(reader)
        except _bag_errors() as exc:
            raise ParseError(f"cannot open bag: {exc}", str(self.path)) from None
        self.topic = self._choose(topic)
        self.msgtype = self.topics[self.topic][0]
        self._reset()

    def _choose(self, topic: str | None) -> str:
        lasers = [name for name, (msgtype, _) in self.topics.items() if _is_laserscan(msgtype)]
        where = f"{self.path}: "
        if topic is None:
            if len(lasers) == 1:
                return lasers[0]
            if not lasers:
                raise TopicError(f"{where}no sensor_msgs/LaserScan topic; {_listing(self.topics)}")
            raise TopicError(
                f"{where}{len(lasers)} LaserScan topics ({', '.join(lasers)}); choose one with topic=...; "
                f"{_listing(self.topics)}"
            )
        if topic not in self.topics:
            raise TopicError(f"{where}no topic {topic!r}; {_listing(self.topics)}")
        msgtype = self.topics[topic][0]
        if not _is_laserscan(msgtype):
            raise TopicError(
                f"{where}topic {topic!r} carries {msgtype}, not sensor_msgs/LaserScan; "
                f"LaserScan topics: {', '.join(lasers) or 'none'}; {_listing(self.topics)}"
            )
        return topic

    def __repr__(self) -> str:
        return f"RosbagReader({str(self.path)!r}, topic={self.topic!r})"

    def _reset(self) -> None:
        self._scans = 0
        self._beams = 0
        self._reversed = 0
        self._complete = False
        self._invalid = np.zeros(len(BeamStatus), dtype=np.int64)

    @property
    def summary(self) -> RosbagSummary:
        """A snapshot of what the current (or last) iteration has read."""
        return RosbagSummary(
            path=str(self.path),
            topic=self.topic,
            msgtype=self.msgtype,
            complete=self._complete,
            scans=self._scans,
            beams=self._beams,
            reversed_scans=self._reversed,
            invalid_beams={
                s.name.lower(): int(self._invalid[s]) for s in BeamStatus if s != BeamStatus.VALID and self._invalid[s]
            },
        )

    def __iter__(self) -> Iterator[Scan]:
        return self._iterate()

    def _iterate(self) -> Iterator[Scan]:
        self._reset()
        path = str(self.path)
        errors = _bag_errors()
        try:
            with _open(self.path) as reader:
                connections = [c for c in reader.connections if c.topic == self.topic]
                for number, (connection, _bag_time, raw) in enumerate(reader.messages(connections=connections)):
                    msg = reader.deserialize(raw, connection.msgtype)
                    scan = self._scan(msg, number, path)
                    self._scans += 1
                    self._beams += scan.n_beams
                    self._invalid += np.bincount(scan.status.astype(np.intp), minlength=len(BeamStatus))
                    yield scan
        except errors as exc:
            raise ParseError(f"topic {self.topic}, after {self._scans} scans: {exc}", path) from None
        self._complete = True

    def _scan(self, msg: Any, number: int, path: str) -> Scan:
        stamp = msg.header.stamp
        timestamp = float(stamp.sec) + 1e-9 * float(stamp.nanosec)
        # float32 fields widen exactly to float64.
        ranges, angle_min, increment, flipped = _counter_clockwise(
            np.asarray(msg.ranges, dtype=np.float64), float(msg.angle_min), float(msg.angle_increment)
        )
        if ranges.size == 1 and not increment > 0:
            increment = 1.0  # one beam: the step is never used, but Scan needs one > 0
        try:
            scan = Scan.from_laserscan(
                ranges,
                angle_min,
                increment,
                float(msg.range_min),
                float(msg.range_max),
                sensor=self.sensor,
                timestamp=timestamp,
            )
        except ProbsegError as exc:
            raise ParseError(
                f"topic {self.topic}, message {number} (stamp {timestamp:.9f}): {exc}", path
            ) from None
        if flipped:
            self._reversed += 1
            scan = scan.replace(beams_reversed=True)
        return scan


def _counter_clockwise(
    ranges: np.ndarray, angle_min: float, increment: float
) -> tuple[np.ndarray, float, float, bool]:
    """A LaserScan's beams in counter-clockwise order, as a Scan needs them.

    A negative ``angle_increment`` (a sensor that sweeps clockwise) reverses
    the beams: the last one, at ``angle_min + increment * (n - 1)``, becomes
    beam 0. Returns ``(ranges, angle_min, increment, reversed)``; any other
    geometry comes back unchanged, for :class:`Scan` to judge.
    """
    if not (math.isfinite(increment) and increment < 0 and ranges.size):
        return ranges, angle_min, increment, False
    return ranges[::-1].copy(), angle_min + increment * (ranges.size - 1), -increment, True


def read_rosbag(
    path: str | os.PathLike, topic: str | None = None, *, sensor: SensorModel | None = None
) -> RosbagReader:
    """Read the ``sensor_msgs/LaserScan`` messages of one topic of a bag, lazily.

    Parameters
    ----------
    path : str or path-like
        A ROS 1 ``.bag`` file, a ROS 2 bag directory, or its ``.db3`` or
        ``.mcap`` file.
    topic : str, optional
        The topic to read. Default: the only LaserScan topic of the bag.
    sensor : SensorModel, optional
        Noise model given to every scan.

    Returns
    -------
    RosbagReader
        Iterable of :class:`~probseg.scan.Scan` with ``timestamp`` from the
        header stamp and ``pose = odom_pose = None``, in counter-clockwise
        beam order (``beams_reversed`` says when a clockwise message was
        reversed); ``.summary`` and ``.topics`` describe the bag.

    Raises
    ------
    TopicError
        When ``topic`` is absent or not a LaserScan, or when it is None and
        the bag has no LaserScan topic or more than one. The message lists
        every topic with its type and message count.
    ParseError
        When the bag cannot be opened, or (while iterating) a message has an
        unusable geometry, e.g. ``range_max <= range_min``.
    """
    return RosbagReader(path, topic, sensor=sensor)
