"""EM segmenter (thesis §5.5, §7.5): E and M steps, model management, Fig. 53."""

from __future__ import annotations

import numpy as np
import pytest

from probseg.errors import ConfigError, NonFiniteError, ShapeError
from probseg.gating import MahalanobisGate
from probseg.gaussian import ScanPoints
from probseg.geometry import Line, angle_difference
from probseg.scan import SICK_LMS200
from probseg.segmenters import get_segmenter
from probseg.segmenters.em import EM, INITS, em_expectations, em_fit, grid_lines

from scenes import DOOR, ROOM, ROOM_LINES, assert_runs_pure, covering_group, scan_points

GATES = [None, MahalanobisGate(alpha=0.05, model_sigma=0.01)]

# ---------------------------------------------------------------- Fig. 53


def fig53_points() -> np.ndarray:
    # Two 5-point groups on lines parallel to the x axis, 1 m apart; wide
    # enough (3 m) that their joint scatter is longest along x, as in the figure.
    x = np.linspace(1.0, 4.0, 5)
    return np.r_[np.column_stack((x, np.full(5, 1.0))), np.column_stack((x, np.full(5, 2.0)))]


def test_fig53_sigma_controls_speed_and_outcome():
    xy = fig53_points()
    start = np.array([[1.49, np.pi / 2]])  # 1 cm closer to the lower group than to the upper
    # conv_diff 1 mm: from so close to the midpoint the first steps of a large
    # sigma are shorter than the default 1 cm and would pass for convergence.
    fits = {s: em_fit(xy, start, s, conv_diff=0.001) for s in (0.02, 0.25, 0.45, 0.6)}
    for s, f in fits.items():
        assert f.converged and f.beta.size == 1
        assert np.all(np.abs(angle_difference(f.history[:, 0, 1], np.pi / 2)) < 1e-9)  # stays parallel
    # sigma 0.02: straight to the closer group; 0.25: the same group, but slower.
    assert abs(fits[0.02].beta[0] - 1.0) < 1e-6 and fits[0.02].iterations <= 3
    assert abs(fits[0.25].beta[0] - 1.0) < 0.01
    assert fits[0.25].iterations > 2 * fits[0.02].iterations
    steps = np.abs(np.diff(fits[0.25].history[:, 0, 0]))
    assert steps[0] < 0.01  # "advancing slower"
    # sigma > 0.4: converges to the line exactly between the groups.
    for s in (0.45, 0.6):
        assert abs(fits[s].beta[0] - 1.5) < 0.002


# ---------------------------------------------------------------- E and M steps


def test_e_step_is_eq63_and_sums_to_one(rng):
    xy = rng.uniform(-3, 3, size=(50, 2))
    theta = np.array([0.3, -1.2, 2.0])
    alpha = np.column_stack((np.cos(theta), np.sin(theta)))
    beta = np.array([0.5, 1.0, -0.2])
    E, Ep = em_expectations(xy, alpha, beta, 0.1**2, 8.1)
    assert np.allclose(E.sum(axis=1) + Ep, 1.0)
    # Eq. 63 as printed: exp(-d^2 / 2 sigma^2) over exp(-0.5 ln(z_max^2 / 2 pi sigma^2)) + sum.
    d = xy @ alpha.T - beta
    num = np.exp(-0.5 * d**2 / 0.01)
    phantom = np.exp(-0.5 * np.log(8.1**2 / (2 * np.pi * 0.01)))
    assert np.allclose(E, num / (phantom + num.sum(axis=1, keepdims=True)))
    # Per-point variances equal to sigma^2 reproduce the common-sigma run.
    cov = np.tile(np.eye(2) * 0.1**2, (50, 1, 1))
    a = em_fit(xy, np.column_stack((beta, theta)), 0.1, max_iterations=3)
    b = em_fit(xy, np.column_stack((beta, theta)), 0.7, cov=cov, max_iterations=3)
    assert np.allclose(a.beta, b.beta) and np.allclose(a.alpha, b.alpha)


def test_m_step_is_the_smallest_eigenvector_of_the_weighted_scatter(rng):
    t = rng.uniform(-2, 2, 40)
    xy = np.column_stack((t, 0.4 * t + 1.0)) + rng.normal(0, 0.03, (40, 2))
    xy = np.r_[xy, rng.uniform(-3, 3, (15, 2))]  # clutter with small weights
    lines0 = np.array([[0.8, 1.9], [2.0, 0.1]])
    f = em_fit(xy, lines0, 0.1, max_iterations=1, equ_diff=1e-9, equ_angle=1e-9)
    alpha0 = np.column_stack((np.cos(lines0[:, 1]), np.sin(lines0[:, 1])))
    E, _ = em_expectations(xy, alpha0, lines0[:, 0], 0.01, 8.1)
    for j in range(2):
        w = E[:, j]
        m = w @ xy / w.sum()
        A = (w[:, None] * (xy - m)).T @ (xy - m)
        _, vec = np.linalg.eigh(A)
        n = vec[:, 0] * np.sign(vec[:, 0] @ alpha0[j])
        assert np.allclose(f.alpha[j], n, atol=1e-9)
        assert f.beta[j] == pytest.approx(n @ m, abs=1e-9)  # eq. 71, corrected
        # It minimises the weighted squared residuals (eq. 65) over all lines.
        cost = lambda a, b: w @ (xy @ a - b) ** 2  # noqa: E731
        for dt in (-0.01, 0.01):
            a2 = np.array([np.cos(np.arctan2(n[1], n[0]) + dt), np.sin(np.arctan2(n[1], n[0]) + dt)])
            assert cost(n, n @ m) < cost(a2, a2 @ m)
        assert cost(n, n @ m) < cost(n, n @ m + 0.01)


def test_zero_vectors_and_duplicates_are_dropped():
    xy = fig53_points()
    f = em_fit(xy, np.array([[1.0, np.pi / 2], [1.0, np.pi / 2], [7.0, 0.0]]), 0.02)
    assert f.dropped_zero == 1  # x = 7 is 3 m from every point: all responsibilities underflow
    assert f.dropped_equal == 1
    assert f.beta.size == 1 and abs(f.beta[0] - 1.0) < 1e-9
    assert np.all(np.isnan(f.history[1:, 2]))
    with pytest.raises(ShapeError):
        em_fit(np.zeros((3, 3)), [[1.0, 0.0]])
    with pytest.raises(NonFiniteError):
        em_fit(np.array([[np.nan, 0.0]]), [[1.0, 0.0]])
    with pytest.raises(NonFiniteError):
        em_fit(xy, [[np.inf, 0.0]])
    with pytest.raises(ConfigError):
        em_fit(xy, [[1.0, 0.0]], sigma=0.0)


def test_grid_models_of_table5():
    for kind, count in (("grid_big", 17), ("grid_medium", 13), ("grid_small", 7)):
        g = grid_lines(kind)
        assert g.shape == (count, 2)
        thetas = set(np.round(g[:, 1], 9))
        assert thetas == set(np.round([np.pi / 2, np.pi / 4, 0.0, -np.pi / 4], 9))
    with pytest.raises(ConfigError):
        grid_lines("grid_huge")
    assert EM().init == "grid_medium"  # §8.1


# ---------------------------------------------------------------- the segmenter


@pytest.mark.parametrize("gate", GATES)
@pytest.mark.parametrize("init", INITS)
def test_em_recovers_room_walls(init, gate):
    # EM is a randomised local search: judge it over several scans. The long
    # walls must always be found, the 22-point box face in most scans.
    box_found = 0
    n_scans = 6
    for seed in range(n_scans):
        pts, wid = scan_points(ROOM, np.random.default_rng(seed))
        g = EM(init=init).groups(pts, gate, rng=seed)
        d = g.diagnostics
        firsts = [int(x.indices[0]) for x in g.groups]
        assert firsts == sorted(firsts)
        assert_runs_pure(g, pts, wid)
        for wall in (0, 1, 2):
            grp = covering_group(g, pts.indices[wid == wall])
            assert grp is not None, (init, seed, wall)
            truth = ROOM_LINES[wall]
            assert abs(grp.line.rho - truth.rho) < 0.01
            assert abs(angle_difference(grp.line.theta, truth.theta)) < 0.01
            if gate is not None:
                assert np.all(grp.line.std > 0)
        box = covering_group(g, pts.indices[wid == 6])
        if box is not None:
            box_found += 1
            # Its EM line is looser than the walls' (a 1 cm convergence
            # threshold on a 0.6 m face; postprocessing refits), but it is the face.
            assert abs(box.line.rho - 3.0) < 0.1 and abs(angle_difference(box.line.theta, 0.0)) < 0.15
        # One point, one line: EM assigns by maximum responsibility.
        allidx = np.concatenate([x.indices for x in g.groups])
        assert allidx.size == np.unique(allidx).size
        assert d["n_unassigned"] == len(pts) - allidx.size
        assert d["stopped_by"] in ("phantom_mean", "phantom_maxima", "max_iterations", "max_convergences")
        assert d["convergences"] == len(d["ep_mean"]) >= 1
        assert d["responsibilities"].shape == (len(pts), d["lines"].shape[0])
        assert np.allclose(d["responsibilities"].sum(axis=1) + d["phantom"], 1.0)
    assert box_found >= n_scans - 1, box_found


@pytest.mark.parametrize("gate", GATES)
def test_em_door_gap_and_corner(gate):
    pts, wid = scan_points(DOOR, np.random.default_rng(3))
    g = EM().groups(pts, gate, rng=1)
    assert_runs_pure(g, pts, wid)
    right = covering_group(g, pts.indices[wid == 0])
    far = covering_group(g, pts.indices[(wid == 1) | (wid == 2)])
    assert right is not None and far is not None and right is not far
    assert abs(far.line.rho - 4.2) < 0.01 and abs(angle_difference(far.line.theta, 0.0)) < 0.005


def test_em_is_deterministic_per_seed():
    pts, _ = scan_points(ROOM, np.random.default_rng(2))
    seg = EM(init="random")
    a = seg.groups(pts, rng=11)
    b = seg.groups(pts, rng=np.random.default_rng(11))
    assert len(a.groups) == len(b.groups)
    for ga, gb in zip(a.groups, b.groups):
        assert np.array_equal(ga.indices, gb.indices)
        assert ga.line.rho == gb.line.rho and ga.line.theta == gb.line.theta
    assert a.diagnostics["iterations"] == b.diagnostics["iterations"]


def test_warm_start_from_the_previous_scan():
    pts1, _ = scan_points(ROOM, np.random.default_rng(4))
    pts2, wid2 = scan_points(ROOM, np.random.default_rng(5), shift=(0.05, -0.03))
    seg = EM()
    first = seg.groups(pts1, rng=0)
    warm = seg.with_warm_start(first)
    assert warm.init_lines is not None and len(warm.init_lines) == len(first.groups)
    g = warm.groups(pts2, rng=0)
    assert g.diagnostics["n_initial_lines"] == len(first.groups)
    cold = seg.groups(pts2, rng=0)
    assert g.diagnostics["iterations"] <= cold.diagnostics["iterations"]
    for wall in (0, 1, 2, 6):
        assert covering_group(g, pts2.indices[wid2 == wall]) is not None
    assert EM(init_lines=[Line.from_params(3.0, 0.0)]).init_lines[0].rho == 3.0
    with pytest.raises(ConfigError):
        EM(init_lines=[(3.0, 0.0)])


def test_exit_conditions_and_model_management():
    pts, _ = scan_points(ROOM, np.random.default_rng(6))
    # Quality thresholds off: only the iteration and convergence limits stop EM.
    g = EM(max_ep_mean=0.0, max_ep_maxima=0, max_iterations=15, max_convergences=50).groups(pts, rng=0)
    d = g.diagnostics
    assert d["stopped_by"] == "max_iterations" and d["iterations"] >= 15
    assert d["lines_added"] == 3 * (d["convergences"] - 1) + d["run_lines_added"]
    g = EM(max_ep_mean=0.0, max_ep_maxima=0, max_iterations=1000, max_convergences=2).groups(pts, rng=0)
    assert g.diagnostics["stopped_by"] == "max_convergences" and g.diagnostics["convergences"] == 2
    g = EM(max_ep_mean=0.0, max_ep_maxima=0, max_iterations=1000, max_convergences=1000,
           iteration_cap=4).groups(pts, rng=0)
    assert g.diagnostics["stopped_by"] == "iteration_cap" and g.diagnostics["iterations"] <= 4
    # The medium grid has lines outside the room: zero vectors, dropped at once.
    d = EM().groups(pts, rng=0).diagnostics
    assert d["dropped_zero"] >= 1 and d["dropped_min_voted"] >= 1
    assert d["n_initial_lines"] == 13


# ---------------------------------------------------------------- degenerate inputs


@pytest.mark.parametrize("n", [0, 1, 2, 4])
@pytest.mark.parametrize("init", ["grid_medium", "random"])
def test_too_few_points_give_empty_grouping(n, init):
    r = np.linspace(1.0, 2.0, n)
    a = np.linspace(-0.5, 0.5, n)
    pts = ScanPoints.from_polar(r, a, SICK_LMS200.polar_covariances(r))
    for gate in GATES:
        g = EM(init=init).groups(pts, gate, rng=0)
        assert g.groups == ()
        assert g.diagnostics["n_unassigned"] == n


@pytest.mark.parametrize("init", ["grid_medium", "random"])
def test_one_spot_collinear_and_duplicates(init):
    r = np.full(12, 2.0)
    pts = ScanPoints.from_polar(r, np.zeros(12), SICK_LMS200.polar_covariances(r))
    for gate in GATES:
        g = EM(init=init).groups(pts, gate, rng=0)
        assert g.groups == ()
        assert g.diagnostics["n_unassigned"] == 12
    x = np.repeat(np.linspace(1.0, 3.0, 15), 2)  # every point twice
    y = np.full_like(x, 1.23)
    r, a = np.hypot(x, y), np.arctan2(y, x)
    order = np.argsort(a, kind="stable")
    pts = ScanPoints.from_polar(r[order], a[order], SICK_LMS200.polar_covariances(r[order]))
    for gate in GATES:
        g = EM(init=init).groups(pts, gate, rng=0)
        grp = covering_group(g, pts.indices, 1.0)
        assert grp is not None, g.diagnostics["stopped_by"]
        assert abs(grp.line.rho - 1.23) < 1e-6 and abs(angle_difference(grp.line.theta, np.pi / 2)) < 1e-6


def test_range_relative_gate():
    from probseg.gating import EuclideanGate

    pts, wid = scan_points(ROOM, np.random.default_rng(9))
    g = EM().groups(pts, EuclideanGate(threshold=0.01, per_metre=0.01), rng=0)
    assert_runs_pure(g, pts, wid)
    for wall in (0, 1, 2):
        assert covering_group(g, pts.indices[wid == wall]) is not None


def test_config_and_registry():
    for bad in (dict(init="sys"), dict(sigma=0.0), dict(max_iterations=0), dict(min_points=1),
                dict(pair_span=0), dict(min_responsibility=1.5), dict(max_distance=-1.0)):
        with pytest.raises(ConfigError):
            EM(**bad)
    seg = get_segmenter("em", sigma=0.05)
    assert isinstance(seg, EM) and seg.name == "em" and seg.filters_outliers
    from probseg.segmenters import Segmenter

    assert isinstance(seg, Segmenter)
    assert seg.default_gate().threshold == pytest.approx(0.15)


def test_mahalanobis_modes_and_thesis_sampling():
    pts, wid = scan_points(ROOM, np.random.default_rng(8))
    gate = MahalanobisGate(alpha=0.05, model_sigma=0.01)
    g = EM().groups(pts, gate, rng=0)
    assert g.diagnostics["final_iterations"] >= 1  # the per-point-variance stage ran
    assert EM().groups(pts, rng=0).diagnostics["final_iterations"] == 0
    # Per-point variances throughout (no sigma floor) still find the long walls.
    g = EM(sigma_floor=False).groups(pts, gate, rng=0)
    assert g.diagnostics["final_iterations"] == 0
    for wall in (0, 1, 2):
        assert covering_group(g, pts.indices[wid == wall]) is not None
    # The thesis's sampling (any two points, from all points) runs and is deterministic.
    seg = EM(pair_span=None, seed_from_phantom=False, init="random")
    a, b = seg.groups(pts, rng=3), seg.groups(pts, rng=3)
    assert [x.indices.tolist() for x in a.groups] == [x.indices.tolist() for x in b.groups]
    assert_runs_pure(a, pts, wid)


def test_em_fit_edge_cases():
    xy = fig53_points()
    f = em_fit(xy, np.zeros((0, 2)))
    assert f.converged and f.iterations == 0 and f.responsibilities.shape == (10, 0)
    assert np.allclose(f.phantom, 1.0)
    f = em_fit(xy, [Line.from_params(1.0, np.pi / 2)], 0.02, max_iterations=1, conv_diff=1e-12)
    assert f.iterations == 1 and f.history.shape == (2, 1, 2)
    assert isinstance(f.lines[0], Line) and f.lines[0].rho == pytest.approx(1.0)
    # A model line through a single point keeps its direction (no scatter to orient it).
    f = em_fit(np.array([[2.0, 0.0]]), [[2.0, 0.3]], 0.02, max_iterations=3)
    assert np.arctan2(f.alpha[0, 1], f.alpha[0, 0]) == pytest.approx(0.3)
    assert f.beta[0] == pytest.approx(2.0 * np.cos(0.3))


def test_em_and_hough_defaults_reach_long_range_walls():
    """Defaults follow the data, not the SICK's 8.1 m: a wall 15 m away is found."""
    from probseg.scan import HOKUYO_UTM30LX
    from probseg.segmenters.hough import HoughRevote

    a = np.deg2rad(np.linspace(-20, 20, 161))
    r = 15.0 / np.cos(a) + np.random.default_rng(0).normal(0, 0.01, a.size)
    pts = ScanPoints.from_polar(r, a, HOKUYO_UTM30LX.polar_covariances(r))
    for segmenter in (EM(), HoughRevote()):
        g = segmenter.groups(pts, rng=np.random.default_rng(1))
        biggest = max(g.groups, key=len)
        assert len(biggest) >= 0.9 * a.size, type(segmenter).__name__


def test_the_fast_exp_gives_numpys_values_bit_for_bit_and_no_subnormals():
    from probseg.segmenters.em import _exp_in_place

    # Across the fast range, the subnormal band (-745 to -708) and exact zeros.
    x = np.concatenate((np.linspace(-800.0, 5.0, 200_001), [-np.inf, -1e300, -700.0, -745.13, -745.14]))
    y = x.copy()
    _exp_in_place(y)
    expected = np.exp(x)
    expected[expected < np.finfo(np.float64).tiny] = 0.0
    np.testing.assert_array_equal(y, expected)
    assert np.count_nonzero((x > -745.0) & (x < -708.5)) > 1000
    assert not np.any((y > 0) & (y < np.finfo(np.float64).tiny))
    z = np.array([-1.0, 0.0, 2.0])  # nothing below the fast range
    np.testing.assert_array_equal(_exp_in_place(z.copy()), np.exp(z))


def test_the_phantom_mean_test_keeps_its_count_of_points_on_larger_scans():
    # §8.1's 0.04 was set for 361 beams (about 14 unexplained points). On a
    # 1081-beam scan the default stops below 0.04 * 361 / N; the thesis's
    # rule (ep_mean_points=None) stops earlier, at a model that leaves more
    # points to the phantom.
    from probseg.evaluate.datasets import simulated_frames

    with pytest.raises(ConfigError, match="ep_mean_points"):
        EM(ep_mean_points=0)
    with pytest.raises(ConfigError, match="ep_mean_points"):
        EM(ep_mean_points=True)
    earlier = 0
    for frame in simulated_frames("hokuyo:corridor", 6, seed=3):
        pts = ScanPoints.from_scan(frame.scan)
        limit = 0.04 * 361 / len(pts)
        d = EM().groups(pts, rng=np.random.default_rng(0)).diagnostics
        if d["stopped_by"] == "phantom_mean":
            assert d["ep_mean"][-1] < limit
        t = EM(ep_mean_points=None).groups(pts, rng=np.random.default_rng(0)).diagnostics
        earlier += t["stopped_by"] == "phantom_mean" and t["ep_mean"][-1] >= limit
    assert earlier >= 1
    # A 361-beam scan is judged as before.
    pts, _ = scan_points(ROOM, np.random.default_rng(0))
    assert len(pts) <= 361
    a = EM().groups(pts, rng=1).diagnostics
    b = EM(ep_mean_points=None).groups(pts, rng=1).diagnostics
    assert a["stopped_by"] == b["stopped_by"] and a["ep_mean"] == b["ep_mean"]


def test_m_step_direction_is_translation_invariant_when_one_point_carries_the_weight():
    """The scatter comes from centred points: far from the origin, raw moments would leave rounding noise."""
    from probseg.segmenters.em import _m_step

    rng = np.random.default_rng(4)
    xy = np.column_stack((np.linspace(0.0, 1.0, 12), 0.3 * np.linspace(0.0, 1.0, 12))) + rng.normal(0, 1e-3, (12, 2))
    W = np.full((12, 1), 1e-9)
    W[5, 0] = 1.0  # one point carries nearly all the weight; the others still define the direction
    alpha_old = np.array([[0.0, 1.0]])
    a0, b0, _ = _m_step(xy, W, alpha_old)
    for shift in (1e3, 1e5):
        a1, b1, _ = _m_step(xy + shift, W, alpha_old)
        np.testing.assert_allclose(a1, a0, atol=1e-6)
        np.testing.assert_allclose(b1 - shift * (a1[0, 0] + a1[0, 1]), b0, atol=1e-6)


@pytest.mark.parametrize("with_cov", [False, True])
def test_compiled_em_passes_equal_the_numpy_passes(with_cov):
    from probseg import _compiled
    from probseg.segmenters.em import em_fit

    assert _compiled.kernels("em") is not None, "numba is a dependency; the kernels must load"
    rng = np.random.default_rng(6)
    t = rng.uniform(0.0, 1.0, 150)
    walls = np.column_stack((np.where(t < 0.5, -2.0 + 6.0 * t, 1.0), np.where(t < 0.5, 3.0, 3.0 - 8.0 * (t - 0.5))))
    xy = np.vstack((walls + rng.normal(0, 0.01, walls.shape), rng.uniform(-3, 3, (30, 2)) + [0, 3]))
    cov = np.tile(np.eye(2) * 1e-4, (len(xy), 1, 1)) if with_cov else None
    starts = [np.array([[3.0, 1.5], [1.0, 0.0]]), np.array([[2.5, 1.4], [2.6, 1.45], [8.0, 0.0], [0.5, 0.1]]),
              np.array([[40.0, 1.0]])]  # near-duplicates, a line far from everything
    for lines in starts:
        for iterations in (1, 3, 50):
            a = em_fit(xy, lines, cov=cov, model_sigma=0.01, sigma_floor=0.005, max_iterations=iterations)
            with _compiled.numpy_paths():
                b = em_fit(xy, lines, cov=cov, model_sigma=0.01, sigma_floor=0.005, max_iterations=iterations)
            assert (a.iterations, a.converged, a.dropped_zero, a.dropped_equal) == \
                (b.iterations, b.converged, b.dropped_zero, b.dropped_equal)
            np.testing.assert_allclose(a.beta, b.beta, rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(a.alpha, b.alpha, rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(a.responsibilities, b.responsibilities, rtol=1e-8, atol=1e-14)
            np.testing.assert_allclose(a.phantom, b.phantom, rtol=1e-8, atol=1e-14)
            np.testing.assert_allclose(a.history, b.history, rtol=1e-10, atol=1e-12)


def _labelling_score(logp, labels, switch_cost):
    return logp[np.arange(labels.size), labels].sum() - switch_cost * np.count_nonzero(np.diff(labels))


@pytest.mark.parametrize("compiled", [True, False])
def test_run_labels_is_the_most_likely_labelling(compiled):
    """The Viterbi path scores as well as the best of all labellings, found by brute force."""
    import itertools

    from probseg import _compiled
    from probseg.segmenters.em import run_labels

    rng = np.random.default_rng(11)
    for trial in range(30):
        n, J = int(rng.integers(1, 7)), int(rng.integers(1, 3))
        P = rng.random((n, J + 1)) ** 3
        P[rng.random(P.shape) < 0.2] = 0.0  # underflowed densities: ties at the floor
        P[:, -1] += 1e-3
        P /= P.sum(axis=1, keepdims=True)
        E, Ep = P[:, :J], P[:, J]
        cost = float(rng.choice([0.0, 0.5, 3.0, 50.0]))
        if compiled:
            labels = run_labels(E, Ep, cost)
        else:
            with _compiled.numpy_paths():
                labels = run_labels(E, Ep, cost)
        logp = np.log(np.maximum(P, np.finfo(float).tiny))
        as_columns = np.where(labels < 0, J, labels)
        best = max(_labelling_score(logp, np.array(c), cost) for c in itertools.product(range(J + 1), repeat=n))
        assert _labelling_score(logp, as_columns, cost) == pytest.approx(best, rel=1e-12, abs=1e-9)
        assert labels.dtype == np.intp and labels.min() >= -1 and labels.max() < J


def test_run_labels_compiled_equals_numpy_and_zero_cost_is_per_point():
    from probseg import _compiled
    from probseg.segmenters.em import _point_labels, run_labels

    rng = np.random.default_rng(5)
    P = rng.random((300, 9)) ** 4
    P[rng.random(P.shape) < 0.5] = 0.0
    P[:, -1] += 1e-4
    P /= P.sum(axis=1, keepdims=True)
    E, Ep = P[:, :-1], P[:, -1]
    for cost in (0.0, 1.0, 3.0, 10.0):
        a = run_labels(E, Ep, cost)
        with _compiled.numpy_paths():
            b = run_labels(E, Ep, cost)
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(run_labels(E, Ep, 0.0), _point_labels(E, Ep))
    assert run_labels(np.zeros((0, 3)), np.zeros(0), 3.0).shape == (0,)
    # A higher cost never makes more changes of model.
    changes = [np.count_nonzero(np.diff(run_labels(E, Ep, c))) for c in (0.0, 1.0, 3.0, 10.0)]
    assert changes == sorted(changes, reverse=True) and changes[-1] < changes[0]


def test_the_reading_by_runs_keeps_a_wall_whole_where_a_line_crosses_it():
    """Per point, a line crossing a wall takes the wall's points near the crossing; by runs it takes none."""
    from probseg.segmenters.em import _point_labels, _short_runs, run_labels

    rng = np.random.default_rng(0)
    x = np.linspace(0.0, 1.0, 12)
    xy = np.column_stack((x, 3.0 + rng.normal(0.0, 0.015, x.size)))  # a 1 m wall of 12 points at y = 3
    wall = (3.0, np.pi / 2)
    t = np.pi / 2 + np.deg2rad(10.0)  # a neighbour's line, 10° to the wall, crossing it at (0.5, 3)
    crossing = (0.5 * np.cos(t) + 3.0 * np.sin(t), t)
    alpha = np.array([[np.cos(t), np.sin(t)] for _, t in (wall, crossing)])
    beta = np.array([wall[0], crossing[0]])
    E, Ep = em_expectations(xy, alpha, beta, 0.02**2, 8.1)
    per_point = _point_labels(E, Ep)
    assert np.count_nonzero(per_point == 1) >= 1  # the crossing line wins a point of the wall
    assert np.count_nonzero(np.diff(per_point)) >= 2  # and cuts it in two
    by_runs = run_labels(E, Ep, 3.0)
    np.testing.assert_array_equal(by_runs, np.zeros(12, dtype=np.intp))
    assert not _short_runs(by_runs, 5).any()
    np.testing.assert_array_equal(_short_runs(np.array([0, 0, 1, 1, 1, 0, -1, -1]), 3),
                                  [True, True, False, False, False, True, False, False])


def _points_of(xy):
    r = np.hypot(xy[:, 0], xy[:, 1])
    return ScanPoints.from_polar(r, np.arctan2(xy[:, 1], xy[:, 0]), SICK_LMS200.polar_covariances(r))


def test_unexplained_lines_follow_the_walls_of_each_stretch():
    """Unexplained stretches are cut at their corners (§5.2's split): one TLS line per wall piece."""
    from probseg.gating import EuclideanGate
    from probseg.segmenters.em import _split_pieces, _unexplained_lines

    rng = np.random.default_rng(3)
    a = np.column_stack((np.full(10, 2.0), np.linspace(-1.0, 0.0, 10)))   # x = 2
    b = np.column_stack((np.linspace(2.0, 1.0, 10)[1:], np.zeros(9)))     # y = 0, on from the corner
    c = np.column_stack((np.linspace(-1.0, 1.0, 20), np.full(20, 3.0)))   # y = 3, explained
    xy = np.vstack((a, b, c)) + rng.normal(0.0, 0.002, (39, 2))
    points = _points_of(xy)
    gate = EuclideanGate(0.06)
    free = np.zeros(39, dtype=bool)
    free[:19] = True  # the corner a-b
    free[25:29] = True  # a stretch of 4: below min_points
    lo, hi = _split_pieces(points, free, gate, 5)
    assert lo.size == 2 and lo[0] == 0 and hi[-1] == 18 and abs(int(hi[0]) - 9) <= 1 and lo[1] == hi[0]
    lines = _unexplained_lines(points, free, gate, 5)
    assert lines.shape == (2, 2)
    for (rho, theta), (rho_true, theta_true) in zip(lines, ((2.0, 0.0), (0.0, np.pi / 2))):
        line, truth = Line.from_params(rho, theta), Line.from_params(rho_true, theta_true)
        assert abs(angle_difference(line.theta, truth.theta)) < np.deg2rad(2.0) or \
            abs(angle_difference(line.theta, truth.theta + np.pi)) < np.deg2rad(2.0)
        assert abs(abs(line.rho) - abs(truth.rho)) < 0.02
    # Nothing unexplained, or all at one spot: no line.
    assert _unexplained_lines(points, np.zeros(39, dtype=bool), gate, 5).shape == (0, 2)
    assert _unexplained_lines(_points_of(np.ones((8, 2))), np.ones(8, dtype=bool), gate, 5).shape == (0, 2)


@pytest.mark.parametrize("bad", [0, 1, 7, None, "yes"])
def test_seed_runs_is_a_switch(bad):
    with pytest.raises(ConfigError, match="seed_runs"):
        EM(seed_runs=bad)


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf"), True, "3"])
def test_switch_cost_must_be_a_finite_number_of_at_least_zero(bad):
    with pytest.raises(ConfigError, match="switch_cost"):
        EM(switch_cost=bad)


def test_run_seeds_and_the_reading_by_runs_find_the_walls_the_thesis_misses():
    """On many-walled random polygons the defaults find far more walls than the thesis's EM, with fewer false segments."""
    from probseg.evaluate import truth_metrics
    from probseg.evaluate.datasets import simulated_frames
    from probseg.pipeline import segment

    thesis = dict(seed_runs=False, switch_cost=None, covered_share=0.8)
    found, false, extracted = {"thesis": 0, "default": 0}, {"thesis": 0, "default": 0}, {"thesis": 0, "default": 0}
    walls = 0
    for frame in simulated_frames("random_polygons", 12, seed=8):
        for name, params in (("thesis", thesis), ("default", {})):
            result = segment(frame.scan, "em", rng=np.random.default_rng(0), **params)
            m = truth_metrics(result.segments, frame.truth.segments, min_length=0.5, min_hits=10,
                              covariance_alpha=0.0027)
            found[name] += m.n_detected
            false[name] += m.n_false
            extracted[name] += m.n_extracted
        walls += m.n_truth
    assert walls > 50
    assert found["default"] > found["thesis"] + 0.3 * walls, (found, walls)
    assert false["default"] / extracted["default"] < false["thesis"] / extracted["thesis"], (false, extracted)
