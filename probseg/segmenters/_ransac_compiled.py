"""Compiled draw loop of RANSAC for the two built-in gates (numba).

:func:`probseg.segmenters.ransac._ransac` draws pairs in batches, scores
each batch of pair lines against the remaining points and extracts the first
successful trial's inliers: a few hundred trials a scan in batches of 4 to
4096, each batch a dozen numpy calls. This kernel runs the same loop. It
draws from the caller's ``numpy.random.Generator`` exactly as
:class:`~probseg.segmenters.ransac._UniformStream` does (numba shares the
generator's state, and the same batch sizes ask for the same draws), so a
sequence segmented with one generator gives the same segments and leaves the
generator in the same state. Within a batch it scores the trials one by one
and stops at the first success, which is the trial the numpy loop takes.
``tests/test_ransac.py`` compares the two.

Only ``refit=False`` (the default) has a kernel, for both consensus rules
(``connected``).
Loading, switching off and the status codes: :mod:`probseg._compiled`.
"""

from __future__ import annotations

import numba
import numpy as np

from .._compiled import EUCLIDEAN, MAHALANOBIS, RANSAC_MAX_FAILURES, RANSAC_TOO_FEW_POINTS, OK, UNJUDGED

__all__ = ["KERNELS"]

njit = numba.njit(cache=True, nogil=True)


@njit
def ransac(xy, c4, ranges, subset, rng, buf, pos, max_failures, min_points, window, batch_size,
           kind, threshold, per_metre, m2, limit, coincident, eif_coincident, step):
    # _ransac with refit=False. window < 0 means None. step > 0 (connected):
    # a trial's inliers are its longest run, the first of the longest, in
    # which consecutive inliers lie at most `step` subset positions apart
    # (ransac._longest_inlier_runs, ransac.run_step). Returns (status, stop,
    # member positions, group bounds, line params (G, 5), buf, pos, trials,
    # degenerate).
    n_sub = subset.size
    X = np.empty(n_sub)
    Y = np.empty(n_sub)
    R = np.empty(n_sub)
    for k in range(n_sub):
        p = subset[k]
        X[k], Y[k], R[k] = xy[p, 0], xy[p, 1], ranges[p]
    alive = np.ones(n_sub, dtype=np.bool_)
    idx = np.empty(n_sub, dtype=np.intp)
    members = np.empty(n_sub, dtype=np.intp)
    bounds = np.zeros(n_sub + 1, dtype=np.intp)
    params = np.empty((n_sub, 5))
    n_groups = 0
    n_members = 0
    trials = 0
    n_degenerate = 0
    failures = 0
    batch = batch_size
    accept = np.empty(n_sub, dtype=np.bool_)
    m = 0
    changed = True
    while True:
        if changed:
            m = 0
            for k in range(n_sub):
                if alive[k]:
                    idx[m] = k
                    m += 1
            changed = False
        if m <= min_points:
            return (OK, RANSAC_TOO_FEW_POINTS, members, bounds, params, n_groups, buf, pos, trials, n_degenerate)
        if failures >= max_failures:
            return (OK, RANSAC_MAX_FAILURES, members, bounds, params, n_groups, buf, pos, trials, n_degenerate)
        B = min(batch, max_failures - failures)
        # _UniformStream.peek(B): the same draws from the generator.
        have = buf.shape[0] - pos
        if have == 0:
            buf = rng.random((B, 2))
            pos = 0
        elif have < B:
            fresh = rng.random((B - have, 2))
            nb = np.empty((B, 2))
            nb[:have] = buf[pos:]
            nb[have:] = fresh
            buf = nb
            pos = 0
        hit = -1
        hit_lo = hit_hi = 0
        deg_seen = 0
        hit_c = hit_s = hit_rho = 0.0
        C00 = C01 = C11 = 0.0
        for t in range(B):
            u0, u1 = buf[pos + t, 0], buf[pos + t, 1]
            i = min(int(u0 * m), m - 1)
            if window < 0:
                lo = 0
                count = m - 1
            else:
                lo = max(i - window, 0)
                count = min(i + window, m - 1) - lo
            j = lo + min(int(u1 * count), count - 1)
            if j >= i:
                j += 1
            px, py, qx, qy = X[idx[i]], Y[idx[i]], X[idx[j]], Y[idx[j]]
            dx, dy = qx - px, qy - py
            length = np.hypot(dx, dy)
            scale = max(max(abs(px), abs(py)), max(abs(qx), abs(qy)))
            if length <= coincident * scale:
                deg_seen += 1
                continue
            c, s = -dy / length, dx / length
            rho = px * c + py * s
            sign = -1.0 if rho < 0.0 else 1.0
            c, s, rho = c * sign, s * sign, rho * sign
            l00 = l01 = l11 = 0.0
            if kind == MAHALANOBIS:
                # fitting._two_point_lines for this pair.
                pp, qq = subset[idx[i]], subset[idx[j]]
                ex, ey = qx - px, qy - py
                L2 = ex * ex + ey * ey
                sc = max(max(abs(px), abs(py)), max(abs(qx), abs(qy)))
                if not L2 > (eif_coincident * sc) ** 2:
                    return (UNJUDGED, RANSAC_TOO_FEW_POINTS, members, bounds, params, n_groups, buf, pos, trials,
                            n_degenerate)
                th = np.arctan2(ex, -ey)
                tc, ts = np.cos(th), np.sin(th)
                trho = px * tc + py * ts
                if trho < 0:
                    tc, ts = -tc, -ts
                up = -px * ts + py * tc
                uq = -qx * ts + qy * tc
                cc, cs, ss = tc * tc, tc * ts, ts * ts
                Rp = c4[pp, 0] * cc + (c4[pp, 1] + c4[pp, 2]) * cs + c4[pp, 3] * ss
                Rq = c4[qq, 0] * cc + (c4[qq, 1] + c4[qq, 2]) * cs + c4[qq, 3] * ss
                l00 = (Rq * up * up + Rp * uq * uq) / L2
                l01 = (Rq * up + Rp * uq) / L2
                l11 = (Rp + Rq) / L2
            n_in = 0
            cc2, cs2, ss2 = c * c, c * s, s * s
            for q in range(m):
                k = idx[q]
                d = c * X[k] + s * Y[k] - rho
                if kind == EUCLIDEAN:
                    if d != d:
                        return (UNJUDGED, RANSAC_TOO_FEW_POINTS, members, bounds, params, n_groups, buf, pos,
                                trials, n_degenerate)
                    lim = threshold + per_metre * R[k] if per_metre != 0.0 else threshold
                    ok = abs(d) <= lim
                else:
                    p = subset[k]
                    var = c4[p, 0] * cc2 + 2.0 * c4[p, 1] * cs2 + c4[p, 3] * ss2
                    h1 = Y[k] * c - X[k] * s
                    var = var + (l00 - 2.0 * l01 * h1 + l11 * h1 * h1)
                    vm = var + m2
                    if not (np.isfinite(d) and np.isfinite(vm) and vm > 0.0):
                        return (UNJUDGED, RANSAC_TOO_FEW_POINTS, members, bounds, params, n_groups, buf, pos,
                                trials, n_degenerate)
                    ok = d * d / vm <= limit
                accept[q] = ok
                if ok:
                    n_in += 1
            run_lo, run_hi = 0, m
            if step > 0:
                n_in = 0
                run = 0
                start = 0
                last = 0
                for q in range(m):
                    if not accept[q]:
                        continue
                    if run > 0 and idx[q] - last <= step:
                        run += 1
                    else:
                        run = 1
                        start = q
                    last = idx[q]
                    if run > n_in:
                        n_in = run
                        run_lo, run_hi = start, q + 1
            if n_in > min_points:
                hit = t
                hit_c, hit_s, hit_rho = c, s, rho
                C00, C01, C11 = l00, l01, l11
                hit_lo, hit_hi = run_lo, run_hi
                break
        if hit < 0:
            pos += B
            trials += B
            n_degenerate += deg_seen
            failures += B
            batch = min(2 * batch, 1 << 12)
            continue
        pos += hit + 1
        trials += hit + 1
        n_degenerate += deg_seen
        for q in range(hit_lo, hit_hi):
            if accept[q]:
                k = idx[q]
                alive[k] = False
                members[n_members] = subset[k]
                n_members += 1
        bounds[n_groups + 1] = n_members
        params[n_groups, 0] = hit_rho
        theta = np.arctan2(hit_s, hit_c)
        if theta <= -np.pi:
            theta = np.pi
        params[n_groups, 1] = theta
        params[n_groups, 2] = C00
        params[n_groups, 3] = C01
        params[n_groups, 4] = C11
        n_groups += 1
        changed = True
        failures = 0
        batch = batch_size


@njit
def ransac_subsets(xy, c4, ranges, flat, subset_bounds, rng, buf, pos, max_failures, min_points, window,
                   batch_size, kind, threshold, per_metre, m2, limit, coincident, eif_coincident, step):
    # ransac() on each subset flat[subset_bounds[s]:subset_bounds[s + 1]]
    # in turn, drawing from one stream (SplitRansac's coarse groups): one
    # call instead of one per coarse group. Returns (status, stops (S,),
    # groups per subset (S,), member positions, group bounds, line params
    # (G, 5), buf, pos, trials, degenerate); on a status other than OK the
    # caller puts the generator back and runs the subsets one by one.
    n_subsets = subset_bounds.size - 1
    members = np.empty(flat.size, dtype=np.intp)
    bounds = np.zeros(flat.size + 1, dtype=np.intp)
    params = np.empty((flat.size, 5))
    stops = np.empty(n_subsets, dtype=np.intp)
    groups_of = np.zeros(n_subsets, dtype=np.intp)
    n_members = 0
    n_groups = 0
    trials = 0
    degenerate = 0
    for s in range(n_subsets):
        subset = flat[subset_bounds[s]:subset_bounds[s + 1]]
        status, stop, sub_members, sub_bounds, sub_params, sub_groups, buf, pos, sub_trials, sub_degenerate = \
            ransac(xy, c4, ranges, subset, rng, buf, pos, max_failures, min_points, window, batch_size,
                   kind, threshold, per_metre, m2, limit, coincident, eif_coincident, step)
        if status != OK:
            return (status, stops, groups_of, members[:n_members], bounds[:n_groups + 1], params[:n_groups],
                    buf, pos, trials, degenerate)
        for g in range(sub_groups):
            for q in range(sub_bounds[g], sub_bounds[g + 1]):
                members[n_members] = sub_members[q]
                n_members += 1
            bounds[n_groups + 1] = n_members
            params[n_groups] = sub_params[g]
            n_groups += 1
        stops[s] = stop
        groups_of[s] = sub_groups
        trials += sub_trials
        degenerate += sub_degenerate
    return (OK, stops, groups_of, members[:n_members].copy(), bounds[:n_groups + 1].copy(),
            params[:n_groups].copy(), buf, pos, trials, degenerate)


#: The kernels by name, as :func:`probseg._compiled.kernels` hands them out.
KERNELS = {"ransac": ransac, "ransac_subsets": ransac_subsets}
