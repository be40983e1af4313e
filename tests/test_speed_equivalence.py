"""The speed work on postprocessing, Hough and RANSAC changed no result.

Every registered method with both gates (each stage's Euclidean default, and
``MahalanobisGate(alpha=0.05, model_sigma=0.01)``) runs through
:func:`probseg.pipeline.segment` on seeded simulated scans of every built-in
world (SICK LMS200, 361 beams), a few 1081-beam Hokuyo corridor scans and,
when the recorded logs are there, scans spread over the csail CARMEN log. The
segments must equal the reference results computed with the code *before*
the speed work: member beam indices exactly, line parameters, covariances and
endpoints to 1e-9 (relative, with an absolute floor far below the values), and
the counts each postprocessing stage reports.

The references are ``tests/data/speed_reference.npz`` and
``tests/data/speed_reference_csail.npz``. They were made at commit 7c6d24f
(before the changes to ``postprocess.py``, ``segmenters/hough.py``,
``segmenters/ransac.py`` and ``fitting.py``) with::

    PROBSEG_COMPILED=0 .venv/bin/python tests/test_speed_equivalence.py

which runs :func:`_results` on the datasets below on the numpy paths and
writes the files; run it again only if a result is meant to change. They
were written again in session 4, when EM's M-step began to take its scatter
from centred points and its E-step to treat a subnormal density as 0 (both
numerical fixes, see ``segmenters/em.py``): 17 of the 98 EM runs changed, and
every run of the other methods came out bit for bit as before. The compiled
kernels (``probseg._compiled``) must reproduce them too.

The stages added later (``assign_corners``, ``trim_ends``,
``split_inconsistent``, ``merge_consistent`` and ``close_corners``, issue #4)
change results on purpose; they are switched off here
(``SegmentCriteria(consistency_gate=None, end_gate=None,
assign_corners=False, drop_duplicates=False)``), and so are RANSAC's
default pair window (``pair_window=None``, the thesis's draw, which was the
default then) and its run rule (``connected=False``, the thesis's consensus
set, the default until session 5), Hough by Revoting's run rule
(``connected=False``, likewise), EM's convergence threshold
(``conv_diff=0.01``, §8.1, the default then) and unscaled phantom-mean test
(``ep_mean_points=None``), EM's run seeds, reading by runs and share of
covered lines (``seed_runs=False``, ``switch_cost=None``,
``covered_share=0.8``, the defaults until session 8), and Split & Merge's
two-line split test with a
Mahalanobis gate (``two_line_test=False``, the chord test alone, as then),
so the references still check that everything else gives what it gave
before.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from probseg.evaluate.datasets import load_frames, simulated_frames
from probseg.gating import MahalanobisGate
from probseg.pipeline import segment
from probseg.postprocess import SegmentCriteria

#: The pipeline as it was when the references were made: without the
#: consistency stages, RANSAC drawing its pairs from all points and taking
#: every inlier (and Hough by Revoting every accepted point), EM converging at 0.01 m with the thesis's phantom-mean test,
#: and Split & Merge splitting on the chord test alone.
REFERENCE_CRITERIA = SegmentCriteria(consistency_gate=None, end_gate=None, assign_corners=False,
                                     drop_duplicates=False)
REFERENCE_PARAMS = {"split_merge": {"two_line_test": False},
                    "ransac": {"pair_window": None, "connected": False},
                    "split_ransac": {"pair_window": None, "connected": False, "omega": 0.8},
                    "hough_revote": {"connected": False},
                    "hough_neighbour": {"vote_threshold": 10, "connectivity": 8, "drop_repeats": False},
                    "em": {"conv_diff": 0.01, "ep_mean_points": None, "seed_runs": False, "switch_cost": None,
                           "covered_share": 0.8}}

DATA = Path(__file__).resolve().parent / "data"
SIM_REFERENCE = DATA / "speed_reference.npz"
CSAIL_REFERENCE = DATA / "speed_reference_csail.npz"

METHODS = ("split_merge", "ransac", "split_ransac", "hough_revote", "hough_neighbour", "em")
GATES = ("euclidean", "mahalanobis")
#: (world spec, scans, seed) of the simulated part.
SIM_DATASETS = (("corridor", 10, 3), ("laboratory", 10, 4), ("office", 10, 5),
                ("random_polygons", 10, 6), ("hokuyo:corridor", 4, 7))
CSAIL_SCANS, CSAIL_STRIDE = 10, 101
#: The postprocessing counts that must agree too.
COUNTS = (("split_gaps", "n_distance_splits"), ("split_gaps", "n_index_gap_splits"),
          ("drop_small", "n_dropped"), ("resolve_overlaps", "merged"), ("resolve_overlaps", "cut"),
          ("resolve_overlaps", "erased"), ("resolve_overlaps", "n_removed_points"),
          ("check_length", "n_too_short"))


def _gate(name: str):
    return None if name == "euclidean" else MahalanobisGate(alpha=0.05, model_sigma=0.01)


def _results(scans) -> dict[str, np.ndarray]:
    """Every configuration on every scan, flattened into a few arrays.

    Runs are ordered scan by scan, then method, then gate (``METHODS`` x
    ``GATES``); each run's rng seed is the scan's position. ``n_segments``
    per run; per segment ``n_indices``, ``params`` (rho, theta, the three
    distinct covariance entries, start x, y, end x, y); ``index_delta`` is the
    concatenated member indices of all segments, differenced (it compresses
    well), and ``counts`` the :data:`COUNTS` and ``n_points_used`` per run.
    """
    n_segments, n_indices, params, indices, counts = [], [], [], [], []
    for k, scan in enumerate(scans):
        for method in METHODS:
            for gate in GATES:
                r = segment(scan, method, gate=_gate(gate), criteria=REFERENCE_CRITERIA, rng=k,
                            **REFERENCE_PARAMS.get(method, {}))
                n_segments.append(len(r.segments))
                for s in r.segments:
                    c = s.line.cov
                    params.append((s.line.rho, s.line.theta, c[0, 0], c[0, 1], c[1, 1], *s.start, *s.end))
                    n_indices.append(s.indices.size)
                    indices.append(np.asarray(s.indices, dtype=np.int64))
                post = r.diagnostics["postprocess"]
                counts.append([int(post[a][b]) for a, b in COUNTS] + [r.n_points_used])
    flat = np.concatenate(indices) if indices else np.empty(0, np.int64)
    return {
        "n_segments": np.array(n_segments, dtype=np.int32),
        "n_indices": np.array(n_indices, dtype=np.int32),
        "params": np.array(params, dtype=np.float64).reshape(-1, 9),
        "index_delta": np.diff(flat, prepend=0).astype(np.int32),
        "counts": np.array(counts, dtype=np.int32),
    }


def _sim_scans():
    return [f.scan for spec, n, seed in SIM_DATASETS for f in simulated_frames(spec, n, seed)]


def _csail_scans(carmen_dir: Path):
    return [f.scan for f in load_frames(carmen_dir / "csail-corrected.log.gz", CSAIL_SCANS, stride=CSAIL_STRIDE)]


#: Low mantissa bits cleared before saving: 32 bits are kept (relative 2.3e-10, well
#: inside the 1e-9 tolerance) and the bytes are stored plane by plane, which
#: together compress the parameters to about two thirds.
_DROPPED_BITS = 20


def _save(path: Path, results: dict[str, np.ndarray]) -> None:
    out = dict(results)
    bits = out.pop("params").view(np.uint64) & ~np.uint64((1 << _DROPPED_BITS) - 1)
    out["params_planes"] = bits.reshape(-1).view(np.uint8).reshape(-1, 8).T.copy()
    np.savez_compressed(path, **out)


def _load(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as f:
        ref = {k: f[k] for k in f.files}
    ref["params"] = ref.pop("params_planes").T.copy().view(np.float64).reshape(-1, 9)
    return ref


def _compare(got: dict[str, np.ndarray], ref_path: Path) -> None:
    ref = _load(ref_path)
    runs = [(m, g) for m in METHODS for g in GATES]
    n_runs = ref["n_segments"].size
    assert got["n_segments"].size == n_runs
    bad = np.flatnonzero(got["n_segments"] != ref["n_segments"])
    assert bad.size == 0, f"segment counts differ in runs {[(r // len(runs), runs[r % len(runs)]) for r in bad[:5]]}"
    assert np.array_equal(got["n_indices"], ref["n_indices"])
    assert np.array_equal(np.cumsum(got["index_delta"]), np.cumsum(ref["index_delta"]))
    # Relative 1e-9 of each value, or of a floor for values that can be near
    # zero: 1e-3 m or rad for rho, theta and the endpoints, 1e-3 of
    # sqrt(var_rho var_theta) for the covariance.
    p = ref["params"]
    floor = np.full(p.shape, 1e-3)
    floor[:, 2:5] = 1e-3 * np.sqrt(np.abs(p[:, 2] * p[:, 4]))[:, None]
    err = np.abs(got["params"] - p) / np.maximum(np.abs(p), floor)
    assert float(err.max(initial=0.0)) < 1e-9, f"worst relative difference {err.max():.3g}"
    assert np.array_equal(got["counts"], ref["counts"])


def test_simulated_scans_give_the_reference_segments():
    _compare(_results(_sim_scans()), SIM_REFERENCE)


def test_csail_scans_give_the_reference_segments(carmen_dir):
    _compare(_results(_csail_scans(carmen_dir)), CSAIL_REFERENCE)


def test_the_reference_is_not_trivial():
    # The comparison above would pass vacuously on empty results.
    ref = _load(SIM_REFERENCE)
    per_run = ref["n_segments"].reshape(-1, len(METHODS) * len(GATES))
    assert (per_run.sum(axis=0) > 0).all()  # every configuration found segments
    counts = ref["counts"].reshape(-1, len(METHODS) * len(GATES), len(COUNTS) + 1)
    merged_or_cut = counts[:, :, 3:5].sum(axis=(0, 2))
    assert merged_or_cut.sum() > 0  # the overlap stage was exercised


def _first_overlap_matrix(firsts: np.ndarray, lasts: np.ndarray):
    """The n x n search that ``postprocess._first_overlap`` replaced, as it was."""
    lo = np.maximum(firsts[:, None], firsts[None, :])
    hi = np.minimum(lasts[:, None], lasts[None, :])
    hit = np.argwhere(np.triu(hi - lo >= 1, k=1))
    return None if hit.size == 0 else (int(hit[0, 0]), int(hit[0, 1]))


def test_first_overlap_is_the_first_hit_of_the_matrix_search(rng):
    from probseg.postprocess import _first_overlap

    n_hits = 0
    for _ in range(400):
        n = int(rng.integers(0, 12))
        firsts = rng.integers(0, 60, n)
        lasts = firsts + rng.integers(0, 12, n)  # spans of 0 (one beam) included
        keys = sorted(zip(firsts.tolist(), lasts.tolist()))
        k = np.array(keys, dtype=np.intp).reshape(-1, 2)
        want = _first_overlap_matrix(k[:, 0], k[:, 1])
        assert _first_overlap(keys) == want
        n_hits += want is not None
    assert 50 < n_hits < 390  # both outcomes were exercised


def test_unchecked_kernels_equal_the_checked_functions(rng):
    from probseg import fitting
    from probseg.gaussian import ScanPoints

    scan = simulated_frames("office", 1, seed=11)[0].scan
    points = ScanPoints.from_scan(scan)
    assert fitting._trusted_points(points.xy, points.cov)
    for _ in range(50):
        lo = int(rng.integers(0, len(points) - 10))
        pos = np.arange(lo, lo + int(rng.integers(2, 10)))
        xy, cov = points.xy.take(pos, axis=0), points.cov.take(pos, axis=0)
        try:
            want = fitting.fit_line_tls(xy, cov)
        except Exception as exc:  # the unchecked kernel must raise the same
            with pytest.raises(type(exc)):
                fitting._tls_trusted(xy, cov)
            continue
        got = fitting._tls_trusted(xy, cov)
        assert (got.rho, got.theta) == (want.rho, want.theta) and np.array_equal(got.cov, want.cov)
    i, j = rng.integers(0, len(points), (2, 200))
    j = np.where(j == i, (j + 1) % len(points), j)
    want = fitting.two_point_lines(points.xy[i], points.xy[j], points.cov[i], points.cov[j])
    got = fitting._two_point_lines(points.xy[i], points.xy[j], points.cov[i].reshape(-1, 4),
                                   points.cov[j].reshape(-1, 4))
    assert all(np.array_equal(a, b) for a, b in zip(got, want))
    # Anything the checked path might refuse or treat differently is not trusted.
    for spoil in ((0, 0, 1, np.nan), (3, 0, 1, points.cov[3, 0, 1] + 1e-15), (5, 1, 1, -1e-6)):
        cov = points.cov.copy()
        k, a, b, value = spoil
        cov[k, a, b] = value
        assert not fitting._trusted_points(points.xy, cov)
    xy = points.xy.copy()
    xy[7, 1] = np.inf
    assert not fitting._trusted_points(xy, points.cov)
    assert not fitting._trusted_points(points.xy.astype(np.float32), points.cov)


if __name__ == "__main__":
    DATA.mkdir(exist_ok=True)
    _save(SIM_REFERENCE, _results(_sim_scans()))
    csail_dir = Path(sys.argv[1]) if len(sys.argv) > 1 else DATA.parents[1].parent / "shared" / "data" / "carmen"
    _save(CSAIL_REFERENCE, _results(_csail_scans(csail_dir)))
    for p in (SIM_REFERENCE, CSAIL_REFERENCE):
        print(p, p.stat().st_size, "bytes")
