"""Postprocessing stages (thesis §6), each on a crafted scan."""

from __future__ import annotations

import numpy as np
import pytest

from probseg import fitting
from probseg.errors import ConfigError
from probseg.gating import EuclideanGate, MahalanobisGate
from probseg.gaussian import ScanPoints
from probseg.geometry import Line, Segment, angle_difference, ray_segment_range
from probseg.postprocess import (
    FittedGroup,
    SegmentCriteria,
    _fit_many,
    _flatten,
    _positions,
    acquire_endpoints,
    check_length,
    drop_small,
    fit_groups,
    postprocess,
    refine_ends,
    resolve_overlaps,
    split_gaps,
)
from probseg.scan import SICK_LMS200, Scan
from probseg.segmenters.base import PointGroup

STEP = np.deg2rad(0.5)
ANGLES = -np.pi / 2 + STEP * np.arange(361)


def cast(walls: list[tuple[tuple[float, float], tuple[float, float]]], noise: float = 0.0,
         rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Ranges of the 361 SICK beams against wall segments, and the id of the wall each beam hit."""
    a = np.array([w[0] for w in walls], dtype=float)
    b = np.array([w[1] for w in walls], dtype=float)
    r = ray_segment_range(ANGLES, a, b)
    wall = np.argmin(r, axis=1)
    rr = r[np.arange(361), wall]
    wall = np.where(np.isfinite(rr), wall, -1)
    if noise:
        rr = rr + rng.normal(0.0, noise, rr.size)
    return rr, wall


def points_of(ranges: np.ndarray) -> ScanPoints:
    return ScanPoints.from_scan(Scan.from_ranges(ranges, ANGLES, range_max=8.191, sensor=SICK_LMS200))


def group(idx) -> PointGroup:
    return PointGroup(np.asarray(idx, dtype=np.intp))


# A wall x = 2 from y = -2 to 2 with a door from y = 0.2 to 1.0; a far wall x = 6 behind the door.
DOOR_WALLS = [((2.0, -2.0), (2.0, 0.2)), ((2.0, 1.0), (2.0, 2.0)), ((6.0, -1.0), (6.0, 3.0))]


# -- split_gaps ------------------------------------------------------------------

@pytest.mark.parametrize("gate", [None, MahalanobisGate(alpha=0.01, model_sigma=0.01)])
def test_door_gap_splits_the_wall(gate):
    r, wall = cast(DOOR_WALLS)
    pts = points_of(r)
    on_wall = np.flatnonzero((wall == 0) | (wall == 1))
    out = split_gaps(pts, [group(on_wall)], SegmentCriteria(), gate)
    assert len(out.items) == 2
    np.testing.assert_array_equal(out.items[0].indices, np.flatnonzero(wall == 0))
    np.testing.assert_array_equal(out.items[1].indices, np.flatnonzero(wall == 1))
    last0, first1 = np.flatnonzero(wall == 0)[-1], np.flatnonzero(wall == 1)[0]
    if gate is None:
        # The distance test fires first; the index gap is not counted again (the thesis's "continue").
        assert out.diagnostics["n_distance_splits"] == 1 and out.diagnostics["n_index_gap_splits"] == 0
        np.testing.assert_array_equal(out.diagnostics["distance_splits"], [[last0, first1]])
    else:
        # The Mahalanobis test allows the spacing of a steep surface over the 41
        # beams of the door, so the index gap is what splits here.
        assert out.diagnostics["n_distance_splits"] == 0 and out.diagnostics["n_index_gap_splits"] == 1
        np.testing.assert_array_equal(out.diagnostics["index_gap_splits"], [[last0, first1]])


def test_mahalanobis_gap_splits_adjacent_beams_at_a_depth_step():
    # Two parallel walls 30 cm apart seen by adjacent beams: no beam is missing.
    r, wall = cast([((2.0, -2.0), (2.0, 0.0)), ((2.3, 0.0), (2.3, 2.0))])
    pts = points_of(r)
    for gate in (None, MahalanobisGate(alpha=0.01, model_sigma=0.01)):
        out = split_gaps(pts, [group(pts.indices)], SegmentCriteria(), gate)
        assert out.diagnostics["n_distance_splits"] == 1 and out.diagnostics["n_index_gap_splits"] == 0
        np.testing.assert_array_equal(out.items[1].indices, np.flatnonzero(wall == 1))


@pytest.mark.parametrize("missing, pieces", [(2, 1), (3, 2)])
def test_more_than_max_invalid_missing_beams_split(missing, pieces):
    r, wall = cast([((2.0, -3.0), (2.0, 3.0))])
    r[180:180 + missing] = np.nan  # invalid beams: the neighbours stay within 5 cm/m of each other
    pts = points_of(r)
    out = split_gaps(pts, [group(pts.indices)], SegmentCriteria(max_invalid=2))
    assert len(out.items) == pieces
    assert out.diagnostics["n_distance_splits"] == 0
    assert out.diagnostics["n_index_gap_splits"] == pieces - 1
    if pieces == 2:
        np.testing.assert_array_equal(out.diagnostics["index_gap_splits"], [[179, 180 + missing]])


def test_split_gaps_keeps_the_line_hypothesis_and_group_boundaries():
    r, wall = cast(DOOR_WALLS)
    pts = points_of(r)
    hyp = Line.from_params(2.0, 0.0)
    far = PointGroup(np.flatnonzero(wall == 2))
    out = split_gaps(pts, [PointGroup(np.flatnonzero((wall >= 0) & (wall < 2)), hyp), far])
    assert len(out.items) == 3 and out.items[0].line is hyp and out.items[1].line is hyp
    assert out.items[2] is far  # adjacent groups in beam order are not split apart


# -- drop_small --------------------------------------------------------------------

def test_drop_small_drops_groups_below_min_points():
    out = drop_small([group(range(10, 14)), group(range(20, 25))], SegmentCriteria(min_points=5))
    assert len(out.items) == 1 and out.items[0].indices[0] == 20
    assert out.diagnostics["n_dropped"] == 1
    np.testing.assert_array_equal(out.diagnostics["dropped_indices"], [10, 11, 12, 13])


# -- fit_groups ---------------------------------------------------------------------

@pytest.mark.parametrize("method", ["tls", "eif"])
def test_fitted_line_within_three_sigma_of_truth(method, rng):
    r, wall = cast([((2.0, -3.0), (2.0, 3.0))], noise=0.005, rng=rng)
    pts = points_of(r)
    (fg,) = fit_groups(pts, [group(pts.indices)], method)
    sd = fg.line.std
    assert abs(fg.line.rho - 2.0) < 3 * sd[0]
    assert abs(angle_difference(fg.line.theta, 0.0)) < 3 * sd[1]


def test_batched_fits_equal_the_single_fits(rng):
    r, wall = cast([((2.0, -3.0), (2.0, 0.5)), ((2.0, 0.5), (-3.0, 1.5))], noise=0.005, rng=rng)
    pts = points_of(r)
    groups = [group(np.flatnonzero(wall == w)) for w in (0, 1)] + [group(range(100, 107))]
    positions = _positions(pts, groups)
    flat, bounds = _flatten(pts, groups)
    for method, single in (("tls", fitting.fit_line_tls), ("eif", fitting.fit_line_eif_closed_form)):
        for pos, line in zip(positions, _fit_many(pts, flat, bounds, method)):
            ref = single(pts.xy[pos], pts.cov[pos])
            assert line.rho == pytest.approx(ref.rho, abs=1e-12)
            assert angle_difference(line.theta, ref.theta) == pytest.approx(0.0, abs=1e-12)
            np.testing.assert_allclose(line.cov, ref.cov, rtol=1e-9, atol=1e-18)


def test_fit_groups_rejects_unknown_method():
    pts = points_of(cast([((2.0, -3.0), (2.0, 3.0))])[0])
    with pytest.raises(ConfigError, match="fit must be"):
        fit_groups(pts, [group(pts.indices)], "ols")


# -- resolve_overlaps --------------------------------------------------------------------

def fitted(pts: ScanPoints, idx) -> FittedGroup:
    return fit_groups(pts, [group(idx)])[0]


def test_overlapping_groups_on_one_wall_are_merged():
    r, _ = cast([((2.0, -3.0), (2.0, 3.0))])
    pts = points_of(r)
    A, B = fitted(pts, range(100, 161)), fitted(pts, range(150, 201))
    out = resolve_overlaps(pts, [B, A])
    assert len(out.items) == 1
    np.testing.assert_array_equal(out.items[0].indices, np.arange(100, 201))
    assert out.diagnostics["merged"] == 1 and out.diagnostics["n_removed_points"] == 0
    assert out.items[0].line.rho == pytest.approx(2.0, abs=1e-9)


# A corner at (2, 2): wall x = 2 below it, wall y = 2 to its left.
CORNER = [((2.0, -3.0), (2.0, 2.0)), ((2.0, 2.0), (-3.0, 2.0))]


def test_partly_overlapping_groups_are_cut_at_the_corner():
    r, wall = cast(CORNER)
    pts = points_of(r)
    w0, w1 = np.flatnonzero(wall == 0), np.flatnonzero(wall == 1)
    # Each group reaches 6 beams into the other wall, as a coarse segmenter might.
    A = fitted(pts, np.arange(w0[0], w1[0] + 6))
    B = fitted(pts, np.arange(w0[-1] - 5, w1[-1] + 1))
    out = resolve_overlaps(pts, [A, B])
    assert out.diagnostics["cut"] == 1 and out.diagnostics["merged"] == 0
    assert len(out.items) == 2
    np.testing.assert_array_equal(out.items[0].indices, w0)
    np.testing.assert_array_equal(out.items[1].indices, w1)
    assert out.diagnostics["n_removed_points"] == 0  # every point still has a group
    assert out.items[0].line.rho == pytest.approx(2.0, abs=1e-9)
    assert out.items[1].line.rho == pytest.approx(2.0, abs=1e-9)
    assert out.items[1].line.theta == pytest.approx(np.pi / 2, abs=1e-9)


def test_embedded_group_cuts_the_outer_one_into_two():
    # A wall x = 3 with a pillar face x = 2 in front of it; the wall group wrongly
    # holds the pillar's two edge beams on each side.
    r, wall = cast([((2.0, -0.1), (2.0, 0.1)), ((3.0, -3.0), (3.0, 3.0))])
    pts = points_of(r)
    pillar = np.flatnonzero(wall == 0)
    wall_beams = np.flatnonzero(wall == 1)
    outer = np.union1d(wall_beams[(wall_beams > 100) & (wall_beams < 260)], pillar[[0, 1, -2, -1]])
    A, B = fitted(pts, outer), fitted(pts, pillar)
    out = resolve_overlaps(pts, [A, B])
    assert out.diagnostics["cut"] == 1
    assert [len(g) for g in out.items] == [
        np.count_nonzero((wall_beams > 100) & (wall_beams < pillar[0])),
        pillar.size,
        np.count_nonzero((wall_beams > pillar[-1]) & (wall_beams < 260)),
    ]
    assert out.items[0].line.rho == pytest.approx(3.0, abs=1e-9)
    assert out.items[1].line.rho == pytest.approx(2.0, abs=1e-9)
    assert out.items[2].line.rho == pytest.approx(3.0, abs=1e-9)
    assert out.diagnostics["n_removed_points"] == 0


def test_overlap_that_cannot_be_cut_erases_the_smaller_group():
    r, wall = cast(CORNER)
    pts = points_of(r)
    corner = np.flatnonzero(wall == 1)[0]
    A = fitted(pts, np.arange(corner - 5, corner + 2))  # 7 points
    B = fitted(pts, np.arange(corner - 3, corner + 3))  # 6 points
    # The union has 8 points: no division leaves both groups 5, and the union is no line.
    criteria = SegmentCriteria(min_points=5, merge_gate=EuclideanGate(0.001))
    out = resolve_overlaps(pts, [A, B], criteria)
    assert out.diagnostics["erased"] == 1 and out.diagnostics["cut"] == 0
    assert len(out.items) == 1
    np.testing.assert_array_equal(out.items[0].indices, A.indices)
    np.testing.assert_array_equal(out.diagnostics["removed_indices"], [corner + 2])
    assert out.diagnostics["events"][0]["erased_range"] == (corner - 3, corner + 2)


def test_a_shared_corner_point_is_not_an_overlap():
    r, wall = cast(CORNER)
    pts = points_of(r)
    w0, w1 = np.flatnonzero(wall == 0), np.flatnonzero(wall == 1)
    shared = w1[0]
    A, B = fitted(pts, np.append(w0, shared)), fitted(pts, w1)
    out = resolve_overlaps(pts, [A, B])
    assert out.diagnostics["merged"] + out.diagnostics["cut"] + out.diagnostics["erased"] == 0
    thesis = SegmentCriteria(assign_corners=False, end_gate=None)
    result = postprocess(pts, [group(A.indices), group(B.indices)], thesis)
    assert len(result.segments) == 2
    assert result.segments[0].indices[-1] == shared == result.segments[1].indices[0]
    # By default the shared beam goes to the wall it lies on (y = 2, the second),
    # and both segments end at the corner their lines make.
    result = postprocess(pts, [group(A.indices), group(B.indices)])
    assert result.diagnostics["assign_corners"]["n_corners"] == 1
    np.testing.assert_array_equal(result.segments[0].indices, w0)
    np.testing.assert_array_equal(result.segments[1].indices, w1)
    np.testing.assert_allclose(result.segments[0].end, [2.0, 2.0], atol=1e-9)
    np.testing.assert_allclose(result.segments[1].start, [2.0, 2.0], atol=1e-9)


# -- acquire_endpoints ---------------------------------------------------------------------

def test_endpoints_are_projections_of_the_extreme_members():
    # Members on the wall x = 2, except the first, which lies in front of it and
    # projects inside the segment: it is not an extreme along the line.
    phi = np.deg2rad(np.arange(-30.0, 30.5, 0.5))
    r = 2.0 / np.cos(phi)
    r[0] = 1.5
    pts = ScanPoints.from_polar(r, phi, SICK_LMS200.polar_covariances(r))
    line = Line.from_params(2.0, 0.0)
    g = FittedGroup(pts.indices, line)
    (seg,) = acquire_endpoints(pts, [g], extreme_search=True)
    np.testing.assert_allclose(line.residual(np.stack((seg.start, seg.end))), 0.0, atol=1e-12)
    np.testing.assert_allclose(seg.start, [2.0, pts.xy[1, 1]], atol=1e-12)  # member 1's foot
    np.testing.assert_allclose(seg.end, [2.0, pts.xy[-1, 1]], atol=1e-12)
    (plain,) = acquire_endpoints(pts, [g], extreme_search=False)
    np.testing.assert_allclose(plain.start, [2.0, pts.xy[0, 1]], atol=1e-12)  # the first member's foot
    assert seg.length > plain.length


def test_endpoint_start_has_the_lower_beam_index_on_a_fitted_line(rng):
    r, wall = cast([((3.0, 2.0), (-2.0, 0.5))], noise=0.005, rng=rng)
    pts = points_of(r)
    (fg,) = fit_groups(pts, [group(np.flatnonzero(wall == 0))])
    (seg,) = acquire_endpoints(pts, [fg])
    first, last = pts.xy[pts.positions_of(fg.indices[[0, -1]])]
    assert np.hypot(*(seg.start - first)) < 0.02 and np.hypot(*(seg.end - last)) < 0.02
    np.testing.assert_allclose(fg.line.residual(np.stack((seg.start, seg.end))), 0.0, atol=1e-12)


# -- check_length ---------------------------------------------------------------------

def test_short_and_sparse_segments_are_dropped():
    line = Line.from_params(2.0, 0.0)
    mk = lambda y0, y1, n: Segment(line, np.array([2.0, y0]), np.array([2.0, y1]), np.arange(n))  # noqa: E731
    short, ok, sparse = mk(0.0, 0.08, 6), mk(0.0, 0.12, 6), mk(0.0, 1.0, 5)
    out = check_length([short, ok, sparse], SegmentCriteria(min_length=0.1))
    assert out.items == (ok, sparse) and out.diagnostics["n_too_short"] == 1
    out = check_length([short, ok, sparse], SegmentCriteria(min_length=0.1, min_density=10.0))
    assert out.items == (ok,)  # 5 points over 1 m: 0.25 m spacing, sparser than 10 per metre
    assert out.diagnostics["n_too_sparse"] == 1 and out.diagnostics["n_too_short"] == 1


# -- refine_ends --------------------------------------------------------------------

# Two walls meeting at a corner (3, 0.3): a band around the first catches the
# first points of the second.
CORNER_WALLS = [((3.0, -1.0), (3.0, 0.3)), ((3.0, 0.3), (2.2, 1.2))]


ON = SegmentCriteria(refine_ends=True)


def corner_scan(noise: float = 0.0, seed: int = 0):
    r, wall = cast(CORNER_WALLS, noise, np.random.default_rng(seed))
    return r, np.flatnonzero(wall == 0), np.flatnonzero(wall == 1)


def test_refine_ends_gives_up_the_next_walls_points_at_a_corner():
    r, a, b = corner_scan()
    g = np.concatenate((a[-10:], b[:2]))
    out = refine_ends(points_of(r), [group(g)], ON)
    np.testing.assert_array_equal(out.items[0], a[-10:])
    assert out.diagnostics["n_refined"] == 1
    np.testing.assert_array_equal(out.diagnostics["refined_indices"], b[:2])


def test_refine_ends_moves_both_ends_and_keeps_a_clean_end():
    # The second wall's group holds the corner's last point of the first wall at its start.
    r, a, b = corner_scan()
    out = refine_ends(points_of(r), [group(a[-10:]), group(np.concatenate((a[-1:], b[:12])))], ON)
    np.testing.assert_array_equal(out.items[0], a[-10:])
    np.testing.assert_array_equal(out.items[1], b[:12])


def test_refine_ends_keeps_min_points():
    r, a, b = corner_scan()
    g = np.concatenate((a[-4:], b[:2]))  # 6 members: at most one may go
    out = refine_ends(points_of(r), [group(g)], ON)
    np.testing.assert_array_equal(out.items[0], g[:5])


def test_refine_ends_leaves_a_group_that_its_wall_continues():
    # Noisy points: some boundary fits a little better by chance, but one line
    # explains the group and the points beyond, so there is no boundary to move.
    r, a, _ = corner_scan(noise=0.01, seed=4)
    for start in range(0, 30, 3):
        g = a[start:start + 10]
        out = refine_ends(points_of(r), [group(g)], ON)
        np.testing.assert_array_equal(out.items[0], g)


def test_refine_ends_does_not_look_across_a_gap():
    r, a, b = corner_scan()
    r = r.copy()
    r[b[2:]] = 6.0  # beyond the group's two foreign points the scan jumps to a far surface
    g = np.concatenate((a[-10:], b[:2]))
    out = refine_ends(points_of(r), [group(g)], ON)
    np.testing.assert_array_equal(out.items[0], g)


def test_refine_ends_off():
    r, a, b = corner_scan()
    g = np.concatenate((a[-10:], b[:2]))
    for criteria in (SegmentCriteria(), SegmentCriteria(refine_ends=True, consistency_gate=None),
                     SegmentCriteria(refine_ends=True, max_end_trim=0)):
        out = refine_ends(points_of(r), [group(g)], criteria)
        np.testing.assert_array_equal(out.items[0], g)
        assert out.diagnostics["n_refined"] == 0
    with pytest.raises(ConfigError):
        SegmentCriteria(refine_ends=1)


def test_postprocess_reports_the_refined_points():
    r, a, b = corner_scan()
    points = points_of(r)
    g = np.concatenate((a[-10:], b[:2]))
    assert postprocess(points, [group(g)]).diagnostics["refine_ends"]["n_refined"] == 0  # off by default
    result = postprocess(points, [group(g)], ON)
    # The one-point end test (trim_ends) takes the outer foreign point; the
    # inner one passes it and leaves here.
    removed = result.diagnostics["removed_points"]
    assert result.diagnostics["refine_ends"]["n_refined"] == 1
    assert removed["refine_ends"].size
    np.testing.assert_array_equal(np.union1d(removed["trim_ends"], removed["refine_ends"]), b[:2])
    np.testing.assert_array_equal(result.segments[0].indices, a[-10:])


# -- the chain --------------------------------------------------------------------------

# A wall x = 3 with a door (y 0.3 to 1.2) and the shadow of a box face 9 cm wide in
# front of it; a far wall x = 7 seen through the door; walls y = 2 and y = -2.
ROOM = [((3.0, -2.5), (3.0, 0.3)), ((3.0, 1.2), (3.0, 2.0)), ((3.0, 2.0), (-2.0, 2.0)),
        ((7.0, -1.0), (7.0, 3.0)), ((-2.0, -2.0), (1.5, -2.0)), ((1.6, -1.0), (1.6, -0.91))]


@pytest.mark.parametrize("gate", [None, MahalanobisGate(alpha=0.01, model_sigma=0.01)])
@pytest.mark.parametrize("fit", ["tls", "eif"])
def test_postprocess_on_a_room(gate, fit, rng):
    r, wall = cast(ROOM, noise=0.005, rng=rng)
    r[~np.isfinite(r)] = np.nan
    pts = points_of(r)
    ids = wall[pts.indices]
    assert np.count_nonzero(ids == 5) >= 5  # the box face passes min_points, not min_length
    # One group per wall, but the wall x = 3 (ids 0 and 1, with the door and the
    # box's shadow) as one group, plus a 3-point group that min_points drops.
    groups = [group(pts.indices[(ids == 0) | (ids == 1)])] + [group(pts.indices[ids == w]) for w in (2, 3, 4, 5)]
    groups.append(group(pts.indices[ids == 4][:3]))
    out = postprocess(pts, groups, gate=gate, fit=fit)
    d = out.diagnostics
    assert d["split_gaps"]["n_distance_splits"] + d["split_gaps"]["n_index_gap_splits"] == 2
    assert d["drop_small"]["n_dropped"] == 1
    assert d["check_length"]["n_too_short"] == 1
    np.testing.assert_array_equal(d["check_length"]["too_short_indices"], pts.indices[ids == 5])
    firsts = [int(s.indices[0]) for s in out.segments]
    assert firsts == sorted(firsts)
    truth = {0: (3.0, 0.0), 1: (3.0, 0.0), 2: (2.0, np.pi / 2), 3: (7.0, 0.0), 4: (2.0, -np.pi / 2)}
    assert len(out.segments) == 6
    for seg in out.segments:
        w = int(np.bincount(wall[seg.indices]).argmax())
        rho, theta = truth[w]
        sd = seg.line.std
        assert abs(seg.line.rho - rho) < 4 * sd[0]
        assert abs(angle_difference(seg.line.theta, theta)) < 4 * sd[1]
        np.testing.assert_allclose(seg.line.residual(np.stack((seg.start, seg.end))), 0.0, atol=1e-9)
    # Every beam of every input group is in a segment or reported as removed.
    used = np.unique(np.concatenate([s.indices for s in out.segments]))
    removed = np.concatenate(list(d["removed_points"].values()))
    given = np.unique(np.concatenate([g.indices for g in groups]))
    np.testing.assert_array_equal(np.union1d(used, removed), given)


def test_postprocess_handles_no_groups():
    pts = points_of(cast(CORNER)[0])
    out = postprocess(pts, [])
    assert out.segments == () and out.diagnostics["n_segments"] == 0


@pytest.mark.parametrize("kwargs", [
    {"min_points": 1}, {"max_invalid": -1}, {"min_length": -0.1}, {"min_density": 0.0},
    {"gap_max_incidence_deg": 90.0}, {"merge_gate": 0.05},
])
def test_criteria_validation(kwargs):
    with pytest.raises(ConfigError, match="SegmentCriteria"):
        SegmentCriteria(**kwargs)


def test_bad_groups_are_named():
    from probseg.errors import ShapeError

    pts = points_of(cast(CORNER)[0])
    assert np.isin([150, 200, 201, 202, 203], pts.indices).all()
    with pytest.raises(ShapeError, match="group 1: beam indices must increase strictly, beam 201 follows beam 202"):
        split_gaps(pts, [group(range(150, 160)), group([200, 202, 201, 203])])
    with pytest.raises(ShapeError, match="beam index 500 is not among these points"):
        postprocess(pts, [group([198, 199, 500])])
    # An empty group is dropped by min_points, and does not disturb its neighbours.
    out = postprocess(pts, [group([]), group(range(150, 190))])
    assert out.diagnostics["drop_small"]["n_dropped"] == 1 and len(out.segments) == 1


@pytest.mark.parametrize("fit", ["tls", "eif"])
def test_postprocessed_line_covariance_is_consistent(fit, rng):
    # 300 noisy scans of one wall: the NEES of the fitted (rho, theta) against the
    # true line must cover the 95 % ellipse at about the nominal rate.
    from probseg.evaluate import accumulate, truth_metrics
    from probseg.geometry import Segment as TruthLike

    truth_line = Line.from_params(2.5, 0.3)
    a = truth_line.foot - 2.0 * truth_line.direction
    b = truth_line.foot + 2.0 * truth_line.direction
    truth = [TruthLike(truth_line, a, b, np.arange(361))]
    clean, wall = cast([(tuple(a), tuple(b))])
    sigma_r = SICK_LMS200.range_sigma(np.where(np.isfinite(clean), clean, 0.0))
    parts = []
    for _ in range(300):
        r = np.where(np.isfinite(clean), clean + rng.normal(0.0, 1.0, clean.size) * sigma_r, np.nan)
        pts = points_of(r)
        out = postprocess(pts, [group(pts.indices)], fit=fit)
        assert len(out.segments) == 1
        parts.append(truth_metrics(out.segments, truth))
    total = accumulate(parts)
    assert total.n_pairs == 300 and total.tp_rate == 1.0
    # Binomial sd of the coverage at n = 300 is 0.0126; mean NEES sd is about 0.12.
    assert abs(total.coverage - 0.95) < 0.04
    assert abs(total.mean_nees - 2.0) < 0.4


def test_overlaps_settled_in_the_last_allowed_round_are_not_an_error():
    """Two overlapping groups on one wall merge in one round; one round is enough."""
    from probseg.postprocess import SegmentCriteria, postprocess
    from probseg.segmenters import PointGroup

    r = 2.0 / np.cos(np.deg2rad(np.linspace(-30, 30, 60)))
    points = ScanPoints.from_polar(r, np.deg2rad(np.linspace(-30, 30, 60)), SICK_LMS200.polar_covariances(r))
    groups = [PointGroup(np.arange(0, 40)), PointGroup(np.arange(30, 60))]
    result = postprocess(points, groups, criteria=SegmentCriteria(max_overlap_rounds=1))
    assert len(result.segments) == 1 and result.segments[0].n_points == 60
