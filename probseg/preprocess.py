"""Preprocessing: the range filter and the outlier filter (thesis §4).

Both filters say what they removed and why. They return beam indices into the
original scan, never positions in a filtered array, so the result of one can
feed :meth:`probseg.gaussian.ScanPoints.from_scan` or the next filter.

* :func:`range_filter` (§4.1) keeps the beams that :class:`~probseg.scan.Scan`
  marked valid (REP 117 and the log's "no return" sentinels are already in
  ``scan.status``) and, optionally, only those inside a tighter usable
  interval, such as the thesis's 8.1 m below the SICK's 8.191 m saturation.
* :func:`outlier_filter` (§4.2) removes points that are far from both of their
  neighbours. A removed point stops being a neighbour, and the points next to
  it are checked again against their new neighbours, until nothing changes.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from . import _compiled
from .errors import ConfigError, InvalidInputError, ProbsegWarning
from .gating import EuclideanGate, Gate
from .gaussian import ScanPoints
from .scan import BeamStatus, Scan

__all__ = [
    "FilterResult",
    "PreprocessResult",
    "range_filter",
    "outlier_filter",
    "preprocess",
    "spacing_excess",
    "DEFAULT_OUTLIER_GATE",
    "OUTSIDE_USABLE_RANGE",
    "OUTLIER",
]

#: §4.2: "Good results were obtained with a threshold of 50-80 mm/m".
DEFAULT_OUTLIER_GATE = EuclideanGate(per_metre=0.06)

#: Reason name of beams cut by the optional tighter range interval.
OUTSIDE_USABLE_RANGE = "outside_usable_range"
#: Reason name of points removed by the outlier filter.
OUTLIER = "outlier"


@dataclass(frozen=True, eq=False)
class FilterResult:
    """What a filter kept and what it removed.

    Attributes
    ----------
    indices : ndarray of int
        Surviving beam indices, sorted, into the original scan.
    removed : dict of str to int
        Number of removed beams per reason; reasons with no beam are omitted.
    removed_indices : dict of str to ndarray of int
        The removed beam indices per reason, sorted.
    rounds : int
        Passes the filter needed (1 for the range filter; for the outlier
        filter the number of removal rounds until nothing changed).
    converged : bool
        False when the outlier filter stopped at ``max_rounds`` and isolated
        points may remain (a :class:`~probseg.errors.ProbsegWarning` says so too).
    """

    indices: np.ndarray
    removed: dict[str, int] = field(default_factory=dict)
    removed_indices: dict[str, np.ndarray] = field(default_factory=dict)
    rounds: int = 1
    converged: bool = True

    @property
    def n_removed(self) -> int:
        """Total number of removed beams."""
        return int(sum(self.removed.values()))


@dataclass(frozen=True, eq=False)
class PreprocessResult:
    """Points ready for a segmenter, with everything the filters removed.

    Attributes
    ----------
    points : ScanPoints
        The surviving points in beam order.
    removed : dict of str to int
        Removed beams per reason, over both filters.
    removed_indices : dict of str to ndarray of int
        Removed beam indices per reason.
    outlier_rounds : int
        Rounds of the outlier filter (0 when it did not run).
    """

    points: ScanPoints
    removed: dict[str, int]
    removed_indices: dict[str, np.ndarray]
    outlier_rounds: int = 0


def _check_interval(range_min: float | None, range_max: float | None) -> None:
    if range_min is not None and not (np.isfinite(range_min) and range_min >= 0):
        raise ConfigError(f"range_filter: range_min must be finite and >= 0, got {range_min!r}")
    if range_max is not None and (np.isnan(range_max) or range_max <= 0):
        raise ConfigError(f"range_filter: range_max must be > 0, got {range_max!r}")
    if range_min is not None and range_max is not None and range_max <= range_min:
        raise ConfigError(f"range_filter: range_max ({range_max!r}) must exceed range_min ({range_min!r})")


def range_filter(scan: Scan, range_min: float | None = None, range_max: float | None = None) -> FilterResult:
    """Keep the valid beams inside the usable range (thesis §4.1).

    Parameters
    ----------
    scan : Scan
        The raw scan; ``scan.status`` already marks NaN, ±inf, sentinel and
        out-of-interval readings.
    range_min, range_max : float, optional
        A tighter usable interval, m, applied on top of the scan's own. The
        thesis cuts the SICK at 8.1 m because a reading near the 8.191 m
        saturation may be a "no return" (§4.1). Both ends are inclusive.

    Returns
    -------
    FilterResult
        Reasons are the lower-case :class:`~probseg.scan.BeamStatus` names
        (``"nan"``, ``"no_return"``, ``"sentinel"`` ...), as in
        :meth:`Scan.invalid_counts`, plus ``"outside_usable_range"`` for
        valid beams that the tighter interval cut.

    Raises
    ------
    ConfigError
        When the interval is not a valid one.
    InvalidInputError
        When ``scan`` is not a Scan.
    """
    if not isinstance(scan, Scan):
        raise InvalidInputError(f"range_filter needs a Scan, got {type(scan).__name__}")
    return _range_filter(scan, range_min, range_max)[0]


_REASONS = {int(s): s.name.lower() for s in BeamStatus if s != BeamStatus.VALID}


def _range_filter(
    scan: Scan, range_min: float | None = None, range_max: float | None = None
) -> tuple[FilterResult, np.ndarray]:
    """:func:`range_filter`, and the kept positions into the scan's arrays."""
    _check_interval(range_min, range_max)
    status = np.asarray(scan.status)
    if range_min is None and range_max is None:
        compiled = _compiled_range_filter(scan, status)
        if compiled is not None:
            return compiled
    keep = status == BeamStatus.VALID
    removed: dict[str, int] = {}
    removed_indices: dict[str, np.ndarray] = {}
    try:
        counts = np.bincount(status.astype(np.intp, copy=False), minlength=len(BeamStatus))
    except ValueError:  # a negative code
        counts = np.zeros(len(BeamStatus) + 1, dtype=np.intp)
    if counts.size > len(BeamStatus):
        bad = int(np.flatnonzero((status < 0) | (status >= len(BeamStatus)))[0])
        raise InvalidInputError(f"range_filter: beam {bad} has an unknown status code {int(status[bad])}")
    if counts[0] != status.size:
        # One pass per reason that occurs, not per reason there is.
        for code in np.flatnonzero(counts[1:]).tolist():
            name = _REASONS[code + 1]
            hit = np.flatnonzero(status == code + 1)
            removed[name] = int(hit.size)
            removed_indices[name] = scan.indices[hit]
    if range_min is not None or range_max is not None:
        r = scan.ranges
        inside = np.ones(r.shape, dtype=bool)
        if range_min is not None:
            inside &= r >= range_min
        if range_max is not None:
            inside &= r <= range_max
        cut = keep & ~inside
        if np.any(cut):
            removed[OUTSIDE_USABLE_RANGE] = int(np.count_nonzero(cut))
            removed_indices[OUTSIDE_USABLE_RANGE] = scan.indices[cut]
        keep &= inside
    positions = np.flatnonzero(keep)
    return FilterResult(scan.indices[positions], removed, removed_indices, rounds=1), positions


def _compiled_range_filter(scan: Scan, status: np.ndarray) -> tuple[FilterResult, np.ndarray] | None:
    """:func:`_range_filter` without an interval by its compiled kernel, or None for the numpy path.

    One pass over the beams instead of two or three array passes per reason
    that occurs. None when the kernels are off, for a status array that is
    not the int8 vector :class:`Scan` builds, and for an unknown status code
    (the numpy path names it).
    """
    kernels = _compiled.kernels("preprocess")
    if kernels is None or status.ndim != 1 or status.dtype != np.int8:
        return None
    ok, counts, positions, grouped = kernels["beam_status"](status, len(BeamStatus))
    if not ok:
        return None
    removed: dict[str, int] = {}
    removed_indices: dict[str, np.ndarray] = {}
    at = 0  # the kernel groups the removed positions by code, in code order as the numpy path
    for code in np.flatnonzero(counts[1:]).tolist():
        count = int(counts[code + 1])
        removed[_REASONS[code + 1]] = count
        removed_indices[_REASONS[code + 1]] = scan.indices.take(grouped[at : at + count])
        at += count
    return FilterResult(scan.indices.take(positions), removed, removed_indices, rounds=1), positions


def spacing_excess(
    diff: np.ndarray, ranges_a: np.ndarray, ranges_b: np.ndarray, bearing_step: np.ndarray,
    max_incidence_deg: float,
) -> np.ndarray:
    """Point-point differences shortened by the spacing a continuous surface allows.

    Two beams ``bearing_step`` apart that hit one straight surface at
    incidence ``beta`` (angle between beam and surface normal) land about
    ``r * bearing_step / cos(beta)`` apart. So a difference is only evidence
    of a gap by the part that exceeds the spacing at ``beta = max_incidence``,
    with ``r`` the mean of the two ranges. A Mahalanobis gate tests that excess,
    not the raw difference: the raw one would call any two distinct points
    "different" and split every wall.

    Parameters
    ----------
    diff : ndarray, shape (N, 2)
        ``xy_b - xy_a``.
    ranges_a, ranges_b : ndarray, shape (N,)
        Ranges of the two points, m.
    bearing_step : ndarray, shape (N,)
        Absolute bearing differences, rad.
    max_incidence_deg : float
        Steepest incidence of a surface still taken as continuous, degrees,
        in [0, 90).

    Returns
    -------
    excess : ndarray, shape (N, 2)
        ``diff * max(0, 1 - s / |diff|)``: along ``diff``, zero when the points
        are no further apart than the allowed spacing ``s``.
    """
    d = np.asarray(diff, dtype=np.float64)
    spacing = 0.5 * (ranges_a + ranges_b) * np.abs(bearing_step) / _cos_deg(max_incidence_deg)
    length = np.hypot(d[:, 0], d[:, 1])
    over = length > spacing
    # Divide only where the points are farther apart than the spacing (length > 0 there).
    keep = np.where(over, 1.0 - spacing / np.where(over, length, 1.0), 0.0)
    return d * keep[:, None]


@functools.lru_cache(maxsize=64)
def _cos_deg(angle_deg: float) -> float:
    return np.cos(np.deg2rad(angle_deg))


def _check_incidence(max_incidence_deg: float, where: str) -> None:
    if not (np.isfinite(max_incidence_deg) and 0.0 <= max_incidence_deg < 90.0):
        raise ConfigError(f"{where}: max_incidence_deg must be in [0, 90), got {max_incidence_deg!r}")


def _near(
    points: ScanPoints, judged: np.ndarray, other: np.ndarray, gate: Gate, max_incidence_deg: float
) -> np.ndarray:
    """Whether the gate accepts the distance from each judged point to its partner.

    A range-relative Euclidean threshold uses the judged point's own range. A
    variance gate runs the 2-D point-point test with ``cov_a + cov_b`` on the
    difference less the allowed spacing (:func:`spacing_excess`); it is
    symmetric. ``judged`` and ``other`` are positions in ``points``, valid by
    construction, so the arrays are combined without the checks of
    :func:`~probseg.gaussian.point_point_difference`.
    """
    # ndarray.take rather than fancy indexing: the same rows, several times faster.
    xy, r, phi = points.xy, points.polar[:, 0], points.polar[:, 1]
    diff = xy.take(other, axis=0) - xy.take(judged, axis=0)
    if gate.needs_variance:
        cov = points.cov.take(judged, axis=0) + points.cov.take(other, axis=0)
        excess = spacing_excess(
            diff, r.take(judged), r.take(other), phi.take(other) - phi.take(judged), max_incidence_deg,
        )
        return gate.accept(excess, cov, dof=2)
    return gate.accept(diff, dof=2, ranges=r.take(judged))


class _PairTests:
    """Gate decisions between points a few positions apart, computed in one batch.

    ``near(judged, other)`` is the decision of :func:`_near` for positions in
    ``points``. The decisions of every pair one and two positions apart are
    computed up front in a single gate call (a call costs far more than its
    arithmetic): those are all the tests of the first round, and the tests
    that a removal in the first round creates. Farther pairs are computed
    when asked. A variance gate is symmetric (the Mahalanobis test of
    :func:`_near` gives the same number both ways), so it is asked once per
    pair; a range-relative threshold is asked both ways. The gate must decide
    each residual on its own (the :class:`~probseg.gating.Gate` contract).
    """

    def __init__(self, points: ScanPoints, gate: Gate, max_incidence_deg: float) -> None:
        self.points, self.gate, self.max_incidence_deg = points, gate, max_incidence_deg
        self._far: dict[tuple[int, int], bool] = {}  # decisions of pairs more than two apart
        n = len(points)
        self.base = np.zeros(5, dtype=np.intp)  # offsets of the lags -2, -1, (0), 1, 2 in the table
        if n < 2:
            self.table = np.zeros(0, dtype=bool)
            return
        # The pairs as slices (xy[1:] - xy[:-1] ...) rather than gathered by
        # index: the same numbers as _near(points, judged, other) for
        # judged = 0..n-2, other = judged + 1 (and the other lags), for less.
        xy, polar = points.xy, points.polar
        r, phi = polar[:, 0], polar[:, 1]
        d1, d2 = xy[1:] - xy[:-1], xy[2:] - xy[:-2]
        n1, n2 = n - 1, max(n - 2, 0)
        if gate.needs_variance:
            cov = points.cov
            diff = np.concatenate((d1, d2))
            excess = spacing_excess(
                diff, np.concatenate((r[:-1], r[:-2])), np.concatenate((r[1:], r[2:])),
                np.concatenate((phi[1:] - phi[:-1], phi[2:] - phi[:-2])), max_incidence_deg,
            )
            self.table = gate.accept(excess, np.concatenate((cov[:-1] + cov[1:], cov[:-2] + cov[2:])), dof=2)
            self.base[:] = (n1, 0, 0, 0, n1)
        else:
            residual = np.concatenate((d1, -d1, d2, -d2))
            ranges = np.concatenate((r[:-1], r[1:], r[:-2], r[2:]))
            self.table = gate.accept(residual, dof=2, ranges=ranges)
            self.base[:] = (2 * n1 + n2, n1, 0, 0, 2 * n1)
        self.table = np.asarray(self.table, dtype=bool)
        self._base = self.base.tolist()

    def near_pairs(self, judged: list[int], other: list[int]) -> list[bool]:
        """:meth:`near` for a few pairs given as lists; farther pairs are remembered.

        Plain Python for the handful of pairs of a sparse round: the numpy
        passes of :meth:`near` cost more than these lookups. A pair farther
        apart than two positions is computed once (all of them in one gate
        call) and kept, since a rescue test is often asked again next round.
        """
        table, base, far = self.table, self._base, self._far
        out: list[bool] = []
        ask_j: list[int] = []
        ask_o: list[int] = []
        for j, o in zip(judged, other):
            lag = o - j
            if -2 <= lag <= 2:
                out.append(bool(table[base[lag + 2] + (j if lag > 0 else o)]))
            else:
                known = far.get((j, o))
                if known is None:
                    ask_j.append(j)
                    ask_o.append(o)
                out.append(known)  # type: ignore[arg-type]
        if ask_j:
            answers = _near(self.points, np.array(ask_j), np.array(ask_o), self.gate, self.max_incidence_deg)
            for j, o, ok in zip(ask_j, ask_o, answers.tolist()):
                far[(j, o)] = ok
            out = [far[(j, o)] if v is None else v for j, o, v in zip(judged, other, out)]
        return out

    def near(self, judged: np.ndarray, other: np.ndarray) -> np.ndarray:
        """Decisions for the pairs ``judged[k]``, ``other[k]`` (positions in the points)."""
        lag = other - judged
        lo = np.minimum(judged, other)
        known = np.abs(lag) <= 2
        if known.all():
            return self.table[self.base[lag + 2] + lo]
        out = np.empty(judged.size, dtype=bool)
        out[known] = self.table[self.base[lag[known] + 2] + lo[known]]
        far = ~known
        out[far] = _near(self.points, judged[far], other[far], self.gate, self.max_incidence_deg)
        return out


def _rescued(alive: np.ndarray, iso: np.ndarray, tests: _PairTests) -> np.ndarray:
    """Isolated points that are near the neighbour behind an isolated neighbour.

    Such a point would stop being isolated once that neighbour goes, so it
    must not go in the same round.
    """
    m = alive.size
    rescued = np.zeros(m, dtype=bool)
    if m < 3:
        return rescued
    pair = np.flatnonzero(iso[: m - 1] & iso[1:])  # k and k+1 both isolated
    if pair.size == 0:
        return rescued
    ahead = pair[pair < m - 2]  # test k against k+2
    behind = pair[pair > 0] + 1  # test k+1 against k-1
    judged = np.concatenate((ahead, behind))
    other = np.concatenate((ahead + 2, behind - 2))
    near = tests.near(alive[judged], alive[other])
    rescued[judged[near]] = True
    return rescued


def _every_other_in_runs(mask: np.ndarray) -> np.ndarray:
    """The 1st, 3rd, 5th ... element of each run of consecutive True values."""
    hit = np.flatnonzero(mask)
    if hit.size < 2:
        return mask
    if hit.size <= 64:
        # Few candidates (the usual case): a plain loop beats the array passes.
        chosen, previous, parity = [], -2, 0
        for h in hit.tolist():
            parity = parity ^ 1 if h == previous + 1 else 0
            if parity == 0:
                chosen.append(h)
            previous = h
        if len(chosen) == hit.size:
            return mask
        out = np.zeros(mask.size, dtype=bool)
        out[chosen] = True
        return out
    # Runs of consecutive positions: a new run starts where the step is not 1.
    start = np.ones(hit.size, dtype=bool)
    start[1:] = np.diff(hit) != 1
    first = np.flatnonzero(start)
    offset = np.arange(hit.size) - first[np.cumsum(start) - 1]
    out = np.zeros(mask.size, dtype=bool)
    out[hit[offset % 2 == 0]] = True
    return out


def _outlier_rounds(
    points: ScanPoints, gate: Gate, max_incidence_deg: float, max_rounds: int
) -> tuple[np.ndarray, int, bool]:
    """Positions (into ``points``) that survive the outlier filter, the rounds it took, and whether it converged.

    The neighbour decisions of the alive points are kept from round to round:
    a pair of neighbours that both survive a round keeps its decision, and
    only the pairs that a removal creates (the points on either side of a
    removed one) are looked up or tested again (:class:`_PairTests`). The
    last round (nothing isolated) costs no gate call at all.

    This is the numpy path. For the two built-in gates
    :func:`_outlier_filter` runs all rounds in one compiled kernel instead
    (:func:`_compiled_rounds`), with the same decisions, and comes here for
    any other gate and for the values the kernel leaves to numpy.
    """
    n = len(points)
    alive = np.arange(n)
    if n < 2:
        # No neighbour at all: "far from every neighbour" holds vacuously.
        return ((alive[:0], 1, True) if n else (alive, 0, True))
    tests = _PairTests(points, gate, max_incidence_deg)
    near_next = tests.table[: n - 1]
    near_prev = tests.table[tests.base[1] : tests.base[1] + n - 1]
    iso = np.ones(n, dtype=bool)
    iso[:-1] = ~near_next
    iso[1:] &= ~near_prev
    first = np.flatnonzero(iso)
    if first.size == 0:
        return alive, 0, True
    if first.size <= _FEW_ISOLATED:
        return _sparse_rounds(tests, near_next, near_prev, first, n, max_rounds)
    rounds = 0
    converged = False
    while rounds < max_rounds:
        m = alive.size
        if m < 2:
            if m:  # a lone survivor has no neighbour: isolated, removed
                alive = alive[:0]
                rounds += 1
            converged = True
            break
        iso = np.ones(m, dtype=bool)
        iso[:-1] = ~near_next
        iso[1:] &= ~near_prev
        if not iso.any():
            converged = True
            break
        candidates = iso & ~_rescued(alive, iso, tests)
        if not candidates.any():
            candidates = iso  # every one rescues another: fall back, so that each round makes progress
        keep = ~_every_other_in_runs(candidates)
        pos = np.flatnonzero(keep)
        left, right = pos[:-1], pos[1:]
        fresh = np.flatnonzero(right - left != 1)
        near_next, near_prev = near_next[left], near_prev[left]
        if fresh.size:
            a, b = alive[left[fresh]], alive[right[fresh]]
            near_next[fresh] = tests.near(a, b)
            near_prev[fresh] = near_next[fresh] if gate.needs_variance else tests.near(b, a)
        alive = alive[pos]
        rounds += 1
    if not converged:
        # max_rounds ran out; converged says whether anything is still isolated,
        # as _sparse_rounds says it (a lone survivor is).
        m = alive.size
        if m >= 2:
            iso = np.ones(m, dtype=bool)
            iso[:-1] = ~near_next
            iso[1:] &= ~near_prev
        converged = m == 0 or (m >= 2 and not iso.any())
    return alive, rounds, converged


def _compiled_rounds(
    points: ScanPoints, gate: Gate, max_incidence_deg: float, max_rounds: int
) -> tuple[np.ndarray, int, bool, np.ndarray] | None:
    """:func:`_outlier_rounds` by its compiled kernel, or None to take the numpy path.

    Returns the survivors, rounds and converged flag as :func:`_outlier_rounds`
    does, and the removed positions, sorted.

    None for a gate other than the two built-in ones, when the kernels are
    off, for arrays that are not the float64 ones :class:`ScanPoints` builds,
    and when the kernel meets a value it cannot judge (the numpy path then
    raises the error that names it, or judges it by its checked path).
    """
    kernels = _compiled.kernels("preprocess")
    if kernels is None:
        return None
    params = _compiled.gate_parameters(gate, dof=2)
    if params is None:
        return None
    n = len(points)
    xy, polar, cov = points.xy, points.polar, points.cov
    # The kernel indexes without bounds checks: only arrays of the expected
    # shapes go there (a ScanPoints built by hand may hold anything).
    if not (xy.shape == (n, 2) and polar.shape == (n, 2) and cov.shape == (n, 2, 2)
            and xy.dtype == polar.dtype == cov.dtype == np.float64):
        return None
    try:
        # Each round removes a point, so more than n + 1 rounds never run;
        # and for a whole count of rounds, rounds < x is rounds < ceil(x).
        allowed = math.ceil(min(max_rounds, n + 1))
    except (TypeError, ValueError):  # NaN or not a number: numpy's comparison decides
        return None
    status, alive, removed, rounds, converged = kernels["outlier_rounds"](
        xy, polar, cov, *params, float(_cos_deg(max_incidence_deg)), allowed)
    if status != _compiled.OK:
        return None
    return alive, int(rounds), bool(converged), removed


#: Up to this many isolated points after the first test, the rounds run over
#: the isolated points alone (:func:`_sparse_rounds`) instead of over arrays
#: of all points: a typical indoor scan has a handful.
_FEW_ISOLATED = 64


def _sparse_rounds(
    tests: _PairTests, near_next: np.ndarray, near_prev: np.ndarray, isolated: np.ndarray, n: int,
    max_rounds: int,
) -> tuple[np.ndarray, int, bool]:
    """The rounds of :func:`_outlier_rounds`, walking only the isolated points.

    Same decisions, same order: the alive points are a doubly linked list,
    a point's "isolated" flag changes only when one of its neighbours goes,
    and the gate calls of a round (rescue tests, then the new neighbour pairs)
    are batched through ``tests``. Costs per isolated point, not per point.
    """
    nxt = list(range(1, n + 1))
    nxt[-1] = -1
    prv = list(range(-1, n - 1))
    near_n = near_next.tolist() + [False]  # near_n[p]: p judged against nxt[p]
    near_p = [False] + near_prev.tolist()  # near_p[p]: p judged against prv[p]
    iso = set(isolated.tolist())
    symmetric = tests.gate.needs_variance
    removed_all: list[int] = []
    rounds = 0
    while iso and rounds < max_rounds:
        order = sorted(iso)
        judged, other = [], []
        for p in order:
            q = nxt[p]
            if q != -1 and q in iso and nxt[q] != -1:
                judged.append(p)
                other.append(nxt[q])
            q = prv[p]
            if q != -1 and q in iso and prv[q] != -1:
                judged.append(p)
                other.append(prv[q])
        rescued: set[int] = set()
        if judged:
            rescued = {p for p, ok in zip(judged, tests.near_pairs(judged, other)) if ok}
        candidates = [p for p in order if p not in rescued] or order
        # The 1st, 3rd, 5th ... of each run of alive neighbours among the candidates.
        remove, previous, parity = [], -2, 0
        for p in candidates:
            parity = parity ^ 1 if previous != -2 and prv[p] == previous else 0
            if parity == 0:
                remove.append(p)
            previous = p
        touched, left, right = [], [], []
        for r in remove:  # never two neighbours: a and b survive this round
            a, b = prv[r], nxt[r]
            if a != -1:
                nxt[a] = b
                touched.append(a)
            if b != -1:
                prv[b] = a
                touched.append(b)
            if a != -1 and b != -1:
                left.append(a)
                right.append(b)
            iso.discard(r)
        if left:
            if symmetric:
                fwd = bwd = tests.near_pairs(left, right)
            else:  # both directions in one batch
                both = tests.near_pairs(left + right, right + left)
                fwd, bwd = both[: len(left)], both[len(left) :]
            for a, b, f, g in zip(left, right, fwd, bwd):
                near_n[a] = f
                near_p[b] = g
        for t in touched:
            if (nxt[t] == -1 or not near_n[t]) and (prv[t] == -1 or not near_p[t]):
                iso.add(t)
            else:
                iso.discard(t)
        removed_all.extend(remove)
        rounds += 1
    keep = np.ones(n, dtype=bool)
    keep[removed_all] = False
    return np.flatnonzero(keep), rounds, not iso


def outlier_filter(
    points: ScanPoints, gate: Gate | None = None, *, max_incidence_deg: float = 80.0, max_rounds: int = 64
) -> FilterResult:
    """Remove points that are far from both of their neighbours (thesis §4.2).

    A point is *isolated* when the gate rejects its distance to its previous
    and to its next surviving neighbour. The first and last point have one
    neighbour and are isolated when that one is too far; a point left without
    any neighbour is isolated too. Neighbours are the adjacent points of
    ``points`` (valid beams in beam order), whatever the beam-index gap.

    Removal runs in rounds until a fixed point, because a removed point no
    longer counts as a neighbour (§4.2: "an erased outlier won't be regarded in
    the outlier-check of his proximate neighbour"). Each round:

    1. every alive point is tested against its alive neighbours;
    2. an isolated point whose neighbour is isolated too is tested against the
       point behind that neighbour; if that one is near, the point is
       *rescued* for this round (it would have a near neighbour once the
       isolated one goes: a spike between two wall points removes the spike,
       not the wall point);
    3. of the isolated, unrescued points (all isolated points, if every one was
       rescued), the 1st, 3rd, 5th ... of each run of consecutive ones are
       removed, so no two points removed in one round are neighbours and each
       was isolated with respect to neighbours that are still there.

    The neighbours of every removed point are tested again in the next round
    against their new neighbours. At the end no surviving point is isolated.
    The thesis describes a sequential pass in beam order; these rounds follow
    its intent without depending on the scan direction (a run of L scattered
    points takes about log2(L) rounds). All neighbour tests one and two
    points apart go to the gate in one call; later rounds test only the new
    pairs a removal creates, so the rounds cost little more than that call.
    A variance gate is taken to be symmetric (the Mahalanobis test is).

    Parameters
    ----------
    points : ScanPoints
        The points to filter, in beam order.
    gate : Gate, optional
        The point-point decision. The default
        ``EuclideanGate(per_metre=0.06)`` (§4.2: 50-80 mm per m) accepts a
        distance up to 6 % of the judged point's own range. A
        :class:`~probseg.gating.MahalanobisGate` tests the 2-D difference of
        two points with covariance ``cov_a + cov_b`` (dof 2), after taking off
        the spacing that a surface at ``max_incidence_deg`` allows
        (:func:`spacing_excess`).
    max_incidence_deg : float
        For variance gates only: the steepest incidence, degrees, at which a
        surface still gives near neighbours. At 80° the allowed spacing is
        5.8 beam steps of arc, 5 cm per metre for the SICK's 0.5° beams, so a
        Mahalanobis gate adds the noise on top of about the Euclidean default.
    max_rounds : int
        Safety bound on the rounds; each round removes at least one point, and
        the bound is never reached on scans of a few thousand beams.

    Returns
    -------
    FilterResult
        The surviving beam indices; removed ones under the reason
        ``"outlier"``; ``rounds`` counts the rounds that removed something.

    Raises
    ------
    ConfigError
        When ``max_rounds < 1``.
    """
    if not isinstance(points, ScanPoints):
        raise InvalidInputError(f"outlier_filter needs ScanPoints, got {type(points).__name__}")
    if max_rounds < 1:
        raise ConfigError(f"outlier_filter: max_rounds must be >= 1, got {max_rounds!r}")
    _check_incidence(max_incidence_deg, "outlier_filter")
    return _outlier_filter(points, gate, max_incidence_deg, max_rounds)[0]


def _outlier_filter(
    points: ScanPoints, gate: Gate | None = None, max_incidence_deg: float = 80.0, max_rounds: int = 64
) -> tuple[FilterResult, np.ndarray]:
    """:func:`outlier_filter` on checked arguments, and the surviving positions into ``points``."""
    gate = DEFAULT_OUTLIER_GATE if gate is None else gate
    compiled = _compiled_rounds(points, gate, max_incidence_deg, max_rounds) if len(points) >= 2 else None
    if compiled is not None:
        alive, rounds, converged, removed = compiled
    else:
        alive, rounds, converged = _outlier_rounds(points, gate, max_incidence_deg, max_rounds)
        removed = None
    if not converged:
        warnings.warn(ProbsegWarning(
            f"outlier_filter stopped after max_rounds={max_rounds} rounds; isolated points may remain"), stacklevel=3)
    return _filter_result(points, alive, rounds, converged, removed), alive


def _filter_result(points: ScanPoints, alive: np.ndarray, rounds: int, converged: bool = True,
                   removed: np.ndarray | None = None) -> FilterResult:
    """The :class:`FilterResult` of an outlier filter that kept the positions ``alive``.

    ``removed``, the other positions in order, when the caller has them.
    """
    if alive.size == len(points):
        return FilterResult(points.indices, {}, {}, rounds=rounds, converged=converged)
    if removed is not None:
        removed_idx = points.indices.take(removed)
        return FilterResult(points.indices.take(alive), {OUTLIER: int(removed_idx.size)}, {OUTLIER: removed_idx},
                            rounds=rounds, converged=converged)
    kept = np.zeros(len(points), dtype=bool)
    kept[alive] = True
    removed_idx = points.indices[~kept]
    return FilterResult(points.indices[alive], {OUTLIER: int(removed_idx.size)}, {OUTLIER: removed_idx},
                        rounds=rounds, converged=converged)


def preprocess(
    scan: Scan,
    *,
    range_min: float | None = None,
    range_max: float | None = None,
    filter_outliers: bool = True,
    gate: Gate | None = None,
) -> PreprocessResult:
    """Range filter, points as Gaussians, then the outlier filter (thesis §4).

    Parameters
    ----------
    scan : Scan
    range_min, range_max : float, optional
        Tighter usable interval for :func:`range_filter`, m.
    filter_outliers : bool
        Whether to run :func:`outlier_filter` (the thesis runs it for the
        outlier-sensitive algorithms, Split & Merge and EM).
    gate : Gate, optional
        The outlier filter's gate; its default when omitted.

    Returns
    -------
    PreprocessResult
    """
    ranged = range_filter(scan, range_min, range_max)
    points = ScanPoints.from_scan(scan, ranged.indices)
    removed = dict(ranged.removed)
    removed_indices = dict(ranged.removed_indices)
    rounds = 0
    if filter_outliers:
        outliers = outlier_filter(points, gate)
        rounds = outliers.rounds
        if outliers.n_removed:
            points = points.take(points.positions_of(outliers.indices))
            removed.update(outliers.removed)
            removed_indices.update(outliers.removed_indices)
    return PreprocessResult(points, removed, removed_indices, rounds)
