"""Hough segmenters (thesis §5.4, §7.4): accumulator, revoting, neighbourship."""

from __future__ import annotations

import numpy as np
import pytest

from probseg.errors import ConfigError, ShapeError
from probseg.gating import EuclideanGate, MahalanobisGate
from probseg.gaussian import ScanPoints
from probseg.geometry import angle_difference
from probseg.scan import SICK_LMS200
from probseg.segmenters import get_segmenter
from probseg.segmenters.hough import HoughNeighbour, HoughRevote, hough_accumulator, hough_grid

from scenes import (DOOR, ROOM, ROOM_LINES, assert_runs_pure, covering_group, scan_points, wall_box_wall,
                    wall_points)

# ---------------------------------------------------------------- checks


def assert_sorted_groups(grouping) -> None:
    firsts = [int(g.indices[0]) for g in grouping.groups]
    assert firsts == sorted(firsts)
    for g in grouping.groups:
        assert np.all(np.diff(g.indices) > 0)


GATES = [None, MahalanobisGate(alpha=0.05, model_sigma=0.01)]

# ---------------------------------------------------------------- accumulator


def test_accumulator_matches_thesis_dimensions():
    # §7.4.1: delta_rho 0.1 m, delta_theta 2°, rho in [-8.1, 8.1] -> 162 x 90.
    xy = np.array([[1.03, 0.0], [1.03, 2.02], [-0.5, 3.33]])
    acc, rho, theta = hough_accumulator(xy, 0.1, np.deg2rad(2.0), 8.1)
    assert acc.shape == (162, 90)
    assert rho.shape == (162,) and theta.shape == (90,)
    assert rho[0] == pytest.approx(-8.05) and rho[-1] == pytest.approx(8.05)
    assert theta[-1] == pytest.approx(np.pi / 2) and theta[0] == pytest.approx(-np.pi / 2 + np.deg2rad(2.0))
    assert acc.sum() == 3 * 90  # one vote per (point, theta)
    assert np.all(acc.sum(axis=0) == 3)
    k0 = int(np.argmin(np.abs(theta)))  # theta = 0: rho = x
    assert theta[k0] == pytest.approx(0.0, abs=1e-12)
    assert acc[int(np.argmin(np.abs(rho - 1.05))), k0] == 2
    k90 = 89  # theta = pi/2: rho = y
    assert acc[int(np.argmin(np.abs(rho - 2.05))), k90] == 1
    assert acc[int(np.argmin(np.abs(rho - 3.35))), k90] == 1


def test_accumulator_peak_is_the_line_of_collinear_points():
    t = np.linspace(-2.0, 2.0, 40)
    theta0, rho0 = 0.3, 2.53
    xy = rho0 * np.array([np.cos(theta0), np.sin(theta0)]) + t[:, None] * np.array([-np.sin(theta0), np.cos(theta0)])
    acc, rho, theta = hough_accumulator(xy, 0.05, np.deg2rad(1.0), 8.1)
    r, k = np.unravel_index(np.argmax(acc), acc.shape)
    assert acc[r, k] >= 38
    assert abs(theta[k] - theta0) <= np.deg2rad(1.0)
    assert abs(rho[r] - rho0) <= 0.05


def test_accumulator_drops_votes_beyond_r_max_and_checks_input():
    acc, _, _ = hough_accumulator(np.array([[10.0, 0.0]]), 0.1, np.deg2rad(2.0), 8.1)
    assert 0 < acc.sum() < 90
    with pytest.raises(ConfigError):
        hough_accumulator(np.zeros((3, 2)), 0.0, 0.1, 8.1)
    with pytest.raises(ShapeError):
        hough_accumulator(np.zeros((3, 3)), 0.1, 0.1, 8.1)
    g = hough_grid(0.1, np.deg2rad(7.0), 8.1)  # 180/7 is not whole: the step is rounded
    assert g.theta_step == pytest.approx(np.pi / 26)


# ---------------------------------------------------------------- revoting


def visible_pieces(pts: ScanPoints, wid: np.ndarray, wall: int, max_gap: int = 3) -> list[np.ndarray]:
    """The wall's beams, cut where another object hides it (beam steps above ``max_gap``)."""
    beams = wall_points(pts, wid, wall)
    return np.split(beams, np.flatnonzero(np.diff(beams) > max_gap) + 1)


@pytest.mark.parametrize("connected", [True, False])
@pytest.mark.parametrize("gate", GATES)
@pytest.mark.parametrize("theta_deg", [6.0, 2.0])
def test_revote_recovers_room_walls(gate, theta_deg, connected):
    """The thesis's rule takes a wall across the box's shadow in one group; the run rule one group per piece."""
    pts, wid = scan_points(ROOM, np.random.default_rng(1))
    g = HoughRevote(theta_step=np.deg2rad(theta_deg), connected=connected).groups(pts, gate)
    assert_sorted_groups(g)
    assert_runs_pure(g, pts, wid)
    for wall, truth in ROOM_LINES.items():
        pieces = visible_pieces(pts, wid, wall) if connected else [wall_points(pts, wid, wall)]
        for piece in pieces:
            grp = covering_group(g, piece)
            assert grp is not None, wall
            # 2 cm and 1° for a wall; a short piece (12 points behind the box) within 3σ of its own fit.
            s = grp.line.std
            assert abs(grp.line.rho - truth.rho) < max(0.02, 3 * s[0])
            assert abs(angle_difference(grp.line.theta, truth.theta)) < max(np.deg2rad(1.0), 3 * s[1])
            if gate is not None:  # the refitted line's covariance covers the truth
                assert abs(grp.line.rho - truth.rho) <= 3 * s[0]
                assert abs(angle_difference(grp.line.theta, truth.theta)) <= 3 * s[1]
            if connected:  # a group is one stretch of the scan, with at most single points left out
                assert np.diff(pts.positions_of(grp.indices)).max() <= (2 if gate is not None else 1)
    # The far wall is seen on both sides of the box.
    assert len(visible_pieces(pts, wid, 1)) == 2
    # Revoting removes points: no point in two groups.
    allidx = np.concatenate([gr.indices for gr in g.groups])
    assert allidx.size == np.unique(allidx).size
    assert g.diagnostics["n_unassigned"] == len(pts) - allidx.size


def test_revote_thesis_mode_and_vote_bookkeeping():
    pts, _ = scan_points(ROOM, np.random.default_rng(2))
    seg = HoughRevote(theta_step=np.deg2rad(2.0), refits=0, r_max=8.1)
    g = seg.groups(pts)
    grid = hough_grid(seg.rho_step, seg.theta_step, seg.r_max)
    m = g.diagnostics["maxima"]
    assert g.diagnostics["accumulator"].shape == (162, 90)
    assert len(m["votes"]) == len(g.groups) >= 4
    # The accumulator only loses votes, so the maxima never increase.
    assert np.all(np.diff(m["votes"]) <= 0)
    assert np.all(m["votes"] >= seg.min_points)
    # Eq. 81: each pass votes once per remaining point and theta.
    sizes = m["n_points"]
    assert sorted(sizes) == sorted(len(gr) for gr in g.groups)
    remaining = len(pts) - np.concatenate([[0], np.cumsum(sizes)])
    assert g.diagnostics["n_votes"] == 90 * remaining.sum()
    # Without refits each group is the cell's line and its points lie within delta_rho / 2.
    for grp in g.groups:
        rho, theta, _ = grp.line.to_thesis()
        assert np.any(np.isclose(grid.rho_centres, rho)) and np.any(np.isclose(grid.thetas, theta))
        d = grp.line.residual(pts.xy[pts.positions_of(grp.indices)])
        assert np.all(np.abs(d) <= seg.rho_step / 2 + 1e-12)
        assert np.allclose(grp.line.cov, np.diag([0.1**2 / 12, grid.theta_step**2 / 12]))


@pytest.mark.parametrize("gate", GATES)
def test_revote_door_gap_and_corner(gate):
    pts, wid = scan_points(DOOR, np.random.default_rng(3))
    g = HoughRevote().groups(pts, gate)
    assert_runs_pure(g, pts, wid)
    right = covering_group(g, wall_points(pts, wid, 0))
    far = covering_group(g, np.concatenate([wall_points(pts, wid, 1), wall_points(pts, wid, 2)]))
    assert right is not None and far is not None and right is not far
    # The door gap is a gap in beam index inside one group: postprocessing splits it.
    assert np.diff(far.indices).max() > 3


def test_revote_run_rule_leaves_the_points_the_line_only_crosses():
    """A wall seen on both sides of a box: the thesis's rule extracts both sides with one maximum."""
    pts = wall_box_wall(4)
    for gate in GATES:
        thesis = HoughRevote(connected=False).groups(pts, gate)
        runs = HoughRevote().groups(pts, gate)
        first = [g for g in thesis.groups if 0 in g.indices][0]
        assert set(range(18, 22)) <= set(first.indices.tolist())  # the wall's four points beyond the box
        wall = [g for g in runs.groups if 0 in g.indices][0]
        np.testing.assert_array_equal(wall.indices, np.arange(12))
        # The four points beyond the box are too few for a group of their own: unassigned, not lost in one.
        assert set(range(18, 22)) <= set(runs.diagnostics["unassigned"].tolist())


def test_revote_run_rule_cuts_two_point_sets_too():
    """With min_points=2 a gated pair that is not a run must not become a group (review of session 5)."""
    from probseg import _compiled
    from probseg.segmenters.base import run_step

    xy = np.array([[1.444, 0.643], [0.558, 3.346], [3.695, 2.623], [3.053, 2.403], [3.773, 3.355],
                   [0.51, 3.501], [0.618, 3.054]])
    r, phi = np.hypot(xy[:, 0], xy[:, 1]), np.arctan2(xy[:, 1], xy[:, 0])
    pts = ScanPoints.from_polar(r, phi, SICK_LMS200.polar_covariances(r))  # in this order the pair [4, 6] passed unsplit
    for gate in (None, MahalanobisGate(model_sigma=0.01)):
        fast = HoughRevote(min_points=2).groups(pts, gate)
        with _compiled.numpy_paths():
            slow = HoughRevote(min_points=2).groups(pts, gate)
        assert [g.indices.tolist() for g in fast.groups] == [g.indices.tolist() for g in slow.groups]
        step = run_step(gate or EuclideanGate(0.05))
        for g in fast.groups:
            assert np.diff(pts.positions_of(g.indices)).max(initial=0) <= step, g.indices


def test_revote_stricter_and_range_relative_gates_and_config():
    pts, wid = scan_points(ROOM, np.random.default_rng(4))
    for gate in (EuclideanGate(0.01), EuclideanGate(threshold=0.01, per_metre=0.01)):
        for seg in (HoughRevote(), HoughRevote(connected=False), HoughNeighbour()):
            g = seg.groups(pts, gate)
            assert_runs_pure(g, pts, wid)
            wall = wall_points(pts, wid, 1)
            if getattr(seg, "connected", False):
                # A 1 cm band is 2σ of the SICK's noise: a point outside it ends a run, so the
                # wall may come in several groups, which together hold it (postprocessing joins them).
                on_wall = [gr.indices for gr in g.groups if np.isin(gr.indices, wall).mean() >= 0.9]
                assert np.isin(wall, np.concatenate(on_wall)).mean() >= 0.8
            else:
                assert covering_group(g, wall, 0.8) is not None
    with pytest.raises(ConfigError):
        HoughRevote(rho_step=-1.0)
    with pytest.raises(ConfigError):
        HoughRevote(min_points=1)
    with pytest.raises(ConfigError):
        HoughRevote(refits=-1)
    with pytest.raises(ConfigError, match="connected"):
        HoughRevote(connected="no")
    seg = get_segmenter("hough_revote", theta_step=0.1)
    assert isinstance(seg, HoughRevote) and seg.name == "hough_revote" and not seg.filters_outliers
    from probseg.segmenters import Segmenter

    assert isinstance(seg, Segmenter) and isinstance(HoughNeighbour(), Segmenter)


# ---------------------------------------------------------------- neighbourship


@pytest.mark.parametrize("gate", GATES)
@pytest.mark.parametrize("connectivity", [4, 8])
def test_neighbour_recovers_room_walls(gate, connectivity):
    pts, wid = scan_points(ROOM, np.random.default_rng(1))
    # §7.4.2's threshold: at the default 7, 4-neighbourship also keeps small
    # clusters near the corners whose groups run a few points past them (the
    # shared postprocessing's end stages take those off, not the segmenter).
    seg = HoughNeighbour(connectivity=connectivity, vote_threshold=10, r_max=8.1)
    g = seg.groups(pts, gate)
    assert_sorted_groups(g)
    assert_runs_pure(g, pts, wid)
    for wall, truth in ROOM_LINES.items():
        grp = covering_group(g, wall_points(pts, wid, wall))
        assert grp is not None, wall
        assert abs(grp.line.rho - truth.rho) < 0.02
        assert abs(angle_difference(grp.line.theta, truth.theta)) < np.deg2rad(1.0)
    d = g.diagnostics
    assert d["accumulator"].shape == (324, 180)
    assert d["labels"].shape == d["accumulator"].shape
    assert d["n_clusters"] == len(d["maxima"]["votes"]) == d["labels"].max()
    assert np.all(d["maxima"]["votes"] >= seg.vote_threshold)
    assert np.all(np.diff(d["maxima"]["votes"]) <= 0)
    assert (len(g.groups) + d["discarded_candidates"] + d["duplicate_candidates"] + d["degenerate_groups"]
            == d["n_clusters"])
    # Each maximum is the largest cell of its cluster.
    for (r, k), v in zip(d["maxima"]["cells"], d["maxima"]["votes"]):
        assert d["accumulator"][r, k] == v == d["accumulator"][d["labels"] == d["labels"][r, k]].max()


def test_neighbour_shares_corner_points_and_keeps_fewer_clusters_with_8():
    pts, wid = scan_points(DOOR, np.random.default_rng(5))
    g = HoughNeighbour(refits=0).groups(pts)
    allidx = np.concatenate([gr.indices for gr in g.groups])
    assert allidx.size > np.unique(allidx).size  # points are not removed: some serve two candidates
    n4 = HoughNeighbour(connectivity=4).groups(pts).diagnostics["n_clusters"]
    n8 = HoughNeighbour(connectivity=8).groups(pts).diagnostics["n_clusters"]
    assert n8 <= n4


def test_neighbour_theta_wraparound_merges_the_two_edges():
    # A side wall y = 2.925 (a cell centre) has its normal at pi/2, on the seam
    # of the accumulator: its votes ridge runs off one edge and on at the other.
    pts, wid = scan_points([((0.2, 2.925), (6.0, 2.925))], np.random.default_rng(6))
    wrapped = HoughNeighbour(wrap_theta=True).groups(pts)
    plain = HoughNeighbour(wrap_theta=False).groups(pts)
    assert plain.diagnostics["n_clusters"] == wrapped.diagnostics["n_clusters"] + 1
    big_w = wrapped.diagnostics["maxima"]["votes"] > 40
    big_p = plain.diagnostics["maxima"]["votes"] > 40
    assert big_w.sum() == 1 and big_p.sum() == 2
    cells = plain.diagnostics["maxima"]["cells"][big_p]
    assert sorted(cells[:, 1] // 90) == [0, 1]  # one maximum near each edge
    # Both of the plain maxima refit to the whole wall: a repeated point set,
    # handed over once unless drop_repeats is off.
    whole = [g for g in plain.groups if np.array_equal(g.indices, pts.indices)]
    assert len(whole) == 1 and plain.diagnostics["duplicate_candidates"] >= 1
    kept = HoughNeighbour(wrap_theta=False, drop_repeats=False).groups(pts)
    assert kept.diagnostics["duplicate_candidates"] == 0
    whole += [g for g in kept.groups if np.array_equal(g.indices, pts.indices)]
    assert len(whole) >= 3
    for g in whole:
        assert abs(g.line.rho - 2.925) < 0.005 and abs(angle_difference(g.line.theta, np.pi / 2)) < 0.002


def test_neighbour_config_errors():
    with pytest.raises(ConfigError):
        HoughNeighbour(connectivity=6)
    with pytest.raises(ConfigError):
        HoughNeighbour(vote_threshold=0)
    assert isinstance(get_segmenter("hough_neighbour"), HoughNeighbour)
    assert not HoughNeighbour.filters_outliers


# ---------------------------------------------------------------- degenerate inputs


@pytest.mark.parametrize("seg", [HoughRevote(), HoughNeighbour(vote_threshold=5)], ids=["revote", "neighbour"])
@pytest.mark.parametrize("n", [0, 1, 2, 4])
def test_too_few_points_give_empty_grouping(seg, n):
    r = np.linspace(1.0, 2.0, n)
    a = np.linspace(-0.5, 0.5, n)
    pts = ScanPoints.from_polar(r, a, SICK_LMS200.polar_covariances(r))
    for gate in GATES:
        g = seg.groups(pts, gate)
        assert g.groups == ()
        assert g.diagnostics["n_unassigned"] == n


@pytest.mark.parametrize("seg", [HoughRevote(), HoughNeighbour(vote_threshold=5)], ids=["revote", "neighbour"])
def test_one_spot_collinear_and_duplicates(seg):
    r = np.full(12, 2.0)
    pts = ScanPoints.from_polar(r, np.zeros(12), SICK_LMS200.polar_covariances(r))
    for gate in GATES:
        g = seg.groups(pts, gate)
        # One ridge along the spot's sinusoid: one cluster with 8-neighbourship,
        # many with 4 (the default), and every one of them degenerate.
        d = g.diagnostics
        assert g.groups == () and d["degenerate_groups"] >= 1
        if isinstance(seg, HoughNeighbour):
            assert d["degenerate_groups"] + d["duplicate_candidates"] + d["discarded_candidates"] == d["n_clusters"]
    # Exactly collinear points, every point twice (duplicates): one group with all of them.
    x = np.repeat(np.linspace(1.0, 3.0, 15), 2)
    y = np.full_like(x, 1.23)
    r, a = np.hypot(x, y), np.arctan2(y, x)
    order = np.argsort(a, kind="stable")
    pts = ScanPoints.from_polar(r[order], a[order], SICK_LMS200.polar_covariances(r[order]))
    for gate in GATES:
        g = seg.groups(pts, gate)
        grp = covering_group(g, pts.indices, 1.0)
        assert grp is not None
        assert abs(grp.line.rho - 1.23) < 1e-6 and abs(angle_difference(grp.line.theta, np.pi / 2)) < 1e-6


def test_points_beyond_r_max_are_reported():
    r = np.r_[np.full(10, 3.0), 12.0]
    a = np.r_[np.linspace(-0.2, 0.2, 10), 0.5]
    pts = ScanPoints.from_polar(r, a, SICK_LMS200.polar_covariances(r))
    g = HoughRevote(r_max=8.1).groups(pts)
    assert g.diagnostics["points_beyond_r_max"] == 1
    assert g.diagnostics["n_unassigned"] >= 1
    # By default the accumulator grows with the scan, so no point is lost.
    for segmenter in (HoughRevote(), HoughNeighbour()):
        d = segmenter.groups(pts).diagnostics
        assert d["points_beyond_r_max"] == 0
        assert d["accumulator"].shape[0] * segmenter.rho_step >= 2 * 12.0


def _revote_cases():
    """Scans for the compiled-versus-numpy comparison: simulated worlds, a duplicated and a coincident scan."""
    from probseg.evaluate.datasets import simulated_frames

    scans = [ScanPoints.from_scan(f.scan) for w in ("corridor", "office", "random_polygons", "hokuyo:corridor")
             for f in simulated_frames(w, 2, seed=11)]
    phi = np.deg2rad(np.arange(0.0, 180.0, 1.0))
    r = np.repeat(3.0 / np.maximum(np.abs(np.cos(phi[:60])), np.abs(np.sin(phi[:60]))), 3)
    scans.append(ScanPoints.from_polar(r, np.repeat(phi[:60], 3), SICK_LMS200.polar_covariances(r)))
    r1 = np.full(12, 2.0)
    scans.append(ScanPoints.from_polar(r1, np.zeros(12), SICK_LMS200.polar_covariances(r1)))  # all at one spot
    return scans


def _assert_same_groups(a, b):
    """Two groupings with the same member indices, lines to 1e-12 and covariances to 1e-9."""
    assert len(a.groups) == len(b.groups)
    for ga, gb in zip(a.groups, b.groups):
        np.testing.assert_array_equal(ga.indices, gb.indices)
        np.testing.assert_allclose([ga.line.rho, ga.line.theta], [gb.line.rho, gb.line.theta], rtol=1e-12,
                                   atol=1e-12)
        np.testing.assert_allclose(ga.line.cov, gb.line.cov, rtol=1e-9, atol=1e-18)


@pytest.mark.parametrize("gate", [None, EuclideanGate(0.03, per_metre=0.01), MahalanobisGate(),
                                  MahalanobisGate(alpha=0.01, model_sigma=0.01)])
@pytest.mark.parametrize("params", [{}, {"refits": 0}, {"refits": 1, "theta_step": np.deg2rad(2.0)},
                                    {"connected": False}, {"connected": False, "refits": 0}])
def test_compiled_revote_equals_the_numpy_loop(gate, params):
    """The numba revote loop gives the numpy loop's groups, lines (to 1e-12) and diagnostics."""
    from probseg import _compiled

    assert _compiled.kernels("hough") is not None, "numba is a dependency; the kernels must load"
    seg = HoughRevote(**params)
    cases = _revote_cases()
    fast = [seg.groups(p, gate) for p in cases]
    with _compiled.numpy_paths():
        slow = [seg.groups(p, gate) for p in cases]
    for points, a, b in zip(cases, fast, slow):
        _assert_same_groups(a, b)
        for key in ("n_votes", "suppressed_maxima", "degenerate_groups", "n_unassigned"):
            assert a.diagnostics[key] == b.diagnostics[key], key
        for key in ("cells", "votes", "n_points"):
            np.testing.assert_array_equal(a.diagnostics["maxima"][key], b.diagnostics["maxima"][key])
        np.testing.assert_array_equal(a.diagnostics["accumulator"], b.diagnostics["accumulator"])


def test_compiled_revote_takes_the_numpy_loop_for_other_gates_and_unjudged_values(monkeypatch):
    from dataclasses import dataclass

    from probseg import _compiled

    @dataclass(frozen=True)
    class OwnGate(EuclideanGate):
        pass

    calls = []
    real = _compiled.kernels
    monkeypatch.setattr(_compiled, "kernels", lambda name: calls.append(name) or real(name))
    points, _ = scan_points(ROOM, np.random.default_rng(1))
    seg = HoughRevote()
    assert seg._revote_compiled(points, OwnGate(0.05), True, *seg._vote(points)[:3]) is None
    assert seg._revote_compiled(points, EuclideanGate(0.05), False, *seg._vote(points)[:3]) is None
    # Exact points and no model sigma: zero variances, which only the numpy loop judges.
    exact = ScanPoints.from_polar(points.polar[:, 0], points.polar[:, 1], np.zeros((len(points), 2, 2)))
    grid, flat, acc, _ = seg._vote(exact)
    assert seg._revote_compiled(exact, MahalanobisGate(), True, grid, flat, acc) is None
    assert calls


@pytest.mark.parametrize("gate", [None, EuclideanGate(0.03, per_metre=0.01),
                                  MahalanobisGate(alpha=0.01, model_sigma=0.01)])
@pytest.mark.parametrize("params", [{}, {"refits": 0}, {"connectivity": 4, "refits": 1}])
def test_compiled_neighbour_extraction_equals_the_numpy_one(gate, params):
    """The numba extraction of every cluster maximum gives _extract_many's groups and lines (to 1e-12)."""
    from probseg import _compiled

    seg = HoughNeighbour(**params)
    cases = _revote_cases()
    fast = [seg.groups(p, gate) for p in cases]
    with _compiled.numpy_paths():
        slow = [seg.groups(p, gate) for p in cases]
    for a, b in zip(fast, slow):
        _assert_same_groups(a, b)
        for key in ("discarded_candidates", "degenerate_groups", "n_unassigned", "n_clusters"):
            assert a.diagnostics[key] == b.diagnostics[key], key
        np.testing.assert_array_equal(a.diagnostics["maxima"]["n_points"], b.diagnostics["maxima"]["n_points"])


def test_compiled_vote_equals_numpy_on_edges_and_beyond_r_max():
    from probseg import _compiled
    from probseg.segmenters.hough import _count, _vote_cells

    grid = hough_grid(0.1, np.deg2rad(2.0), 8.1)
    rng = np.random.default_rng(0)
    xy = np.vstack((rng.uniform(-9, 9, (500, 2)), [[8.1, 0.0], [-8.1, 0.0], [0.0, 8.1], [0.05, 0.0], [0.0, 0.0]]))
    flat, acc = _compiled.kernels("hough")["vote"](np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1]),
                                                    grid.cos, grid.sin, float(grid.rho_edges[0]),
                                                    1.0 / grid.rho_step, grid.shape[0])
    expected = _vote_cells(xy, grid)
    np.testing.assert_array_equal(flat, expected)
    np.testing.assert_array_equal(acc, _count(expected, grid.shape[0] * grid.shape[1]))
    assert (flat < 0).any()


@pytest.mark.parametrize("connectivity", [4, 8])
def test_cluster_maxima_compiled_equal_numpy(connectivity):
    """The cluster maxima (first cell of the top votes, by decreasing votes) with and without the kernel."""
    from probseg import _compiled
    from probseg.segmenters.hough import _accumulator_clusters, _cluster_maxima

    rng = np.random.default_rng(11)
    for trial in range(30):
        # Few distinct vote values, so that ties within and between clusters are common.
        acc = rng.integers(0, 6, size=(40, 30)).astype(np.int32) * rng.integers(0, 2, size=(40, 30))
        labels, count = _accumulator_clusters(acc, 4, connectivity, bool(trial % 2))
        fast = _cluster_maxima(acc, labels, count)
        with _compiled.numpy_paths():
            slow = _cluster_maxima(acc, labels, count)
        assert np.array_equal(fast[0], slow[0]) and np.array_equal(fast[1], slow[1])
        assert fast[0].size == count
        # Each is its cluster's largest cell, and the first such in row-major order.
        flat_labels, flat_acc = labels.ravel(), acc.ravel()
        for cell, votes in zip(fast[0].tolist(), fast[1].tolist()):
            mine = flat_labels == flat_labels[cell]
            assert votes == flat_acc[cell] == flat_acc[mine].max()
            assert cell == int(np.flatnonzero(mine & (flat_acc == votes))[0])
        assert np.all(np.diff(fast[1]) <= 0)
