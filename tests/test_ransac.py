"""RANSAC and RANSAC with split (thesis §5.3, §7.3, §7.3.1)."""

from __future__ import annotations

import numpy as np
import pytest

from probseg.errors import ConfigError, InvalidInputError
from probseg.fitting import line_through_points
from probseg.gating import EuclideanGate, MahalanobisGate
from probseg.gaussian import ScanPoints, point_line_residual_variance
from probseg.scan import SICK_LMS200
from probseg.segmenters import get_segmenter
from probseg.segmenters.ransac import Ransac, SplitRansac, ransac_max_failures, ransac_trials
from probseg.segmenters.split_merge import split_polyline

from scenes import BOX_ROOM, L_CORNER, polygon_scan, wall_box_wall

ROOM = BOX_ROOM

# Thesis Table 1: k for omega (rows) and z (columns), printed truncated to two decimals.
TABLE_1_Z = (0.50, 0.60, 0.70, 0.80, 0.85, 0.90, 0.95)
TABLE_1 = {
    0.2: (16.97, 22.44, 29.49, 39.42, 46.47, 56.40, 73.38),
    0.3: (7.34, 9.71, 12.76, 17.06, 20.11, 24.41, 31.76),
    0.4: (3.97, 5.25, 6.90, 9.23, 10.88, 13.20, 17.18),
    0.5: (2.40, 3.18, 4.18, 5.59, 6.59, 8.00, 10.41),
    0.6: (1.55, 2.05, 2.69, 3.60, 4.25, 5.15, 6.71),
    0.7: (1.02, 1.36, 1.78, 2.39, 2.81, 3.41, 4.44),
}


@pytest.mark.parametrize("omega", sorted(TABLE_1))
def test_table_1(omega):
    for z, printed in zip(TABLE_1_Z, TABLE_1[omega]):
        k = ransac_trials(z, omega)
        assert 0.0 <= k - printed < 0.01, (omega, z, k)


def test_trials_examples():
    assert ransac_trials(0.95, 0.5) == pytest.approx(10.4, abs=0.05)  # §5.3 worked example
    assert ransac_max_failures(0.95, 0.5) == 11  # "at least 11 attempts"
    assert ransac_max_failures(0.9, 0.8) == 3  # §8.1
    assert ransac_max_failures(0.8, 0.2) == 40  # §7.3.1
    assert Ransac().max_failures == 40 and SplitRansac(omega=0.8).max_failures == 3
    assert SplitRansac().max_failures == 9  # not §8.1's omega: see SplitRansac
    assert Ransac(max_trials=7).max_failures == 7


@pytest.mark.parametrize("z, omega", [(0.0, 0.5), (1.0, 0.5), (0.9, 0.0), (0.9, 1.0), (float("nan"), 0.5), ("a", 0.5)])
def test_trials_bad_probabilities(z, omega):
    with pytest.raises(ConfigError):
        ransac_trials(z, omega)


@pytest.mark.parametrize("kwargs", [
    {"dist_eps": 0.0}, {"omega": 1.0}, {"z": 0.0}, {"min_points": 1}, {"max_trials": 0},
    {"pair_window": 0}, {"batch_size": 0},
])
def test_bad_config(kwargs):
    with pytest.raises(ConfigError):
        Ransac(**kwargs)
    with pytest.raises(ConfigError):
        SplitRansac(**kwargs)
    with pytest.raises(ConfigError):
        SplitRansac(split_threshold=-1.0)


def test_registry_and_class_attributes():
    assert isinstance(get_segmenter("ransac"), Ransac)
    assert isinstance(get_segmenter("split_ransac", omega=0.7), SplitRansac)
    assert Ransac.name == "ransac" and SplitRansac.name == "split_ransac"
    assert Ransac.filters_outliers is False and SplitRansac.filters_outliers is False
    assert Ransac().default_gate() == EuclideanGate(0.06)
    # §8.1 / §7.3.1 defaults, but omega (§5.3's 0.5, not §8.1's 0.8) and the run rule: see SplitRansac
    s = SplitRansac()
    assert (s.dist_eps, s.omega, s.z, s.split_threshold, s.min_points) == (0.06, 0.5, 0.9, 2.0, 5)
    assert s.connected and s.max_trials is None
    r = Ransac()
    assert (r.dist_eps, r.omega, r.z, r.min_points) == (0.06, 0.2, 0.8, 5)


def test_not_scan_points():
    with pytest.raises(InvalidInputError, match="ScanPoints"):
        Ransac().groups([[1.0, 2.0]])


def reference_ransac(points, gate, max_failures, min_points, rng, window=None, connected=False):
    """The thesis's RANSAC loop, one trial at a time, with one rng.random(2) per trial.

    Lines and residual variances come from fitting.line_through_points and
    gaussian.point_line_residual_variance, independently of ransac.py. With
    ``connected`` the consensus set is the first longest run of inliers, in
    which consecutive inliers are at most one beam apart (two for a
    variance gate).
    """
    alive = np.arange(len(points))
    groups, failures = [], 0
    while alive.size > min_points and failures < max_failures:
        u = rng.random(2)
        m = alive.size
        i = min(int(u[0] * m), m - 1)
        lo, count = (0, m - 1) if window is None else (max(i - window, 0), min(i + window, m - 1) - max(i - window, 0))
        j = lo + min(int(u[1] * count), count - 1)
        j += j >= i
        p, q = alive[i], alive[j]
        if np.array_equal(points.xy[p], points.xy[q]):
            failures += 1
            continue
        line = line_through_points(points.xy[p], points.xy[q], points.cov[p], points.cov[q])
        d, var = point_line_residual_variance(points.xy[alive], points.cov[alive], line.rho, line.theta, line.cov)
        ok = gate.accept(d, var if gate.needs_variance else None, ranges=points.ranges[alive])
        if connected:
            # Inliers at most one beam apart continue a run; two for a chi-square gate.
            step = 2 if gate.needs_variance else 1
            runs, run = [], []
            for k in np.flatnonzero(ok).tolist():
                if run and alive[k] - alive[run[-1]] > step:
                    runs.append(run)
                    run = []
                run.append(k)
            runs.append(run)
            keep = max(runs, key=len)  # the first of the longest
            ok = np.zeros(m, dtype=bool)
            ok[keep] = True
        if ok.sum() > min_points:
            groups.append(points.indices[alive[ok]])
            alive = alive[~ok]
            failures = 0
        else:
            failures += 1
    return sorted(groups, key=lambda g: int(g[0]))


@pytest.mark.parametrize("connected", [True, False])
@pytest.mark.parametrize("gate", [None, MahalanobisGate(model_sigma=0.01)])
@pytest.mark.parametrize("window", [None, 8])
def test_batches_equal_sequential_reference(gate, window, connected):
    points, _ = polygon_scan(ROOM, np.random.default_rng(21))
    for seed in range(6):
        used_gate = gate or EuclideanGate(0.06)
        expected = reference_ransac(points, used_gate, 40, 5, np.random.default_rng(seed), window, connected)
        for batch in (1, 4, 64):
            got = Ransac(pair_window=window, batch_size=batch, connected=connected).groups(points, gate, rng=seed)
            assert len(got.groups) == len(expected)
            for g, e in zip(got.groups, expected):
                assert np.array_equal(g.indices, e)


def test_determinism_and_rng_forms():
    points, _ = polygon_scan(ROOM, np.random.default_rng(0))
    a = Ransac().groups(points, rng=np.random.default_rng(5))
    b = Ransac().groups(points, rng=5)
    c = Ransac().groups(points)  # seed 0
    d = Ransac().groups(points, rng=0)
    for x, y in ((a, b), (c, d)):
        assert [g.indices.tolist() for g in x.groups] == [g.indices.tolist() for g in y.groups]
        assert x.diagnostics["trials"] == y.diagnostics["trials"]
    # different seeds explore different pairs
    runs = {tuple(len(g) for g in Ransac().groups(points, rng=s).groups) for s in range(10)}
    assert len(runs) > 1
    s1 = SplitRansac().groups(points, rng=3)
    s2 = SplitRansac().groups(points, rng=3)
    assert [g.indices.tolist() for g in s1.groups] == [g.indices.tolist() for g in s2.groups]


@pytest.mark.parametrize("seg", [Ransac(), Ransac(refit=True), SplitRansac(), Ransac(pair_window=10)])
@pytest.mark.parametrize("gate", [None, MahalanobisGate(model_sigma=0.01)])
def test_invariants(seg, gate):
    """Members pass the gate against the group's line; groups partition the used points."""
    for seed in range(4):
        points, _ = polygon_scan(ROOM, np.random.default_rng(seed))
        grouping = seg.groups(points, gate, rng=seed)
        used_gate = gate or seg.default_gate()
        seen = []
        for g in grouping.groups:
            assert len(g) > seg.min_points
            assert np.all(np.diff(g.indices) > 0)
            pos = points.positions_of(g.indices)
            d, var = point_line_residual_variance(points.xy[pos], points.cov[pos], g.line.rho, g.line.theta, g.line.cov)
            assert used_gate.accept(d, var if used_gate.needs_variance else None).all()
            assert g.line.rho >= 0 and -np.pi < g.line.theta <= np.pi
            if used_gate.needs_variance and not seg.refit:
                assert np.all(np.linalg.eigvalsh(g.line.cov) > 0)  # the two-point EIF covariance
            seen.append(g.indices)
        firsts = [int(g[0]) for g in seen]
        assert firsts == sorted(firsts)
        allidx = np.concatenate(seen + [grouping.diagnostics["unassigned"]])
        if isinstance(seg, Ransac):
            assert np.array_equal(np.sort(allidx), points.indices)  # disjoint and complete
        else:
            assert np.array_equal(np.unique(allidx), points.indices)


def wall_coverage(grouping, label):
    """Per wall: the share of its points in groups that it dominates."""
    out = {}
    for wall in np.unique(label[label >= 0]):
        members = np.flatnonzero(label == wall)
        if members.size < 10:
            continue
        mine = [g.indices for g in grouping.groups if np.bincount(label[g.indices]).argmax() == wall]
        out[wall] = np.isin(members, np.concatenate(mine)).mean() if mine else 0.0
    return out


def test_l_corner_recovered():
    """RANSAC fragments walls (§7.3, Fig. 35), so a wall may need several groups."""
    maha = MahalanobisGate(model_sigma=0.01)
    # The thesis's whole-set pairs, and the default pair window of 10 places:
    # with the window, close pairs tilt a few Mahalanobis lines (17 of 20).
    thesis = dict(pair_window=None)
    for seg, gate, need in ((Ransac(**thesis), None, 0.85), (Ransac(**thesis), maha, 0.9),
                            (SplitRansac(**thesis), None, 0.95), (Ransac(refit=True, **thesis), None, 0.85),
                            (Ransac(), None, 0.95), (Ransac(), maha, 0.85), (SplitRansac(), None, 0.95),
                            (Ransac(refit=True), None, 0.95)):
        good = 0
        for seed in range(20):
            points, label = polygon_scan(L_CORNER, np.random.default_rng(seed))
            cov = wall_coverage(seg.groups(points, gate, rng=seed), label)
            good += all(v >= 0.9 for v in cov.values())
        assert good >= need * 20, (seg, gate, good)


def test_single_wall_exact():
    points, _ = polygon_scan([((4.0, -6.0), (4.0, 6.0))])
    for seg in (Ransac(), SplitRansac()):
        for gate in (None, MahalanobisGate()):
            grouping = seg.groups(points, gate, rng=1)
            assert len(grouping.groups) == 1
            g = grouping.groups[0]
            assert np.array_equal(g.indices, points.indices)
            assert g.line.rho == pytest.approx(4.0, abs=1e-9) and g.line.theta == pytest.approx(0.0, abs=1e-9)


def test_split_ransac_groups_stay_in_coarse_groups():
    points, _ = polygon_scan(ROOM, np.random.default_rng(4))
    seg = SplitRansac()
    grouping = seg.groups(points, rng=4)
    V = split_polyline(points, EuclideanGate(2.0))
    assert np.array_equal(grouping.diagnostics["coarse_vertices"], points.indices[V])
    assert len(grouping.diagnostics["stops"]) == V.size - 1
    bounds = points.indices[V]
    for g in grouping.groups:
        # inside one coarse group [V_k, V_k+1] (the groups share their vertices)
        assert any(np.all((g.indices >= a) & (g.indices <= b)) for a, b in zip(bounds[:-1], bounds[1:]))
    # a coarse gate replaces the 2 m split; the passed gate does not touch it
    fine = SplitRansac(coarse_gate=EuclideanGate(0.5)).groups(points, MahalanobisGate(), rng=4)
    assert np.array_equal(fine.diagnostics["coarse_vertices"], points.indices[split_polyline(points, EuclideanGate(0.5))])
    assert np.array_equal(SplitRansac().groups(points, MahalanobisGate(), rng=4).diagnostics["coarse_vertices"],
                          points.indices[V])


def test_split_ransac_needs_fewer_trials():
    trials = {"ransac": 0, "split": 0}
    for seed in range(5):
        points, _ = polygon_scan(ROOM, np.random.default_rng(seed))
        trials["ransac"] += Ransac().groups(points, rng=seed).diagnostics["trials"]
        trials["split"] += SplitRansac().groups(points, rng=seed).diagnostics["trials"]
    assert trials["split"] < trials["ransac"]


@pytest.mark.parametrize("n", [0, 1, 2, 5])
def test_tiny_inputs(n):
    r = np.full(n, 2.0)
    points = ScanPoints.from_polar(r, np.linspace(0, 0.1, n), SICK_LMS200.polar_covariances(r))
    for seg in (Ransac(), SplitRansac()):
        grouping = seg.groups(points)
        assert grouping.groups == ()
        assert grouping.diagnostics["unassigned"].size == n


def test_all_points_at_one_spot():
    r = np.full(30, 2.0)
    points = ScanPoints.from_polar(r, np.zeros(30), SICK_LMS200.polar_covariances(r))
    for gate in (None, MahalanobisGate()):
        grouping = Ransac().groups(points, gate, rng=2)
        assert grouping.groups == ()
        d = grouping.diagnostics
        assert d["trials"] == d["max_failures"] == d["degenerate_pairs"] == 40
        assert d["stop"] == "max_failures"
        assert d["unassigned"].size == 30


def test_duplicates_and_min_points_rule():
    # Six points on a line are "> min_points = 5": one group; five are not.
    for n, groups in ((6, 1), (5, 0)):
        x = np.full(n, 3.0)
        y = np.linspace(-1.0, 1.0, n)
        r, phi = np.hypot(x, y), np.arctan2(y, x)
        points = ScanPoints.from_polar(r, phi, SICK_LMS200.polar_covariances(r))
        assert len(Ransac().groups(points, rng=0).groups) == groups
    # every point twice: the duplicate pairs are degenerate draws, the wall is still found
    points, _ = polygon_scan([((4.0, -6.0), (4.0, 6.0))])
    twice = np.repeat(np.arange(len(points)), 2)
    r, a = points.ranges[twice], points.angles[twice]
    dup = ScanPoints.from_polar(r, a, SICK_LMS200.polar_covariances(r), np.arange(twice.size))
    grouping = Ransac(pair_window=1).groups(dup, rng=0)
    assert len(grouping.groups) == 1 and len(grouping.groups[0]) == twice.size
    assert grouping.diagnostics["degenerate_pairs"] >= 0


def test_refit_option():
    points, _ = polygon_scan(ROOM, np.random.default_rng(6))
    grouping = Ransac(refit=True).groups(points, rng=6)
    d = grouping.diagnostics
    assert d["refits_kept"] + d["refits_dropped"] == len(grouping.groups)
    # a refit line is the TLS fit of its members (up to the re-collection)
    from probseg.fitting import fit_line_tls

    kept = 0
    for g in grouping.groups:
        pos = points.positions_of(g.indices)
        fit = fit_line_tls(points.xy[pos], points.cov[pos])
        kept += abs(fit.rho - g.line.rho) < 0.02 and abs(np.angle(np.exp(1j * (fit.theta - g.line.theta)))) < 0.02
    assert kept >= len(grouping.groups) - 1


class _RangeGate:
    """A user gate that is not an EuclideanGate: |d| <= 0.02 + 0.01 r."""

    needs_variance = False

    def accept(self, residual, variance=None, dof=1, ranges=None):
        assert np.ndim(residual) == 1 and np.shape(ranges) == np.shape(residual)
        return np.abs(residual) <= 0.02 + 0.01 * np.asarray(ranges)


@pytest.mark.parametrize("gate", [_RangeGate(), EuclideanGate(threshold=0.02, per_metre=0.01)])
def test_range_relative_gates_match_reference(gate):
    points, _ = polygon_scan(ROOM, np.random.default_rng(22))
    for seed in range(4):
        for connected in (True, False):
            expected = reference_ransac(points, gate, 40, 5, np.random.default_rng(seed), None, connected)
            got = Ransac(pair_window=None, connected=connected).groups(points, gate, rng=seed)
            assert [g.indices.tolist() for g in got.groups] == [e.tolist() for e in expected]


def test_connected_consensus_takes_the_run_and_leaves_the_inliers_beyond():
    """The thesis's rule takes the wall's points behind the box with the wall; the run rule does not."""
    points = wall_box_wall(3)
    left, right = set(range(12)), set(range(18, 21))
    thesis_joins = 0
    for seed in range(20):
        for connected in (True, False):
            grouping = Ransac(connected=connected).groups(points, rng=seed)
            for g in grouping.groups:
                members = set(g.indices.tolist())
                both = bool(members & left) and bool(members & right)
                if connected:
                    assert not both, (seed, sorted(members))
                    # A run: consecutive beams.
                    assert np.all(np.diff(g.indices) == 1)
                else:
                    thesis_joins += both
            if connected:
                assert set(grouping.diagnostics["unassigned"].tolist()) >= right
    assert thesis_joins > 10  # the thesis's rule does join them: the test can tell the two apart


def test_connected_must_be_a_bool():
    with pytest.raises(ConfigError, match="connected"):
        Ransac(connected="yes")
    with pytest.raises(ConfigError, match="connected"):
        SplitRansac(connected=1)


@pytest.mark.parametrize("method", ["ransac", "split_ransac"])
@pytest.mark.parametrize("gate", [None, "mahalanobis", EuclideanGate(0.03, per_metre=0.01)])
@pytest.mark.parametrize("params", [{}, {"pair_window": None, "batch_size": 1}, {"connected": False},
                                    {"connected": True}])
def test_compiled_draw_loop_equals_the_numpy_loop(method, gate, params):
    """The numba loop gives the same groups and leaves one generator, used over a sequence, in the same state."""
    from probseg import _compiled
    from probseg.evaluate.datasets import simulated_frames
    from probseg.pipeline import segment_many
    assert _compiled.kernels("ransac") is not None, "numba is a dependency; the kernels must load"
    scans = [f.scan for w in ("office", "random_polygons", "hokuyo:corridor") for f in simulated_frames(w, 2, seed=4)]
    rng_fast, rng_slow = np.random.default_rng(8), np.random.default_rng(8)
    fast = list(segment_many(scans, method, gate=gate, rng=rng_fast, **params))
    with _compiled.numpy_paths():
        slow = list(segment_many(scans, method, gate=gate, rng=rng_slow, **params))
    for a, b in zip(fast, slow):
        assert a.diagnostics["segmenter"]["trials"] == b.diagnostics["segmenter"]["trials"]
        assert a.diagnostics["segmenter"]["degenerate_pairs"] == b.diagnostics["segmenter"]["degenerate_pairs"]
        assert len(a.segments) == len(b.segments)
        for sa, sb in zip(a.segments, b.segments):
            np.testing.assert_array_equal(sa.indices, sb.indices)
            np.testing.assert_allclose(sa.line.cov, sb.line.cov, rtol=1e-9, atol=1e-20)
    assert rng_fast.bit_generator.state == rng_slow.bit_generator.state


@pytest.mark.parametrize("gate", [None, MahalanobisGate(alpha=0.05, model_sigma=0.01)])
def test_compiled_draw_loop_gives_the_same_line_hypotheses(gate):
    from probseg import _compiled
    from probseg.evaluate.datasets import simulated_frames

    points = ScanPoints.from_scan(simulated_frames("laboratory", 1, seed=2)[0].scan)
    fast = Ransac().groups(points, gate, np.random.default_rng(3))
    with _compiled.numpy_paths():
        slow = Ransac().groups(points, gate, np.random.default_rng(3))
    assert fast.diagnostics["stop"] == slow.diagnostics["stop"]
    assert len(fast.groups) == len(slow.groups) > 3
    for a, b in zip(fast.groups, slow.groups):
        np.testing.assert_array_equal(a.indices, b.indices)
        assert (a.line.rho, a.line.theta) == (b.line.rho, b.line.theta)
        np.testing.assert_allclose(a.line.cov, b.line.cov, rtol=1e-12, atol=0.0)


@pytest.mark.parametrize("gate", [None, MahalanobisGate(alpha=0.05, model_sigma=0.01)])
@pytest.mark.parametrize("connected", [True, False])
def test_split_ransac_one_kernel_call_equals_one_call_per_coarse_group(gate, connected, monkeypatch):
    """``ransac_subsets`` gives the groups, stops, trials and generator state of the per-group kernel calls."""
    from probseg.evaluate.datasets import simulated_frames
    from probseg.segmenters import ransac as ransac_module

    seg = SplitRansac(connected=connected)
    scenes = [ScanPoints.from_scan(f.scan) for w in ("office", "random_polygons") for f in simulated_frames(w, 3, seed=5)]
    rng_one, rng_each = np.random.default_rng(12), np.random.default_rng(12)
    one = [seg.groups(p, gate, rng_one) for p in scenes]
    # Only the single-group calls of the per-group loop reach the kernel.
    together = ransac_module._ransac_compiled_subsets
    monkeypatch.setattr(ransac_module, "_ransac_compiled_subsets",
                        lambda points, subsets, *args: None if len(subsets) > 1 else together(points, subsets, *args))
    each = [seg.groups(p, gate, rng_each) for p in scenes]
    for a, b in zip(one, each):
        assert a.diagnostics["stops"] == b.diagnostics["stops"] and len(a.diagnostics["stops"]) > 1
        assert a.diagnostics["trials"] == b.diagnostics["trials"]
        assert a.diagnostics["degenerate_pairs"] == b.diagnostics["degenerate_pairs"]
        assert len(a.groups) == len(b.groups) > 0
        for ga, gb in zip(a.groups, b.groups):
            np.testing.assert_array_equal(ga.indices, gb.indices)
            assert (ga.line.rho, ga.line.theta) == (gb.line.rho, gb.line.theta)
            np.testing.assert_array_equal(ga.line.cov, gb.line.cov)
    assert rng_one.bit_generator.state == rng_each.bit_generator.state
