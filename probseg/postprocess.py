"""Postprocessing: from point groups to checked segments (thesis §6).

Every segmenter hands its point groups to the same chain of small stages:

1. :func:`split_gaps` splits a group at a distance gap (a door) or at more
   than ``max_invalid`` missing beam indices (§6.1);
2. :func:`assign_corners` gives a beam two neighbouring groups share to the
   side it lies on, and :func:`trim_ends` drops end members off the line of
   the others (beyond the thesis);
3. :func:`drop_small` drops groups with fewer than ``min_points`` (§6.1);
4. :func:`split_inconsistent` splits a group whose residuals its points'
   covariances cannot explain, and :func:`merge_consistent` joins
   neighbours that one line explains (beyond the thesis);
5. :func:`fit_groups` fits each group's line with its covariance, by total
   least squares or the EIF (§6.2);
6. :func:`resolve_overlaps` merges, cuts or erases groups whose beam-index
   ranges overlap (§6.3), and :func:`refine_ends` then moves a group's end
   to where it and the points beyond fit two lines best, and fits the
   groups it changed again (beyond the thesis);
7. :func:`acquire_endpoints` turns each fitted group into a segment whose
   endpoints are the projections of its extreme members (§6.4), and
   :func:`close_corners` ends the two sides of an assigned corner at their
   lines' intersection;
8. :func:`check_length` drops segments that are too short or too sparse (§6.5).

:func:`postprocess` chains them. Each stage that removes something says what
it removed in its diagnostics; nothing is dropped silently.

The stages work on beam indices into the original scan, as the segmenters'
groups do; positions into :class:`~probseg.gaussian.ScanPoints` are found with
one ``searchsorted`` for all groups at once.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from . import _compiled
from .errors import ConfigError, FitError, ShapeError
from .fitting import _TLS_EPS, _tls_trusted, _trusted_points
from .gating import (EuclideanGate, Gate, MahalanobisGate, _chi2_table, _family_threshold, accept_jointly,
                     chi2_thresholds)
from .gaussian import ScanPoints, point_line_residual_variance
from .geometry import Line, Segment, normalize_line
from .preprocess import _cos_deg, spacing_excess
from .segmenters.base import PointGroup, first_distinct

__all__ = [
    "SegmentCriteria",
    "FittedGroup",
    "StageResult",
    "PostprocessResult",
    "split_gaps",
    "drop_small",
    "assign_corners",
    "trim_ends",
    "fit_groups",
    "split_inconsistent",
    "resolve_overlaps",
    "merge_consistent",
    "refine_ends",
    "acquire_endpoints",
    "close_corners",
    "check_length",
    "postprocess",
]

_FITS = ("tls", "eif")
_EPS = float(np.finfo(np.float64).eps)


@dataclass(frozen=True)
class SegmentCriteria:
    """What a point group must satisfy to become a segment (thesis §3.4).

    Defaults are the common parameters of the thesis's comparison (§8.1).

    Parameters
    ----------
    min_points : int
        Minimum number of points of a group (§6.1; 5 in §8.1, 5-10 worked).
        At least 2, since a line needs two points.
    gap_gate : Gate
        The inter-segment distance test between adjacent members (§6.1).
        The default ``EuclideanGate(per_metre=0.05)`` is §8.1's 0.05 m per m,
        taken relative to the mean range of the two points.
    max_invalid : int
        Maximum number of missing beam indices between adjacent members
        (§3.4 "Number of Invalid Points"; 2 in §8.1, 2-4 worked). Members
        ``k`` beams apart have ``k - 1`` missing beams between them.
    min_length : float
        Minimum segment length, m (§6.5; 0.1 m in §8.1).
    min_density : float or None
        Minimum density, points per metre (§3.4): a segment whose mean member
        spacing ``length / (n_points - 1)`` exceeds ``1 / min_density`` is
        dropped. None disables the check, as in §8.1.
    merge_gate : Gate
        The point-line test of the overlap merge (§6.3, the thesis's
        DIST_EPS); every member must pass it against the merged line. Default
        ``EuclideanGate(0.05)``.
    gap_max_incidence_deg : float
        For a variance gate on gaps only: the steepest incidence, degrees, at
        which a continuous surface is still expected. The gap test is run on
        the part of the difference beyond the spacing such a surface gives
        (:func:`probseg.preprocess.spacing_excess`).
    consistency_gate : MahalanobisGate or None
        The fit-consistency test of :func:`split_inconsistent`: a fitted
        group whose normalised residual sum exceeds the chi-square quantile
        at level ``1 - alpha`` with ``n - 2`` degrees of freedom, with the
        point variances plus ``model_sigma**2``, is split where two lines fit
        best. Default ``MahalanobisGate(alpha=0.001, model_sigma=0.01)``:
        the 1 cm model term, the pipeline's Mahalanobis default, absorbs the
        centimetre a real wall departs from a plane. None disables the stage
        (the thesis has no such check).
    merge_alpha : float
        Level of :func:`merge_consistent`'s junction test (one line against
        two meeting at the junction, chi-square with 2 degrees of freedom).
        Default 0.05, not the split's 0.001: a wrong merge makes one line
        across a corner, a wrong refusal leaves two correct pieces of one
        wall, so a merge asks for the stronger evidence. On 200 random
        polygons (3 cm noise) Split & Merge's FP rate falls from 0.104 to
        0.087; the SICK worlds' figures barely move.
    end_gate : MahalanobisGate or None
        The test of :func:`trim_ends`: a group's first or last member whose
        residual to the line of the other members fails it (chi-square, one
        degree of freedom, Šidák level for the two ends) is dropped. Default
        ``MahalanobisGate(alpha=0.001, model_sigma=0.0)``: an end point is
        compared with its own neighbours, where no bending of a long wall
        needs absorbing. None disables the stage.
    max_end_trim : int
        At most this many members leave each end of a group (default 4: a door
        jamb seen at grazing incidence gives up to four points on a leaf's end),
        in :func:`trim_ends` and in :func:`refine_ends`.
    refine_ends : bool or None
        Whether :func:`refine_ends` moves a group's end to the maximum
        likelihood boundary between its line and the line of the points
        beyond (it needs ``consistency_gate``). None (the default) leaves it
        to the segmenter: :func:`probseg.pipeline.segment` turns it on for
        the segmenters whose ``refines_ends`` is True, those whose groups are
        the points in a band around a line (RANSAC, RANSAC with split, Hough
        by revoting, EM), and :func:`postprocess` called alone reads None as
        off. On 200 random polygons (3 cm noise, seeds 3-6) it takes RANSAC's
        FP rate from 0.115-0.128 to 0.073-0.086 and Hough by revoting's from
        0.110-0.123 to 0.083-0.089; on the first 60 scans of four Radish logs
        the fraction of rays that hit a segment falls by 0.003-0.020, and
        next to a door jamb it takes a face's corner beam (see
        docs/processing.md).
    drop_duplicates : bool
        Whether a group that repeats another's beams exactly is dropped
        before the fits (Hough by neighbourship hands over about half of its
        groups twice). The count is in the ``split_gaps`` diagnostics
        (``n_duplicates``).
    assign_corners : bool
        Whether :func:`assign_corners` gives a beam that two neighbouring
        groups share (a Split & Merge vertex) to the one side it lies on, and
        :func:`close_corners` then ends both segments at their lines'
        intersection. False keeps the shared beam in both fits.
    extreme_search : bool
        Whether :func:`acquire_endpoints` takes the extreme members along the
        line (§6.4 "Endpoint Optimization") or the first and last in beam
        order.
    max_overlap_rounds : int
        Safety bound on the overlap resolutions of one scan; each resolution
        removes a group or points, so the bound is never reached in practice.

    Raises
    ------
    ConfigError
        On a value out of its range.
    """

    min_points: int = 5
    gap_gate: Gate = EuclideanGate(per_metre=0.05)
    max_invalid: int = 2
    min_length: float = 0.1
    min_density: float | None = None
    merge_gate: Gate = EuclideanGate(threshold=0.05)
    gap_max_incidence_deg: float = 80.0
    consistency_gate: MahalanobisGate | None = MahalanobisGate(alpha=0.001, model_sigma=0.01)
    merge_alpha: float = 0.05
    end_gate: MahalanobisGate | None = MahalanobisGate(alpha=0.001, model_sigma=0.0)
    max_end_trim: int = 4
    refine_ends: bool | None = None
    drop_duplicates: bool = True
    assign_corners: bool = True
    extreme_search: bool = True
    max_overlap_rounds: int = 1000

    def __post_init__(self) -> None:
        if int(self.min_points) != self.min_points or self.min_points < 2:
            raise ConfigError(f"SegmentCriteria.min_points must be an integer >= 2, got {self.min_points!r}")
        if int(self.max_invalid) != self.max_invalid or self.max_invalid < 0:
            raise ConfigError(f"SegmentCriteria.max_invalid must be an integer >= 0, got {self.max_invalid!r}")
        if not (np.isfinite(self.min_length) and self.min_length >= 0):
            raise ConfigError(f"SegmentCriteria.min_length must be finite and >= 0, got {self.min_length!r}")
        if self.min_density is not None and not (np.isfinite(self.min_density) and self.min_density > 0):
            raise ConfigError(f"SegmentCriteria.min_density must be None or > 0, got {self.min_density!r}")
        if not (np.isfinite(self.gap_max_incidence_deg) and 0 <= self.gap_max_incidence_deg < 90):
            raise ConfigError(
                f"SegmentCriteria.gap_max_incidence_deg must be in [0, 90), got {self.gap_max_incidence_deg!r}"
            )
        if int(self.max_overlap_rounds) != self.max_overlap_rounds or self.max_overlap_rounds < 1:
            raise ConfigError(f"SegmentCriteria.max_overlap_rounds must be >= 1, got {self.max_overlap_rounds!r}")
        for name in ("gap_gate", "merge_gate"):
            if not isinstance(getattr(self, name), Gate):
                raise ConfigError(f"SegmentCriteria.{name} must be a Gate, got {type(getattr(self, name)).__name__}")
        for name in ("consistency_gate", "end_gate"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, MahalanobisGate):
                raise ConfigError(f"SegmentCriteria.{name} must be a MahalanobisGate or None, got "
                                  f"{type(value).__name__}")
        if self.refine_ends is not None and not isinstance(self.refine_ends, (bool, np.bool_)):
            raise ConfigError(f"SegmentCriteria.refine_ends must be True, False or None, got {self.refine_ends!r}")
        if int(self.max_end_trim) != self.max_end_trim or self.max_end_trim < 0:
            raise ConfigError(f"SegmentCriteria.max_end_trim must be an integer >= 0, got {self.max_end_trim!r}")
        if (isinstance(self.merge_alpha, bool) or not isinstance(self.merge_alpha, (int, float, np.floating))
                or not 0.0 < float(self.merge_alpha) < 1.0):
            raise ConfigError(f"SegmentCriteria.merge_alpha must be in (0, 1), got {self.merge_alpha!r}")


@dataclass(frozen=True, eq=False)
class FittedGroup:
    """A point group with its fitted line (§6.2).

    Attributes
    ----------
    indices : ndarray of int
        Sorted beam indices of the members.
    line : Line
        The fitted line with its covariance.
    """

    indices: np.ndarray
    line: Line

    def __len__(self) -> int:
        return int(self.indices.size)


@dataclass(frozen=True, eq=False)
class StageResult:
    """What a stage kept, and what it did.

    Attributes
    ----------
    items : tuple
        The kept groups, fitted groups or segments.
    diagnostics : dict
        Counts and beam indices of what the stage removed, split or merged.
    """

    items: tuple
    diagnostics: dict[str, Any] = field(default_factory=dict)

    def __iter__(self):  # lets ``items, diagnostics = stage(...)`` unpack
        return iter((self.items, self.diagnostics))


@dataclass(frozen=True, eq=False)
class PostprocessResult:
    """The segments of one scan and what each stage did.

    Attributes
    ----------
    segments : tuple of Segment
        Sorted by first beam index.
    diagnostics : dict
        One entry per stage (``split_gaps``, ``assign_corners``,
        ``trim_ends``, ``drop_small``, ``split_inconsistent``,
        ``merge_consistent``, ``refine_ends``, ``resolve_overlaps``, ``close_corners``,
        ``check_length``) with its counts and indices, plus
        ``removed_points``: beam indices that were in some input group and
        are in no output segment, per stage that removed them.
    """

    segments: tuple[Segment, ...]
    diagnostics: dict[str, Any]


# -- helpers -------------------------------------------------------------------

def _indices_of(group: Any) -> np.ndarray:
    # The chain passes index arrays from stage to stage: hand them straight on.
    if type(group) is np.ndarray and group.dtype == np.intp:
        return group
    return np.asarray(getattr(group, "indices", group), dtype=np.intp)


def _sized(arrays: Sequence[np.ndarray]) -> np.ndarray:
    """The group bounds of ``arrays`` laid end to end (as :func:`_flatten` returns them)."""
    bounds = np.zeros(len(arrays) + 1, dtype=np.intp)
    np.cumsum([a.size for a in arrays], out=bounds[1:])
    return bounds


def _flatten(points: ScanPoints, groups: Sequence[Any]) -> tuple[np.ndarray, np.ndarray]:
    """Positions into ``points`` of all groups' members, concatenated, and the group bounds.

    One ``searchsorted`` for all groups; group ``k`` is ``flat[bounds[k]:bounds[k + 1]]``.
    """
    arrays = [_indices_of(g) for g in groups]
    bounds = _sized(arrays)
    if not arrays:
        return np.empty(0, dtype=np.intp), bounds
    return points.positions_of(np.concatenate(arrays)), bounds


def _positions(points: ScanPoints, groups: Sequence[Any]) -> list[np.ndarray]:
    """Positions into ``points`` of each group's beam indices, in one search."""
    flat, bounds = _flatten(points, groups)
    b = bounds.tolist()
    return [flat[lo:hi] for lo, hi in zip(b[:-1], b[1:])]


def _gap_breaks(
    points: ScanPoints, pos: np.ndarray, criteria: SegmentCriteria, gate: Gate
) -> tuple[np.ndarray, np.ndarray]:
    """Where adjacent members of one concatenated position array are too far apart.

    Returns two masks over the ``pos.size - 1`` adjacent pairs: the distance
    breaks and the index-gap breaks (only where the distance passed, as in the
    thesis's ``continue``).
    """
    kernels = _compiled.kernels("postprocess")
    kernel_gate = _compiled.gate_parameters(gate, dof=2)
    if kernels is not None and pos.size and kernel_gate is not None:
        far, gap, status = kernels["gap_breaks"](
            np.ascontiguousarray(points.xy), np.ascontiguousarray(points.cov.reshape(-1, 4)),
            np.ascontiguousarray(points.polar[:, 0]), np.ascontiguousarray(points.polar[:, 1]),
            np.ascontiguousarray(points.indices), np.ascontiguousarray(pos, dtype=np.intp), *kernel_gate,
            float(_cos_deg(criteria.gap_max_incidence_deg)), int(criteria.max_invalid))
        if status == _compiled.OK:
            return far, gap
    # Rows gathered once with take() (several times faster than fancy indexing), then shifted.
    xy = points.xy.take(pos, axis=0)
    diff = xy[1:] - xy[:-1]
    r = points.polar[:, 0].take(pos)
    ra, rb = r[:-1], r[1:]
    if gate.needs_variance:
        phi = points.polar[:, 1].take(pos)
        cov = points.cov.take(pos, axis=0)
        excess = spacing_excess(diff, ra, rb, phi[1:] - phi[:-1], criteria.gap_max_incidence_deg)
        near = gate.accept(excess, cov[:-1] + cov[1:], dof=2)
    else:
        near = gate.accept(diff, dof=2, ranges=0.5 * (ra + rb))
    # Members k beams apart have k - 1 missing beams between them. The
    # thesis's pseudo-code splits when ind_dist < MAX_NUM_INV, the wrong way round.
    beams = points.indices.take(pos)
    missing = beams[1:] - beams[:-1] - 1
    return ~near, near & (missing > criteria.max_invalid)


def _fit(xy: np.ndarray, cov: np.ndarray, method: str) -> Line:
    from . import fitting

    if method == "tls":
        return fitting.fit_line_tls(xy, cov)
    return fitting.fit_line_eif_closed_form(xy, cov)


def _fit_many(points: ScanPoints, flat: np.ndarray, bounds: np.ndarray, method: str) -> list[Line]:
    """The fits of :func:`_fit` for many groups at once.

    The same sums as :func:`probseg.fitting.fit_line_tls` and
    :func:`probseg.fitting.fit_line_eif_closed_form` (one pass from the TLS
    line), taken per group with ``np.add.reduceat`` over the concatenated
    members ``flat`` (group ``k`` is ``flat[bounds[k]:bounds[k + 1]]``):
    about 40 µs per group become a few µs. A test checks equality with the
    single-group functions. A group on which a batched check fails is fitted
    alone, which raises the single fit's FitError.
    """
    k = bounds.size - 1
    if k == 0:
        return []
    sizes = np.diff(bounds)
    b = bounds.tolist()
    if np.any(sizes < 2):
        return [_fit(points.xy[flat[lo:hi]], points.cov[flat[lo:hi]], method) for lo, hi in zip(b[:-1], b[1:])]
    kernels = _compiled.kernels("postprocess") if method == "tls" else None
    if kernels is not None:
        rho_k, theta_k, C_k, bad_k = kernels["tls_fits"](
            np.ascontiguousarray(points.xy), np.ascontiguousarray(points.cov.reshape(-1, 4)),
            np.ascontiguousarray(flat, dtype=np.intp), np.ascontiguousarray(bounds, dtype=np.intp), _EPS)
        return [_fit(points.xy[flat[lo:hi]], points.cov[flat[lo:hi]], method) if bad else Line(r, t, C)
                for r, t, C, bad, lo, hi in zip(rho_k.tolist(), theta_k.tolist(), C_k, bad_k.tolist(), b[:-1], b[1:])]
    starts = bounds[:-1]
    gid = np.repeat(np.arange(k), sizes)
    # take() instead of fancy indexing throughout: the same rows, several times faster.
    P = points.xy.take(flat, axis=0)
    S = points.cov.take(flat, axis=0).reshape(-1, 4)
    n = sizes.astype(np.float64)
    m = np.add.reduceat(P, starts, axis=0) / n[:, None]
    q = P - m.take(gid, axis=0)
    sxx, sxy, syy = np.add.reduceat(q.take([0, 0, 1], axis=1) * q.take([0, 1, 1], axis=1), starts, axis=0).T
    a, bb = 2.0 * sxy, sxx - syy  # eq. 80
    spread = np.hypot(a, bb)
    lam_max = 0.5 * (sxx + syy + spread)
    # The scan-wide largest coordinate makes this coincidence test a little
    # stricter than the single fit's; a flagged group is refitted alone.
    tiny = n * (64.0 * _EPS * float(np.abs(P).max())) ** 2
    bad = (lam_max <= tiny) | (spread <= 1e-12 * lam_max)
    theta = 0.5 * np.arctan2(-a, -bb)
    c, s = np.cos(theta), np.sin(theta)
    rho = m[:, 0] * c + m[:, 1] * s
    # Orient the normal from the origin towards the centroid.
    sign = np.where(rho < 0.0, -1.0, 1.0)
    rho, c, s = rho * sign, c * sign, s * sign
    theta = np.where(sign < 0, theta + np.pi, theta)
    cg, sg = c.take(gid), s.take(gid)
    x, y = P[:, 0], P[:, 1]
    d = x * cg + y * sg - rho.take(gid)
    u = y * cg - x * sg
    cc, ss, csg = cg * cg, sg * sg, cg * sg
    s00, s01, s10, s11 = S.T
    # Point covariances in the line frame: a = n'S n, b = n'S n_perp, c = n_perp'S n_perp.
    ak = s00 * cc + (s01 + s10) * csg + s11 * ss
    if method == "tls":
        bk = (s11 - s00) * csg + s01 * cc - s10 * ss
        ck = s00 * ss - (s01 + s10) * csg + s11 * cc
        ua, db = u * ak, d * bk
        F = np.column_stack((u, u * u, ak, ua, db, ua * u, db * u, d * d * ck))
        sum_u, uu, M11, sua, sdb, suau, sdbu, sddc = np.add.reduceat(F, starts, axis=0).T
        sum_dd = 0.5 * (sxx + syy - spread)
        A11, A12, A21, A22 = -n, sum_u, -sum_u, uu - sum_dd
        M12 = sua + sdb
        M22 = suau + 2.0 * sdbu + sddc
        det = A11 * A22 - A12 * A21
        bad |= ~(np.abs(det) > 0)
        with np.errstate(divide="ignore", invalid="ignore"):  # a bad group is refitted alone below
            Ai = np.stack((A22, -A12, -A21, A11), axis=-1).reshape(k, 2, 2) / det[:, None, None]
            M = np.stack((M11, M12, M12, M22), axis=-1).reshape(k, 2, 2)
            C = Ai @ M @ np.swapaxes(Ai, -1, -2)
    else:
        # One EIF pass (eqs. 36-38) linearised at the TLS line: h = d, H = (-1, u), R = G S G^T = a.
        with np.errstate(divide="ignore", invalid="ignore"):
            W = 1.0 / ak
        Wu = W * u
        F = np.column_stack((W, Wu, Wu * u, W * d, Wu * d, (~(ak > 0)).astype(np.float64)))
        sW, sWu, sWuu, sWh, sWuh, nonpos = np.add.reduceat(F, starts, axis=0).T
        det = sW * sWuu - sWu * sWu
        bad |= (nonpos > 0) | ~(det > 1e-12 * sW * sWuu)
        with np.errstate(divide="ignore", invalid="ignore"):
            C = np.stack((sWuu, sWu, sWu, sW), axis=-1).reshape(k, 2, 2) / det[:, None, None]
            rho = rho + (sWuu * sWh - sWu * sWuh) / det
            theta = theta + (sWu * sWh - sW * sWuh) / det
    C = 0.5 * (C + np.swapaxes(C, -1, -2))
    flipped = rho < 0.0  # only an EIF step can cross the origin
    if flipped.any():
        rho, theta, flipped = normalize_line(rho, theta)
        C[flipped, 0, 1] *= -1.0
        C[flipped, 1, 0] *= -1.0
    else:
        theta = np.pi - np.mod(np.pi - theta, 2.0 * np.pi)  # wrap to (-pi, pi]
    bad |= ~(np.isfinite(rho) & np.isfinite(theta))
    lines = []
    for g, (r, t, lo, hi) in enumerate(zip(rho.tolist(), theta.tolist(), b[:-1], b[1:])):
        if bad[g]:
            lines.append(_fit(points.xy[flat[lo:hi]], points.cov[flat[lo:hi]], method))
        else:
            lines.append(Line(r, t, C[g]))
    return lines


def _check_fit(fit: str) -> None:
    if fit not in _FITS:
        raise ConfigError(f"fit must be one of {', '.join(_FITS)}, got {fit!r}")


# -- stage 1: gaps -------------------------------------------------------------

def split_gaps(
    points: ScanPoints, groups: Sequence[PointGroup], criteria: SegmentCriteria = SegmentCriteria(),
    gate: Gate | None = None,
) -> StageResult:
    """Split groups at distance gaps and index gaps (thesis §6.1).

    Adjacent members (consecutive in beam order within the group) are split
    apart when

    * the gate rejects their distance: with the default
      ``EuclideanGate(per_metre=0.05)``, a distance above 5 % of their mean
      range (a door in a wall); with a variance gate, the chi-square test
      (dof 2, covariance ``cov_a + cov_b``) on the difference less the spacing
      that a surface at ``criteria.gap_max_incidence_deg`` would give, so the
      test asks "is this gap significantly longer than beams that far apart
      can leave on one continuous surface?";
    * or more than ``criteria.max_invalid`` beam indices are missing between
      them. (The thesis's pseudo-code tests ``ind_dist < MAX_NUM_INV``; the
      text says "larger than", which is what is done here.)

    Parameters
    ----------
    points : ScanPoints
        The points the groups refer to.
    groups : sequence of PointGroup
        Groups of sorted beam indices. A piece keeps its group's line
        hypothesis, since its points are a subset of the group's.
    criteria : SegmentCriteria
    gate : Gate, optional
        Replaces ``criteria.gap_gate``.

    Raises
    ------
    ShapeError
        When a group's beam indices are not strictly increasing, or a beam is
        not among ``points``.

    Returns
    -------
    StageResult
        ``items``: the pieces, in input order. ``diagnostics``:
        ``distance_splits`` and ``index_gap_splits``, arrays (k, 2) of the beam
        indices either side of each split, and their counts
        ``n_distance_splits``, ``n_index_gap_splits``.
    """
    return _split_gaps(points, groups, criteria, gate, as_arrays=False)


def _split_gaps(points: ScanPoints, groups: Sequence[PointGroup], criteria: SegmentCriteria, gate: Gate | None,
                as_arrays: bool) -> StageResult:
    """:func:`split_gaps`; with ``as_arrays`` the pieces are their beam-index arrays (intp).

    :func:`postprocess` needs only the indices of the pieces, and building a
    frozen ``PointGroup`` for each of them (many, for RANSAC's long groups)
    cost about a tenth of the postprocessing.
    """
    gate = criteria.gap_gate if gate is None else gate
    empty = np.empty((0, 2), dtype=np.intp)
    if not groups:
        return StageResult((), {"n_distance_splits": 0, "n_index_gap_splits": 0,
                                "distance_splits": empty, "index_gap_splits": empty})
    flat, bounds = _flatten(points, groups)
    # Pairs that straddle two groups are not adjacent members.
    ends = bounds[1:-1] - 1
    ends = ends[ends >= 0]
    disorder = np.diff(flat) <= 0
    disorder[ends] = False
    if disorder.any():
        at = int(np.flatnonzero(disorder)[0])
        k = int(np.searchsorted(bounds, at, side="right") - 1)
        raise ShapeError(
            f"group {k}: beam indices must increase strictly, beam {int(points.indices[flat[at + 1]])} "
            f"follows beam {int(points.indices[flat[at]])}"
        )
    far, gap = _gap_breaks(points, flat, criteria, gate)
    far[ends] = False
    gap[ends] = False
    cut = np.flatnonzero(far | gap) + 1  # split before these flat positions
    members = points.indices.take(flat)
    if as_arrays:
        # Every piece is a slice of the members laid end to end: between the
        # group bounds and the cuts, which lie strictly inside their groups.
        edges = np.sort(np.concatenate((bounds, cut))).tolist() if cut.size else bounds.tolist()
        pieces: list[Any] = [members[a:b] for a, b in zip(edges[:-1], edges[1:])]
    elif cut.size == 0:
        pieces = [g if isinstance(g, PointGroup) else PointGroup(_indices_of(g)) for g in groups]
    else:
        owner = (np.searchsorted(bounds, cut, side="right") - 1).tolist()
        cuts_of: dict[int, list[int]] = {}
        for c, o in zip(cut.tolist(), owner):
            cuts_of.setdefault(o, []).append(c)
        pieces = []
        for k, g in enumerate(groups):
            if k not in cuts_of:
                pieces.append(g if isinstance(g, PointGroup) else PointGroup(_indices_of(g)))
                continue
            lo, hi = int(bounds[k]), int(bounds[k + 1])
            line = getattr(g, "line", None)
            edges = [0] + [c - lo for c in cuts_of[k]] + [hi - lo]
            pieces.extend(PointGroup(members[lo + a:lo + b], line) for a, b in zip(edges[:-1], edges[1:]))
    n_far, n_gap = int(np.count_nonzero(far)), int(np.count_nonzero(gap))
    if n_far or n_gap:
        pairs = lambda mask: np.column_stack((members[:-1][mask], members[1:][mask])).astype(np.intp)  # noqa: E731
        far_pairs, gap_pairs = pairs(far), pairs(gap)
    else:
        far_pairs = gap_pairs = empty
    return StageResult(tuple(pieces), {
        "n_distance_splits": n_far,
        "n_index_gap_splits": n_gap,
        "distance_splits": far_pairs,
        "index_gap_splits": gap_pairs,
    })


# -- stage 2: minimum number of points -----------------------------------------

def drop_small(groups: Sequence[PointGroup], criteria: SegmentCriteria = SegmentCriteria()) -> StageResult:
    """Drop groups with fewer than ``criteria.min_points`` members (thesis §6.1).

    Returns
    -------
    StageResult
        ``items``: the kept groups. ``diagnostics``: ``n_dropped`` groups,
        ``dropped_indices`` (their beam indices, concatenated and sorted).
    """
    kept, dropped, lost_parts = [], [], []
    for g in groups:
        idx = _indices_of(g)
        if idx.size >= criteria.min_points:
            kept.append(g)
        else:
            dropped.append(g)
            lost_parts.append(idx)
    lost = np.unique(np.concatenate(lost_parts)) if dropped else np.empty(0, np.intp)
    return StageResult(tuple(kept), {"n_dropped": len(dropped), "dropped_indices": lost})


def _drop_duplicates(arrays: Sequence[np.ndarray]) -> tuple[list[np.ndarray], int]:
    """The index arrays without repeats (the first of equal ones kept), and how many went.

    Hough by neighbourship hands over one group per accumulator cluster, and
    neighbouring clusters of one wall often collect the very same points
    (about half of its groups on csail). A repeat adds nothing: the overlap
    stage would merge it into, or erase it against, its twin, at the price
    of a refit and a merge test each.
    """
    keep = first_distinct(arrays)
    return [arrays[k] for k in keep], len(arrays) - len(keep)


# -- stage 2b: shared corners ------------------------------------------------------

def _corner_offsets(points: ScanPoints, sides: Sequence[np.ndarray], corner: np.ndarray) -> np.ndarray:
    """Normalised distances ``|d| / sqrt(n^T S n)`` of corner points to their sides' TLS lines.

    ``sides[k]`` are the beam indices of a side without its corner
    ``corner[k]``; one batched fit for all of them.
    """
    flat, bounds = _flatten(points, sides)
    pos = points.positions_of(corner)
    kernels = _compiled.kernels("postprocess")
    if kernels is not None and not np.any(bounds[1:] == bounds[:-1]):
        return kernels["corner_offsets"](np.ascontiguousarray(points.xy), np.ascontiguousarray(points.cov.reshape(-1, 4)),
                                         flat, bounds, pos, _EPS)
    rho, theta = _tls_lines(points, flat, bounds)
    c, s = np.cos(theta), np.sin(theta)
    xy = points.xy.take(pos, axis=0)
    d = xy[:, 0] * c + xy[:, 1] * s - rho
    var = _normal_variances(points, pos, c, s)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.abs(d) / np.sqrt(var)


def assign_corners(points: ScanPoints, groups: Sequence[Any],
                   criteria: SegmentCriteria = SegmentCriteria()) -> StageResult:
    """Give each beam that two neighbouring groups share to the side it lies on.

    Split & Merge hands over a polyline whose neighbouring groups share their
    vertex (§5.2), the point farthest from a chord. It lies on one of the two
    walls (or between them, at a corner), and in the fit of the other side it
    pulls the line towards itself: on a 5-point face seen from 8 m one such
    point turns the line by degrees. The shared beam goes to the side whose
    line, fitted without it, it is nearer to in units of its own standard
    deviation along that line's normal; the other side drops it. Sides of
    fewer than three points besides the corner keep it (two points give no
    line to compare against). :func:`close_corners` later ends the two
    segments at their lines' intersection, so the corner stays closed.

    Returns
    -------
    StageResult
        ``items``: the groups' beam index arrays, in the order of first beam
        index. ``diagnostics``: ``n_corners`` and ``corners`` (the shared beam
        indices, sorted), ``owner_before`` (for each corner, True when the
        earlier group in beam order kept it).
    """
    arrays = sorted((_indices_of(g) for g in groups), key=lambda a: (int(a[0]), int(a[-1])) if a.size else (-1, -1))
    empty = {"n_corners": 0, "corners": np.empty(0, np.intp), "owner_before": np.empty(0, bool)}
    if not criteria.assign_corners:
        return StageResult(tuple(arrays), empty)
    shared = [k for k in range(len(arrays) - 1)
              if arrays[k].size >= 4 and arrays[k + 1].size >= 4 and arrays[k][-1] == arrays[k + 1][0]]
    if not shared:
        return StageResult(tuple(arrays), empty)
    corner = np.array([int(arrays[k][-1]) for k in shared], dtype=np.intp)
    sides = [arrays[k][:-1] for k in shared] + [arrays[k + 1][1:] for k in shared]
    before, after = np.split(_corner_offsets(points, sides, np.tile(corner, 2)), 2)
    keep_before = ~(after < before)  # a tie, or NaN from a degenerate side, leaves it where it was first
    for k, first in zip(shared, keep_before.tolist()):
        if first:
            arrays[k + 1] = arrays[k + 1][1:]
        else:
            arrays[k] = arrays[k][:-1]
    return StageResult(tuple(arrays), {"n_corners": len(shared), "corners": corner, "owner_before": keep_before})


def _end_tests(sums: np.ndarray, ends: np.ndarray, ends_cov: np.ndarray, gate: MahalanobisGate) -> np.ndarray:
    """``D^2`` of each group's first and last member against the line of the others, shape (G, 2).

    ``sums`` (G, 9) are each group's ``n, Σx, Σy, Σxx, Σxy, Σyy`` of its
    members about an origin of its own, and ``ΣS_00, Σ(S_01 + S_10), ΣS_11`` of
    their covariances; ``ends`` (2G, 2) the first members of all groups, then
    the last ones, about the same origins, and ``ends_cov`` (2G, 4) their
    covariances. Leave-one-out, from the sums downdated by the end point: the
    TLS line of the other ``m = n - 1`` members, the end's residual ``d`` to
    it, and its variance ``n^T S_e n + model_sigma^2 + v (1/m + t^2 / Σt_i^2)``:
    the point's own variance along the normal plus the variance of the
    line's prediction at the end's position ``t`` along it (``v``: the
    members' mean normal variance, from the summed covariances, plus
    ``model_sigma^2``).
    """
    n, sx, sy, sxx_o, sxy_o, syy_o, c00, c01, c11 = sums.T
    mx, my = sx / n, sy / n
    sxx, sxy, syy = sxx_o - n * mx * mx, sxy_o - n * mx * my, syy_o - n * my * my  # about the mean
    theta = 0.5 * np.arctan2(-2.0 * sxy, -(sxx - syy))
    c, s = np.cos(theta), np.sin(theta)
    v = (c00 * c * c + c01 * c * s + c11 * s * s) / n + gate.model_sigma**2

    def two(a: np.ndarray) -> np.ndarray:  # a per-group value, once for each end
        return np.concatenate((a, a))

    e = ends - np.column_stack((two(mx), two(my)))  # the end point about the group mean
    n2 = two(n)
    k = n2 / (n2 - 1.0)
    # Downdate: the others' mean is m - e / (n - 1); their scatter loses n/(n-1) e e^T.
    cxx = two(sxx) - k * e[:, 0] ** 2
    cxy = two(sxy) - k * e[:, 0] * e[:, 1]
    cyy = two(syy) - k * e[:, 1] ** 2
    th = 0.5 * np.arctan2(-2.0 * cxy, -(cxx - cyy))
    ce, se = np.cos(th), np.sin(th)
    rel = e * k[:, None]  # the end point about the others' mean
    d = rel[:, 0] * ce + rel[:, 1] * se
    t = -rel[:, 0] * se + rel[:, 1] * ce
    stt = cxx * se * se - 2.0 * cxy * ce * se + cyy * ce * ce
    own = _along_normal(ends_cov, ce, se) + gate.model_sigma**2
    with np.errstate(divide="ignore", invalid="ignore"):
        var = own + two(v) * (1.0 / (n2 - 1.0) + t * t / stt)
        d2 = np.where(var > 0, d * d / var, np.where(np.abs(d) <= _ZERO_RESIDUAL, 0.0, np.inf))
    return d2.reshape(2, -1).T


def trim_ends(points: ScanPoints, groups: Sequence[np.ndarray],
              criteria: SegmentCriteria = SegmentCriteria(), *, keep: int | None = None) -> StageResult:
    """Drop a group's end members that do not lie on the line of the others.

    Every segmenter collects points by a band or a chord test, and a band
    around a wall catches the first point of the next wall at a corner or a
    door jamb, a centimetre or two off the line: on a 6-point group at 4 m
    that point turns the line by a degree. Each end member is tested against
    the line of the group's other members (:func:`_end_tests`, chi-square
    with one degree of freedom under ``criteria.end_gate``, at the Šidák
    level of two tests). The worse of two failing ends leaves the group (the
    other was tested against a line the first tilted), and both ends are
    tested again, up to ``criteria.max_end_trim`` members per end. A group
    keeps at least ``keep`` members.

    Parameters
    ----------
    points : ScanPoints
    groups : sequence of PointGroup or index arrays
    criteria : SegmentCriteria
    keep : int, optional
        The fewest members a group keeps, at least 4 (three others define a
        line with a residual); default ``max(min_points, 4)``. The chain
        passes 4 where :func:`drop_small` follows: a 5-point group whose end
        is off the line of the other four is a 4-point group, below
        ``min_points``.

    Returns
    -------
    StageResult
        ``items``: the groups' beam index arrays, in input order.
        ``diagnostics``: ``n_trimmed`` and ``trimmed_indices`` (sorted; a beam
        another group also holds is still in that group).
    """
    arrays = [_indices_of(g) for g in groups]
    gate = criteria.end_gate
    if gate is None or criteria.max_end_trim == 0 or not arrays:
        return StageResult(tuple(arrays), {"n_trimmed": 0, "trimmed_indices": np.empty(0, np.intp)})
    if keep is not None and (int(keep) != keep or keep < 4):
        raise ConfigError(f"trim_ends: keep must be an integer >= 4, got {keep!r}")
    floor = max(criteria.min_points, 4) if keep is None else int(keep)
    fast = _trim_compiled(points, arrays, criteria, floor, check=False)
    if fast is not None:
        return fast
    limit = _end_limit(gate)
    trimmed: list[int] = []
    active = [k for k, a in enumerate(arrays) if a.size > floor]
    if active:
        # The sums of every group once; a trimmed end is subtracted from them,
        # so a later round costs no pass over the members.
        flat, bounds = _flatten(points, [arrays[k] for k in active])
        starts = bounds[:-1]
        gid = np.repeat(np.arange(len(active)), np.diff(bounds))
        P = points.xy.take(flat, axis=0)
        Q = P - P.take(starts, axis=0).take(gid, axis=0)  # about each group's first member
        S = points.cov.take(flat, axis=0).reshape(-1, 4)
        F = np.column_stack((np.ones(len(flat)), Q[:, 0], Q[:, 1], Q[:, 0] * Q[:, 0], Q[:, 0] * Q[:, 1],
                             Q[:, 1] * Q[:, 1], S[:, 0], S[:, 1] + S[:, 2], S[:, 3]))
        sums = np.add.reduceat(F, starts, axis=0)
        lo, hi = starts.copy(), bounds[1:] - 1  # the ends, as positions into flat
        budget = np.full((len(active), 2), criteria.max_end_trim)
        alive = np.arange(len(active))
        while alive.size:
            # Only the worse failing end goes per round: a foreign point at
            # one end tilts the line that the other end is tested against.
            ends = np.concatenate((lo[alive], hi[alive]))
            d2 = _end_tests(sums[alive], Q.take(ends, axis=0), S.take(ends, axis=0), gate)
            fails = (d2 > limit) & (budget[alive] > 0)
            worse = np.where(fails, d2, -1.0).argmax(axis=1)
            go = fails.any(axis=1)
            alive, worse = alive[go], worse[go]
            at = np.where(worse == 0, lo[alive], hi[alive])
            trimmed.extend(points.indices.take(flat.take(at)).tolist())
            sums[alive] -= F.take(at, axis=0)
            lo[alive] += worse == 0
            hi[alive] -= worse == 1
            budget[alive, worse] -= 1
            alive = alive[(hi[alive] - lo[alive] + 1 > floor) & (budget[alive] > 0).any(axis=1)]
        for g, k in enumerate(active):
            if lo[g] != starts[g] or hi[g] != bounds[g + 1] - 1:
                arrays[k] = arrays[k][lo[g] - starts[g]:hi[g] - starts[g] + 1]
    lost = np.unique(np.array(trimmed, dtype=np.intp))
    return StageResult(tuple(arrays), {"n_trimmed": len(trimmed), "trimmed_indices": lost})


def _end_limit(gate: MahalanobisGate) -> float:
    """The end test's chi-square limit: one degree of freedom at the Šidák level of two ends."""
    from .gating import sidak_alpha

    return float(chi2_thresholds(sidak_alpha(gate.alpha, 2), [1])[0])


def _trim_compiled(points: ScanPoints, arrays: list[np.ndarray], criteria: SegmentCriteria, floor: int,
                   check: bool) -> StageResult | None:
    """:func:`trim_ends` (with ``check``, :func:`_trim_lines`) in one kernel call; None when the kernels are off.

    ``arrays`` is the caller's list, changed in place like the numpy path's.
    """
    kernels = _compiled.kernels("postprocess")
    if kernels is None:
        return None
    active = [k for k, a in enumerate(arrays) if a.size > floor]
    if not active:
        return StageResult(tuple(arrays), {"n_trimmed": 0, "trimmed_indices": np.empty(0, np.intp)})
    flat, bounds = _flatten(points, [arrays[k] for k in active])
    consistency = criteria.consistency_gate if check else None
    table = _chi2_table(consistency.alpha, max(int(flat.size) - 2, 1)) if consistency is not None else np.ones(1)
    end_gate = criteria.end_gate
    lo, hi, at = kernels["trim_lines"](
        np.ascontiguousarray(points.xy), np.ascontiguousarray(points.cov.reshape(-1, 4)), flat, bounds,
        _end_limit(end_gate), float(end_gate.model_sigma) ** 2, int(criteria.max_end_trim), int(floor),
        _ZERO_RESIDUAL, consistency is not None, table,
        float(consistency.model_sigma) ** 2 if consistency is not None else 0.0, _EPS)
    if at.size:
        starts = bounds[:-1].tolist()
        ends = (bounds[1:] - 1).tolist()
        for g, (k, a, b, l, h) in enumerate(zip(active, starts, ends, lo.tolist(), hi.tolist())):
            if l != a or h != b:
                arrays[k] = arrays[k][l - a:h - a + 1]
    lost = np.unique(points.indices.take(flat.take(at))) if at.size else np.empty(0, np.intp)
    return StageResult(tuple(arrays), {"n_trimmed": int(at.size), "trimmed_indices": lost})


def _trim_lines(points: ScanPoints, groups: Sequence[np.ndarray], criteria: SegmentCriteria) -> StageResult:
    """:func:`trim_ends` where the group, trimmed, is one line (the test of :func:`split_inconsistent`).

    The end test compares an end with the line of the other members, which
    is only a reference when they are one line. A group that fails the
    consistency test because of a foreign point or two at an end passes it
    once they are trimmed, and keeps the trim. A group that fails it for a
    reason inside (a door leaf, its jamb and the wall beyond) would instead
    lose up to ``max_end_trim`` good points at each outer end to a line
    between its walls: it keeps its ends, :func:`split_inconsistent` cuts it,
    and its pieces are tested then (:func:`_trim_made`). Without a
    consistency gate every trim is kept.
    """
    arrays = [_indices_of(g) for g in groups]
    if criteria.end_gate is not None and criteria.max_end_trim and arrays:
        fast = _trim_compiled(points, list(arrays), criteria, 4, check=True)  # drop_small follows: keep 4
        if fast is not None:
            return fast
    tested = trim_ends(points, arrays, criteria, keep=4)  # drop_small follows
    gate = criteria.consistency_gate
    changed = [k for k, (a, b) in enumerate(zip(arrays, tested.items)) if a.size != b.size]
    if gate is None or not changed:
        return tested
    flat, bounds = _flatten(points, [tested.items[k] for k in changed])
    still_bent = [k for k, r in zip(changed, _consistency_ratio(points, flat, bounds, gate).tolist()) if r > 1.0]
    if not still_bent:
        return tested
    kept = list(tested.items)
    for k in still_bent:
        kept[k] = arrays[k]
    gone = [np.setdiff1d(arrays[k], kept[k], assume_unique=True) for k in changed if k not in still_bent]
    lost = np.unique(np.concatenate(gone)) if gone else np.empty(0, np.intp)
    n = sum(int(g.size) for g in gone)
    return StageResult(tuple(kept), {"n_trimmed": n, "trimmed_indices": lost})


def _trim_made(points: ScanPoints, stage: StageResult, ranges: Sequence[tuple[int, int]], ends: StageResult,
               criteria: SegmentCriteria) -> tuple[StageResult, StageResult, bool]:
    """:func:`trim_ends` on the groups of ``stage`` spanning ``ranges`` (first, last beam).

    The groups a later stage made (the pieces of :func:`split_inconsistent`,
    the unions of :func:`merge_consistent`) have ends that the first end test
    never saw. The report is folded into ``ends``'s; the last value says
    whether any member left.
    """
    arrays = list(stage.items)
    made = set(ranges)
    which = [k for k, a in enumerate(arrays) if a.size and (int(a[0]), int(a[-1])) in made]
    again = trim_ends(points, [arrays[k] for k in which], criteria)
    if not again.diagnostics["n_trimmed"]:
        return ends, stage, False
    for k, a in zip(which, again.items):
        arrays[k] = a
    report = {"n_trimmed": ends.diagnostics["n_trimmed"] + again.diagnostics["n_trimmed"],
              "trimmed_indices": np.union1d(ends.diagnostics["trimmed_indices"],
                                            again.diagnostics["trimmed_indices"])}
    return StageResult(ends.items, report), StageResult(tuple(arrays), stage.diagnostics), True


# -- stage 3: line fits ----------------------------------------------------------

def fit_groups(points: ScanPoints, groups: Sequence[PointGroup], method: str = "tls") -> tuple[FittedGroup, ...]:
    """Fit each group's line with its covariance (thesis §6.2).

    Parameters
    ----------
    points : ScanPoints
    groups : sequence of PointGroup
    method : {"tls", "eif"}
        ``"tls"``: total least squares (eqs. 76-80) with the covariance of
        :func:`probseg.fitting.fit_line_tls`. ``"eif"``: one EIF pass (eqs.
        33-38) in its closed form, linearised at the group's TLS line (a
        segmenter's hypothesis, a coarse Hough cell say, can be far off; the
        thesis started from the line through the first and last point).

    Returns
    -------
    tuple of FittedGroup

    Raises
    ------
    ConfigError
        For an unknown method.
    FitError
        When a group cannot be fitted; the message names its beam indices.
    """
    _check_fit(method)
    flat, bounds = _flatten(points, groups)
    return _fit_located(points, flat, bounds, method)


def _fit_located(points: ScanPoints, flat: np.ndarray, bounds: np.ndarray, method: str) -> tuple[FittedGroup, ...]:
    """:func:`fit_groups` on members already located (see :func:`_flatten`)."""
    b = bounds.tolist()
    try:
        lines = _fit_many(points, flat, bounds, method)
    except FitError as exc:
        # Name the group: refit one by one to find it.
        for lo, hi in zip(b[:-1], b[1:]):
            try:
                _fit(points.xy[flat[lo:hi]], points.cov[flat[lo:hi]], method)
            except FitError:
                idx = points.indices[flat[lo:hi]]
                where = f"beams {int(idx[0])}-{int(idx[-1])}" if idx.size else "an empty group"
                raise FitError(f"cannot fit the group of {where} ({idx.size} points): {exc}") from None
        raise
    idx = points.indices[flat]
    return tuple(FittedGroup(idx[lo:hi], line) for lo, hi, line in zip(b[:-1], b[1:], lines))


# -- stage 3b: fit consistency (before the one fit of all groups) -------------------

def _along_normal(S: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``n^T S n`` for covariances given as rows ``(S_00, S_01, S_10, S_11)`` and normals ``(c, s)``."""
    return S[:, 0] * c * c + (S[:, 1] + S[:, 2]) * c * s + S[:, 3] * s * s


def _normal_variances(points: ScanPoints, pos: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Each member's variance along its line's normal ``(c, s)``: ``n^T S n``."""
    return _along_normal(points.cov.take(pos, axis=0).reshape(-1, 4), c, s)


def _tls_lines(points: ScanPoints, flat: np.ndarray, bounds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The total-least-squares lines (eq. 76) of many groups, without covariances: ``(rho, theta)``.

    The line part of :func:`_fit_many`, for tests that need only the line;
    groups of fewer than two distinct points get a NaN line.
    """
    sizes = np.diff(bounds)
    if np.any(sizes == 0):  # reduceat would hand an empty group its neighbour's row
        rho, theta = np.full(sizes.size, np.nan), np.full(sizes.size, np.nan)
        some = np.flatnonzero(sizes)
        if some.size:
            sub = np.concatenate(([0], np.cumsum(sizes[some])))
            rho[some], theta[some] = _tls_lines(points, flat, sub)
        return rho, theta
    starts = bounds[:-1]
    gid = np.repeat(np.arange(sizes.size), sizes)
    P = points.xy.take(flat, axis=0)
    n = sizes.astype(np.float64)
    m = np.add.reduceat(P, starts, axis=0) / n[:, None]
    q = P - m.take(gid, axis=0)
    sxx, sxy, syy = np.add.reduceat(q.take([0, 0, 1], axis=1) * q.take([0, 1, 1], axis=1), starts, axis=0).T
    theta = 0.5 * np.arctan2(-2.0 * sxy, -(sxx - syy))
    rho = m[:, 0] * np.cos(theta) + m[:, 1] * np.sin(theta)
    # Points that all coincide have no direction (the same test as _fit_many's).
    lam_max = 0.5 * (sxx + syy + np.hypot(2.0 * sxy, sxx - syy))
    none = lam_max <= n * (64.0 * _EPS * float(np.abs(P).max(initial=0.0))) ** 2
    if none.any():
        rho, theta = np.where(none, np.nan, rho), np.where(none, np.nan, theta)
    return rho, theta


#: A residual this small, m, is round-off (for points given a zero covariance).
_ZERO_RESIDUAL = 1e-12


def _sum_groups(values: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """Per-group sums of ``values`` laid out by ``bounds``; 0 for an empty group.

    ``np.add.reduceat`` would hand an empty group its neighbour's element, or
    fail on an empty last group.
    """
    sizes = np.diff(bounds)
    out = np.zeros(sizes.size)
    some = sizes > 0
    if some.any():
        out[some] = np.add.reduceat(values, bounds[:-1][some])
    return out


def _residual_sums(points: ScanPoints, flat: np.ndarray, bounds: np.ndarray, gate: MahalanobisGate) -> np.ndarray:
    """``T = sum_i d_i^2 / (n^T S_i n + model_sigma^2)`` of each group about its own TLS line.

    ``d_i`` is a member's residual to the group's total-least-squares line
    (eq. 12), ``S_i`` its covariance, ``n`` the line's normal. When the
    members lie on one line with the modelled noise, ``T`` is chi-square with
    ``n - 2`` degrees of freedom (two parameters were fitted; the TLS line is
    within a small fraction of σ of the EIF's, so the test is the same
    whichever fit the chain uses). Inf for a group without a line (fewer
    than two distinct points), 0 for an empty group.
    """
    sizes = np.diff(bounds)
    if flat.size == 0:
        return np.zeros(sizes.size)
    kernels = _compiled.kernels("postprocess")
    if kernels is not None:
        return kernels["residual_sums"](np.ascontiguousarray(points.xy),
                                        np.ascontiguousarray(points.cov.reshape(-1, 4)),
                                        np.ascontiguousarray(flat, dtype=np.intp),
                                        np.ascontiguousarray(bounds, dtype=np.intp), float(gate.model_sigma) ** 2,
                                        _ZERO_RESIDUAL, _EPS)
    rho, theta = _tls_lines(points, flat, bounds)
    gid = np.repeat(np.arange(sizes.size), sizes)
    c, s = np.cos(theta).take(gid), np.sin(theta).take(gid)
    xy = points.xy.take(flat, axis=0)
    d = xy[:, 0] * c + xy[:, 1] * s - rho.take(gid)
    var = _normal_variances(points, flat, c, s) + gate.model_sigma**2
    with np.errstate(divide="ignore", invalid="ignore"):
        # A point without variance along the normal (a hand-made zero
        # covariance) counts as on the line when its residual is round-off.
        terms = np.where(var > 0, d * d / var, np.where(np.abs(d) <= _ZERO_RESIDUAL, 0.0, np.inf))
        return _sum_groups(terms, bounds)


def _consistency_ratio(points: ScanPoints, flat: np.ndarray, bounds: np.ndarray, gate: MahalanobisGate,
                       T: np.ndarray | None = None) -> np.ndarray:
    """The fit-consistency statistic of each group over its quantile; above 1 fails.

    ``T / chi2_{n-2}(1 - alpha)`` with ``T`` of :func:`_residual_sums` (given,
    or computed); 0 for groups of two points, inf for a group that has no line.
    """
    sizes = np.diff(bounds)
    if T is None:
        T = _residual_sums(points, flat, bounds, gate)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = T / chi2_thresholds(gate.alpha, np.maximum(sizes - 2, 1))
    return np.where(sizes > 2, np.where(np.isnan(ratio), np.inf, ratio), 0.0)


def _two_line_break(xy: np.ndarray) -> int:
    """Where one ordered run of points is best described by two lines.

    The split ``k`` (pieces ``[:k]`` and ``[k:]``, each at least 2 points)
    that minimises the sum of the two pieces' total-least-squares residual
    sums, the smallest eigenvalue of each piece's scatter matrix, computed for
    every ``k`` at once from running sums.
    """
    # About the first point, not the mean: the same sums then come out of the
    # compiled kernel's loop (a mean is summed pairwise by numpy).
    q = xy - xy[0]
    x, y = q[:, 0], q[:, 1]

    def scatter_min(cols: np.ndarray) -> np.ndarray:
        # cols: running sums of (1, x, y, xx, xy, yy) for the prefixes of length 2..n-2
        n, sx, sy, sxx, sxy, syy = cols.T
        cxx, cxy, cyy = sxx - sx * sx / n, sxy - sx * sy / n, syy - sy * sy / n
        return 0.5 * (cxx + cyy) - np.sqrt(0.25 * (cxx - cyy) ** 2 + cxy * cxy)

    F = np.column_stack((np.ones_like(x), x, y, x * x, x * y, y * y))
    head = np.cumsum(F, axis=0)[1:-2]            # prefixes of 2 .. n-2 points
    tail = np.cumsum(F[::-1], axis=0)[1:-2][::-1]  # the matching suffixes of n-2 .. 2 points
    cost = scatter_min(head) + scatter_min(tail)
    return int(np.argmin(cost)) + 2


def split_inconsistent(points: ScanPoints, groups: Sequence[Any],
                       criteria: SegmentCriteria = SegmentCriteria()) -> StageResult:
    """Split groups whose residuals their points' noise cannot explain.

    A segmenter's gate decides group by group, point by point; a group can
    pass it and still not be one line: a run across a 10 cm door recess, or
    a corner seen at grazing incidence, stays within an 8 cm split threshold
    but leaves residuals of several centimetres that a 5 mm sensor cannot
    produce. The test (:func:`_consistency_ratio`) is the chi-square test of
    the normalised residual sum about the group's TLS line with ``n - 2``
    degrees of freedom under ``criteria.consistency_gate``. A failing group
    is cut at the point where two lines fit it best
    (:func:`_two_line_break`), and the pieces are tested again, one round
    for all of them, until every piece passes or has fewer than
    ``criteria.min_points`` members; those are dropped and reported, and so
    is a failing piece of fewer than 4 points (it cannot be cut into two
    lines). Groups whose points all coincide have no line and fail.

    Not in the thesis: it applies the covariances of §3.3 to the groups of
    every segmenter, whatever gate the segmenter used. It needs no fitted
    covariance, so the chain runs it before the one fit of all groups.

    Parameters
    ----------
    points : ScanPoints
    groups : sequence of PointGroup, FittedGroup or index arrays
    criteria : SegmentCriteria

    Returns
    -------
    StageResult
        ``items``: the groups' beam index arrays sorted by first beam index.
        ``diagnostics``: ``n_inconsistent`` groups, ``n_splits``,
        ``split_after`` (the beam index ending the first piece of every cut,
        sorted), ``piece_ranges`` (the first and last beam of every piece a
        cut made and kept, sorted), ``dropped_indices`` (members of pieces
        below ``min_points``, sorted).
    """
    return _on_sorted(groups, lambda members: _split_inconsistent(points, members, criteria)[0])


def _on_sorted(groups: Sequence[Any], stage: Callable[[list[np.ndarray]], StageResult]) -> StageResult:
    """Run ``stage`` on the groups' non-empty index arrays sorted by first beam.

    An empty group has nothing to test or join; it stays, in front.
    """
    arrays = [_indices_of(g) for g in groups]
    empty = [a for a in arrays if a.size == 0]
    result = stage(sorted((a for a in arrays if a.size), key=lambda a: (int(a[0]), int(a[-1]))))
    return StageResult(tuple(empty) + result.items, result.diagnostics) if empty else result


def _split_inconsistent(points: ScanPoints, arrays: list[np.ndarray],
                        criteria: SegmentCriteria) -> tuple[StageResult, list[float] | None]:
    """:func:`split_inconsistent` on index arrays, with each output group's ``T`` (None when off)."""
    gate = criteria.consistency_gate
    empty = {"n_inconsistent": 0, "n_splits": 0, "split_after": [], "piece_ranges": [],
             "dropped_indices": np.empty(0, np.intp)}
    if gate is None or not arrays:
        return StageResult(tuple(arrays), empty), None
    flat, bounds = _flatten(points, arrays)
    fast = _split_rounds_compiled(points, arrays, flat, bounds, criteria, empty)
    if fast is not None:
        return fast
    T = _residual_sums(points, flat, bounds, gate)
    bad = _consistency_ratio(points, flat, bounds, gate, T) > 1.0
    if not bad.any():
        return StageResult(tuple(arrays), empty), T.tolist()
    b = bounds.tolist()
    out = [(a, t) for a, t, failed in zip(arrays, T.tolist(), bad.tolist()) if not failed]
    failing = [flat[b[k]:b[k + 1]] for k in np.flatnonzero(bad).tolist()]
    cuts: list[int] = []
    dropped: list[np.ndarray] = []
    piece_ranges: list[tuple[int, int]] = []
    while failing:
        pieces = []
        for pos in failing:
            if pos.size < 4:  # no two pieces of two points: not a line at all
                dropped.append(pos)
                continue
            k = _two_line_break(points.xy.take(pos, axis=0))
            cuts.append(int(points.indices[pos[k - 1]]))
            for part in (pos[:k], pos[k:]):
                (pieces if part.size >= criteria.min_points else dropped).append(part)
        if not pieces:
            break
        p_flat, p_bounds = np.concatenate(pieces), _sized(pieces)
        p_T = _residual_sums(points, p_flat, p_bounds, gate)
        again = (_consistency_ratio(points, p_flat, p_bounds, gate, p_T) > 1.0).tolist()
        made = [(points.indices.take(p), t) for p, t, failed in zip(pieces, p_T.tolist(), again) if not failed]
        out.extend(made)
        piece_ranges.extend((int(a[0]), int(a[-1])) for a, _ in made)
        failing = [p for p, failed in zip(pieces, again) if failed]
    out.sort(key=lambda at: (int(at[0][0]), int(at[0][-1])))
    lost = np.unique(points.indices.take(np.concatenate(dropped))) if dropped else np.empty(0, np.intp)
    result = StageResult(tuple(a for a, _ in out), {"n_inconsistent": int(bad.sum()), "n_splits": len(cuts),
                                                    "split_after": sorted(cuts), "piece_ranges": sorted(piece_ranges),
                                                    "dropped_indices": lost})
    return result, [t for _, t in out]


def _split_rounds_compiled(points: ScanPoints, arrays: list[np.ndarray], flat: np.ndarray, bounds: np.ndarray,
                           criteria: SegmentCriteria,
                           empty: dict[str, Any]) -> tuple[StageResult, list[float]] | None:
    """:func:`_split_inconsistent`'s rounds in one kernel call; None when the kernels are off."""
    kernels = _compiled.kernels("postprocess")
    if kernels is None:
        return None
    gate = criteria.consistency_gate
    table = _chi2_table(gate.alpha, max(int(flat.size) - 2, 1))
    n_bad, out_flat, out_bounds, T, cuts, dropped, made = kernels["split_rounds"](
        np.ascontiguousarray(points.xy), np.ascontiguousarray(points.cov.reshape(-1, 4)),
        np.ascontiguousarray(points.indices), flat, bounds, int(criteria.min_points), table,
        float(gate.model_sigma) ** 2, _ZERO_RESIDUAL, _EPS)
    if not n_bad:
        return StageResult(tuple(arrays), empty), T.tolist()
    beams = points.indices.take(out_flat)
    b = out_bounds.tolist()
    lost = np.unique(points.indices.take(dropped)) if dropped.size else np.empty(0, np.intp)
    piece_ranges = sorted(zip(points.indices.take(made[:, 0]).tolist(), points.indices.take(made[:, 1]).tolist()))
    return StageResult(tuple(beams[lo:hi] for lo, hi in zip(b[:-1], b[1:])),
                       {"n_inconsistent": int(n_bad), "n_splits": int(cuts.size), "split_after": sorted(cuts.tolist()),
                        "piece_ranges": piece_ranges, "dropped_indices": lost}), T.tolist()


def _adjacent_pairs(points: ScanPoints, members: Sequence[np.ndarray], which: Sequence[int],
                    criteria: SegmentCriteria, gate: Gate) -> np.ndarray:
    """For each ``i`` in ``which``: whether group ``i + 1`` continues group ``i`` in beam order.

    ``members`` are the groups' sorted beam indices. They may share their end
    beam (a Split & Merge corner) but not more, at most
    ``criteria.max_invalid`` beams may be missing between them, and their
    facing end points must pass the gap test of :func:`split_gaps` (one
    batched call for all pairs).
    """
    last = np.array([int(members[i][-1]) for i in which], dtype=np.intp)
    first = np.array([int(members[i + 1][0]) for i in which], dtype=np.intp)
    ok = (first >= last) & (first - last - 1 <= criteria.max_invalid)
    apart = np.flatnonzero(ok & (first > last))
    if apart.size:
        ends = points.positions_of(np.column_stack((last[apart], first[apart])).ravel())
        far, gap = _gap_breaks(points, ends, criteria, gate)
        ok[apart] = ~(far | gap)[::2]  # pairs (0, 1), (2, 3), ...; (1, 2) joins two different pairs
    return ok


def _union_many(parts: Sequence[np.ndarray]) -> np.ndarray:
    """:func:`_union_of` of neighbours in beam order, left to right."""
    joined = parts[0]
    for b in parts[1:]:
        joined = _union_of(joined, b)
    return joined


def _union_of(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The sorted union of two sorted index arrays where ``b`` starts at or after ``a``'s end."""
    return np.concatenate((a, b[1:])) if b[0] == a[-1] else np.concatenate((a, b))


def merge_consistent(points: ScanPoints, groups: Sequence[Any], criteria: SegmentCriteria = SegmentCriteria(),
                     gate: Gate | None = None) -> StageResult:
    """Merge neighbouring groups that the fit-consistency test takes for one line.

    The counterpart of :func:`split_inconsistent`. A segmenter can cut one
    wall into pieces that its gate keeps apart: Split & Merge at a noise
    spike beyond its split threshold (3 cm range noise puts one point in 100
    beyond 8 cm), RANSAC and Hough when an inlier band misses a few points.
    Two groups that follow each other in beam order, with no gap that
    :func:`split_gaps` would cut (``gate``, else ``criteria.gap_gate``) and
    sharing at most their end beam, are merged when

    * their union passes the test of :func:`split_inconsistent`, and
    * the test of one line against two lines meeting at the junction (a Chow
      test at a known break point, far more powerful against a kink):
      ``T_union - T_A - T_B <= chi2_2(1 - merge_alpha)``, with the ``T`` of
      :func:`_residual_sums` under ``criteria.consistency_gate`` and
      ``criteria.merge_alpha`` (0.05: a merge asks for stronger evidence
      than a split).

    Like the merge of Split & Merge (§5.2), the pair that fits best (the
    larger of its two statistic-to-quantile ratios smallest) merges first;
    the merges run in rounds (each group in at most one merge per round),
    after which the pairs around the new unions are scored again, until no
    pair passes.

    Parameters
    ----------
    points : ScanPoints
    groups : sequence of PointGroup, FittedGroup or index arrays
    criteria : SegmentCriteria
    gate : Gate, optional
        Replaces ``criteria.gap_gate`` in the gap test.

    Returns
    -------
    StageResult
        ``items``: the groups' beam index arrays sorted by first beam index.
        ``diagnostics``: ``n_merged``, ``merged_ranges`` (the first and last
        beam of every union, sorted).
    """
    return _on_sorted(groups, lambda members: _merge_consistent(points, members, criteria, gate))


def _merge_consistent(points: ScanPoints, members: list[np.ndarray], criteria: SegmentCriteria, gate: Gate | None,
                      own: list[float] | None = None) -> StageResult:
    """:func:`merge_consistent` on index arrays sorted by first beam; ``own``: their ``T``, if known."""
    consistency = criteria.consistency_gate
    empty = {"n_merged": 0, "merged_ranges": []}
    if consistency is None or len(members) < 2:
        return StageResult(tuple(members), empty)
    gap_gate = criteria.gap_gate if gate is None else gate
    kink_limit = float(chi2_thresholds(criteria.merge_alpha, [2])[0])
    # Each group's own statistic, kept up to date through the merges.
    flat, bounds = _flatten(points, members)
    if own is None:
        own = _residual_sums(points, flat, bounds, consistency).tolist()
    else:
        own = list(own)
    fast = _merge_rounds_compiled(points, members, flat, bounds, own, criteria, gap_gate, kink_limit)
    if fast is not None:
        return fast

    def score(which: list[int]) -> list[tuple[float, np.ndarray | None, float]]:
        """(ratio, union indices, union T) of group ``i`` with ``i + 1``; inf when not adjacent."""
        out: list[tuple[float, np.ndarray | None, float]] = [(np.inf, None, np.nan)] * len(which)
        if not which:
            return out
        todo = np.flatnonzero(_adjacent_pairs(points, members, which, criteria, gap_gate)).tolist()
        if todo:
            unions = [_union_of(members[which[t]], members[which[t] + 1]) for t in todo]
            u_flat, u_bounds = _flatten(points, unions)
            T_union = _residual_sums(points, u_flat, u_bounds, consistency)
            T_sides = np.array([own[which[t]] + own[which[t] + 1] for t in todo])
            whole = _consistency_ratio(points, u_flat, u_bounds, consistency, T_union)
            with np.errstate(invalid="ignore"):
                kink = np.maximum(T_union - T_sides, 0.0) / kink_limit
            ratio = np.where(np.isnan(kink), np.inf, np.maximum(whole, kink))
            for t, r, u, T in zip(todo, ratio.tolist(), unions, T_union.tolist()):
                out[t] = (r, u, T)
        return out

    ranked = score(list(range(len(members) - 1)))
    merged_ranges: list[tuple[int, int]] = []
    while True:
        # One round merges, best first, every passing pair whose groups no
        # better pair of the round has taken; then the pairs around the new
        # unions are scored again, all in one batch.
        order = sorted((r, i) for i, (r, _, _) in enumerate(ranked) if r <= 1.0)
        if not order:
            break
        taken: set[int] = set()
        chosen = []
        for _, i in order:
            if i not in taken and i + 1 not in taken:
                taken.update((i, i + 1))
                chosen.append(i)
        for i in sorted(chosen, reverse=True):  # from the end, so the earlier positions stay valid
            _, union, T = ranked[i]
            members[i : i + 2] = [union]
            own[i : i + 2] = [T]
            merged_ranges.append((int(union[0]), int(union[-1])))
            del ranked[i]
        # Position of each union now: chosen pairs before it each removed one group.
        at = [i - k for k, i in enumerate(sorted(chosen))]
        near = sorted({k for i in at for k in (i - 1, i) if 0 <= k < len(members) - 1})
        for k, v in zip(near, score(near)):
            ranked[k] = v
    merged_ranges.sort()
    return StageResult(tuple(members), {"n_merged": len(merged_ranges), "merged_ranges": merged_ranges})


def _merge_rounds_compiled(points: ScanPoints, members_in: list[np.ndarray], flat: np.ndarray, bounds: np.ndarray,
                           own: list[float], criteria: SegmentCriteria, gap_gate: Gate,
                           kink_limit: float) -> StageResult | None:
    """:func:`_merge_consistent`'s rounds in one kernel call; None where the numpy path must run.

    That is: the kernels are off, the gap gate is not a built-in one, or a
    gap test met a value it cannot judge (the numpy path then raises).
    """
    kernels = _compiled.kernels("postprocess")
    kernel_gate = _compiled.gate_parameters(gap_gate, dof=2)
    if kernels is None or kernel_gate is None or np.any(bounds[1:] == bounds[:-1]):
        return None
    consistency = criteria.consistency_gate
    table = _chi2_table(consistency.alpha, max(int(flat.size) - 2, 1))
    first, last, _, made, status = kernels["merge_rounds"](
        np.ascontiguousarray(points.xy), np.ascontiguousarray(points.cov.reshape(-1, 4)),
        np.ascontiguousarray(points.polar[:, 0]), np.ascontiguousarray(points.polar[:, 1]),
        np.ascontiguousarray(points.indices), flat, bounds, np.asarray(own, dtype=np.float64), *kernel_gate,
        float(_cos_deg(criteria.gap_max_incidence_deg)), int(criteria.max_invalid), table, kink_limit,
        float(consistency.model_sigma) ** 2, _ZERO_RESIDUAL, _EPS)
    if status != _compiled.OK:
        return None
    if not made.size:
        members = tuple(members_in)
    else:
        members = tuple(members_in[a] if a == b else
                        _union_many([members_in[k] for k in range(a, b + 1)])
                        for a, b in zip(first.tolist(), last.tolist()))
    merged_ranges = sorted(zip(points.indices.take(made[:, 0]).tolist(), points.indices.take(made[:, 1]).tolist()))
    return StageResult(members, {"n_merged": len(merged_ranges), "merged_ranges": merged_ranges})


# -- stage 3d: end boundaries against the points beyond ---------------------------------

def refine_ends(points: ScanPoints, groups: Sequence[Any], criteria: SegmentCriteria = SegmentCriteria(),
                gate: Gate | None = None) -> StageResult:
    """Move each group's end to the most likely boundary with the points beyond it.

    RANSAC (§5.3) and the Hough transform (§5.4) collect a group as the
    points within a band around one line, so a group ends where the band
    leaves the scan, not where the wall does: near a corner the band holds
    the first points of the next wall as well. On a short wall (5 to 9
    points, the edges of a 60-vertex polygon) two or three such points tilt
    the line beyond its own 3σ, and they are too few for the group's own
    residuals to show it (:func:`trim_ends` tests one end point against a
    line the others still tilt). Split & Merge (§5.2) has no such problem:
    it splits at the point farthest from a chord, at the corner.

    The points beyond the end are the evidence. For each end, up to
    ``min_points`` points that follow it in the scan (the neighbouring wall,
    whether or not some group holds them), as far as the gap test of
    :func:`split_gaps` lets the scan continue and at least three (two
    points fit any line), and the group's last ``k``
    members (``0 <= k <= max_end_trim``, the group keeping ``min_points``)
    are modelled as two lines, the group's ``n - k`` first members on one
    and the ``k`` members with the points beyond on the other. ``k`` is the
    maximum likelihood boundary: it minimises the sum of the two lines'
    normalised residual sums ``T`` (:func:`_residual_sums` under
    ``criteria.consistency_gate``; the two models have the same number of
    parameters, so the likelihood alone decides, a tie for the end as it
    is). A boundary is only moved where there is one to place: the run of
    the group's points and the points beyond must not be one line, the
    two-line likelihood ratio ``T(all) - T(two lines)`` exceeding the
    chi-square quantile with 2 degrees of freedom at the consistency gate's
    level (where the group simply continues along its wall, every boundary
    fits equally well and none is moved). The members beyond the boundary
    leave the group. The last ends of all groups are refined first, then the
    first ends of the groups so trimmed.

    Not in the thesis, like the other consistency stages; off unless
    ``criteria.refine_ends`` is True, and off when
    ``criteria.consistency_gate`` is None or ``criteria.max_end_trim`` is 0.

    Parameters
    ----------
    points : ScanPoints
    groups : sequence of PointGroup, FittedGroup or index arrays
    criteria : SegmentCriteria
    gate : Gate, optional
        The gap test between the end and the points beyond (as
        :func:`split_gaps`); default ``criteria.gap_gate``.

    Returns
    -------
    StageResult
        ``items``: the groups' beam index arrays sorted by first beam index.
        ``diagnostics``: ``n_refined`` (ends moved), ``refined_indices``
        (beams that left a group, sorted).
    """
    return _on_sorted(groups, lambda members: _refine_ends(points, members, criteria, gate))


def _beyond(points: ScanPoints, ends: np.ndarray, step: int, count: int, criteria: SegmentCriteria,
            gate: Gate) -> list[np.ndarray]:
    """For each end position: up to ``count`` positions that follow it ``step`` (+1 or -1) apart.

    The run stops before the first pair that the gap test of
    :func:`split_gaps` would split (distance or missing beams); one batched
    test for all ends.
    """
    N = len(points)
    chains = [np.arange(e + step, e + step * (count + 1), step) for e in ends.tolist()]
    chains = [c[(c >= 0) & (c < N)] for c in chains]
    # Each chain with its end in front, in ascending position order for the test.
    rows = [np.concatenate(([e], c)) for e, c in zip(ends.tolist(), chains)]
    asc = [r if step > 0 else r[::-1] for r in rows]
    flat = np.concatenate(asc)
    far, gap = _gap_breaks(points, flat, criteria, gate)
    broken = far | gap
    out = []
    at = 0
    for r, c in zip(asc, chains):
        b = broken[at:at + r.size - 1]  # the pairs inside this chain; the one after it joins two chains
        at += r.size
        if step < 0:
            b = b[::-1]  # from the end outwards
        cut = np.flatnonzero(b)
        out.append(c[:int(cut[0])] if cut.size else c)
    return out


def _refine_ends(points: ScanPoints, members: list[np.ndarray], criteria: SegmentCriteria,
                 gate: Gate | None) -> StageResult:
    """:func:`refine_ends` on non-empty index arrays sorted by first beam."""
    consistency = criteria.consistency_gate
    empty = {"n_refined": 0, "refined_indices": np.empty(0, np.intp)}
    if not criteria.refine_ends or consistency is None or criteria.max_end_trim == 0 or not members:
        return StageResult(tuple(members), empty)
    gap_gate = criteria.gap_gate if gate is None else gate
    limit = float(chi2_thresholds(consistency.alpha, [2])[0])
    fast = _refine_rounds_compiled(points, members, criteria, gap_gate, limit)
    if fast is not None:
        return fast
    pos = _positions(points, members)
    removed: list[np.ndarray] = []
    for step in (1, -1):  # the last ends, then the first ends
        todo = [g for g, p in enumerate(pos) if p.size > criteria.min_points]
        if not todo:
            continue
        ends = np.array([pos[g][-1] if step > 0 else pos[g][0] for g in todo], dtype=np.intp)
        beyond = _beyond(points, ends, step, criteria.min_points, criteria, gap_gate)
        # The line beyond needs a residual to be a line at all: two points fit any.
        cases = [(g, o) for g, o in zip(todo, beyond) if o.size >= 3]
        if not cases:
            continue
        # Every candidate boundary of every case in one batch: for k = 0 .. kmax
        # the head (the first n - k members) and the rest (k members and the
        # points beyond), then the run of all of them.
        pieces: list[np.ndarray] = []
        layout = []
        for g, o in cases:
            seq = pos[g] if step > 0 else pos[g][::-1]  # towards the end
            n = seq.size
            kmax = min(int(criteria.max_end_trim), n - criteria.min_points)
            for k in range(kmax + 1):
                pieces.append(seq[:n - k])
                pieces.append(np.concatenate((seq[n - k:], o)))
            pieces.append(np.concatenate((seq, o)))
            layout.append((g, kmax))
        flat, bounds = _flatten_positions(pieces)
        T = _residual_sums(points, flat, bounds, consistency)
        at = 0
        for g, kmax in layout:
            two = T[at:at + 2 * (kmax + 1):2] + T[at + 1:at + 2 * (kmax + 1):2]
            whole = T[at + 2 * (kmax + 1)]
            at += 2 * (kmax + 1) + 1
            k = int(np.argmin(two))  # the first of equal minima: the end as it is wins a tie
            if k == 0 or not two[k] < two[0] or not whole - two[k] > limit:
                continue
            p = pos[g]
            gone, pos[g] = (p[-k:], p[:-k]) if step > 0 else (p[:k], p[k:])
            removed.append(gone)
    arrays = sorted((points.indices.take(p) for p in pos), key=lambda a: (int(a[0]), int(a[-1])))
    lost = np.unique(points.indices.take(np.concatenate(removed))) if removed else np.empty(0, np.intp)
    return StageResult(tuple(arrays), {"n_refined": len(removed), "refined_indices": lost})


def _refine_rounds_compiled(points: ScanPoints, members: list[np.ndarray], criteria: SegmentCriteria,
                            gap_gate: Gate, limit: float) -> StageResult | None:
    """:func:`_refine_ends` in one kernel call; None where the numpy path must run.

    That is: the kernels are off, the gap gate is not a built-in one, or a
    gap test met a value it cannot judge.
    """
    kernels = _compiled.kernels("postprocess")
    kernel_gate = _compiled.gate_parameters(gap_gate, dof=2)
    if kernels is None or kernel_gate is None:
        return None
    flat, bounds = _flatten(points, members)
    lo, hi, removed, n_moved, status = kernels["refine_rounds"](
        np.ascontiguousarray(points.xy), np.ascontiguousarray(points.cov.reshape(-1, 4)),
        np.ascontiguousarray(points.polar[:, 0]), np.ascontiguousarray(points.polar[:, 1]),
        np.ascontiguousarray(points.indices), flat, bounds, int(criteria.min_points), int(criteria.max_end_trim),
        *kernel_gate, float(_cos_deg(criteria.gap_max_incidence_deg)), int(criteria.max_invalid), limit,
        float(criteria.consistency_gate.model_sigma) ** 2, _ZERO_RESIDUAL, _EPS)
    if status != _compiled.OK:
        return None
    beams = points.indices.take(flat)
    arrays = sorted((beams[a:b] for a, b in zip(lo.tolist(), hi.tolist())), key=lambda a: (int(a[0]), int(a[-1])))
    lost = np.unique(points.indices.take(removed)) if removed.size else np.empty(0, np.intp)
    return StageResult(tuple(arrays), {"n_refined": int(n_moved), "refined_indices": lost})


def _refit_changed(points: ScanPoints, fitted: Sequence[FittedGroup], members: Sequence[np.ndarray],
                   fit: str) -> tuple[FittedGroup, ...]:
    """``members`` as fitted groups: those of ``fitted`` with the same members as they are, the others fitted.

    After :func:`refine_ends` only the groups whose ends moved need a new line.
    """
    kept = {g.indices.tobytes(): g for g in fitted}
    changed = [a for a in members if a.tobytes() not in kept]
    refits = iter(_fit_located(points, *_flatten(points, changed), fit) if changed else ())
    return tuple(kept[a.tobytes()] if a.tobytes() in kept else next(refits) for a in members)


def _flatten_positions(pieces: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Position arrays laid out as :func:`_flatten` does: ``(flat, bounds)``."""
    return np.concatenate(pieces).astype(np.intp, copy=False), _sized(pieces)


# -- stage 4: overlaps -------------------------------------------------------------

def _first_overlap(keys: Sequence[tuple[int, int]]) -> tuple[int, int] | None:
    """The first pair ``i < j`` of groups whose index ranges share more than one beam index.

    ``keys`` are the ``(first, last)`` beam indices of the groups, sorted. Two
    groups that share only an endpoint (a corner that both sides of Split &
    Merge keep) do not overlap. The smallest ``i``, then the smallest ``j``:
    the first hit of the upper triangle in row-major order. Since the firsts
    are sorted, the ranges of ``i`` and ``j > i`` share
    ``min(last_i, last_j) - first_j`` steps, and row ``i`` ends at the first
    ``j`` with ``first_j >= last_i``; a pass over the keys in Python, instead
    of an n x n matrix per overlap round (about 90 rounds a Hough-neighbour
    scan).
    """
    n = len(keys)
    for i in range(n - 1):
        last_i = keys[i][1]
        for j in range(i + 1, n):
            first_j, last_j = keys[j]
            if first_j >= last_i:
                break
            if min(last_i, last_j) - first_j >= 1:
                return i, j
    return None


def _normalised_squares(points: ScanPoints, idx: np.ndarray, line: Line, gate: Gate) -> np.ndarray:
    """Squared point-line residuals, divided by their variance for a variance gate."""
    pos = points.positions_of(idx)
    xy = points.xy.take(pos, axis=0)
    if gate.needs_variance:
        d, var = point_line_residual_variance(xy, points.cov.take(pos, axis=0), line.rho, line.theta, line.cov)
        return d * d / var
    d = xy @ line.normal - line.rho
    return d * d


def _merge_ok(points: ScanPoints, idx: np.ndarray, line: Line, gate: Gate, pos: np.ndarray | None = None) -> bool:
    """Whether every member passes the point-line gate; ``pos``: the members' positions, if known."""
    if pos is None:
        pos = points.positions_of(idx)
    xy = points.xy.take(pos, axis=0)
    if gate.needs_variance:
        d, var = point_line_residual_variance(xy, points.cov.take(pos, axis=0), line.rho, line.theta, line.cov)
        return bool(np.all(accept_jointly(gate, d, var)))
    d = xy @ line.normal - line.rho
    return bool(np.all(accept_jointly(gate, d, ranges=points.polar[:, 0].take(pos))))


def _best_split(points: ScanPoints, A: FittedGroup, B: FittedGroup, min_points: int, gate: Gate) -> int | None:
    """Where to divide two partly overlapping groups: A keeps members <= s, B those > s.

    Among the splits that leave both groups ``min_points``, the one that loses
    the fewest points (a point both hold is not lost), then the one with the
    smallest sum of (normalised) squared residuals of the overlap's points to
    the line of the group that keeps them. None when no split is allowed.
    """
    lo, hi = int(B.indices[0]), int(A.indices[-1])
    a_in = A.indices[(A.indices >= lo) & (A.indices <= hi)]
    b_in = B.indices[(B.indices >= lo) & (B.indices <= hi)]
    union = np.union1d(a_in, b_in)
    cand = np.concatenate(([lo - 1], union))
    # Members of A in [lo, s] and of B in (s, hi] for each candidate s.
    na = np.searchsorted(a_in, cand, side="right")
    nb = b_in.size - np.searchsorted(b_in, cand, side="right")
    keep_a = A.indices.size - a_in.size + na
    keep_b = B.indices.size - b_in.size + nb
    lost = union.size - na - nb
    ra = np.concatenate(([0.0], np.cumsum(_normalised_squares(points, a_in, A.line, gate))))
    rb = np.concatenate(([0.0], np.cumsum(_normalised_squares(points, b_in, B.line, gate))))
    cost = ra[na] + (rb[-1] - rb[b_in.size - nb])
    ok = (keep_a >= min_points) & (keep_b >= min_points)
    if not ok.any():
        return None
    order = np.lexsort((cost, lost))  # fewest lost, then smallest residuals
    best = order[ok[order]][0]
    return int(cand[best])


def _union_test_compiled(points: ScanPoints, union: np.ndarray, pos: np.ndarray, gate: Gate, fit: str,
                         trusted: list[bool]) -> tuple[FittedGroup, bool] | None:
    """The union's TLS refit and :func:`_merge_ok` in one kernel; None to run them in numpy.

    Only for the TLS refit of trusted points (``trusted``: resolve_overlaps'
    one check, made here when not yet) and the two built-in gates; None also
    where the fit would raise or the gate meets a value it cannot judge.
    """
    kernels = _compiled.kernels("postprocess")
    joint = (_family_threshold(float(gate.alpha), bool(gate.familywise), int(pos.size), 1)
             if type(gate) is MahalanobisGate else None)
    kernel_gate = _compiled.gate_parameters(gate, limit=joint)
    if kernels is None or fit != "tls" or kernel_gate is None:
        return None
    if not trusted:
        trusted.append(_trusted_points(points.xy, points.cov))
    if not trusted[0]:
        return None
    ok, rho, theta, p11, p12, p22, mergeable = kernels["union_test"](
        np.ascontiguousarray(points.xy[:, 0]), np.ascontiguousarray(points.xy[:, 1]),
        np.ascontiguousarray(points.cov.reshape(-1, 4)), np.ascontiguousarray(points.polar[:, 0]),
        np.ascontiguousarray(pos, dtype=np.intp), *kernel_gate, _TLS_EPS)
    if ok != 1:
        return None
    return FittedGroup(union, Line(rho, theta, np.array([[p11, p12], [p12, p22]]))), bool(mergeable)


#: :func:`_joint_limits`' tables, by ``(alpha, familywise)``.
_JOINT_LIMITS: dict[tuple[float, bool], np.ndarray] = {}
#: The limits a Euclidean merge gate hands the kernel (it reads none): read-only like the tables, so that
#: both gates share one compiled signature.
_NO_LIMITS = np.zeros(1)
_NO_LIMITS.flags.writeable = False


def _joint_limits(gate: MahalanobisGate, n: int) -> np.ndarray:
    """Entry ``k``: the chi-square level at which :func:`accept_jointly` tests ``k`` residuals, for ``k <= n``.

    That is ``_family_threshold(alpha, familywise, k, 1)``, which the merge
    test of a union of ``k`` points uses. Kept per ``(alpha, familywise)`` in
    a read-only table that grows by doubling; the quantiles come from one
    vectorised call instead of one call per size (about 50 µs each), with
    the same values (a test checks every entry).
    """
    from .gating import sidak_alpha

    alpha, familywise = float(gate.alpha), bool(gate.familywise)
    table = _JOINT_LIMITS.get((alpha, familywise))
    if table is None or table.size <= n:
        from scipy.stats import chi2

        size = max(64, 1 << int(n).bit_length())
        level = np.array([sidak_alpha(alpha, k) if familywise else alpha for k in range(size)])
        with np.errstate(divide="ignore", invalid="ignore"):
            table = np.where(level <= 0.0, np.inf, chi2.ppf(1.0 - level, 1))
        table.flags.writeable = False
        _JOINT_LIMITS[(alpha, familywise)] = table
    return table


def _overlap_diagnostics(events: list[dict[str, Any]], removed: np.ndarray) -> dict[str, Any]:
    """:func:`resolve_overlaps`' diagnostics from its events and the beams that left every group."""
    counts = {"merged": 0, "cut": 0, "erased": 0}
    for event in events:
        counts[event["action"]] += 1
    return {**counts, "events": events, "removed_indices": removed, "n_removed_points": int(removed.size)}


def _overlap_events(rows: np.ndarray, bounds: np.ndarray, removed: np.ndarray) -> list[dict[str, Any]]:
    """:func:`resolve_overlaps`' event dicts from the ``overlap_rounds`` kernel's rows.

    A row is (action code, the two groups' keys, the cut or erased range or
    the division's beam); event ``e`` removed the beams
    ``removed[bounds[e]:bounds[e + 1]]``. The dicts have the numpy loop's
    keys in its order, with Python ints.
    """
    events = []
    b = bounds.tolist()
    for (code, fi, li, fj, lj, x0, x1), lo, hi in zip(rows.tolist(), b[:-1], b[1:]):
        ranges, gone = [(fi, li), (fj, lj)], removed[lo:hi]
        if code == 0:
            events.append({"ranges": ranges, "action": "merged", "removed": gone})
        elif code == 1:
            events.append({"ranges": ranges, "action": "cut", "cut_range": (x0, x1), "removed": gone})
        elif code == 2:
            events.append({"ranges": ranges, "action": "cut", "split_after": x0, "removed": gone})
        else:
            events.append({"ranges": ranges, "action": "erased", "erased_range": (x0, x1), "removed": gone})
    return events


def _resolve_overlaps_compiled(points: ScanPoints, fitted: Sequence[FittedGroup], criteria: SegmentCriteria,
                               merge_gate: Gate, gap_gate: Gate, fit: str) -> StageResult | None:
    """:func:`resolve_overlaps` in one kernel call; None where the numpy loop must run.

    That is: the kernels are off, the refit is not TLS, a gate is not a
    built-in one, a group is empty, not increasing or names a beam that
    ``points`` lacks, the points fail the fits' input checks
    (:func:`probseg.fitting._trusted_points`), or a fit or a gate test meets
    what the kernel cannot judge (the numpy loop then raises the error or
    judges it). The kernel refits with the TLS sums of the ``tls`` kernel,
    which the numpy loop's merge test uses too when the kernels are on; its
    cut pieces' lines differ from numpy's ``_tls`` in the last bits.

    Raises
    ------
    FitError
        When the resolutions do not settle within ``criteria.max_overlap_rounds``.
    """
    kernels = _compiled.kernels("postprocess")
    merge_kernel_gate = _compiled.gate_parameters(merge_gate, limit=0.0)  # the limits come per union size
    gap_kernel_gate = _compiled.gate_parameters(gap_gate, dof=2)
    if kernels is None or fit != "tls" or merge_kernel_gate is None or gap_kernel_gate is None:
        return None
    arrays = [g.indices for g in fitted]
    if not arrays:
        return StageResult((), _overlap_diagnostics([], np.empty(0, np.intp)))
    try:
        beams = np.concatenate(arrays)
    except ValueError:  # index arrays of different dimensions: the numpy loop's error
        return None
    if beams.ndim != 1 or beams.dtype.kind not in "iu":
        return None
    beams = beams.astype(np.intp, copy=False)
    bounds, order, overlapping = kernels["overlap_order"](beams, np.array([a.size for a in arrays], dtype=np.intp))
    if overlapping < 0:
        return None  # an empty group: the numpy loop raises
    if not overlapping:
        # Most scans of all methods but Hough by neighbourship: the groups
        # in order, without gathering their lines.
        return StageResult(tuple(fitted[k] for k in order.tolist()), _overlap_diagnostics([], np.empty(0, np.intp)))
    if not _trusted_points(points.xy, points.cov):
        return None
    lines = [g.line for g in fitted]
    limits = _joint_limits(merge_gate, len(points)) if type(merge_gate) is MahalanobisGate else _NO_LIMITS
    status, settled, *found = kernels["overlap_rounds"](
        np.ascontiguousarray(points.xy), np.ascontiguousarray(points.cov.reshape(-1, 4)),
        np.ascontiguousarray(points.polar[:, 0]), np.ascontiguousarray(points.polar[:, 1]),
        np.ascontiguousarray(points.indices), beams, bounds,
        np.array([(line.rho, line.theta) for line in lines], dtype=np.float64),
        np.array([line.cov for line in lines], dtype=np.float64), *merge_kernel_gate[:4], limits, *gap_kernel_gate,
        float(_cos_deg(criteria.gap_max_incidence_deg)), int(criteria.max_invalid), int(criteria.min_points),
        int(criteria.max_overlap_rounds), _TLS_EPS)
    if status != _compiled.OK:
        return None
    if not settled:
        raise FitError(f"resolve_overlaps did not settle within {criteria.max_overlap_rounds} rounds")
    return _overlap_stage(points, fitted, *found)


def _overlap_stage(points: ScanPoints, fitted: Sequence[FittedGroup], kept: np.ndarray, kept_bounds: np.ndarray,
                   origin: np.ndarray, kept_lines: np.ndarray, gone: np.ndarray, rows: np.ndarray,
                   event_bounds: np.ndarray, event_removed: np.ndarray) -> StageResult:
    """:func:`resolve_overlaps`' result from what the ``overlap_rounds`` kernel found.

    ``kept[kept_bounds[k]:kept_bounds[k + 1]]``: the positions of the
    members of the ``k``-th group left; ``origin[k]``: the input group it
    is, or -1 for a refit with the line ``kept_lines[k]`` (rho, theta, P11,
    P12, P22). ``gone``: the positions that left every group. The events as
    :func:`_overlap_events` reads them, with positions.
    """
    beam_of = points.indices
    kept_beams = beam_of.take(kept).astype(np.intp, copy=False)
    cov = kept_lines[:, [2, 3, 3, 4]].reshape(-1, 2, 2)
    items = []
    b = kept_bounds.tolist()
    for k, (o, rho, theta, lo, hi) in enumerate(zip(origin.tolist(), kept_lines[:, 0].tolist(),
                                                  kept_lines[:, 1].tolist(), b[:-1], b[1:])):
        # A group no resolution replaced is handed back as it came, with its line.
        items.append(fitted[o] if o >= 0 else FittedGroup(kept_beams[lo:hi], Line(rho, theta, cov[k])))
    events = _overlap_events(rows, event_bounds, beam_of.take(event_removed).astype(np.intp, copy=False))
    return StageResult(tuple(items), _overlap_diagnostics(events, beam_of.take(gone).astype(np.intp, copy=False)))


def resolve_overlaps(
    points: ScanPoints, fitted: Sequence[FittedGroup], criteria: SegmentCriteria = SegmentCriteria(),
    gate: Gate | None = None, fit: str = "tls",
) -> StageResult:
    """Merge, cut or erase groups whose beam-index ranges overlap (thesis §6.3).

    Two groups overlap when their index ranges ``[first, last]`` share more
    than one beam index; a single shared endpoint is a corner and stays. For
    the first overlapping pair, in order of first index:

    1. **merge**: the union is fitted again and accepted when every member
       passes the point-line gate against the merged line (``gate``, else
       ``criteria.merge_gate``; a variance gate uses the residual variance of
       eq. 46 with the merged line's covariance) and the union has no gap that
       :func:`split_gaps` would split;
    2. **cut**, losing as few points as possible and leaving each group at
       least ``min_points``:

       * partly overlapping groups (A starts first, B ends last) are divided
         at one beam index ``s``: A keeps its members up to ``s``, B those
         after. The overlap's points are held by both, so a division loses
         only points that one group alone held. Of the allowed divisions the
         one that loses the fewest points, then fits best (smallest sum of
         squared residuals, normalised by their variance for a variance gate),
         is taken. (The thesis removes one group's whole overlapping part;
         that is the division at an end of the overlap, one of the
         candidates.)
       * a group whose range holds the other's range entirely loses its
         members inside that range, if it keeps ``min_points``; what is left
         is split by the gap rules (a wall behind a pillar becomes two
         pieces), and pieces below ``min_points`` are dropped and reported;
    3. **erase**: when no cut is allowed, the group with fewer points goes
       (the later one on a tie).

    Then the changed groups are fitted again and the search restarts, until no
    pair overlaps. Each step removes a group or shrinks the overlap, so it
    ends.

    With the compiled kernels (:mod:`probseg._compiled`), a TLS refit, the
    two built-in gates and points that pass the fits' input checks, all
    rounds run in one kernel call: the same groups, diagnostics and errors
    as the Python loop here, with the refitted lines equal to round-off
    (about 1e-13 relative). Anything else runs the loop.

    Parameters
    ----------
    points : ScanPoints
    fitted : sequence of FittedGroup
    criteria : SegmentCriteria
    gate : Gate, optional
        Replaces ``criteria.merge_gate`` in the merge test (and in the fit
        measure of a division) and ``criteria.gap_gate`` in the gap check of a
        merged or cut group.
    fit : {"tls", "eif"}
        The refit method.

    Returns
    -------
    StageResult
        ``items``: fitted groups sorted by first beam index. ``diagnostics``:
        ``merged``, ``cut``, ``erased`` (counts of resolutions), ``events``
        (one dict per resolution: ``action``, the two groups' ``ranges``, the
        beams ``removed`` from every group, and ``split_after`` for a
        division), ``removed_indices`` (all beams that left every group,
        sorted) and ``n_removed_points``.

    Raises
    ------
    FitError
        When the resolutions do not settle within
        ``criteria.max_overlap_rounds``.
    """
    _check_fit(fit)
    merge_gate = criteria.merge_gate if gate is None else gate
    gap_gate = criteria.gap_gate if gate is None else gate
    fast = _resolve_overlaps_compiled(points, fitted, criteria, merge_gate, gap_gate, fit)
    if fast is not None:
        return fast

    def key(g: FittedGroup) -> tuple[int, int]:
        return (int(g.indices[0]), int(g.indices[-1]))

    # The groups stay sorted by (first, last) beam index, with their keys in a
    # parallel list as Python ints: a resolution deletes two and inserts its
    # replacements after the equal keys, which is where the stable sort of
    # the remaining groups plus the replacements would put them.
    keys_in = [key(g) for g in fitted]
    order = sorted(range(len(fitted)), key=keys_in.__getitem__)
    groups = [fitted[k] for k in order]
    keys = [keys_in[k] for k in order]
    events: list[dict[str, Any]] = []
    counts = {"merged": 0, "cut": 0, "erased": 0}
    before = [g.indices for g in groups]
    # One check of all points, at the first refit, lets the TLS refits skip
    # theirs (same fits, same errors).
    trusted: list[bool] = []

    def refit(idx: np.ndarray, pos: np.ndarray | None = None) -> FittedGroup:
        if pos is None:
            pos = points.positions_of(idx)
        if not trusted:
            trusted.append(fit == "tls" and _trusted_points(points.xy, points.cov))
        xy, cov = points.xy.take(pos, axis=0), points.cov.take(pos, axis=0)
        return FittedGroup(idx, _tls_trusted(xy, cov) if trusted[0] else _fit(xy, cov, fit))

    def gap_pieces(idx: np.ndarray) -> list[np.ndarray]:
        pos = points.positions_of(idx)
        far, gap = _gap_breaks(points, pos, criteria, gap_gate)
        return np.split(idx, np.flatnonzero(far | gap) + 1)

    # The refit and the merge verdict of each union tested, by its beam indices:
    # both depend on nothing else. Hough by neighbourship hands over many
    # near-copies of one wall, so the union of the merged group and the next
    # copy is mostly the same set again (about 2 of 3 tests on csail).
    merge_tests: dict[tuple[str, bytes], tuple[Line, bool]] = {}

    def no_gap(pos: np.ndarray) -> bool:  # len(gap_pieces(idx)) == 1, from the positions
        far, gap = _gap_breaks(points, pos, criteria, gap_gate)
        return not (far | gap).any()

    for _ in range(criteria.max_overlap_rounds):
        if len(groups) < 2:
            break
        pair = _first_overlap(keys)
        if pair is None:
            break
        i, j = pair
        A, B = groups[i], groups[j]  # A starts first (or at the same index and ends first)
        event: dict[str, Any] = {"ranges": [keys[i], keys[j]]}
        union = np.union1d(A.indices, B.indices)
        union_key = (union.dtype.str, union.tobytes())
        seen = merge_tests.get(union_key)
        if seen is None:
            union_pos = points.positions_of(union)
            fast = _union_test_compiled(points, union, union_pos, merge_gate, fit, trusted)
            if fast is not None:
                merged, mergeable = fast
                mergeable = mergeable and no_gap(union_pos)
            else:
                merged = refit(union, union_pos)
                mergeable = no_gap(union_pos) and _merge_ok(points, union, merged.line, merge_gate, union_pos)
            merge_tests[union_key] = (merged.line, mergeable)
        else:
            line, mergeable = seen
            merged = FittedGroup(union, Line(line.rho, line.theta, line.cov.copy()))
        replacement: list[FittedGroup] = []
        if mergeable:
            event.update(action="merged", removed=np.empty(0, np.intp))
            replacement = [merged]
        else:
            b_in_a = A.indices[-1] >= B.indices[-1]  # B's range inside A's
            a_in_b = A.indices[0] == B.indices[0] and not b_in_a  # A's range inside B's
            if b_in_a or a_in_b:
                outer, inner = (A, B) if b_in_a else (B, A)
                inside = (outer.indices >= inner.indices[0]) & (outer.indices <= inner.indices[-1])
                rest = outer.indices[~inside]
                if inside.any() and rest.size >= criteria.min_points:
                    dropped = []
                    replacement = [inner]
                    for piece in gap_pieces(rest):
                        (replacement.append(refit(piece)) if piece.size >= criteria.min_points
                         else dropped.append(piece))
                    lost = np.setdiff1d(outer.indices[inside], inner.indices)
                    event.update(action="cut", cut_range=(int(outer.indices[0]), int(outer.indices[-1])),
                                 removed=np.concatenate([lost, *dropped]) if dropped else lost)
            else:
                split = _best_split(points, A, B, criteria.min_points, merge_gate)
                if split is not None:
                    keep_a, keep_b = A.indices[A.indices <= split], B.indices[B.indices > split]
                    lost = np.setdiff1d(union, np.concatenate((keep_a, keep_b)))
                    replacement = [refit(keep_a), refit(keep_b)]
                    event.update(action="cut", split_after=split, removed=lost)
            if not replacement:
                small, keep = (A, B) if len(A) < len(B) else (B, A)
                event.update(action="erased", erased_range=(int(small.indices[0]), int(small.indices[-1])),
                             removed=np.setdiff1d(small.indices, keep.indices))
                replacement = [keep]
        counts[event["action"]] += 1
        events.append(event)
        del groups[j], keys[j], groups[i], keys[i]  # j > i
        for g in replacement:
            k = key(g)
            at = bisect.bisect_right(keys, k)
            keys.insert(at, k)
            groups.insert(at, g)
    else:
        # The last allowed round may have resolved the last overlap.
        if len(groups) >= 2 and _first_overlap(keys) is not None:
            raise FitError(f"resolve_overlaps did not settle within {criteria.max_overlap_rounds} rounds")
    if events:
        after = np.concatenate([g.indices for g in groups]) if groups else np.empty(0, np.intp)
        removed = np.setdiff1d(np.concatenate(before), after)
    else:
        removed = np.empty(0, np.intp)
    return StageResult(tuple(groups), {**counts, "events": events, "removed_indices": removed,
                                       "n_removed_points": int(removed.size)})


# -- stage 5: endpoints ----------------------------------------------------------------

def acquire_endpoints(
    points: ScanPoints, fitted: Sequence[FittedGroup], extreme_search: bool = True
) -> tuple[Segment, ...]:
    """Segments whose endpoints are members projected onto the fitted line (thesis §6.4).

    With ``extreme_search`` the two members farthest apart along the line
    direction are projected (the thesis searches the farthest points on both
    sides of the middle of the first and last member, which picks the same
    two); without it, the first and last member in beam order. The start is
    the end whose member has the lower beam index.

    Parameters
    ----------
    points : ScanPoints
    fitted : sequence of FittedGroup
    extreme_search : bool

    Returns
    -------
    tuple of Segment
        In input order.
    """
    if not fitted:
        return ()
    flat, bounds = _flatten(points, fitted)
    return _endpoints(points, fitted, flat, bounds, extreme_search)


def _endpoints(points: ScanPoints, fitted: Sequence[FittedGroup], flat: np.ndarray, bounds: np.ndarray,
               extreme_search: bool) -> tuple[Segment, ...]:
    """:func:`acquire_endpoints` on members already located (see :func:`_flatten`)."""
    theta = np.array([g.line.theta for g in fitted])
    rho = np.array([g.line.rho for g in fitted])
    kernels = _compiled.kernels("postprocess")
    if kernels is not None and not np.any(bounds[1:] == bounds[:-1]):
        a, b = kernels["segment_ends"](np.ascontiguousarray(points.xy), np.ascontiguousarray(points.indices),
                                       np.ascontiguousarray(flat, dtype=np.intp), bounds, np.cos(theta),
                                       np.sin(theta), rho, bool(extreme_search))
        return tuple(Segment(g.line, a[k], b[k], np.asarray(g.indices)) for k, g in enumerate(fitted))
    sizes = np.diff(bounds)
    gid = np.repeat(np.arange(len(fitted)), sizes)
    normal = np.column_stack((np.cos(theta), np.sin(theta)))
    direction = np.column_stack((-normal[:, 1], normal[:, 0]))
    starts = bounds[:-1]
    stops = bounds[1:] - 1
    if extreme_search:
        t = np.einsum("ij,ij->i", points.xy.take(flat, axis=0), direction.take(gid, axis=0))
        order = np.lexsort((t, gid))  # by group, then along the line
        lo, hi = flat.take(order.take(starts)), flat.take(order.take(stops))
    else:
        lo, hi = flat.take(starts), flat.take(stops)
    # Start = the end whose member comes first in beam order.
    swap = points.indices.take(lo) > points.indices.take(hi)
    first = np.where(swap, hi, lo)
    last = np.where(swap, lo, hi)

    def foot(p: np.ndarray) -> np.ndarray:
        xy = points.xy.take(p, axis=0)
        d = np.einsum("ij,ij->i", xy, normal) - rho
        return xy - d[:, None] * normal

    a, b = foot(first), foot(last)
    return tuple(Segment(g.line, a[k], b[k], np.asarray(g.indices)) for k, g in enumerate(fitted))


#: Two lines that cross at less than this make no corner: their intersection
#: runs far along them with the noise.
_MIN_CORNER_DEG = 10.0
_MIN_CORNER_SIN = math.sin(math.radians(_MIN_CORNER_DEG))


def close_corners(points: ScanPoints, segments: Sequence[Segment], corners: np.ndarray,
                  criteria: SegmentCriteria = SegmentCriteria()) -> StageResult:
    """End two neighbouring segments that shared a corner beam at their lines' intersection.

    After :func:`assign_corners` a corner beam belongs to one side only, so
    the other side's endpoint is the projection of its own last member, a
    beam short of the corner. For each corner of ``corners`` whose two
    segments follow each other in beam order (one holds the corner beam, the
    other ends at most ``max_invalid + 1`` beams from it), both facing
    endpoints move to the intersection of the two lines, when the lines
    cross at 10° or more and the intersection lies no farther from the
    corner point than its nearest neighbour in the two segments, plus three
    standard deviations of its position. Otherwise the endpoints stay.

    Returns
    -------
    StageResult
        ``items``: the segments, in input order. ``diagnostics``: ``n_closed``.
    """
    out = list(segments)
    if not out or corners.size == 0:
        return StageResult(tuple(out), {"n_closed": 0})
    order = sorted(range(len(out)), key=lambda k: (int(out[k].indices[0]), int(out[k].indices[-1])))
    closed = 0
    wanted = set(corners.tolist())
    for i, j in zip(order[:-1], order[1:]):
        A, B = out[i], out[j]
        a_last, b_first = int(A.indices[-1]), int(B.indices[0])
        v = a_last if a_last in wanted else b_first if b_first in wanted else None
        if v is None or not (0 <= b_first - a_last <= criteria.max_invalid + 1):
            continue
        ca, sa = math.cos(A.line.theta), math.sin(A.line.theta)
        cb, sb = math.cos(B.line.theta), math.sin(B.line.theta)
        det = ca * sb - sa * cb  # sine of the angle between the lines
        if abs(det) < _MIN_CORNER_SIN:
            continue
        ra, rb = A.line.rho, B.line.rho
        x = np.array([(ra * sb - rb * sa) / det, (rb * ca - ra * cb) / det])  # Cramer's rule
        near = [k for k in (a_last, b_first) if k != v]
        near += [int(A.indices[-2])] if a_last == v and A.indices.size > 1 else []
        near += [int(B.indices[1])] if b_first == v and B.indices.size > 1 else []
        pos = points.positions_of(np.array([v, *near]))
        xy = points.xy.take(pos, axis=0)
        spacing = float(np.min(np.hypot(*(xy[1:] - xy[0]).T))) if len(near) else 0.0
        (s00, s01), (_, s11) = points.cov[pos[0]].tolist()
        sd = math.sqrt(0.5 * (s00 + s11) + math.hypot(0.5 * (s00 - s11), s01))  # largest eigenvalue
        if math.hypot(x[0] - xy[0, 0], x[1] - xy[0, 1]) <= spacing + 3.0 * sd:
            out[i] = Segment(A.line, A.start, x.copy(), A.indices)
            out[j] = Segment(B.line, x.copy(), B.end, B.indices)
            closed += 1
    return StageResult(tuple(out), {"n_closed": closed})


# -- stage 6: length and density ---------------------------------------------------------

def check_length(segments: Sequence[Segment], criteria: SegmentCriteria = SegmentCriteria()) -> StageResult:
    """Drop segments shorter than ``min_length`` or sparser than ``min_density`` (thesis §6.5).

    Returns
    -------
    StageResult
        ``items``: the kept segments. ``diagnostics``: ``n_too_short``,
        ``n_too_sparse`` and the beam indices of their members,
        ``too_short_indices``, ``too_sparse_indices``.
    """
    if not segments:
        empty = np.empty(0, np.intp)
        return StageResult((), {"n_too_short": 0, "n_too_sparse": 0,
                                "too_short_indices": empty, "too_sparse_indices": empty})
    ends = np.array([np.concatenate((seg.start, seg.end)) for seg in segments])
    length = np.hypot(ends[:, 2] - ends[:, 0], ends[:, 3] - ends[:, 1])
    n = np.fromiter((seg.n_points for seg in segments), dtype=np.float64, count=len(segments))
    short = length < criteria.min_length
    sparse = np.zeros(len(segments), dtype=bool)
    if criteria.min_density is not None:
        # The mean member spacing, m (Segment.spacing), against 1 / min_density (§3.4).
        sparse = ~short & (length / np.maximum(n - 1.0, 1.0) > 1.0 / criteria.min_density)
    kept = tuple(seg for seg, drop in zip(segments, short | sparse) if not drop)

    def members(mask: np.ndarray) -> np.ndarray:
        if not mask.any():
            return np.empty(0, np.intp)
        return np.unique(np.concatenate([seg.indices for seg, m in zip(segments, mask) if m]))

    return StageResult(kept, {"n_too_short": int(short.sum()), "n_too_sparse": int(sparse.sum()),
                              "too_short_indices": members(short), "too_sparse_indices": members(sparse)})


# -- the chain ------------------------------------------------------------------------------

def postprocess(
    points: ScanPoints,
    groups: Sequence[PointGroup],
    criteria: SegmentCriteria = SegmentCriteria(),
    gate: Gate | None = None,
    fit: str = "tls",
) -> PostprocessResult:
    """Turn a segmenter's point groups into checked segments (thesis §6).

    Runs :func:`split_gaps`, :func:`assign_corners`, :func:`trim_ends`,
    :func:`drop_small`, :func:`split_inconsistent`, :func:`merge_consistent`,
    :func:`fit_groups`, :func:`resolve_overlaps`, :func:`refine_ends` (with
    the fits of the groups it changed), :func:`acquire_endpoints`,
    :func:`close_corners` and :func:`check_length` in that order.

    Parameters
    ----------
    points : ScanPoints
        The preprocessed points of the scan.
    groups : sequence of PointGroup
        The segmenter's groups (beam indices into the scan).
    criteria : SegmentCriteria
        §3.4 parameters, §8.1 defaults.
    gate : Gate, optional
        Replaces both the gap gate and the merge gate of ``criteria``, so a
        single MahalanobisGate turns every test into a chi-square test.
    fit : {"tls", "eif"}
        The line fit of §6.2.

    Returns
    -------
    PostprocessResult
        Segments sorted by first beam index; diagnostics per stage, and
        ``removed_points``: for each stage, the beam indices it took out of
        every group (``trim_ends``, ``drop_small``, ``split_inconsistent``,
        ``resolve_overlaps``, ``check_length``).
    """
    _check_fit(fit)
    # split_gaps and drop_small on the pieces' index arrays: the same pieces
    # and diagnostics, without a PointGroup per piece.
    split = _split_gaps(points, groups, criteria, gate, as_arrays=True)
    unique, n_duplicates = _drop_duplicates(split.items) if criteria.drop_duplicates else (list(split.items), 0)
    corners = assign_corners(points, unique, criteria)
    ends = _trim_lines(points, corners.items, criteria)
    small = drop_small(ends.items, criteria)
    consistent, sums = _split_inconsistent(points, [_indices_of(g) for g in small.items], criteria)
    if consistent.diagnostics["n_splits"]:
        # A cut between a door leaf and the wall beyond can leave the jamb's
        # points at the leaf's new end: the end test again, on the pieces.
        ends, consistent, trimmed = _trim_made(points, consistent, consistent.diagnostics["piece_ranges"],
                                               ends, criteria)
        if trimmed:  # their statistics changed, and a trimmed start can move a piece in beam order
            sums = None
            consistent = StageResult(tuple(sorted(consistent.items, key=lambda a: (int(a[0]), int(a[-1])))),
                                     consistent.diagnostics)
    joined = _merge_consistent(points, list(consistent.items), criteria, gate, sums)
    if joined.diagnostics["n_merged"]:
        # A union can end in the few points of a door jamb that its smaller
        # side carried in: the end test again, on the unions only.
        ends, joined, _ = _trim_made(points, joined, joined.diagnostics["merged_ranges"], ends, criteria)
    # Locate the members once for the fits and, when the overlap stage changed
    # nothing, for the endpoints too.
    flat, bounds = _flatten(points, joined.items)
    fitted = _fit_located(points, flat, bounds, fit)
    overlaps = resolve_overlaps(points, fitted, criteria, gate, fit)
    # The end refinement after the overlaps: on groups that overlap (Hough by
    # neighbourship's copies of one wall) the points beyond an end are often
    # the same wall's, held by a copy, and a trim there left short pieces
    # between the copies (corridor FP 0.000 -> 0.038 when it ran before).
    refined = _refine_ends(points, [g.indices for g in overlaps.items], criteria, gate)
    if refined.diagnostics["n_refined"]:
        overlaps = StageResult(_refit_changed(points, overlaps.items, refined.items, fit), overlaps.diagnostics)
    if len(overlaps.items) == len(fitted) and all(a is b for a, b in zip(overlaps.items, fitted)):
        segments = _endpoints(points, overlaps.items, flat, bounds, criteria.extreme_search) if fitted else ()
    else:
        segments = acquire_endpoints(points, overlaps.items, criteria.extreme_search)
    closing = close_corners(points, segments, corners.diagnostics["corners"], criteria)
    length = check_length(closing.items, criteria)
    kept = sorted(length.items, key=lambda s: (int(s.indices[0]), int(s.indices[-1])))
    used = np.zeros(int(points.indices[-1]) + 1 if len(points) else 0, dtype=bool)
    for seg in kept:
        used[seg.indices] = True

    def gone(idx: np.ndarray) -> np.ndarray:
        # A corner point dropped with one segment is still used by its neighbour.
        return idx[~used[idx]] if idx.size else idx

    diagnostics = {
        "n_groups_in": len(groups),
        "n_segments": len(kept),
        "split_gaps": {**split.diagnostics, "n_duplicates": n_duplicates},
        "assign_corners": corners.diagnostics,
        "trim_ends": ends.diagnostics,
        "drop_small": small.diagnostics,
        "split_inconsistent": consistent.diagnostics,
        "resolve_overlaps": overlaps.diagnostics,
        "merge_consistent": joined.diagnostics,
        "refine_ends": refined.diagnostics,
        "close_corners": closing.diagnostics,
        "check_length": length.diagnostics,
        "removed_points": {
            "trim_ends": gone(ends.diagnostics["trimmed_indices"]),
            "drop_small": gone(small.diagnostics["dropped_indices"]),
            "split_inconsistent": gone(consistent.diagnostics["dropped_indices"]),
            "refine_ends": gone(refined.diagnostics["refined_indices"]),
            "resolve_overlaps": gone(overlaps.diagnostics["removed_indices"]),
            "check_length": gone(np.concatenate([length.diagnostics["too_short_indices"],
                                                 length.diagnostics["too_sparse_indices"]])),
        },
    }
    return PostprocessResult(tuple(kept), diagnostics)
