"""Matching extracted segments to ground truth, on hand-made cases with known answers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from probseg.errors import ConfigError
from probseg.evaluate import TruthMetrics, accumulate, match_segments, truth_metrics
from probseg.geometry import Line, Segment

COV = np.diag([0.01**2, np.deg2rad(0.5) ** 2])


@dataclass(frozen=True)
class Truth:
    """A duck-typed truth segment, as the matcher takes it."""

    line: Line
    start: np.ndarray
    end: np.ndarray
    indices: np.ndarray


def wall_x(rho: float, y0: float, y1: float, n: int = 20, first: int = 0) -> Truth:
    """Truth wall on x = rho (theta 0) from y0 to y1."""
    return Truth(Line.from_params(rho, 0.0), np.array([rho, y0]), np.array([rho, y1]), np.arange(first, first + n))


def seg_x(rho: float, y0: float, y1: float, theta: float = 0.0, cov=COV) -> Segment:
    line = Line.from_params(rho, theta, cov)
    d = line.direction
    foot = line.foot
    # Endpoints on the line at the heights y0, y1 (for theta near 0 the direction is about +y).
    return Segment(line, foot + d * (y0 - foot[1]) / d[1], foot + d * (y1 - foot[1]) / d[1], np.arange(10))


def test_perfect_extraction():
    truths = [wall_x(2.0, -1.0, 1.0), Truth(Line.from_params(3.0, np.pi / 2), np.array([1.0, 3.0]),
                                            np.array([-2.0, 3.0]), np.arange(30, 50))]
    segs = [seg_x(2.0, -1.0, 1.0), Segment(Line.from_params(3.0, np.pi / 2, COV), truths[1].start,
                                           truths[1].end, np.arange(30, 50))]
    m = match_segments(segs, truths)
    np.testing.assert_array_equal(m.truth_of, [0, 1])
    np.testing.assert_allclose(m.drho, 0.0, atol=1e-12)
    np.testing.assert_allclose(m.nees, 0.0, atol=1e-12)
    t = truth_metrics(segs, truths)
    assert t.tp_rate == 1.0 and t.fp_rate == 0.0 and t.fragments_per_wall == 1.0
    assert t.coverage == 1.0


def test_known_shift_gives_the_expected_errors_and_nees():
    truths = [wall_x(2.0, -1.0, 1.0)]
    segs = [seg_x(2.02, -1.0, 1.0, theta=np.deg2rad(0.5))]
    m = match_segments(segs, truths)
    assert m.drho[0] == pytest.approx(0.02, abs=1e-12)
    assert m.dtheta[0] == pytest.approx(np.deg2rad(0.5), abs=1e-12)
    # The NEES is taken at the segment's midpoint a: the truth x = 2 lies
    # 2.0 - a_x from it, and the covariance moves there with
    # J = [[1, -h], [0, 1]], h the position of a along the segment's line.
    s = segs[0]
    a = 0.5 * (s.start + s.end)
    h = -a[0] * np.sin(s.line.theta) + a[1] * np.cos(s.line.theta)
    J = np.array([[1.0, -h], [0.0, 1.0]])
    e = np.array([a[0] - 2.0, np.deg2rad(0.5)])
    expected = float(e @ np.linalg.solve(J @ s.line.cov @ J.T, e))
    assert m.nees[0] == pytest.approx(expected, rel=1e-9)
    # Near the origin's foot the two forms agree: (0.02 / 0.01)^2 + (0.5 / 0.5)^2 = 5.
    assert expected == pytest.approx(5.0, rel=0.01)
    t = truth_metrics(segs, truths)
    assert t.mean_drho == pytest.approx(0.02) and t.rms_drho == pytest.approx(0.02) and t.sigma_drho == 0.0
    assert t.mean_nees == pytest.approx(expected) and t.coverage == 1.0


def test_the_nees_of_short_far_fits_is_chi_square_at_the_segment_not_at_the_origin():
    # 5 points over 0.5 m at 7 m with 3 cm noise (Schaefer et al.'s sensor):
    # sigma_theta is about 4.5 degrees, and rho's error is mostly theta's times
    # 7 m. Correct TLS fits then leave (rho, theta) errors on a curve that
    # bends out of the tangent ellipse; at the segment they are Gaussian.
    from probseg.fitting import fit_line_tls
    from probseg.gaussian import polar_to_cartesian

    rng = np.random.default_rng(5)
    truth = wall_x(7.0, -5.0, 5.0)
    nees_seg, nees_origin = [], []
    for _ in range(1500):
        phi = np.deg2rad(1.0) * (np.arange(5) - 2.0 + rng.uniform(-3.0, 3.0))
        r = 7.0 / np.cos(phi) + rng.normal(0.0, 0.03, 5)
        pc = np.zeros((5, 2, 2))
        pc[:, 0, 0] = 0.03**2
        xy, cov = polar_to_cartesian(r, phi, pc)
        line = fit_line_tls(xy, cov)
        t = line.direction @ xy.T
        seg = Segment(line, line.foot + t.min() * line.direction, line.foot + t.max() * line.direction, np.arange(5))
        a = 0.5 * (seg.start + seg.end)
        e = np.array([a[0] - 7.0, np.angle(np.exp(1j * line.theta))])  # truth x = 7: offset at a, angle
        nees_seg.append(float(e @ np.linalg.solve(line.covariance_at(a), e)))
        m = match_segments([seg], [truth], covariance_alpha=0.0027)
        if m.nees.size:  # matched: the matching's NEES is this one
            assert m.nees[0] == pytest.approx(nees_seg[-1], rel=1e-9)
        e = np.array([line.rho - 7.0, np.angle(np.exp(1j * line.theta))])
        nees_origin.append(float(e @ np.linalg.solve(line.cov, e)))
    nees_seg, nees_origin = np.array(nees_seg), np.array(nees_origin)
    assert 1.8 <= nees_seg.mean() <= 2.2
    assert np.mean(nees_seg > 11.8) <= 0.01          # 0.27 % nominal
    assert nees_origin.mean() > 5.0 and np.mean(nees_origin > 11.8) > 0.1
    # Line.covariance_at is the same move for one line.
    line = Line.from_params(7.0, 0.3, np.array([[5e-3, 5e-3], [5e-3, 6e-3]]))
    p = line.foot + 0.8 * line.direction
    np.testing.assert_allclose(line.covariance_at(p), [[5e-3 - 1.6 * 5e-3 + 0.64 * 6e-3, 5e-3 - 0.8 * 6e-3],
                                                       [5e-3 - 0.8 * 6e-3, 6e-3]], rtol=1e-12)


def test_thresholds_reject_far_lines_and_non_overlapping_segments():
    truths = [wall_x(2.0, 0.0, 1.0)]
    cases = {
        "drho": seg_x(2.06, 0.0, 1.0),  # 6 cm off
        "dtheta": seg_x(2.0, 0.0, 1.0, theta=np.deg2rad(2.5)),  # 2.5° off
        "beside": seg_x(2.0, 1.5, 2.5),  # on the line, outside the truth's extent
        "mostly_beside": seg_x(2.0, 0.7, 1.7),  # 30 % inside
    }
    m = match_segments(list(cases.values()), truths)
    np.testing.assert_array_equal(m.truth_of, [-1, -1, -1, -1])
    assert match_segments([cases["mostly_beside"]], truths, min_overlap=0.25).truth_of[0] == 0
    assert match_segments([cases["drho"]], truths, max_drho=0.07).truth_of[0] == 0
    assert match_segments([cases["dtheta"]], truths, max_dtheta_deg=3.0).truth_of[0] == 0
    t = truth_metrics(list(cases.values()), truths)
    assert t.tp_rate == 0.0 and t.fp_rate == 1.0 and t.n_pairs == 0


def test_fragments_and_best_match():
    truths = [wall_x(2.0, -2.0, 1.0), wall_x(2.0, 1.2, 3.0, first=40)]
    # Three fragments of the first wall; one segment mostly on the second wall.
    segs = [seg_x(2.0, -2.0, -1.2), seg_x(2.01, -1.1, 0.0), seg_x(1.99, 0.1, 0.9), seg_x(2.0, 0.9, 2.0)]
    m = match_segments(segs, truths)
    np.testing.assert_array_equal(m.truth_of, [0, 0, 0, 1])
    np.testing.assert_array_equal(m.fragments, [3, 1])
    t = truth_metrics(segs, truths)
    assert t.n_detected == 2 and t.n_fragments == 4 and t.fragments_per_wall == 2.0
    np.testing.assert_allclose(m.overlap, [1.0, 1.0, 1.0, 0.8 / 1.1])


def test_a_segment_across_an_occlusion_gap_matches_the_wall():
    # One wall cut into two truths by a chair leg hiding a beam at y = 0.
    truths = [wall_x(2.0, -1.0, -0.01), wall_x(2.0, 0.01, 0.6, first=30)]
    m = match_segments([seg_x(2.0, -0.8, 0.6)], truths)
    # 0.79 / 1.4 inside the first, 0.59 / 1.4 inside the second: 0.99 along the wall.
    assert m.truth_of[0] == 0
    assert m.along[0] == pytest.approx(1.38 / 1.4)
    assert m.overlap[0] == pytest.approx(0.79 / 1.4)
    assert match_segments([seg_x(2.0, -0.8, 0.6)], truths[1:]).truth_of[0] == -1  # 42 % alone


def test_short_truth_walls_are_not_counted_but_their_segments_are_not_false():
    truths = [wall_x(2.0, -1.0, 1.0, n=40), wall_x(3.0, 2.0, 2.08, n=3)]
    segs = [seg_x(2.0, -1.0, 1.0), seg_x(3.0, 2.0, 2.08)]
    t = truth_metrics(segs, truths, min_length=0.1, min_hits=5)
    assert t.n_truth == 1 and t.n_detected == 1 and t.tp_rate == 1.0
    assert t.n_false == 0 and t.n_pairs == 2
    t = truth_metrics(segs[:1], truths, min_length=0.0)
    assert t.n_truth == 2 and t.tp_rate == 0.5


def test_opposite_normals_near_the_origin_are_the_same_line():
    # Truth x = 0.005 (theta 0); the fit came out on the other side: x = -0.005,
    # normalised to rho 0.005, theta pi.
    truth = Truth(Line.from_params(0.005, 0.0), np.array([0.005, 1.0]), np.array([0.005, 3.0]), np.arange(10))
    cov = np.array([[1e-4, 1e-6], [1e-6, 1e-4]])
    seg = Segment(Line.from_params(-0.005, 0.0, cov), np.array([-0.005, 1.0]), np.array([-0.005, 3.0]), np.arange(10))
    assert seg.line.theta == pytest.approx(np.pi)
    m = match_segments([seg], [truth])
    assert m.truth_of[0] == 0
    assert m.drho[0] == pytest.approx(-0.01) and m.dtheta[0] == pytest.approx(0.0, abs=1e-12)
    e = np.array([-0.01, 0.0])
    assert m.nees[0] == pytest.approx(e @ np.linalg.solve(cov, e))  # the flip restores the original covariance


def test_consistent_covariances_cover_95_percent(rng):
    # Lines drawn from N(truth, C) with the segment carrying C: NEES ~ chi2(2).
    truth = wall_x(2.0, -1.0, 1.0)
    C = np.array([[0.01**2, 0.3 * 0.01 * 0.005], [0.3 * 0.01 * 0.005, 0.005**2]])
    draws = rng.multivariate_normal([2.0, 0.0], C, size=4000)
    per_scan = [truth_metrics([Segment(Line.from_params(r, t, C), np.array([r, -1.0]), np.array([r, 1.0]),
                                       np.arange(5))], [truth], max_drho=1.0, max_dtheta_deg=10.0)
                for r, t in draws]
    total = accumulate(per_scan)
    assert total.n_scans == 4000 and total.n_pairs == 4000
    # Binomial sd of the coverage at n = 4000 is 0.0034; mean NEES sd is 2 / sqrt(4000) = 0.032.
    assert abs(total.coverage - 0.95) < 0.015
    assert abs(total.mean_nees - 2.0) < 0.13
    assert total.sigma_drho == pytest.approx(0.01, rel=0.05)
    assert total.sigma_dtheta == pytest.approx(0.005, rel=0.05)
    # An overconfident covariance (sigmas halved) is caught.
    bad = accumulate(truth_metrics([Segment(Line.from_params(r, t, C / 4), np.array([r, -1.0]), np.array([r, 1.0]),
                                            np.arange(5))], [truth], max_drho=1.0, max_dtheta_deg=10.0)
                     for r, t in draws[:500])
    assert bad.coverage < 0.6 and bad.mean_nees > 6.0


def test_combine_sums_and_checks_levels():
    truths = [wall_x(2.0, -1.0, 1.0)]
    a = truth_metrics([seg_x(2.02, -1.0, 1.0)], truths)
    b = truth_metrics([seg_x(1.98, -1.0, 1.0), seg_x(5.0, -1.0, 1.0)], truths)
    c = TruthMetrics.combine([a, b])
    assert c.n_scans == 2 and c.n_truth == 2 and c.n_detected == 2 and c.n_extracted == 3 and c.n_false == 1
    assert c.mean_drho == pytest.approx(0.0, abs=1e-12) and c.sigma_drho == pytest.approx(0.02)
    assert c.fp_rate == pytest.approx(1 / 3)
    assert TruthMetrics.combine([]).n_scans == 0 and np.isnan(TruthMetrics().tp_rate)
    with pytest.raises(ConfigError, match="coverage levels"):
        TruthMetrics.combine([a, truth_metrics([], truths, coverage_level=0.9)])
    d = c.to_dict()
    assert d["n_false"] == 1 and d["fp_rate"] == pytest.approx(1 / 3)


def test_ground_truth_object_and_bad_parameters():
    class GT:
        segments = (wall_x(2.0, -1.0, 1.0),)

    assert match_segments([seg_x(2.0, -1.0, 1.0)], GT()).truth_of[0] == 0
    assert match_segments([], GT()).pairs.shape == (0, 2)
    for kwargs in ({"max_drho": 0.0}, {"max_dtheta_deg": -1.0}, {"min_overlap": 0.0}):
        with pytest.raises(ConfigError):
            match_segments([], GT(), **kwargs)


def test_imprecise_but_consistent_segments_are_told_from_phantoms():
    truths = [wall_x(2.0, -1.0, 1.0)]
    wide = np.diag([0.05**2, np.deg2rad(3.0) ** 2])
    # Off by 8 cm and 4 degrees: outside the 5 cm / 2 degree tolerance...
    imprecise = seg_x(2.08, -0.5, 0.5, theta=np.deg2rad(4.0), cov=wide)  # ...but NEES 2.56 + 1.78 = 4.3
    confident = seg_x(2.08, -0.5, 0.5, theta=np.deg2rad(4.0))  # same line, tight covariance: NEES 64 + 64
    elsewhere = seg_x(2.08, 3.0, 4.0, theta=np.deg2rad(4.0), cov=wide)  # consistent line, but along no truth
    m = match_segments([imprecise, confident, elsewhere], truths)
    np.testing.assert_array_equal(m.truth_of, [-1, -1, -1])
    np.testing.assert_array_equal(m.consistent, [True, False, False])
    t = truth_metrics([imprecise, confident, elsewhere], truths)
    assert t.n_false == 3 and t.n_imprecise == 1
    assert t.fp_rate == 1.0 and t.phantom_rate == pytest.approx(2 / 3)
    assert t.tp_rate == 0.0  # an imprecise segment does not detect the wall
    # A matched segment is never "consistent": that flag is for the unmatched.
    assert not match_segments([seg_x(2.0, -1.0, 1.0)], truths).consistent.any()


def test_endpoint_error_and_length_recovered():
    truths = [wall_x(2.0, -1.0, 1.0)]  # 2 m long
    # Two fragments covering [-0.9, 0.2] and [0.4, 1.05]: 1.1 + 0.6 = 1.7 m of 2 m,
    # outermost ends 0.1 m and 0.05 m from the true ends.
    segs = [seg_x(2.0, -0.9, 0.2), seg_x(2.0, 0.4, 1.05)]
    t = truth_metrics(segs, truths)
    assert t.n_fragments == 2 and t.fragments_per_wall == 2.0
    assert t.length_recovered == pytest.approx(1.7 / 2.0)
    assert t.endpoint_error == pytest.approx(0.5 * (0.1 + 0.05))
    # Overlapping fragments are not counted twice.
    both = truth_metrics([seg_x(2.0, -1.0, 0.5), seg_x(2.0, 0.0, 1.0)], truths)
    assert both.length_recovered == pytest.approx(1.0) and both.endpoint_error == pytest.approx(0.0, abs=1e-12)
    missed = truth_metrics([], truths)
    assert missed.length_recovered == 0.0 and np.isnan(missed.endpoint_error)


def test_a_segment_across_two_pieces_of_a_wall_detects_both():
    # A chair leg cuts the wall x = 2 at y = 0 into two eligible truths; one
    # segment recovers both, though it matches only the one it overlaps most.
    truths = [wall_x(2.0, -1.0, -0.01, n=30), wall_x(2.0, 0.01, 0.9, first=30, n=30)]
    seg = seg_x(2.0, -1.0, 0.9)
    m = match_segments([seg], truths)
    assert m.truth_of[0] == 0 and m.fragments.tolist() == [1, 0]
    assert m.covered.tolist() == [True, True]
    t = truth_metrics([seg], truths)
    assert t.tp_rate == 1.0
    # Both pieces are recovered whole, and the shadow between them is no wall
    # end: the endpoint error is the error at the two real ends (0 here).
    assert t.length_recovered == pytest.approx(1.0)
    assert t.n_endpoint_walls == 2 and t.endpoint_error == pytest.approx(0.0, abs=1e-12)
    short = truth_metrics([seg_x(2.0, -0.9, 0.8)], truths)  # 0.1 m short at both real ends
    assert short.endpoint_error == pytest.approx(0.1)
    assert short.length_recovered == pytest.approx((0.89 + 0.79) / (0.99 + 0.89))
    # A segment on the first piece only does not cover the second.
    assert match_segments([seg_x(2.0, -1.0, -0.1)], truths).covered.tolist() == [True, False]
    # Nor does one beside the wall.
    assert not match_segments([seg_x(2.3, -1.0, 0.9)], truths).covered.any()


def test_covariance_alpha_widens_the_tolerance_to_the_segments_own_ellipse():
    truths = [wall_x(2.0, -1.0, 1.0)]
    cov = np.diag([0.03**2, np.deg2rad(2.0) ** 2])  # a short, noisy fit
    off = seg_x(2.0, -1.0, 1.0, theta=np.deg2rad(3.0), cov=cov)  # 1.5 sigma, beyond the fixed 2 degrees
    far = seg_x(2.0, -1.0, 1.0, theta=np.deg2rad(9.0), cov=cov)  # 4.5 sigma
    assert match_segments([off], truths).truth_of[0] == -1
    m = match_segments([off, far], truths, covariance_alpha=0.0027)
    assert m.truth_of.tolist() == [0, -1]
    assert m.dtheta[0] == pytest.approx(np.deg2rad(3.0))
    t = truth_metrics([off, far], truths, covariance_alpha=0.0027)
    assert t.n_detected == 1 and t.n_false == 1
    # A precise segment gets no wider tolerance than the fixed one.
    tight = seg_x(2.0, -1.0, 1.0, theta=np.deg2rad(3.0), cov=np.diag([1e-6, 1e-6]))
    assert match_segments([tight], truths, covariance_alpha=0.0027).truth_of[0] == -1
    with pytest.raises(ConfigError, match="covariance_alpha"):
        match_segments([off], truths, covariance_alpha=1.0)


def test_single_beam_truths_and_zero_length_segments_do_not_break_the_metrics():
    # A wall piece seen by one beam (start == end) and a zero-length segment.
    one_beam = Truth(Line.from_params(2.0, 0.0), np.array([2.0, 0.5]), np.array([2.0, 0.5]), np.array([20]))
    truths = [wall_x(2.0, -1.0, 0.0, n=10), one_beam]
    t = truth_metrics([seg_x(2.0, -1.0, 0.6)], truths)
    assert t.tp_rate == 1.0 and np.isfinite(t.length_recovered) and np.isfinite(t.endpoint_error)
    dot = Segment(Line.from_params(2.0, 0.0, COV), np.array([2.0, -0.5]), np.array([2.0, -0.5]), np.array([5]))
    t = truth_metrics([dot], truths[:1])
    assert t.n_false == 0 and t.length_recovered == 0.0


def test_an_exact_match_through_the_origin_with_opposite_normals_has_nees_zero():
    # Both normals describe a line through the origin; with a zero (exact)
    # covariance any round-off in re-expressing the truth would read as inf.
    rng = np.random.default_rng(2)
    for theta in rng.uniform(-np.pi, np.pi, 50):
        line = Line(0.0, float(theta), np.zeros((2, 2)))
        twin = Line(0.0, float(np.angle(np.exp(1j * (theta + np.pi)))), np.zeros((2, 2)))
        d = line.direction
        seg = Segment(line, -d, d, np.arange(10))
        m = match_segments([seg], [Truth(twin, -d, d, np.arange(10))])
        assert m.nees.tolist() == [0.0]
