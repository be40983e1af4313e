"""The fit-consistency stages of postprocessing: split_inconsistent and merge_consistent."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from probseg.errors import ConfigError
from probseg.gating import EuclideanGate, MahalanobisGate, chi2_threshold, chi2_thresholds
from probseg.geometry import angle_difference
from probseg.postprocess import (
    SegmentCriteria,
    _two_line_break,
    fit_groups,
    merge_consistent,
    postprocess,
    split_inconsistent,
)

from test_postprocess import cast, group, points_of

SICK_NOISE = 0.005


def noisy_points(walls, rng):
    r, wall = cast(walls, noise=SICK_NOISE, rng=rng)
    r[~np.isfinite(r)] = np.nan
    pts = points_of(r)
    return pts, wall[pts.indices]


def random_wall(rng, half_length: float):
    """Points and wall ids of one noisy wall at a random distance (1-7 m) and angle (±0.6 rad)."""
    rho, theta = rng.uniform(1.0, 7.0), rng.uniform(-0.6, 0.6)
    n = np.array([np.cos(theta), np.sin(theta)])
    foot, direction = rho * n, np.array([-n[1], n[0]])
    a, b = foot - half_length * direction, foot + half_length * direction
    return noisy_points([(tuple(a), tuple(b))], rng)


def within_3_sigma(line, rho, theta) -> bool:
    sd = line.std
    return abs(line.rho - rho) <= 3 * sd[0] and abs(angle_difference(line.theta, theta)) <= 3 * sd[1]


# A wall x = 3 with a door recess 0.1 m deep from y = 0.2 to y = 1.0 (its back x = 3.1).
RECESS = [((3.0, -2.0), (3.0, 0.2)), ((3.0, 0.2), (3.1, 0.2)), ((3.1, 0.2), (3.1, 1.0)),
          ((3.1, 1.0), (3.0, 1.0)), ((3.0, 1.0), (3.0, 2.0))]


def test_a_group_across_a_recess_is_split_at_its_steps(rng):
    pts, ids = noisy_points(RECESS, rng)
    whole = pts.indices[ids >= 0]
    # Every point lies within 8 cm of one line: a Split & Merge chord test at
    # 0.08 m would keep the group whole.
    line = fit_groups(pts, [group(whole)])[0].line
    assert np.abs(line.residual(pts.xy[np.isin(pts.indices, whole)])).max() < 0.08
    out = split_inconsistent(pts, [group(whole)])
    d = out.diagnostics
    assert d["n_inconsistent"] == 1 and d["n_splits"] >= 2
    # The pieces are the wall, the recess back and the wall again, each on its true line.
    long_pieces = fit_groups(pts, [group(a) for a in out.items if a.size >= 20])
    assert len(long_pieces) == 3
    truths = [(3.0, 0.0), (3.1, 0.0), (3.0, 0.0)]
    for g, (rho, theta) in zip(long_pieces, truths):
        assert within_3_sigma(g.line, rho, theta), (g.indices[[0, -1]], g.line)
    firsts = [int(a[0]) for a in out.items]
    assert firsts == sorted(firsts)
    # Every beam is in a piece or reported.
    kept = np.concatenate(out.items)
    np.testing.assert_array_equal(np.union1d(kept, d["dropped_indices"]), whole)


def test_straight_walls_are_rarely_split(rng):
    # 400 noisy walls at random distances and angles: at alpha = 0.001 the test
    # should split about 0.4 of them; 4 allows for the binomial spread.
    splits = 0
    for _ in range(400):
        pts, ids = random_wall(rng, 2.0)
        members = pts.indices[ids == 0]
        out = split_inconsistent(pts, [group(members)])
        splits += out.diagnostics["n_inconsistent"]
    assert splits <= 4


def test_two_line_break_finds_the_corner():
    t = np.linspace(0.0, 1.0, 11)
    xy = np.concatenate((np.column_stack((t, 0 * t)), np.column_stack((1.0 + 0 * t[1:], t[1:]))))
    assert _two_line_break(xy) in (10, 11)  # the corner point may go with either side


def test_one_wall_cut_into_pieces_is_merged_back(rng):
    pts, ids = noisy_points([((2.0, -3.0), (2.0, 3.0))], rng)
    members = pts.indices[ids == 0]
    pieces = np.array_split(members, 4)
    # A shared end beam (Split & Merge) between the first two, plain adjacency otherwise.
    pieces[1] = np.concatenate(([pieces[0][-1]], pieces[1]))
    out = merge_consistent(pts, [group(p) for p in pieces])
    assert out.diagnostics["n_merged"] == 3 and len(out.items) == 1
    np.testing.assert_array_equal(out.items[0], members)
    assert within_3_sigma(fit_groups(pts, [group(out.items[0])])[0].line, 2.0, 0.0)


def test_a_corner_and_a_gap_are_not_merged(rng):
    corner = [((2.0, -3.0), (2.0, 2.0)), ((2.0, 2.0), (-3.0, 2.0))]
    pts, ids = noisy_points(corner, rng)
    sides = [group(pts.indices[ids == w]) for w in (0, 1)]
    out = merge_consistent(pts, sides)
    assert out.diagnostics["n_merged"] == 0 and len(out.items) == 2
    # One wall, but the pieces lie 6 beams apart: more than max_invalid = 2 missing.
    pts, ids = noisy_points([((2.0, -3.0), (2.0, 3.0))], rng)
    members = pts.indices[ids == 0]
    a, b = members[:80], members[86:]
    out = merge_consistent(pts, [group(a), group(b)])
    assert out.diagnostics["n_merged"] == 0


def test_a_merge_asks_for_stronger_evidence_than_a_split():
    # Two 2 m walls meeting at 3 m with a turn of 0.6 degrees (SICK noise):
    # the junction test at 0.001 merges them nearly always, at the default
    # merge_alpha of 0.05 rarely; a turn of 0.1 degrees is one wall to both.
    def merges(half_turn_deg: float, criteria: SegmentCriteria) -> int:
        rng = np.random.default_rng(1)
        a = np.deg2rad(half_turn_deg)
        corner = (3.0, 0.0)
        walls = [((3.0 - 2.0 * np.sin(a), -2.0 * np.cos(a)), corner),
                 (corner, (3.0 - 2.0 * np.sin(a), 2.0 * np.cos(a)))]
        n = 0
        for _ in range(50):
            pts, ids = noisy_points(walls, rng)
            out = merge_consistent(pts, [group(pts.indices[ids == 0]), group(pts.indices[ids == 1])], criteria)
            n += out.diagnostics["n_merged"]
        return n

    assert SegmentCriteria().merge_alpha == 0.05
    assert merges(0.3, SegmentCriteria()) <= 10
    assert merges(0.3, SegmentCriteria(merge_alpha=0.001)) >= 40
    assert merges(0.05, SegmentCriteria()) >= 48


def test_postprocess_reports_the_new_stages_and_loses_nothing(rng):
    pts, ids = noisy_points(RECESS, rng)
    whole = pts.indices[ids >= 0]
    out = postprocess(pts, [group(whole)])
    d = out.diagnostics
    assert d["split_inconsistent"]["n_splits"] >= 2
    used = np.unique(np.concatenate([s.indices for s in out.segments]))
    removed = np.concatenate(list(d["removed_points"].values()))
    np.testing.assert_array_equal(np.union1d(used, removed), whole)
    # Switched off, the group stays one segment.
    off = postprocess(pts, [group(whole)], criteria=SegmentCriteria(consistency_gate=None))
    assert len(off.segments) == 1
    assert off.diagnostics["split_inconsistent"]["n_splits"] == 0
    assert off.diagnostics["merge_consistent"]["n_merged"] == 0


def test_consistency_gate_must_be_a_mahalanobis_gate_or_none():
    with pytest.raises(ConfigError, match="consistency_gate"):
        SegmentCriteria(consistency_gate=EuclideanGate(0.05))
    SegmentCriteria(consistency_gate=MahalanobisGate(alpha=0.01, model_sigma=0.0))


def test_chi2_thresholds_equal_the_single_quantiles():
    dof = np.array([1, 2, 3, 50, 200, 3000, 7])
    np.testing.assert_allclose(chi2_thresholds(0.001, dof), [chi2_threshold(0.001, int(k)) for k in dof],
                               rtol=1e-12)
    assert chi2_thresholds(0.05, np.array([], dtype=int)).shape == (0,)
    with pytest.raises(ConfigError, match="dof"):
        chi2_thresholds(0.05, [0, 1])
    with pytest.raises(ConfigError, match="alpha"):
        chi2_thresholds(1.5, [1])


# -- corners and ends ----------------------------------------------------------------------

CORNER = [((2.0, -3.0), (2.0, 2.0)), ((2.0, 2.0), (-3.0, 2.0))]


def test_a_shared_corner_goes_to_its_wall_and_the_corner_stays_closed(rng):
    from probseg.postprocess import assign_corners

    pts, ids = noisy_points(CORNER, rng)
    w0, w1 = pts.indices[ids == 0], pts.indices[ids == 1]
    # Split & Merge style: the first beam of the second wall is both groups' vertex.
    a, b = np.append(w0, w1[0]), w1
    out = assign_corners(pts, [group(a), group(b)])
    assert out.diagnostics["n_corners"] == 1
    assert out.diagnostics["owner_before"].tolist() == [False]
    np.testing.assert_array_equal(out.items[0], w0)
    np.testing.assert_array_equal(out.items[1], w1)
    result = postprocess(pts, [group(a), group(b)])
    assert result.diagnostics["close_corners"]["n_closed"] == 1
    first, second = result.segments
    np.testing.assert_allclose(first.end, second.start)
    # The corner is the lines' intersection, within a few cm of the true (2, 2).
    assert np.hypot(*(first.end - [2.0, 2.0])) < 0.03
    for seg in result.segments:
        np.testing.assert_allclose(seg.line.residual(np.stack((seg.start, seg.end))), 0.0, atol=1e-9)
    # Off (and no end stage to move it): the beam stays in both, the endpoints are projections.
    off = postprocess(pts, [group(a), group(b)],
                      criteria=SegmentCriteria(assign_corners=False, end_gate=None, refine_ends=False))
    assert off.segments[0].indices[-1] == off.segments[1].indices[0] == w1[0]
    assert off.diagnostics["close_corners"]["n_closed"] == 0


def test_nearly_collinear_neighbours_are_not_closed_at_a_far_intersection(rng):
    from probseg.postprocess import close_corners

    # A 4° bend: the lines meet, but less than 10° apart.
    walls = [((3.0, -3.0), (3.0, 0.0)), ((3.0, 0.0), (3.0 - 3.0 * np.sin(np.deg2rad(4)), 3.0))]
    pts, ids = noisy_points(walls, rng)
    w0, w1 = pts.indices[ids == 0], pts.indices[ids == 1]
    segs = postprocess(pts, [group(w0), group(w1)], criteria=SegmentCriteria(consistency_gate=None)).segments
    out = close_corners(pts, segs, np.array([w1[0]]))
    assert out.diagnostics["n_closed"] == 0
    assert all(a is b for a, b in zip(out.items, segs))


def test_an_end_point_of_the_next_wall_is_trimmed(rng):
    from probseg.postprocess import trim_ends

    pts, ids = noisy_points(CORNER, rng)
    w0, w1 = pts.indices[ids == 0], pts.indices[ids == 1]
    # A band around the first wall caught the second wall's first two beams.
    caught = np.concatenate((w0[-10:], w1[:2]))
    out = trim_ends(pts, [group(caught)])
    assert out.diagnostics["n_trimmed"] == 2
    np.testing.assert_array_equal(out.items[0], w0[-10:])
    np.testing.assert_array_equal(out.diagnostics["trimmed_indices"], w1[:2])
    # max_end_trim bounds it; None switches it off.
    assert trim_ends(pts, [group(caught)], SegmentCriteria(max_end_trim=1)).diagnostics["n_trimmed"] == 1
    assert trim_ends(pts, [group(caught)], SegmentCriteria(end_gate=None)).diagnostics["n_trimmed"] == 0


# A door leaf x = 1.1, its 15 cm jamb along y = 0.2 and the wall x = 0.95
# beyond, seen from the origin: the jamb's three beams lie between the faces.
JAMB = [((1.1, -1.5), (1.1, 0.2)), ((1.1, 0.2), (0.95, 0.2)), ((0.95, 0.2), (0.95, 1.5))]


def test_a_leaf_its_jamb_and_the_wall_beyond_end_on_their_own_lines():
    # One group holds all three. The end test must not trim the faces'
    # outer ends against a line between them, and the cut that separates
    # the faces must not leave the jamb's beams at a face's new end.
    n_scans = 30
    off = outside = lost = 0
    for seed in range(n_scans):
        pts, ids = noisy_points(JAMB, np.random.default_rng(seed))
        out = postprocess(pts, [group(pts.indices[ids >= 0])])
        for s in out.segments:
            pos = pts.positions_of(s.indices)
            wall = int(np.bincount(ids[pos]).argmax())
            assert wall in (0, 2)
            rho = 1.1 if wall == 0 else 0.95
            off += bool(np.any(np.abs(pts.xy[pos, 0] - rho) > 4 * SICK_NOISE))
            outside += not within_3_sigma(s.line, rho, 0.0)
        faces = pts.indices[(ids == 0) | (ids == 2)]
        lost += np.setdiff1d(faces, np.concatenate([s.indices for s in out.segments])).size
    # Before: 26 of 60 segments held a jamb beam 4 sigma off, 13 lines were
    # outside 3 sigma and 104 face beams were trimmed (now 0, 1 and 0).
    assert off == 0
    assert lost == 0
    assert outside <= 0.1 * 2 * n_scans, outside


def test_clean_wall_ends_are_rarely_trimmed(rng):
    from probseg.postprocess import trim_ends

    # 300 walls, 600 ends, each tested at the Šidák level of 0.001 per group:
    # about 0.3 trims expected.
    trims = 0
    for _ in range(300):
        pts, ids = random_wall(rng, rng.uniform(0.3, 3.0))
        members = pts.indices[ids == 0]
        if members.size < 6:
            continue
        trims += trim_ends(pts, [group(members)]).diagnostics["n_trimmed"]
    assert trims <= 4


def test_a_five_point_group_with_an_end_off_its_line_is_dropped(rng):
    from probseg.postprocess import trim_ends

    pts, ids = noisy_points(CORNER, rng)
    w0, w1 = pts.indices[ids == 0], pts.indices[ids == 1]
    # Four beams of one wall and the first of the next: a group of min_points
    # that is really four points. The chain trims the foreign beam and drops
    # the rest; the public stage keeps min_points by default.
    caught = np.concatenate((w0[-4:], w1[:1]))
    out = postprocess(pts, [group(caught)])
    assert out.segments == ()
    np.testing.assert_array_equal(out.diagnostics["removed_points"]["trim_ends"], w1[:1])
    np.testing.assert_array_equal(out.diagnostics["removed_points"]["drop_small"], w0[-4:])
    assert trim_ends(pts, [group(caught)]).diagnostics["n_trimmed"] == 0
    assert trim_ends(pts, [group(caught)], keep=4).diagnostics["n_trimmed"] == 1
    with pytest.raises(ConfigError, match="keep"):
        trim_ends(pts, [group(caught)], keep=3)


def test_clean_five_point_groups_are_rarely_dropped(rng):
    # Short walls of exactly min_points: the end test at 0.001 (Šidák over
    # two ends) may cost one of them now and then, not more.
    dropped = tried = 0
    while tried < 300:
        pts, ids = random_wall(rng, rng.uniform(0.05, 1.0))
        members = pts.indices[ids == 0]
        if members.size < 5:
            continue
        start = int(rng.integers(0, members.size - 4))
        tried += 1
        out = postprocess(pts, [group(members[start:start + 5])])
        # (check_length may still drop one shorter than 0.1 m: not the end test's doing.)
        dropped += out.diagnostics["removed_points"]["trim_ends"].size > 0
    assert dropped <= 4, dropped


@pytest.mark.parametrize("kwargs", [{"end_gate": EuclideanGate(0.01)}, {"max_end_trim": -1}, {"max_end_trim": 1.5},
                                    {"merge_alpha": 0.0}, {"merge_alpha": 1.0}, {"merge_alpha": "0.05"},
                                    {"merge_alpha": True}])
def test_end_criteria_validation(kwargs):
    with pytest.raises(ConfigError, match="SegmentCriteria"):
        SegmentCriteria(**kwargs)


def test_the_stages_pass_empty_groups_through(rng):
    from probseg.postprocess import assign_corners, trim_ends

    pts, ids = noisy_points([((2.0, -3.0), (2.0, 3.0))], rng)
    members = pts.indices[ids == 0]
    groups = [members[:60], np.array([], dtype=np.intp), members[60:]]
    for stage in (assign_corners, trim_ends, split_inconsistent):
        out = stage(pts, groups)
        assert sorted(a.size for a in out.items) == sorted(a.size for a in groups), stage.__name__
    out = merge_consistent(pts, groups)
    assert [a.size for a in out.items] == [0, members.size]


def test_exact_repeats_of_a_group_are_dropped_before_the_fits(rng):
    pts, ids = noisy_points(CORNER, rng)
    w0, w1 = pts.indices[ids == 0], pts.indices[ids == 1]
    once = postprocess(pts, [group(w0), group(w1)])
    twice = postprocess(pts, [group(w0), group(w1), group(w0.copy()), group(w1.copy())])
    assert twice.diagnostics["split_gaps"]["n_duplicates"] == 2
    assert once.diagnostics["split_gaps"]["n_duplicates"] == 0
    assert [s.indices.tolist() for s in twice.segments] == [s.indices.tolist() for s in once.segments]
    kept = postprocess(pts, [group(w0), group(w0.copy())], criteria=SegmentCriteria(drop_duplicates=False))
    assert kept.diagnostics["split_gaps"]["n_duplicates"] == 0
    assert kept.diagnostics["resolve_overlaps"]["merged"] + kept.diagnostics["resolve_overlaps"]["erased"] == 1


# -- every beam accounted for, on random groupings --------------------------------------

@st.composite
def random_groupings(draw):
    """A noisy room scan and random runs of beams as groups (some overlapping, some sharing an end)."""
    seed = draw(st.integers(0, 2**31 - 1))
    gen = np.random.default_rng(seed)
    walls = [((3.0, -3.0), (3.0, 3.0)), ((3.0, 3.0), (-2.0, 3.0)), ((-2.0, -3.0), (3.0, -3.0)),
             ((1.5, -0.4), (1.5, 0.4))]
    pts, _ = noisy_points(walls, gen)
    n_groups = draw(st.integers(1, 12))
    groups = []
    for _ in range(n_groups):
        a = draw(st.integers(0, len(pts) - 2))
        b = draw(st.integers(a + 1, min(len(pts), a + 120)))
        step = draw(st.sampled_from([1, 1, 1, 2]))
        groups.append(group(pts.indices[a:b:step]))
    return pts, groups


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=random_groupings())
def test_every_beam_of_every_group_is_in_a_segment_or_reported(case):
    pts, groups = case
    out = postprocess(pts, groups)
    given_beams = np.unique(np.concatenate([g.indices for g in groups]))
    used = np.unique(np.concatenate([s.indices for s in out.segments])) if out.segments else np.empty(0, int)
    removed = np.concatenate(list(out.diagnostics["removed_points"].values()))
    np.testing.assert_array_equal(np.union1d(used, removed), given_beams)
    # Segments: sorted members, disjoint except a shared end beam, on their lines.
    seen: dict[int, int] = {}
    for k, seg in enumerate(out.segments):
        idx = np.asarray(seg.indices)
        assert np.all(np.diff(idx) > 0) and idx.size >= 5
        for i in idx.tolist():
            if i in seen:
                other = out.segments[seen[i]].indices
                assert i in (other[0], other[-1]) and i in (idx[0], idx[-1]), "only a corner beam is shared"
            seen[i] = k
        np.testing.assert_allclose(seg.line.residual(np.stack((seg.start, seg.end))), 0.0, atol=1e-9)
        c = seg.line.cov
        assert np.all(np.isfinite(c)) and np.linalg.eigvalsh(0.5 * (c + c.T)).min() >= -1e-15


def test_coincident_points_and_zero_covariances_are_handled():
    from probseg.gaussian import ScanPoints
    from probseg.postprocess import _tls_lines

    # Points that all coincide have no line: NaN, not an arbitrary direction.
    pts = ScanPoints.from_polar(np.full(8, 2.0), np.zeros(8), np.tile(np.diag([1e-4, 1e-6]), (8, 1, 1)))
    rho, theta = _tls_lines(pts, pts.positions_of(np.zeros(3, dtype=np.intp)), np.array([0, 3]))
    assert np.isnan(rho[0]) and np.isnan(theta[0])
    # A noise-free wall whose points carry zero covariances stays one segment.
    angles = np.deg2rad(np.linspace(-30, 30, 61))
    r = 2.0 / np.cos(angles)
    exact = ScanPoints.from_polar(r, angles, np.zeros((61, 2, 2)))
    crit = SegmentCriteria(consistency_gate=MahalanobisGate(alpha=0.001, model_sigma=0.0))
    out = postprocess(exact, [group(exact.indices)], crit)
    assert len(out.segments) == 1 and out.segments[0].n_points == 61
    # The public split takes empty groups, also last.
    rng = np.random.default_rng(5)
    pts, ids = noisy_points([((2.0, -3.0), (2.0, 3.0))], rng)
    members = pts.indices[ids == 0]
    res = split_inconsistent(pts, [members[:30], members[40:70], np.empty(0, np.intp)])
    assert [a.size for a in res.items] == [0, 30, 30]


def test_chi2_thresholds_refuse_fractional_dof():
    with pytest.raises(ConfigError, match="dof"):
        chi2_thresholds(0.05, [2.7])
    with pytest.raises(ConfigError, match="alpha"):
        chi2_thresholds(0.0, [])
