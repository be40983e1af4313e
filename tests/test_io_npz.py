"""npz scan archives (exact round trip) and the format dispatcher."""

from __future__ import annotations

import gzip

import numpy as np
import pytest

from probseg.errors import InvalidInputError, ParseError
from probseg.io import detect_format, read_carmen, read_npz, read_scans, write_carmen, write_npz
from probseg.io.npz import NPZ_FORMAT
from probseg.scan import HOKUYO_UTM30LX, SICK_LMS200, BeamStatus, Scan


def _sequence(rng):
    out = []
    for k in range(5):
        n = 50 + 10 * k
        r = rng.uniform(0.2, 12.0, n)
        r[rng.choice(n, 4, replace=False)] = [np.nan, np.inf, -np.inf, 8.191]
        out.append(
            Scan.from_laserscan(
                r, -1.5 + 0.01 * k, 0.03, 0.1, 10.0,
                sensor=SICK_LMS200 if k % 2 else HOKUYO_UTM30LX,
                timestamp=None if k == 2 else 100.0 + k / 3,
                pose=None if k == 1 else rng.normal(size=3),
                odom_pose=None if k == 3 else rng.normal(size=3),
                sentinels=(8.191,),
            )
        )
    # a scan that is a subset of beams keeps its original indices
    sub = out[0]
    keep = np.arange(0, sub.n_beams, 3)
    out.append(sub.replace(ranges=sub.ranges[keep], angles=sub.angles[keep], status=sub.status[keep], indices=keep))
    return out


def _assert_same(a: Scan, b: Scan) -> None:
    for name in ("ranges", "angles", "status", "indices"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype or name == "indices"
        np.testing.assert_array_equal(x, y)  # NaN == NaN here
    assert b.status.dtype == np.int8
    assert (a.range_min, a.range_max, a.timestamp) == (b.range_min, b.range_max, b.timestamp)
    assert a.sensor == b.sensor
    for name in ("pose", "odom_pose"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None)
        if x is not None:
            np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("compress", [True, False])
def test_npz_round_trip_exact(tmp_path, rng, compress):
    scans = _sequence(rng)
    path = tmp_path / "seq.npz"
    assert write_npz(path, iter(scans), compress=compress) == len(scans)
    back = read_npz(path)
    assert len(back) == len(scans)
    for a, b in zip(scans, back):
        _assert_same(a, b)
    assert back[1].sensor is back[3].sensor  # distinct sensors are stored once
    assert back[0].status[back[0].ranges == 8.191].tolist() == [BeamStatus.SENTINEL]


def test_npz_empty_sequence(tmp_path):
    path = tmp_path / "empty.npz"
    assert write_npz(path, []) == 0
    assert read_npz(path) == []


def test_npz_rejects_foreign_and_damaged_files(tmp_path, rng):
    other = tmp_path / "other.npz"
    np.savez(other, x=np.arange(3))
    with pytest.raises(ParseError, match="missing format"):
        read_npz(other)
    good = tmp_path / "good.npz"
    write_npz(good, _sequence(rng))
    data = dict(np.load(good))
    data["ranges"] = data["ranges"][:-1]
    bad = tmp_path / "bad.npz"
    np.savez(bad, **data)
    with pytest.raises(ParseError, match="ranges has shape"):
        read_npz(bad)
    data = dict(np.load(good))
    data["version"] = np.array(99)
    np.savez(bad, **data)
    with pytest.raises(ParseError, match="version 99"):
        read_npz(bad)
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[:200])
    with pytest.raises(ParseError, match="cannot read npz"):
        read_npz(cut)
    text = tmp_path / "text.npz"
    text.write_text("range 1.0 2.0\n")
    with pytest.raises(ParseError, match="not an npz archive: the file does not start with a zip header"):
        read_npz(text)
    empty = tmp_path / "empty.npz"
    empty.write_bytes(b"")
    with pytest.raises(ParseError, match="not an npz archive"):
        read_npz(empty)
    with pytest.raises(InvalidInputError, match="not found"):
        read_npz(tmp_path / "missing.npz")
    with pytest.raises(InvalidInputError, match="not a Scan"):
        write_npz(tmp_path / "x.npz", [np.zeros(3)])
    assert str(np.load(good)["format"]) == NPZ_FORMAT


def test_carmen_to_npz_to_carmen(tmp_path, rng):
    """A scan sequence survives CARMEN -> npz -> CARMEN unchanged (to the written precision)."""
    scans = [
        Scan.from_laserscan(
            np.round(rng.uniform(0.5, 9.0, 361), 3), -np.pi / 2, np.pi / 360,
            timestamp=float(k), pose=[k, 0, 0], odom_pose=[k, 1, 0],
        )
        for k in range(3)
    ]
    log = tmp_path / "a.log"
    write_carmen(log, scans)
    first = list(read_carmen(log))
    write_npz(tmp_path / "a.npz", first)
    second = read_npz(tmp_path / "a.npz")
    for a, b in zip(first, second):
        _assert_same(a, b)
    write_carmen(tmp_path / "b.log", second)
    assert (tmp_path / "a.log").read_text() == (tmp_path / "b.log").read_text()


def test_detect_format_by_content_and_name(tmp_path, rng):
    write_npz(tmp_path / "s.npz", _sequence(rng)[:1])
    assert detect_format(tmp_path / "s.npz") == "npz"
    assert isinstance(read_scans(tmp_path / "s.npz"), list)
    with pytest.raises(InvalidInputError, match="no options"):
        read_scans(tmp_path / "s.npz", topic="/scan")
    line = "FLASER 3 1 2 3 0 0 0 0 0 0 1.0 h 1.0\n"
    (tmp_path / "noext").write_text(line)
    (tmp_path / "comment.dat").write_text("# CARMEN log\n" + line)
    with gzip.open(tmp_path / "zipped.dat", "wt") as f:
        f.write(line)
    (tmp_path / "named.clf").write_text("")
    for name in ("noext", "comment.dat", "zipped.dat", "named.clf"):
        assert detect_format(tmp_path / name) == "carmen", name
    (scan,) = list(read_scans(tmp_path / "zipped.dat", sentinel=None))
    assert scan.ranges.tolist() == [1.0, 2.0, 3.0]
    (tmp_path / "image.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    with pytest.raises(InvalidInputError, match="unknown scan file format"):
        read_scans(tmp_path / "image.png")
    (tmp_path / "folder").mkdir()
    with pytest.raises(InvalidInputError, match="not a ROS 2 bag"):
        read_scans(tmp_path / "folder")
    with pytest.raises(InvalidInputError, match="no such file"):
        read_scans(tmp_path / "nothing.log")


@pytest.mark.parametrize("damage, message", [
    (lambda a: a["ranges"].__setitem__(5, np.nan), r"scan 0, beam 5 is marked valid but its range"),
    (lambda a: a["ranges"].__setitem__(5, -1.0), r"scan 0, beam 5 is marked valid"),
    (lambda a: a["angles"].__setitem__(7, np.inf), r"scan 0, beam 7 has a non-finite angle"),
    (lambda a: a["angles"].__setitem__(slice(3, 5), a["angles"][[4, 3]]), r"scan 0: angles must increase"),
    (lambda a: a["status"].__setitem__(2, 42), r"scan 0, beam 2 has an unknown status code"),
    (lambda a: a.__setitem__("version", np.array("one")), r"version and offsets must be integers"),
])
def test_damaged_archives_are_refused_with_the_beam_named(tmp_path, damage, message):
    scan = Scan.from_ranges(np.full(20, 2.0), np.linspace(-0.5, 0.5, 20))
    good = tmp_path / "good.npz"
    write_npz(good, [scan])
    with np.load(good, allow_pickle=False) as data:
        arrays = {k: data[k].copy() for k in data.files}
    damage(arrays)
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    with pytest.raises(ParseError, match=message):
        read_npz(bad)
