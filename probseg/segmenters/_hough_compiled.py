"""Compiled revote loop of Hough by Revoting for the two built-in gates (numba).

:meth:`probseg.segmenters.hough.HoughRevote.groups` takes the global maximum,
extracts its points (refitting the line to them a few times), subtracts their
votes and repeats: about fifteen rounds a scan of a handful of small numpy
calls each, with a TLS fit per refit. This kernel runs the same loop: the same
cell order, the same refit rounds and stops, the total-least-squares fit of
:func:`probseg.fitting._tls` with the same formulas, and the gates' tests of
:func:`probseg.segmenters.hough._close_points`. Sums run in a different order
from numpy's matrix products, so lines agree to about 1e-15 relative;
``tests/test_hough.py`` compares the groups with the numpy path, and the speed
references compare whole pipelines.

Hough by Neighbourship's extraction (:func:`probseg.segmenters.hough._extract_many`)
runs the same per-cell steps in a second kernel, with every point a candidate.

Loading, switching off and the status codes: :mod:`probseg._compiled`.
"""

from __future__ import annotations

import numba
import numpy as np

from .._compiled import EUCLIDEAN, MAHALANOBIS, OK, UNJUDGED

__all__ = ["KERNELS"]

njit = numba.njit(cache=True, nogil=True)
TWO_PI = 2.0 * np.pi


@njit
def tls(x, y, c4, idx, m, eps):
    # probseg.fitting._tls with covariances, then _make_line's
    # normalisation. Returns (ok, rho, theta, P11, P12, P22); ok is 0 where
    # _tls raises FitError (no direction) and -1 for a non-finite line.
    n = float(m)
    p0x, p0y = x[idx[0]], y[idx[0]]
    qxx = qxy = qyy = qx = qy = 0.0
    for k in range(m):
        dx = x[idx[k]] - p0x
        dy = y[idx[k]] - p0y
        qxx += dx * dx
        qxy += dx * dy
        qyy += dy * dy
        qx += dx
        qy += dy
    mx, my = p0x + qx / n, p0y + qy / n
    sxx, sxy, syy = qxx - qx * qx / n, qxy - qx * qy / n, qyy - qy * qy / n
    a, b = 2.0 * sxy, sxx - syy
    spread = np.hypot(a, b)
    lam_max = 0.5 * (sxx + syy + spread)
    lam_min = max(0.5 * (sxx + syy - spread), 0.0)
    scale = eps * (abs(mx) + abs(my) + np.sqrt(max(lam_max, 0.0) / n))
    if lam_max <= n * scale * scale or spread <= 1e-12 * lam_max:
        return 0, 0.0, 0.0, 0.0, 0.0, 0.0
    theta = 0.5 * np.arctan2(-a, -b)
    c, s = np.cos(theta), np.sin(theta)
    rho = mx * c + my * s
    if rho < 0.0:
        rho, theta, c, s = -rho, theta + np.pi, -c, -s
    ubar = -mx * s + my * c
    sum_u = n * ubar
    sum_uu = lam_max + n * ubar * ubar
    A11, A12, A21, A22 = -n, sum_u, -sum_u, sum_uu - lam_min
    cs2, c2s2 = 2.0 * c * s, c * c - s * s
    T00 = T01 = T02 = T03 = 0.0
    T10 = T12 = T21 = T23 = 0.0
    T30 = T41 = T42 = T53 = 0.0
    for k in range(m):
        i = idx[k]
        w0 = x[i] * (-cs2) + y[i] * c2s2 + rho * s
        w1 = x[i] * c2s2 + y[i] * cs2 + -rho * c
        sa, sb, se, sd = c4[i, 0], c4[i, 1], c4[i, 2], c4[i, 3]
        T00 += sa
        T01 += sb
        T02 += se
        T03 += sd
        T10 += w0 * sa
        T12 += w0 * se
        T21 += w1 * sb
        T23 += w1 * sd
        T30 += w0 * w0 * sa
        T41 += w0 * w1 * sb
        T42 += w0 * w1 * se
        T53 += w1 * w1 * sd
    M11 = T00 * c * c + (T01 + T02) * c * s + T03 * s * s
    M12 = c * (T10 + T21) + s * (T12 + T23)
    M22 = T30 + (T41 + T42) + T53
    det = A11 * A22 - A12 * A21
    i11, i12, i21, i22 = A22 / det, -A12 / det, -A21 / det, A11 / det
    r11, r12 = i11 * M11 + i12 * M12, i11 * M12 + i12 * M22
    r21, r22 = i21 * M11 + i22 * M12, i21 * M12 + i22 * M22
    P11 = r11 * i11 + r12 * i12
    P12 = r11 * i21 + r12 * i22
    P22 = r21 * i21 + r22 * i22
    if not (np.isfinite(rho) and np.isfinite(theta)):
        return -1, 0.0, 0.0, 0.0, 0.0, 0.0
    # math.remainder(theta, 2 pi) for theta in (-pi/2, 3 pi/2]: exact (Sterbenz).
    if theta > np.pi:
        theta -= TWO_PI
    if theta <= -np.pi:
        theta = np.pi
    return 1, rho, theta, P11, P12, P22

@njit
def close_points(x, y, cxx, cxy, cyy, ranges, cand, n_cand, rho, theta, l00, l01, l11,
                 kind, threshold, per_metre, m2, limit, out):
    # hough._close_points: the candidates the gate accepts for the line.
    # Returns the count written to out, or -1 for a value it cannot judge.
    c, s = np.cos(theta), np.sin(theta)
    k = 0
    for j in range(n_cand):
        i = cand[j]
        d = x[i] * c + y[i] * s - rho
        if kind == EUCLIDEAN:
            if d != d:
                return -1
            lim = threshold + per_metre * ranges[i] if per_metre != 0.0 else threshold
            ok = abs(d) <= lim
        else:
            var = cxx[i] * (c * c) + cxy[i] * (2.0 * c * s) + cyy[i] * (s * s)
            h1 = y[i] * c - x[i] * s
            var += (l11 * h1 - 2.0 * l01) * h1 + l00
            vm = var + m2
            if not (np.isfinite(d) and np.isfinite(vm) and vm > 0.0):
                return -1
            ok = d * d / vm <= limit
        if ok:
            out[k] = i
            k += 1
    return k

@njit
def longest_run(found, n_found, beams, max_gap, min_size):
    # hough._longest_run: (start, length) of the first longest stretch.
    if n_found < min_size:
        return 0, n_found
    best_start, best_len, start = 0, 0, 0
    for k in range(1, n_found + 1):
        if k == n_found or beams[found[k]] - beams[found[k - 1]] > max_gap:
            if k - start > best_len:
                best_start, best_len = start, k - start
            start = k
    return best_start, best_len

@njit
def extract_one(x, y, c4, cxx, cxy, cyy, ranges, beams, cand, n_cand, found, n_voters, rho0, theta0, cell_l00,
                cell_l11, refits, max_gap, kind, threshold, per_metre, m2, limit, eps, new, fit):
    # hough._extract: the points of one maximum among the n_cand candidates
    # and its line, from the n_voters voters in found[:n_voters]; the result
    # is left in found. Returns (n_found, rho, theta, P11, P12, P22,
    # refitted); n_found is -1 for a value the gate cannot judge.
    r, t, p11, p12, p22 = rho0, theta0, cell_l00, 0.0, cell_l11
    refitted_once = False
    if refits <= 0 or n_voters < 2:
        n_found = close_points(x, y, cxx, cxy, cyy, ranges, cand, n_cand, rho0, theta0,
                               cell_l00, 0.0, cell_l11, kind, threshold, per_metre, m2, limit, found)
        return n_found, r, t, p11, p12, p22, refitted_once
    n_found = n_voters
    for k in range(refits):
        start, length = longest_run(found, n_found, beams, max_gap, 3)
        for q in range(length):
            fit[q] = found[start + q]
        ok, fr, ft, f11, f12, f22 = 0, 0.0, 0.0, 0.0, 0.0, 0.0
        if length >= 2:
            ok, fr, ft, f11, f12, f22 = tls(x, y, c4, fit, length, eps)
        if ok < 0:
            return -1, r, t, p11, p12, p22, refitted_once
        if ok == 0:  # no direction in the data: keep the last line
            if k == 0:
                n_found = close_points(x, y, cxx, cxy, cyy, ranges, cand, n_cand, rho0, theta0,
                                       cell_l00, 0.0, cell_l11, kind, threshold, per_metre, m2, limit, found)
            break
        r, t, p11, p12, p22 = fr, ft, f11, f12, f22
        refitted_once = True
        n_new = close_points(x, y, cxx, cxy, cyy, ranges, cand, n_cand, r, t, p11, p12, p22,
                             kind, threshold, per_metre, m2, limit, new)
        if n_new < 0:
            return -1, r, t, p11, p12, p22, refitted_once
        same = n_new == n_found
        if same:
            for q in range(n_new):
                if new[q] != found[q]:
                    same = False
                    break
        for q in range(n_new):
            found[q] = new[q]
        n_found = n_new
        if n_new < 2 or same:
            break
    return n_found, r, t, p11, p12, p22, refitted_once


@njit
def store_group(members, n_members, bounds, params, refitted_of, g, found, n_found, r, t, p11, p12, p22, refitted):
    # Group g's points (appended to members) and line; returns the new member count.
    for q in range(n_found):
        members[n_members + q] = found[q]
    n_members += n_found
    bounds[g + 1] = n_members
    params[g, 0] = r
    params[g, 1] = t
    params[g, 2] = p11
    params[g, 3] = p12
    params[g, 4] = p22
    refitted_of[g] = refitted
    return n_members


@njit
def revote(x, y, c4, ranges, beams, flat, acc, n_theta, rho_centres, thetas, cell_l00, cell_l11,
           min_points, refits, max_gap, kind, threshold, per_metre, m2, limit, eps, step):
    # HoughRevote.groups' loop. acc is modified in place. step > 0
    # (connected): a group is the first longest run of the accepted points
    # in which consecutive members lie at most `step` positions apart.
    n = x.size
    order = np.arange(n)
    cxx, cxy, cyy = c4[:, 0].copy(), c4[:, 1].copy(), c4[:, 3].copy()
    active = np.ones(n, dtype=np.bool_)
    n_active = n
    suppressed = np.zeros(acc.size, dtype=np.bool_)
    n_suppressed = 0
    n_degenerate = 0
    members = np.empty(n, dtype=np.intp)
    bounds = np.zeros(n + 1, dtype=np.intp)
    params = np.empty((n, 5))
    refitted_of = np.zeros(n, dtype=np.bool_)
    cells = np.empty((n, 2), dtype=np.intp)
    votes = np.empty(n, dtype=np.int64)
    n_groups = 0
    n_members = 0
    in_acc = 0
    for f in range(acc.size):
        in_acc += acc[f]
    n_votes = in_acc
    cand = np.empty(n, dtype=np.intp)
    found = np.empty(n, dtype=np.intp)
    new = np.empty(n, dtype=np.intp)
    fit = np.empty(n, dtype=np.intp)
    while n_active >= min_points:
        best, v = -1, -1
        for f in range(acc.size):
            val = -1 if suppressed[f] else acc[f]
            if val > v:
                best, v = f, val
        if v < min_points:
            break
        ci, cj = best // n_theta, best % n_theta
        n_cand = 0
        n_voters = 0
        for i in range(n):
            if active[i]:
                cand[n_cand] = i
                n_cand += 1
                if flat[i, cj] == best:
                    found[n_voters] = i
                    n_voters += 1
        n_found, r, t, p11, p12, p22, refitted_once = extract_one(
            x, y, c4, cxx, cxy, cyy, ranges, beams, cand, n_cand, found, n_voters, rho_centres[ci], thetas[cj],
            cell_l00, cell_l11, refits, max_gap, kind, threshold, per_metre, m2, limit, eps, new, fit)
        if n_found < 0:
            return UNJUDGED, members, bounds, params, refitted_of, cells, votes, 0, 0, 0, 0
        if step > 0:
            start, length = longest_run(found, n_found, order, step, 2)
            for q in range(length):
                found[q] = found[start + q]
            n_found = length
        if n_found < min_points:
            suppressed[best] = True
            n_suppressed += 1
            continue
        removed = 0
        for q in range(n_found):
            i = found[q]
            active[i] = False
            for j in range(n_theta):
                fl = flat[i, j]
                if fl >= 0:
                    acc[fl] -= 1
                    removed += 1
        n_active -= n_found
        in_acc -= removed
        n_votes += in_acc
        one_spot = True
        x0, y0 = x[found[0]], y[found[0]]
        for q in range(1, n_found):
            if x[found[q]] != x0 or y[found[q]] != y0:
                one_spot = False
                break
        if one_spot:
            n_degenerate += 1
            continue
        n_members = store_group(members, n_members, bounds, params, refitted_of, n_groups, found, n_found,
                                r, t, p11, p12, p22, refitted_once)
        cells[n_groups, 0] = ci
        cells[n_groups, 1] = cj
        votes[n_groups] = v
        n_groups += 1
    return (OK, members, bounds, params, refitted_of, cells, votes, n_groups, n_votes, n_suppressed,
            n_degenerate)

@njit
def extract_cells(x, y, c4, ranges, beams, flat, n_theta, cells, rho_centres, thetas, cell_l00, cell_l11,
                  refits, max_gap, kind, threshold, per_metre, m2, limit, eps):
    # hough._extract_many (Hough by neighbourship): every cell's points
    # with all points as candidates, each cell on its own; the numpy
    # version batches the cells' refit rounds, with the same steps.
    n = x.size
    n_cells = cells.shape[0]
    cxx, cxy, cyy = c4[:, 0].copy(), c4[:, 1].copy(), c4[:, 3].copy()
    cand = np.arange(n)
    # Cells share points, so their sets can hold more than n points in all:
    # the buffer grows by doubling instead of taking n x n_cells up front.
    members = np.empty(4 * n, dtype=np.intp)
    bounds = np.zeros(n_cells + 1, dtype=np.intp)
    params = np.empty((n_cells, 5))
    refitted_of = np.zeros(n_cells, dtype=np.bool_)
    found = np.empty(n, dtype=np.intp)
    new = np.empty(n, dtype=np.intp)
    fit = np.empty(n, dtype=np.intp)
    n_members = 0
    for cc in range(n_cells):
        ci, cj = cells[cc, 0], cells[cc, 1]
        target = ci * n_theta + cj
        n_voters = 0
        for i in range(n):
            if flat[i, cj] == target:
                found[n_voters] = i
                n_voters += 1
        n_found, r, t, p11, p12, p22, refitted_once = extract_one(
            x, y, c4, cxx, cxy, cyy, ranges, beams, cand, n, found, n_voters, rho_centres[ci], thetas[cj],
            cell_l00, cell_l11, refits, max_gap, kind, threshold, per_metre, m2, limit, eps, new, fit)
        if n_found < 0:
            return UNJUDGED, members, bounds, params, refitted_of
        if n_members + n_found > members.size:
            grown = np.empty(max(2 * members.size, n_members + n_found), dtype=np.intp)
            grown[:n_members] = members[:n_members]
            members = grown
        n_members = store_group(members, n_members, bounds, params, refitted_of, cc, found, n_found,
                                r, t, p11, p12, p22, refitted_once)
    return OK, members[:n_members].copy(), bounds, params, refitted_of


@njit
def vote(x, y, cos, sin, rho_min, inv_step, n_rho):
    # hough._vote_cells and _count in one pass: each (point, theta)
    # vote's flat cell (-1 outside the rho range) and the cell counts.
    n, n_theta = x.size, cos.size
    flat = np.empty((n, n_theta), dtype=np.intp)
    counts = np.zeros(n_rho * n_theta, dtype=np.int64)
    for i in range(n):
        for j in range(n_theta):
            u = x[i] * cos[j]
            u += y[i] * sin[j]
            u -= rho_min
            u *= inv_step
            if u < 0.0 or u > n_rho:
                flat[i, j] = -1
            else:
                b = min(int(u), n_rho - 1)
                f = b * n_theta + j
                flat[i, j] = f
                counts[f] += 1
    return flat, counts


@njit
def _root(parent, k):
    while parent[k] != k:
        parent[k] = parent[parent[k]]
        k = parent[k]
    return k


@njit
def _union(parent, a, b):
    a = _root(parent, a)
    b = _root(parent, b)
    if a < b:
        parent[b] = a
    elif b < a:
        parent[a] = b


@njit
def cluster_labels(acc, n_rho, n_theta, threshold, eight, wrap):
    # hough._cluster_labels on the cells with at least `threshold` votes:
    # the same components (4- or 8-neighbourship, optionally across
    # theta = +-pi/2 with rho mirrored) and the same numbers. scipy numbers
    # the components of its extended mask (the real cells, then a ghost
    # column that mirrors the first one) by their first cell in row-major
    # order; the numpy path keeps the smallest number of each merged
    # component. So a component's number follows the smallest row-major
    # position in that extended array of its cells and their ghosts.
    n_cells = n_rho * n_theta
    # int32, as scipy's labels: half the fresh memory a scan touches.
    labels = np.zeros(n_cells, dtype=np.int32)
    n_on = 0
    for c in range(n_cells):
        if acc[c] >= threshold:
            n_on += 1
    if n_on == 0:
        return labels, 0
    on = np.empty(n_on, dtype=np.intp)  # the cells above threshold, row-major
    q = 0
    for c in range(n_cells):
        if acc[c] >= threshold:
            on[q] = c
            q += 1
    parent = np.empty(n_on + 1, dtype=np.intp)
    n_prov = 0
    for q in range(n_on):
        c = on[q]
        i, j = c // n_theta, c % n_theta
        best = 0
        for di, dj in ((0, -1), (-1, 0), (-1, -1), (-1, 1)):
            if not eight and di != 0 and dj != 0:
                continue
            ii, jj = i + di, j + dj
            if ii < 0 or jj < 0 or jj >= n_theta:
                continue
            other = labels[ii * n_theta + jj]
            if other == 0:
                continue
            if best == 0:
                best = other
            else:
                _union(parent, best, other)
        if best == 0:
            n_prov += 1
            parent[n_prov] = n_prov
            best = n_prov
        labels[c] = best
    if wrap and n_theta >= 2:
        last = n_theta - 1
        for i in range(n_rho):
            a = labels[i * n_theta + last]
            if a == 0:
                continue
            for di in (-1, 0, 1):
                if di != 0 and not eight:
                    continue
                k = i + di
                if k < 0 or k >= n_rho:
                    continue
                b = labels[(n_rho - 1 - k) * n_theta]
                if b != 0:
                    _union(parent, a, b)
    # The smallest extended row-major key of each component.
    key = np.full(n_prov + 1, (n_rho + 1) * (n_theta + 1), dtype=np.intp)
    for q in range(n_on):
        c = on[q]
        r = _root(parent, labels[c])
        i, j = c // n_theta, c % n_theta
        k = i * (n_theta + 1) + j
        if wrap and n_theta >= 2 and j == 0:
            k = min(k, (n_rho - 1 - i) * (n_theta + 1) + n_theta)
        if k < key[r]:
            key[r] = k
    roots = np.empty(n_prov, dtype=np.intp)
    keys = np.empty(n_prov, dtype=np.intp)
    count = 0
    for p in range(1, n_prov + 1):
        if parent[p] == p:
            roots[count] = p
            keys[count] = key[p]
            count += 1
    order = np.argsort(keys[:count])
    number = np.zeros(n_prov + 1, dtype=np.intp)
    for rank in range(count):
        number[roots[order[rank]]] = rank + 1
    for q in range(n_on):
        c = on[q]
        labels[c] = number[_root(parent, labels[c])]
    return labels, count


@njit
def cluster_maxima(acc, labels, count):
    # hough._cluster_maxima: the first cell of the highest votes of each
    # label in row-major order, then the labels by decreasing votes (ties
    # in row-major order, a stable sort of the positions).
    best = np.full(count + 1, -1, dtype=np.intp)
    votes = np.zeros(count + 1, dtype=np.intp)
    for c in range(labels.size):
        lab = labels[c]
        if lab != 0 and (best[lab] < 0 or acc[c] > votes[lab]):
            best[lab] = c
            votes[lab] = acc[c]
    cells, v = best[1:], votes[1:]
    key = np.argsort(cells)
    order = key[np.argsort(-v[key], kind="mergesort")]
    return cells[order].copy(), v[order].copy()


#: The kernels by name, as :func:`probseg._compiled.kernels` hands them out.
KERNELS = {"revote": revote, "tls": tls, "extract_cells": extract_cells, "vote": vote,
           "cluster_labels": cluster_labels, "cluster_maxima": cluster_maxima}
