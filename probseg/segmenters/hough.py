"""Hough-transformation segmenters (thesis §5.4, §7.4, §8.1).

Every point votes, for each discrete normal angle ``theta_k`` of the Hough
space, for the ``rho`` cell that ``rho = x cos(theta_k) + y sin(theta_k)``
falls in. The accumulator covers ``rho`` in ``[-r_max, r_max]`` (signed
``rho``, the thesis's eq. 6 form) and ``theta`` in ``]-pi/2, pi/2]``.

Two ways of reading lines off the accumulator (§5.4.1):

* :class:`HoughRevote` (Hough by Revoting, §7.4.1): take the global maximum,
  extract the points close to its line, remove them, vote again with the rest,
  stop when the best cell has fewer votes than the minimum number of points.
  The re-vote subtracts the removed points' votes instead of recomputing the
  accumulator; the result is identical and costs one ``bincount`` of the
  removed points.
* :class:`HoughNeighbour` (Hough by Neighbourship, §7.4.2): one accumulator,
  cells below a vote threshold dropped, the rest clustered by 4- or
  8-neighbourship; each cluster's maximum is a candidate line. Points are not
  removed, so a corner point may serve two candidates.

"Close to its line" is ``|d| <= delta_rho / 2`` by default (the thesis's
consistency rule: exactly the points that voted for the cell's ``rho`` bin). A
passed gate replaces that rule. A :class:`~probseg.gating.MahalanobisGate`
needs the cell line's covariance; a cell is a uniform distribution over its
``delta_rho x delta_theta`` rectangle, so its covariance is
``diag(delta_rho^2 / 12, delta_theta^2 / 12)``, and each residual's variance
is ``H^T Cov_L H + G^T Cov_P G`` (eq. 46).

With the two built-in gates the voting, the revote loop and the
neighbourship extraction run compiled (:mod:`probseg.segmenters._hough_compiled`),
with the same groups.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..errors import ConfigError, FitError, ShapeError
from ..fitting import _TLS_EPS, _tls_trusted, _trusted_points, fit_line_tls
from ..gating import EuclideanGate, Gate
from ..gaussian import ScanPoints, point_line_residual_variance
from ..geometry import Line
from .. import _compiled
from .base import Grouping, PointGroup, first_distinct, run_step

__all__ = [
    "hough_accumulator",
    "hough_grid",
    "HoughGrid",
    "HoughRevote",
    "HoughNeighbour",
]


# --------------------------------------------------------------------------
# The accumulator
# --------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class HoughGrid:
    """The discrete Hough space of one parameter set.

    Attributes
    ----------
    rho_step, theta_step : float
        Cell size; ``theta_step`` is ``pi / n_theta``, the requested step
        rounded so that whole cells tile ``]-pi/2, pi/2]``.
    rho_edges : ndarray, shape (n_rho + 1,)
        Bin edges, symmetric about 0: ``(k - n_rho / 2) * rho_step``.
    rho_centres : ndarray, shape (n_rho,)
    thetas : ndarray, shape (n_theta,)
        ``-pi/2 + (k + 1) * theta_step``, the last one ``pi/2``.
    cos, sin : ndarray, shape (n_theta,)
        Lookup tables (§5.4: sine and cosine are computed once).
    """

    rho_step: float
    theta_step: float
    rho_edges: np.ndarray
    rho_centres: np.ndarray
    thetas: np.ndarray
    cos: np.ndarray
    sin: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        """``(n_rho, n_theta)``."""
        return (self.rho_centres.size, self.thetas.size)

    @property
    def r_max(self) -> float:
        """Half the covered ``rho`` range, m (``>=`` the requested ``r_max``)."""
        return float(self.rho_edges[-1])

    def cell_covariance(self) -> np.ndarray:
        """``diag(rho_step^2 / 12, theta_step^2 / 12)``: a uniform cell as a Gaussian."""
        return np.diag([self.rho_step**2 / 12.0, self.theta_step**2 / 12.0])


#: Cap of the automatic ``r_max``, m: beyond every 2D laser's reach, so that one
#: absurd reading (1e6 m in a scan without range_max) cannot ask for an
#: accumulator of billions of cells. Points beyond are counted in the
#: diagnostics (``points_beyond_r_max``), as for an explicit ``r_max``.
AUTO_R_MAX_CAP = 100.0


def _accumulator_r_max(r_max: float | None, points: ScanPoints) -> float:
    """``r_max``, or the farthest point's range rounded up to a whole metre (at most AUTO_R_MAX_CAP)."""
    if r_max is not None:
        return float(r_max)
    far = float(np.max(points.ranges)) if len(points) else 1.0
    return float(min(max(np.ceil(far + 1e-9), 1.0), AUTO_R_MAX_CAP))


def _check_steps(rho_step: float, theta_step: float, r_max: float) -> None:
    for name, value in (("rho_step", rho_step), ("theta_step", theta_step), ("r_max", r_max)):
        if not (np.isfinite(value) and value > 0):
            raise ConfigError(f"Hough {name} must be finite and > 0, got {value!r}")
    if theta_step > np.pi:
        raise ConfigError(f"Hough theta_step must be <= pi, got {theta_step!r}")


@functools.lru_cache(maxsize=32)
def _grid(rho_step: float, theta_step: float, r_max: float) -> HoughGrid:
    # Cells tile [-r_max, r_max]; the grid is centred on 0 so that bin i and
    # bin n_rho-1-i are mirror images (needed for the theta wrap-around).
    n_rho = max(1, int(np.ceil(2.0 * r_max / rho_step - 1e-9)))
    n_theta = max(1, int(round(np.pi / theta_step)))
    step = np.pi / n_theta
    edges = (np.arange(n_rho + 1) - n_rho / 2.0) * rho_step
    thetas = -np.pi / 2 + (np.arange(n_theta) + 1.0) * step
    arrays = [edges, 0.5 * (edges[:-1] + edges[1:]), thetas, np.cos(thetas), np.sin(thetas)]
    for a in arrays:
        a.flags.writeable = False
    return HoughGrid(float(rho_step), float(step), *arrays)


def hough_grid(rho_step: float, theta_step: float, r_max: float) -> HoughGrid:
    """The (cached) Hough space for one parameter set.

    Parameters
    ----------
    rho_step : float
        ``delta_rho``, m.
    theta_step : float
        ``delta_theta``, rad; rounded to ``pi / round(pi / theta_step)``.
    r_max : float
        Largest ``|rho|``, m (the thesis uses the 8.1 m maximum range).

    Raises
    ------
    ConfigError
        For a non-positive or non-finite step or range.
    """
    _check_steps(rho_step, theta_step, r_max)
    return _grid(float(rho_step), float(theta_step), float(r_max))


def _as_xy(xy: Any) -> np.ndarray:
    p = np.asarray(xy, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ShapeError(f"xy must have shape (N, 2), got {p.shape}")
    return p


def _vote_cells(xy: np.ndarray, grid: HoughGrid) -> np.ndarray:
    """Flat accumulator index of every (point, theta) vote, -1 outside the ``rho`` range.

    Shape (N, n_theta). Flat index = ``rho_bin * n_theta + theta_bin``; all
    (point, theta) pairs in one array operation.
    """
    n_rho, n_theta = grid.shape
    # Fractional bin position; rho exactly on the upper edge belongs to the last bin.
    # (x cos + y sin - rho_min) / rho_step, in place in that order of operations.
    u = xy[:, :1] * grid.cos[None, :]
    u += xy[:, 1:] * grid.sin[None, :]
    u -= grid.rho_edges[0]
    u *= 1.0 / grid.rho_step
    outside = u < 0.0
    outside |= u > n_rho
    flat = u.astype(np.intp)
    np.minimum(flat, n_rho - 1, out=flat)
    flat *= n_theta
    flat += np.arange(n_theta)[None, :]
    flat[outside] = -1
    return flat


def _count(flat: np.ndarray, size: int) -> np.ndarray:
    f = flat[flat >= 0]
    return np.bincount(f, minlength=size)


def hough_accumulator(
    xy: Any, rho_step: float, theta_step: float, r_max: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fill the Hough accumulator with one vote per (point, theta) pair (§5.4).

    Parameters
    ----------
    xy : array_like, shape (N, 2)
        Cartesian points, m.
    rho_step, theta_step, r_max : float
        See :func:`hough_grid`. With ``rho_step = 0.1``, ``theta_step = 2°``
        and ``r_max = 8.1`` the accumulator is the thesis's 162 x 90 matrix
        (§7.4.1).

    Returns
    -------
    acc : ndarray of int64, shape (n_rho, n_theta)
        Votes per cell. Votes whose ``|rho|`` exceeds the grid are dropped, so
        ``acc.sum() == N * n_theta`` exactly when every point lies within
        ``r_max`` of the origin.
    rho_centres : ndarray, shape (n_rho,)
        Signed ``rho`` of each row's cell centre, m.
    thetas : ndarray, shape (n_theta,)
        ``theta`` of each column, in ``]-pi/2, pi/2]``.
    """
    grid = hough_grid(rho_step, theta_step, r_max)
    p = _as_xy(xy)
    n_rho, n_theta = grid.shape
    acc = _count(_vote_cells(p, grid), n_rho * n_theta).reshape(n_rho, n_theta)
    return acc, grid.rho_centres, grid.thetas


# --------------------------------------------------------------------------
# Shared pieces of the two segmenters
# --------------------------------------------------------------------------


class _HoughCommon:
    """What both Hough variants share: parameter checks, the default gate, the first vote."""

    rho_step: float
    theta_step: float
    r_max: float | None
    max_distance: float | None
    min_points: int
    refits: int
    max_invalids: int

    def _check_common(self) -> None:
        _check_steps(self.rho_step, self.theta_step, 1.0 if self.r_max is None else self.r_max)
        if int(self.min_points) != self.min_points or self.min_points < 2:
            raise ConfigError(f"min_points must be an integer >= 2, got {self.min_points!r}")
        if self.max_distance is not None and not (np.isfinite(self.max_distance) and self.max_distance > 0):
            raise ConfigError(f"max_distance must be finite and > 0, got {self.max_distance!r}")
        if int(self.refits) != self.refits or self.refits < 0:
            raise ConfigError(f"refits must be an integer >= 0, got {self.refits!r}")
        if int(self.max_invalids) != self.max_invalids or self.max_invalids < 0:
            raise ConfigError(f"max_invalids must be an integer >= 0, got {self.max_invalids!r}")

    def default_gate(self) -> EuclideanGate:
        """The gate used without one: ``EuclideanGate(max_distance or rho_step / 2)``."""
        return EuclideanGate(self.max_distance if self.max_distance is not None else self.rho_step / 2.0)

    def _vote(self, points: ScanPoints) -> tuple[HoughGrid, np.ndarray, np.ndarray, dict[str, Any]]:
        """The grid, each point's voted cells (N, n_theta), the vote counts, and the diagnostics."""
        grid = hough_grid(self.rho_step, self.theta_step, _accumulator_r_max(self.r_max, points))
        n_rho, n_theta = grid.shape
        diagnostics = _empty_diagnostics(grid)
        k = _compiled.kernels("hough")
        if k is not None and len(points):
            flat, acc = k["vote"](np.ascontiguousarray(points.xy[:, 0]), np.ascontiguousarray(points.xy[:, 1]),
                                  grid.cos, grid.sin, float(grid.rho_edges[0]), 1.0 / grid.rho_step, n_rho)
        else:
            flat = _vote_cells(points.xy, grid) if len(points) else np.zeros((0, n_theta), dtype=np.intp)
            acc = _count(flat, n_rho * n_theta)
        diagnostics["points_beyond_r_max"] = int(np.count_nonzero(np.any(flat < 0, axis=1)))
        return grid, flat, acc, diagnostics


def _close_points(points: ScanPoints, candidates: np.ndarray, rho: float, theta: float,
                  gate: Gate, line_cov: np.ndarray | None) -> np.ndarray:
    """Positions among ``candidates`` that the gate accepts for the line ``(rho, theta)``."""
    # take() gathers rows several times faster than fancy indexing (numpy 2.4), same values.
    xy = points.xy.take(candidates, axis=0)
    if gate.needs_variance:
        d, var = point_line_residual_variance(xy, points.cov.take(candidates, axis=0), rho, theta, line_cov)
        ok = gate.accept(d, var)
    else:
        d = xy[:, 0] * np.cos(theta) + xy[:, 1] * np.sin(theta) - rho
        ok = gate.accept(d, ranges=points.polar[:, 0].take(candidates))
    return candidates[np.asarray(ok, dtype=bool)]


def _refit(xy: np.ndarray, cov: np.ndarray, theta0: float,
           trusted: bool = False) -> tuple[float, float, np.ndarray] | None:
    """Total least squares line of a point set with its covariance (§6.2.1).

    :func:`probseg.fitting.fit_line_tls`; None when the points define no
    direction (all at one spot, or isotropic scatter). ``trusted``: the
    points are a subset of a set that passed
    :func:`probseg.fitting._trusted_points`, so the input checks are skipped.
    """
    try:
        line = _tls_trusted(xy, cov) if trusted else fit_line_tls(xy, cov)
    except FitError:
        return None
    return line.rho, line.theta, line.cov


def _longest_run(found: np.ndarray, beams: np.ndarray, max_gap: int, min_size: int = 3) -> np.ndarray:
    """The longest stretch of ``found`` whose beam indices step by at most ``max_gap``.

    Sets of fewer than ``min_size`` members come back whole: a refit needs
    every point of a 2-point set, while the run rule (``min_size=2``) must
    cut two points that are not neighbours.
    """
    if found.size < min_size:
        return found
    b = beams.take(found)
    cuts = np.flatnonzero(b[1:] - b[:-1] > max_gap)
    if cuts.size == 0:
        return found
    # Python lists: a handful of runs, cheaper than np.r_ and two np.diff.
    edges = [0, *(cuts + 1).tolist(), int(found.size)]
    k = max(range(len(edges) - 1), key=lambda i: edges[i + 1] - edges[i])  # the first longest, as argmax
    return found[edges[k]:edges[k + 1]]


def _hypothesis_line(r: float, t: float, c: np.ndarray, refitted: bool) -> Line:
    """A group's line hypothesis: a TLS refit as it is, anything else through ``Line.from_params``.

    A TLS line is normalised and its covariance symmetric PSD: what
    from_params would check and normalise (about 15 µs) holds already. The
    covariance is copied, since refits shared between cells (Hough by
    neighbourship) hand out one array.
    """
    if refitted and r > 0.0 and -math.pi < t <= math.pi and c[0, 0] >= 0.0 and c[1, 1] >= 0.0 \
            and c[0, 1] == c[1, 0] and c[0, 0] * c[1, 1] - c[0, 1] * c[1, 0] >= 0.0:
        return Line(r, t, c.copy())
    return Line.from_params(r, t, c)


def _extract(points: ScanPoints, candidates: np.ndarray, voters: np.ndarray, grid: HoughGrid,
             cell: tuple[int, int], gate: Gate, refits: int, max_gap: int,
             trusted: bool = False) -> tuple[np.ndarray, Line]:
    """The points of one accumulator maximum, and the group's line hypothesis.

    Without refits: the candidates the gate accepts for the cell's line, with
    the cell's uniform covariance (§5.4.1's ``getClosePoints``). With refits:
    the cell's voters seed a TLS line (with its covariance, for a
    MahalanobisGate), the gate picks the candidates
    for that line, and the fit and gate repeat up to ``refits`` times or
    until the set stops changing. Each fit uses only the longest run of
    beam-adjacent points of the set: the infinite line also passes through
    single points where it crosses other walls, and their long lever arm
    would tilt the fit. The group is still every point the gate accepts.
    ``trusted``: ``points`` passed :func:`probseg.fitting._trusted_points`.
    """
    rho, theta = float(grid.rho_centres[cell[0]]), float(grid.thetas[cell[1]])
    cell_cov = grid.cell_covariance()
    if refits <= 0 or voters.size < 2:
        found = _close_points(points, candidates, rho, theta, gate, cell_cov)
        return found, Line.from_thesis(rho, theta, cell_cov)
    found = voters
    r, t, c = rho, theta, cell_cov
    refitted_once = False
    for k in range(refits):
        fit = _longest_run(found, points.indices, max_gap)
        refitted = _refit(points.xy.take(fit, axis=0), points.cov.take(fit, axis=0), t, trusted)
        if refitted is None:  # no direction in the data: keep the last line
            if k == 0:
                found = _close_points(points, candidates, rho, theta, gate, cell_cov)
            break
        r, t, c = refitted
        refitted_once = True
        new = _close_points(points, candidates, r, t, gate, c)
        if new.size < 2 or (new.size == found.size and bool((new == found).all())):
            found = new
            break
        found = new
    return found, _hypothesis_line(r, t, c, refitted_once)


def _close_points_many(points: ScanPoints, lines: list[tuple[float, float, np.ndarray]],
                       gate: Gate) -> list[np.ndarray]:
    """:func:`_close_points` of every point for many lines, in one pass over points x lines."""
    if not lines:
        return []
    rho = np.array([ln[0] for ln in lines])
    theta = np.array([ln[1] for ln in lines])
    c, s = np.cos(theta), np.sin(theta)
    x, y = points.xy[:, 0:1], points.xy[:, 1:2]
    d = x * c + y * s - rho  # (N, L)
    if gate.needs_variance:
        cov = points.cov
        var = cov[:, 0, 0:1] * (c * c) + cov[:, 0, 1:2] * (2.0 * c * s) + cov[:, 1, 1:2] * (s * s)
        h1 = y * c - x * s
        L = np.array([ln[2] for ln in lines])
        var += (L[:, 1, 1] * h1 - 2.0 * L[:, 0, 1]) * h1 + L[:, 0, 0]  # eq. 46, as point_line_residual_variance
        ok = np.asarray(gate.accept(d.ravel(), var.ravel()), dtype=bool).reshape(d.shape)
    else:
        r = np.broadcast_to(points.polar[:, 0:1], d.shape).ravel()
        ok = np.asarray(gate.accept(d.ravel(), ranges=r), dtype=bool).reshape(d.shape)
    return [np.flatnonzero(col) for col in ok.T]


def _refit_many(points: ScanPoints, fits: list[np.ndarray], trusted: bool,
                theta0: list[float]) -> list[tuple[float, float, np.ndarray] | None]:
    """:func:`_refit` of many point sets: one batched TLS (the postprocessing's) when the points are trusted."""
    if trusted and fits:
        from ..postprocess import _fit_many  # the batched TLS with covariance of §6.2

        flat = np.concatenate(fits)
        bounds = np.concatenate(([0], np.cumsum([f.size for f in fits])))
        try:
            return [(ln.rho, ln.theta, ln.cov) for ln in _fit_many(points, flat, bounds, "tls")]
        except FitError:
            pass  # some set defines no line: fit them one by one, which says which
    return [_refit(points.xy.take(f, axis=0), points.cov.take(f, axis=0), t, trusted) for f, t in zip(fits, theta0)]


def _extract_many(points: ScanPoints, voters: list[np.ndarray], grid: HoughGrid, cells: list[tuple[int, int]],
                  gate: Gate, refits: int, max_gap: int, trusted: bool) -> list[tuple[np.ndarray, Line]]:
    """:func:`_extract` of every cell with all points as candidates, the refit rounds of all cells together.

    The cells are independent (Hough by neighbourship removes no points), so
    round ``k`` of every cell still refitting is one batched fit and one
    gating pass over points x lines; each cell follows the same steps and
    stops as it would alone. A point set fitted before (by any cell, in any
    round) is not fitted again.
    """
    n_cells = len(cells)
    cell_cov = grid.cell_covariance()
    cell_lines = [(float(grid.rho_centres[i]), float(grid.thetas[j]), cell_cov) for i, j in cells]
    found: list[np.ndarray | None] = [None] * n_cells
    line_of: list[tuple[float, float, np.ndarray]] = list(cell_lines)
    refitted_once = [False] * n_cells
    # Cells without refits (or with fewer than two voters) gate against their own line.
    at_cell = [c for c in range(n_cells) if refits <= 0 or voters[c].size < 2]
    active = sorted(set(range(n_cells)) - set(at_cell))
    current = {c: voters[c] for c in active}
    memo: dict[bytes, tuple[tuple[float, float, np.ndarray] | None, np.ndarray | None]] = {}
    for k in range(max(refits, 0)):
        if not active:
            break
        fits = {c: _longest_run(current[c], points.indices, max_gap) for c in active}
        keys = {c: fits[c].tobytes() for c in active}
        todo: dict[bytes, int] = {}
        for c in active:
            if keys[c] not in memo and keys[c] not in todo:
                todo[keys[c]] = c
        if todo:
            owners = list(todo.values())
            refitted = _refit_many(points, [fits[c] for c in owners], trusted, [line_of[c][1] for c in owners])
            good = [q for q in refitted if q is not None]
            gated = iter(_close_points_many(points, good, gate))
            for key, q in zip(todo, refitted):
                memo[key] = (q, None if q is None else next(gated))
        still = []
        for c in active:
            q, new = memo[keys[c]]
            if q is None:  # no direction in the data: keep the last line
                if k == 0:
                    at_cell.append(c)
                else:
                    found[c] = current[c]
                continue
            line_of[c] = q
            refitted_once[c] = True
            assert new is not None
            if new.size < 2 or (new.size == current[c].size and bool((new == current[c]).all())):
                found[c] = new
                continue
            current[c] = new
            still.append(c)
        active = still
    for c in active:  # refits ran out
        found[c] = current[c]
    at_cell.sort()
    for c, members in zip(at_cell, _close_points_many(points, [cell_lines[c] for c in at_cell], gate)):
        found[c] = members
        line_of[c] = cell_lines[c]
        refitted_once[c] = False
    return [(found[c], _hypothesis_line(*line_of[c], refitted_once[c])) for c in range(n_cells)]


def _one_spot(xy: np.ndarray) -> bool:
    """All points identical: they define no line."""
    return bool(np.all(xy == xy[:1]))


def _one_spot_each(points: ScanPoints, sets: list[np.ndarray]) -> list[bool]:
    """:func:`_one_spot` of many non-empty point sets (positions into ``points``), in one pass."""
    if not sets:
        return []
    sizes = np.array([s.size for s in sets])
    flat = np.concatenate(sets)
    xy = points.xy.take(flat, axis=0)
    starts = np.concatenate(([0], np.cumsum(sizes)[:-1]))
    same = np.all(xy == np.repeat(xy[starts], sizes, axis=0), axis=1)
    return np.logical_and.reduceat(same, starts).tolist()


def _finish(points: ScanPoints, members: list[np.ndarray], lines: list[Line],
            diagnostics: dict[str, Any]) -> Grouping:
    groups = [PointGroup(indices=np.sort(points.indices[m]), line=line) for m, line in zip(members, lines)]

    groups.sort(key=lambda g: int(g.indices[0]))
    used = np.zeros(len(points), dtype=bool)
    for m in members:
        used[m] = True
    diagnostics["unassigned"] = np.asarray(points.indices[~used])
    diagnostics["n_unassigned"] = int((~used).sum())
    return Grouping(groups=tuple(groups), diagnostics=diagnostics)


def _empty_diagnostics(grid: HoughGrid) -> dict[str, Any]:
    return {
        "rho_centres": grid.rho_centres,
        "thetas": grid.thetas,
        "rho_step": grid.rho_step,
        "theta_step": grid.theta_step,
    }


def _maxima_arrays(cells: list[tuple[int, int]], votes: list[int], n_points: list[int],
                   grid: HoughGrid) -> dict[str, np.ndarray]:
    c = np.asarray(cells, dtype=np.intp).reshape(-1, 2)
    return {
        "n_points": np.asarray(n_points, dtype=np.int64),
        "cells": c,
        # Thesis form (eq. 6): signed rho, theta in ]-pi/2, pi/2], as plotted over the accumulator.
        "lines": np.column_stack((grid.rho_centres[c[:, 0]], grid.thetas[c[:, 1]])) if c.size else np.zeros((0, 2)),
        "votes": np.asarray(votes, dtype=np.int64),
    }


# --------------------------------------------------------------------------
# Hough by Revoting
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class HoughRevote(_HoughCommon):
    """Hough by Revoting (thesis §5.4.1 pseudo-code, §7.4.1; defaults §8.1).

    Parameters
    ----------
    rho_step : float
        ``delta_rho``, m (§8.1: 0.1 m).
    theta_step : float
        ``delta_theta``, rad (§8.1: 6°). Rounded to ``pi / n`` for a whole
        number of cells.
    r_max : float, optional
        Largest ``|rho|`` of the accumulator, m (the thesis's 8.1 m maximum
        range, §5.4). ``None`` (the default) covers the scan's farthest point,
        rounded up to a whole metre so that the grid cache is reused, so that
        long-range sensors lose no points.
    max_distance : float, optional
        Point-line distance of the default Euclidean gate, m. ``None`` means
        ``rho_step / 2`` (§5.4.1's consistency rule; §8.1's 0.05 m).
    min_points : int
        Minimum Number of Points (§8.1: 5): the loop stops when the best cell
        has fewer votes or fewer points are left.
    refits : int
        Rounds of refitting the line to the maximum's points (total least
        squares with covariance, :func:`probseg.fitting.fit_line_tls`) and
        gating again against the refitted line, starting
        from the cell's voters. Not in the thesis: without it a wall whose
        ``rho`` falls on a cell edge splits into two groups, half in each
        cell, and no group is better than the cell's resolution. ``0``
        reproduces the thesis; the group's line is then the cell's.
    max_invalids : int
        Max. Number of Invalids (§8.1: 2). Only used to choose the points of
        a refit: its longest run of points at most ``max_invalids + 1``
        beams apart.
    connected : bool
        Not in the thesis, on by default: the group of a maximum is the
        longest run of the points the gate accepts for its line
        (:func:`~probseg.segmenters.base.run_step`: consecutive members at
        most one point apart, two for a chi-square gate); the points where
        the line merely crosses other walls keep voting. ``False`` removes
        every accepted point with the group, as the thesis does (its
        ``getClosePoints``), and the shared postprocessing drops them as
        small pieces. The group's line stays the refit's, whose points are
        the run within ``max_invalids + 1`` beams, so the group can be a
        subset of the points that fitted it; the shared postprocessing fits
        every group again (§6.2). Measured (issue #4 acceptance, TP / FP): random
        polygons 0.822 / 0.187 -> 0.937 / 0.110, office FP 0.032 -> 0.010;
        on the first 60 scans of aces, csail, intel and freiburg-079 the ray
        RMSE of Schaefer et al. 0.04-0.82 -> 0.01-0.17 m (Euclidean).

    Notes
    -----
    A maximum whose gated point set is smaller than ``min_points`` (possible
    only with a passed gate that is stricter than the cell) is suppressed and
    the search goes on with the next best cell; those cells are counted in the
    diagnostics as ``suppressed_maxima``.
    """

    rho_step: float = 0.1
    theta_step: float = float(np.deg2rad(6.0))
    r_max: float | None = None
    max_distance: float | None = None
    min_points: int = 5
    refits: int = 3
    max_invalids: int = 2
    connected: bool = True

    name: ClassVar[str] = "hough_revote"
    filters_outliers: ClassVar[bool] = False
    refines_ends: ClassVar[bool] = True

    def __post_init__(self) -> None:
        self._check_common()
        if not isinstance(self.connected, (bool, np.bool_)):
            raise ConfigError(f"HoughRevote.connected must be True or False, got {self.connected!r}")

    def groups(self, points: ScanPoints, gate: Gate | None = None, rng: Any = None) -> Grouping:
        """Group the points by repeated global maxima (see the class docstring).

        Returns
        -------
        Grouping
            One group per extracted maximum, with the cell's line (covariance
            ``diag(delta_rho^2/12, delta_theta^2/12)``). Diagnostics:
            ``accumulator`` (the first, full one), ``rho_centres``, ``thetas``,
            ``maxima`` (``cells`` (M, 2) row/column, ``lines`` (M, 2) signed
            rho and theta, ``votes`` (M,)) in extraction order,
            ``n_votes`` (votes cast over all passes, eq. 81),
            ``suppressed_maxima``, ``degenerate_groups`` (point sets all at
            one spot, removed but not returned), ``points_beyond_r_max``,
            ``unassigned`` (beam indices in no group) and ``n_unassigned``.
        """
        gate = self.default_gate() if gate is None else gate
        trusted = _trusted_points(points.xy, points.cov)  # the refits may skip their input checks
        grid, flat, acc, diagnostics = self._vote(points)
        n_rho, n_theta = grid.shape
        n = len(points)
        diagnostics["accumulator"] = acc.reshape(n_rho, n_theta).copy()
        fast = self._revote_compiled(points, gate, trusted, grid, flat, acc) if n else None
        if fast is not None:
            members, lines, cells, votes, n_votes, n_suppressed, n_degenerate = fast
            diagnostics["maxima"] = _maxima_arrays(cells, votes, [m.size for m in members], grid)
            diagnostics["n_votes"] = n_votes
            diagnostics["suppressed_maxima"] = n_suppressed
            diagnostics["degenerate_groups"] = n_degenerate
            return _finish(points, members, lines, diagnostics)
        active = np.ones(n, dtype=bool)
        suppressed = np.zeros(acc.size, dtype=bool)
        members: list[np.ndarray] = []
        lines: list[Line] = []
        cells: list[tuple[int, int]] = []
        votes: list[int] = []
        n_votes = int(acc.sum())
        n_suppressed = 0
        degenerate: list[np.ndarray] = []
        in_acc = n_votes  # acc.sum(), kept up to date without summing the accumulator
        step = run_step(gate) if self.connected else 0
        order = np.arange(n)
        while active.sum() >= self.min_points:
            # Cells are suppressed rarely; until one is, the accumulator itself is the masked one.
            masked = np.where(suppressed, -1, acc) if n_suppressed else acc
            best = int(np.argmax(masked))
            v = int(masked[best])
            if v < self.min_points:
                break
            cell = divmod(best, n_theta)
            col = flat[:, cell[1]]
            voters = np.flatnonzero(active & (col == best))
            found, line = _extract(points, np.flatnonzero(active), voters, grid, cell, gate,
                                   self.refits, self.max_invalids + 1, trusted)
            if step:
                found = _longest_run(found, order, step, min_size=2)
            if found.size < self.min_points:
                suppressed[best] = True
                n_suppressed += 1
                continue
            active[found] = False
            # Re-vote with the remaining points: subtract the removed points' votes.
            # (Fewer removed votes than cells: subtract them in place instead of
            # a bincount the size of the accumulator.)
            removed = flat[found].ravel()
            removed = removed[removed >= 0]
            np.subtract.at(acc, removed, 1)
            in_acc -= int(removed.size)
            n_votes += in_acc
            if _one_spot(points.xy.take(found, axis=0)):
                degenerate.append(found)
                continue
            members.append(found)
            lines.append(line)
            cells.append(cell)
            votes.append(v)
        diagnostics["maxima"] = _maxima_arrays(cells, votes, [m.size for m in members], grid)
        diagnostics["n_votes"] = n_votes
        diagnostics["suppressed_maxima"] = n_suppressed
        diagnostics["degenerate_groups"] = len(degenerate)
        return _finish(points, members, lines, diagnostics)


    def _revote_compiled(self, points: ScanPoints, gate: Gate, trusted: bool, grid: HoughGrid,
                         flat: np.ndarray, acc: np.ndarray) -> tuple[Any, ...] | None:
        """The revote loop of :meth:`groups` compiled (:mod:`probseg.segmenters._hough_compiled`), or None.

        None (take the numpy loop) for a gate other than the two built-in
        ones, for points that did not pass the fits' input checks, and where
        the kernel met a value it cannot judge; the numpy loop then raises
        the error that names it.
        """
        k = _compiled.kernels("hough")
        kernel_gate = _compiled.gate_parameters(gate)
        if k is None or not trusted or kernel_gate is None:
            return None
        cell_cov = grid.cell_covariance()
        out = k["revote"](*_kernel_points(points), np.ascontiguousarray(flat), acc.copy(), grid.shape[1],
                          grid.rho_centres, grid.thetas, float(cell_cov[0, 0]), float(cell_cov[1, 1]),
                          int(self.min_points), int(self.refits), int(self.max_invalids + 1), *kernel_gate, _TLS_EPS,
                          run_step(gate) if self.connected else 0)
        status, members, bounds, params, refitted, cells, votes, n_groups, n_votes, n_suppressed, n_degenerate = out
        if status != _compiled.OK:
            return None
        extracted = _kernel_groups(members, bounds, params, refitted, n_groups, cell_cov)
        groups, lines = [g for g, _ in extracted], [line for _, line in extracted]
        cell_list = [(int(i), int(j)) for i, j in cells[:n_groups].tolist()]
        return groups, lines, cell_list, votes[:n_groups].tolist(), int(n_votes), int(n_suppressed), int(n_degenerate)


def _kernel_points(points: ScanPoints) -> tuple[np.ndarray, ...]:
    """x, y, the (N, 4) covariances, ranges and beam indices, contiguous, as the kernels take them."""
    return (np.ascontiguousarray(points.xy[:, 0]), np.ascontiguousarray(points.xy[:, 1]),
            np.ascontiguousarray(points.cov.reshape(-1, 4)), np.ascontiguousarray(points.polar[:, 0]),
            np.ascontiguousarray(points.indices))


def _kernel_groups(members: np.ndarray, bounds: np.ndarray, params: np.ndarray, refitted: np.ndarray,
                   groups: int | list[int], cell_cov: np.ndarray) -> list[tuple[np.ndarray, Line]]:
    """A kernel's point sets and their line hypotheses (:func:`_hypothesis_line`).

    ``groups``: the first that many groups, or the listed ones.
    """
    b = bounds.tolist()
    out = []
    for g in (range(groups) if isinstance(groups, int) else groups):
        r, t, p11, p12, p22 = params[g].tolist()
        c = np.array([[p11, p12], [p12, p22]]) if refitted[g] else cell_cov
        out.append((members[b[g]:b[g + 1]].copy(), _hypothesis_line(r, t, c, bool(refitted[g]))))
    return out


# --------------------------------------------------------------------------
# Hough by Neighbourship
# --------------------------------------------------------------------------


def _accumulator_clusters(acc: np.ndarray, vote_threshold: int, connectivity: int,
                          wrap_theta: bool) -> tuple[np.ndarray, int]:
    """:func:`_cluster_labels` of the cells with at least ``vote_threshold`` votes.

    Compiled where numba is available (``cluster_labels`` in
    :mod:`probseg.segmenters._hough_compiled`): it visits only the cells
    above the threshold, a few hundred of the accumulator's 10^4-10^5, where
    ``scipy.ndimage.label`` scans them all. The same components and numbers.
    """
    k = _compiled.kernels("hough")
    if k is not None:
        n_rho, n_theta = acc.shape
        labels, count = k["cluster_labels"](np.ascontiguousarray(acc).ravel(), n_rho, n_theta, int(vote_threshold),
                                            connectivity == 8, bool(wrap_theta))
        return labels.reshape(n_rho, n_theta), int(count)
    return _cluster_labels(acc >= vote_threshold, connectivity, wrap_theta)


def _cluster_maxima(acc: np.ndarray, labels: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Each cluster's maximum cell (row-major position, the first on ties) and votes, by decreasing votes.

    Equal votes keep row-major order. Compiled where numba is available
    (``cluster_maxima``: one pass over the cells, where ``np.flatnonzero``
    of the labels alone cost 0.17 ms on a csail accumulator of 2 x 10^5
    cells).
    """
    if not count:
        return np.empty(0, dtype=np.intp), np.empty(0, dtype=np.intp)
    k = _compiled.kernels("hough")
    if k is not None:
        return k["cluster_maxima"](np.ascontiguousarray(acc).ravel(), np.ascontiguousarray(labels).ravel(),
                                   int(count))
    where = np.flatnonzero(labels.ravel())
    lab = labels.ravel()[where]
    v = acc.ravel()[where]
    order = np.lexsort((where, -v, lab))
    first = order[np.r_[True, lab[order][1:] != lab[order][:-1]]]
    first = first[np.lexsort((where[first], -v[first]))]
    return where[first].astype(np.intp), v[first].astype(np.intp)


def _cluster_labels(mask: np.ndarray, connectivity: int, wrap_theta: bool) -> tuple[np.ndarray, int]:
    """Connected components of the accumulator mask, optionally across ``theta = ±pi/2``.

    The line ``(rho, pi/2 + delta_theta)`` is ``(-rho, -pi/2 + delta_theta)``,
    so the column after the last one is the first column with ``rho`` mirrored
    (bin ``i`` <-> bin ``n_rho - 1 - i`` on the symmetric grid).
    """
    from scipy import ndimage

    structure = ndimage.generate_binary_structure(2, 1 if connectivity == 4 else 2)
    if not wrap_theta or mask.shape[1] < 2:
        labels, count = ndimage.label(mask, structure=structure)
        return labels, int(count)
    # Label with the mirrored first column appended, then merge each label of
    # that ghost column with the label of the real cell it mirrors.
    ext = np.concatenate((mask, mask[::-1, :1]), axis=1)
    labels_ext, count = ndimage.label(ext, structure=structure)
    labels = labels_ext[:, :-1]
    ghost = labels_ext[::-1, -1]  # ghost label, re-ordered to the rows of column 0
    real = labels[:, 0]
    pairs = np.flatnonzero((ghost > 0) & (real > 0))
    if pairs.size == 0:
        return labels, int(count)
    # Union-find over the few label pairs that touch across the seam.
    parent = np.arange(count + 1)

    def root(k: int) -> int:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return int(k)

    for g, r in zip(ghost[pairs].tolist(), real[pairs].tolist()):
        a, b = root(g), root(r)
        if a != b:
            parent[max(a, b)] = min(a, b)
    roots = np.array([root(k) for k in range(count + 1)])
    keep = np.unique(roots[1:])
    renumber = np.zeros(count + 1, dtype=np.intp)
    renumber[keep] = np.arange(1, keep.size + 1)
    return renumber[roots][labels], int(keep.size)


@dataclass(frozen=True)
class HoughNeighbour(_HoughCommon):
    """Hough by Neighbourship (thesis §5.4.1 pseudo-code, §7.4.2).

    Parameters
    ----------
    rho_step : float
        ``delta_rho``, m (§7.4.2: 0.05 m, small to "stretch" the maxima apart).
    theta_step : float
        ``delta_theta``, rad (§7.4.2: 1°).
    r_max : float, optional
        Largest ``|rho|``, m; ``None`` covers the scan's farthest point (see
        :class:`HoughRevote`).
    vote_threshold : int
        Cells with fewer votes are dropped before clustering. The default, 7,
        is the lowest of §7.4.2's Fig. 45 thresholds (7, 10, 13) and the
        number threshold of its Hough by revoting; §7.4.2's Hough by
        neighbourship uses 10, which "makes our results worse, but is
        necessary to find separate clusters at all": it ignores every line
        of fewer than 10 points, and with noise spreading a wall's votes over
        two ``rho`` cells, most walls of 10 to 19 hits (random polygons: 203
        of the 323 walls missed in 80 scans were never a candidate).
        4-neighbourship (the default) separates the clusters at 7.
    connectivity : {4, 8}
        4 (the default): direct neighbours only (one ``rho`` OR one
        ``theta`` step); 8: also the diagonal, indirect neighbours (§7.4.2
        makes this a switch and does not say which its figures use). With 8
        a diagonal bridge of cells joins the clusters of two walls at a
        corner, and the weaker wall loses its candidate. Measured (issue #4
        acceptance, TP / FP, Euclidean gate), 8 and 10 votes → 4 and 7:
        random polygons 0.700 / 0.091 → 0.918 / 0.088 (seeds 4-6: 0.686 /
        0.103, 0.671 / 0.092, 0.673 / 0.109 → 0.904 / 0.095, 0.902 / 0.092,
        0.902 / 0.096), corridor 0.957 / 0.000 → 0.978 / 0.028; on the first
        60 scans of aces / csail / intel / freiburg-079 ray coverage 0.363 /
        0.711 / 0.612 / 0.601 → 0.460 / 0.762 / 0.677 / 0.667, ray RMSE
        0.043 / 0.751 / 0.035 / 0.179 → 0.089 / 0.787 / 0.058 / 0.181 m (more
        short segments, in clutter too). ``HoughNeighbour(vote_threshold=10,
        connectivity=8)`` is §7.4.2 with either switch.
    wrap_theta : bool
        Also treat cells at ``theta = pi/2`` and ``-pi/2 + delta_theta`` as
        neighbours, with ``rho`` mirrored, because they describe nearly the
        same line. The thesis does not describe this; without it a wall whose
        normal is near ``±pi/2`` (parallel to the sensor's x axis) splits into
        two clusters at the two edges of the accumulator. ``False``
        reproduces the thesis.
    max_distance : float, optional
        Point-line distance of the default gate, m; ``None`` means
        ``rho_step / 2`` (§7.4.2's 0.025 m line error tolerance).
    min_points : int
        Candidates that gather fewer points are discarded (§8.1: 5).
    refits : int
        Rounds of refitting the line to the maximum's points (total least
        squares with covariance, :func:`probseg.fitting.fit_line_tls`) and
        gating again against the refitted line, starting
        from the cell's voters. Not in the thesis: without it a wall whose
        ``rho`` falls on a cell edge splits into two groups, half in each
        cell, and no group is better than the cell's resolution. ``0``
        reproduces the thesis; the group's line is then the cell's.
    max_invalids : int
        Max. Number of Invalids (§8.1: 2). Only used to choose the points of
        a refit: its longest run of points at most ``max_invalids + 1``
        beams apart.
    drop_repeats : bool
        Hand over each distinct point set once, with the line of the most
        voted maximum that gathered it. Not in
        the thesis, which hands every candidate to the postprocessing; the
        default postprocessing drops the repeats anyway
        (``SegmentCriteria.drop_duplicates``), so the segments are the same,
        0.5-0.7 ms a csail scan sooner (157 candidates, 61 distinct sets).
        ``False`` keeps them.
    """

    rho_step: float = 0.05
    theta_step: float = float(np.deg2rad(1.0))
    r_max: float | None = None
    vote_threshold: int = 7
    connectivity: int = 4
    wrap_theta: bool = True
    max_distance: float | None = None
    min_points: int = 5
    refits: int = 3
    max_invalids: int = 2
    drop_repeats: bool = True

    name: ClassVar[str] = "hough_neighbour"
    filters_outliers: ClassVar[bool] = False
    refines_ends: ClassVar[bool] = True

    def __post_init__(self) -> None:
        self._check_common()
        if self.connectivity not in (4, 8):
            raise ConfigError(f"connectivity must be 4 or 8, got {self.connectivity!r}")
        if int(self.vote_threshold) != self.vote_threshold or self.vote_threshold < 1:
            raise ConfigError(f"vote_threshold must be a positive integer, got {self.vote_threshold!r}")

    def _extract_cells(self, points: ScanPoints, gate: Gate, trusted: bool, grid: HoughGrid, flat: np.ndarray,
                       cells: list[tuple[int, int]]) -> tuple[list[int], list[tuple[np.ndarray, Line]], int]:
        """Every cluster maximum's point count, and the points and line of those that make a group.

        Returns the number of points each maximum gathered, the (points,
        line) of the maxima with at least ``min_points`` of them (with
        ``drop_repeats``, each point set once, the first of equal ones:
        :func:`~probseg.segmenters.base.first_distinct`),
        and how many repeats went. Compiled
        (:mod:`probseg.segmenters._hough_compiled`) or by
        :func:`_extract_many`: the numpy version runs for other gates, for
        points that did not pass the fits' input checks, and where the
        kernel met a value it cannot judge (it then raises the error that
        names it).
        """
        k = _compiled.kernels("hough")
        kernel_gate = _compiled.gate_parameters(gate)
        if k is not None and trusted and kernel_gate is not None and cells and len(points):
            cell_cov = grid.cell_covariance()
            status, members, bounds, params, refitted = k["extract_cells"](
                *_kernel_points(points), np.ascontiguousarray(flat), grid.shape[1],
                np.asarray(cells, dtype=np.intp).reshape(-1, 2), grid.rho_centres, grid.thetas,
                float(cell_cov[0, 0]), float(cell_cov[1, 1]), int(self.refits), int(self.max_invalids + 1),
                *kernel_gate, _TLS_EPS)
            if status == _compiled.OK:
                b = bounds[:len(cells) + 1].tolist()
                point_sets = [members[lo:hi] for lo, hi in zip(b[:-1], b[1:])]
                keep, duplicates = self._handed_over(point_sets)
                # Lines and copies only for the groups handed over.
                return ([p.size for p in point_sets], _kernel_groups(members, bounds, params, refitted, keep, cell_cov),
                        duplicates)
        n_theta = grid.shape[1]
        voters = [np.flatnonzero(flat[:, j] == i * n_theta + j) for i, j in cells]
        found = _extract_many(points, voters, grid, cells, gate, self.refits, self.max_invalids + 1, trusted)
        keep, duplicates = self._handed_over([f for f, _ in found])
        return [int(f.size) for f, _ in found], [found[g] for g in keep], duplicates

    def _handed_over(self, point_sets: list[np.ndarray]) -> tuple[list[int], int]:
        """The maxima whose point sets make groups (``min_points``; with ``drop_repeats`` the first of equal ones).

        Also returns how many repeats went.
        """
        keep = [g for g, p in enumerate(point_sets) if p.size >= self.min_points]
        if not self.drop_repeats:
            return keep, 0
        distinct = [keep[i] for i in first_distinct([point_sets[g] for g in keep])]
        return distinct, len(keep) - len(distinct)

    def groups(self, points: ScanPoints, gate: Gate | None = None, rng: Any = None) -> Grouping:
        """Group the points around the local maxima of one accumulator.

        Returns
        -------
        Grouping
            One group per candidate line that gathers at least ``min_points``
            points; a point may be in two groups. Diagnostics:
            ``accumulator``, ``rho_centres``, ``thetas``, ``labels`` (cluster
            label per cell, 0 = below threshold), ``n_clusters``, ``maxima``
            (``cells``, ``lines``, ``votes`` of every cluster maximum, by
            decreasing votes), ``discarded_candidates`` (maxima whose point
            set was below ``min_points``), ``duplicate_candidates`` (maxima
            whose point set an earlier maximum gathered already; one group
            for both), ``degenerate_groups`` (point sets
            all at one spot), ``points_beyond_r_max``,
            ``unassigned`` and ``n_unassigned``.
        """
        gate = self.default_gate() if gate is None else gate
        trusted = _trusted_points(points.xy, points.cov)  # the refits may skip their input checks
        grid, flat, acc, diagnostics = self._vote(points)
        n_rho, n_theta = grid.shape
        n = len(points)
        acc = acc.reshape(n_rho, n_theta)
        diagnostics["accumulator"] = acc
        labels, count = _accumulator_clusters(acc, self.vote_threshold, self.connectivity, self.wrap_theta)
        diagnostics["labels"] = labels
        diagnostics["n_clusters"] = count
        where, v = _cluster_maxima(acc, labels, count)
        cells = [divmod(f, n_theta) for f in where.tolist()]
        votes = v.tolist()
        members: list[np.ndarray] = []
        lines: list[Line] = []
        degenerate = 0
        n_found, large, duplicates = self._extract_cells(points, gate, trusted, grid, flat, cells)
        discarded = sum(size < self.min_points for size in n_found)
        for (found, line), one_spot in zip(large, _one_spot_each(points, [found for found, _ in large])):
            if one_spot:
                degenerate += 1
                continue
            members.append(found)
            lines.append(line)
        diagnostics["maxima"] = _maxima_arrays(cells, votes, n_found, grid)
        diagnostics["discarded_candidates"] = discarded
        diagnostics["duplicate_candidates"] = duplicates
        diagnostics["degenerate_groups"] = degenerate
        return _finish(points, members, lines, diagnostics)
