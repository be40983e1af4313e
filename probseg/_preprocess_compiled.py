"""Compiled kernels of preprocessing: outlier filter, points of a scan, range filter (numba).

:func:`probseg.preprocess.outlier_filter` (§4.2) runs rounds of neighbour
tests until no point is isolated. In numpy a round is a few dozen small
array calls and a gate call or two, and a typical indoor scan needs two to
four rounds: a tenth of a millisecond for a 361-beam scan, most of it call
overhead. The ``outlier_rounds`` kernel runs all the rounds, the rescue
tests and the new neighbour pairs in one call, with the gate's test written
out for one pair: the same formulas in the same order of operations as
:func:`probseg.preprocess._near` and :class:`probseg.preprocess._PairTests`,
so it keeps the same points after the same number of rounds.

The points of a scan with their covariances
(:meth:`probseg.gaussian.ScanPoints._of_valid_beams`, which every method
runs) are some twenty array passes over a few hundred beams; the
``diagonal_points`` kernel makes them one, from numpy's cosines, sines and
range variances, with the same products in the same order. And the range
filter's bookkeeping (``beam_status``: the beams per status code and their
positions) is one pass over the beams instead of a few array passes per
reason. ``tests/test_preprocess.py`` compares the kernels with the numpy
paths.

Only :class:`~probseg.gating.EuclideanGate` and
:class:`~probseg.gating.MahalanobisGate` have a kernel; any other gate takes
the numpy path, which asks the gate itself. Loading, switching off and the
status codes: :mod:`probseg._compiled`.
"""

from __future__ import annotations

import numba
import numpy as np

from ._compiled import EUCLIDEAN, OK, UNJUDGED

__all__ = ["KERNELS"]

njit = numba.njit(cache=True, nogil=True)
# The pair tests run a few times per point. Inlined into the loops they cost
# a few nanoseconds; as calls, measured, several times that (the arrays they
# are passed are reference counted on every call).
inline = numba.njit(cache=True, nogil=True, inline="always")

#: Results of :func:`pair_test`.
FAR = 0
NEAR = 1
CANNOT_JUDGE = 2


@inline
def euclidean_test(xy, polar, j, o, threshold, per_metre):
    # EuclideanGate.accept in preprocess._near: |xy_o - xy_j| against
    # threshold + per_metre * r_j; CANNOT_JUDGE for a NaN distance (numpy
    # raises NonFiniteError).
    d0 = xy[o, 0] - xy[j, 0]
    d1 = xy[o, 1] - xy[j, 1]
    norm = np.sqrt(d0 * d0 + d1 * d1)
    if norm != norm:
        return CANNOT_JUDGE
    lim = threshold + per_metre * polar[j, 0] if per_metre != 0.0 else threshold
    return NEAR if norm <= lim else FAR


@inline
def mahalanobis_test(xy, polar, cov, j, o, m2, limit, cos_incidence):
    # MahalanobisGate.accept in preprocess._near: the difference less the
    # spacing a surface at the steepest incidence allows
    # (preprocess.spacing_excess), chi-square with 2 degrees of freedom on
    # cov_j + cov_o (+ model_sigma^2 on the diagonal), in the closed form of
    # gaussian._mahalanobis_fast. CANNOT_JUDGE where numpy would raise or
    # leave that form: a non-finite value, a covariance that is not positive
    # definite or not exactly symmetric.
    d0 = xy[o, 0] - xy[j, 0]
    d1 = xy[o, 1] - xy[j, 1]
    spacing = 0.5 * (polar[j, 0] + polar[o, 0]) * abs(polar[o, 1] - polar[j, 1]) / cos_incidence
    length = np.hypot(d0, d1)
    keep = 1.0 - spacing / length if length > spacing else 0.0
    e0, e1 = d0 * keep, d1 * keep
    sa = cov[j, 0, 0] + cov[o, 0, 0]
    sb = cov[j, 0, 1] + cov[o, 0, 1]
    sb2 = cov[j, 1, 0] + cov[o, 1, 0]
    sc = cov[j, 1, 1] + cov[o, 1, 1]
    if m2 != 0.0:  # numpy adds model_sigma^2 only when it is non-zero
        sa += m2
        sc += m2
    det = sa * sc - sb * sb
    if not (np.isfinite(e0) and np.isfinite(e1) and np.isfinite(sa) and np.isfinite(sb)
            and np.isfinite(sb2) and np.isfinite(sc) and det > 0.0 and sa > 0.0 and sb == sb2):
        return CANNOT_JUDGE
    q = (sc * (e0 * e0) - 2.0 * sb * e0 * e1 + sa * (e1 * e1)) / det
    return NEAR if q <= limit else FAR


@inline
def pair_test(xy, polar, cov, j, o, kind, threshold, per_metre, m2, limit, cos_incidence):
    # preprocess._near for the judged point j and its partner o.
    if kind == EUCLIDEAN:
        return euclidean_test(xy, polar, j, o, threshold, per_metre)
    return mahalanobis_test(xy, polar, cov, j, o, m2, limit, cos_incidence)


@njit
def outlier_rounds(xy, polar, cov, kind, threshold, per_metre, m2, limit, cos_incidence, max_rounds):
    # preprocess._outlier_rounds for n >= 2 points. Returns (status, alive
    # positions, removed positions, rounds, converged). The state is that of
    # its array path: the alive positions, and for each pair of alive
    # neighbours k, k+1 the decision with k judged (nxt[k]) and with k+1
    # judged (prv[k]).
    #
    # The lookups of a pair's decision are written out where they are used:
    # as a function of the tables, called or inlined by numba, a lookup
    # measured several times slower than the whole test it looks up.
    n = xy.shape[0]
    symmetric = kind != EUCLIDEAN
    no_alive = np.empty(0, dtype=np.intp)
    # table[lag + 2, min(j, o)]: the decision for judged j and partner o =
    # j + lag, for the lags -2, -1, 1, 2. Every such pair is tested up front,
    # as numpy's _PairTests does in one gate call that raises for any of
    # them, used or not: a value the kernel cannot judge sends the caller to
    # numpy here too.
    table = np.zeros((5, n), dtype=np.bool_)
    # Written out for each lag: as one loop over the two lags the Euclidean
    # filter took 19 instead of 12 us per csail scan (the constant offsets
    # let numba compile each loop tighter).
    for k in range(n - 1):
        v = pair_test(xy, polar, cov, k, k + 1, kind, threshold, per_metre, m2, limit, cos_incidence)
        if v == CANNOT_JUDGE:
            return UNJUDGED, no_alive, no_alive, 0, False
        table[3, k] = v == NEAR
        if symmetric:
            table[1, k] = v == NEAR
        else:
            v = pair_test(xy, polar, cov, k + 1, k, kind, threshold, per_metre, m2, limit, cos_incidence)
            if v == CANNOT_JUDGE:
                return UNJUDGED, no_alive, no_alive, 0, False
            table[1, k] = v == NEAR
    for k in range(n - 2):
        v = pair_test(xy, polar, cov, k, k + 2, kind, threshold, per_metre, m2, limit, cos_incidence)
        if v == CANNOT_JUDGE:
            return UNJUDGED, no_alive, no_alive, 0, False
        table[4, k] = v == NEAR
        if symmetric:
            table[0, k] = v == NEAR
        else:
            v = pair_test(xy, polar, cov, k + 2, k, kind, threshold, per_metre, m2, limit, cos_incidence)
            if v == CANNOT_JUDGE:
                return UNJUDGED, no_alive, no_alive, 0, False
            table[0, k] = v == NEAR

    alive = np.arange(n)
    nxt = table[3, :].copy()
    prv = table[1, :].copy()
    iso = np.empty(n, dtype=np.bool_)
    rescued = np.empty(n, dtype=np.bool_)
    remove = np.empty(n, dtype=np.bool_)
    m = n
    n_iso = 0
    for k in range(m):
        iso[k] = (k == m - 1 or not nxt[k]) and (k == 0 or not prv[k - 1])
        n_iso += iso[k]
    if n_iso == 0:
        return OK, alive, no_alive, 0, True
    rounds = 0
    converged = False
    while rounds < max_rounds:
        if m < 2:
            if m:  # a lone survivor has no neighbour: isolated, removed
                m = 0
                rounds += 1
            converged = True
            break
        if rounds:  # round 0's flags are the ones computed above
            n_iso = 0
            for k in range(m):
                iso[k] = (k == m - 1 or not nxt[k]) and (k == 0 or not prv[k - 1])
                n_iso += iso[k]
            if n_iso == 0:
                converged = True
                break
        # Rescue (preprocess._rescued): of two isolated neighbours k, k+1, k
        # is tested against k+2 and k+1 against k-1.
        for k in range(m):
            rescued[k] = False
        if m >= 3:
            for k in range(m - 1):
                if not (iso[k] and iso[k + 1]):
                    continue
                for side in range(2):
                    if side == 0 and k < m - 2:
                        j, o, at = alive[k], alive[k + 2], k
                    elif side == 1 and k > 0:
                        j, o, at = alive[k + 1], alive[k - 1], k + 1
                    else:
                        continue
                    lag = o - j
                    if -2 <= lag <= 2:
                        v = NEAR if table[lag + 2, min(j, o)] else FAR
                    else:
                        v = pair_test(xy, polar, cov, j, o, kind, threshold, per_metre, m2, limit, cos_incidence)
                        if v == CANNOT_JUDGE:
                            return UNJUDGED, no_alive, no_alive, 0, False
                    if v == NEAR:
                        rescued[at] = True
        any_candidate = False
        for k in range(m):
            if iso[k] and not rescued[k]:
                any_candidate = True
                break
        # The 1st, 3rd, 5th ... of each run of consecutive candidates
        # (preprocess._every_other_in_runs); every isolated point is a
        # candidate when each one rescues another, so that the round removes
        # something.
        parity = 0
        prev_candidate = False
        for k in range(m):
            c = iso[k] and (not rescued[k] or not any_candidate)
            if c:
                parity = parity ^ 1 if prev_candidate else 1
                remove[k] = parity == 1
            else:
                remove[k] = False
            prev_candidate = c
        # Compact the survivors in place (a survivor's new slot is never
        # after its old one) and test the pairs that a removal made
        # neighbours, the earlier point judged first.
        w = 0
        for k in range(m):
            if remove[k]:
                continue
            if w > 0 and remove[k - 1]:
                a, b = alive[w - 1], alive[k]
                for side in range(1 if symmetric else 2):
                    j, o = (a, b) if side == 0 else (b, a)
                    lag = o - j
                    if -2 <= lag <= 2:
                        v = NEAR if table[lag + 2, min(j, o)] else FAR
                    else:
                        v = pair_test(xy, polar, cov, j, o, kind, threshold, per_metre, m2, limit, cos_incidence)
                        if v == CANNOT_JUDGE:
                            return UNJUDGED, no_alive, no_alive, 0, False
                    if side == 0:
                        nxt[w - 1] = v == NEAR
                        prv[w - 1] = v == NEAR
                    else:
                        prv[w - 1] = v == NEAR
            alive[w] = alive[k]
            # The pair k, k+1 keeps its decisions if k+1 survives; if not,
            # the next survivor's fresh pair overwrites them.
            nxt[w] = nxt[k]
            prv[w] = prv[k]
            w += 1
        m = w
        rounds += 1
    if not converged:  # max_rounds ran out: converged if nothing is still isolated (a lone survivor is)
        still = m == 1
        for k in range(m if m >= 2 else 0):
            if (k == m - 1 or not nxt[k]) and (k == 0 or not prv[k - 1]):
                still = True
                break
        converged = not still
    # The removed positions too: the caller's FilterResult names them, and
    # numpy would take a mask and three passes for them.
    kept = np.zeros(n, dtype=np.bool_)
    for k in range(m):
        kept[alive[k]] = True
    removed = np.empty(n - m, dtype=np.intp)
    w = 0
    for p in range(n):
        if not kept[p]:
            removed[w] = p
            w += 1
    return OK, alive[:m].copy(), removed, rounds, converged


@njit
def diagonal_points(r, a, c, s, var_r, var_phi):
    # gaussian.ScanPoints._of_valid_beams after the cosines, sines and range
    # variances (numpy computes those, so that they are its numbers): polar
    # covariances diag(var_r, var_phi), the means, and the Cartesian
    # covariances of gaussian._cartesian_of_diagonal, same products in the
    # same order.
    n = r.size
    xy = np.empty((n, 2))
    cov = np.empty((n, 2, 2))
    polar = np.empty((n, 2))
    pc = np.zeros((n, 2, 2))
    for k in range(n):
        ck, sk, rk, vr = c[k], s[k], r[k], var_r[k]
        rs, rc = rk * sk, rk * ck
        xy[k, 0] = rc
        xy[k, 1] = rs
        ac, as_ = vr * ck, vr * sk
        bs, bc = var_phi * rs, var_phi * rc
        cov[k, 0, 0] = ac * ck + bs * rs
        cov[k, 1, 1] = as_ * sk + bc * rc
        cov[k, 0, 1] = cov[k, 1, 0] = ac * sk - bs * rc
        polar[k, 0] = rk
        polar[k, 1] = a[k]
        pc[k, 0, 0] = vr
        pc[k, 1, 1] = var_phi
    return xy, cov, polar, pc


@njit
def beam_status(status, n_codes):
    # preprocess._range_filter without a tighter interval: the beams per
    # status code, the positions of the valid ones (code 0), and the others'
    # positions grouped by code, codes ascending and positions ascending in
    # each. ok is False for a code outside 0 .. n_codes - 1 (numpy names it).
    n = status.size
    counts = np.zeros(n_codes, dtype=np.intp)
    for k in range(n):
        code = status[k]
        if code < 0 or code >= n_codes:
            return False, counts, np.empty(0, dtype=np.intp), np.empty(0, dtype=np.intp)
        counts[code] += 1
    start = np.empty(n_codes, dtype=np.intp)  # next slot of each code in grouped
    at = 0
    for code in range(1, n_codes):
        start[code] = at
        at += counts[code]
    valid = np.empty(counts[0], dtype=np.intp)
    grouped = np.empty(n - counts[0], dtype=np.intp)
    w = 0
    for k in range(n):
        code = status[k]
        if code == 0:
            valid[w] = k
            w += 1
        else:
            grouped[start[code]] = k
            start[code] += 1
    return True, counts, valid, grouped


#: The kernels by name, as :func:`probseg._compiled.kernels` hands them out.
KERNELS = {"outlier_rounds": outlier_rounds, "diagonal_points": diagonal_points, "beam_status": beam_status}
