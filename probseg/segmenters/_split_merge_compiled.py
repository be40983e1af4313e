"""Compiled kernels of Split & Merge for the two built-in gates (numba).

The split of §5.2 is a loop over a stack of intervals and the MNE merge a
loop over a shrinking list of vertices: a few dozen to a few hundred small
steps per scan, each of which costs a handful of numpy calls in
:mod:`probseg.segmenters.split_merge`. Compiled, the same loops run in a
few tens of microseconds. They follow the numpy code line by line, with the
same formulas in the same order of operations, so they find the same
vertices (``tests/test_split_merge.py`` compares the two on random and
degenerate scans, and the speed references compare whole pipelines).

Only :class:`~probseg.gating.EuclideanGate` and
:class:`~probseg.gating.MahalanobisGate` have kernels; any other gate takes
the numpy path, which asks the gate itself. Loading, switching off and the
status codes: :mod:`probseg._compiled`.
"""

from __future__ import annotations

import numba
import numpy as np

from .._compiled import EUCLIDEAN, MAHALANOBIS, OK, UNJUDGED

__all__ = ["KERNELS"]

njit = numba.njit(cache=True, nogil=True)


@njit
def run_residual_sum(x, y, cxx, cxy, cyy, m2, lo, hi):
    # split_merge._run_residual_sum: sum of d^2 / (n^T S n + m2) of points
    # lo..hi about their TLS line, the same formulas in the same order (its
    # running sums are this loop's); 0 for two points or fewer. NaN for a
    # value the numpy path must judge (a non-positive or non-finite variance).
    n = hi - lo + 1
    if n <= 2:
        return 0.0
    mx = 0.0
    my = 0.0
    for i in range(lo, hi + 1):
        mx += x[i]
        my += y[i]
    mx = mx / n
    my = my / n
    sxx = 0.0
    sxy = 0.0
    syy = 0.0
    for i in range(lo, hi + 1):
        qx, qy = x[i] - mx, y[i] - my
        sxx += qx * qx
        sxy += qx * qy
        syy += qy * qy
    theta = 0.5 * np.arctan2(-2.0 * sxy, -(sxx - syy))
    c, s = np.cos(theta), np.sin(theta)
    total = 0.0
    for i in range(lo, hi + 1):
        d = (x[i] - mx) * c + (y[i] - my) * s
        var = cxx[i] * (c * c) + cxy[i] * (2.0 * c * s) + cyy[i] * (s * s) + m2
        if not (np.isfinite(var) and var > 0.0):
            return np.nan
        total += d * d / var
    return total


@njit
def farthest_rejected(x, y, cxx, cxy, cyy, ranges, a, b, kind, threshold, per_metre, m2, limit, coincident_tol,
                      two_line, two_line_limit):
    # One interval's test: the farthest interior point the gate rejects
    # against the chord, -1 when it accepts them all, or -2 for a value it
    # cannot judge. Euclidean as split_merge._split_each; Mahalanobis as
    # _split_levels with the two-point EIF chord of _two_point_lines, the
    # same formulas in the same order of operations. two_line: where the
    # chord test accepts every point, the two-line test at the farthest one
    # (split_merge._two_line_gain against two_line_limit).
    xa, ya, xb, yb = x[a], y[a], x[b], y[b]
    length = np.hypot(xb - xa, yb - ya)
    scale = max(max(abs(xa), abs(ya)), max(abs(xb), abs(yb)))
    best = -1.0
    v = -1
    if length <= coincident_tol * scale:
        # A zero-length chord defines no line: every point off its endpoint is rejected.
        for i in range(a + 1, b):
            dist = np.hypot(x[i] - xa, y[i] - ya)
            if dist != 0.0 and dist > best:
                best = dist
                v = i
        return v
    if kind == EUCLIDEAN:
        nx, ny = (ya - yb) / length, (xb - xa) / length
        off = xa * nx + ya * ny
        for i in range(a + 1, b):
            dist = abs(x[i] * nx + y[i] * ny - off)
            if dist != dist:
                return -2
            lim = threshold + per_metre * ranges[i] if per_metre != 0.0 else threshold
            if not dist <= lim and dist > best:
                best = dist
                v = i
        return v
    theta = np.arctan2(xb - xa, ya - yb)
    c, s = np.cos(theta), np.sin(theta)
    rho = xa * c + ya * s
    if rho < 0.0:
        rho, c, s = -rho, -c, -s
    Ra = cxx[a] * c * c + 2.0 * cxy[a] * c * s + cyy[a] * s * s
    Rb = cxx[b] * c * c + 2.0 * cxy[b] * c * s + cyy[b] * s * s
    ua, ub = ya * c - xa * s, yb * c - xb * s
    L2 = (ub - ua) ** 2
    c00 = (Rb * ua * ua + Ra * ub * ub) / L2
    c01 = (Rb * ua + Ra * ub) / L2
    c11 = (Ra + Rb) / L2
    far = -1
    far_dist = -1.0
    for i in range(a + 1, b):
        d = x[i] * c + y[i] * s - rho
        h1 = y[i] * c - x[i] * s
        var = (cxx[i] * (c * c) + cxy[i] * (2.0 * c * s) + cyy[i] * (s * s)
               + (c00 - 2.0 * c01 * h1 + c11 * h1 * h1))
        vm = var + m2
        if not (np.isfinite(d) and np.isfinite(vm) and vm > 0.0):
            return -2
        dist = abs(d)
        if not d * d / vm <= limit and dist > best:
            best = dist
            v = i
        if dist > far_dist:
            far_dist = dist
            far = i
    if v < 0 and two_line:
        one = run_residual_sum(x, y, cxx, cxy, cyy, m2, a, b)
        left = run_residual_sum(x, y, cxx, cxy, cyy, m2, a, far)
        right = run_residual_sum(x, y, cxx, cxy, cyy, m2, far, b)
        if one != one or left != left or right != right:
            return -2
        if one - left - right > two_line_limit:
            return far
    return v


@njit
def split_intervals(x, y, cxx, cxy, cyy, ranges, first, last, kind, threshold, per_metre, m2, limits,
                    coincident_tol, two_line, two_line_limit):
    # split_merge._split: an explicit stack; the farthest rejected point of
    # an interval splits it, and both halves are tested in turn. The
    # vertices do not depend on the order, they are sorted at the end.
    # limits[L]: the Mahalanobis gate's chi-square limit for L interior points;
    # two_line, two_line_limit: the two-line test (Mahalanobis only).
    found = np.empty(x.size, dtype=np.intp)
    n_found = 0
    stack_a = np.empty(x.size + first.size, dtype=np.intp)
    stack_b = np.empty(x.size + first.size, dtype=np.intp)
    top = 0
    for k in range(first.size):
        stack_a[top] = first[k]
        stack_b[top] = last[k]
        top += 1
    while top > 0:
        top -= 1
        a = stack_a[top]
        b = stack_b[top]
        if b - a < 2:
            continue
        limit = limits[b - a - 1] if kind == MAHALANOBIS else 0.0
        v = farthest_rejected(x, y, cxx, cxy, cyy, ranges, a, b, kind, threshold, per_metre, m2, limit,
                              coincident_tol, two_line and kind == MAHALANOBIS, two_line_limit)
        if v == -2:
            return found[:0], UNJUDGED
        if v < 0:
            continue
        found[n_found] = v
        n_found += 1
        stack_a[top] = v
        stack_b[top] = b
        top += 1
        stack_a[top] = a
        stack_b[top] = v
        top += 1
    return np.sort(found[:n_found]), OK


@njit
def mne(x, y, a, b):
    # split_merge._mne: e = max |cross| / D, then e / D; 0 without
    # interior points, inf for a zero-length chord with a point off it.
    xa, ya = x[a], y[a]
    dx, dy = x[b] - xa, y[b] - ya
    D = np.hypot(dx, dy)
    if b - a < 2:
        return 0.0
    e = 0.0
    if D == 0.0:
        for i in range(a + 1, b):
            if np.hypot(x[i] - xa, y[i] - ya) > 0.0:
                return np.inf
        return 0.0
    for i in range(a + 1, b):
        dist = abs((x[i] - xa) * dy - (y[i] - ya) * dx) / D
        if dist > e:
            e = dist
    return e / D

@njit
def merge_mne(x, y, vertices):
    # split_merge._merge_mne: the pair with the largest positive
    # max(MNE_left, MNE_right) - MNE_merged merges first (eq. 47).
    V = vertices.copy()
    n = V.size
    if n < 3:
        return V
    single = np.empty(n - 1)
    for i in range(n - 1):
        single[i] = mne(x, y, V[i], V[i + 1])
    double = np.empty(n - 2)
    for i in range(n - 2):
        double[i] = mne(x, y, V[i], V[i + 2])
    m = n
    while m >= 3:
        best = -np.inf
        k = -1
        for i in range(m - 2):
            diff = max(single[i], single[i + 1]) - double[i]
            if diff != diff:  # inf - inf: the merge fixes nothing
                diff = -np.inf
            if diff > best:
                best = diff
                k = i
        if not best > 0.0:
            break
        # Erase vertex k + 1; segment k becomes the merged one.
        for j in range(k + 1, m - 1):
            V[j] = V[j + 1]
        single[k] = double[k]
        for j in range(k + 1, m - 2):
            single[j] = single[j + 1]
        for j in range(k, m - 3):
            double[j] = double[j + 1]
        m -= 1
        for j in (k - 1, k):
            if 0 <= j < m - 2:
                double[j] = mne(x, y, V[j], V[j + 2])
    return V[:m].copy()


#: The kernels by name, as :func:`probseg._compiled.kernels` hands them out.
KERNELS = {"split_intervals": split_intervals,
            "merge_mne": merge_mne}
