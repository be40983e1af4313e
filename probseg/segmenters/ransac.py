"""RANSAC and RANSAC with a coarse split (thesis §5.3, §7.3, §7.3.1).

RANSAC (after Fischler & Bolles) draws two of the remaining points at random,
takes the points that the gate accepts against the line through them, and
extracts them as a group when there are more than ``min_points`` of them
(the thesis's ``getNum(P_c) > MIN_NUM_POINTS``); a success resets the
counter of consecutive failures. It stops when too few points remain or
after ``k`` consecutive failures, with ``k`` from eq. 48.

``Ransac(connected=True)``, the default, goes beyond the thesis: a trial's
consensus set is the longest run of inliers that follow one another among
the remaining points in beam order, and the inliers elsewhere stay for later
lines. The thesis takes every inlier, wherever the band crosses the scan.

Trials run in batches: a batch of candidate lines is scored against all
remaining points in one array operation, and the first successful trial of
the batch is taken. The random numbers are one stream of uniform pairs, one
pair per trial, consumed in trial order; draws that a batch did not use
stay in the stream for the next trial. So the result equals the sequential
algorithm that draws ``rng.random(2)`` per trial, whatever the batch size
(a test checks this against a plain loop). With the two built-in gates (and
``refit=False``) the loop runs compiled
(:mod:`probseg.segmenters._ransac_compiled`): the same trials, the same draws
from the generator, the same groups.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..errors import ConfigError, InvalidInputError
from ..fitting import _trusted_points, _two_point_lines, fit_line_tls, two_point_lines
from ..gating import EuclideanGate, Gate, MahalanobisGate
from ..gaussian import ScanPoints
from ..geometry import Line
from .. import _compiled
from .base import Grouping, PointGroup, as_generator, run_step
from .split_merge import split_polyline

__all__ = ["Ransac", "SplitRansac", "ransac_trials", "ransac_max_failures"]

#: Pair points closer than this times their coordinates' magnitude coincide:
#: twice the tolerance of :func:`probseg.fitting.two_point_lines`, so that it
#: never sees a pair it would refuse.
_COINCIDENT = 128.0 * np.finfo(float).eps


def ransac_trials(z: float, omega: float) -> float:
    """Number of tries ``k = log(1 - z) / log(1 - omega^2)`` (eq. 48).

    Parameters
    ----------
    z : float
        Wanted probability that at least one drawn pair lies on a real line.
    omega : float
        Probability that a drawn point belongs to a real line; a pair does
        with ``omega^2``.

    Returns
    -------
    k : float
        Not rounded: ``ransac_trials(0.95, 0.5)`` is 10.41 (thesis Table 1).

    Raises
    ------
    ConfigError
        When ``z`` or ``omega`` is not in (0, 1).
    """
    for name, value in (("z", z), ("omega", omega)):
        if not (isinstance(value, (int, float, np.floating)) and 0.0 < float(value) < 1.0):
            raise ConfigError(f"RANSAC {name} must be a probability in (0, 1), got {value!r}")
    return math.log(1.0 - float(z)) / math.log(1.0 - float(omega) ** 2)


def ransac_max_failures(z: float, omega: float) -> int:
    """Consecutive failures before RANSAC stops: ``ceil(k)`` of eq. 48.

    ``ceil`` because k tries are needed for the probability z ("at least 11
    attempts" for k = 10.4, §5.3); §8.1 lists k = 3 for z = 0.9, omega = 0.8
    (k = 2.25) and §7.3.1 k = 40 for z = 0.8, omega = 0.2 (k = 39.4). A
    relative tolerance of 1e-9 keeps round-off from adding a try when k is
    an integer.
    """
    k = ransac_trials(z, omega)
    return max(1, math.ceil(k * (1.0 - 1e-9)))


class _UniformStream:
    """Uniform pairs from ``rng``, consumed one pair per trial, in order.

    A batch peeks at the next B pairs and consumes only those its trials
    used, so batching never changes which numbers a trial sees.
    """

    __slots__ = ("rng", "buf", "pos")

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.buf = np.empty((0, 2))
        self.pos = 0

    def peek(self, count: int) -> np.ndarray:
        have = self.buf.shape[0] - self.pos
        if have == 0:
            self.buf = self.rng.random((count, 2))
            self.pos = 0
        elif have < count:
            self.buf = np.concatenate((self.buf[self.pos:], self.rng.random((count - have, 2))))
            self.pos = 0
        return self.buf[self.pos: self.pos + count]

    def consume(self, count: int) -> None:
        self.pos += count


def _pairs(u: np.ndarray, m: int, window: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Positions ``i != j`` in ``range(m)`` from uniform pairs ``u`` (B, 2).

    ``i`` is uniform over the remaining points. ``j`` is uniform over the
    other remaining points, or, with a ``window``, over those at most
    ``window`` places from ``i`` in the remaining points' beam order.
    """
    i = np.minimum((u[:, 0] * m).astype(np.intp), m - 1)
    if window is None:
        lo = np.zeros_like(i)
        count = np.full_like(i, m - 1)
    else:
        lo = np.maximum(i - window, 0)
        count = np.minimum(i + window, m - 1) - lo
    j = lo + np.minimum((u[:, 1] * count).astype(np.intp), count - 1)
    j += j >= i
    return i, j


def _longest_inlier_runs(accept: np.ndarray, idx: np.ndarray, step: int) -> np.ndarray:
    """Each row's longest run of inliers (the first of equally long ones).

    Parameters
    ----------
    accept : ndarray of bool, shape (B, m)
        Inlier verdicts of B trial lines for the m remaining points.
    idx : ndarray of int, shape (m,)
        The remaining points' positions in the subset, increasing (beam order).
    step : int
        :func:`run_step`: two inliers that follow one another continue a run
        when their positions differ by at most ``step``.

    Returns
    -------
    ndarray of bool, shape (B, m)
        ``accept`` restricted to each row's longest run.
    """
    B, m = accept.shape
    if m == 0:
        return accept
    # The position of the previous inlier of each row (far below 0 before the first).
    last = np.maximum.accumulate(np.where(accept, idx[None, :], -(step + 1)), axis=1)
    previous = np.empty_like(last)
    previous[:, 0] = -(step + 1)
    previous[:, 1:] = last[:, :-1]
    continues = accept & (idx[None, :] - previous <= step)
    run = np.cumsum(accept & ~continues, axis=1)  # the run number of each inlier, counted along the row
    run[~accept] = 0
    sizes = np.bincount((run + (m + 1) * np.arange(B)[:, None]).ravel(), minlength=B * (m + 1)).reshape(B, m + 1)
    sizes[:, 0] = 0
    return accept & (run == sizes.argmax(axis=1)[:, None])


@dataclass
class _Counters:
    trials: int = 0
    degenerate: int = 0
    refits_kept: int = 0
    refits_dropped: int = 0


def _accept_matrix(
    gate: Gate, d: np.ndarray, X: np.ndarray, Y: np.ndarray, S: np.ndarray | None, ranges: np.ndarray,
    c: np.ndarray, s: np.ndarray, C: np.ndarray | None,
) -> np.ndarray:
    """The gate's verdict for residuals ``d`` (B, m) of m points to B lines.

    With a variance-using gate the residual variances are
    ``H^T Cov_L H + G^T Cov_P G`` (eq. 46), with ``G = (cos, sin)`` and
    ``H = (-1, -x sin + y cos)``, for every (line, point) pair.
    """
    shape = d.shape
    # MahalanobisGate ignores the ranges: spare it the copy of K x m of them.
    r = None if type(gate) is MahalanobisGate else np.broadcast_to(ranges, shape).ravel()
    if not gate.needs_variance:
        return np.asarray(gate.accept(d.ravel(), ranges=r), dtype=bool).reshape(shape)
    cc, cs, ss = (c * c)[:, None], (c * s)[:, None], (s * s)[:, None]
    var = S[:, 0][None, :] * cc + 2.0 * S[:, 1][None, :] * cs + S[:, 2][None, :] * ss
    h1 = Y[None, :] * c[:, None] - X[None, :] * s[:, None]
    var = var + (C[:, 0, 0][:, None] - 2.0 * C[:, 0, 1][:, None] * h1 + C[:, 1, 1][:, None] * h1 * h1)
    return np.asarray(gate.accept(d.ravel(), var.ravel(), ranges=r), dtype=bool).reshape(shape)


def _ransac(
    points: ScanPoints, subset: np.ndarray, gate: Gate, max_failures: int, min_points: int,
    window: int | None, refit: bool, stream: _UniformStream, batch_size: int, counters: _Counters,
    trusted: bool, connected: bool = False,
) -> tuple[list[tuple[np.ndarray, Line]], str]:
    """RANSAC on the points at positions ``subset`` (§5.3 pseudo-code ``RANSAC``).

    ``trusted``: the gate needs variances and all points and covariances
    passed :func:`probseg.fitting._trusted_points` (checked once per scan by
    the caller, not per subset or batch of pairs). ``connected``: a trial's
    consensus set is its longest run of inliers (:func:`_longest_inlier_runs`
    with :func:`run_step`).

    Returns the extracted groups (positions into ``points``, line
    hypothesis) in extraction order and why the loop stopped.
    """
    fast = _ransac_compiled_run(points, subset, gate, max_failures, min_points, window, refit, stream,
                                batch_size, counters, trusted, connected)
    if fast is not None:
        return fast
    xs = np.ascontiguousarray(points.xy[subset, 0])
    ys = np.ascontiguousarray(points.xy[subset, 1])
    rs = np.ascontiguousarray(points.polar[subset, 0])
    covs = points.cov[subset]
    covs4 = covs.reshape(-1, 4)
    S3 = np.column_stack((covs[:, 0, 0], covs[:, 0, 1], covs[:, 1, 1])) if gate.needs_variance else None
    alive = np.ones(subset.size, dtype=bool)
    out: list[tuple[np.ndarray, Line]] = []
    failures = 0
    batch = batch_size
    changed = True
    elementwise = isinstance(gate, EuclideanGate)  # accepts (B, m) residuals with (m,) ranges as they are
    while True:
        if changed:
            idx = np.flatnonzero(alive)
            m = idx.size
            X, Y, R = xs[idx], ys[idx], rs[idx]
            runs_of = idx if connected else None
            changed = False
        if m <= min_points:
            # No consensus set can exceed min_points any more; the thesis stops
            # at |P_n| < min_points after the same (failing) tries.
            return out, "too_few_points"
        if failures >= max_failures:
            return out, "max_failures"
        B = min(batch, max_failures - failures)
        i, j = _pairs(stream.peek(B), m, window)
        px, py, qx, qy = X[i], Y[i], X[j], Y[j]
        dx, dy = qx - px, qy - py
        length = np.hypot(dx, dy)
        scale = np.maximum(np.maximum(np.abs(px), np.abs(py)), np.maximum(np.abs(qx), np.abs(qy)))
        degenerate = length <= _COINCIDENT * scale
        if degenerate.any():
            length = np.where(degenerate, 1.0, length)
        # The unit normal (-dy, dx) / |d|, turned away from the origin so that rho >= 0.
        c, s = -dy / length, dx / length
        rho = px * c + py * s
        sign = np.where(rho < 0.0, -1.0, 1.0)
        c, s, rho = c * sign, s * sign, rho * sign
        d = c[:, None] * X[None, :] + s[:, None] * Y[None, :] - rho[:, None]
        C = None
        if gate.needs_variance:
            C = np.zeros((B, 2, 2))
            ok = ~degenerate
            if ok.any():
                pairs_p = np.column_stack((px[ok], py[ok]))
                pairs_q = np.column_stack((qx[ok], qy[ok]))
                if trusted:
                    pi, pj = idx.take(i[ok]), idx.take(j[ok])
                    _, _, C[ok] = _two_point_lines(pairs_p, pairs_q, covs4.take(pi, axis=0), covs4.take(pj, axis=0))
                else:
                    _, _, C[ok] = two_point_lines(pairs_p, pairs_q, covs[idx[i[ok]]], covs[idx[j[ok]]])
        if elementwise:
            accept = np.asarray(gate.accept(d, ranges=R), dtype=bool)
        else:
            accept = _accept_matrix(gate, d, X, Y, None if S3 is None else S3[idx], R, c, s, C)
        accept[degenerate] = False
        if runs_of is not None:
            accept = _longest_inlier_runs(accept, runs_of, run_step(gate))
        success = accept.sum(axis=1) > min_points
        if not success.any():
            stream.consume(B)
            counters.trials += B
            counters.degenerate += int(degenerate.sum())
            failures += B
            batch = min(2 * batch, 1 << 12)  # failures come in runs: grow the batch
            continue
        t = int(success.argmax())
        stream.consume(t + 1)
        counters.trials += t + 1
        counters.degenerate += int(degenerate[: t + 1].sum())
        members = accept[t]
        line_theta = float(math.atan2(float(s[t]), float(c[t])))
        if line_theta <= -math.pi:
            line_theta = math.pi
        line = Line(float(rho[t]), line_theta, C[t].copy() if C is not None else np.zeros((2, 2)))
        if refit:
            members, line = _refit(points, subset, idx, members, line, gate, min_points, counters, X, Y, R, S3,
                                   connected)
        alive[idx[members]] = False
        changed = True
        out.append((subset[idx[members]], line))
        failures = 0
        batch = batch_size
    # unreachable


def _ransac_compiled_run(
    points: ScanPoints, subset: np.ndarray, gate: Gate, max_failures: int, min_points: int,
    window: int | None, refit: bool, stream: _UniformStream, batch_size: int, counters: _Counters, trusted: bool,
    connected: bool,
) -> tuple[list[tuple[np.ndarray, Line]], str] | None:
    """:func:`_ransac` compiled (:mod:`probseg.segmenters._ransac_compiled`), or None to run the numpy loop.

    None without ``refit``'s kernel, for gates other than the two built-in
    ones, for covariances that did not pass the fits' checks (Mahalanobis),
    and where the kernel met a value it cannot judge: the generator and the
    stream are then put back as they were, and the numpy loop raises the
    error that names the value.
    """
    fast = _ransac_compiled_subsets(points, [subset], gate, max_failures, min_points, window, refit, stream,
                                    batch_size, counters, trusted, connected)
    return None if fast is None else (fast[0], fast[1][0])


def _ransac_compiled_subsets(
    points: ScanPoints, subsets: list[np.ndarray], gate: Gate, max_failures: int, min_points: int,
    window: int | None, refit: bool, stream: _UniformStream, batch_size: int, counters: _Counters, trusted: bool,
    connected: bool,
) -> tuple[list[tuple[np.ndarray, Line]], list[str]] | None:
    """:func:`_ransac` on each subset in turn, from one stream, in one kernel call; None to run them one by one.

    RANSAC with split calls RANSAC once per coarse group (7 a csail scan),
    and each call's Python around the kernel cost about 30 µs. The kernel
    (``ransac_subsets``) runs the same loop on every subset, so the groups,
    the draws and the generator's final state are those of the calls one by
    one. None under the conditions of :func:`_ransac_compiled_run`, and
    where the kernel met a value it cannot judge: the generator and the
    stream are then put back as they were.
    """
    k = _compiled.kernels("ransac")
    if k is None or refit or not subsets or any(not s.size for s in subsets):
        return None
    kernel_gate = _compiled.gate_parameters(gate)
    if kernel_gate is None or (type(gate) is MahalanobisGate and not trusted):
        return None
    kind, threshold, per_metre, m2, limit = kernel_gate
    rng = stream.rng
    state = rng.bit_generator.state
    flat = np.concatenate(subsets).astype(np.intp, copy=False)
    subset_bounds = np.zeros(len(subsets) + 1, dtype=np.intp)
    np.cumsum([s.size for s in subsets], out=subset_bounds[1:])
    out = k["ransac_subsets"](np.ascontiguousarray(points.xy), np.ascontiguousarray(points.cov.reshape(-1, 4)),
                              np.ascontiguousarray(points.polar[:, 0]), flat, subset_bounds, rng,
                              np.ascontiguousarray(stream.buf, dtype=np.float64), int(stream.pos),
                              int(max_failures), int(min_points), -1 if window is None else int(window),
                              int(batch_size), kind, float(threshold), float(per_metre), m2, limit, _COINCIDENT,
                              64.0 * float(np.finfo(float).eps), run_step(gate) if connected else 0)
    status, stop_codes, _, members, bounds, params, buf, pos, trials, degenerate = out
    if status != _compiled.OK:
        rng.bit_generator.state = state
        return None
    stream.buf, stream.pos = buf, int(pos)
    counters.trials += int(trials)
    counters.degenerate += int(degenerate)
    b = bounds.tolist()
    found = []
    for g in range(len(b) - 1):
        rho, theta, c00, c01, c11 = params[g].tolist()
        found.append((members[b[g]:b[g + 1]].copy(), Line(rho, theta, np.array([[c00, c01], [c01, c11]]))))
    stops = ["too_few_points" if code == _compiled.RANSAC_TOO_FEW_POINTS else "max_failures"
             for code in stop_codes.tolist()]
    return found, stops


def _refit(
    points: ScanPoints, subset: np.ndarray, idx: np.ndarray, members: np.ndarray, line: Line, gate: Gate,
    min_points: int, counters: _Counters, X: np.ndarray, Y: np.ndarray, R: np.ndarray, S3: np.ndarray | None,
    connected: bool = False,
) -> tuple[np.ndarray, Line]:
    """Refit the consensus set by TLS and collect the remaining points again.

    Not in the thesis (its RANSAC keeps the pair's line); common practice,
    as an option. The new set replaces the old one only when it still has
    more than ``min_points`` points. With ``connected`` the new set is again
    the longest run of inliers.
    """
    pos = subset[idx[members]]
    fitted = fit_line_tls(points.xy[pos], points.cov[pos])
    c, s = np.array([math.cos(fitted.theta)]), np.array([math.sin(fitted.theta)])
    d = (c[:, None] * X[None, :] + s[:, None] * Y[None, :] - fitted.rho)
    accept = _accept_matrix(gate, d, X, Y, S3[idx] if S3 is not None else None, R, c, s, fitted.cov[None])
    accept = (_longest_inlier_runs(accept, idx, run_step(gate)) if connected else accept)[0]
    if int(accept.sum()) > min_points:
        counters.refits_kept += 1
        return accept, fitted
    counters.refits_dropped += 1
    return members, line


class _RansacCommon:
    """What RANSAC and RANSAC with split share: the stop rule and the default gate."""

    dist_eps: float
    omega: float
    z: float
    max_trials: int | None

    @property
    def max_failures(self) -> int:
        """Consecutive failed tries that end a search: ``max_trials`` or ``ceil(k)`` (eq. 48).

        For :class:`SplitRansac`, per coarse group.
        """
        return int(self.max_trials) if self.max_trials is not None else ransac_max_failures(self.z, self.omega)

    def default_gate(self) -> Gate:
        """``EuclideanGate(dist_eps)``, the inlier test when ``groups`` gets no gate."""
        return EuclideanGate(self.dist_eps)


def _check_common(obj: Any) -> None:
    cls = type(obj).__name__
    if not (np.isfinite(obj.dist_eps) and obj.dist_eps > 0):
        raise ConfigError(f"{cls}.dist_eps must be finite and > 0, got {obj.dist_eps!r}")
    ransac_trials(obj.z, obj.omega)  # validates both
    if int(obj.min_points) != obj.min_points or obj.min_points < 2:
        raise ConfigError(f"{cls}.min_points must be an integer >= 2, got {obj.min_points!r}")
    if obj.max_trials is not None and (int(obj.max_trials) != obj.max_trials or obj.max_trials < 1):
        raise ConfigError(f"{cls}.max_trials must be None or an integer >= 1, got {obj.max_trials!r}")
    if obj.pair_window is not None and (int(obj.pair_window) != obj.pair_window or obj.pair_window < 1):
        raise ConfigError(f"{cls}.pair_window must be None or an integer >= 1, got {obj.pair_window!r}")
    if int(obj.batch_size) != obj.batch_size or obj.batch_size < 1:
        raise ConfigError(f"{cls}.batch_size must be an integer >= 1, got {obj.batch_size!r}")
    if not isinstance(obj.connected, (bool, np.bool_)):
        raise ConfigError(f"{cls}.connected must be True or False, got {obj.connected!r}")


def _grouping(points: ScanPoints, found: list[tuple[np.ndarray, Line]], diagnostics: dict[str, Any]) -> Grouping:
    groups = [PointGroup(indices=np.sort(points.indices[pos]), line=line) for pos, line in found]
    groups.sort(key=lambda g: int(g.indices[0]))
    used = np.zeros(len(points), dtype=bool)
    for pos, _ in found:
        used[pos] = True
    diagnostics["unassigned"] = points.indices[~used].copy()
    diagnostics["n_groups"] = len(groups)
    return Grouping(groups=tuple(groups), diagnostics=diagnostics)


def _check_points(points: Any, cls: str) -> None:
    if not isinstance(points, ScanPoints):
        raise InvalidInputError(f"{cls} needs ScanPoints, got {type(points).__name__}")


@dataclass(frozen=True)
class Ransac(_RansacCommon):
    """RANSAC segmenter (thesis §5.3, §7.3).

    Parameters
    ----------
    dist_eps : float
        The thesis's ``DIST_EPS``, max. point-line distance of an inlier, m
        (§7.3.1 and §8.1: 0.06). ``groups(gate=None)`` uses
        ``EuclideanGate(dist_eps)``.
    omega : float
        Probability that a point belongs to a real line (§7.3.1, pure
        RANSAC: 0.2).
    z : float
        Wanted probability of drawing at least one good pair (§7.3.1: 0.8,
        giving k = 40).
    min_points : int
        A consensus set is extracted when it has *more* than ``min_points``
        points (``getNum(P_c) > MIN_NUM_POINTS``, §5.3); §8.1 uses 5.
    max_trials : int, optional
        Overrides ``k = ceil(eq. 48)``, the consecutive failures that end the
        search.
    pair_window : int or None
        The second point of a pair is drawn among the remaining points at
        most ``pair_window`` places from the first in beam order (default 10),
        which raises the chance that a pair lies on one wall. ``None`` draws
        both from all remaining points, as the thesis does
        (``generateRandomLine(P_n)``). Not the thesis's default: with its
        whole-set draw, a wall of 12 to 19 points among 300 is paired with
        itself in under 15 % of the k = 40 tries, and RANSAC found 0.78 of the
        laboratory's walls; with the window 0.97 (issue #4 acceptance runs).
    refit : bool
        Not in the thesis, off by default: refit the consensus set by total
        least squares and collect the remaining points again against the fit.
    connected : bool
        Not in the thesis, on by default: a trial's consensus set is its
        longest run of inliers in beam order among the remaining points
        (:func:`~probseg.segmenters.base.run_step`: consecutive inliers at
        most one point apart, two for a chi-square gate; a point between
        them, rejected or taken by an earlier group, stays out). The inliers
        elsewhere, where the band merely crosses the scan, stay for later
        lines; with the thesis's rule (``False``) they go with the line and
        the shared postprocessing drops them as small pieces (RANSAC's
        groups made 54 pieces a csail scan, 2394 of 3221 below 5 points).
        Measured (issue #4 acceptance, TP / FP, Euclidean): random polygons
        0.770 / 0.169 -> 0.922 / 0.115, laboratory TP 0.957 -> 1.0, office
        FP 0.021 -> 0.000; on the first 60 scans of aces, csail, intel and
        freiburg-079 more points used (0.41 -> 0.47 on aces) and the ray
        RMSE of Schaefer et al. 0.07 -> 0.02 m (aces) and 0.82 -> 0.15 m
        (csail). With the Mahalanobis gate: corridor FP 0.035 -> 0.018,
        office 0.031 -> 0.015; aces used 0.62 -> 0.67 and ray coverage
        0.625 -> 0.652.
    batch_size : int
        First batch of trials scored at once after each success; it doubles
        on every failed batch. A speed knob only: the result does not depend
        on it.

    Notes
    -----
    Randomness: one uniform pair per trial from ``rng`` (see the module
    notes); the same seed gives the same groups. A pair of coincident points
    defines no line and counts as a failed trial.

    Each group's ``line`` is the pair's line (or the refit), with the pair's
    two-point EIF covariance (§3.3.5) when the gate uses variances and a
    zero (unknown) covariance otherwise. An inlier set may span gaps; the
    shared postprocessing splits them.

    Diagnostics: ``trials`` (tries made), ``max_failures`` (k),
    ``degenerate_pairs``, ``stop`` (``too_few_points`` or
    ``max_failures``), ``n_groups``, ``unassigned`` (beam indices in no
    group), and with ``refit`` ``refits_kept`` / ``refits_dropped``.
    """

    dist_eps: float = 0.06
    omega: float = 0.2
    z: float = 0.8
    min_points: int = 5
    max_trials: int | None = None
    pair_window: int | None = 10
    refit: bool = False
    connected: bool = True
    batch_size: int = 4

    name: ClassVar[str] = "ransac"
    filters_outliers: ClassVar[bool] = False
    refines_ends: ClassVar[bool] = True

    def __post_init__(self) -> None:
        _check_common(self)

    def groups(self, points: ScanPoints, gate: Gate | None = None,
               rng: np.random.Generator | int | None = None) -> Grouping:
        """RANSAC point groups.

        Parameters
        ----------
        points : ScanPoints
            Preprocessed points; no outlier filter needed.
        gate : Gate, optional
            The inlier test; default ``EuclideanGate(dist_eps)``.
        rng : numpy.random.Generator or int, optional
            Source of the random pairs; seed 0 when omitted.

        Returns
        -------
        Grouping
            Groups in order of first beam index, each with its line hypothesis.
        """
        _check_points(points, type(self).__name__)
        gate = self.default_gate() if gate is None else gate
        counters = _Counters()
        stream = _UniformStream(as_generator(rng))
        trusted = gate.needs_variance and _trusted_points(points.xy, points.cov)
        found, stop = _ransac(points, np.arange(len(points)), gate, self.max_failures, self.min_points,
                              self.pair_window, self.refit, stream, self.batch_size, counters, trusted,
                              self.connected)
        diagnostics: dict[str, Any] = {
            "trials": counters.trials,
            "max_failures": self.max_failures,
            "degenerate_pairs": counters.degenerate,
            "stop": stop,
        }
        if self.refit:
            diagnostics["refits_kept"] = counters.refits_kept
            diagnostics["refits_dropped"] = counters.refits_dropped
        return _grouping(points, found, diagnostics)


@dataclass(frozen=True)
class SplitRansac(_RansacCommon):
    """RANSAC inside the groups of a coarse split (thesis §7.3.1; §8.1 parameters but ω).

    The points are first split as in Split & Merge (:func:`split_polyline`,
    no merge) with a large threshold, so that unlike walls rarely share a
    group; RANSAC then runs in each coarse group with a higher ``omega``.
    The thesis found it slightly better and faster than pure RANSAC.

    Parameters
    ----------
    dist_eps, min_points, pair_window, refit, batch_size
        As :class:`Ransac`.
    connected : bool
        As :class:`Ransac`, and on by default as there (not the thesis): the
        thesis's consensus set takes every inlier of a coarse group, also
        where the band only crosses other walls, and the shared
        postprocessing drops those points as small pieces (random polygons,
        80 scans: 107 of 231 missed walls lost their points so).
    max_trials : int, optional
        Overrides ``k = ceil(eq. 48)``, as :class:`Ransac`.
    omega, z : float
        Eq. 48's probabilities: 0.5 and 0.9, giving k = 9. §8.1 uses ω = 0.8
        (k = 3), which presumes a coarse group is mostly one wall; a 2 m
        coarse split does not make it so, and under the run rule a trial
        fails whenever its longest run is short, so that 3 such failures end
        the search early (run rule with ω = 0.8: office TP 0.846, random
        polygons 0.767). 0.5, "at least the half of all points ... belong to
        existing real world segments", is the ω of §5.3's worked example and
        of §7.3's [FiBo81] argument, between pure RANSAC's 0.2 and §8.1's
        0.8. Measured (issue
        #4 acceptance, TP / FP, Euclidean gate), thesis rule at ω = 0.8 →
        runs at ω = 0.5: random polygons 0.809 / 0.119 → 0.921 / 0.080,
        office 0.983 / 0.022 → 1.000 / 0.000, laboratory TP 0.957 → 1.000;
        on the first 60 scans of aces / csail / intel / freiburg-079 the ray
        RMSE 0.052 / 0.449 / 0.040 / 0.067 → 0.018 / 0.170 / 0.010 / 0.034
        m, and 0.2 ms a csail scan faster. ``SplitRansac(connected=False,
        omega=0.8)`` is §7.3.1 / §8.1.
    split_threshold : float
        Max. split point-line distance of the coarse split, m (§8.1: 2).
    coarse_gate : Gate, optional
        Replaces ``EuclideanGate(split_threshold)`` in the coarse split.

    Notes
    -----
    The ``gate`` passed to :meth:`groups` replaces the inlier test only. The
    coarse split is a partition heuristic, not a test of whether a point
    lies on a line: a chi-square gate there would split at every wall and
    leave RANSAC nothing to do. To change it, set ``coarse_gate``.

    Coarse groups share their vertices (§5.2), so a vertex point can end in
    two groups; the shared overlap check (§6.3) resolves that. All coarse
    groups draw from one random stream, in beam order.

    Diagnostics as :class:`Ransac`, plus ``coarse_vertices`` (beam indices
    of the coarse polyline) and ``stops`` (one per coarse group).
    """

    dist_eps: float = 0.06
    omega: float = 0.5
    z: float = 0.9
    min_points: int = 5
    split_threshold: float = 2.0
    max_trials: int | None = None
    pair_window: int | None = 10
    refit: bool = False
    connected: bool = True
    batch_size: int = 4
    coarse_gate: Gate | None = None

    name: ClassVar[str] = "split_ransac"
    filters_outliers: ClassVar[bool] = False
    refines_ends: ClassVar[bool] = True

    def __post_init__(self) -> None:
        _check_common(self)
        if not (np.isfinite(self.split_threshold) and self.split_threshold > 0):
            raise ConfigError(f"SplitRansac.split_threshold must be finite and > 0, got {self.split_threshold!r}")

    def groups(self, points: ScanPoints, gate: Gate | None = None,
               rng: np.random.Generator | int | None = None) -> Grouping:
        """Coarse split, then RANSAC in each coarse group.

        Parameters
        ----------
        points : ScanPoints
        gate : Gate, optional
            The inlier test; default ``EuclideanGate(dist_eps)``.
        rng : numpy.random.Generator or int, optional
            Seed 0 when omitted.

        Returns
        -------
        Grouping
        """
        _check_points(points, type(self).__name__)
        gate = self.default_gate() if gate is None else gate
        coarse = self.coarse_gate if self.coarse_gate is not None else EuclideanGate(self.split_threshold)
        V = split_polyline(points, coarse)
        counters = _Counters()
        stream = _UniformStream(as_generator(rng))
        found: list[tuple[np.ndarray, Line]] = []
        stops: list[str] = []
        trusted = gate.needs_variance and _trusted_points(points.xy, points.cov)
        subsets = [np.arange(a, b + 1) for a, b in zip(V[:-1].tolist(), V[1:].tolist())]
        fast = _ransac_compiled_subsets(points, subsets, gate, self.max_failures, self.min_points,
                                        self.pair_window, self.refit, stream, self.batch_size, counters,
                                        trusted, self.connected)
        if fast is not None:
            found, stops = fast
        else:
            for subset in subsets:
                part, stop = _ransac(points, subset, gate, self.max_failures, self.min_points, self.pair_window,
                                     self.refit, stream, self.batch_size, counters, trusted, self.connected)
                found.extend(part)
                stops.append(stop)
        diagnostics: dict[str, Any] = {
            "trials": counters.trials,
            "max_failures": self.max_failures,
            "degenerate_pairs": counters.degenerate,
            "coarse_vertices": points.indices[V],
            "stops": tuple(stops),
        }
        if self.refit:
            diagnostics["refits_kept"] = counters.refits_kept
            diagnostics["refits_dropped"] = counters.refits_dropped
        return _grouping(points, found, diagnostics)
