"""The ``probseg`` command, the JSON Lines results and their schema, and the plots."""

from __future__ import annotations

import dataclasses
import io
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from probseg.cli import METHODS, main
from probseg.errors import InvalidInputError, NonFiniteError, ParseError
from probseg.geometry import Line, Segment
from probseg.io.results import (
    RESULT_SCHEMA,
    SCHEMA_VERSION,
    SCHEMA_VERSIONS,
    read_results,
    result_to_json,
    segments_from_json,
    validate,
    validate_result,
    write_results,
)
from probseg.pipeline import segment, segment_many
from probseg.segmenters import REGISTRY

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def sim_pairs():
    from probseg.sim import default_dataset

    return list(default_dataset(n_scans=4, seed=11))


@pytest.fixture(scope="module")
def npz_path(tmp_path_factory, sim_pairs):
    from probseg.io import write_npz

    path = tmp_path_factory.mktemp("cli") / "sim.npz"
    write_npz(path, [s for s, _ in sim_pairs])
    return path


def read_lines(text: str) -> list[dict]:
    objs = [json.loads(line) for line in text.splitlines() if line.strip()]
    for obj in objs:
        validate_result(obj)
    return objs


# -- the schema and the validator -------------------------------------------------------
def test_documented_schema_equals_result_schema():
    doc = (REPO / "docs" / "output-schema.md").read_text()
    blocks = re.findall(r"```json\n(.*?)```", doc, flags=re.S)
    schemas = [json.loads(b) for b in blocks if b.lstrip().startswith('{\n  "$schema"')]
    assert schemas == [RESULT_SCHEMA]
    assert RESULT_SCHEMA["properties"]["schema_version"]["enum"] == list(SCHEMA_VERSIONS)
    assert SCHEMA_VERSIONS[-1] == SCHEMA_VERSION == "1.1"
    assert f"Schema version: **{SCHEMA_VERSION}**" in doc and f'"schema_version":"{SCHEMA_VERSION}"' in doc


def test_result_json_validates_and_round_trips(sim_pairs, tmp_path):
    scans = [s for s, _ in sim_pairs]
    results = list(segment_many(scans, "split_merge"))
    path = tmp_path / "out.jsonl"
    assert write_results(path, results) == len(scans)
    objs = list(read_results(path))
    assert [o["scan_index"] for o in objs] == list(range(len(scans)))
    for obj, result, scan in zip(objs, results, scans):
        assert obj["timestamp"] == scan.timestamp
        assert obj["method"] == "split_merge"
        assert obj["used_points"] == result.n_points_used
        back = segments_from_json(obj)
        assert len(back) == result.n_segments > 0
        for a, b in zip(back, result.segments):
            assert a.line.rho == b.line.rho and a.line.theta == b.line.theta
            np.testing.assert_array_equal(a.line.cov, b.line.cov)
            np.testing.assert_array_equal(a.indices, b.indices)
            np.testing.assert_array_equal(a.start, b.start)
    gz = tmp_path / "out.jsonl.gz"
    write_results(gz, results)
    assert list(read_results(gz)) == objs


def _valid_object(sim_pairs) -> dict:
    return result_to_json(segment(sim_pairs[0][0], "split_merge"), 3)


def test_validator_rejects_broken_objects(sim_pairs):
    good = _valid_object(sim_pairs)
    validate_result(good)
    assert validate(good, RESULT_SCHEMA) == []

    def broken(change):
        obj = json.loads(json.dumps(good))
        change(obj)
        return obj

    cases = {
        "missing required field 'method'": lambda o: o.pop("method"),
        "unexpected field 'extra'": lambda o: o.update(extra=1),
        "must be one of ['1.0', '1.1']": lambda o: o.update(schema_version="0.9"),
        "expected boolean or null": lambda o: o.update(beams_reversed=1),
        "expected integer": lambda o: o.update(scan_index=1.5),
        "below the minimum": lambda o: o["segments"][0].update(rho=-0.1),
        "above the maximum": lambda o: o["segments"][0].update(theta=4.0),
        "at most 2 allowed": lambda o: o["segments"][0].update(start=[0.0, 1.0, 2.0]),
        "not strictly increasing": lambda o: o["segments"][0]["indices"].reverse(),
        "n_points": lambda o: o["segments"][0].update(n_points=o["segments"][0]["n_points"] + 1),
        "positive semi-definite": lambda o: o["segments"][0].update(cov=[[1.0, 2.0], [2.0, 1.0]]),
        "must be finite": lambda o: o["segments"][0].update(rho=math.inf),
        "expected number": lambda o: o["timings_ms"].update(total=True),
        "one of": lambda o: o["gate"].update(kind="fuzzy"),
    }
    for needle, change in cases.items():
        with pytest.raises(InvalidInputError, match=re.escape(needle)):
            validate_result(broken(change))


def test_beams_reversed_comes_from_the_scan_and_with_version_1_1(sim_pairs):
    scan = sim_pairs[0][0]
    result = segment(scan, "split_merge")
    unknown = result_to_json(result, 0)
    assert unknown["schema_version"] == "1.1" and unknown["beams_reversed"] is None
    assert result_to_json(result, 0, scan=scan)["beams_reversed"] is False
    flipped = result_to_json(result, 0, scan=scan.replace(beams_reversed=True))
    assert flipped["beams_reversed"] is True
    validate_result(flipped)
    with pytest.raises(InvalidInputError, match="the scan given has 3 beams"):
        result_to_json(result, 0, scan=scan.replace(ranges=scan.ranges[:3]))
    # a 1.1 object must say it; a 1.0 object (written before the field existed) must not
    missing = dict(flipped)
    del missing["beams_reversed"]
    with pytest.raises(InvalidInputError, match="missing required field 'beams_reversed' .*required from 1.1 on"):
        validate_result(missing)
    old = dict(missing, schema_version="1.0")
    validate_result(old)
    with pytest.raises(InvalidInputError, match="schema 1.0: .*field 'beams_reversed' not allowed here .*absent in 1.0"):
        validate_result(dict(old, beams_reversed=False))


def test_non_finite_values_are_refused_not_written(sim_pairs):
    result = segment(sim_pairs[0][0], "split_merge")
    seg = result.segments[0]
    bad = Segment(Line(float("nan"), seg.line.theta, seg.line.cov), seg.start, seg.end, seg.indices)
    from dataclasses import replace

    with pytest.raises(NonFiniteError, match="segment 0.rho"):
        result_to_json(replace(result, segments=(bad,)), 0)
    with pytest.raises(InvalidInputError, match="scan_index"):
        result_to_json(result)


def test_read_results_names_file_and_line(tmp_path, sim_pairs):
    good = json.dumps(_valid_object(sim_pairs))
    path = tmp_path / "bad.jsonl"
    path.write_text(good + "\n" + good + "\n{not json\n")
    with pytest.raises(ParseError, match=r"bad\.jsonl:3"):
        list(read_results(path))
    obj = _valid_object(sim_pairs)
    obj.pop("segments")
    path.write_text(good + "\n" + json.dumps(obj) + "\n")
    with pytest.raises(ParseError, match=r"bad\.jsonl:2: .*segments"):
        list(read_results(path))


# -- the command line -------------------------------------------------------------------------
def test_cli_methods_equal_registry():
    assert set(METHODS) == set(REGISTRY)


@pytest.mark.parametrize("method", METHODS)
def test_cli_on_simulated_npz_with_every_method(method, npz_path, tmp_path, capsys):
    out = tmp_path / "r.jsonl"
    assert main(["segment", str(npz_path), "--method", method, "--out", str(out), "--seed", "3"]) == 0
    objs = [json.loads(line) for line in out.read_text().splitlines()]
    for obj in objs:
        validate_result(obj)
    assert len(objs) == 4
    assert {o["method"] for o in objs} == {method}
    assert sum(len(o["segments"]) for o in objs) > 0
    assert "4 scans" in capsys.readouterr().err


def test_cli_writes_to_stdout_with_mahalanobis_gate_and_limit(npz_path, capsys):
    assert main(["segment", str(npz_path), "--gate", "mahalanobis", "--alpha", "0.01", "--limit", "2"]) == 0
    captured = capsys.readouterr()
    objs = read_lines(captured.out)
    assert len(objs) == 2
    assert objs[0]["gate"]["kind"] == "mahalanobis"
    assert objs[0]["gate"]["params"]["alpha"] == 0.01
    assert captured.err == ""


def test_cli_same_seed_same_output(npz_path, capsys):
    outputs = []
    for _ in range(2):
        assert main(["segment", str(npz_path), "--method", "ransac", "--seed", "5", "--limit", "2"]) == 0
        objs = read_lines(capsys.readouterr().out)
        outputs.append([{k: v for k, v in o.items() if k != "timings_ms"} for o in objs])
    assert outputs[0] == outputs[1]


def test_cli_threshold_and_params(npz_path, capsys):
    assert main(["segment", str(npz_path), "--threshold", "0.05", "--param", "split_threshold=0.03",
                 "--no-outlier-filter", "--limit", "1"]) == 0
    obj = read_lines(capsys.readouterr().out)[0]
    assert obj["gate"] == {"kind": "euclidean", "description": "euclidean(threshold=0.05, per_metre=0)",
                           "params": {"threshold": 0.05, "per_metre": 0.0}}
    assert "outlier_filter" not in obj["removed"]


def test_cli_plot_writes_pngs(npz_path, tmp_path, capsys):
    plots = tmp_path / "plots"
    assert main(["segment", str(npz_path), "--limit", "2", "--plot", str(plots)]) == 0
    capsys.readouterr()
    pngs = sorted(plots.glob("*.png"))
    assert [p.name for p in pngs] == ["scan_00000.png", "scan_00001.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)


@pytest.mark.parametrize(
    "argv_tail,needle",
    [
        (["--gate", "euclidean", "--alpha", "0.1"], "--alpha"),
        (["--gate", "mahalanobis", "--threshold", "0.1"], "--threshold"),
        (["--param", "no_such=1"], "no_such"),
        (["--limit", "-1"], "--limit"),
    ],
)
def test_cli_bad_options_give_one_clear_line(npz_path, capsys, argv_tail, needle):
    assert main(["segment", str(npz_path), *argv_tail]) == 1
    err = capsys.readouterr().err
    assert err.startswith("probseg: error:") and needle in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_cli_bad_input_file_exits_non_zero_with_clear_line(tmp_path, capsys):
    missing = tmp_path / "missing.log"
    assert main(["segment", str(missing)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("probseg: error:") and "missing.log" in err and "Traceback" not in err

    broken = tmp_path / "broken.log"
    broken.write_text("FLASER 180 1.0 2.0 3.0\n")
    assert main(["segment", str(broken)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("probseg: error:") and "broken.log" in err
    assert len(err.strip().splitlines()) == 1

    unknown = tmp_path / "scan.xyz"
    unknown.write_bytes(b"\x00\x01 not a scan")
    assert main(["segment", str(unknown)]) == 1
    assert "unknown scan file format" in capsys.readouterr().err


def test_cli_usage_errors_return_two(capsys):
    assert main([]) == 2
    assert main(["segment", "x.log", "--method", "nope"]) == 2
    assert "invalid choice" in capsys.readouterr().err


def test_cli_says_when_a_clockwise_scan_was_reversed(tmp_path, capsys):
    rosbags = pytest.importorskip("rosbags")
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    del rosbags
    store = get_typestore(Stores.ROS2_HUMBLE)
    t = store.types
    n = 61
    angles = 0.6 - 0.02 * np.arange(n)  # clockwise
    msg = t["sensor_msgs/msg/LaserScan"](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="l"),
        angle_min=0.6, angle_max=float(angles[-1]), angle_increment=-0.02, time_increment=0.0, scan_time=0.1,
        range_min=0.1, range_max=20.0, ranges=(2.0 / np.cos(angles)).astype(np.float32),
        intensities=np.zeros(0, dtype=np.float32),
    )
    path = tmp_path / "cw"
    with Writer(path, version=8, storage_plugin=StoragePlugin.SQLITE3) as writer:
        conn = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=store)
        writer.write(conn, 1, store.serialize_cdr(msg, "sensor_msgs/msg/LaserScan"))
    assert main(["segment", str(path)]) == 0
    (obj,) = read_lines(capsys.readouterr().out)
    assert obj["segments"] and obj["beams_reversed"] is True


def test_cli_help_is_fast_and_lazy():
    code = (
        "import sys\n"
        "from probseg.cli import main\n"
        "assert main(['--help']) == 0\n"
        "assert main(['segment', '--help']) == 0\n"
        "heavy = [m for m in ('jax', 'matplotlib', 'scipy', 'tqdm') if m in sys.modules]\n"
        "print('HEAVY', heavy)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    assert "segment" in proc.stdout and "--method" in proc.stdout
    assert "HEAVY []" in proc.stdout
    proc = subprocess.run([sys.executable, "-m", "probseg.cli", "--help"], capture_output=True, text=True,
                          timeout=60, cwd=REPO)
    assert proc.returncode == 0 and "usage: probseg" in proc.stdout


@pytest.fixture(scope="module")
def carmen_path(tmp_path_factory, sim_pairs):
    from probseg.io import write_carmen

    path = tmp_path_factory.mktemp("cli") / "sim.log"
    write_carmen(path, [s for s, _ in sim_pairs])
    return path


def test_cli_reader_options_on_a_carmen_log(carmen_path, npz_path, capsys):
    assert main(["segment", str(carmen_path), "--sensor", "sick_lms200", "--sentinel", "81.91"]) == 0
    objs = read_lines(capsys.readouterr().out)
    assert len(objs) == 4 and all(o["segments"] for o in objs)
    # The simulator's no-return beams come back as the sentinel and are not used ...
    assert objs[0]["n_valid"] < objs[0]["n_beams"]
    assert objs[0]["removed"]["range_filter"]["sentinel"] == objs[0]["n_beams"] - objs[0]["n_valid"]
    # ... unless the sentinel test is switched off: then 81.91 m is a reading like any other, here one
    # beyond the range_max that the writer declared in the log.
    assert main(["segment", str(carmen_path), "--sentinel", "none", "--limit", "1"]) == 0
    (plain,) = read_lines(capsys.readouterr().out)
    assert plain["n_valid"] == objs[0]["n_valid"]
    assert plain["removed"]["range_filter"] == {"above_max": objs[0]["n_beams"] - objs[0]["n_valid"]}
    for argv, needle in (
        ([str(carmen_path), "--topic", "/scan"], "--topic is for ROS bags"),
        ([str(npz_path), "--sentinel", "auto"], "--sentinel is for CARMEN logs"),
        ([str(npz_path), "--sensor", "sick_lms200"], "--sensor is for logs and bags"),
        ([str(carmen_path), "--sentinel", "lots"], "--sentinel must be"),
    ):
        assert main(["segment", *argv]) == 1
        err = capsys.readouterr().err
        assert err.startswith("probseg: error:") and needle in err, err


def test_cli_warnings_are_one_line_each(carmen_path, tmp_path, capsys):
    log = tmp_path / "odd.log"
    log.write_text("FOO 1 2 3\n" + carmen_path.read_text())
    assert main(["segment", str(log), "--limit", "1"]) == 0
    captured = capsys.readouterr()
    assert len(read_lines(captured.out)) == 1
    err = captured.err.strip().splitlines()
    assert err and err[0].startswith("probseg: warning:") and "odd.log:1" in err[0] and "FOO" in err[0]
    assert "cli.py" not in captured.err


def test_cli_closed_pipe_stops_quietly(npz_path):
    code = (
        "import subprocess, sys\n"
        f"p = subprocess.Popen([sys.executable, '-m', 'probseg.cli', 'segment', {str(npz_path)!r}],"
        " stdout=subprocess.PIPE, stderr=subprocess.PIPE)\n"
        "p.stdout.read(10)\n"
        "p.stdout.close()\n"
        "err = p.stderr.read().decode()\n"
        "p.wait()\n"
        "print('RC', p.returncode)\n"
        "print('ERR', repr(err))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert "Traceback" not in proc.stdout, proc.stdout
    assert "ERR ''" in proc.stdout, proc.stdout


@pytest.mark.data
def test_cli_on_every_recorded_log_with_every_method(carmen_dir, capsys):
    logs = sorted(carmen_dir.glob("*.log*"))
    assert logs
    for log in logs:
        for method in METHODS:
            assert main(["segment", str(log), "--method", method, "--limit", "3"]) == 0, (log.name, method)
            captured = capsys.readouterr()
            objs = read_lines(captured.out)
            assert [o["scan_index"] for o in objs] == [0, 1, 2], (log.name, method)
            assert all(o["n_valid"] > 0 for o in objs)
            assert sum(len(o["segments"]) for o in objs) > 0, (log.name, method)


# -- plots ------------------------------------------------------------------------------------
def test_line_point_covariance_matches_monte_carlo():
    from probseg.plot import line_point_covariance, normal_variance

    cov = np.array([[4e-4, 3e-4], [3e-4, 9e-4]])
    line = Line.from_params(2.0, 0.4, cov)
    point_cov = np.array([[4e-4, -1e-4], [-1e-4, 2e-4]])
    rng = np.random.default_rng(0)
    m = 200_000
    draws = rng.multivariate_normal([line.rho, line.theta], cov, size=m)
    n = np.column_stack((np.cos(draws[:, 1]), np.sin(draws[:, 1])))
    for s in (-3.0, 0.0, 1.0, 4.0):
        q = line.foot + s * line.direction
        expected = cov[0, 0] + s * s * cov[1, 1] - 2 * s * cov[0, 1]
        assert float(normal_variance(line, s)) == pytest.approx(expected)
        # An exact point projected onto each drawn line moves across the mean line only.
        p = q - ((q @ n.T) - draws[:, 0])[:, None] * n
        c_exact = line_point_covariance(line, q)
        assert line.normal @ c_exact @ line.normal == pytest.approx(expected)
        assert line.direction @ c_exact @ line.direction == pytest.approx(0.0, abs=1e-15)
        assert np.var((p - q) @ line.normal) == pytest.approx(expected, rel=0.05)
        # A noisy point adds its own spread along the line.
        qs = rng.multivariate_normal(q, point_cov, size=m)
        p = qs - (np.einsum("ij,ij->i", qs, n) - draws[:, 0])[:, None] * n
        c_noisy = line_point_covariance(line, q, point_cov)
        assert line.direction @ c_noisy @ line.direction == pytest.approx(
            line.direction @ point_cov @ line.direction)
        np.testing.assert_allclose(np.cov(p.T), c_noisy, rtol=0.1, atol=0.05 * np.abs(c_noisy).max())


def test_plot_segments_draws_everything(sim_pairs, tmp_path):
    from matplotlib.patches import Ellipse, Polygon

    from probseg.plot import plot_segments, save_figure

    scan, truth = sim_pairs[0]
    result = segment(scan, "split_merge")
    ax = plot_segments(scan, result, truth=truth, title="test")
    n = result.n_segments
    ellipses = [p for p in ax.patches if isinstance(p, Ellipse)]
    assert len(ellipses) == 3 * n
    triangles = [p for p in ax.patches if isinstance(p, Polygon) and p.get_label() == "sensor"]
    assert len(triangles) == 1 and np.allclose(triangles[0].get_xy()[:3].mean(axis=0), [0.0, 0.0], atol=0.05)
    assert ax.get_aspect() == 1.0
    assert ax.get_xlabel() == "x [m]" and ax.get_ylabel() == "y [m]"
    labels = [line.get_label() for line in ax.get_lines()]
    assert "scan points" in labels and "segments" in labels and "truth" in labels
    # The 95 % ellipse at a segment's midpoint spans sqrt(5.99 * eigenvalue) each way.
    from probseg.plot import line_point_covariance

    seg = result.segments[0]
    mid = 0.5 * (seg.start + seg.end)
    ends = [int(np.argmin(np.hypot(*(scan.cartesian()[np.searchsorted(np.flatnonzero(scan.valid), seg.indices)]
                                    - e).T))) for e in (seg.start, seg.end)]
    r = scan.ranges[seg.indices[ends]]
    from probseg.gaussian import polar_to_cartesian

    _, point_cov = polar_to_cartesian(r, scan.angles[seg.indices[ends]], scan.sensor.polar_covariances(r))
    w = np.linalg.eigvalsh(line_point_covariance(seg.line, mid, 0.25 * point_cov.sum(axis=0)))
    mid_ellipse = ellipses[1]
    assert np.allclose(mid_ellipse.center, mid)
    assert sorted([mid_ellipse.width, mid_ellipse.height]) == pytest.approx(2 * np.sqrt(5.991464547 * w), rel=1e-6)
    path = tmp_path / "fig.png"
    save_figure(ax, path)
    assert path.read_bytes()[:4] == b"\x89PNG"
    plain = plot_segments(scan, result.segments, ellipses=False)
    assert not [p for p in plain.patches if isinstance(p, Ellipse)]


def test_plot_does_not_touch_pyplot_state(sim_pairs):
    import matplotlib

    from probseg.plot import plot_segments

    backend = matplotlib.get_backend()
    scan = sim_pairs[0][0]
    plot_segments(scan, segment(scan, "hough_revote"))
    assert matplotlib.get_backend() == backend
    assert "matplotlib.pyplot" not in sys.modules or not __import__("matplotlib.pyplot").pyplot.get_fignums()


def test_write_results_to_open_file(sim_pairs):
    buf = io.StringIO()
    results = list(segment_many([s for s, _ in sim_pairs[:2]], "hough_revote", start_index=5))
    assert write_results(buf, results) == 2
    objs = read_lines(buf.getvalue())
    assert [o["scan_index"] for o in objs] == [5, 6]
    assert [o["beams_reversed"] for o in objs] == [None, None]
    assert list(read_results(io.StringIO(buf.getvalue()))) == objs
    # With the scans, every line says how its indices map to the message.
    scans = [s for s, _ in sim_pairs[:2]]
    buf = io.StringIO()
    assert write_results(buf, results, scans=scans) == 2
    assert [o["beams_reversed"] for o in read_lines(buf.getvalue())] == [False, False]
    with pytest.raises(InvalidInputError, match="scans ran out at result 1"):
        write_results(io.StringIO(), results, scans=scans[:1])
    # A ready-made object takes its scan too, so the next result gets its own.
    reversed_second = [scans[0], dataclasses.replace(scans[1], beams_reversed=True)]
    buf = io.StringIO()
    write_results(buf, [result_to_json(results[0], 5, scan=scans[0]), results[1]], scans=reversed_second)
    assert [o["beams_reversed"] for o in read_lines(buf.getvalue())] == [False, True]
    # The schema alone (any draft 2020-12 validator) ties the field to the version.
    obj = read_lines(buf.getvalue())[1]
    assert validate(obj, RESULT_SCHEMA) == []
    assert validate({k: v for k, v in obj.items() if k != "beams_reversed"}, RESULT_SCHEMA)
    assert validate({**obj, "schema_version": "1.0"}, RESULT_SCHEMA)


def test_demo_writes_a_figure_and_results_per_method(tmp_path, capsys):
    from probseg.demo import _runs, data_dir
    from probseg.demo import main as demo_main

    out = tmp_path / "demo-output"
    assert demo_main(["--scans", "3", "--real-scans", "2", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    labels = [label for label, *_ in _runs()]
    assert {"split_merge", "split_merge+mahalanobis", *REGISTRY} <= set(labels)
    for label in labels:
        assert (out / f"{label}.png").read_bytes()[:4] == b"\x89PNG"
        objs = list(read_results(out / f"{label}.jsonl"))
        assert len(objs) == 3
        row = next(line for line in printed.splitlines() if line.startswith(label + " "))
        tp_rate = float(row.split()[4])
        assert 0.0 <= tp_rate <= 1.0
    if data_dir() is not None and (data_dir() / "carmen" / "csail-corrected.log.gz").is_file():
        assert len(list(read_results(out / "csail-corrected" / "split_merge.jsonl"))) == 2
        assert "ray RMSE" in printed


def test_negative_seed_is_a_usage_error(capsys):
    from probseg.cli import main

    try:
        code = main(["segment", "whatever.log", "--seed", "-1"])
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    assert "non-negative integer" in capsys.readouterr().err
