"""Split & Merge (thesis §5.2, §7.2).

The polyline of the ordered scan points is split top-down at the point
farthest from each chord (recursive subdivision, §5.2 "Polyline Splitting"),
then adjacent segments are merged bottom-up where that lowers the maximum
normalised error (eq. 47, §5.2 "Merging"), and the two steps alternate until
the polyline stops changing (§5.2 "Split & Merge"). Adjacent groups share
their vertex, so closed corners come out as in the thesis (§8.2).

Every split decision goes through a :class:`~probseg.gating.Gate`. The default
is ``EuclideanGate(split_threshold)``, the thesis's ``DIST_THRESHOLD``; a
:class:`~probseg.gating.MahalanobisGate` turns the decision into the
chi-square test of §3.3.5 with the chord's covariance from the two-point EIF,
and (``SplitMerge.two_line_test``, not in the thesis) adds a likelihood-ratio
test of one line against two lines meeting at the farthest point, for the
shallow corners that no single point's residual reveals.

The split uses an explicit stack instead of the thesis's recursion, so no
scan can reach Python's recursion limit; its vertices are those of the
recursive version, since each interval's split depends only on that
interval. Work is vectorised over the points of an interval and over the
segments of a polyline, never looped per point. With the two built-in gates
the split and the MNE merge run as compiled loops
(:mod:`probseg.segmenters._split_merge_compiled`) that find the same vertices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..errors import ConfigError, InvalidInputError, ShapeError
from ..gating import (EuclideanGate, Gate, MahalanobisGate, _family_threshold, accept_jointly, chi2_threshold,
                      sidak_alpha)
from ..gaussian import ScanPoints
from ..geometry import angle_difference
from .. import _compiled
from .base import Grouping, PointGroup

__all__ = ["SplitMerge", "split_polyline", "split_intervals", "merge_mne", "merge_angle", "maximum_normalized_error"]

_MERGES = ("mne", "angle", "none")

#: Chord endpoints closer than this times their coordinates' magnitude count
#: as coincident (the tolerance of :func:`probseg.fitting.two_point_lines`).
_COINCIDENT = 64.0 * np.finfo(float).eps
#: A residual this small counts as zero for a point without variance along
#: the normal: the tolerance of the postprocessing's consistency statistic
#: (``probseg.postprocess._ZERO_RESIDUAL``), whose statistic the two-line test uses.
_ZERO_RESIDUAL = 1e-12


def _position_changes(xy: np.ndarray) -> np.ndarray:
    """``c[i]``: how many times the point changes between positions 0 and ``i``.

    ``c[b] - c[a]`` is 0 exactly when the points ``a .. b`` all lie at one
    spot, which defines no line.
    """
    moved = np.zeros(xy.shape[0], dtype=np.intp)
    np.cumsum((xy[1:, 0] != xy[:-1, 0]) | (xy[1:, 1] != xy[:-1, 1]), out=moved[1:])
    return moved


def _two_point_line(
    xa: float, ya: float, xb: float, yb: float, Sa: np.ndarray, Sb: np.ndarray
) -> tuple[float, float, tuple[float, float, float, float]]:
    """The chord line through two distinct points with its two-point EIF covariance (§3.3.5).

    :func:`probseg.fitting.two_point_lines` for one pair, in Python floats
    because the split calls it once per interval (a test checks that the
    two agree). The line passes through both points, so the EIF leaves it
    unchanged (``M = 0``, eqs. 36-38) and ``P = (F_a + F_b)^-1`` is, with
    ``R_k = G S_k G^T`` and the along-line coordinates ``u_k``,
    ``[[R_b u_a^2 + R_a u_b^2, R_b u_a + R_a u_b], [., R_a + R_b]] / (u_b - u_a)^2``.

    Returns
    -------
    rho, theta : float
        Normalised: ``rho >= 0``, ``theta`` in (-pi, pi].
    cov : tuple of 4 floats
        The (rho, theta) covariance, row-major.
    """
    theta = math.atan2(xb - xa, ya - yb)  # a normal of the direction
    c, s = math.cos(theta), math.sin(theta)
    rho = xa * c + ya * s
    if rho < 0.0:
        rho, theta, c, s = -rho, theta + math.pi, -c, -s
        if theta > math.pi:
            theta -= 2.0 * math.pi
    if theta <= -math.pi:  # atan2(-0.0, y < 0) is -pi; the same normal is +pi
        theta = math.pi
    Ra = float(Sa[0, 0]) * c * c + 2.0 * float(Sa[0, 1]) * c * s + float(Sa[1, 1]) * s * s
    Rb = float(Sb[0, 0]) * c * c + 2.0 * float(Sb[0, 1]) * c * s + float(Sb[1, 1]) * s * s
    ua, ub = ya * c - xa * s, yb * c - xb * s
    L2 = (ub - ua) ** 2
    p01 = (Rb * ua + Ra * ub) / L2
    return rho, theta, ((Rb * ua * ua + Ra * ub * ub) / L2, p01, p01, (Ra + Rb) / L2)


class _Cache:
    """Per-call 1-D copies of the point arrays: 1-D fancy indexing is several
    times faster than indexing (N, 2) arrays, and a split makes a few dozen."""

    __slots__ = ("x", "y", "ranges", "cov", "cxx", "cxy", "cyy", "mne", "gains")

    def __init__(self, points: ScanPoints, need_cov: bool) -> None:
        self.x = np.ascontiguousarray(points.xy[:, 0])
        self.y = np.ascontiguousarray(points.xy[:, 1])
        self.ranges = np.ascontiguousarray(points.polar[:, 0])
        self.cov = points.cov
        self.mne: dict[tuple[int, int], float] = {}  # MNE per segment, reused across iterations
        # Two-line gains per (model_sigma^2, a, v, b): the merge loop splits the same intervals again.
        self.gains: dict[tuple[float, int, int, int], float] = {}
        if need_cov:
            self.cxx = np.ascontiguousarray(points.cov[:, 0, 0])
            self.cxy = np.ascontiguousarray(points.cov[:, 0, 1])
            self.cyy = np.ascontiguousarray(points.cov[:, 1, 1])


def _interior(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Positions of the interior points of intervals ``[a, b]`` (``b - a >= 2``).

    Returns ``pos``, the interval ``seg`` of each entry, each interval's
    block start ``offsets`` in ``pos``, and the total count.
    """
    L = b - a - 1
    ends = L.cumsum()
    offsets = ends - L
    total = int(ends[-1])
    seg = np.repeat(np.arange(a.size), L)
    pos = np.arange(total) + (a + 1 - offsets)[seg]
    return pos, seg, offsets, total


def _run_residual_sum(P: _Cache, m2: float, lo: int, hi: int) -> float:
    """``T = sum_i d_i^2 / (n^T S_i n + m2)`` of points ``lo .. hi`` about their own TLS line.

    The statistic of :func:`probseg.postprocess.split_inconsistent` (the
    total-least-squares line of eq. 76, each residual over its variance along
    the normal, ``model_sigma**2`` added) for one run of the polyline: chi-square
    with ``n - 2`` degrees of freedom when the points lie on one line. 0 for
    two points or fewer (a line through them is exact). The sums are
    running sums (``cumsum``), in the order of the compiled kernel's loop, so
    that both paths give the same value to the last bit.
    """
    n = hi - lo + 1
    if n <= 2:
        return 0.0
    x, y = P.x[lo: hi + 1], P.y[lo: hi + 1]
    mx, my = float(np.cumsum(x)[-1]) / n, float(np.cumsum(y)[-1]) / n
    qx, qy = x - mx, y - my
    # One sequential accumulate per row, as cumsum would do each: the kernel's loop order, in one call.
    sxx, sxy, syy = np.add.accumulate(np.stack((qx * qx, qx * qy, qy * qy)), axis=1)[:, -1].tolist()
    theta = 0.5 * math.atan2(-2.0 * sxy, -(sxx - syy))
    c, s = math.cos(theta), math.sin(theta)
    d = qx * c + qy * s
    var = P.cxx[lo: hi + 1] * (c * c) + P.cxy[lo: hi + 1] * (2.0 * c * s) + P.cyy[lo: hi + 1] * (s * s) + m2
    with np.errstate(divide="ignore", invalid="ignore"):
        # A point without variance along the normal counts as on the line only when it is (to round-off).
        terms = np.where(var > 0.0, d * d / var, np.where(np.abs(d) <= _ZERO_RESIDUAL, 0.0, np.inf))
    return float(np.cumsum(terms)[-1])


def _two_line_gain(P: _Cache, m2: float, a: int, v: int, b: int) -> float:
    """How much better two lines meeting at point ``v`` fit ``a .. b`` than one line.

    ``T(a..b) - T(a..v) - T(v..b)`` with ``T`` of :func:`_run_residual_sum`:
    the likelihood-ratio statistic (``-2 log`` of the Gaussian likelihood
    ratio, the variances held fixed) of one line against two lines that share
    the vertex ``v``, the polyline model of the split (§5.2).
    """
    key = (m2, a, v, b)
    gain = P.gains.get(key)
    if gain is None:
        gain = P.gains[key] = (_run_residual_sum(P, m2, a, b) - _run_residual_sum(P, m2, a, v)
                               - _run_residual_sum(P, m2, v, b))
    return gain


def _two_line_limit(gate: MahalanobisGate) -> float:
    """The χ² limit of the two-line test: 2 degrees of freedom at the gate's level α."""
    return chi2_threshold(float(gate.alpha), 2)


def _split_each(P: _Cache, gate: Gate, first: np.ndarray, last: np.ndarray,
                two_line: bool = False) -> np.ndarray:
    """Split intervals ``[first[i], last[i]]`` with an explicit stack (§5.2).

    Per interval this is the thesis's ``findMaximum`` plus the gate: a few
    array operations on slices, with the chord in Python floats. (A
    breadth-first version that handles all intervals of a recursion level in
    one array pass measured 2-3 times slower on 361-beam scans: a scan has
    only tens of intervals, so per-call overhead dominates.)

    ``two_line`` (a :class:`~probseg.gating.MahalanobisGate` only) adds the
    two-line test of :func:`split_intervals` where the chord test accepts.
    """
    x, y, ranges = P.x, P.y, P.ranges
    found: list[int] = []
    stack = list(zip(first.tolist(), last.tolist()))
    needs_variance = gate.needs_variance
    two_line = bool(two_line) and needs_variance and isinstance(gate, MahalanobisGate)
    if two_line:
        m2, lr_limit = float(gate.model_sigma) ** 2, _two_line_limit(gate)
    # A plain absolute threshold needs no acceptance array: the farthest
    # point is rejected exactly when any point is (the thesis's findMaximum).
    absolute = gate.threshold if isinstance(gate, EuclideanGate) and gate.per_metre == 0.0 else None
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        xa, ya, xb, yb = float(x[a]), float(y[a]), float(x[b]), float(y[b])
        xs, ys = x[a + 1: b], y[a + 1: b]
        length = math.hypot(xb - xa, yb - ya)
        if length <= _COINCIDENT * max(abs(xa), abs(ya), abs(xb), abs(yb)):
            # A zero-length chord defines no line: reject every point off its endpoint.
            dist = np.hypot(xs - xa, ys - ya)
            accepted = dist == 0.0
        elif needs_variance:
            rho, theta, C = _two_point_line(xa, ya, xb, yb, P.cov[a], P.cov[b])
            c, s = math.cos(theta), math.sin(theta)
            d = xs * c + ys * s - rho
            h1 = ys * c - xs * s  # H = (-1, h1), eq. 43
            # eq. 46: H^T Cov_L H + G^T Cov_P G with G = (cos, sin)
            var = (P.cxx[a + 1: b] * (c * c) + P.cxy[a + 1: b] * (2.0 * c * s) + P.cyy[a + 1: b] * (s * s)
                   + (C[0] - 2.0 * C[1] * h1 + C[3] * h1 * h1))
            dist = np.abs(d)
            accepted = np.asarray(accept_jointly(gate, d, var, ranges=ranges[a + 1: b]), dtype=bool)
        else:
            nx, ny = (ya - yb) / length, (xb - xa) / length
            dist = np.abs(xs * nx + ys * ny - (xa * nx + ya * ny))
            if absolute is not None:
                k = int(dist.argmax())
                if not dist[k] <= absolute:  # also catches a NaN distance
                    v = a + 1 + k
                    found.append(v)
                    stack.append((v, b))
                    stack.append((a, v))
                continue
            accepted = np.asarray(accept_jointly(gate, dist, ranges=ranges[a + 1: b]), dtype=bool)
        if accepted.all():
            if not (two_line and length > _COINCIDENT * max(abs(xa), abs(ya), abs(xb), abs(yb))):
                continue
            # The two-line test at the farthest point (first maximum, as below).
            v = a + 1 + int(dist.argmax())
            if not _two_line_gain(P, m2, a, v, b) > lr_limit:
                continue
        else:
            # The farthest rejected point; argmax keeps the first maximum, as
            # findMaximum's strict '>' does.
            v = a + 1 + int(np.where(accepted, -1.0, dist).argmax())
        found.append(v)
        stack.append((v, b))
        stack.append((a, v))
    found.sort()
    return np.asarray(found, dtype=np.intp)


def _split(P: _Cache, gate: Gate, first: np.ndarray, last: np.ndarray, two_line: bool = False) -> np.ndarray:
    """Split intervals: compiled for the built-in gates, else level by level or one by one.

    ``two_line`` adds the two-line test of :func:`split_intervals` (for a
    :class:`~probseg.gating.MahalanobisGate`; ignored for any other gate).

    The compiled kernels (:mod:`probseg.segmenters._split_merge_compiled`) find the same
    vertices as the numpy paths below. Of those, measured on 40 csail scans:
    level by level cuts a Mahalanobis Split & Merge from 3.9 to 3.0 ms per
    scan (its many variance computations batch well), but slows a Euclidean
    one from 1.4 to 2.1 ms (the merge loop re-splits a few intervals at a
    time, where per-level overhead dominates).
    """
    two_line = bool(two_line) and isinstance(gate, MahalanobisGate)
    fast = _split_compiled(P, gate, first, last, two_line)
    if fast is not None:
        return fast
    if isinstance(gate, MahalanobisGate):
        return _split_levels(P, gate, first, last, two_line)
    return _split_each(P, gate, first, last, two_line)


def _split_compiled(P: _Cache, gate: Gate, first: np.ndarray, last: np.ndarray,
                    two_line: bool = False) -> np.ndarray | None:
    """The compiled split for exactly the built-in gates; None to take a numpy path.

    None also when the kernel met a value it cannot judge (a NaN residual, a
    non-positive variance): the numpy path then raises the error that names it.
    """
    k = _compiled.kernels("split_merge")
    if k is None or not first.size:
        return None
    a = np.ascontiguousarray(first, dtype=np.intp)
    b = np.ascontiguousarray(last, dtype=np.intp)
    kernel_gate = _compiled.gate_parameters(gate)
    if kernel_gate is None:
        return None
    kind, threshold, per_metre, m2, _ = kernel_gate
    none = np.empty(0)
    if kind == _compiled.EUCLIDEAN:
        found, status = k["split_intervals"](P.x, P.y, none, none, none, P.ranges, a, b, kind, threshold,
                                             per_metre, 0.0, none, _COINCIDENT, False, 0.0)
    else:
        limits = _joint_limits(float(gate.alpha), bool(gate.familywise), int(P.x.size))
        two = bool(two_line) and isinstance(gate, MahalanobisGate)
        found, status = k["split_intervals"](P.x, P.y, P.cxx, P.cxy, P.cyy, P.ranges, a, b, kind, 0.0, 0.0, m2,
                                             limits, _COINCIDENT, two, _two_line_limit(gate) if two else 0.0)
    return found if status == _compiled.OK else None


_LIMIT_TABLES: dict[tuple[float, bool], np.ndarray] = {}


def _joint_limits(alpha: float, familywise: bool, n: int) -> np.ndarray:
    """``_joint_threshold`` for every interval of ``L = 1 .. >= n`` interior points (entry ``L``).

    Kept per gate level and grown by doubling, like
    :func:`probseg.gating.chi2_thresholds`; entry 0 is unused.
    """
    table = _LIMIT_TABLES.get((alpha, familywise))
    if table is None or table.size <= n:
        from scipy.stats import chi2

        size = max(64, 1 << int(n).bit_length())
        # The per-test levels one by one, as _family_threshold computes them,
        # so that the table holds exactly the limits the numpy path applies.
        levels = np.array([sidak_alpha(alpha, L) if familywise else alpha for L in range(1, size + 1)])
        table = np.concatenate(([np.nan], chi2.ppf(1.0 - levels, 1)))
        table.flags.writeable = False
        _LIMIT_TABLES[(alpha, familywise)] = table
    return table


def _two_point_lines(xa: np.ndarray, ya: np.ndarray, xb: np.ndarray, yb: np.ndarray,
                     Sa: np.ndarray, Sb: np.ndarray) -> tuple[np.ndarray, ...]:
    """:func:`_two_point_line` for many chords at once (same formulas, arrays)."""
    theta = np.arctan2(xb - xa, ya - yb)
    c, s = np.cos(theta), np.sin(theta)
    rho = xa * c + ya * s
    flip = rho < 0.0
    rho = np.where(flip, -rho, rho)
    theta = np.where(flip, theta + np.pi, theta)
    theta = np.where(theta > np.pi, theta - 2.0 * np.pi, theta)
    theta = np.where(theta <= -np.pi, np.pi, theta)
    c, s = np.where(flip, -c, c), np.where(flip, -s, s)
    Ra = Sa[:, 0, 0] * c * c + 2.0 * Sa[:, 0, 1] * c * s + Sa[:, 1, 1] * s * s
    Rb = Sb[:, 0, 0] * c * c + 2.0 * Sb[:, 0, 1] * c * s + Sb[:, 1, 1] * s * s
    ua, ub = ya * c - xa * s, yb * c - xb * s
    L2 = (ub - ua) ** 2
    p01 = (Rb * ua + Ra * ub) / L2
    return rho, c, s, (Rb * ua * ua + Ra * ub * ub) / L2, p01, (Ra + Rb) / L2


def _split_levels(P: _Cache, gate: EuclideanGate | MahalanobisGate, first: np.ndarray,
                  last: np.ndarray, two_line: bool = False) -> np.ndarray:
    """:func:`_split_each`, all open intervals of one recursion level in one array pass.

    The intervals are independent, so testing them level by level finds the
    same split points as the stack. A 361-beam scan has about a hundred
    interval tests; batching them replaces a hundred rounds of small numpy
    calls by about ten rounds of larger ones. The two-line test (``two_line``,
    a Mahalanobis gate only) runs interval by interval on those the chord
    test accepts.
    """
    x, y, ranges = P.x, P.y, P.ranges
    needs_variance = gate.needs_variance
    two_line = bool(two_line) and needs_variance and isinstance(gate, MahalanobisGate)
    if two_line:
        m2, lr_limit = float(gate.model_sigma) ** 2, _two_line_limit(gate)
    found: list[np.ndarray] = []
    a, b = np.asarray(first, dtype=np.intp), np.asarray(last, dtype=np.intp)
    while a.size:
        open_ = b - a >= 2
        a, b = a[open_], b[open_]
        if not a.size:
            break
        pos, seg, offsets, _ = _interior(a, b)
        xa, ya, xb, yb = x[a], y[a], x[b], y[b]
        xs, ys = x[pos], y[pos]
        length = np.hypot(xb - xa, yb - ya)
        scale = np.maximum(np.maximum(np.abs(xa), np.abs(ya)), np.maximum(np.abs(xb), np.abs(yb)))
        coincident = length <= _COINCIDENT * scale
        if needs_variance:
            cov = P.cov
            with np.errstate(divide="ignore", invalid="ignore"):  # coincident chords, replaced below
                rho, c, s, c00, c01, c11 = _two_point_lines(xa, ya, xb, yb, cov[a], cov[b])
                cs, ss = c[seg], s[seg]
                d = xs * cs + ys * ss - rho[seg]
                h1 = ys * cs - xs * ss  # H = (-1, h1), eq. 43
                var = (P.cxx[pos] * (cs * cs) + P.cxy[pos] * (2.0 * cs * ss) + P.cyy[pos] * (ss * ss)
                       + (c00[seg] - 2.0 * c01[seg] * h1 + c11[seg] * h1 * h1))
            dist = np.abs(d)
            if coincident.any():
                var = np.where(coincident[seg], 1.0, var)
            d2 = gate.squared_distance(d, var)
            # The family-wise level of accept_jointly, per interval of L interior points.
            L = b - a - 1
            levels = {n: _joint_threshold(gate, int(n)) for n in np.unique(L).tolist()}
            limit = np.array([levels[n] for n in L.tolist()])
            accepted = d2 <= limit[seg]
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                nx, ny = (ya - yb) / length, (xb - xa) / length
            dist = np.abs(xs * nx[seg] + ys * ny[seg] - (xa * nx + ya * ny)[seg])
            accepted = np.asarray(gate.accept(dist, ranges=ranges[pos]), dtype=bool)
        if coincident.any():
            # A zero-length chord defines no line: reject every point off its endpoint.
            on = coincident[seg]
            dist = np.where(on, np.hypot(xs - xa[seg], ys - ya[seg]), dist)
            accepted = np.where(on, dist == 0.0, accepted)
        split = ~np.logical_and.reduceat(accepted, offsets)
        by_lines = np.zeros(a.size, dtype=bool)
        if two_line:
            # Where the chord test accepts: the two-line test at the farthest point (its first maximum).
            far = np.maximum.reduceat(dist, offsets)
            for i in np.flatnonzero(~split & ~coincident).tolist():
                lo = int(offsets[i])
                v_i = int(a[i]) + 1 + int(np.flatnonzero(dist[lo: lo + int(b[i] - a[i]) - 1] == far[i])[0])
                by_lines[i] = _two_line_gain(P, m2, int(a[i]), v_i, int(b[i])) > lr_limit
            split |= by_lines
        if not split.any():
            break
        score = np.where(accepted & ~by_lines[seg], -1.0, dist)
        best = np.maximum.reduceat(score, offsets)
        # The first maximum in each interval, as findMaximum's strict '>' keeps.
        hits = np.flatnonzero((score == best[seg]) & split[seg])
        _, first_hit = np.unique(seg[hits], return_index=True)
        v = pos[hits[first_hit]]
        found.append(v)
        a_s, b_s = a[split], b[split]
        a, b = np.concatenate((a_s, v)), np.concatenate((v, b_s))
    if not found:
        return np.zeros(0, dtype=np.intp)
    return np.sort(np.concatenate(found)).astype(np.intp)


def _joint_threshold(gate: MahalanobisGate, n: int) -> float:
    """The χ² limit that ``gate.accept_jointly`` applies to ``n`` residuals."""
    return _family_threshold(float(gate.alpha), bool(gate.familywise), n, 1)


def split_intervals(points: ScanPoints, gate: Gate, first: Any, last: Any, two_line: bool = False) -> np.ndarray:
    """New vertices from splitting intervals of the polyline (§5.2, Polyline Splitting).

    Each interval ``[first[i], last[i]]`` (positions into ``points``) is split
    at its interior point farthest from the chord through its endpoints when
    the gate rejects an interior point against the chord line, and the two
    halves are split in turn (an explicit stack, so that no scan can reach
    Python's recursion limit).

    With a Euclidean gate this is the thesis's ``split(first, last)``: split
    when the farthest distance exceeds the threshold. With any gate, the
    split point is the farthest of the rejected points (for a Euclidean gate
    that is the farthest point); a Mahalanobis gate may reject a close point
    with a small variance while it accepts a farther, noisier one. The chord
    line's covariance comes from the two-point EIF (§3.3.5), and variances
    are only computed when ``gate.needs_variance``.

    A zero-length chord (coincident endpoints) defines no line: such an
    interval is split at the point farthest from the endpoints unless all of
    its points coincide.

    With ``two_line`` and a :class:`~probseg.gating.MahalanobisGate`, an
    interval whose chord test accepts every point is still split at its
    farthest point ``v`` when two lines meeting there fit significantly better
    than one: ``T(a..b) - T(a..v) - T(v..b) > chi2_{1-alpha, 2}``, with ``T``
    the normalised residual sum about a run's own TLS line (eq. 76; the point
    variances along the normal plus ``model_sigma**2``, as in
    :func:`probseg.postprocess.split_inconsistent`). That is the
    likelihood-ratio test of the polyline model of §5.2 (one line against two
    sharing the vertex), at the gate's level ``alpha``. Not in the thesis.
    The chord test judges one point against a chord through two noisy
    endpoints, so at the Šidák level it needs a deviation of several σ at a
    single point; the two-line test pools the evidence of every point of the
    run, so it finds the shallow corners between runs of ten or more points
    that the chord test passes. A run of one line is cut by it at about the
    nominal rate, whatever its length: it is one test per interval, not one
    per point (simulated straight walls of 8-100 points at α = 0.05: 2-4.5 %,
    tests/test_split_merge.py). The statistic of a fixed vertex would be
    χ² with 1 degree of freedom; the second one pays for the vertex being
    chosen from the data.

    Parameters
    ----------
    points : ScanPoints
        Ordered points.
    gate : Gate
        The split decision; a point the gate accepts does not cause a split.
    first, last : array_like of int
        Interval endpoints, positions into ``points``.
    two_line : bool
        Add the two-line test (a MahalanobisGate only; ignored otherwise).
        :class:`SplitMerge` does by default (``two_line_test``).

    Returns
    -------
    vertices : ndarray of int
        The new split vertices (positions), sorted; the interval endpoints
        are not included.
    """
    a = np.atleast_1d(np.asarray(first, dtype=np.intp))
    b = np.atleast_1d(np.asarray(last, dtype=np.intp))
    if a.shape != b.shape or a.ndim != 1:
        raise ShapeError(f"first and last must be 1-D and of one length, got shapes {a.shape} and {b.shape}")
    bad = np.flatnonzero((a < 0) | (b >= len(points)) | (b < a))
    if bad.size:
        k = int(bad[0])
        raise ShapeError(f"interval {k}: need 0 <= first <= last < {len(points)} (the number of points), "
                         f"got first={int(a[k])}, last={int(b[k])}")
    return _split(_Cache(points, gate.needs_variance), gate, a, b, two_line)


def split_polyline(points: ScanPoints, gate: Gate, two_line: bool = False) -> np.ndarray:
    """Vertices of the split polyline from the first to the last point (§5.2).

    ``two_line``: as in :func:`split_intervals`.

    Returns
    -------
    vertices : ndarray of int
        Sorted positions into ``points``, starting with 0 and ending with
        ``len(points) - 1``; just ``[0]`` for one point, empty for none.
    """
    return _split_polyline(_Cache(points, gate.needs_variance), gate, len(points), two_line)


def _split_polyline(P: _Cache, gate: Gate, n: int, two_line: bool = False) -> np.ndarray:
    if n < 2:
        return np.arange(n, dtype=np.intp)
    inner = _split(P, gate, np.array([0], dtype=np.intp), np.array([n - 1], dtype=np.intp), two_line)
    return np.concatenate(([0], inner, [n - 1])).astype(np.intp)


def _mne(P: _Cache, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    x, y = P.x, P.y
    xa, ya = x[a], y[a]
    dx, dy = x[b] - xa, y[b] - ya
    D = np.hypot(dx, dy)
    e = np.zeros(a.size)
    inner = b - a >= 2
    if inner.any():
        all_inner = bool(inner.all())
        ai, bi = (a, b) if all_inner else (a[inner], b[inner])
        pos, seg, offsets, _ = _interior(ai, bi)
        xa_i, ya_i, dx_i, dy_i, D_i = (
            (xa, ya, dx, dy, D) if all_inner else (xa[inner], ya[inner], dx[inner], dy[inner], D[inner]))
        rx, ry = x[pos] - xa_i[seg], y[pos] - ya_i[seg]
        cross = np.abs(rx * dy_i[seg] - ry * dx_i[seg])
        degenerate = D_i == 0.0
        if degenerate.any():
            dist = np.where(degenerate[seg], np.hypot(rx, ry), cross / np.where(degenerate, 1.0, D_i)[seg])
        else:
            dist = cross / D_i[seg]
        e[inner] = np.maximum.reduceat(dist, offsets)
    positive = D > 0.0
    if positive.all():
        return e / D
    return np.where(positive, e / np.where(positive, D, 1.0), np.where(e > 0, np.inf, 0.0))


def _mne_cached(P: _Cache, first: list[int], last: list[int]) -> list[float]:
    """MNE of many segments, computing only those not in ``P.mne``."""
    keys = list(zip(first, last))
    missing = [k for k in keys if k not in P.mne]
    if missing:
        a = np.array([k[0] for k in missing], dtype=np.intp)
        b = np.array([k[1] for k in missing], dtype=np.intp)
        P.mne.update(zip(missing, _mne(P, a, b).tolist()))
    return [P.mne[k] for k in keys]


def _mne_one(P: _Cache, a: int, b: int) -> float:
    """:func:`_mne` of one segment, with the chord in Python floats."""
    xa, ya = float(P.x[a]), float(P.y[a])
    dx, dy = float(P.x[b]) - xa, float(P.y[b]) - ya
    D = math.hypot(dx, dy)
    if b - a < 2:
        return 0.0
    rx, ry = P.x[a + 1: b] - xa, P.y[a + 1: b] - ya
    if D == 0.0:
        return math.inf if float(np.hypot(rx, ry).max()) > 0.0 else 0.0
    return float(np.abs(rx * dy - ry * dx).max()) / (D * D)


def maximum_normalized_error(points: ScanPoints, first: Any, last: Any) -> np.ndarray:
    """Maximum normalised error ``MNE = e / D`` of segments (eq. 47).

    ``e`` is the largest perpendicular distance of the segment's points to
    the line through its two vertices (the vertices themselves are at 0) and
    ``D`` the distance between the vertices (the segment length), as in the
    thesis's ``getSingleMNE``.

    Parameters
    ----------
    points : ScanPoints
    first, last : array_like of int
        Vertex positions of each segment.

    Returns
    -------
    mne : ndarray
        One per segment. A zero-length segment gets 0 when all its points
        coincide with its vertices and ``inf`` otherwise.
    """
    a = np.atleast_1d(np.asarray(first, dtype=np.intp))
    b = np.atleast_1d(np.asarray(last, dtype=np.intp))
    return _mne(_Cache(points, False), a, b)


def merge_mne(points: ScanPoints, vertices: Any) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Merge adjacent segments by maximum normalised error (§5.2, Merging).

    All adjacent pairs are scored with
    ``diff = max(MNE_left, MNE_right) - MNE_merged`` (eq. 47); the pair with the
    largest positive ``diff`` merges first (its middle vertex is erased), the
    scores that the merge changed are recomputed, and the loop repeats until
    no pair has ``diff > 0`` (the thesis's ``getMaxMNEDiff``). That is: two
    segments merge when at least one of them fits its points worse, relative
    to its length, than the merged segment does.

    Parameters
    ----------
    points : ScanPoints
    vertices : array_like of int
        Sorted vertex positions of the polyline.

    Returns
    -------
    vertices : ndarray of int
        The merged polyline's vertices.
    merged : list of (int, int)
        The vertex positions of each segment that a merge created and that
        still exists, for the next split.
    """
    return _merge_mne(_Cache(points, False), np.asarray(vertices, dtype=np.intp))


def _merge_mne(P: _Cache, vertices: np.ndarray) -> tuple[np.ndarray, list[tuple[int, int]]]:
    if vertices.size < 3:
        return vertices, []
    k = _compiled.kernels("split_merge")
    if k is not None:
        merged = k["merge_mne"](P.x, P.y, np.ascontiguousarray(vertices, dtype=np.intp))
        return _with_merged(vertices, merged.tolist())
    V = vertices.tolist()
    s_mne = _mne_cached(P, V[:-1], V[1:])
    d_mne = _mne_cached(P, V[:-2], V[2:])
    while d_mne:
        s = np.asarray(s_mne)
        with np.errstate(invalid="ignore"):
            diff = np.maximum(s[:-1], s[1:]) - np.asarray(d_mne)
        diff[np.isnan(diff)] = -np.inf  # inf - inf: the merge fixes nothing
        i = int(np.argmax(diff))
        if not diff[i] > 0.0:
            break
        del V[i + 1]
        s_mne[i] = d_mne[i]
        del s_mne[i + 1]
        del d_mne[i]
        # The pairs that contain the new segment i: (i-1, i) and (i, i+1).
        for j in (i - 1, i):
            if 0 <= j < len(d_mne):
                key = (V[j], V[j + 2])
                if key not in P.mne:
                    P.mne[key] = _mne_one(P, *key)
                d_mne[j] = P.mne[key]
    return _with_merged(vertices, V)


def _with_merged(before: np.ndarray, after: list[int]) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """The new vertices and the segments of ``after`` that are not in ``before``."""
    b = before.tolist()
    old = set(zip(b[:-1], b[1:]))
    merged = [(p, q) for p, q in zip(after[:-1], after[1:]) if (p, q) not in old]
    return np.asarray(after, dtype=np.intp), merged


def merge_angle(points: ScanPoints, vertices: Any, threshold: float) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Merge adjacent segments whose chords differ in direction by less than ``threshold`` (§7.2).

    The pair with the smallest wrapped angular deviation merges first; the
    deviations next to it are recomputed and the loop repeats until no pair
    is below ``threshold``. Zero-length chords have no direction and never
    merge by angle.

    Parameters
    ----------
    points : ScanPoints
    vertices : array_like of int
    threshold : float
        Angular deviation, rad.

    Returns
    -------
    vertices, merged
        As :func:`merge_mne`.
    """
    return _merge_angle(_Cache(points, False), np.asarray(vertices, dtype=np.intp), threshold)


def _merge_angle(P: _Cache, vertices: np.ndarray, threshold: float) -> tuple[np.ndarray, list[tuple[int, int]]]:
    if vertices.size < 3:
        return vertices, []
    V = vertices.tolist()

    def directions(a: Any, b: Any) -> np.ndarray:
        dx, dy = P.x[b] - P.x[a], P.y[b] - P.y[a]
        return np.where(np.hypot(dx, dy) > 0, np.arctan2(dy, dx), np.nan)

    phi = directions(vertices[:-1], vertices[1:]).tolist()
    while len(phi) >= 2:
        p = np.asarray(phi)
        dev = np.abs(angle_difference(p[1:], p[:-1]))
        dev[np.isnan(dev)] = np.inf
        i = int(np.argmin(dev))
        if not dev[i] < threshold:
            break
        del V[i + 1]
        del phi[i + 1]
        phi[i] = float(directions(V[i], V[i + 1]))
    return _with_merged(vertices, V)


@dataclass(frozen=True)
class SplitMerge:
    """Split & Merge segmenter (thesis §5.2, §7.2; §8.1 parameters).

    Parameters
    ----------
    split_threshold : float
        Max. point-line distance of the split decision, m (§8.1: 0.08).
        ``groups(gate=None)`` uses ``EuclideanGate(split_threshold)``.
    merge : {"mne", "angle", "none"}
        Merging by maximum normalised error (eq. 47; §8.1 default), by the
        angular deviation of adjacent chords (§7.2, off in the thesis's
        tests), or split only.
    merge_angle_deg : float
        Threshold of the angular merge, degrees (§7.2: about 1°).
    max_iterations : int
        Cap on the split/merge alternations, a guard against cycling; the
        diagnostics say when it was reached.
    min_points : int
        Groups with fewer points are discarded and listed in the
        diagnostics. The default 3 drops only the two-point polyline edges
        that bridge a jump between two objects: any two points fit a line
        exactly, so such an edge carries no segment.
    two_line_test : bool
        With a :class:`~probseg.gating.MahalanobisGate`: also split an
        interval that the chord test accepts when two lines meeting at its
        farthest point fit significantly better than one (the likelihood-ratio
        test of :func:`split_intervals`, at the gate's ``alpha``). Not in the
        thesis; False gives its chord test alone. No effect with other gates.
        On 200 random polygons (3 cm noise, 3-60 vertices) the Mahalanobis
        Split & Merge's TP / FP rates go from 0.900 / 0.120 to 0.937 / 0.094;
        on the SICK worlds and on real logs (aces, csail) its output barely
        changes (used points within 1 point, segments per scan within 6 %).

    Notes
    -----
    The loop is ``split``, then ``merge`` and a split of the merged
    segments, repeated until the polyline after a split equals the one
    before the merge (the thesis's "until no modification of the polyline
    are obtained anymore"). Ending on a split guarantees that every
    returned group passes the gate against its chord. When a merge is undone
    by the next split the polyline is unchanged and the loop ends there; a
    longer cycle ends when a polyline repeats (``stop == "cycle"``).

    The diagnostics hold ``vertices`` (beam indices of the final polyline),
    ``iterations``, ``n_merges``, ``stop`` (``converged``, ``cycle``,
    ``max_iterations``), ``discarded`` (beam-index arrays of the dropped
    groups) and ``discarded_reason`` (``too_few_points`` or
    ``coincident_points`` per dropped group).
    """

    split_threshold: float = 0.08
    merge: str = "mne"
    merge_angle_deg: float = 1.0
    max_iterations: int = 20
    min_points: int = 3
    two_line_test: bool = True

    name: ClassVar[str] = "split_merge"
    filters_outliers: ClassVar[bool] = True
    # Its groups end at split vertices, the points farthest from a chord.
    refines_ends: ClassVar[bool] = False

    def __post_init__(self) -> None:
        if not (np.isfinite(self.split_threshold) and self.split_threshold > 0):
            raise ConfigError(f"SplitMerge.split_threshold must be finite and > 0, got {self.split_threshold!r}")
        if self.merge not in _MERGES:
            raise ConfigError(f"SplitMerge.merge must be one of {_MERGES}, got {self.merge!r}")
        if not (np.isfinite(self.merge_angle_deg) and 0 <= self.merge_angle_deg < 180):
            raise ConfigError(f"SplitMerge.merge_angle_deg must be in [0, 180), got {self.merge_angle_deg!r}")
        if int(self.max_iterations) != self.max_iterations or self.max_iterations < 0:
            raise ConfigError(f"SplitMerge.max_iterations must be an integer >= 0, got {self.max_iterations!r}")
        if int(self.min_points) != self.min_points or self.min_points < 2:
            raise ConfigError(f"SplitMerge.min_points must be an integer >= 2, got {self.min_points!r}")
        if not isinstance(self.two_line_test, (bool, np.bool_)):
            raise ConfigError(f"SplitMerge.two_line_test must be a bool, got {self.two_line_test!r}")

    def default_gate(self) -> Gate:
        """``EuclideanGate(split_threshold)``, used when ``groups`` gets no gate."""
        return EuclideanGate(self.split_threshold)

    def polyline(self, points: ScanPoints, gate: Gate | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Vertices (positions into ``points``) of the final polyline and the loop's diagnostics."""
        if not isinstance(points, ScanPoints):
            raise InvalidInputError(f"SplitMerge needs ScanPoints, got {type(points).__name__}")
        gate = self.default_gate() if gate is None else gate
        P = _Cache(points, gate.needs_variance)
        two_line = bool(self.two_line_test) and isinstance(gate, MahalanobisGate)
        V = _split_polyline(P, gate, len(points), two_line)
        info: dict[str, Any] = {"iterations": 0, "n_merges": 0, "stop": "converged"}
        if self.merge == "none" or V.size < 3:
            return V, info
        seen = {V.tobytes()}
        threshold = np.deg2rad(self.merge_angle_deg)
        for iteration in range(1, self.max_iterations + 1):
            info["iterations"] = iteration
            if self.merge == "mne":
                merged_V, merged = _merge_mne(P, V)
            else:
                merged_V, merged = _merge_angle(P, V, threshold)
            if not merged:
                break
            info["n_merges"] += V.size - merged_V.size
            a = np.array([m[0] for m in merged], dtype=np.intp)
            b = np.array([m[1] for m in merged], dtype=np.intp)
            new_V = np.union1d(merged_V, _split(P, gate, a, b, two_line)).astype(np.intp)
            if np.array_equal(new_V, V):
                break
            key = new_V.tobytes()
            V = new_V
            if key in seen:
                info["stop"] = "cycle"
                break
            seen.add(key)
        else:
            info["stop"] = "max_iterations"
        return V, info

    def groups(self, points: ScanPoints, gate: Gate | None = None,
               rng: np.random.Generator | None = None) -> Grouping:
        """Point groups of the Split & Merge polyline.

        Parameters
        ----------
        points : ScanPoints
            Ordered points, outliers filtered (§4.2).
        gate : Gate, optional
            The split decision; default ``EuclideanGate(split_threshold)``.
        rng : ignored
            Split & Merge is deterministic.

        Returns
        -------
        Grouping
            One group per polyline segment, both vertices included.
        """
        V, info = self.polyline(points, gate)
        info["vertices"] = points.indices[V]
        groups: list[PointGroup] = []
        discarded: list[np.ndarray] = []
        reasons: list[str] = []
        if V.size >= 2:
            a, b = V[:-1], V[1:]
            moved = _position_changes(points.xy)
            spread = (moved[b] - moved[a]).tolist()  # > 0 unless all the segment's points coincide
            count = (b - a + 1).tolist()
            for s, (first, last) in enumerate(zip(a.tolist(), b.tolist())):
                idx = points.indices[first: last + 1].copy()
                if count[s] < self.min_points:
                    discarded.append(idx)
                    reasons.append("too_few_points")
                elif spread[s] == 0:
                    discarded.append(idx)
                    reasons.append("coincident_points")
                else:
                    groups.append(PointGroup(indices=idx))
        elif V.size == 1:
            discarded.append(points.indices.copy())
            reasons.append("too_few_points")
        info["discarded"] = tuple(discarded)
        info["discarded_reason"] = tuple(reasons)
        return Grouping(groups=tuple(groups), diagnostics=info)
