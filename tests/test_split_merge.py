"""Split & Merge (thesis §5.2, §7.2): crafted scenes with known walls."""

from __future__ import annotations

import math

import numpy as np
import pytest

from probseg.errors import ConfigError, InvalidInputError, ProbsegError
from probseg.gating import EuclideanGate, MahalanobisGate
from probseg.gaussian import ScanPoints
from probseg.scan import SICK_LMS200
from probseg.segmenters import get_segmenter
from probseg.segmenters.split_merge import (
    SplitMerge,
    _two_point_line,
    maximum_normalized_error,
    merge_angle,
    merge_mne,
    split_intervals,
    split_polyline,
)

from scenes import BOX_ROOM, L_CORNER, polygon_scan

ROOM = BOX_ROOM


def assert_walls_recovered(grouping, label, min_wall=10, share=0.9):
    """Each wall with >= min_wall points is >= 90 % inside one group."""
    for wall in np.unique(label[label >= 0]):
        members = np.flatnonzero(label == wall)
        if members.size < min_wall:
            continue
        best = max((np.isin(members, g.indices).sum() for g in grouping.groups), default=0)
        assert best >= share * members.size, f"wall {wall}: best group holds {best} of {members.size} points"


def segment_distance(xy, a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    t = np.clip((xy - a) @ d / (d @ d), 0.0, 1.0)
    return np.hypot(*(xy - (a + t[:, None] * d)).T)


def assert_no_mixing(grouping, points, label, edges, tol):
    """A group holds points of another wall only near its own wall's ends (corner points)."""
    for g in grouping.groups:
        labels = label[g.indices]
        dominant = np.bincount(labels).argmax()
        foreign = g.indices[labels != dominant]
        if foreign.size:
            dist = segment_distance(points.xy[points.positions_of(foreign)], *edges[dominant])
            assert dist.max() <= tol, f"group {g.indices[[0, -1]]} holds beam {foreign[dist.argmax()]} of another wall"


def assert_walls(grouping, points, label, edges, tol=0.08 + 0.02):
    assert_walls_recovered(grouping, label)
    assert_no_mixing(grouping, points, label, edges, tol)


def test_registry_and_class_attributes():
    seg = get_segmenter("split_merge", split_threshold=0.1)
    assert isinstance(seg, SplitMerge) and seg.split_threshold == 0.1
    assert SplitMerge.name == "split_merge" and SplitMerge.filters_outliers is True
    assert SplitMerge().default_gate() == EuclideanGate(0.08)


@pytest.mark.parametrize("kwargs", [
    {"split_threshold": 0.0}, {"split_threshold": float("nan")}, {"merge": "best"},
    {"merge_angle_deg": -1.0}, {"max_iterations": -1}, {"max_iterations": 1.5}, {"min_points": 1},
    {"two_line_test": 1}, {"two_line_test": "yes"},
])
def test_bad_config(kwargs):
    with pytest.raises(ConfigError):
        SplitMerge(**kwargs)


def test_not_scan_points():
    with pytest.raises(InvalidInputError, match="ScanPoints"):
        SplitMerge().groups(np.zeros((5, 2)))


@pytest.mark.parametrize("gate", [None, MahalanobisGate(model_sigma=0.015)])
def test_room_walls_recovered(gate):
    for seed in range(8):
        points, label = polygon_scan(ROOM, np.random.default_rng(seed))
        grouping = SplitMerge().groups(points, gate)
        assert_walls(grouping, points, label, ROOM)
        # every group passes the gate against its chord: the loop ends on a split
        g = gate or SplitMerge().default_gate()
        for group in grouping.groups:
            pos = points.positions_of(group.indices)
            assert split_intervals(points, g, pos[0], pos[-1]).size == 0
        assert grouping.diagnostics["stop"] == "converged"


def test_mahalanobis_model_sigma_001_l_corner():
    """model_sigma = 0.01: chi-square splits of a long wall are rare but possible (5 % per point)."""
    passed = 0
    for seed in range(20):
        points, label = polygon_scan(L_CORNER, np.random.default_rng(seed))
        try:
            assert_walls(SplitMerge().groups(points, MahalanobisGate(model_sigma=0.01)), points, label, L_CORNER)
            passed += 1
        except AssertionError:
            pass
    assert passed >= 18


def test_l_corner_noise_free_shares_corner_vertex():
    points, label = polygon_scan(L_CORNER)
    grouping = SplitMerge().groups(points)
    assert len(grouping.groups) == 2
    a, b = grouping.groups
    assert a.indices[-1] == b.indices[0]  # the closed corner: one vertex in both groups
    corner_beam = np.flatnonzero(label == 0)[-1]
    assert abs(int(a.indices[-1]) - corner_beam) <= 1
    assert np.array_equal(np.union1d(a.indices, b.indices), points.indices)


def test_collinear_points_are_one_group():
    points, _ = polygon_scan([((4.0, -6.0), (4.0, 6.0))])
    for gate in (None, MahalanobisGate()):
        grouping = SplitMerge().groups(points, gate)
        assert len(grouping.groups) == 1
        assert np.array_equal(grouping.groups[0].indices, points.indices)


def test_door_recess_and_open_door():
    # A wall with a door recess 0.1 m deep ("even the depth of a door is detected", §7.2).
    wall = [((4.0, -4.0), (4.0, 0.5)), ((4.0, 0.5), (4.1, 0.5)), ((4.1, 0.5), (4.1, 1.4)),
            ((4.1, 1.4), (4.0, 1.4)), ((4.0, 1.4), (4.0, 4.0))]
    points, label = polygon_scan(wall, np.random.default_rng(3))
    grouping = SplitMerge().groups(points)
    assert_walls_recovered(grouping, label)
    recess = np.flatnonzero(label == 2)
    best = max(grouping.groups, key=lambda g: np.isin(recess, g.indices).sum())
    assert np.bincount(label[best.indices]).argmax() == 2
    # An open door: no returns in the gap; collinear halves may share a group
    # (postprocessing splits gaps) but each half stays whole.
    halves = [((4.0, -4.0), (4.0, 0.5)), ((4.0, 1.4), (4.0, 4.0))]
    points, label = polygon_scan(halves, np.random.default_rng(4))
    assert np.diff(points.indices).max() > 5
    whole = [((4.0, -4.0), (4.0, 4.0))] * 2  # the halves lie on one line
    assert_walls(SplitMerge().groups(points), points, label, whole)


def test_split_matches_thesis_recursion():
    """The explicit stack finds the vertices of the thesis's recursive split()."""

    def recursive(xy, first, last, eps, out):
        if last - first < 2:
            return
        p, q = xy[first], xy[last]
        n = np.array([p[1] - q[1], q[0] - p[0]]) / math.hypot(*(q - p))
        dist = np.abs((xy[first + 1: last] - p) @ n)
        k = int(np.argmax(dist))
        if dist[k] > eps:
            v = first + 1 + k
            out.append(v)
            recursive(xy, first, v, eps, out)
            recursive(xy, v, last, eps, out)

    for seed in range(5):
        points, _ = polygon_scan(ROOM, np.random.default_rng(seed))
        for eps in (0.02, 0.08, 0.5):
            ref: list[int] = []
            recursive(points.xy, 0, len(points) - 1, eps, ref)
            expected = np.array([0] + sorted(ref) + [len(points) - 1])
            assert np.array_equal(split_polyline(points, EuclideanGate(eps)), expected)


def test_deep_split_needs_no_recursion():
    # Points on a steep exponential: each split peels off a few points at the
    # steep end, so a recursive split would go thousands of calls deep.
    n = 4000
    t = np.linspace(0.0, 1.0, n)
    x, y = t, np.expm1(12.0 * t) / np.expm1(12.0)
    r, phi = np.hypot(x + 1.0, y), np.arctan2(y, x + 1.0)
    points = ScanPoints.from_polar(r, phi, SICK_LMS200.polar_covariances(r))
    V = split_polyline(points, EuclideanGate(1e-6))
    assert V[0] == 0 and V[-1] == n - 1 and np.all(np.diff(V) > 0)
    assert V.size > 200
    # each final interval passes the gate
    for a, b in zip(V[:-1], V[1:]):
        assert split_intervals(points, EuclideanGate(1e-6), a, b).size == 0


def test_mahalanobis_split_uses_two_point_covariance():
    from probseg.fitting import two_point_lines

    rng = np.random.default_rng(7)
    for _ in range(20):
        p, q = rng.normal(size=2) * 3, rng.normal(size=2) * 3
        A, B = rng.normal(size=(2, 2)) * 0.01, rng.normal(size=(2, 2)) * 0.01
        rho, theta, C = _two_point_line(*p, *q, A @ A.T, B @ B.T)
        R, T, CC = two_point_lines(p[None], q[None], (A @ A.T)[None], (B @ B.T)[None])
        assert rho == pytest.approx(R[0], abs=1e-12) and theta == pytest.approx(T[0], abs=1e-12)
        np.testing.assert_allclose(np.reshape(C, (2, 2)), CC[0], rtol=1e-9, atol=1e-18)


def test_mahalanobis_split_decision_matches_chi_square():
    """Split exactly when some interior point fails D^2 <= 3.84 against the chord (eq. 46)."""
    from probseg.fitting import two_point_lines
    from probseg.gaussian import point_line_residual_variance

    from probseg.gating import chi2_threshold, sidak_alpha

    # familywise=False is the thesis's per-point test; the default tests the
    # 10 interior points together at the Šidák level.
    for gate, level in ((MahalanobisGate(alpha=0.05, familywise=False), 0.05),
                        (MahalanobisGate(alpha=0.05), sidak_alpha(0.05, 10))):
        for seed in range(30):
            rng = np.random.default_rng(seed)
            r = 3.0 + rng.normal(0, 0.01, 12)
            phi = np.deg2rad(0.5) * np.arange(12)
            points = ScanPoints.from_polar(r, phi, SICK_LMS200.polar_covariances(r))
            rho, theta, C = two_point_lines(points.xy[:1], points.xy[-1:], points.cov[:1], points.cov[-1:])
            d, var = point_line_residual_variance(points.xy[1:-1], points.cov[1:-1], rho[0], theta[0], C[0])
            rejected = d * d / var > chi2_threshold(level, 1)
            new = split_intervals(points, gate, 0, 11)
            assert (new.size > 0) == bool(rejected.any())
            if rejected.any():
                far = 1 + int(np.argmax(np.where(rejected, np.abs(d), -1.0)))
                assert far in new.tolist()
    assert chi2_threshold(sidak_alpha(0.05, 10), 1) > 3.85


def _bent_wall(rng, n, turn_deg, rho=7.0):
    """n beams 1° apart (Schaefer et al.'s sensor) on a wall rho away, turned by turn_deg after its middle beam."""
    from probseg.sim.worlds import RANDOM_POLYGON_SENSOR as sensor

    phi = np.deg2rad(np.arange(n) - n // 2)
    k = n // 2
    r = rho / np.cos(phi)
    th = np.deg2rad(turn_deg)
    corner = r[k] * np.array([np.cos(phi[k]), np.sin(phi[k])])
    r = np.where(np.arange(n) > k, (corner @ [np.cos(th), np.sin(th)]) / np.cos(phi - th), r)
    r = r + rng.normal(0.0, sensor.sigma_range, n)
    phi = phi + rng.normal(0.0, sensor.sigma_bearing, n)
    return ScanPoints.from_polar(r, phi, sensor.polar_covariances(r)), k


def test_two_line_test_keeps_its_level_on_straight_walls():
    """One test per interval: a straight wall is cut at about alpha or less, however many points it has."""
    gate = MahalanobisGate(alpha=0.05, model_sigma=0.0)
    for n in (10, 30, 80):
        rng = np.random.default_rng(n)
        extra = 0
        for _ in range(400):
            points, _ = _bent_wall(rng, n, 0.0)
            extra += split_intervals(points, gate, 0, n - 1, two_line=True).size > split_intervals(
                points, gate, 0, n - 1).size
        assert extra / 400 <= 0.06, (n, extra)


def test_two_line_test_finds_shallow_corners_the_chord_test_passes():
    """A 6° turn between two 15-point runs at 7 m (3 cm noise): the chord test alone often misses it."""
    gate = MahalanobisGate(alpha=0.05, model_sigma=0.01)
    rng = np.random.default_rng(1)
    chord = both = 0
    for _ in range(100):
        points, k = _bent_wall(rng, 30, 6.0)
        chord += bool(np.any(np.abs(split_intervals(points, gate, 0, 29) - k) <= 2))
        both += bool(np.any(np.abs(split_intervals(points, gate, 0, 29, two_line=True) - k) <= 2))
    assert both >= chord + 10, (chord, both)
    # The segmenter uses it with a Mahalanobis gate by default, and never with a Euclidean one.
    points, _ = _bent_wall(np.random.default_rng(2), 30, 0.0)
    for g in (None, EuclideanGate(0.08)):
        assert np.array_equal(SplitMerge().polyline(points, g)[0], SplitMerge(two_line_test=False).polyline(points, g)[0])


def test_two_line_gain_is_the_residual_sum_difference():
    """_two_line_gain: T(one line) - T(left) - T(right), with T the postprocessing's consistency statistic."""
    from probseg.postprocess import _residual_sums
    from probseg.segmenters import split_merge as sm

    points, k = _bent_wall(np.random.default_rng(3), 30, 8.0)
    gate = MahalanobisGate(alpha=0.05, model_sigma=0.01)
    cache = sm._Cache(points, True)
    flat = np.r_[np.arange(30), np.arange(k + 1), np.arange(k, 30)]
    T = _residual_sums(points, flat, np.array([0, 30, 30 + k + 1, flat.size]), gate)
    assert sm._two_line_gain(cache, 1e-4, 0, k, 29) == pytest.approx(T[0] - T[1] - T[2], rel=1e-9)
    assert sm._run_residual_sum(cache, 1e-4, 3, 4) == 0.0


def test_mne_definition():
    # A triangle: chord (0,0)-(4,0), interior points at heights 0.1 and 0.3: e = 0.3, D = 4.
    xy = np.array([[0.0, 0.0], [1.0, 0.1], [2.0, 0.3], [4.0, 0.0]])
    points = ScanPoints(xy, np.tile(np.eye(2) * 1e-6, (4, 1, 1)), np.zeros((4, 2)),
                        np.tile(np.eye(2), (4, 1, 1)), np.arange(4))
    assert maximum_normalized_error(points, [0], [3])[0] == pytest.approx(0.3 / 4.0)
    # [0, 1] has no interior point; [1, 3] has point 2 at _dist from its chord
    expected = [0.0, _dist(xy[2], xy[1], xy[3]) / math.hypot(3.0, 0.1)]
    assert maximum_normalized_error(points, [0, 1], [1, 3]).tolist() == pytest.approx(expected)


def _dist(p, a, b):
    d = b - a
    return abs(d[0] * (p[1] - a[1]) - d[1] * (p[0] - a[0])) / math.hypot(*d)


def _merge_reference(points, vertices):
    """The thesis's merge() without incremental updates: rescore everything after each merge."""
    V = list(vertices)
    while len(V) >= 3:
        s = maximum_normalized_error(points, V[:-1], V[1:])
        d = maximum_normalized_error(points, V[:-2], V[2:])
        with np.errstate(invalid="ignore"):
            diff = np.maximum(s[:-1], s[1:]) - d
        diff[np.isnan(diff)] = -np.inf
        i = int(np.argmax(diff))
        if not diff[i] > 0:
            break
        del V[i + 1]
    return V


def test_merge_matches_reference_on_random_polylines():
    rng = np.random.default_rng(11)
    points, _ = polygon_scan(ROOM, rng)
    n = len(points)
    for _ in range(40):
        k = rng.integers(3, 40)
        V = np.unique(np.concatenate(([0, n - 1], rng.choice(n, size=k, replace=False))))
        merged, created = merge_mne(points, V)
        assert merged.tolist() == _merge_reference(points, V.tolist())
        for a, b in created:
            assert (a, b) in set(zip(merged[:-1].tolist(), merged[1:].tolist()))


def test_merge_repairs_a_bad_vertex_but_keeps_corners():
    points, label = polygon_scan(L_CORNER, np.random.default_rng(5))
    corner = int(np.flatnonzero(label[points.indices] == 0)[-1])
    n = len(points)
    bad = corner // 3  # a vertex in the middle of the first wall
    merged, created = merge_mne(points, np.array([0, bad, corner, n - 1]))
    assert merged.tolist() == [0, corner, n - 1]
    assert created == [(0, corner)]


def test_angle_merge():
    # Three chords: 0°, 0.5°, 5° headings (vertices on a bent line).
    pts = [(0.0, 0.0)]
    for heading, length in ((0.0, 2.0), (0.5, 2.0), (5.0, 2.0)):
        h = np.deg2rad(heading)
        pts.append((pts[-1][0] + length * math.cos(h), pts[-1][1] + length * math.sin(h)))
    xy = np.array(pts) + [1.0, -3.0]
    points = ScanPoints(xy, np.tile(np.eye(2) * 1e-6, (4, 1, 1)), np.zeros((4, 2)),
                        np.tile(np.eye(2), (4, 1, 1)), np.arange(4))
    merged, created = merge_angle(points, np.arange(4), np.deg2rad(1.0))
    assert merged.tolist() == [0, 2, 3] and created == [(0, 2)]
    merged, _ = merge_angle(points, np.arange(4), np.deg2rad(10.0))
    assert merged.tolist() == [0, 3]


@pytest.mark.parametrize("merge", ["mne", "angle", "none"])
def test_merge_modes_recover_room(merge):
    points, label = polygon_scan(ROOM, np.random.default_rng(2))
    grouping = SplitMerge(merge=merge).groups(points)
    assert_no_mixing(grouping, points, label, ROOM, 0.1)
    if merge != "none":
        assert_walls_recovered(grouping, label)
    else:
        assert grouping.diagnostics["iterations"] == 0


def test_iteration_cap_is_reported():
    points, _ = polygon_scan(ROOM, np.random.default_rng(1))
    full = SplitMerge().groups(points)
    assert full.diagnostics["iterations"] >= 2 and full.diagnostics["n_merges"] >= 1
    capped = SplitMerge(max_iterations=1).groups(points)
    assert capped.diagnostics["stop"] == "max_iterations"


@pytest.mark.parametrize("n", [0, 1, 2])
def test_tiny_inputs(n):
    r = np.full(n, 2.0)
    points = ScanPoints.from_polar(r, np.linspace(0, 0.1, n), SICK_LMS200.polar_covariances(r))
    grouping = SplitMerge().groups(points)
    assert grouping.groups == ()
    if n:
        assert sum(d.size for d in grouping.diagnostics["discarded"]) == n
        assert grouping.diagnostics["discarded_reason"] == ("too_few_points",)


def test_all_points_at_one_spot():
    r = np.full(20, 2.0)
    points = ScanPoints.from_polar(r, np.zeros(20), SICK_LMS200.polar_covariances(r))
    for gate in (None, MahalanobisGate()):
        grouping = SplitMerge().groups(points, gate)
        assert grouping.groups == ()
        assert grouping.diagnostics["discarded_reason"] == ("coincident_points",)


def test_duplicated_points():
    points, label = polygon_scan(L_CORNER, np.random.default_rng(8))
    twice = np.repeat(np.arange(len(points)), 2)
    r, a = points.ranges[twice], points.angles[twice]
    dup = ScanPoints.from_polar(r, a, SICK_LMS200.polar_covariances(r), np.arange(twice.size))
    for gate in (None, MahalanobisGate(model_sigma=0.015)):
        grouping = SplitMerge().groups(dup, gate)
        assert_walls(grouping, dup, label[points.indices][twice], L_CORNER)


def test_range_relative_gate_and_positions():
    points, label = polygon_scan(ROOM, np.random.default_rng(9))
    grouping = SplitMerge().groups(points, EuclideanGate(per_metre=0.02))
    assert_walls(grouping, points, label, ROOM, tol=0.02 * 8 + 0.02)
    # groups hold beam indices, sorted, in order of first index, sharing vertices
    firsts = [int(g.indices[0]) for g in grouping.groups]
    assert firsts == sorted(firsts)
    for g in grouping.groups:
        assert np.all(np.diff(g.indices) > 0)
        assert np.isin(g.indices, points.indices).all()
    assert set(grouping.diagnostics["vertices"].tolist()) <= set(points.indices.tolist())


def test_errors_are_probseg_errors():
    with pytest.raises(ProbsegError):
        SplitMerge(merge=3)


def test_closed_ring_with_coincident_chord_endpoints():
    # A 360° scan of a square room: the last beam repeats the first, so the
    # first chord has zero length and defines no line.
    phi = np.deg2rad(np.arange(0.0, 361.0, 1.0))
    r = 3.0 / np.maximum(np.abs(np.cos(phi)), np.abs(np.sin(phi)))
    points = ScanPoints.from_polar(r, phi, SICK_LMS200.polar_covariances(r))
    for gate in (None, MahalanobisGate()):
        grouping = SplitMerge().groups(points, gate)
        ends = [(int(g.indices[0]), int(g.indices[-1])) for g in grouping.groups]
        assert ends == [(0, 45), (45, 135), (135, 225), (225, 315), (315, 360)]


@pytest.mark.parametrize("gate", [EuclideanGate(0.08), EuclideanGate(0.02, per_metre=0.01), MahalanobisGate(),
                                  MahalanobisGate(model_sigma=0.01), MahalanobisGate(familywise=False)])
def test_level_by_level_split_equals_the_stack(gate):
    """The batched split finds exactly the stack's split points, on simulated and noisy scans."""
    from probseg.evaluate.datasets import simulated_frames
    from probseg.segmenters import split_merge as sm

    scans = [f.scan for w in ("corridor", "office", "random_polygons") for f in simulated_frames(w, 3, seed=5)]
    for scan in scans:
        points = ScanPoints.from_scan(scan)
        cache = sm._Cache(points, gate.needs_variance)
        a, b = np.array([0, 10]), np.array([len(points) - 1, 40])
        np.testing.assert_array_equal(sm._split_levels(cache, gate, a[:1], b[:1]), sm._split_each(cache, gate, a[:1], b[:1]))
        np.testing.assert_array_equal(sm._split_levels(cache, gate, a[1:], b[1:]), sm._split_each(cache, gate, a[1:], b[1:]))
        for i in (slice(0, 1), slice(1, 2)):
            np.testing.assert_array_equal(sm._split_levels(cache, gate, a[i], b[i], True),
                                          sm._split_each(cache, gate, a[i], b[i], True))


def _compiled_cases():
    """Scans for the compiled-versus-numpy comparisons: simulated worlds and degenerate rings."""
    from probseg.evaluate.datasets import simulated_frames

    scans = [ScanPoints.from_scan(f.scan) for w in ("corridor", "office", "random_polygons", "hokuyo:corridor")
             for f in simulated_frames(w, 2, seed=7)]
    phi = np.deg2rad(np.arange(0.0, 361.0, 1.0))
    r = 3.0 / np.maximum(np.abs(np.cos(phi)), np.abs(np.sin(phi)))
    scans.append(ScanPoints.from_polar(r, phi, SICK_LMS200.polar_covariances(r)))  # coincident chord ends
    r2 = np.repeat(r[:120], 3)  # each point three times
    phi2 = np.repeat(phi[:120], 3)
    scans.append(ScanPoints.from_polar(r2, phi2, SICK_LMS200.polar_covariances(r2)))
    return scans


COMPILED_GATES = [EuclideanGate(0.08), EuclideanGate(0.02, per_metre=0.01), MahalanobisGate(),
                  MahalanobisGate(alpha=0.01, model_sigma=0.01), MahalanobisGate(familywise=False)]


@pytest.mark.parametrize("gate", COMPILED_GATES)
def test_compiled_split_and_merge_equal_the_numpy_paths(gate):
    """The numba kernels find exactly the numpy paths' vertices, split by split and for the whole loop."""
    from probseg import _compiled as compiled
    from probseg.segmenters import split_merge as sm

    assert compiled.kernels("split_merge") is not None, "numba is a dependency; the kernels must load"
    cases = _compiled_cases()
    loops = []
    for points in cases:
        cache = sm._Cache(points, gate.needs_variance)
        n = len(points)
        a, b = np.array([0, 10, 5]), np.array([n - 1, 40, 6])
        numpy_split = sm._split_levels if isinstance(gate, MahalanobisGate) else sm._split_each
        fast = sm._split_compiled(cache, gate, a, b)
        assert fast is not None
        np.testing.assert_array_equal(fast, numpy_split(cache, gate, a, b))
        fast = sm._split_compiled(cache, gate, a, b, True)  # the two-line test (Mahalanobis gates only)
        assert fast is not None
        np.testing.assert_array_equal(fast, numpy_split(cache, gate, a, b, True))
        vertices = sm._split_polyline(cache, gate, n)
        fast_merge = sm._merge_mne(cache, vertices)
        with compiled.numpy_paths():
            slow_merge = sm._merge_mne(sm._Cache(points, gate.needs_variance), vertices)
        np.testing.assert_array_equal(fast_merge[0], slow_merge[0])
        assert fast_merge[1] == slow_merge[1]
        loops.append(SplitMerge().polyline(points, gate))
    with compiled.numpy_paths():
        numpy_loops = [SplitMerge().polyline(points, gate) for points in cases]
    for (V, info), (V_numpy, info_numpy) in zip(loops, numpy_loops):
        np.testing.assert_array_equal(V, V_numpy)
        assert info == info_numpy


def test_compiled_split_defers_what_it_cannot_judge():
    """Zero variances (exact points, no model sigma) and other gates take the numpy path."""
    from dataclasses import dataclass

    from probseg import _compiled as compiled
    from probseg.segmenters import split_merge as sm

    phi = np.deg2rad(np.arange(0.0, 90.0, 1.0))
    r = 3.0 / np.maximum(np.abs(np.cos(phi)), np.abs(np.sin(phi)))
    exact = ScanPoints.from_polar(r, phi, np.zeros((r.size, 2, 2)))
    gate = MahalanobisGate(model_sigma=0.0)
    cache = sm._Cache(exact, True)
    a, b = np.array([0]), np.array([r.size - 1])
    assert sm._split_compiled(cache, gate, a, b) is None
    V, _ = SplitMerge().polyline(exact, gate)
    with compiled.numpy_paths():
        np.testing.assert_array_equal(V, SplitMerge().polyline(exact, gate)[0])

    @dataclass(frozen=True)
    class LoudGate(EuclideanGate):
        pass

    assert sm._split_compiled(cache, LoudGate(0.08), a, b) is None


def test_compiled_split_limits_equal_the_family_threshold():
    from probseg.segmenters import split_merge as sm

    for alpha, familywise in ((0.05, True), (0.001, True), (0.05, False)):
        table = sm._joint_limits(alpha, familywise, 1100)
        gate = MahalanobisGate(alpha=alpha, familywise=familywise)
        for L in (1, 2, 3, 17, 359, 1079, 1100):
            assert table[L] == sm._joint_threshold(gate, L)


def test_split_intervals_names_an_interval_outside_the_points():
    """The kernel would read past the arrays; the check names the interval instead (review of session 5)."""
    from probseg.errors import ShapeError

    r = np.full(4, 2.0)
    points = ScanPoints.from_polar(r, np.linspace(0.0, 0.3, 4), SICK_LMS200.polar_covariances(r))
    for gate in (EuclideanGate(0.05), MahalanobisGate()):
        for first, last in (([0], [5]), ([-1], [2]), ([2], [1]), ([0, 1], [3])):
            with pytest.raises(ShapeError, match="interval|first and last"):
                split_intervals(points, gate, first, last)
        assert split_intervals(points, gate, [0], [3]).size <= 2
