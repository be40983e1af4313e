"""CARMEN reader and writer: real logs, every message layout, malformed input, round trips."""

from __future__ import annotations

import gzip
import math
import warnings

import numpy as np
import pytest

from probseg.errors import ConfigError, InvalidInputError, ParseError
from probseg.io import (
    ProbsegWarning,
    detect_sentinel,
    flaser_geometry,
    read_carmen,
    write_carmen,
)
from probseg.scan import SICK_LMS200, BeamStatus, Scan

DEG = math.pi / 180

# scans, beams, sentinel, line counts of the other message types (from the files)
REAL_LOGS = {
    "intel-corrected.log.gz": (910, 180, 81.83, {"ODOM": 14541, "NEFF": 910, "PARAM": 2, "#": 2}),
    "aces-corrected.log.gz": (440, 180, 50.0, {"ODOM": 7814, "NEFF": 440, "PARAM": 4, "#": 2}),
    "csail-corrected.log.gz": (406, 361, 81.91, {"ODOM": 2394, "NEFF": 406, "PARAM": 119, "#": 2}),
    "freiburg-079-corrected.log.gz": (4791, 360, 81.91, {"ODOM": 9725, "NEFF": 4791, "PARAM": 187, "#": 2}),
    "laserazos-sm3.log.gz": (778, 361, None, {}),
}


@pytest.fixture(scope="module")
def real_logs(carmen_dir):
    """Every real log read once: (scans, summary) by file name."""
    out = {}
    for name in REAL_LOGS:
        reader = read_carmen(carmen_dir / name)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # the real logs must read without any warning
            scans = list(reader)
        out[name] = (scans, reader.summary)
    return out


# ---------------------------------------------------------------------------
# real logs


@pytest.mark.data
@pytest.mark.parametrize("name", list(REAL_LOGS))
def test_real_log_counts_angles_poses(real_logs, name):
    n_scans, n_beams, _, _ = REAL_LOGS[name]
    scans, summary = real_logs[name]
    assert len(scans) == n_scans == summary.scans == summary.scans_by_type["FLASER"]
    assert all(s.n_beams == n_beams for s in scans)
    assert summary.beams == n_scans * n_beams
    assert summary.complete and summary.bad_lines == 0 and not summary.unknown_types
    step = 1.0 * DEG if n_beams in (180, 181) else 0.5 * DEG
    expected = -90 * DEG + step * np.arange(n_beams)
    for s in scans[:: max(1, n_scans // 50)]:
        np.testing.assert_allclose(s.angles, expected, rtol=0, atol=1e-12)
        assert s.pose is not None and s.odom_pose is not None
        assert np.all(np.isfinite(s.pose)) and np.all(np.isfinite(s.odom_pose))
    # 180 beams span 179 deg and 360 beams 179.5 deg: the last beam is absent, not squeezed in.
    span = {180: 179.0, 181: 180.0, 360: 179.5, 361: 180.0}[n_beams]
    assert scans[0].angles[-1] - scans[0].angles[0] == pytest.approx(span * DEG, abs=1e-12)


@pytest.mark.data
@pytest.mark.parametrize("name", list(REAL_LOGS))
def test_real_log_sentinel_and_invalid_beams(real_logs, name):
    _, _, sentinel, _ = REAL_LOGS[name]
    scans, summary = real_logs[name]
    assert summary.sentinel_source == "auto"
    assert summary.sentinel == sentinel
    ranges = np.concatenate([s.ranges for s in scans])
    status = np.concatenate([s.status for s in scans])
    if sentinel is None:
        # laserazos marks no return with NaN; its top finite value (7.999 m) is a smooth tail.
        assert summary.sentinel_estimate.value is None
        assert summary.sentinel_estimate.top == pytest.approx(7.999)
        n_nan = int(np.isnan(ranges).sum())
        assert n_nan == 19234 == summary.invalid_beams["nan"]
        assert np.all((status == BeamStatus.NAN) == np.isnan(ranges))
        assert "sentinel" not in summary.invalid_beams
    else:
        at_sentinel = ranges == sentinel
        # The spike is large: hundreds to tens of thousands of readings, none near it from a wall.
        assert at_sentinel.sum() >= 600
        assert np.array_equal(status == BeamStatus.SENTINEL, at_sentinel)
        assert summary.invalid_beams == {"sentinel": int(at_sentinel.sum())}
        assert summary.sentinel_estimate.expected < 1.0
        assert all(s.range_max == sentinel for s in scans[:5])
        # Every valid reading lies below the sentinel band (aces has real walls at 49.91 m).
        assert ranges[status == BeamStatus.VALID].max() < sentinel - summary.sentinel_estimate.tolerance


@pytest.mark.data
@pytest.mark.parametrize("name", list(REAL_LOGS))
def test_real_log_skipped_lines_counted(real_logs, name):
    n_scans, _, _, others = REAL_LOGS[name]
    scans, summary = real_logs[name]
    assert summary.skipped_by_type == others
    assert summary.lines_by_type == {"FLASER": n_scans, **others}
    assert summary.lines == n_scans + sum(others.values())


@pytest.mark.data
def test_real_log_timestamps(real_logs):
    scans, _ = real_logs["intel-corrected.log.gz"]
    t = np.array([s.timestamp for s in scans])
    assert np.all(np.isfinite(t)) and t[0] == pytest.approx(32.9068) and t[-1] == pytest.approx(2683.77)
    # the subsampled log steps back in time at 4 places; the reader keeps them as written
    assert np.count_nonzero(np.diff(t) <= 0) == 4
    laserazos, _ = real_logs["laserazos-sm3.log.gz"]
    assert all(s.timestamp is None for s in laserazos)


@pytest.mark.data
def test_real_log_sentinel_override_and_disable(carmen_dir):
    path = carmen_dir / "aces-corrected.log.gz"
    off = read_carmen(path, sentinel=None)
    first = next(iter(off))
    assert off.summary.sentinel is None and off.summary.sentinel_source == "disabled"
    assert np.all(first.status == BeamStatus.VALID)  # the 50 m readings now count as walls
    user = read_carmen(path, sentinel=50.0, range_max=40.0)
    first = next(iter(user))
    assert user.summary.sentinel_source == "user" and first.range_max == 40.0
    assert np.array_equal(first.status == BeamStatus.SENTINEL, first.ranges == 50.0)


# ---------------------------------------------------------------------------
# synthetic logs: layouts


def _flaser(ranges, pose=(1.0, 2.0, 0.5), odom=(1.1, 2.1, 0.6), tail=" 12.5 host 12.6"):
    vals = " ".join(f"{r:g}" for r in ranges)
    return f"FLASER {len(ranges)} {vals} {' '.join(map(str, pose))} {' '.join(map(str, odom))}{tail}\n"


def _write(tmp_path, text, name="log.log", gz=False):
    path = tmp_path / name
    if gz:
        with gzip.open(path, "wt") as f:
            f.write(text)
    else:
        path.write_text(text)
    return path


@pytest.mark.parametrize("n,step,span", [(180, 1.0, 179.0), (181, 1.0, 180.0), (360, 0.5, 179.5), (361, 0.5, 180.0)])
def test_flaser_geometry_standard(n, step, span):
    angle_min, increment, standard = flaser_geometry(n)
    assert standard and angle_min == pytest.approx(-90 * DEG) and increment == pytest.approx(step * DEG)
    assert increment * (n - 1) == pytest.approx(span * DEG)


def test_flaser_other_count_spread_over_180_with_notice(tmp_path):
    path = _write(tmp_path, _flaser(np.linspace(1, 2, 91)))
    reader = read_carmen(path, sentinel=None)
    (scan,) = list(reader)
    assert scan.angles[0] == pytest.approx(-math.pi / 2) and scan.angles[-1] == pytest.approx(math.pi / 2)
    assert any("91 beams" in n for n in reader.summary.notices)


def test_flaser_fields(tmp_path):
    ranges = np.linspace(1.0, 3.0, 181)
    path = _write(tmp_path, _flaser(ranges))
    (scan,) = list(read_carmen(path, sentinel=None))
    np.testing.assert_allclose(scan.ranges, ranges, atol=5e-6)
    np.testing.assert_array_equal(scan.pose, [1.0, 2.0, 0.5])
    np.testing.assert_array_equal(scan.odom_pose, [1.1, 2.1, 0.6])
    assert scan.timestamp == 12.5


def test_tabs_and_missing_trailing_fields(tmp_path):
    ranges = list(np.round(np.linspace(1.0, 4.0, 180), 3)) + [float("nan")]
    line = "FLASER\t181\t" + "\t".join(map(str, ranges)) + "\t0.5\t-0.4\t-1.0\t0.5\t-0.4\t-1.0\n"
    path = _write(tmp_path, line + line.replace("\t", "  "), gz=True)
    scans = list(read_carmen(path))
    assert len(scans) == 2
    for s in scans:
        assert s.timestamp is None and s.n_beams == 181
        assert s.status[-1] == BeamStatus.NAN and s.n_valid == 180
    # a timestamp without host name and logger timestamp is also accepted
    path = _write(tmp_path, _flaser([1.0] * 180, tail=" 7.25"))
    assert next(iter(read_carmen(path, sentinel=None))).timestamp == 7.25


def test_rawlaser_layout(tmp_path):
    # RAWLASER1 laser_type start_angle fov res max_range accuracy remission_mode n r.. n_rem rem.. ts host lts
    r = [1.0, 2.0, 8.0, 3.0, 8.0, 9.0]
    line = f"RAWLASER1 0 -0.5 0.5 0.1 8.0 0.01 0 6 {' '.join(map(str, r))} 2 0.3 0.4 99.5 myhost 99.6\n"
    path = _write(tmp_path, line)
    reader = read_carmen(path, sentinel=None)
    (scan,) = list(reader)
    np.testing.assert_allclose(scan.angles, -0.5 + 0.1 * np.arange(6), atol=1e-15)
    assert scan.range_max == 8.0 and scan.timestamp == 99.5 and scan.pose is None and scan.odom_pose is None
    assert scan.status.tolist() == [0, 0, BeamStatus.SENTINEL, 0, BeamStatus.SENTINEL, BeamStatus.ABOVE_MAX]
    assert reader.summary.scans_by_type == {"RAWLASER1": 1}


def test_robotlaser_layout(tmp_path):
    r = [1.0, 1.5, 50.0, 2.0]
    line = (
        f"ROBOTLASER1 0 -1.0 0.75 0.25 50.0 0.01 0 4 {' '.join(map(str, r))} 0 "
        "1 2 0.3 4 5 0.6 0.1 0.2 0.5 0.4 0 123.25 host 123.5\n"
    )
    path = _write(tmp_path, "# comment\n" + line + line.replace(" 123.25 host 123.5", ""))
    scans = list(read_carmen(path))
    assert len(scans) == 2
    s = scans[0]
    np.testing.assert_allclose(s.angles, [-1.0, -0.75, -0.5, -0.25], atol=1e-15)
    np.testing.assert_array_equal(s.pose, [1, 2, 0.3])
    np.testing.assert_array_equal(s.odom_pose, [4, 5, 0.6])
    assert s.timestamp == 123.25 and scans[1].timestamp is None
    assert s.status.tolist() == [0, 0, BeamStatus.SENTINEL, 0]


def test_message_types_selects(tmp_path):
    raw = "RAWLASER1 0 -0.5 0.5 0.1 8.0 0.01 0 3 1 2 3 0 1.0 h 1.0\n"
    path = _write(tmp_path, _flaser([1.0] * 180) + raw)
    reader = read_carmen(path, sentinel=None, message_types=["RAWLASER1"])
    assert [s.n_beams for s in reader] == [3]
    assert reader.summary.skipped_by_type == {"FLASER": 1}
    with pytest.raises(ConfigError, match="message_types"):
        read_carmen(path, message_types=["ODOM"])


def test_known_types_skipped_unknown_warned(tmp_path):
    text = (
        "# a comment\n\n"
        "PARAM robot_use_laser on nohost 0\nODOM 0 0 0 0 0 0 1.0 h 1.0\nNEFF 15\nSYNC x\nTRUEPOS 0 0 0 0 0 0 1 h 1\n"
        + _flaser([1.0] * 180)
        + "VECTORMOVE 1 2\nVECTORMOVE 3 4\nRLASER 1 1.0 0 0 0 0 0 0\n"
    )
    path = _write(tmp_path, text)
    reader = read_carmen(path)
    with pytest.warns(ProbsegWarning) as record:
        scans = list(reader)
    assert len(scans) == 1
    messages = [str(w.message) for w in record]
    assert sum("VECTORMOVE" in m for m in messages) == 1  # announced once, counted twice
    assert any("RLASER" in m and "not supported" in m for m in messages)
    s = reader.summary
    assert s.unknown_types == {"VECTORMOVE": 2} and s.unknown_first_line == {"VECTORMOVE": 9}
    assert s.skipped_by_type == {
        "#": 1, "<blank>": 1, "PARAM": 1, "ODOM": 1, "NEFF": 1, "SYNC": 1, "TRUEPOS": 1, "VECTORMOVE": 2, "RLASER": 1
    }
    assert s.lines == 11 == sum(s.lines_by_type.values())


def test_gzip_detected_by_content_not_name(tmp_path):
    text = _flaser([2.0] * 360)
    gz_named_log = _write(tmp_path, text, name="scan.log", gz=True)
    plain_named_gz = _write(tmp_path, text, name="scan.log.gz", gz=False)
    a = next(iter(read_carmen(gz_named_log, sentinel=None)))
    b = next(iter(read_carmen(plain_named_gz, sentinel=None)))
    np.testing.assert_array_equal(a.ranges, b.ranges)


def test_reader_is_lazy_and_reiterable(tmp_path):
    good = _flaser([1.0] * 180)
    path = _write(tmp_path, good * 3 + "FLASER 180 1 2 3\n")
    reader = read_carmen(path, sentinel=None)
    it = iter(reader)
    next(it)
    assert reader.summary.scans == 1 and reader.summary.lines == 1  # one line read so far
    with pytest.raises(ParseError):
        list(it)
    with pytest.warns(ProbsegWarning, match="truncated FLASER"):
        assert len(list(read_carmen(path, sentinel=None, strict=False))) == 3


# ---------------------------------------------------------------------------
# malformed input


def _bad_cases():
    good = _flaser([1.0] * 180)
    return {
        "truncated line": ("FLASER 180 1.0 1.0 1.0\n", "truncated FLASER"),
        "one value too many": (_flaser([1.0] * 181).replace("FLASER 181", "FLASER 180"), "does not match"),
        "one value too few": (_flaser([1.0] * 179).replace("FLASER 179", "FLASER 180"), "does not match"),
        "non-numeric token": (good.replace("1 1 1", "1 x 1", 1), r"field 4 \('x'\) is not a number"),
        "bad count": (good.replace("FLASER 180", "FLASER 18o"), "non-negative integer"),
        "truncated rawlaser": ("RAWLASER1 0 -0.5 0.5 0.1 8.0 0.01 0 6 1 2\n", "truncated RAWLASER1"),
        "non-finite pose": (_flaser([1.0] * 180, pose=("nan", 0, 0)), "pose must be finite"),
        "non-finite timestamp": (_flaser([1.0] * 180, tail=" nan host 1.0"), "timestamp .* must be finite"),
        "declaration not a number": ("# probseg: range_min x range_max 30 beams_reversed 0\n", r"field 4 \('x'\) is not a number"),
        "declaration interval": ("# probseg: range_min 5 range_max 1 beams_reversed 0\n", "need 0 <= range_min < range_max"),
        "declaration key": ("# probseg: range_min 0 range_max 1 beams_reversed 0 colour red\n", "unknown key 'colour'"),
        "declaration missing key": ("# probseg: range_max 1 beams_reversed 0\n", "missing range_min"),
        "declaration flag": ("# probseg: range_min 0 range_max 1 beams_reversed yes\n", "must be 0 or 1"),
    }


@pytest.mark.parametrize("case", list(_bad_cases()))
def test_malformed_line_strict_names_file_and_line(tmp_path, case):
    bad, reason = _bad_cases()[case]
    good = _flaser([1.0] * 180)
    path = _write(tmp_path, good + "ODOM 0 0 0 0 0 0 1 h 1\n" + bad + good)
    with pytest.raises(ParseError, match=reason) as info:
        list(read_carmen(path, sentinel=None))
    assert info.value.line == 3 and info.value.path == str(path)
    assert f"{path}:3:" in str(info.value)


@pytest.mark.parametrize("case", list(_bad_cases()))
def test_malformed_line_lenient_warns_and_counts(tmp_path, case):
    bad, reason = _bad_cases()[case]
    good = _flaser([1.0] * 180)
    path = _write(tmp_path, good + bad + good + bad)
    reader = read_carmen(path, strict=False)
    with pytest.warns(ProbsegWarning, match=reason):
        scans = list(reader)
    assert len(scans) == 2
    s = reader.summary
    assert s.bad_lines == 2 and [p.line for p in s.problems] == [2, 4]
    kind = bad.split()[0]
    assert s.skipped_by_type[kind] == 2 and s.complete


def test_truncated_gzip(tmp_path):
    text = "".join(_flaser(np.full(180, 1.0 + 0.001 * k)) for k in range(400))
    data = gzip.compress(text.encode())
    path = tmp_path / "cut.log.gz"
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ParseError, match="truncated gzip") as info:
        list(read_carmen(path, sentinel=None))
    assert info.value.line is not None and info.value.line > 1
    reader = read_carmen(path, strict=False, sentinel=None)
    with pytest.warns(ProbsegWarning, match="truncated gzip"):
        scans = list(reader)
    assert 0 < len(scans) < 400
    assert reader.summary.truncated and not reader.summary.complete
    assert len(scans) == info.value.line - 1 or len(scans) == info.value.line - 2
    # a damaged header (gzip.BadGzipFile) is reported the same way, at line 1
    bad = tmp_path / "bad.log.gz"
    bad.write_bytes(b"\x1f\x8b" + b"x" * 30)
    with pytest.raises(ParseError, match="damaged or truncated gzip") as info:
        list(read_carmen(bad))
    assert info.value.line == 1


def test_options_are_checked(tmp_path):
    path = _write(tmp_path, _flaser([1.0] * 180))
    with pytest.raises(ConfigError):
        read_carmen(path, sentinel="detect")
    with pytest.raises(ConfigError):
        read_carmen(path, sentinel=float("nan"))
    with pytest.raises(ConfigError):
        read_carmen(path, range_min=2.0, range_max=1.0)
    with pytest.raises(InvalidInputError, match="not found"):
        read_carmen(tmp_path / "missing.log")


# ---------------------------------------------------------------------------
# sentinel detection


def test_detect_sentinel_spike_vs_smooth_tail(rng):
    walls = rng.exponential(4.0, 50_000)
    walls = np.round(walls[walls < 30.0], 2)
    assert detect_sentinel(walls).value is None  # a smooth tail is no sentinel
    spiked = np.r_[walls, np.full(40, 32.767)]
    est = detect_sentinel(spiked)
    assert est.value == 32.767 and est.n_top == 40
    # a sentinel that wobbles by a centimetre ("about 51.1 m") is still one spike
    wobble = np.r_[walls, 51.1 + rng.uniform(-0.01, 0.0, 200)]
    est = detect_sentinel(wobble)
    assert est.value == pytest.approx(51.1, abs=0.011) and est.n_top == 200
    # a saturated sensor whose readings pile up smoothly to its maximum is not flagged
    ramp = np.round(rng.uniform(0.0, 8.0, 100_000), 3)
    assert detect_sentinel(ramp).value is None


def test_detect_sentinel_ignores_constant_scan():
    # every beam at one range (a test fixture, a blocked sensor) is data, not a sentinel
    est = detect_sentinel(np.full(361, 1.5))
    assert est.value is None and est.n_top == 361 and est.fraction == 1.0


def test_detect_sentinel_nan_only_and_empty():
    est = detect_sentinel(np.array([np.nan, np.inf, -np.inf]))
    assert est.value is None and est.top is None and (est.n_nan, est.n_posinf, est.n_neginf) == (1, 1, 1)
    assert "no finite reading" in est.describe()


# ---------------------------------------------------------------------------
# writer


def _scans(rng, n_scans=6, n_beams=181):
    angle_min, step, _ = flaser_geometry(n_beams)
    scans = []
    for k in range(n_scans):
        r = rng.uniform(0.3, 30.0, n_beams)
        r[rng.choice(n_beams, 20, replace=False)] = np.inf
        r[rng.choice(n_beams, 5, replace=False)] = np.nan
        scans.append(
            Scan.from_laserscan(
                r, angle_min, step, 0.0, 40.0,
                timestamp=1000.0 + 0.1 * k + 1e-7,
                pose=rng.normal(size=3), odom_pose=rng.normal(size=3),
            )
        )
    return scans


@pytest.mark.parametrize("name", ["sim.log", "sim.log.gz"])
def test_write_flaser_round_trip(tmp_path, rng, name):
    scans = _scans(rng)
    path = tmp_path / name
    assert write_carmen(path, scans) == len(scans)
    assert (path.read_bytes()[:2] == b"\x1f\x8b") == name.endswith(".gz")
    reader = read_carmen(path)
    back = list(reader)
    assert reader.summary.sentinel == 81.91 and reader.summary.scans_by_type == {"FLASER": len(scans)}
    for a, b in zip(scans, back):
        np.testing.assert_array_equal(a.valid, b.valid)
        np.testing.assert_allclose(b.ranges[b.valid], a.ranges[a.valid], rtol=0, atol=5e-4 + 1e-12)
        assert np.all(b.status[~b.valid] == BeamStatus.SENTINEL)
        np.testing.assert_allclose(b.angles, a.angles, atol=1e-12)
        np.testing.assert_array_equal(b.pose, a.pose)
        np.testing.assert_array_equal(b.odom_pose, a.odom_pose)
        assert b.timestamp == a.timestamp


def test_write_exact_precision_and_no_timestamp(tmp_path, rng):
    scans = [s.replace(timestamp=None) for s in _scans(rng, n_scans=2, n_beams=360)]
    path = tmp_path / "exact.log"
    write_carmen(path, scans, precision=None, sentinel=99.0)
    back = list(read_carmen(path, sentinel=99.0))
    for a, b in zip(scans, back):
        np.testing.assert_array_equal(b.ranges[b.valid], a.ranges[a.valid])
        assert b.timestamp is None


def test_write_non_flaser_geometry(tmp_path, rng):
    r = rng.uniform(0.5, 10.0, 100)
    r[[3, 50]] = np.inf
    scan = Scan.from_laserscan(r, -1.2, 0.021, 0.1, 20.0, timestamp=5.0, pose=[0, 0, 0], odom_pose=[1, 1, 1])
    with pytest.raises(InvalidInputError, match="not the FLASER geometry"):
        write_carmen(tmp_path / "x.log", [scan], message="FLASER")
    path = tmp_path / "auto.log"
    write_carmen(path, [scan], precision=None)
    reader = read_carmen(path)
    (back,) = list(reader)
    assert reader.summary.scans_by_type == {"ROBOTLASER1": 1}
    np.testing.assert_allclose(back.angles, scan.angles, atol=1e-12)
    np.testing.assert_array_equal(back.ranges[back.valid], scan.ranges[scan.valid])
    assert back.status[3] == back.status[50] == BeamStatus.SENTINEL and back.n_valid == 98
    np.testing.assert_array_equal(back.odom_pose, [1, 1, 1])


def test_write_refuses_what_it_cannot_store(tmp_path, rng):
    scan = _scans(rng, n_scans=1)[0]
    with pytest.raises(InvalidInputError, match="no pose"):
        write_carmen(tmp_path / "a.log", [scan.replace(pose=None)])
    write_carmen(tmp_path / "b.log", [scan.replace(pose=None)], default_pose=(0, 0, 0))
    with pytest.raises(InvalidInputError, match="scan 0, beam"):
        write_carmen(tmp_path / "c.log", [scan], sentinel=5.0)
    odd = Scan.from_ranges([1.0, 1.0, 1.0], [0.0, 0.1, 0.3], pose=[0, 0, 0], odom_pose=[0, 0, 0])
    with pytest.raises(InvalidInputError, match="not evenly spaced"):
        write_carmen(tmp_path / "d.log", [odd])


def test_a_few_invalid_beams_written_by_probseg_read_back_invalid(tmp_path):
    """The writer's header names its sentinel; the reader honours it even without a spike."""
    ranges = np.full(181, 2.0)
    ranges[[3, 50, 51, 120, 170]] = np.nan
    scan = Scan.from_laserscan(ranges, -np.pi / 2, np.deg2rad(1.0), pose=[0, 0, 0], odom_pose=[0, 0, 0])
    path = tmp_path / "few.log"
    write_carmen(path, [scan])
    back = list(read_carmen(path))[0]
    assert back.n_valid == scan.n_valid == 176
    assert set(np.flatnonzero(~back.valid)) == {3, 50, 51, 120, 170}


# ---------------------------------------------------------------------------
# the range interval: no CARMEN laser message has a range_min field


def _robotlaser_scan(rng, range_min=0.1, range_max=20.0, n=100):
    r = rng.uniform(0.5, 10.0, n)
    r[[3, 50]] = np.inf
    return Scan.from_laserscan(r, -1.2, 0.021, range_min, range_max, timestamp=5.0, pose=[0, 0, 0],
                               odom_pose=[1, 1, 1])


@pytest.mark.parametrize("message", ["FLASER", "ROBOTLASER1"])
def test_round_trip_keeps_range_min_and_range_max(tmp_path, rng, message):
    """FLASER has no interval field at all; ROBOTLASER1's maximum_range holds the sentinel."""
    if message == "FLASER":
        scans = [s.replace(range_min=rmin, range_max=rmax)
                 for s, (rmin, rmax) in zip(_scans(rng, n_scans=3), [(0.1, 30.0), (0.1, 30.0), (0.0225, math.inf)])]
    else:
        scans = [_robotlaser_scan(rng, 0.1, 30.0), _robotlaser_scan(rng, 0.1, 30.0), _robotlaser_scan(rng, 0.3, 8.5)]
    path = tmp_path / "interval.log"
    write_carmen(path, scans, message=message, precision=None)
    declarations = [line for line in path.read_text().splitlines() if line.startswith("# probseg:")]
    assert len(declarations) == 2  # one per change, not one per scan
    reader = read_carmen(path)
    back = list(reader)
    assert [(b.range_min, b.range_max) for b in back] == [(a.range_min, a.range_max) for a in scans]
    for a, b in zip(scans, back):
        np.testing.assert_array_equal(b.valid, a.valid)
    assert reader.summary.range_min_sources == {"declared": 3}
    assert reader.summary.range_max_sources == {"declared": 3}
    assert not any("range_min" in n for n in reader.summary.notices)


def test_foreign_log_range_min_is_the_documented_default(tmp_path):
    raw = "RAWLASER1 0 -0.5 0.5 0.1 8.0 0.01 0 3 0.05 2 3 0 1.0 h 1.0\n"
    path = _write(tmp_path, _flaser([1.0] * 180) + raw)
    reader = read_carmen(path, sentinel=None)
    flaser, rawlaser = list(reader)
    assert flaser.range_min == rawlaser.range_min == 0.0
    assert (flaser.range_max, rawlaser.range_max) == (math.inf, 8.0)
    assert rawlaser.status[0] == BeamStatus.VALID
    summary = reader.summary
    assert summary.range_min_sources == {"default": 2}
    assert summary.range_max_sources == {"none": 1, "maximum_range": 1}
    assert any("no range_min field" in n and "range_min=" in n for n in summary.notices)
    user = read_carmen(path, sentinel=50.0, range_min=0.1)
    flaser, rawlaser = list(user)
    assert flaser.range_min == rawlaser.range_min == 0.1 and rawlaser.status[0] == BeamStatus.BELOW_MIN
    assert user.summary.range_min_sources == {"user": 2}
    assert user.summary.range_max_sources == {"sentinel": 1, "maximum_range": 1}
    assert not any("range_min" in n for n in user.summary.notices)


def test_reader_options_override_the_declaration(tmp_path, rng):
    scan = _robotlaser_scan(rng, 0.1, 30.0)
    path = tmp_path / "declared.log"
    write_carmen(path, [scan])
    reader = read_carmen(path, range_min=0.6, range_max=9.0)
    (back,) = list(reader)
    assert (back.range_min, back.range_max) == (0.6, 9.0)
    assert reader.summary.range_min_sources == reader.summary.range_max_sources == {"user": 1}
    r = scan.ranges
    assert np.all(back.status[scan.valid & (r < 0.6)] == BeamStatus.BELOW_MIN)
    assert np.all(back.status[scan.valid & (r > 9.0)] == BeamStatus.ABOVE_MAX)


def test_bad_declaration_lenient_falls_back_to_the_defaults(tmp_path):
    good = _flaser([1.0] * 180)
    path = _write(tmp_path, "# probseg: range_min 0.5 range_max 20 beams_reversed 1\n" + good
                  + "# probseg: range_min 0.5 range_max nope beams_reversed 1\n" + good)
    reader = read_carmen(path, strict=False, sentinel=None)
    with pytest.warns(ProbsegWarning, match="log.log:3: .*'nope'"):
        first, second = list(reader)
    assert (first.range_min, first.range_max, first.beams_reversed) == (0.5, 20.0, True)
    assert (second.range_min, second.range_max, second.beams_reversed) == (0.0, math.inf, False)
    assert reader.summary.range_min_sources == {"declared": 1, "default": 1}


# ---------------------------------------------------------------------------
# rounding to `precision` never changes a beam's validity


def _flaser_scan(ranges, range_min=0.0, range_max=math.inf):
    ranges = np.asarray(ranges, dtype=np.float64)
    angle_min, step, _ = flaser_geometry(ranges.size)
    return Scan.from_laserscan(ranges, angle_min, step, range_min, range_max, timestamp=1.0,
                               pose=[0, 0, 0], odom_pose=[0, 0, 0])


# (first beams, range_min, range_max, sentinel, precision); the first beam is the one at stake
ROUNDING_CASES = {
    "valid rounds to 0": ([0.0004], 0.0, math.inf, 81.91, 3),
    "valid at range_min rounds below it": ([0.0225, 0.02251], 0.0225, 30.0, 81.91, 3),
    "valid rounds above range_max": ([5.0006, 5.0004], 0.0, 5.0008, 81.91, 3),
    "valid rounds into the sentinel's tolerance": ([81.8896], 0.0, math.inf, 81.91, 3),
    "valid rounds above range_max (1 decimal)": ([7.96], 0.0, 7.97, 81.91, 1),
    "invalid sentinel rounds out of its tolerance (1 decimal)": ([np.nan], 0.0, math.inf, 81.94, 1),
    "invalid sentinel rounds out of its tolerance (0 decimals)": ([np.inf], 0.0, math.inf, 81.4, 0),
}


@pytest.mark.parametrize("message", ["FLASER", "ROBOTLASER1"])
@pytest.mark.parametrize("case", list(ROUNDING_CASES))
def test_rounding_never_changes_validity(tmp_path, case, message):
    first, range_min, range_max, sentinel, precision = ROUNDING_CASES[case]
    scan = _flaser_scan(list(first) + [2.0] * (181 - len(first)), range_min, range_max)
    path = tmp_path / "edge.log"
    write_carmen(path, [scan], message=message, sentinel=sentinel, precision=precision)
    (back,) = list(read_carmen(path))
    np.testing.assert_array_equal(back.valid, scan.valid)
    if scan.valid[0]:
        assert back.ranges[0] == scan.ranges[0]  # the boundary beam is written exactly
    else:
        assert back.status[0] == BeamStatus.SENTINEL
    # the other beams keep the requested precision
    fields = path.read_text().splitlines()[-1].split()
    assert f"{2.0:.{precision}f}" in fields


@pytest.mark.parametrize("precision", [0, 1, 2, 3])
def test_rounding_keeps_validity_near_every_boundary(tmp_path, rng, precision):
    """Ranges crowd range_min, range_max, 0 and the sentinel, none of them on the decimal grid."""
    scans = []
    for _ in range(20):
        range_min = float(rng.uniform(0.0, 0.05))
        range_max = float(rng.uniform(5.0, 9.0))
        sentinel = float(rng.uniform(range_max + 0.03, range_max + 1.0))
        near = np.concatenate([range_min + rng.normal(0, 0.6 * 10.0**-precision, 60),
                               range_max + rng.normal(0, 0.6 * 10.0**-precision, 60),
                               rng.uniform(0, 10.0**-precision, 30),
                               rng.uniform(0.5, range_max, 31)])
        near[rng.choice(near.size, 10, replace=False)] = np.nan
        scan = _flaser_scan(near, range_min, range_max)
        scans.append((scan, sentinel))
        # without a range_max, valid ranges reach up to the sentinel's tolerance band
        below_band = sentinel - 0.02 - rng.uniform(1e-9, 10.0**-precision, 181)
        scans.append((_flaser_scan(below_band, range_min), sentinel))
    for k, (scan, sentinel) in enumerate(scans):
        path = tmp_path / f"s{k}.log"
        write_carmen(path, [scan], sentinel=sentinel, precision=precision)
        (back,) = list(read_carmen(path))
        np.testing.assert_array_equal(back.valid, scan.valid, err_msg=f"scan {k}")
        assert np.all(np.abs(back.ranges[back.valid] - scan.ranges[scan.valid]) <= 0.5 * 10.0**-precision + 1e-12)


def test_writer_refuses_a_valid_beam_that_cannot_read_back_valid(tmp_path):
    scan = _flaser_scan([0.3] + [2.0] * 180)
    inconsistent = scan.replace(range_min=0.5)  # replace() does not reclassify
    with pytest.raises(InvalidInputError, match=r"scan 0, beam 0: valid range 0.3 would read back as BELOW_MIN"):
        write_carmen(tmp_path / "x.log", [inconsistent])


def test_an_interval_clash_names_where_each_end_came_from(tmp_path):
    # The file declares range_min 0.1; the caller asks for range_max 0.05.
    scan = Scan.from_ranges(np.full(181, 3.0), angle_min=-np.pi / 2, angle_increment=np.pi / 180,
                            sensor=SICK_LMS200, range_min=0.1, range_max=8.0, pose=np.zeros(3),
                            odom_pose=np.zeros(3))
    path = tmp_path / "clash.log"
    write_carmen(path, [scan])
    with pytest.raises(ParseError, match=r"clash.log:\d+: range_min 0.1 \(the file's '# probseg:' declaration\) "
                                         r"is not below range_max 0.05 \(the reader's option\)"):
        list(read_carmen(path, range_max=0.05))
