"""Matching extracted segments to ground truth, and the metrics that follow.

A truth segment is anything with ``.line`` (a :class:`~probseg.geometry.Line`),
``.start``, ``.end`` (shape (2,)) and ``.indices`` (the beams that hit it):
:class:`probseg.sim.TruthSegment` is one, and a hand-made
:class:`~probseg.geometry.Segment` is another.

An extracted segment matches a truth segment when

* its line is close: ``|Δrho| <= max_drho`` and ``|Δtheta| <= max_dtheta_deg``
  (wrapped), with ``Δ = extracted - truth``;
* and, the primary test, it lies along the truth: at least ``min_overlap`` of
  its length, projected onto the truth line, falls inside the truth's extent,
  or inside the extents of all truths with a close line together (a wall cut
  into pieces by a thin occluder is several truths; a segment across the
  pieces is still on the wall).

With ``covariance_alpha`` the line test is widened to a noise-aware one:
the line is also close when the truth lies inside the segment's own
covariance ellipse at that level (a short wall seen by a noisy sensor cannot
be fitted to 2°, however well its points are grouped).

Each extracted segment matches at most one truth, the close one with the
largest overlap (then the smallest normalised line difference); a truth may be
matched by several extracted fragments. The consistency of the segment's covariance
is the NEES ``e^T C_a^-1 e`` with both lines written as (offset at the segment's
midpoint, theta) (:func:`probseg.geometry.anchored_covariance`), which for a
consistent estimator follows a chi-square with 2 degrees of freedom: mean 2, and
95 % of the pairs inside the 95 % ellipse (NEES <= 5.99). In ``(Δrho, Δtheta)``
a correct fit of a short segment far from the origin would often fail: its
errors lie on a curve that bends out of the tangent ellipse.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, Iterable, Sequence

import numpy as np

from ..errors import ConfigError
from ..gating import chi2_threshold
from ..gaussian import mahalanobis_squared
from ..geometry import Segment, anchored_covariance, wrap_angle

__all__ = [
    "split_clutter", "Match", "TruthMetrics", "match_segments", "truth_metrics", "accumulate"]


@dataclass(frozen=True, eq=False)
class Match:
    """The matches of one scan.

    Attributes
    ----------
    truth_of : ndarray of int, shape (S,)
        For each extracted segment, the index of its truth segment, -1 for none.
    pairs : ndarray of int, shape (K, 2)
        ``(segment, truth)`` index pairs of the matches, in segment order.
    drho, dtheta : ndarray, shape (K,)
        Extracted minus truth, m and rad (wrapped). When the two normals point
        opposite ways (a line near the origin), the extracted line is compared
        in its equivalent form ``(-rho, theta + pi)``.
    overlap : ndarray, shape (K,)
        Fraction of the extracted segment's length inside the matched truth's
        extent.
    along : ndarray, shape (K,)
        Fraction inside the extents of all truths whose line is close (the
        quantity tested against ``min_overlap``).
    nees : ndarray, shape (K,)
        ``e^T C_a^-1 e`` at the extracted segment's midpoint ``a``: ``e`` is the
        truth's offset from ``a`` along the segment's normal and the angle
        difference, ``C_a`` the segment's covariance moved to ``a``; inf where
        that covariance is singular.
    fragments : ndarray of int, shape (T,)
        Number of extracted segments matched to each truth segment.
    consistent : ndarray of bool, shape (S,)
        For each *unmatched* extracted segment: whether it lies along a truth
        segment (``min_overlap`` of its length inside that truth's extent)
        whose line is inside its own covariance ellipse at level
        ``1 - consistent_alpha``, though outside the fixed tolerances. Such a
        segment is an imprecise detection of a real wall (typically a short,
        far one), not a phantom; :func:`truth_metrics` counts it apart.
        False for matched segments.
    extent : ndarray, shape (K, 2)
        Each matched segment's extent ``(lo, hi)`` along its truth's line
        direction, m (the coordinate of :attr:`truth_extent`).
    truth_extent : ndarray, shape (T, 2)
        Each truth segment's extent ``(lo, hi)`` along its own line direction, m.
    covered : ndarray of bool, shape (T,)
        For each truth segment: whether a matched extracted segment whose line
        is close to it covers at least ``min_overlap`` of its extent. A
        segment across two pieces of one wall (cut apart by a thin occluder)
        matches one of them but recovers both.
    on_truth : ndarray of bool, shape (S, T)
        Matched extracted segments whose line is close to a truth's and whose
        extent overlaps it: the segments that lie on that truth, whichever
        piece of the wall each is matched to.
    along_extent : ndarray, shape (S, T, 2)
        Each extracted segment's extent ``(lo, hi)`` along each truth's line
        direction, m (the coordinate of :attr:`truth_extent`).
    truth_along : ndarray, shape (T, T, 2)
        ``truth_along[j, k]``: truth ``k``'s extent along truth ``j``'s line
        direction, m.
    """

    truth_of: np.ndarray
    pairs: np.ndarray
    drho: np.ndarray
    dtheta: np.ndarray
    overlap: np.ndarray
    along: np.ndarray
    nees: np.ndarray
    fragments: np.ndarray
    consistent: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    extent: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    truth_extent: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    covered: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    on_truth: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=bool))
    along_extent: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 2)))
    truth_along: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 2)))


def _truth_list(truth: Any) -> Sequence[Any]:
    return tuple(getattr(truth, "segments", truth))


def _line_arrays(items: Sequence[Any]) -> tuple[np.ndarray, ...]:
    rho = np.array([float(s.line.rho) for s in items], dtype=np.float64)
    theta = np.array([float(s.line.theta) for s in items], dtype=np.float64)
    start = np.array([np.asarray(s.start, dtype=np.float64) for s in items]).reshape(-1, 2)
    end = np.array([np.asarray(s.end, dtype=np.float64) for s in items]).reshape(-1, 2)
    return rho, theta, start, end


def match_segments(
    segments: Sequence[Any],
    truth_segments: Any,
    *,
    max_drho: float = 0.05,
    max_dtheta_deg: float = 2.0,
    min_overlap: float = 0.5,
    consistent_alpha: float = 0.001,
    covariance_alpha: float | None = None,
) -> Match:
    """Match extracted segments to truth segments.

    Parameters
    ----------
    segments : sequence of Segment
        Extracted segments, with line covariances.
    truth_segments : sequence of truth segments, or an object with ``.segments``
        (a :class:`probseg.sim.GroundTruth`).
    max_drho : float
        Largest ``|Δrho|``, m.
    max_dtheta_deg : float
        Largest ``|Δtheta|``, degrees (wrapped).
    min_overlap : float
        Smallest fraction, in (0, 1], of the extracted segment's length that
        must project inside the extents of the truths with a close line. A
        zero-length extracted segment counts as fully inside when its point
        projects inside.
    consistent_alpha : float
        Level of the covariance test behind :attr:`Match.consistent`
        (0.001: NEES <= 13.8).
    covariance_alpha : float, optional
        When given, a segment's line is also close to a truth's when the
        truth lies inside the segment's own covariance ellipse at level
        ``1 - covariance_alpha`` (NEES ``<= chi2_2(1 - covariance_alpha)``;
        0.0027, the two-sided 3σ tail, gives 11.8), whatever the fixed
        tolerances say. A noise-aware tolerance: with a noisy sensor a
        perfect grouping of a short wall's points already misses the fixed
        2° (Schaefer et al.'s 3 cm sensor, 10 points over 0.5 m: σθ ≈ 3.8°),
        while a fit across two walls stays far outside its own small ellipse.
        The overlap rule applies as before. None (the default) keeps the
        fixed tolerances only.

    Returns
    -------
    Match

    Raises
    ------
    ConfigError
        On a threshold out of range.
    """
    if not (np.isfinite(max_drho) and max_drho > 0):
        raise ConfigError(f"max_drho must be finite and > 0, got {max_drho!r}")
    if not (np.isfinite(max_dtheta_deg) and 0 < max_dtheta_deg <= 180):
        raise ConfigError(f"max_dtheta_deg must be in (0, 180], got {max_dtheta_deg!r}")
    if not (0 < min_overlap <= 1):
        raise ConfigError(f"min_overlap must be in (0, 1], got {min_overlap!r}")
    if covariance_alpha is not None and not (0 < covariance_alpha < 1):
        raise ConfigError(f"covariance_alpha must be in (0, 1) or None, got {covariance_alpha!r}")
    truths = _truth_list(truth_segments)
    S, T = len(segments), len(truths)
    empty_f = np.empty(0, dtype=np.float64)
    if S == 0 or T == 0:
        return Match(np.full(S, -1, dtype=np.intp), np.empty((0, 2), dtype=np.intp), empty_f, empty_f,
                     empty_f, empty_f, empty_f, np.zeros(T, dtype=np.intp), np.zeros(S, dtype=bool),
                     covered=np.zeros(T, dtype=bool), on_truth=np.zeros((S, T), dtype=bool),
                     along_extent=np.zeros((S, T, 2)), truth_along=np.zeros((T, T, 2)))
    s_rho, s_theta, s_start, s_end = _line_arrays(segments)
    t_rho, t_theta, t_start, t_end = _line_arrays(truths)
    dtheta = wrap_angle(s_theta[:, None] - t_theta[None, :])
    # Opposite normals describe the same line with rho of the other sign.
    flip = np.abs(dtheta) > np.pi / 2
    drho = np.where(flip, -s_rho[:, None], s_rho[:, None]) - t_rho[None, :]
    dtheta = np.where(flip, wrap_angle(dtheta + np.pi), dtheta)
    # Overlap along each truth line: project both extents onto its direction.
    t_dir = np.stack((-np.sin(t_theta), np.cos(t_theta)), axis=-1)  # (T, 2)
    ts0, ts1 = np.einsum("tk,tk->t", t_start, t_dir), np.einsum("tk,tk->t", t_end, t_dir)
    t_lo, t_hi = np.minimum(ts0, ts1), np.maximum(ts0, ts1)
    ss0, ss1 = s_start @ t_dir.T, s_end @ t_dir.T  # (S, T)
    ta0, ta1 = t_dir @ t_start.T, t_dir @ t_end.T  # (T, T): truth k along truth j's direction
    s_lo, s_hi = np.minimum(ss0, ss1), np.maximum(ss0, ss1)
    inside = np.clip(np.minimum(s_hi, t_hi[None, :]) - np.maximum(s_lo, t_lo[None, :]), 0.0, None)
    span = s_hi - s_lo
    with np.errstate(divide="ignore", invalid="ignore"):
        point_in = ((s_lo >= t_lo[None, :]) & (s_lo <= t_hi[None, :])).astype(np.float64)
        overlap = np.where(span > 0, inside / span, point_in)
    close = (np.abs(drho) <= max_drho) & (np.abs(dtheta) <= np.deg2rad(max_dtheta_deg))
    seg_cov = np.array([np.asarray(s.line.cov, dtype=np.float64) for s in segments]).reshape(S, 2, 2)
    pair_nees = _pair_nees(s_rho, s_theta, 0.5 * (s_start + s_end), seg_cov, t_rho, t_theta, flip, dtheta)
    if covariance_alpha is not None:
        close |= pair_nees <= chi2_threshold(covariance_alpha, 2)
    # Pieces of one wall cut apart by a thin occluder (a chair leg hiding one
    # beam) are separate truths; a segment across them lies along the wall all
    # the same, so its overlap counts with every close truth.
    along = np.where(close, overlap, 0.0).sum(axis=1)
    ok = close & (along[:, None] >= min_overlap)
    # Best truth: the largest overlap, then the smallest normalised line difference.
    score = np.where(ok, overlap - 1e-6 * (np.abs(drho) / max_drho + np.abs(dtheta) / np.deg2rad(max_dtheta_deg)),
                     -np.inf)
    best = np.argmax(score, axis=1)
    matched = ok[np.arange(S), best]
    truth_of = np.where(matched, best, -1).astype(np.intp)
    seg = np.flatnonzero(matched)
    tr = best[seg]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_span = t_hi - t_lo
        t_point_in = ((t_lo[None, :] >= s_lo) & (t_lo[None, :] <= s_hi)).astype(np.float64)
        cover = np.where(t_span[None, :] > 0, inside / t_span[None, :], t_point_in)
    covered = (close & matched[:, None] & (cover >= min_overlap)).any(axis=0)
    e_rho, e_theta = drho[seg, tr], dtheta[seg, tr]
    nees = pair_nees[seg, tr] if seg.size else empty_f
    consistent = np.zeros(S, dtype=bool)
    loose = np.flatnonzero(~matched)
    if loose.size:
        near = (overlap[loose] >= min_overlap) & (pair_nees[loose] <= chi2_threshold(consistent_alpha, 2))
        consistent[loose] = near.any(axis=1)
    return Match(
        truth_of=truth_of,
        pairs=np.column_stack((seg, tr)).astype(np.intp),
        drho=e_rho,
        dtheta=e_theta,
        overlap=overlap[seg, tr],
        along=along[seg],
        nees=nees,
        fragments=np.bincount(tr, minlength=T).astype(np.intp),
        consistent=consistent,
        extent=np.column_stack((s_lo[seg, tr], s_hi[seg, tr])),
        truth_extent=np.column_stack((t_lo, t_hi)),
        covered=covered,
        on_truth=close & matched[:, None] & ((inside > 0) | ((t_span[None, :] == 0) & (t_point_in > 0))
                                              | ((span == 0) & (point_in > 0))),
        along_extent=np.stack((s_lo, s_hi), axis=-1),
        truth_along=np.stack((np.minimum(ta0, ta1), np.maximum(ta0, ta1)), axis=-1),
    )


def _pair_nees(s_rho: np.ndarray, s_theta: np.ndarray, anchor: np.ndarray, cov: np.ndarray,
               t_rho: np.ndarray, t_theta: np.ndarray, flip: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
    """NEES of every (segment, truth) pair, shape (S, T), at each segment's midpoint.

    Both lines are written as ``(offset at the anchor, theta)``
    (:func:`probseg.geometry.anchored_covariance`): the segment's covariance
    moved there, and the truth with its normal on the segment's side (``(-rho,
    -n)`` where the normals are opposite: a sign, so that an exact match stays
    exactly 0), its offset exact; ``dtheta`` is the pairs' wrapped angle
    difference on that side. In ``(rho, theta)`` a short segment far from the
    origin would fail against its own wall for the curvature of that
    parametrisation alone.
    """
    Ca = anchored_covariance(s_theta, cov, anchor)
    sign = np.where(flip, -1.0, 1.0)
    ax, ay = anchor[:, 0][:, None], anchor[:, 1][:, None]
    own = s_rho - (anchor[:, 0] * np.cos(s_theta) + anchor[:, 1] * np.sin(s_theta))  # ~0: on its line
    truth = sign * (t_rho[None, :] - (ax * np.cos(t_theta)[None, :] + ay * np.sin(t_theta)[None, :]))
    e_offset = own[:, None] - truth
    e_theta = dtheta
    Cs = np.broadcast_to(Ca[:, None], (*e_offset.shape, 2, 2))
    with np.errstate(invalid="ignore"):
        return mahalanobis_squared(np.stack((e_offset, e_theta), axis=-1), Cs)


@dataclass(frozen=True)
class TruthMetrics:
    """Detection and accuracy against ground truth, summable over scans.

    Holds counts and sums only, so that :meth:`combine` over a log of any
    length needs constant memory; the rates and spreads are properties.

    Attributes
    ----------
    n_scans : int
    n_truth : int
        Eligible truth segments (at least ``min_length`` long with at least
        ``min_hits`` beams).
    n_detected : int
        Eligible truth segments matched by at least one extracted segment, or
        covered by one matched to another piece of the same line
        (:attr:`Match.covered`).
    n_fragments : int
        Extracted segments matched to eligible truth segments.
    n_extracted : int
        Extracted segments.
    n_false : int
        Extracted segments that match no truth segment (eligible or not: a
        true but short wall is not a false positive).
    n_imprecise : int
        Those of ``n_false`` that lie along a truth segment whose line is
        inside their own covariance ellipse (:attr:`Match.consistent`):
        honest but imprecise detections, mostly short far walls. The rest,
        ``n_false - n_imprecise``, are phantoms (:attr:`TruthMetrics.phantom_rate`).
    n_pairs : int
        Matched pairs, with any truth segment; the error statistics below are
        over these.
    sum_drho, sumsq_drho, sum_dtheta, sumsq_dtheta : float
        Sums of the errors and of their squares (m, rad).
    n_nees_finite : int
        Pairs with a finite NEES (a singular covariance gives inf).
    sum_nees : float
        Sum of the finite NEES values.
    n_covered : int
        Pairs with NEES at most the chi-square quantile of ``coverage_level``.
    coverage_level : float
        Probability of the covariance ellipse (0.95: NEES <= 5.99).
    sum_truth_length, sum_recovered_length : float
        Length of the eligible truth segments, and the part of it covered by
        the matched segments that lie on them (:attr:`Match.on_truth`: the
        union of their extents along the wall, clipped to the wall), m.
    n_endpoint_walls : int
        Detected eligible truth segments with at least one real end (see
        ``sum_endpoint_error``), over which the endpoint error is taken.
    sum_endpoint_error : float
        Per detected wall, the mean distance along the wall between its true
        ends and the outermost ends of the matched segments on it, m, summed.
        An end where those segments run on onto another piece of the same
        line (the shadow of an occluder) is not a real end and is left out.
    """

    n_scans: int = 0
    n_truth: int = 0
    n_detected: int = 0
    n_fragments: int = 0
    n_extracted: int = 0
    n_false: int = 0
    n_imprecise: int = 0
    n_pairs: int = 0
    sum_drho: float = 0.0
    sumsq_drho: float = 0.0
    sum_dtheta: float = 0.0
    sumsq_dtheta: float = 0.0
    n_nees_finite: int = 0
    sum_nees: float = 0.0
    n_covered: int = 0
    coverage_level: float = 0.95
    sum_truth_length: float = 0.0
    sum_recovered_length: float = 0.0
    n_endpoint_walls: int = 0
    sum_endpoint_error: float = 0.0

    # -- rates (NaN when the denominator is 0: there is nothing to rate) --------
    @property
    def tp_rate(self) -> float:
        """Detected / eligible truth segments; NaN without eligible truth."""
        return self.n_detected / self.n_truth if self.n_truth else float("nan")

    @property
    def fp_rate(self) -> float:
        """Unmatched / extracted segments; NaN without extracted segments."""
        return self.n_false / self.n_extracted if self.n_extracted else float("nan")

    @property
    def phantom_rate(self) -> float:
        """Segments that match no truth even within their covariance / extracted; NaN without segments."""
        return (self.n_false - self.n_imprecise) / self.n_extracted if self.n_extracted else float("nan")

    @property
    def length_recovered(self) -> float:
        """Covered / total length of the eligible truth walls (1 is ideal); NaN without eligible truth."""
        return self.sum_recovered_length / self.sum_truth_length if self.sum_truth_length > 0 else float("nan")

    @property
    def endpoint_error(self) -> float:
        """Mean endpoint error of the detected eligible walls, m; NaN when none detected."""
        return self.sum_endpoint_error / self.n_endpoint_walls if self.n_endpoint_walls else float("nan")

    @property
    def fragments_per_wall(self) -> float:
        """Matched extracted segments per detected truth segment (1 is ideal); NaN when none detected."""
        return self.n_fragments / self.n_detected if self.n_detected else float("nan")

    def _mean(self, total: float) -> float:
        return total / self.n_pairs if self.n_pairs else float("nan")

    def _std(self, total: float, squares: float) -> float:
        if not self.n_pairs:
            return float("nan")
        m = total / self.n_pairs
        return float(np.sqrt(max(squares / self.n_pairs - m * m, 0.0)))

    @property
    def mean_drho(self) -> float:
        """Mean Δrho (bias), m; NaN without pairs."""
        return self._mean(self.sum_drho)

    @property
    def sigma_drho(self) -> float:
        """Standard deviation of Δrho over the pairs (ddof 0), m; NaN without pairs."""
        return self._std(self.sum_drho, self.sumsq_drho)

    @property
    def rms_drho(self) -> float:
        """Root mean square of Δrho, m; NaN without pairs."""
        return float(np.sqrt(self._mean(self.sumsq_drho)))

    @property
    def mean_dtheta(self) -> float:
        """Mean Δtheta (bias), rad; NaN without pairs."""
        return self._mean(self.sum_dtheta)

    @property
    def sigma_dtheta(self) -> float:
        """Standard deviation of Δtheta over the pairs (ddof 0), rad; NaN without pairs."""
        return self._std(self.sum_dtheta, self.sumsq_dtheta)

    @property
    def rms_dtheta(self) -> float:
        """Root mean square of Δtheta, rad; NaN without pairs."""
        return float(np.sqrt(self._mean(self.sumsq_dtheta)))

    @property
    def mean_nees(self) -> float:
        """Mean of the finite NEES values (2 for a consistent covariance); NaN when none."""
        return self.sum_nees / self.n_nees_finite if self.n_nees_finite else float("nan")

    @property
    def coverage(self) -> float:
        """Fraction of pairs inside the ``coverage_level`` ellipse; NaN without pairs.

        Near ``coverage_level`` when the covariances are consistent.
        """
        return self.n_covered / self.n_pairs if self.n_pairs else float("nan")

    @classmethod
    def combine(cls, parts: Iterable["TruthMetrics"]) -> "TruthMetrics":
        """Sum the counts and sums of many scans' metrics.

        Raises
        ------
        ConfigError
            When the parts use different coverage levels.
        """
        items = list(parts)
        if not items:
            return cls()
        level = items[0].coverage_level
        if any(p.coverage_level != level for p in items):
            raise ConfigError("TruthMetrics.combine: the parts use different coverage levels")
        totals = {f.name: sum(getattr(p, f.name) for p in items) for f in fields(cls) if f.name != "coverage_level"}
        return cls(**totals, coverage_level=level)

    def to_dict(self) -> dict[str, float]:
        """Counts and derived figures as plain Python numbers."""
        out: dict[str, float] = {f.name: getattr(self, f.name) for f in fields(self)}
        for name in ("tp_rate", "fp_rate", "phantom_rate", "length_recovered", "endpoint_error", "fragments_per_wall", "mean_drho", "sigma_drho", "rms_drho",
                     "mean_dtheta", "sigma_dtheta", "rms_dtheta", "mean_nees", "coverage"):
            out[name] = float(getattr(self, name))
        return out


def truth_metrics(
    segments: Sequence[Any],
    truth_segments: Any,
    *,
    max_drho: float = 0.05,
    max_dtheta_deg: float = 2.0,
    min_overlap: float = 0.5,
    min_length: float = 0.0,
    min_hits: int = 0,
    coverage_level: float = 0.95,
    covariance_alpha: float | None = None,
) -> TruthMetrics:
    """Detection, accuracy and covariance consistency of one scan's segments.

    Parameters
    ----------
    segments : sequence of Segment
    truth_segments : sequence of truth segments, or an object with ``.segments``
    max_drho, max_dtheta_deg, min_overlap : float
        Matching thresholds, see :func:`match_segments`.
    min_length : float
        Truth segments shorter than this, m, are not counted in the
        true-positive rate (the thesis's 0.1 m makes a fair reference).
    min_hits : int
        Truth segments hit by fewer beams are not counted (the thesis's 5).
    coverage_level : float
        Probability of the covariance ellipse for :attr:`TruthMetrics.coverage`.
    covariance_alpha : float, optional
        Also match within each segment's own covariance ellipse, see
        :func:`match_segments`.

    Returns
    -------
    TruthMetrics
    """
    if not (0 < coverage_level < 1):
        raise ConfigError(f"coverage_level must be in (0, 1), got {coverage_level!r}")
    truths = _truth_list(truth_segments)
    m = match_segments(segments, truths, max_drho=max_drho, max_dtheta_deg=max_dtheta_deg, min_overlap=min_overlap,
                       covariance_alpha=covariance_alpha)
    length = np.array([float(np.hypot(*(np.asarray(t.end) - np.asarray(t.start)))) for t in truths])
    hits = np.array([np.asarray(t.indices).size for t in truths])
    eligible = (length >= min_length) & (hits >= min_hits) if truths else np.zeros(0, dtype=bool)
    finite = np.isfinite(m.nees)
    recovered, end_error, n_end = 0.0, 0.0, 0
    found = (m.fragments > 0) | m.covered
    for j in np.flatnonzero(eligible & found):
        lo, hi = m.truth_extent[j]
        # Every matched segment lying on this piece counts, also one matched
        # to another piece of the same wall (across an occluder's shadow).
        on = m.on_truth[:, j]
        if not on.any():
            continue
        pieces = m.along_extent[on, j]
        recovered += _union_length(np.clip(pieces, lo, hi))
        # An end of the piece where those segments run on onto another piece
        # of the line is an occluder's shadow, not the wall's end: only the
        # real ends count towards the endpoint error.
        others = np.flatnonzero(m.on_truth[on].any(axis=0))
        others = others[others != j]
        below = bool(np.any(m.truth_along[j, others, 1] <= lo + 1e-9))
        above = bool(np.any(m.truth_along[j, others, 0] >= hi - 1e-9))
        errors = ([] if below else [abs(float(pieces[:, 0].min()) - lo)]) + \
                 ([] if above else [abs(float(pieces[:, 1].max()) - hi)])
        if errors:
            end_error += float(np.mean(errors))
            n_end += 1
    return TruthMetrics(
        n_scans=1,
        n_truth=int(eligible.sum()),
        n_detected=int(np.count_nonzero(eligible & found)),
        n_fragments=int(m.fragments[eligible].sum()),
        n_extracted=len(segments),
        n_false=int(np.count_nonzero(m.truth_of < 0)),
        n_imprecise=int(np.count_nonzero(m.consistent)),
        n_pairs=int(m.pairs.shape[0]),
        sum_drho=float(m.drho.sum()),
        sumsq_drho=float(m.drho @ m.drho),
        sum_dtheta=float(m.dtheta.sum()),
        sumsq_dtheta=float(m.dtheta @ m.dtheta),
        n_nees_finite=int(finite.sum()),
        sum_nees=float(m.nees[finite].sum()),
        n_covered=int(np.count_nonzero(m.nees <= chi2_threshold(1.0 - coverage_level, 2))),
        coverage_level=float(coverage_level),
        sum_truth_length=float(length[eligible].sum()) if truths else 0.0,
        sum_recovered_length=float(recovered),
        n_endpoint_walls=n_end,
        sum_endpoint_error=float(end_error),
    )


def _union_length(intervals: np.ndarray) -> float:
    """Total length of the union of closed intervals, shape (K, 2)."""
    if intervals.size == 0:
        return 0.0
    iv = intervals[np.argsort(intervals[:, 0])]
    total, cur_lo, cur_hi = 0.0, float(iv[0, 0]), float(iv[0, 1])
    for lo, hi in iv[1:]:
        if lo > cur_hi:
            total += cur_hi - cur_lo
            cur_lo, cur_hi = float(lo), float(hi)
        else:
            cur_hi = max(cur_hi, float(hi))
    return total + cur_hi - cur_lo


def accumulate(metrics: Iterable[TruthMetrics]) -> TruthMetrics:
    """The metrics of many scans together; see :meth:`TruthMetrics.combine`."""
    return TruthMetrics.combine(metrics)


def split_clutter(segments: Sequence[Segment], truth: Any) -> tuple[list[Segment], int]:
    """Separate segments that lie mostly on round objects (people, table legs).

    The simulator's truth knows which beams hit a circle. A segment whose
    members are mostly such beams is a line fitted to clutter: it is neither a
    wall found nor a phantom wall, so the experiments report it separately
    (``clutter_rate``) instead of as a false positive.

    Returns
    -------
    walls : list of Segment
        The other segments.
    n_clutter : int
    """
    hit_id = np.asarray(getattr(truth, "hit_id", ()))
    n_walls = int(getattr(truth, "n_walls", 0))
    if hit_id.size == 0:
        return list(segments), 0
    walls, clutter = [], 0
    for s in segments:
        on_circles = np.count_nonzero(hit_id[np.asarray(s.indices)] >= n_walls)
        if 2 * on_circles > s.n_points:
            clutter += 1
        else:
            walls.append(s)
    return walls, clutter
