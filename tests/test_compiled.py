"""The compiled kernels (probseg._compiled) change no result.

Each kernel module has its own comparison with the numpy path it mirrors
(tests/test_split_merge.py, tests/test_hough.py, and trim_ends here). This
file also runs whole pipelines with the kernels on and off: every method,
both gates, every built-in world and the 1081-beam corridor, including the
postprocessing stages beyond the thesis, which the speed references switch
off.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from probseg import _compiled
from probseg.evaluate.datasets import simulated_frames
from probseg.gaussian import ScanPoints
from probseg.pipeline import segment
from probseg.postprocess import SegmentCriteria, trim_ends
from probseg.scan import SICK_LMS200

METHODS = ("split_merge", "ransac", "split_ransac", "hough_revote", "hough_neighbour", "em")


def _numpy_only(monkeypatch):
    monkeypatch.setattr(_compiled, "_forced_off", True)


def test_kernels_load():
    for name in ("split_merge", "hough", "ransac", "em", "postprocess", "preprocess"):
        assert _compiled.kernels(name) is not None, f"{name}: numba is a dependency; the kernels must load"


def test_kernels_are_found_in_numba_cache_by_the_next_process(tmp_path):
    """Module-level kernels: a second process loads every one from the cache instead of compiling it."""
    import os
    import subprocess
    import sys

    script = (
        "import numpy as np\n"
        "from probseg.evaluate.datasets import simulated_frames\n"
        "from probseg.pipeline import segment\n"
        "f = simulated_frames('office', 1, seed=1)[0]\n"
        "for m in ('split_merge', 'ransac', 'hough_revote', 'hough_neighbour', 'em'):\n"
        "    for g in (None, 'mahalanobis'):\n"
        "        segment(f.scan, m, gate=g)\n"
    )
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path), "NUMBA_DEBUG_CACHE": "1"}
    env.pop(_compiled.ENV_SWITCH, None)
    first = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True)
    assert "data saved" in first.stdout
    again = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True)
    assert "data loaded" in again.stdout
    assert "data saved" not in again.stdout, "a kernel was compiled again: " + " ".join(
        line for line in again.stdout.splitlines() if "saved" in line)


def test_switch_off_by_environment(monkeypatch):
    monkeypatch.setenv(_compiled.ENV_SWITCH, "0")
    _compiled._load.cache_clear()
    try:
        assert _compiled.kernels("postprocess") is None
    finally:
        monkeypatch.delenv(_compiled.ENV_SWITCH)
        _compiled._load.cache_clear()
    assert _compiled.kernels("postprocess") is not None
    with _compiled.numpy_paths():
        assert _compiled.kernels("postprocess") is None
    assert _compiled.kernels("postprocess") is not None


def _foreign_end_groups(rng, n_groups):
    """Noisy wall pieces with 0-3 points of another wall at either end, as one scan."""
    xs, ys, groups, start = [], [], [], 0
    for g in range(n_groups):
        m = int(rng.integers(4, 30))
        t = np.linspace(0.0, 1.0 + 2.0 * rng.random(), m)
        a = rng.uniform(-np.pi, np.pi)
        base = rng.uniform(-6, 6, 2)
        p = base + np.outer(t, (np.cos(a), np.sin(a))) + rng.normal(0.0, 0.01, (m, 2)) * rng.random()
        for end in (0, 1):
            k = int(rng.integers(0, 4))
            if k:
                turn = a + rng.uniform(0.3, 1.5)
                anchor = p[-1] if end else p[0]
                step = (1 if end else -1) * np.outer(np.arange(1, k + 1) * 0.05, (np.cos(turn), np.sin(turn)))
                extra = anchor + step
                p = np.vstack((p, extra)) if end else np.vstack((extra[::-1], p))
        xs.append(p[:, 0])
        ys.append(p[:, 1])
        groups.append(np.arange(start, start + len(p)))
        start += len(p)
    x, y = np.concatenate(xs), np.concatenate(ys)
    r, phi = np.hypot(x, y), np.arctan2(y, x)
    points = ScanPoints.from_polar(r, phi, SICK_LMS200.polar_covariances(r))
    return points, groups


def _foreign_end_scene(seed):
    """:func:`_foreign_end_groups` of 40 groups as sorted beam indices, the empty ones left out."""
    points, groups = _foreign_end_groups(np.random.default_rng(seed), 40)
    # ScanPoints sorts by bearing; the groups name beam indices of that order.
    groups = [np.sort(points.indices[np.isin(points.indices, g)]) for g in groups]
    return points, [g for g in groups if g.size]


@pytest.mark.parametrize("seed", range(6))
def test_compiled_trim_ends_equals_the_numpy_loop(seed, monkeypatch):
    points, groups = _foreign_end_scene(seed)
    for criteria, keep in ((SegmentCriteria(), None), (SegmentCriteria(max_end_trim=2), 4),
                           (SegmentCriteria(min_points=8, max_end_trim=10), None)):
        fast = trim_ends(points, groups, criteria, keep=keep)
        with monkeypatch.context() as m:
            _numpy_only(m)
            slow = trim_ends(points, groups, criteria, keep=keep)
        _assert_same_stage(fast, slow, keys=("n_trimmed",), array_keys=("trimmed_indices",))
    assert slow.diagnostics["n_trimmed"] > 0  # the scenes do exercise the trim


def _assert_same_results(a, b, label):
    assert len(a.segments) == len(b.segments), label
    for sa, sb in zip(a.segments, b.segments):
        np.testing.assert_array_equal(sa.indices, sb.indices, err_msg=label)
        np.testing.assert_allclose([sa.line.rho, sa.line.theta], [sb.line.rho, sb.line.theta], rtol=1e-11,
                                   atol=1e-12, err_msg=label)
        np.testing.assert_allclose(sa.line.cov, sb.line.cov, rtol=1e-8, atol=1e-20, err_msg=label)
        np.testing.assert_allclose(np.r_[sa.start, sa.end], np.r_[sb.start, sb.end], rtol=1e-10, atol=1e-11,
                                   err_msg=label)
    pa, pb = a.diagnostics["postprocess"], b.diagnostics["postprocess"]
    for stage, key in (("trim_ends", "n_trimmed"), ("split_inconsistent", "n_splits"),
                       ("merge_consistent", "n_merged"), ("assign_corners", "n_corners")):
        assert pa[stage][key] == pb[stage][key], f"{label}: {stage}.{key}"


@pytest.mark.parametrize("gate", [None, "mahalanobis"])
def test_pipelines_equal_with_and_without_the_kernels(gate, monkeypatch):
    scans = [f.scan for w in ("corridor", "laboratory", "office", "random_polygons", "hokuyo:corridor")
             for f in simulated_frames(w, 3, seed=21)]
    fast = {(m, k): segment(s, m, gate=gate, rng=np.random.default_rng(k))
            for m in METHODS for k, s in enumerate(scans)}
    _numpy_only(monkeypatch)
    for (m, k), result in fast.items():
        _assert_same_results(result, segment(scans[k], m, gate=gate, rng=np.random.default_rng(k)),
                             f"{m} {gate} scan {k}")


@pytest.mark.parametrize("seed", range(3))
def test_compiled_residual_sums_equal_numpy(seed, monkeypatch):
    from probseg.gating import MahalanobisGate
    from probseg.postprocess import _flatten, _residual_sums

    rng = np.random.default_rng(seed)
    points, groups = _foreign_end_groups(rng, 30)
    groups = [np.sort(points.indices[np.isin(points.indices, g)]) for g in groups]
    # An empty group, a single point and two coincident points among them.
    groups += [np.empty(0, np.intp), groups[0][:1], np.repeat(groups[1][:1], 2)]
    flat, bounds = _flatten(points, groups)
    for gate in (MahalanobisGate(alpha=0.001, model_sigma=0.01), MahalanobisGate(model_sigma=0.0)):
        fast = _residual_sums(points, flat, bounds, gate)
        with monkeypatch.context() as m:
            _numpy_only(m)
            slow = _residual_sums(points, flat, bounds, gate)
        np.testing.assert_allclose(fast, slow, rtol=1e-12, atol=0.0)
        assert fast[-3] == 0.0 and fast[-2] == np.inf and fast[-1] == np.inf


@pytest.mark.parametrize("seed", range(3))
def test_compiled_tls_fits_equal_numpy(seed, monkeypatch):
    from probseg.errors import FitError
    from probseg.postprocess import _fit_many, _flatten

    rng = np.random.default_rng(seed)
    points, groups = _foreign_end_groups(rng, 30)
    groups = [np.sort(points.indices[np.isin(points.indices, g)]) for g in groups]
    groups = [g for g in groups if g.size >= 2]
    flat, bounds = _flatten(points, groups)
    fast = _fit_many(points, flat, bounds, "tls")
    with monkeypatch.context() as m:
        _numpy_only(m)
        slow = _fit_many(points, flat, bounds, "tls")
    for a, b in zip(fast, slow):
        np.testing.assert_allclose([a.rho, a.theta], [b.rho, b.theta], rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(a.cov, b.cov, rtol=1e-9, atol=1e-22)
    # A group whose points coincide is fitted alone and raises the single fit's error, both ways.
    twice = np.repeat(groups[0][:1], 3)
    flat2, bounds2 = _flatten(points, [groups[1], twice])
    with pytest.raises(FitError):
        _fit_many(points, flat2, bounds2, "tls")
    with monkeypatch.context() as m:
        _numpy_only(m)
        with pytest.raises(FitError):
            _fit_many(points, flat2, bounds2, "tls")


@pytest.mark.parametrize("seed", range(3))
def test_compiled_gap_breaks_equal_numpy(seed, monkeypatch):
    from probseg.gating import EuclideanGate, MahalanobisGate
    from probseg.postprocess import _gap_breaks

    rng = np.random.default_rng(seed)
    # A scan with doors, jumps and missing beams: ranges that step and drop out.
    phi = np.deg2rad(np.arange(-90.0, 90.5, 0.5))
    r = 3.0 + 0.5 * np.sign(np.sin(phi * 7.0)) + rng.normal(0.0, 0.01, phi.size)
    keep = rng.random(phi.size) > 0.05
    points = ScanPoints.from_polar(r[keep], phi[keep], SICK_LMS200.polar_covariances(r[keep]))
    pos = np.sort(rng.choice(len(points), size=len(points) // 2, replace=False))
    for gate in (EuclideanGate(per_metre=0.05), EuclideanGate(0.04), EuclideanGate(0.02, per_metre=0.03),
                 MahalanobisGate(), MahalanobisGate(alpha=0.01, model_sigma=0.01)):
        for criteria in (SegmentCriteria(), SegmentCriteria(max_invalid=0, gap_max_incidence_deg=60.0)):
            fast = _gap_breaks(points, pos, criteria, gate)
            with monkeypatch.context() as m:
                _numpy_only(m)
                slow = _gap_breaks(points, pos, criteria, gate)
            np.testing.assert_array_equal(fast[0], slow[0])
            np.testing.assert_array_equal(fast[1], slow[1])
    assert slow[0].any() and slow[1].any()  # the scene has both kinds of break


def test_compiled_union_test_equals_the_numpy_refit_and_merge_test():
    from probseg.gating import EuclideanGate, MahalanobisGate
    from probseg.postprocess import _fit, _merge_ok, _union_test_compiled

    rng = np.random.default_rng(12)
    points, groups = _foreign_end_groups(rng, 30)
    groups = [np.sort(points.indices[np.isin(points.indices, g)]) for g in groups]
    verdicts = []
    for gate in (EuclideanGate(0.05), EuclideanGate(0.02, per_metre=0.01), MahalanobisGate(),
                 MahalanobisGate(alpha=0.01, model_sigma=0.01, familywise=False)):
        for g in groups:
            if g.size < 3:
                continue
            pos = points.positions_of(g)
            fast = _union_test_compiled(points, g, pos, gate, "tls", [])
            assert fast is not None
            line = _fit(points.xy[pos], points.cov[pos], "tls")
            np.testing.assert_allclose([fast[0].line.rho, fast[0].line.theta], [line.rho, line.theta],
                                       rtol=1e-12, atol=1e-13)
            np.testing.assert_allclose(fast[0].line.cov, line.cov, rtol=1e-9, atol=1e-22)
            assert fast[1] == _merge_ok(points, g, line, gate, pos)
            verdicts.append(fast[1])
    assert any(verdicts) and not all(verdicts)
    # A fit that would raise (coincident points) and an own gate take the numpy path.
    twice = np.repeat(groups[0][:1], 3)
    assert _union_test_compiled(points, twice, points.positions_of(twice), EuclideanGate(0.05), "tls", []) is None
    assert _union_test_compiled(points, groups[0], points.positions_of(groups[0]), EuclideanGate(0.05), "eif",
                                []) is None


@pytest.mark.parametrize("connectivity", [4, 8])
@pytest.mark.parametrize("wrap", [False, True])
def test_compiled_accumulator_clusters_equal_scipy_labels(connectivity, wrap, monkeypatch):
    """Same components and the same numbers as ``scipy.ndimage.label`` with the seam merge."""
    from probseg.segmenters.hough import _accumulator_clusters

    rng = np.random.default_rng(connectivity + 10 * wrap)
    shapes = [(int(rng.integers(1, 14)), int(rng.integers(1, 14))) for _ in range(300)] + [(480, 180)]
    cases = []
    for shape in shapes:
        acc = rng.integers(0, 20, shape)
        if shape == (480, 180):  # sparse, as a real accumulator: a few hundred cells above 10
            acc = np.where(rng.random(shape) < 0.01, acc + 10, 0)
        cases.append((acc, int(rng.integers(1, 21))))
    fast = [_accumulator_clusters(acc, t, connectivity, wrap) for acc, t in cases]
    _numpy_only(monkeypatch)
    with_components = 0
    for (acc, t), (labels, count) in zip(cases, fast):
        want, want_count = _accumulator_clusters(acc, t, connectivity, wrap)
        assert count == want_count
        np.testing.assert_array_equal(labels, want)
        with_components += count > 0
    assert with_components > 100
    # The seam: a wall along theta = pi/2 continues at -pi/2 with rho mirrored.
    acc = np.zeros((6, 5), dtype=np.int64)
    acc[1, 4] = acc[4, 0] = 12
    labels, count = _accumulator_clusters(acc, 10, connectivity, True)
    assert count == 1 and labels[1, 4] == labels[4, 0] == 1


def _with_and_without_kernels(monkeypatch, stage, *args):
    """``stage(*args)`` with the kernels, then on the numpy paths."""
    fast = stage(*args)
    with monkeypatch.context() as m:
        _numpy_only(m)
        return fast, stage(*args)


def _assert_same_stage(fast, slow, keys=(), array_keys=()):
    """Two StageResults alike: the same index arrays, the same diagnostics under ``keys`` and ``array_keys``."""
    assert len(fast.items) == len(slow.items)
    for a, b in zip(fast.items, slow.items):
        np.testing.assert_array_equal(a, b)
    for key in keys:
        assert fast.diagnostics[key] == slow.diagnostics[key], key
    for key in array_keys:
        np.testing.assert_array_equal(fast.diagnostics[key], slow.diagnostics[key], err_msg=key)


def _cut_walls(seed):
    """The wall runs of simulated scans cut into pieces: some share their end beam, some leave beams out."""
    from probseg.preprocess import preprocess

    rng = np.random.default_rng(seed)
    for world in ("office", "random_polygons"):
        for frame in simulated_frames(world, 2, seed=seed):
            points = preprocess(frame.scan, filter_outliers=False).points
            hit = np.asarray(frame.truth.hit_id).take(points.indices)
            groups = []
            # Runs of one wall, two walls (a corner for the junction test to refuse) now and then.
            edges = np.flatnonzero(np.diff(hit)) + 1
            runs = np.split(np.arange(len(points)), edges)
            k = 0
            while k < len(runs):
                run = np.concatenate(runs[k:k + 2]) if rng.random() < 0.2 else runs[k]
                k += 2 if run.size > runs[k].size else 1
                if run.size < 8:
                    continue
                cuts = np.sort(rng.choice(np.arange(4, run.size - 3), size=min(int(rng.integers(1, 4)), run.size - 7),
                                          replace=False))
                bounds = [0, *cuts.tolist(), run.size]
                for lo, hi in zip(bounds[:-1], bounds[1:]):
                    lo2 = lo - 1 if lo and rng.random() < 0.3 else lo  # share the previous piece's last beam
                    hi2 = hi - int(rng.integers(1, 3)) if rng.random() < 0.2 else hi  # leave out beams
                    if hi2 - lo2 >= 3:
                        groups.append(points.indices[run[lo2:hi2]])
            yield points, groups


@pytest.mark.parametrize("seed", range(5))
def test_compiled_merge_rounds_equal_the_numpy_rounds(seed, monkeypatch):
    from probseg.gating import EuclideanGate, MahalanobisGate
    from probseg.postprocess import merge_consistent

    settings = ((SegmentCriteria(), None), (SegmentCriteria(merge_alpha=0.2, max_invalid=0), None),
                (SegmentCriteria(), MahalanobisGate()), (SegmentCriteria(), EuclideanGate(0.5)),
                (SegmentCriteria(consistency_gate=MahalanobisGate(alpha=0.05, model_sigma=0.0)), None))
    merged = refused = 0
    for (points, groups), (criteria, gate) in itertools.product(list(_cut_walls(seed)), settings):
        fast, slow = _with_and_without_kernels(monkeypatch, merge_consistent, points, groups, criteria, gate)
        _assert_same_stage(fast, slow, keys=("n_merged", "merged_ranges"))
        merged += slow.diagnostics["n_merged"]
        # Neighbours left apart that touch (share a beam or follow on): pairs the tests refused.
        refused += sum(int(b[0]) - int(a[-1]) <= 1 for a, b in zip(slow.items[:-1], slow.items[1:]))
    assert merged > 0 and refused > 0  # the scenes exercise both outcomes


@pytest.mark.parametrize("seed", range(5))
def test_compiled_split_rounds_equal_the_numpy_rounds(seed, monkeypatch):
    from probseg.gating import MahalanobisGate
    from probseg.postprocess import split_inconsistent

    settings = (SegmentCriteria(), SegmentCriteria(min_points=3),
                SegmentCriteria(consistency_gate=MahalanobisGate(alpha=0.05, model_sigma=0.0)))
    splits = kept_whole = 0
    for (points, groups), criteria in itertools.product(list(_cut_walls(seed)), settings):
        # Whole runs too, across corners, and a group of one point repeated (no line: it fails and is dropped).
        whole = [np.concatenate((a, b[b > a[-1]])) for a, b in zip(groups[:-1:3], groups[1::3])]
        tested = groups + whole + [np.repeat(groups[0][:1], 5)]
        fast, slow = _with_and_without_kernels(monkeypatch, split_inconsistent, points, tested, criteria)
        _assert_same_stage(fast, slow, keys=("n_inconsistent", "n_splits", "split_after", "piece_ranges"),
                           array_keys=("dropped_indices",))
        splits += slow.diagnostics["n_splits"]
        kept_whole += len(slow.items) - slow.diagnostics["n_splits"] > 0
    assert splits > 0 and kept_whole > 0  # the scenes exercise both outcomes


@pytest.mark.parametrize("seed", range(4))
def test_compiled_trim_lines_equal_the_numpy_path(seed, monkeypatch):
    """The end trim with the consistency check after it: a group still bent keeps its ends, both ways."""
    from probseg.gating import MahalanobisGate
    from probseg.postprocess import _trim_lines

    points, groups = _foreign_end_scene(seed)
    # Two neighbouring groups as one: a bent group whose ends the test may take but the check gives back.
    groups += [np.union1d(a, b) for a, b in zip(groups[:-1:2], groups[1::2])]
    reverted = 0
    for criteria in (SegmentCriteria(), SegmentCriteria(consistency_gate=None),
                     SegmentCriteria(end_gate=MahalanobisGate(alpha=0.05), max_end_trim=6)):
        fast = _trim_lines(points, groups, criteria)
        with monkeypatch.context() as m:
            _numpy_only(m)
            slow = _trim_lines(points, groups, criteria)
            plain = trim_ends(points, groups, criteria, keep=4)
        _assert_same_stage(fast, slow, keys=("n_trimmed",), array_keys=("trimmed_indices",))
        reverted += plain.diagnostics["n_trimmed"] - slow.diagnostics["n_trimmed"]
    assert reverted > 0  # the check gave some trims back


def test_compiled_corner_offsets_equal_numpy(monkeypatch):
    from probseg.postprocess import _corner_offsets

    rng = np.random.default_rng(4)
    points, groups = _foreign_end_groups(rng, 30)
    sides = [np.sort(points.indices[np.isin(points.indices, g)]) for g in groups]
    sides = [g[1:] for g in sides if g.size >= 5]
    corner = np.array([g[0] - 1 if g[0] > 0 else g[-1] for g in sides])
    corner = np.where(np.isin(corner, points.indices), corner, [g[0] for g in sides])
    sides.append(np.repeat(sides[0][:1], 3))  # coincident points: no line, NaN both ways
    corner = np.append(corner, sides[1][0])
    fast = _corner_offsets(points, sides, corner)
    with monkeypatch.context() as m:
        _numpy_only(m)
        slow = _corner_offsets(points, sides, corner)
    # A corner on its side's line has d of round-off: agreement to 1e-10 standard deviations.
    np.testing.assert_allclose(fast, slow, rtol=1e-12, atol=1e-10)
    assert np.isnan(fast[-1]) and np.all(np.isfinite(fast[:-1])) and np.any(fast[:-1] > 3.0)


@pytest.mark.parametrize("seed", range(5))
def test_compiled_refine_rounds_equal_the_numpy_rounds(seed, monkeypatch):
    from probseg.gating import EuclideanGate, MahalanobisGate
    from probseg.postprocess import refine_ends

    settings = ((SegmentCriteria(refine_ends=True), None), (SegmentCriteria(refine_ends=True, max_end_trim=2), None),
                (SegmentCriteria(refine_ends=True, min_points=3), MahalanobisGate()),
                (SegmentCriteria(refine_ends=True, max_invalid=0), EuclideanGate(0.03)))
    moved = kept = 0
    for (points, groups), (criteria, gate) in itertools.product(list(_cut_walls(seed)), settings):
        fast, slow = _with_and_without_kernels(monkeypatch, refine_ends, points, groups, criteria, gate)
        _assert_same_stage(fast, slow, keys=("n_refined",), array_keys=("refined_indices",))
        moved += slow.diagnostics["n_refined"]
        kept += len(groups) - slow.diagnostics["n_refined"]
    assert moved > 0 and kept > 0  # the scenes exercise both outcomes


@pytest.mark.parametrize("seed", range(3))
def test_compiled_segment_ends_equal_numpy(seed, monkeypatch):
    from probseg.postprocess import _endpoints, _fit_located, _flatten

    for points, groups in _cut_walls(seed):
        flat, bounds = _flatten(points, groups)
        fitted = _fit_located(points, flat, bounds, "tls")
        for extreme in (True, False):
            fast, slow = _with_and_without_kernels(monkeypatch, _endpoints, points, fitted, flat, bounds, extreme)
            assert len(fast) == len(slow) == len(fitted)
            for a, b in zip(fast, slow):
                np.testing.assert_array_equal(a.indices, b.indices)
                np.testing.assert_allclose(np.r_[a.start, a.end], np.r_[b.start, b.end], rtol=1e-15, atol=1e-15)


# -- resolve_overlaps: the overlap_rounds kernel ------------------------------------------------------------------

def _assert_same_fitted(fast, slow, label=""):
    """Two sequences of FittedGroups alike: the same members, lines and covariances to round-off.

    The refits differ in their last bits only: the kernel's TLS sums run in
    member order, numpy's through matrix products.
    """
    assert len(fast) == len(slow), label
    for a, b in zip(fast, slow):
        np.testing.assert_array_equal(a.indices, b.indices, err_msg=label)
        assert a.indices.dtype == b.indices.dtype, label
        np.testing.assert_allclose([a.line.rho, a.line.theta], [b.line.rho, b.line.theta], rtol=1e-12, atol=1e-13,
                                   err_msg=label)
        np.testing.assert_allclose(a.line.cov, b.line.cov, rtol=1e-9, atol=1e-22, err_msg=label)


def _assert_same_overlaps(fast, slow, label=""):
    """Two resolve_overlaps diagnostics alike: counts, removed beams, and every event's keys, values and types."""
    assert list(fast) == list(slow), label
    for key in ("merged", "cut", "erased", "n_removed_points"):
        assert fast[key] == slow[key], f"{label}: {key}"
    np.testing.assert_array_equal(fast["removed_indices"], slow["removed_indices"], err_msg=label)
    assert fast["removed_indices"].dtype == slow["removed_indices"].dtype, label
    assert len(fast["events"]) == len(slow["events"]), label
    for a, b in zip(fast["events"], slow["events"]):
        assert list(a) == list(b), f"{label}: {a} / {b}"
        for key, value in a.items():
            if key == "removed":
                np.testing.assert_array_equal(value, b[key], err_msg=label)
                assert value.dtype == b[key].dtype, label
                continue
            # repr tells a Python int from a numpy one, also inside the tuples.
            assert value == b[key] and repr(value) == repr(b[key]), f"{label}: {key} {value!r} / {b[key]!r}"


def _overlap_scene(seed):
    """One scan of flat surfaces and groups on it that overlap in every way resolve_overlaps resolves.

    Returns the points, the groups (beam indices) and the action each
    overlap should take with the default criteria, in the order resolved.
    """
    rng = np.random.default_rng(seed)
    phi = np.deg2rad(np.arange(0.0, 180.0, 0.5))
    # (first beam, last beam, rho, theta in degrees) of the surface the beams hit.
    surfaces = [(0, 39, 3.0, 10.0), (40, 59, 4.0, 40.0), (60, 75, 2.5, 40.0), (76, 99, 4.0, 40.0),
                (100, 139, 5.0, 60.0), (140, 179, 4.0, 150.0), (180, 199, 6.0, 90.0), (200, 219, 3.0, 120.0),
                (220, 239, 5.0, 150.0), (240, 259, 3.5, 150.0), (260, 359, 5.0, 150.0)]
    r = np.empty(phi.size)
    for lo, hi, rho, theta in surfaces:
        r[lo:hi + 1] = rho / np.cos(phi[lo:hi + 1] - np.deg2rad(theta))
    r += rng.normal(0.0, 0.005, r.size)
    points = ScanPoints.from_polar(r, phi, SICK_LMS200.polar_covariances(r))
    b = np.arange
    groups = [b(0, 26), b(15, 40),  # one wall twice: merged
              b(56, 100), np.setdiff1d(b(60, 76), [70]),  # a pillar before a wall: the wall cut, 4 beams dropped
              np.r_[b(100, 139), 141], np.setdiff1d(b(136, 180), [138, 141]),  # a corner both hold: divided
              b(194, 200), b(196, 202),  # two short sides of a step: no cut leaves both 5 points, one erased
              b(220, 260), b(220, 301)]  # a pillar and the wall behind it, from one beam: the wall cut
    actions = ["merged", "cut", "cut", "erased", "cut"]
    return points, groups, actions


_OVERLAP_GATES = (None, "euclidean", "mahalanobis", "mahalanobis_per_point")


def _overlap_gate(name):
    from probseg.gating import EuclideanGate, MahalanobisGate

    return {None: None, "euclidean": EuclideanGate(0.03, per_metre=0.01), "mahalanobis": MahalanobisGate(),
            "mahalanobis_per_point": MahalanobisGate(alpha=0.01, model_sigma=0.01, familywise=False)}[name]


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("gate_name", _OVERLAP_GATES)
def test_compiled_resolve_overlaps_equals_the_numpy_loop(gate_name, seed, monkeypatch):
    from probseg.postprocess import _resolve_overlaps_compiled, fit_groups, resolve_overlaps

    points, groups, actions = _overlap_scene(seed)
    gate = _overlap_gate(gate_name)
    fitted = fit_groups(points, groups)
    for criteria in (SegmentCriteria(), SegmentCriteria(min_points=3, max_invalid=0)):
        fast, slow = _with_and_without_kernels(monkeypatch, resolve_overlaps, points, fitted, criteria, gate)
        _assert_same_fitted(fast.items, slow.items, f"{gate_name} {criteria.min_points}")
        _assert_same_overlaps(fast.diagnostics, slow.diagnostics, f"{gate_name} {criteria.min_points}")
        # The kernel did resolve them (no fallback to the numpy loop).
        merge_gate = criteria.merge_gate if gate is None else gate
        gap_gate = criteria.gap_gate if gate is None else gate
        assert _resolve_overlaps_compiled(points, fitted, criteria, merge_gate, gap_gate, "tls") is not None
        # An untouched group is handed back as it came.
        assert any(a is b for a in fast.items for b in fitted)
        if gate_name is None and criteria == SegmentCriteria():
            events = slow.diagnostics["events"]
            assert [e["action"] for e in events] == actions
            assert [sorted(set(e) - {"ranges", "action", "removed"}) for e in events] == [
                [], ["cut_range"], ["split_after"], ["erased_range"], ["cut_range"]]
            # The pillar's wall loses the beam the pillar lacks and its 4-beam piece; the division the
            # beam of one side only past the cut; the erase the beams only the erased side held.
            assert [e["removed"].tolist() for e in events[1:4]] == [[70, 56, 57, 58, 59], [141], [200, 201]]
            assert slow.diagnostics["n_removed_points"] == 8


@pytest.mark.parametrize("gate_name", _OVERLAP_GATES[:3])
def test_compiled_resolve_overlaps_raises_when_the_rounds_do_not_settle(gate_name, monkeypatch):
    from probseg.errors import FitError
    from probseg.postprocess import fit_groups, resolve_overlaps

    points, groups, actions = _overlap_scene(0)
    fitted = fit_groups(points, groups)
    gate = _overlap_gate(gate_name)
    for numpy_only in (False, True):
        with monkeypatch.context() as m:
            if numpy_only:
                _numpy_only(m)
            with pytest.raises(FitError, match="did not settle within 4 rounds"):
                resolve_overlaps(points, fitted, SegmentCriteria(max_overlap_rounds=4), gate)
    # The last allowed round may resolve the last overlap.
    fast, slow = _with_and_without_kernels(monkeypatch, resolve_overlaps, points, fitted,
                                           SegmentCriteria(max_overlap_rounds=len(actions)), gate)
    _assert_same_overlaps(fast.diagnostics, slow.diagnostics, gate_name)


def test_resolve_overlaps_falls_back_to_the_numpy_loop(monkeypatch):
    """Own gates, the EIF refit, untrusted points and a group the points lack take the numpy loop, as it was."""
    import dataclasses

    from probseg.errors import ShapeError
    from probseg.gating import EuclideanGate
    from probseg.postprocess import _resolve_overlaps_compiled, fit_groups, resolve_overlaps

    class OwnGate(EuclideanGate):
        pass

    points, groups, _ = _overlap_scene(1)
    criteria = SegmentCriteria()
    fitted = fit_groups(points, groups)
    cov = points.cov.copy()
    cov[:, 0, 1] *= 1.0 + 1e-14  # within the fits' tolerance, but no longer exactly symmetric
    untrusted = dataclasses.replace(points, cov=cov)
    cases = [(points, OwnGate(0.05), "tls"), (points, None, "eif"), (untrusted, None, "tls")]
    for pts, gate, fit in cases:
        fit_in = fitted if fit == "tls" else fit_groups(pts, groups, "eif")
        merge_gate = criteria.merge_gate if gate is None else gate
        gap_gate = criteria.gap_gate if gate is None else gate
        assert _resolve_overlaps_compiled(pts, fit_in, criteria, merge_gate, gap_gate, fit) is None
        fast, slow = _with_and_without_kernels(monkeypatch, resolve_overlaps, pts, fit_in, criteria, gate, fit)
        _assert_same_fitted(fast.items, slow.items, fit)
        _assert_same_overlaps(fast.diagnostics, slow.diagnostics, fit)
        assert slow.diagnostics["merged"] and slow.diagnostics["cut"]
    # A group with a beam the points lack: the numpy loop's error once an overlap involves it, none before.
    from probseg.geometry import Line
    from probseg.postprocess import FittedGroup

    stray = FittedGroup(np.array([400, 401, 402]), Line(1.0, 0.0))
    for numpy_only in (False, True):
        with monkeypatch.context() as m:
            if numpy_only:
                _numpy_only(m)
            assert len(resolve_overlaps(points, [*fitted[:2], stray]).items) == 2
            with pytest.raises(ShapeError):
                resolve_overlaps(points, [*fitted[:2], FittedGroup(np.array([10, 11, 400]), Line(1.0, 0.0))])


def test_joint_limits_equal_the_family_thresholds():
    from probseg.gating import MahalanobisGate, _family_threshold
    from probseg.postprocess import _joint_limits

    for gate in (MahalanobisGate(), MahalanobisGate(alpha=0.001), MahalanobisGate(alpha=0.01, familywise=False)):
        table = _joint_limits(gate, 1100)
        assert table.size > 1100 and not table.flags.writeable
        want = [_family_threshold(float(gate.alpha), bool(gate.familywise), n, 1) for n in range(1, table.size)]
        np.testing.assert_array_equal(table[1:], want)


def _spy_compiled_overlaps(monkeypatch):
    """Counts the resolve_overlaps calls the kernel resolved with at least one event."""
    from probseg import postprocess

    resolved = []
    inner = postprocess._resolve_overlaps_compiled

    def spy(*args):
        out = inner(*args)
        if out is not None and out.diagnostics["events"]:
            resolved.append(len(out.diagnostics["events"]))
        return out

    monkeypatch.setattr(postprocess, "_resolve_overlaps_compiled", spy)
    return resolved


def _assert_pipelines_alike_for_overlaps(scans, gate, monkeypatch):
    """Every method on ``scans`` with the kernels, then on the numpy paths: the same segments and overlap stage."""
    with monkeypatch.context() as m:
        resolved = _spy_compiled_overlaps(m)
        fast = {(meth, k): segment(s, meth, gate=gate, rng=np.random.default_rng(k))
                for meth in METHODS for k, s in enumerate(scans)}
    with monkeypatch.context() as m:
        _numpy_only(m)
        for (meth, k), result in fast.items():
            label = f"{meth} {gate} scan {k}"
            slow = segment(scans[k], meth, gate=gate, rng=np.random.default_rng(k))
            _assert_same_results(result, slow, label)
            _assert_same_overlaps(result.diagnostics["postprocess"]["resolve_overlaps"],
                                  slow.diagnostics["postprocess"]["resolve_overlaps"], label)
    return resolved


@pytest.mark.parametrize("gate", [None, "mahalanobis"])
def test_pipelines_resolve_overlaps_alike_with_and_without_the_kernel(gate, monkeypatch):
    scans = [f.scan for world, seed in (("office", 31), ("random_polygons", 32))
             for f in simulated_frames(world, 3, seed=seed)]
    resolved = _assert_pipelines_alike_for_overlaps(scans, gate, monkeypatch)
    assert len(resolved) >= 6 and sum(resolved) >= 50  # the kernel resolved overlaps, not the numpy loop


@pytest.mark.data
@pytest.mark.parametrize("gate", [None, "mahalanobis"])
def test_pipelines_resolve_overlaps_alike_on_csail(carmen_dir, gate, monkeypatch):
    from probseg.evaluate.datasets import load_frames

    scans = [f.scan for f in load_frames(carmen_dir / "csail-corrected.log.gz", 20)]
    resolved = _assert_pipelines_alike_for_overlaps(scans, gate, monkeypatch)
    assert len(resolved) >= 20 and sum(resolved) >= 500
