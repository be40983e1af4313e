"""The experiments (issue #5): documented columns, finite values, reproducibility."""

from __future__ import annotations

import math

import numpy as np
import pytest

from probseg import ConfigError
from probseg.evaluate import experiments as E
from probseg.evaluate.datasets import WORLD_NAMES, load_frames, simulated_frames
from probseg.evaluate.figures import save_figure
from probseg.evaluate.tables import Table

QUALITY = ("segments_per_scan", "used_points", "ray_rmse", "ray_f", "vertices")
TRUTH = ("tp_rate", "fp_rate", "tp_rate_3sigma", "fp_rate_3sigma", "phantom_rate", "clutter_rate", "fragments_per_wall", "length_recovered", "endpoint_error", "sigma_drho", "sigma_dtheta_deg",
         "mean_nees", "coverage95")
TIMES = ("preprocess_ms", "segment_ms", "postprocess_ms", "total_ms")


def finite(row, columns):
    bad = [c for c in columns if not (isinstance(row[c], (int, float)) and math.isfinite(row[c]))]
    assert not bad, f"non-finite {bad} in {row}"


@pytest.fixture(scope="module")
def uvt() -> Table:
    return E.uncertainty_vs_time(n_scans=3)


def test_uncertainty_vs_time_columns_and_increase(uvt):
    assert len(uvt) == 2 * len(E.METHODS)
    for row in uvt:
        finite(row, TIMES + QUALITY + TRUTH + ("total_increase_pct", "segment_increase_pct"))
        assert row["gate"] in ("euclidean", "mahalanobis")
        assert all(row[t] > 0 for t in TIMES)
    for row in uvt.where(gate="euclidean"):
        assert row["total_increase_pct"] == 0.0
    # The increase is relative to the Euclidean run of the same method.
    for method in E.METHODS:
        e = uvt.where(method=method, gate="euclidean")[0]
        m = uvt.where(method=method, gate="mahalanobis")[0]
        assert m["total_increase_pct"] == pytest.approx(100 * (m["total_ms"] / e["total_ms"] - 1))


def test_comparison_and_consistency_columns():
    table = E.comparison(n_scans=2, methods=("split_merge", "hough_revote"))
    assert [r["method"] for r in table] == ["split_merge", "hough_revote"]
    for row in table:
        finite(row, TIMES + QUALITY + TRUTH)
        assert 0 < row["used_points"] <= 1
    cons = E.consistency(n_scans=2, methods=("split_merge",))
    assert [r["gate"] for r in cons] == ["euclidean", "mahalanobis"]
    for row in cons:
        finite(row, ("mean_nees", "coverage95", "sigma_drho", "tp_rate"))


def test_sweeps_columns_and_spread_over_seeds():
    table = E.sweeps(n_scans=2, methods=("split_merge", "split_ransac"), seeds=2)
    sm = table.where(method="split_merge")
    assert sorted(sm.column("split_threshold")) == [0.02, 0.08, 0.2]
    for row in table:
        finite(row, ("total_ms",) + QUALITY + TRUTH)
    for row in table.where(method="split_ransac"):
        assert row["seeds"] == 2
        finite(row, ("omega", "z", "tp_rate_std", "segments_per_scan_std"))
    # The swept parameter reaches the segmenter: the results differ between thresholds.
    signatures = {(r["segments_per_scan"], r["ray_rmse"], r["mean_nees"]) for r in sm}
    assert len(signatures) > 1
    with pytest.raises(ConfigError, match="no sweep"):
        E.sweeps(methods=("nope",))


def test_robustness_columns_and_easy_case():
    table = E.robustness(inlier_rates=(0.9, 0.3), n_seeds=3)
    assert len(table) == 2 * len(E.ROBUSTNESS_METHODS)
    for row in table:
        finite(row, ("detection_rate", "fragments", "recall", "groups_per_cloud"))
        assert 0 <= row["detection_rate"] <= 1
    # With 90 % of the points on the line every method finds it, accurately.
    for row in table.where(inlier_rate=0.9):
        assert row["detection_rate"] == 1.0, row
        assert row["dtheta_deg_median"] < 1.0 and row["drho_median"] < 0.01


def test_robustness_cloud_has_the_requested_inliers():
    cloud = E._robustness_cloud(0.25, 200, np.random.default_rng(3))
    assert len(cloud.points) == 200 and cloud.inliers.size == 50
    residual = cloud.points.xy[cloud.points.positions_of(cloud.inliers)] @ np.array(
        [np.cos(cloud.theta), np.sin(cloud.theta)]) - cloud.rho
    assert np.max(np.abs(residual)) < 0.03  # SICK noise, 5 mm sigma
    assert np.all(np.abs(cloud.points.xy - [3.0, 0.0]) <= 0.5 + 0.03)


def test_experiments_are_reproducible():
    a = E.comparison(n_scans=2, methods=("ransac", "em"), seed=4)
    b = E.comparison(n_scans=2, methods=("ransac", "em"), seed=4)
    for ra, rb in zip(a, b):
        for key in ("segments_per_scan", "tp_rate", "ray_rmse", "mean_nees"):
            assert ra[key] == rb[key]


def test_split_merge_mahalanobis_coverage_on_the_simulated_worlds():
    """Issue #5: 95 % coverage of Split & Merge with the Mahalanobis gate in [0.85, 0.99]."""
    table = E.consistency("corridor,laboratory,office", methods=("split_merge",), n_scans=8)
    maha = table.where(gate="mahalanobis")
    pairs = sum(r["matched_pairs"] for r in maha)
    covered = sum(r["coverage95"] * r["matched_pairs"] for r in maha)
    assert pairs >= 100
    assert 0.85 <= covered / pairs <= 0.99, maha.to_markdown()


def test_tables_write_csv_markdown_and_figures(tmp_path, uvt):
    paths = uvt.write(tmp_path)
    text = paths["csv"].read_text().splitlines()
    assert text[0].split(",") == list(uvt.columns) and len(text) == len(uvt) + 1
    assert paths["markdown"].read_text().count("\n|") >= len(uvt)
    png = save_figure(uvt, tmp_path)
    assert png.stat().st_size > 10_000
    for name in ("robustness",):
        assert save_figure(E.robustness(inlier_rates=(0.5,), n_seeds=1), tmp_path).exists()
    with pytest.raises(ConfigError):
        save_figure(Table.from_rows("nope", []), tmp_path)


def test_datasets_specs():
    for name in WORLD_NAMES:
        frames = simulated_frames(name, 2, seed=1)
        assert len(frames) == 2 and all(f.truth is not None for f in frames)
    hokuyo = load_frames("hokuyo:corridor", 1)
    assert hokuyo[0].scan.n_beams == 1081
    noisy = load_frames("rangenoise:laboratory", 1)[0].scan.sensor
    assert noisy.sigma_range_per_metre > 0
    scans = [f.scan for f in simulated_frames("laboratory", 3)]
    assert [f.truth for f in load_frames(iter(scans), 5)] == [None] * 3
    with pytest.raises(ConfigError, match="neither a built-in world"):
        load_frames("no-such-world", 1)
    with pytest.raises(ConfigError, match="unknown study"):
        E.run_experiment("nope")


def test_real_log_dataset(carmen_dir):
    frames = load_frames(carmen_dir / "csail-corrected.log.gz", 4)
    assert len(frames) == 4 and frames[0].truth is None
    table = E.comparison(carmen_dir / "csail-corrected.log.gz", methods=("split_merge",), n_scans=4)
    finite(table[0], TIMES + QUALITY)
    assert "tp_rate" not in table.columns


def test_an_empty_dataset_is_a_config_error(tmp_path):
    empty = tmp_path / "empty.log"
    empty.write_text("# no scans here\nODOM 0 0 0 0 0 0 1.0 host 1.0\n")
    with pytest.raises(ConfigError, match="holds no scans"):
        load_frames(empty, 5)
    with pytest.raises(ConfigError, match="holds no scans"):
        load_frames(iter([]), 5)
