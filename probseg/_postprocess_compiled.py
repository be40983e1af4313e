"""Compiled kernels of postprocessing (numba).

:func:`probseg.postprocess.trim_ends` drops a group's end members that do not
lie on the line of the others, one end per group and round, with the group's
moment sums downdated by each trimmed member. Every method runs it on every
scan, two or three times over, and in numpy each round is some twenty small
array calls. The ``trim`` kernel runs the same rounds for one group at a time
(the groups are independent, so the result is the same): the same sums in the
same order, the same leave-one-out statistic of
:func:`probseg.postprocess._end_tests`, written out for one end.

The segments' endpoints (``segment_ends``: each group's extreme members
along its line, projected onto it, §6.4) have a kernel too. Four more pieces
that several stages ask for a few times a scan have kernels: the consistency statistic of
:func:`probseg.postprocess._residual_sums` (each group's residuals about its
TLS line over their variances), the batched TLS fits with covariances of
:func:`probseg.postprocess._fit_many`, the gap test between adjacent
members of :func:`probseg.postprocess._gap_breaks`, and the refit of a union
with its merge test (:func:`probseg.postprocess._merge_ok`) in
:func:`probseg.postprocess.resolve_overlaps`.

Five stages run whole in one call each, since between their numpy rounds
the Python bookkeeping cost more than the arithmetic: the end trim with its
consistency check (``trim_lines``, :func:`probseg.postprocess._trim_lines`),
the rounds of cuts of :func:`probseg.postprocess.split_inconsistent`
(``split_rounds``), the rounds of merges of
:func:`probseg.postprocess.merge_consistent` (``merge_rounds``), the end
refinement of :func:`probseg.postprocess.refine_ends` (``refine_rounds``)
and the merges, cuts and erases of
:func:`probseg.postprocess.resolve_overlaps` (``overlap_rounds``, after
``overlap_order`` has found an overlap at all). The first three took about
a third of the postprocessing of a csail scan; the refinement alone cost
numpy 0.25-0.42 ms a scan and costs the kernel 0.02-0.07 ms; the overlap
rounds of Hough by neighbourship (40-90 a csail scan) cost the Python loop
2.1-3.3 ms a scan and cost the kernel call 0.2-0.27 ms, the lines and events
handed to and from it included.
``tests/test_compiled.py`` compares every kernel with the numpy code, kernel
by kernel and in whole pipelines.

Loading and switching off: :mod:`probseg._compiled`.
"""

from __future__ import annotations

import numba
import numpy as np

from ._compiled import EUCLIDEAN, MAHALANOBIS, OK, UNJUDGED
from .segmenters._hough_compiled import tls

__all__ = ["KERNELS"]

njit = numba.njit(cache=True, nogil=True)
TWO_PI = 2.0 * np.pi


@njit
def end_d2(sums, qx, qy, s0, s1, s2, s3, m2, zero_residual):
    # _end_tests for one end of one group: sums = (n, Σx, Σy, Σxx, Σxy,
    # Σyy, ΣS00, Σ(S01 + S10), ΣS11) about the group's first member.
    n, sx, sy, sxx_o, sxy_o, syy_o, c00, c01, c11 = (sums[0], sums[1], sums[2], sums[3], sums[4],
                                                      sums[5], sums[6], sums[7], sums[8])
    mx, my = sx / n, sy / n
    sxx, sxy, syy = sxx_o - n * mx * mx, sxy_o - n * mx * my, syy_o - n * my * my
    theta = 0.5 * np.arctan2(-2.0 * sxy, -(sxx - syy))
    c, s = np.cos(theta), np.sin(theta)
    v = (c00 * c * c + c01 * c * s + c11 * s * s) / n + m2
    e0, e1 = qx - mx, qy - my
    k = n / (n - 1.0)
    cxx = sxx - k * (e0 * e0)
    cxy = sxy - k * e0 * e1
    cyy = syy - k * (e1 * e1)
    th = 0.5 * np.arctan2(-2.0 * cxy, -(cxx - cyy))
    ce, se = np.cos(th), np.sin(th)
    r0, r1 = e0 * k, e1 * k
    d = r0 * ce + r1 * se
    t = -r0 * se + r1 * ce
    stt = cxx * se * se - 2.0 * cxy * ce * se + cyy * ce * ce
    own = s0 * ce * ce + (s1 + s2) * ce * se + s3 * se * se + m2
    var = own + v * (1.0 / (n - 1.0) + t * t / stt)
    if var > 0:
        return d * d / var
    return 0.0 if abs(d) <= zero_residual else np.inf

@njit
def trim(xy, c4, flat, bounds, limit, m2, max_end_trim, floor, zero_residual):
    # trim_ends' rounds for each group. Returns the kept range (lo, hi) of
    # each group as positions into flat, and the positions trimmed.
    G = bounds.size - 1
    lo = np.empty(G, dtype=np.intp)
    hi = np.empty(G, dtype=np.intp)
    trimmed = np.empty(flat.size, dtype=np.intp)
    n_trimmed = 0
    sums = np.empty(9)
    for g in range(G):
        a, b = bounds[g], bounds[g + 1] - 1
        lo[g], hi[g] = a, b
        x0, y0 = xy[flat[a], 0], xy[flat[a], 1]
        sums[:] = 0.0
        # np.add.reduceat adds the rows in order, from the group's first.
        for q in range(a, b + 1):
            p = flat[q]
            _add_moments(sums, xy[p, 0] - x0, xy[p, 1] - y0)
            sums[6] += c4[p, 0]
            sums[7] += c4[p, 1] + c4[p, 2]
            sums[8] += c4[p, 3]
        budget0 = budget1 = max_end_trim
        while True:
            pl, ph = flat[lo[g]], flat[hi[g]]
            d_lo = end_d2(sums, xy[pl, 0] - x0, xy[pl, 1] - y0, c4[pl, 0], c4[pl, 1], c4[pl, 2], c4[pl, 3],
                          m2, zero_residual)
            d_hi = end_d2(sums, xy[ph, 0] - x0, xy[ph, 1] - y0, c4[ph, 0], c4[ph, 1], c4[ph, 2], c4[ph, 3],
                          m2, zero_residual)
            f_lo = d_lo > limit and budget0 > 0
            f_hi = d_hi > limit and budget1 > 0
            if not (f_lo or f_hi):
                break
            # The worse failing end; a tie goes to the first, as argmax.
            s_lo = d_lo if f_lo else -1.0
            s_hi = d_hi if f_hi else -1.0
            first = s_lo >= s_hi
            at = lo[g] if first else hi[g]
            p = flat[at]
            qx, qy = xy[p, 0] - x0, xy[p, 1] - y0
            sums[0] -= 1.0
            sums[1] -= qx
            sums[2] -= qy
            sums[3] -= qx * qx
            sums[4] -= qx * qy
            sums[5] -= qy * qy
            sums[6] -= c4[p, 0]
            sums[7] -= c4[p, 1] + c4[p, 2]
            sums[8] -= c4[p, 3]
            trimmed[n_trimmed] = at
            n_trimmed += 1
            if first:
                lo[g] += 1
                budget0 -= 1
            else:
                hi[g] -= 1
                budget1 -= 1
            if not (hi[g] - lo[g] + 1 > floor and (budget0 > 0 or budget1 > 0)):
                break
    return lo, hi, trimmed[:n_trimmed]

@njit
def trim_lines(xy, c4, flat, bounds, limit, m2, max_end_trim, floor, zero_residual, check, table, m2_fit, eps):
    # trim_ends' rounds (trim), then, with check, postprocess._trim_lines'
    # consistency test of every group that lost members (split_inconsistent's
    # test, model term m2_fit): a group still bent keeps its ends. Returns the
    # kept range (lo, hi) of each group as positions into flat, and the
    # positions trimmed from the groups that keep their trim.
    lo, hi, at = trim(xy, c4, flat, bounds, limit, m2, max_end_trim, floor, zero_residual)
    G = bounds.size - 1
    if not check or at.size == 0:
        return lo, hi, at
    changed = np.zeros(G, dtype=np.bool_)
    big = 0.0
    for g in range(G):
        if lo[g] != bounds[g] or hi[g] != bounds[g + 1] - 1:
            changed[g] = True
            # The coincidence scale of the trimmed groups laid end to end, as _flatten lays them.
            big = max(big, largest_coordinate(xy, flat[lo[g]:hi[g] + 1]))
    repeat = np.zeros(flat.size, dtype=np.bool_)
    n_kept = 0
    kept = np.empty(at.size, dtype=np.intp)
    for g in range(G):
        if not changed[g]:
            continue
        n = hi[g] - lo[g] + 1
        if n > 2:
            T = span_residual_sum(xy, c4, flat, repeat, lo[g], hi[g] + 1, big, m2_fit, zero_residual, eps)
            r = T / table[max(n - 2, 1)]
            if r != r or r > 1.0:
                lo[g], hi[g] = bounds[g], bounds[g + 1] - 1
                continue
        for q in range(bounds[g], lo[g]):
            kept[n_kept] = q
            n_kept += 1
        for q in range(hi[g] + 1, bounds[g + 1]):
            kept[n_kept] = q
            n_kept += 1
    return lo, hi, kept[:n_kept].copy()


@njit
def corner_offsets(xy, c4, flat, bounds, corner, eps):
    # postprocess._corner_offsets: the normalised distance |d| / sqrt(n^T S n)
    # of each corner point (positions) to the TLS line of its side flat[bounds[k]:bounds[k + 1]]
    # (_tls_lines' formulas; NaN for a side without a line).
    G = bounds.size - 1
    out = np.empty(G)
    big = largest_coordinate(xy, flat)
    tol = 64.0 * eps * big
    for g in range(G):
        n, mx, my, sxx, sxy, syy = group_scatter(xy, flat, bounds[g], bounds[g + 1])
        theta = 0.5 * np.arctan2(-2.0 * sxy, -(sxx - syy))
        c, s = np.cos(theta), np.sin(theta)
        rho = mx * c + my * s
        if 0.5 * (sxx + syy + np.hypot(2.0 * sxy, sxx - syy)) <= n * (tol * tol):
            out[g] = np.nan
            continue
        p = corner[g]
        d = xy[p, 0] * c + xy[p, 1] * s - rho
        var = c4[p, 0] * c * c + (c4[p, 1] + c4[p, 2]) * c * s + c4[p, 3] * s * s
        if var > 0.0:
            out[g] = abs(d) / np.sqrt(var)
        else:  # as numpy divides: x / 0 is inf, 0 / 0 and a negative or NaN variance NaN
            out[g] = np.inf if var == 0.0 and d != 0.0 and d == d else np.nan
    return out


@njit
def largest_coordinate(xy, flat):
    # np.abs(P).max() over all groups' members: the scale of the coincidence tests.
    big = 0.0
    for q in range(flat.size):
        p = flat[q]
        big = max(big, abs(xy[p, 0]), abs(xy[p, 1]))
    return big


@njit
def group_scatter(xy, flat, a, b):
    # n, the mean and the scatter about it of members flat[a:b], summed in
    # order as np.add.reduceat sums them.
    n = float(b - a)
    sx = sy = 0.0
    for q in range(a, b):
        sx += xy[flat[q], 0]
        sy += xy[flat[q], 1]
    mx, my = sx / n, sy / n
    sxx = sxy = syy = 0.0
    for q in range(a, b):
        qx, qy = xy[flat[q], 0] - mx, xy[flat[q], 1] - my
        sxx += qx * qx
        sxy += qx * qy
        syy += qy * qy
    return n, mx, my, sxx, sxy, syy


@njit
def span_residual_sum(xy, c4, flat, repeat, a, b, big, m2, zero_residual, eps):
    # The T of residual_sums for the members flat[a:b] (at least one) less
    # those flagged in ``repeat`` after the first (a corner beam that two
    # joined groups both hold counts once), with the coincidence scale
    # ``big`` of the batch the group is tested in. Sums in member order, as
    # residual_sums sums the members of a concatenated array.
    n = 0.0
    sx = sy = 0.0
    for q in range(a, b):
        if q == a or not repeat[q]:
            n += 1.0
            sx += xy[flat[q], 0]
            sy += xy[flat[q], 1]
    mx, my = sx / n, sy / n
    sxx = sxy = syy = 0.0
    for q in range(a, b):
        if q == a or not repeat[q]:
            qx, qy = xy[flat[q], 0] - mx, xy[flat[q], 1] - my
            sxx += qx * qx
            sxy += qx * qy
            syy += qy * qy
    theta = 0.5 * np.arctan2(-2.0 * sxy, -(sxx - syy))
    c, s = np.cos(theta), np.sin(theta)
    rho = mx * c + my * s
    lam_max = 0.5 * (sxx + syy + np.hypot(2.0 * sxy, sxx - syy))
    tol = 64.0 * eps * big
    if lam_max <= n * (tol * tol):
        return np.inf
    total = 0.0
    for q in range(a, b):
        if q != a and repeat[q]:
            continue
        p = flat[q]
        d = xy[p, 0] * c + xy[p, 1] * s - rho
        var = c4[p, 0] * c * c + (c4[p, 1] + c4[p, 2]) * c * s + c4[p, 3] * s * s + m2
        if var > 0:
            total += d * d / var
        elif not abs(d) <= zero_residual:
            total += np.inf
    return total


@njit
def residual_sums(xy, c4, flat, bounds, m2, zero_residual, eps):
    # _residual_sums: each group's sum of d^2 / (n^T S n + m2) about its
    # TLS line (_tls_lines' formulas); 0 for an empty group, inf for a
    # group without a line (its NaN residuals fail the variance test).
    G = bounds.size - 1
    T = np.zeros(G)
    big = largest_coordinate(xy, flat)
    repeat = np.zeros(flat.size, dtype=np.bool_)
    for g in range(G):
        a, b = bounds[g], bounds[g + 1]
        if b > a:
            T[g] = span_residual_sum(xy, c4, flat, repeat, a, b, big, m2, zero_residual, eps)
    return T


@njit
def tls_fits(xy, c4, flat, bounds, eps):
    # _fit_many's TLS branch: each group's line with its first-order
    # covariance, and whether the batched checks failed (that group is
    # then fitted alone, which raises the single fit's error).
    G = bounds.size - 1
    rho_out = np.empty(G)
    theta_out = np.empty(G)
    C = np.empty((G, 2, 2))
    bad = np.zeros(G, dtype=np.bool_)
    big = largest_coordinate(xy, flat)
    for g in range(G):
        a0, b0 = bounds[g], bounds[g + 1]
        n, mx, my, sxx, sxy, syy = group_scatter(xy, flat, a0, b0)
        a, bb = 2.0 * sxy, sxx - syy
        spread = np.hypot(a, bb)
        lam_max = 0.5 * (sxx + syy + spread)
        tol = 64.0 * eps * big
        is_bad = lam_max <= n * (tol * tol) or spread <= 1e-12 * lam_max
        theta = 0.5 * np.arctan2(-a, -bb)
        c, s = np.cos(theta), np.sin(theta)
        rho = mx * c + my * s
        if rho < 0.0:
            rho, c, s = -rho, -c, -s
            theta = theta + np.pi
        cc, ss, csg = c * c, s * s, c * s
        sum_u = uu = M11 = sua = sdb = suau = sdbu = sddc = 0.0
        for q in range(a0, b0):
            p = flat[q]
            x, y = xy[p, 0], xy[p, 1]
            d = x * c + y * s - rho
            u = y * c - x * s
            s00, s01, s10, s11 = c4[p, 0], c4[p, 1], c4[p, 2], c4[p, 3]
            ak = s00 * cc + (s01 + s10) * csg + s11 * ss
            bk = (s11 - s00) * csg + s01 * cc - s10 * ss
            ck = s00 * ss - (s01 + s10) * csg + s11 * cc
            ua, db = u * ak, d * bk
            sum_u += u
            uu += u * u
            M11 += ak
            sua += ua
            sdb += db
            suau += ua * u
            sdbu += db * u
            sddc += d * d * ck
        sum_dd = 0.5 * (sxx + syy - spread)
        A11, A12, A21, A22 = -n, sum_u, -sum_u, uu - sum_dd
        M12 = sua + sdb
        M22 = suau + 2.0 * sdbu + sddc
        det = A11 * A22 - A12 * A21
        if not abs(det) > 0:
            is_bad = True
            det = 1.0
        i00, i01, i10, i11 = A22 / det, -A12 / det, -A21 / det, A11 / det
        # Ai @ M @ Ai^T, then symmetrised.
        t00 = i00 * M11 + i01 * M12
        t01 = i00 * M12 + i01 * M22
        t10 = i10 * M11 + i11 * M12
        t11 = i10 * M12 + i11 * M22
        p00 = t00 * i00 + t01 * i01
        p01 = t00 * i10 + t01 * i11
        p10 = t10 * i00 + t11 * i01
        p11 = t10 * i10 + t11 * i11
        C[g, 0, 0] = 0.5 * (p00 + p00)
        C[g, 0, 1] = 0.5 * (p01 + p10)
        C[g, 1, 0] = 0.5 * (p10 + p01)
        C[g, 1, 1] = 0.5 * (p11 + p11)
        # theta = pi - mod(pi - theta, 2 pi), numpy's floored mod.
        x = np.pi - theta
        r = np.fmod(x, TWO_PI)
        if r != 0.0:
            if r < 0.0:
                r += TWO_PI
        else:
            r = 0.0
        theta = np.pi - r
        if not (np.isfinite(rho) and np.isfinite(theta)):
            is_bad = True
        rho_out[g], theta_out[g], bad[g] = rho, theta, is_bad
    return rho_out, theta_out, C, bad


@njit
def _consistency_of(T, n, table):
    # _consistency_ratio for one group: T over the chi-square quantile at
    # n - 2 degrees of freedom; 0 for two points, inf where it is NaN.
    if n <= 2:
        return 0.0
    r = T / table[max(n - 2, 1)]
    return np.inf if r != r else r


@njit
def _score_pairs(xy, c4, ranges, bearings, beams, flat, bounds, repeat, lo, hi, own, which, gkind, gthreshold,
                 gper_metre, gm2, glimit, cos_incidence, max_invalid, table, kink_limit, m2, zero_residual, eps):
    # merge_consistent's score(): for each pair (i, i + 1), i in which, the
    # larger of the union's consistency ratio and its junction statistic
    # over kink_limit (inf when the two are not adjacent), and the union's
    # T. Group i is the input groups lo[i] .. hi[i], joined. The
    # coincidence scale is that of all unions of the batch, as
    # _residual_sums sees them laid end to end.
    W = which.size
    ratio = np.full(W, np.inf)
    T_union = np.full(W, np.nan)
    adjacent = np.zeros(W, dtype=np.bool_)
    pair = np.empty(2, dtype=np.intp)
    big = 0.0
    for t in range(W):
        i = which[t]
        a, mid, b = bounds[lo[i]], bounds[lo[i + 1]], bounds[hi[i + 1] + 1]
        last, first = beams[flat[mid - 1]], beams[flat[mid]]
        ok = first >= last and first - last - 1 <= max_invalid
        if ok and first > last:
            pair[0], pair[1] = flat[mid - 1], flat[mid]
            far, gap, status = gap_breaks(xy, c4, ranges, bearings, beams, pair, gkind, gthreshold, gper_metre,
                                          gm2, glimit, cos_incidence, max_invalid)
            if status != OK:
                return ratio, T_union, UNJUDGED
            ok = not (far[0] or gap[0])
        adjacent[t] = ok
        if ok:
            big = max(big, largest_coordinate(xy, flat[a:b]))
    for t in range(W):
        if not adjacent[t]:
            continue
        i = which[t]
        a, b = bounds[lo[i]], bounds[hi[i + 1] + 1]
        T = span_residual_sum(xy, c4, flat, repeat, a, b, big, m2, zero_residual, eps)
        T_union[t] = T
        n = 0
        for q in range(a, b):
            n += q == a or not repeat[q]
        whole = 0.0
        if n > 2:
            whole = T / table[max(n - 2, 1)]
            if whole != whole:
                whole = np.inf
        excess = T - (own[i] + own[i + 1])  # NaN for inf - inf, which np.maximum keeps
        kink = (max(excess, 0.0) if excess == excess else np.nan) / kink_limit
        ratio[t] = np.inf if kink != kink else max(whole, kink)
    return ratio, T_union, OK


@njit
def merge_rounds(xy, c4, ranges, bearings, beams, flat, bounds, own_in, gkind, gthreshold, gper_metre, gm2, glimit,
                 cos_incidence, max_invalid, table, kink_limit, m2, zero_residual, eps):
    # postprocess._merge_consistent on positions: rounds of best-first
    # merges of adjacent groups, after each of which the pairs around the
    # new unions are scored again. A group is always a run of input groups
    # (lo[i] .. hi[i]); a beam two neighbours share counts once (repeat).
    # Returns, for the groups after the merges, the first and last input
    # group of each, their T, the (first, last) positions of the unions in
    # the order they were made, and a status.
    G = bounds.size - 1
    repeat = np.zeros(flat.size, dtype=np.bool_)
    for g in range(1, G):
        repeat[bounds[g]] = flat[bounds[g]] == flat[bounds[g] - 1]
    lo = np.arange(G)
    hi = np.arange(G)
    own = own_in.copy()
    made = np.empty((max(G - 1, 0), 2), dtype=np.intp)
    n_made = 0
    n = G
    which = np.arange(max(n - 1, 0))
    rank_r, rank_T, status = _score_pairs(xy, c4, ranges, bearings, beams, flat, bounds, repeat, lo, hi, own, which,
                                          gkind, gthreshold, gper_metre, gm2, glimit, cos_incidence, max_invalid,
                                          table, kink_limit, m2, zero_residual, eps)
    while status == OK:
        cand = np.flatnonzero(rank_r[:n - 1] <= 1.0)
        if cand.size == 0:
            break
        # sorted((r, i)): a stable sort on r of the candidates, listed by i.
        order = cand[np.argsort(rank_r[cand], kind="mergesort")]
        taken = np.zeros(n, dtype=np.bool_)
        chosen = np.zeros(n - 1, dtype=np.bool_)
        for i in order:
            if not taken[i] and not taken[i + 1]:
                taken[i] = taken[i + 1] = True
                chosen[i] = True
        picked = np.flatnonzero(chosen)
        for k in range(picked.size - 1, -1, -1):  # from the end, so the earlier positions stay valid
            i = picked[k]
            made[n_made, 0], made[n_made, 1] = flat[bounds[lo[i]]], flat[bounds[hi[i + 1] + 1] - 1]
            n_made += 1
            hi[i] = hi[i + 1]
            own[i] = rank_T[i]
            hi[i + 1:n - 1] = hi[i + 2:n].copy()
            lo[i + 1:n - 1] = lo[i + 2:n].copy()
            own[i + 1:n - 1] = own[i + 2:n].copy()
            rank_r[i:n - 2] = rank_r[i + 1:n - 1].copy()
            rank_T[i:n - 2] = rank_T[i + 1:n - 1].copy()
            n -= 1
        # Where each union is now: chosen pairs before it each removed one group.
        near = np.zeros(max(n - 1, 0), dtype=np.bool_)
        for k in range(picked.size):
            at = picked[k] - k
            for j in (at - 1, at):
                if 0 <= j < n - 1:
                    near[j] = True
        which = np.flatnonzero(near)
        r, Tu, status = _score_pairs(xy, c4, ranges, bearings, beams, flat, bounds, repeat, lo, hi, own, which,
                                     gkind, gthreshold, gper_metre, gm2, glimit, cos_incidence, max_invalid, table,
                                     kink_limit, m2, zero_residual, eps)
        rank_r[which] = r
        rank_T[which] = Tu
    return lo[:n].copy(), hi[:n].copy(), own[:n].copy(), made[:n_made].copy(), status


@njit
def two_line_break(xy, pos):
    # postprocess._two_line_break on the points xy[pos] (at least 4): the
    # cut k that minimises the two pieces' TLS residual sums, from running
    # sums of the coordinates about the first point, taken forwards and
    # backwards in the order np.cumsum takes them.
    n = pos.size
    x0, y0 = xy[pos[0], 0], xy[pos[0], 1]
    head = np.zeros((n, 6))
    tail = np.zeros((n, 6))
    acc = np.zeros(6)
    for q in range(n):
        _add_moments(acc, xy[pos[q], 0] - x0, xy[pos[q], 1] - y0)
        head[q] = acc
    acc[:] = 0.0
    for q in range(n - 1, -1, -1):
        _add_moments(acc, xy[pos[q], 0] - x0, xy[pos[q], 1] - y0)
        tail[q] = acc
    best, best_cost = 2, np.inf
    for k in range(2, n - 1):  # pieces [:k] and [k:], each of at least 2 points
        cost = _scatter_min(head[k - 1]) + _scatter_min(tail[k])
        if cost != cost:  # np.argmin stops at the first NaN
            return k
        if cost < best_cost:
            best, best_cost = k, cost
    return best


@njit
def _add_moments(acc, x, y):
    # One point's row (1, x, y, xx, xy, yy) added to the running sums.
    acc[0] += 1.0
    acc[1] += x
    acc[2] += y
    acc[3] += x * x
    acc[4] += x * y
    acc[5] += y * y


@njit
def _scatter_min(c):
    # The smaller eigenvalue of the scatter matrix from the sums (n, Σx, Σy, Σxx, Σxy, Σyy).
    n, sx, sy, sxx, sxy, syy = c[0], c[1], c[2], c[3], c[4], c[5]
    cxx, cxy, cyy = sxx - sx * sx / n, sxy - sx * sy / n, syy - sy * sy / n
    return 0.5 * (cxx + cyy) - np.sqrt(0.25 * (cxx - cyy) ** 2 + cxy * cxy)


@njit
def _ratios(T, bounds, table):
    # _consistency_ratio from the groups' T.
    G = bounds.size - 1
    out = np.zeros(G)
    for g in range(G):
        n = bounds[g + 1] - bounds[g]
        if n > 2:
            r = T[g] / table[max(n - 2, 1)]
            out[g] = np.inf if r != r else r
    return out


@njit
def split_rounds(xy, c4, beams, flat, bounds, min_points, table, m2, zero_residual, eps):
    # postprocess._split_inconsistent on positions: groups whose residual
    # sum fails the consistency test are cut where two lines fit best, and
    # the pieces tested again, round by round, until every piece passes or
    # is too small. Returns the number of failing input groups; the kept
    # groups laid end to end (flat, bounds) in the order of (first, last)
    # beam, their T; the beams ending the first piece of every cut; the
    # positions of the dropped members; the (first, last) positions of the
    # pieces kept.
    T = residual_sums(xy, c4, flat, bounds, m2, zero_residual, eps)
    ratio = _ratios(T, bounds, table)
    G = bounds.size - 1
    n_bad = 0
    for g in range(G):
        n_bad += ratio[g] > 1.0
    empty = np.empty(0, dtype=np.intp)
    if n_bad == 0:
        return 0, flat, bounds, T, empty, empty, np.empty((0, 2), dtype=np.intp)
    # Kept groups as (start, stop) into a buffer; the pieces partition the members, so it never fills.
    buf = np.empty(flat.size, dtype=np.intp)
    used = 0
    starts = np.empty(2 * G + flat.size, dtype=np.intp)
    stops = np.empty_like(starts)
    out_T = np.empty(starts.size)
    n_out = 0
    cuts = np.empty(flat.size, dtype=np.intp)
    n_cuts = 0
    dropped = np.empty(flat.size, dtype=np.intp)
    n_dropped = 0
    made = np.empty((flat.size, 2), dtype=np.intp)
    n_made = 0
    # Each round: the groups that pass are kept, the failing ones cut; the
    # first round's groups are the input, the later ones' the pieces.
    r_flat, r_bounds, r_T, r_ratio = flat, bounds, T, ratio
    first_round = True
    while True:
        fail = np.empty(r_flat.size, dtype=np.intp)
        fail_b = np.zeros(r_bounds.size, dtype=np.intp)
        n_fail = 0
        for g in range(r_bounds.size - 1):
            a, b = r_bounds[g], r_bounds[g + 1]
            if r_ratio[g] > 1.0:
                fail[fail_b[n_fail]:fail_b[n_fail] + b - a] = r_flat[a:b]
                fail_b[n_fail + 1] = fail_b[n_fail] + b - a
                n_fail += 1
                continue
            buf[used:used + b - a] = r_flat[a:b]
            starts[n_out], stops[n_out], out_T[n_out] = used, used + b - a, r_T[g]
            used += b - a
            n_out += 1
            if not first_round:
                made[n_made, 0], made[n_made, 1] = r_flat[a], r_flat[b - 1]
                n_made += 1
        if n_fail == 0:
            break
        pieces = np.empty(fail_b[n_fail], dtype=np.intp)
        piece_b = np.zeros(2 * n_fail + 1, dtype=np.intp)
        n_pieces = 0
        for f in range(n_fail):
            pos = fail[fail_b[f]:fail_b[f + 1]]
            if pos.size < 4:  # no two pieces of two points: not a line at all
                dropped[n_dropped:n_dropped + pos.size] = pos
                n_dropped += pos.size
                continue
            k = two_line_break(xy, pos)
            cuts[n_cuts] = beams[pos[k - 1]]
            n_cuts += 1
            for lo, hi in ((0, k), (k, pos.size)):
                if hi - lo >= min_points:
                    at = piece_b[n_pieces]
                    pieces[at:at + hi - lo] = pos[lo:hi]
                    piece_b[n_pieces + 1] = at + hi - lo
                    n_pieces += 1
                else:
                    dropped[n_dropped:n_dropped + hi - lo] = pos[lo:hi]
                    n_dropped += hi - lo
        if n_pieces == 0:
            break
        r_flat, r_bounds = pieces[:piece_b[n_pieces]], piece_b[:n_pieces + 1]
        r_T = residual_sums(xy, c4, r_flat, r_bounds, m2, zero_residual, eps)
        r_ratio = _ratios(r_T, r_bounds, table)
        first_round = False
    # Sorted by (first beam, last beam), stably, as list.sort sorts them.
    key = np.empty(n_out, dtype=np.int64)
    span = np.int64(beams.max()) + 1 if beams.size else np.int64(1)
    for g in range(n_out):
        key[g] = np.int64(beams[buf[starts[g]]]) * span + np.int64(beams[buf[stops[g] - 1]])
    order = np.argsort(key, kind="mergesort")
    out_b = np.zeros(n_out + 1, dtype=np.intp)
    for j in range(n_out):
        g = order[j]
        out_b[j + 1] = out_b[j] + stops[g] - starts[g]
    out_flat = np.empty(out_b[n_out], dtype=np.intp)
    T_sorted = np.empty(n_out)
    for j in range(n_out):
        g = order[j]
        out_flat[out_b[j]:out_b[j + 1]] = buf[starts[g]:stops[g]]
        T_sorted[j] = out_T[g]
    return n_bad, out_flat, out_b, T_sorted, cuts[:n_cuts].copy(), dropped[:n_dropped].copy(), made[:n_made].copy()


@njit
def _run_beyond(xy, c4, ranges, bearings, beams, e, step, count, gkind, gthreshold, gper_metre, gm2, glimit,
                cos_incidence, max_invalid, out):
    # postprocess._beyond for one end position e: up to count positions that
    # follow it step apart, as far as the gap test lets the scan continue
    # (each pair tested in beam order). Fills out, returns how many, or -1
    # for a pair the gap test cannot judge.
    N = xy.shape[0]
    pair = np.empty(2, dtype=np.intp)
    prev = e
    m = 0
    for j in range(1, count + 1):
        q = e + step * j
        if q < 0 or q >= N:
            break
        pair[0], pair[1] = (prev, q) if step > 0 else (q, prev)
        far, gap, status = gap_breaks(xy, c4, ranges, bearings, beams, pair, gkind, gthreshold, gper_metre, gm2,
                                      glimit, cos_incidence, max_invalid)
        if status != OK:
            return -1
        if far[0] or gap[0]:
            break
        out[m] = q
        m += 1
        prev = q
    return m


@njit
def refine_rounds(xy, c4, ranges, bearings, beams, flat, bounds, min_points, max_end_trim, gkind, gthreshold,
                  gper_metre, gm2, glimit, cos_incidence, max_invalid, limit, m2, zero_residual, eps):
    # postprocess._refine_ends on positions: the last ends of all groups,
    # then the first ends, each moved to the maximum likelihood boundary
    # with the points beyond where the run is not one line. Returns each
    # group's kept range [lo, hi) into flat, the positions removed (in the
    # order the ends moved, end by end), the number of ends moved and a status.
    G = bounds.size - 1
    lo = bounds[:-1].copy()
    hi = bounds[1:].copy()
    removed = np.empty(flat.size, dtype=np.intp)
    n_removed = 0
    n_moved = 0
    beyond = np.empty(min_points, dtype=np.intp)
    for step in (1, -1):
        # The candidate pieces of every case of this step are tested in one
        # batch in numpy, whose coincidence scale is that of all of them.
        n_cases = 0
        case_g = np.empty(G, dtype=np.intp)
        case_o = np.empty((G, min_points), dtype=np.intp)
        case_m = np.empty(G, dtype=np.intp)
        big = 0.0
        for g in range(G):
            n = hi[g] - lo[g]
            if n <= min_points:
                continue
            e = flat[hi[g] - 1] if step > 0 else flat[lo[g]]
            m = _run_beyond(xy, c4, ranges, bearings, beams, e, step, min_points, gkind, gthreshold, gper_metre,
                            gm2, glimit, cos_incidence, max_invalid, beyond)
            if m < 0:
                return lo, hi, removed[:0].copy(), 0, UNJUDGED
            if m < 3:  # the line beyond needs a residual: two points fit any line
                continue
            case_g[n_cases] = g
            case_o[n_cases, :m] = beyond[:m]
            case_m[n_cases] = m
            n_cases += 1
            for q in range(lo[g], hi[g]):
                p = flat[q]
                big = max(big, abs(xy[p, 0]), abs(xy[p, 1]))
            for j in range(m):
                p = beyond[j]
                big = max(big, abs(xy[p, 0]), abs(xy[p, 1]))
        for c in range(n_cases):
            g, m = case_g[c], case_m[c]
            n = hi[g] - lo[g]
            kmax = min(max_end_trim, n - min_points)
            # The members towards the end, then the points beyond: the order
            # numpy concatenates (and sums) them in.
            seq = np.empty(n + m, dtype=np.intp)
            for j in range(n):
                seq[j] = flat[lo[g] + j] if step > 0 else flat[hi[g] - 1 - j]
            seq[n:] = case_o[c, :m]
            repeat = np.zeros(n + m, dtype=np.bool_)
            two = np.empty(kmax + 1)
            for k in range(kmax + 1):
                head = span_residual_sum(xy, c4, seq, repeat, 0, n - k, big, m2, zero_residual, eps)
                rest = span_residual_sum(xy, c4, seq, repeat, n - k, n + m, big, m2, zero_residual, eps)
                two[k] = head + rest
            whole = span_residual_sum(xy, c4, seq, repeat, 0, n + m, big, m2, zero_residual, eps)
            # np.argmin: the first NaN, else the first of equal minima (the end as it is wins a tie).
            k = 0
            for j in range(kmax + 1):
                if two[j] != two[j]:
                    k = j
                    break
                if two[j] < two[k]:
                    k = j
            if k == 0 or not two[k] < two[0] or not whole - two[k] > limit:
                continue
            if step > 0:
                removed[n_removed:n_removed + k] = flat[hi[g] - k:hi[g]]
                hi[g] -= k
            else:
                removed[n_removed:n_removed + k] = flat[lo[g]:lo[g] + k]
                lo[g] += k
            n_removed += k
            n_moved += 1
    return lo, hi, removed[:n_removed].copy(), n_moved, OK


@njit
def segment_ends(xy, beams, flat, bounds, c, s, rho, extreme):
    # postprocess._endpoints: each group's end members (with extreme, the
    # first of the smallest and the last of the largest position along the
    # line, as a stable sort by that position gives them; else its first and
    # last member), the one earlier in beam order first, projected onto the
    # group's line (normal (c, s), offset rho).
    G = bounds.size - 1
    first = np.empty((G, 2))
    last = np.empty((G, 2))
    for g in range(G):
        a, b = bounds[g], bounds[g + 1]
        lo, hi = a, b - 1
        if extreme:
            dx, dy = -s[g], c[g]
            t_lo = t_hi = xy[flat[a], 0] * dx + xy[flat[a], 1] * dy
            hi = a
            for q in range(a + 1, b):
                t = xy[flat[q], 0] * dx + xy[flat[q], 1] * dy
                if t < t_lo:
                    lo, t_lo = q, t
                if t >= t_hi:
                    hi, t_hi = q, t
        p, r = flat[lo], flat[hi]
        if beams[p] > beams[r]:
            p, r = r, p
        for out, m in ((first, p), (last, r)):
            x, y = xy[m, 0], xy[m, 1]
            d = x * c[g] + y * s[g] - rho[g]
            out[g, 0] = x - d * c[g]
            out[g, 1] = y - d * s[g]
    return first, last


@njit
def gap_breaks(xy, c4, ranges, bearings, beams, pos, kind, threshold, per_metre, m2, limit, cos_incidence,
               max_invalid):
    # postprocess._gap_breaks: for each pair of adjacent members, a distance
    # break (far) and an index-gap break (gap, only where the distance
    # passed). Euclidean: |difference| against threshold + per_metre * mean
    # range. Mahalanobis: the difference shortened by the spacing a surface at
    # the steepest incidence allows (preprocess.spacing_excess), chi-square
    # with 2 degrees of freedom on the two points' summed covariances.
    m = pos.size - 1 if pos.size else 0
    far = np.zeros(m, dtype=np.bool_)
    gap = np.zeros(m, dtype=np.bool_)
    for k in range(m):
        a, b = pos[k], pos[k + 1]
        d0, d1 = xy[b, 0] - xy[a, 0], xy[b, 1] - xy[a, 1]
        ra, rb = ranges[a], ranges[b]
        if kind == EUCLIDEAN:
            norm = np.sqrt(d0 * d0 + d1 * d1)
            if norm != norm:
                return far, gap, UNJUDGED
            lim = threshold + per_metre * (0.5 * (ra + rb)) if per_metre != 0.0 else threshold
            near = norm <= lim
        else:
            spacing = 0.5 * (ra + rb) * abs(bearings[b] - bearings[a]) / cos_incidence
            length = np.hypot(d0, d1)
            keep = 1.0 - spacing / length if length > spacing else 0.0
            e0, e1 = d0 * keep, d1 * keep
            sa = c4[a, 0] + c4[b, 0] + m2
            sb = c4[a, 1] + c4[b, 1]
            sb2 = c4[a, 2] + c4[b, 2]
            sc = c4[a, 3] + c4[b, 3] + m2
            det = sa * sc - sb * sb
            if not (np.isfinite(e0) and np.isfinite(e1) and np.isfinite(det) and det > 0.0 and sa > 0.0
                    and sb == sb2):
                return far, gap, UNJUDGED
            q = (sc * (e0 * e0) - 2.0 * sb * e0 * e1 + sa * (e1 * e1)) / det
            near = q <= limit
        far[k] = not near
        gap[k] = near and beams[b] - beams[a] - 1 > max_invalid
    return far, gap, OK


@njit
def union_test(x, y, c4, ranges, pos, kind, threshold, per_metre, m2, limit, eps):
    # resolve_overlaps' merge candidate: the TLS refit of the union
    # (fitting._tls, as its trusted refit) and postprocess._merge_ok, every
    # member against the merged line at the gate's joint level (limit).
    # Returns (ok, rho, theta, P11, P12, P22, mergeable); ok as tls: 0 where
    # the fit raises FitError, -1 for a non-finite line, -2 for a member the
    # gate cannot judge.
    m = pos.size
    ok, rho, theta, p11, p12, p22 = tls(x, y, c4, pos, m, eps) if m >= 2 else (0, 0.0, 0.0, 0.0, 0.0, 0.0)
    if ok != 1:
        return ok, rho, theta, p11, p12, p22, False
    c, s = np.cos(theta), np.sin(theta)
    mergeable = True
    for q in range(m):
        i = pos[q]
        d = x[i] * c + y[i] * s - rho
        if kind == EUCLIDEAN:
            if d != d:
                return -2, rho, theta, p11, p12, p22, False
            lim = threshold + per_metre * ranges[i] if per_metre != 0.0 else threshold
            if not abs(d) <= lim:
                mergeable = False
        else:
            var = c4[i, 0] * (c * c) + c4[i, 1] * (2.0 * c * s) + c4[i, 3] * (s * s)
            h1 = y[i] * c - x[i] * s
            var += (p22 * h1 - 2.0 * p12) * h1 + p11
            vm = var + m2
            if not (np.isfinite(d) and np.isfinite(vm) and vm > 0.0):
                return -2, rho, theta, p11, p12, p22, False
            if not d * d / vm <= limit:
                mergeable = False
    return 1, rho, theta, p11, p12, p22, mergeable


# -- resolve_overlaps ---------------------------------------------------------------------------------------------

@njit
def _grow(a, need):
    # a, or a copy at least twice as long when it holds fewer than need entries.
    if a.shape[0] >= need:
        return a
    b = np.empty(max(need, 2 * a.shape[0]), dtype=a.dtype)
    b[:a.shape[0]] = a
    return b


@njit
def _grow_rows(a, need):
    # _grow for the rows of a 2-d array.
    if a.shape[0] >= need:
        return a
    b = np.empty((max(need, 2 * a.shape[0]), a.shape[1]), dtype=a.dtype)
    b[:a.shape[0]] = a
    return b


@njit
def _key_order(first, last):
    # The order sorted() gives the (first, last) keys: lexicographic and stable.
    n = first.size
    if n == 0:
        return np.empty(0, dtype=np.intp)
    lo = min(first.min(), last.min())
    span = np.int64(max(first.max(), last.max()) - lo + 1)
    key = np.empty(n, dtype=np.int64)
    for g in range(n):
        key[g] = (np.int64(first[g]) - lo) * span + (np.int64(last[g]) - lo)
    return np.argsort(key, kind="mergesort")


@njit
def _first_overlap(first, last, n):
    # postprocess._first_overlap on the first n sorted keys; (-1, -1) when no pair overlaps.
    for i in range(n - 1):
        last_i = last[i]
        for j in range(i + 1, n):
            if first[j] >= last_i:
                break
            if min(last_i, last[j]) - first[j] >= 1:
                return i, j
    return -1, -1


@njit
def overlap_order(beams, sizes):
    # The start of resolve_overlaps for the groups laid end to end in beams
    # (sizes: their member counts): their bounds, their order by (first,
    # last) beam, and whether two of them overlap (1), none does (0) or a
    # group is empty (-1), so that the caller gathers the lines only when
    # there is something to resolve.
    G = sizes.size
    bounds = np.zeros(G + 1, dtype=np.intp)
    for g in range(G):
        if sizes[g] == 0:
            return bounds, np.empty(0, dtype=np.intp), -1
        bounds[g + 1] = bounds[g] + sizes[g]
    first = np.empty(G, dtype=np.int64)
    last = np.empty(G, dtype=np.int64)
    for g in range(G):
        first[g], last[g] = beams[bounds[g]], beams[bounds[g + 1] - 1]
    order = _key_order(first, last)
    i, _ = _first_overlap(first[order], last[order], G)
    return bounds, order, 1 if i >= 0 else 0


@njit
def _union(a, b, out):
    # np.union1d of two increasing position arrays, written to out; returns the count.
    i = j = m = 0
    while i < a.size and j < b.size:
        if a[i] < b[j]:
            out[m] = a[i]
            i += 1
        elif b[j] < a[i]:
            out[m] = b[j]
            j += 1
        else:
            out[m] = a[i]
            i += 1
            j += 1
        m += 1
    for k in range(i, a.size):
        out[m] = a[k]
        m += 1
    for k in range(j, b.size):
        out[m] = b[k]
        m += 1
    return m


@njit
def _setdiff_into(a, b, out, n):
    # np.setdiff1d of two increasing position arrays, appended to out from
    # entry n; returns the new count.
    j = 0
    for k in range(a.size):
        while j < b.size and b[j] < a[k]:
            j += 1
        if j == b.size or b[j] != a[k]:
            out[n] = a[k]
            n += 1
    return n


@njit
def _normalised_square(x, y, c4, p, line, c, s, kind):
    # postprocess._normalised_squares for member p and line (rho, theta,
    # P11, P12, P22) with (c, s) = (cos, sin) theta: d^2, over the eq. 46
    # variance for a variance gate; -1 where that variance is not positive.
    d = x[p] * c + y[p] * s - line[0]
    if kind == EUCLIDEAN:
        return d * d
    var = c4[p, 0] * (c * c) + c4[p, 1] * (2.0 * c * s) + c4[p, 3] * (s * s)
    h1 = y[p] * c - x[p] * s
    var += (line[4] * h1 - 2.0 * line[3]) * h1 + line[2]
    if not var > 0.0:
        return -1.0
    return d * d / var


@njit
def _prefix_squares(x, y, c4, pos, a, b, line, kind):
    # np.concatenate(([0.0], np.cumsum(squares))) of members pos[a:b], and
    # False where the gate cannot judge one of them. np.cumsum adds in order.
    out = np.zeros(b - a + 1)
    c, s = np.cos(line[1]), np.sin(line[1])
    for k in range(b - a):
        v = _normalised_square(x, y, c4, pos[a + k], line, c, s, kind)
        if v < 0.0:
            return False, out
        out[k + 1] = v if k == 0 else out[k] + v
    return True, out


@njit
def _run(pos, beams, lo, hi):
    # The members of increasing positions pos whose beams lie in [lo, hi]: the slice [a, b).
    a = 0
    while a < pos.size and beams[pos[a]] < lo:
        a += 1
    b = a
    while b < pos.size and beams[pos[b]] <= hi:
        b += 1
    return a, b


@njit
def _best_split(x, y, c4, beams, pa, pb, line_a, line_b, min_points, kind):
    # postprocess._best_split for partly overlapping groups pa and pb (pa
    # starts first): (status, found, s). The candidates are the beam before
    # the overlap and the beams of its members, in order; the first of the
    # fewest lost points, then of the smallest cost (NaN last), wins, as
    # the first of np.lexsort's order.
    lo, hi = beams[pb[0]], beams[pa[pa.size - 1]]
    a0, a1 = _run(pa, beams, lo, hi)
    b0, b1 = _run(pb, beams, lo, hi)
    na_in, nb_in = a1 - a0, b1 - b0
    ok_a, ra = _prefix_squares(x, y, c4, pa, a0, a1, line_a, kind)
    ok_b, rb = _prefix_squares(x, y, c4, pb, b0, b1, line_b, kind)
    if not (ok_a and ok_b):
        return UNJUDGED, False, np.int64(0)
    total = 0
    ua = ub = 0
    while ua < na_in or ub < nb_in:  # the size of the overlap's union
        if ub == nb_in or (ua < na_in and pa[a0 + ua] < pb[b0 + ub]):
            ua += 1
        elif ua == na_in or pb[b0 + ub] < pa[a0 + ua]:
            ub += 1
        else:
            ua += 1
            ub += 1
        total += 1
    best_lost, best_cost, best_s = -1, 0.0, 0
    ua = ub = ia = ib = 0
    for k in range(total + 1):
        if k == 0:
            cand = lo - 1
        elif ub == nb_in or (ua < na_in and pa[a0 + ua] <= pb[b0 + ub]):
            p = pa[a0 + ua]
            if ub < nb_in and pb[b0 + ub] == p:
                ub += 1
            ua += 1
            cand = beams[p]
        else:
            cand = beams[pb[b0 + ub]]
            ub += 1
        while ia < na_in and beams[pa[a0 + ia]] <= cand:
            ia += 1
        while ib < nb_in and beams[pb[b0 + ib]] <= cand:
            ib += 1
        na, nb = ia, nb_in - ib
        if pa.size - na_in + na < min_points or pb.size - nb_in + nb < min_points:
            continue
        lost = total - na - nb
        cost = ra[na] + (rb[nb_in] - rb[nb_in - nb])
        if (best_lost < 0 or lost < best_lost
                or (lost == best_lost and (cost < best_cost or (cost == cost and best_cost != best_cost)))):
            best_lost, best_cost, best_s = lost, cost, cand
    return OK, best_lost >= 0, best_s


@njit
def _new_group(pool, rec_i, rec_f, counts, members, rho, theta, p11, p12, p22):
    # Stores a refitted group (origin -1): its members in the pool, its line
    # in rec_f. counts holds the pool's and the records' sizes. Returns the
    # arrays (grown where needed) and the group's id.
    n_pool, g = counts[0], counts[1]
    m = members.size
    pool = _grow(pool, n_pool + m)
    pool[n_pool:n_pool + m] = members
    rec_i = _grow_rows(rec_i, g + 1)
    rec_f = _grow_rows(rec_f, g + 1)
    rec_i[g, 0], rec_i[g, 1], rec_i[g, 2] = n_pool, m, -1
    rec_f[g, 0], rec_f[g, 1], rec_f[g, 2], rec_f[g, 3], rec_f[g, 4] = rho, theta, p11, p12, p22
    counts[0] += m
    counts[1] += 1
    return pool, rec_i, rec_f, g


@njit
def _memo_find(memo_i, memo_pool, n_memo, u, total):
    # The entry of the union tested before with members u (sum total), or -1.
    m = u.size
    for e in range(n_memo):
        if memo_i[e, 1] != m or memo_i[e, 2] != total:
            continue
        a = memo_i[e, 0]
        same = True
        for q in range(m):
            if memo_pool[a + q] != u[q]:
                same = False
                break
        if same:
            return e
    return -1


@njit
def _memo_store(memo_i, memo_f, memo_pool, n_memo, u, total, rho, theta, p11, p12, p22, mergeable):
    # Keeps union u's refit and verdict as entry n_memo; returns the arrays, grown where needed.
    a = memo_i[n_memo - 1, 0] + memo_i[n_memo - 1, 1] if n_memo else 0
    m = u.size
    memo_pool = _grow(memo_pool, a + m)
    memo_pool[a:a + m] = u
    memo_i = _grow_rows(memo_i, n_memo + 1)
    memo_f = _grow_rows(memo_f, n_memo + 1)
    memo_i[n_memo, 0], memo_i[n_memo, 1], memo_i[n_memo, 2], memo_i[n_memo, 3] = a, m, total, 1 if mergeable else 0
    memo_f[n_memo, 0], memo_f[n_memo, 1], memo_f[n_memo, 2], memo_f[n_memo, 3], memo_f[n_memo, 4] = (
        rho, theta, p11, p12, p22)
    return memo_i, memo_f, memo_pool


@njit
def _insert(act, kf, kl, n, g, first, last):
    # Group g into the first n sorted keys after the equal ones (bisect.bisect_right); returns the grown arrays.
    lo, hi = 0, n
    while lo < hi:
        mid = (lo + hi) // 2
        if first < kf[mid] or (first == kf[mid] and last < kl[mid]):
            hi = mid
        else:
            lo = mid + 1
    act, kf, kl = _grow(act, n + 1), _grow(kf, n + 1), _grow(kl, n + 1)
    for k in range(n, lo, -1):
        act[k], kf[k], kl[k] = act[k - 1], kf[k - 1], kl[k - 1]
    act[lo], kf[lo], kl[lo] = g, first, last
    return act, kf, kl


@njit
def _remove(act, kf, kl, n, at):
    # Removes entry at from the first n sorted keys (and their groups).
    for k in range(at, n - 1):
        act[k], kf[k], kl[k] = act[k + 1], kf[k + 1], kl[k + 1]


@njit
def _located(beams, group_beams, bounds):
    # ScanPoints.positions_of for the groups laid end to end, and whether
    # every beam was found and every group increases (else the numpy path
    # runs: it raises for a missing beam, and its set operations treat
    # repeated or unsorted members in their own way).
    pos = np.searchsorted(beams, group_beams)
    ok = True
    for q in range(pos.size):
        if pos[q] >= beams.size or beams[pos[q]] != group_beams[q]:
            pos[q] = 0
            ok = False
    for g in range(bounds.size - 1):
        for q in range(bounds[g] + 1, bounds[g + 1]):
            if pos[q] <= pos[q - 1]:
                ok = False
    return ok, pos


@njit
def _union_verdict(x, y, xy, c4, ranges, bearings, beams, u, mkind, mthreshold, mper_metre, mm2, limits, gkind,
                   gthreshold, gper_metre, gm2, glimit, cos_incidence, max_invalid, eps):
    # The merge test of union u: its TLS refit, every member against the
    # merged line at the joint level of u.size points (union_test), then no
    # gap (gap_breaks), tested only for a union the gate accepts, as the
    # numpy loop does with the kernels on. Returns (ok, rho, theta, P11, P12,
    # P22, mergeable); ok False where the fit would raise or a test cannot judge.
    limit = limits[u.size] if mkind == MAHALANOBIS else 0.0
    ok, rho, theta, p11, p12, p22, mergeable = union_test(x, y, c4, ranges, u, mkind, mthreshold, mper_metre, mm2,
                                                          limit, eps)
    if ok != 1:
        return False, rho, theta, p11, p12, p22, False
    if mergeable:
        far, gap, st = gap_breaks(xy, c4, ranges, bearings, beams, u, gkind, gthreshold, gper_metre, gm2, glimit,
                                  cos_incidence, max_invalid)
        if st != OK:
            return False, rho, theta, p11, p12, p22, False
        for k in range(u.size - 1):
            if far[k] or gap[k]:
                mergeable = False
                break
    return True, rho, theta, p11, p12, p22, mergeable


@njit
def _refit_into(x, y, c4, members, eps, pool, rec_i, rec_f, counts, replacement, n_rep):
    # The TLS refit of members as a new group (_new_group), the resolution's
    # replacement number n_rep; returns the count of replacements after it.
    # ok False (nothing recorded) where _tls_trusted would raise.
    ok, rho, theta, p11, p12, p22 = tls(x, y, c4, members, members.size, eps)
    if ok != 1:
        return False, pool, rec_i, rec_f, n_rep
    pool, rec_i, rec_f, g = _new_group(pool, rec_i, rec_f, counts, members, rho, theta, p11, p12, p22)
    replacement[n_rep] = g
    return True, pool, rec_i, rec_f, n_rep + 1


@njit
def _division_lost(u, keep_a, keep_b, beams, s, removed, n):
    # np.setdiff1d(union, keep_a + keep_b) for a division after beam s: a
    # member up to s is kept when A keeps it, one after s when B does.
    # Appended to removed from entry n; returns the new count.
    ia = ib = 0
    for q in range(u.size):
        p = u[q]
        if beams[p] <= s:
            while ia < keep_a.size and keep_a[ia] < p:
                ia += 1
            held = ia < keep_a.size and keep_a[ia] == p
        else:
            while ib < keep_b.size and keep_b[ib] < p:
                ib += 1
            held = ib < keep_b.size and keep_b[ib] == p
        if not held:
            removed[n] = p
            n += 1
    return n


@njit
def _members(pool, rec_i, g):
    # The positions of group g's members.
    return pool[rec_i[g, 0]:rec_i[g, 0] + rec_i[g, 1]]


@njit
def _overlap_result(pool, rec_i, rec_f, act, n_act, pos, N, any_event):
    # The groups left, in order (members laid end to end, bounds, input
    # origin, lines), and the positions of the input groups' members that
    # none of them holds (np.setdiff1d of before and after; none without an
    # event). N: the number of points.
    bounds = np.zeros(n_act + 1, dtype=np.intp)
    for k in range(n_act):
        bounds[k + 1] = bounds[k] + rec_i[act[k], 1]
    out = np.empty(bounds[n_act], dtype=np.intp)
    origin = np.empty(n_act, dtype=np.int64)
    lines = np.empty((n_act, 5))
    held = np.zeros(N, dtype=np.bool_)
    for k in range(n_act):
        members = _members(pool, rec_i, act[k])
        out[bounds[k]:bounds[k + 1]] = members
        for q in range(members.size):
            held[members[q]] = True
        origin[k] = rec_i[act[k], 2]
        lines[k] = rec_f[act[k]]
    gone = np.zeros(N, dtype=np.bool_)
    if any_event:
        for q in range(pos.size):
            gone[pos[q]] = not held[pos[q]]
    return out, bounds, origin, lines, np.flatnonzero(gone)


@njit
def overlap_rounds(xy, c4, ranges, bearings, beams, group_beams, bounds, rho_theta, line_cov, mkind, mthreshold,
                   mper_metre, mm2, limits, gkind, gthreshold, gper_metre, gm2, glimit, cos_incidence, max_invalid,
                   min_points, max_rounds, eps):
    # postprocess.resolve_overlaps on positions, for the input groups
    # group_beams[bounds[g]:bounds[g + 1]] (none empty) with their lines
    # (rho_theta, line_cov), the merge gate (mkind ...; limits[n]: the
    # joint chi-square level of n points) and the gap gate (gkind ...).
    # Each round resolves the first overlapping pair as the numpy loop does:
    # merge (_union_verdict), else cut (the outer group's members inside the
    # inner one's range, its rest split at gaps; or the division of
    # _best_split), else erase. A group keeps its record (members, line,
    # input group) until a resolution replaces it; refits are TLS (tls).
    # Returns the status (UNJUDGED where a fit would raise or a test cannot
    # judge: the numpy path then runs), whether the rounds settled within
    # max_rounds, _overlap_result's groups left and removed positions, and
    # the events: rows (action code: 0 merge, 1 cut inside, 2 division, 3
    # erase; the two keys; the cut or erased range, or the division's beam)
    # with the positions each removed laid end to end.
    x = xy[:, 0].copy()
    y = xy[:, 1].copy()
    N = xy.shape[0]
    G = bounds.size - 1
    located, pos = _located(beams, group_beams, bounds)
    status = OK if located else UNJUDGED
    # Group g's members are pool[rec_i[g, 0]:rec_i[g, 0] + rec_i[g, 1]], rec_i[g, 2] is its input group
    # (-1 for a refit) and rec_f[g] its line (rho, theta, P11, P12, P22); counts: the pool's size, the records'.
    pool = np.empty(2 * pos.size + 64, dtype=np.int64)
    pool[:pos.size] = pos
    rec_i = np.empty((2 * G + 16, 3), dtype=np.int64)
    rec_f = np.empty((2 * G + 16, 5))
    first = np.empty(G, dtype=np.int64)
    last = np.empty(G, dtype=np.int64)
    for g in range(G):
        rec_i[g, 0], rec_i[g, 1], rec_i[g, 2] = bounds[g], bounds[g + 1] - bounds[g], g
        rec_f[g, 0], rec_f[g, 1] = rho_theta[g, 0], rho_theta[g, 1]
        rec_f[g, 2], rec_f[g, 3], rec_f[g, 4] = line_cov[g, 0, 0], line_cov[g, 0, 1], line_cov[g, 1, 1]
        first[g], last[g] = beams[pos[bounds[g]]], beams[pos[bounds[g + 1] - 1]]
    counts = np.array([pos.size, G], dtype=np.int64)
    # The groups in play, sorted by key, the keys beside them.
    order = _key_order(first, last)
    act = np.empty(G + 16, dtype=np.int64)
    kf = np.empty(G + 16, dtype=np.int64)
    kl = np.empty(G + 16, dtype=np.int64)
    for k in range(G):
        act[k], kf[k], kl[k] = order[k], first[order[k]], last[order[k]]
    n_act = G
    events = np.empty((64, 7), dtype=np.int64)
    ev_b = np.zeros(65, dtype=np.int64)
    n_ev = 0
    removed = np.empty(64, dtype=np.int64)
    n_rem = 0
    union = np.empty(N, dtype=np.int64)
    rest = np.empty(N, dtype=np.int64)
    replacement = np.empty(N + 2, dtype=np.int64)
    # The unions tested, with their sums, verdicts and lines (the numpy loop's merge_tests): Hough by
    # neighbourship's copies of one wall make the same union again and again.
    memo_i = np.empty((64, 4), dtype=np.int64)
    memo_f = np.empty((64, 5))
    memo_pool = np.empty(4 * N + 64, dtype=np.int64)
    n_memo = 0
    settled = True
    rounds = 0
    while status == OK and n_act >= 2:
        i, j = _first_overlap(kf, kl, n_act)
        if i < 0:
            break
        if rounds == max_rounds:
            settled = False
            break
        rounds += 1
        A, B = act[i], act[j]  # A starts first (or at the same beam and ends first)
        pa, pb = _members(pool, rec_i, A), _members(pool, rec_i, B)
        m = _union(pa, pb, union)
        u = union[:m]
        total = 0
        for q in range(m):
            total += u[q]
        seen = _memo_find(memo_i, memo_pool, n_memo, u, total)
        if seen >= 0:
            rho, theta, p11, p12, p22 = (memo_f[seen, 0], memo_f[seen, 1], memo_f[seen, 2], memo_f[seen, 3],
                                         memo_f[seen, 4])
            mergeable = memo_i[seen, 3] == 1
        else:
            ok, rho, theta, p11, p12, p22, mergeable = _union_verdict(
                x, y, xy, c4, ranges, bearings, beams, u, mkind, mthreshold, mper_metre, mm2, limits, gkind,
                gthreshold, gper_metre, gm2, glimit, cos_incidence, max_invalid, eps)
            if not ok:
                status = UNJUDGED
                break
            memo_i, memo_f, memo_pool = _memo_store(memo_i, memo_f, memo_pool, n_memo, u, total, rho, theta, p11,
                                                    p12, p22, mergeable)
            n_memo += 1
        events = _grow_rows(events, n_ev + 1)
        ev_b = _grow(ev_b, n_ev + 2)
        events[n_ev, 1], events[n_ev, 2], events[n_ev, 3], events[n_ev, 4] = kf[i], kl[i], kf[j], kl[j]
        events[n_ev, 5] = events[n_ev, 6] = 0
        removed = _grow(removed, n_rem + m)  # every resolution removes members of the union only
        n_rep = 0
        if mergeable:
            pool, rec_i, rec_f, replacement[0] = _new_group(pool, rec_i, rec_f, counts, u, rho, theta, p11, p12,
                                                            p22)
            n_rep = 1
            events[n_ev, 0] = 0
        elif kl[i] >= kl[j] or kf[i] == kf[j]:  # one range inside the other
            outer, inner = (A, B) if kl[i] >= kl[j] else (B, A)
            po, pi = _members(pool, rec_i, outer), _members(pool, rec_i, inner)
            p0, q0 = _run(po, beams, beams[pi[0]], beams[pi[pi.size - 1]])
            n_rest = po.size - (q0 - p0)
            if q0 > p0 and n_rest >= min_points:
                # The inner group stays; the outer's rest, split at gaps, is refitted or, when small, dropped.
                replacement[0] = inner
                n_rep = 1
                n_rem = _setdiff_into(po[p0:q0], pi, removed, n_rem)
                rest[:p0] = po[:p0]
                rest[p0:n_rest] = po[q0:]
                far, gap, st = gap_breaks(xy, c4, ranges, bearings, beams, rest[:n_rest], gkind, gthreshold,
                                          gper_metre, gm2, glimit, cos_incidence, max_invalid)
                if st != OK:
                    status = UNJUDGED
                    break
                start = 0
                for k in range(n_rest):
                    if k < n_rest - 1 and not (far[k] or gap[k]):
                        continue
                    piece = rest[start:k + 1].copy()
                    start = k + 1
                    if piece.size < min_points:
                        removed[n_rem:n_rem + piece.size] = piece
                        n_rem += piece.size
                        continue
                    ok, pool, rec_i, rec_f, n_rep = _refit_into(x, y, c4, piece, eps, pool, rec_i, rec_f, counts,
                                                                replacement, n_rep)
                    if not ok:
                        status = UNJUDGED
                        break
                if status != OK:
                    break
                events[n_ev, 0] = 1
                events[n_ev, 5], events[n_ev, 6] = beams[po[0]], beams[po[po.size - 1]]
        else:
            st, found, s = _best_split(x, y, c4, beams, pa, pb, rec_f[A], rec_f[B], min_points, mkind)
            if st != OK:
                status = UNJUDGED
                break
            if found:
                # A keeps its members up to beam s, B those after it (_run's start: the first member past s).
                ka, _ = _run(pa, beams, s + 1, s + 1)
                kb, _ = _run(pb, beams, s + 1, s + 1)
                keep_a, keep_b = pa[:ka].copy(), pb[kb:].copy()
                n_rem = _division_lost(u, keep_a, keep_b, beams, s, removed, n_rem)
                for piece in (keep_a, keep_b):
                    ok, pool, rec_i, rec_f, n_rep = _refit_into(x, y, c4, piece, eps, pool, rec_i, rec_f, counts,
                                                                replacement, n_rep)
                    if not ok:
                        status = UNJUDGED
                        break
                if status != OK:
                    break
                events[n_ev, 0] = 2
                events[n_ev, 5] = s
        if n_rep == 0:  # no merge and no cut allowed: the smaller group goes (the later one on a tie)
            small, keep = (A, B) if rec_i[A, 1] < rec_i[B, 1] else (B, A)
            ps = _members(pool, rec_i, small)
            n_rem = _setdiff_into(ps, _members(pool, rec_i, keep), removed, n_rem)
            replacement[0] = keep
            n_rep = 1
            events[n_ev, 0] = 3
            events[n_ev, 5], events[n_ev, 6] = beams[ps[0]], beams[ps[ps.size - 1]]
        n_ev += 1
        ev_b[n_ev] = n_rem
        # The pair leaves; the replacements go in after the equal keys, as the numpy loop inserts them.
        _remove(act, kf, kl, n_act, j)  # j > i
        _remove(act, kf, kl, n_act - 1, i)
        n_act -= 2
        for k in range(n_rep):
            members = _members(pool, rec_i, replacement[k])
            act, kf, kl = _insert(act, kf, kl, n_act, replacement[k], beams[members[0]],
                                  beams[members[members.size - 1]])
            n_act += 1
    out, out_b, origin, out_lines, gone = _overlap_result(pool, rec_i, rec_f, act, n_act, pos, N, n_ev > 0)
    return (status, settled, out, out_b, origin, out_lines, gone, events[:n_ev].copy(), ev_b[:n_ev + 1].copy(),
            removed[:n_rem].copy())


#: The kernels by name, as :func:`probseg._compiled.kernels` hands them out.
KERNELS = {"corner_offsets": corner_offsets, "trim": trim, "trim_lines": trim_lines, "residual_sums": residual_sums, "tls_fits": tls_fits, "gap_breaks": gap_breaks,
           "union_test": union_test, "merge_rounds": merge_rounds, "refine_rounds": refine_rounds,
           "split_rounds": split_rounds, "segment_ends": segment_ends,
           "overlap_order": overlap_order, "overlap_rounds": overlap_rounds}
