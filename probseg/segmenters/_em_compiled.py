"""Compiled E/M passes of EM for probseg's EM segmenter (numba).

:func:`probseg.segmenters.em.em_fit` runs E-steps (eqs. 63-64), M-steps
(corrected eqs. 65-75) and the per-pass model management (zero vectors,
near-duplicate lines) until the model converges: 10-40 passes a scan, each a
few dozen numpy calls on points x lines arrays of a few thousand entries.
This kernel runs the same passes with the same formulas, point by point and
line by line. numpy computes some sums with BLAS products and pairwise
reductions and its exp with its own vectorised code, so results agree to
about 1e-15 relative rather than bit for bit; ``tests/test_em.py`` compares the
two, and the speed references compare whole pipelines.

``run_labels`` is :func:`probseg.segmenters.em.run_labels`' Viterbi
recursion over the scan's points, on the log-responsibilities numpy computes,
with the same comparisons and the same ties: the labelling is the numpy
path's exactly.

Loading and switching off: :mod:`probseg._compiled`.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["KERNELS"]

njit = numba.njit(cache=True, nogil=True)

TINY = np.finfo(np.float64).tiny
SQRT_2PI_FACTOR = 2.0 * np.pi


@njit
def variances(x, y, parts, has_cov, alpha, sigma, m2, floor2, out):
    # em._variances: sigma^2, or max(S00 c^2 + 2 S01 c s + S11 s^2 + m2, floor^2).
    n, J = x.size, alpha.shape[0]
    for i in range(n):
        for j in range(J):
            if has_cov:
                c, s = alpha[j, 0], alpha[j, 1]
                v = parts[i, 0] * (c * c) + parts[i, 1] * (c * s) + parts[i, 2] * (s * s) + m2
                out[i, j] = max(v, floor2) if floor2 > 0 else v
            else:
                out[i, j] = sigma * sigma
    return out


@njit
def expectations(x, y, alpha, beta, s2, p_star, E, Ep):
    # em.em_expectations: E (N, J) responsibilities, Ep (N,) phantom.
    n, J = x.size, alpha.shape[0]
    for i in range(n):
        total = 0.0
        for j in range(J):
            d = x[i] * alpha[j, 0] + y[i] * alpha[j, 1] - beta[j]
            p = d * -0.5
            p *= d
            p /= s2[i, j]
            p = np.exp(p)
            if p < TINY:  # em._exp_in_place: a subnormal density is 0
                p = 0.0
            p /= np.sqrt(SQRT_2PI_FACTOR * s2[i, j])
            E[i, j] = p
            total += p
        den = p_star + total
        for j in range(J):
            E[i, j] /= den
        Ep[i] = p_star / den


@njit
def m_step(x, y, W, alpha_old, new_alpha, new_beta, support):
    # em._m_step for all lines: the weighted mean and scatter, the normal of
    # the smallest eigenvalue, kept on the side of the old normal.
    n, J = x.size, alpha_old.shape[0]
    for j in range(J):
        sw = 0.0
        for i in range(n):
            sw += W[i, j]
        ok = sw > TINY
        norm = sw if ok else 1.0
        m0 = m1 = 0.0
        for i in range(n):
            w = W[i, j] / norm
            m0 += w * x[i]
            m1 += w * y[i]
        # The scatter about the mean from the centred points, as em._m_step.
        a11 = a12 = a22 = 0.0
        for i in range(n):
            w = W[i, j] / norm
            qx, qy = x[i] - m0, y[i] - m1
            a11 += w * (qx * qx)
            a12 += w * (qx * qy)
            a22 += w * (qy * qy)
        spread = np.hypot(a11 - a22, 2.0 * a12)
        directed = spread > 1e-12 * max(a11 + a22, TINY)
        if directed:
            phi = 0.5 * np.arctan2(2.0 * a12, a11 - a22)
            c, s = -np.sin(phi), np.cos(phi)
        else:
            c, s = alpha_old[j, 0], alpha_old[j, 1]
        if c * alpha_old[j, 0] + s * alpha_old[j, 1] < 0:
            c, s = -c, -s
        new_alpha[j, 0], new_alpha[j, 1] = c, s
        new_beta[j] = c * m0 + s * m1
        support[j] = sw if ok else 0.0


@njit
def drop_equal(alpha, beta, support, keep_in, equ_diff, cos_equ):
    # em._drop_equal over the lines with keep_in: near-duplicates (normals
    # within the angle, either sign, offsets within equ_diff) leave, the better
    # supported of a pair surviving (a stable order of decreasing support).
    idx = np.flatnonzero(keep_in)
    K = idx.size
    keep = np.ones(K, dtype=np.bool_)
    if K < 2:
        return keep
    any_equal = False
    equal = np.zeros((K, K), dtype=np.bool_)
    for a in range(K):
        for b in range(K):
            if a == b:
                continue
            ja, jb = idx[a], idx[b]
            cosang = alpha[ja, 0] * alpha[jb, 0] + alpha[ja, 1] * alpha[jb, 1]
            sign = -1.0 if cosang < 0 else 1.0
            if abs(cosang) >= cos_equ and abs(beta[ja] - sign * beta[jb]) <= equ_diff:
                equal[a, b] = True
                any_equal = True
    if not any_equal:
        return keep
    order = np.argsort(-support[idx], kind="mergesort")
    for a in order:
        if keep[a]:
            for b in range(K):
                if b != a and equal[a, b] and keep[b]:
                    keep[b] = False
    return keep


@njit
def fit(x, y, parts, has_cov, alpha0, beta0, sigma, m2, floor2, z_max, conv_diff, max_iterations, equ_diff,
        cos_equ):
    # em.em_fit's pass loop. Returns (alpha, beta, ids, n_pass, converged,
    # dropped_zero, dropped_equal, history (max_iterations + 1, J0, 2), E, Ep).
    n, J0 = x.size, alpha0.shape[0]
    alpha = alpha0.copy()
    beta = beta0.copy()
    ids = np.arange(J0)
    history = np.full((max_iterations + 1, J0, 2), np.nan)
    for j in range(J0):
        history[0, j, 0] = beta[j]
        history[0, j, 1] = np.arctan2(alpha[j, 1], alpha[j, 0])
    dropped_zero = 0
    dropped_equal = 0
    converged = J0 == 0 or n == 0
    p_star = 1.0 / z_max
    n_pass = 0
    while not converged and n_pass < max_iterations and beta.size:
        n_pass += 1
        J = beta.size
        s2 = variances(x, y, parts, has_cov, alpha, sigma, m2, floor2, np.empty((n, J)))
        E = np.empty((n, J))
        Ep = np.empty(n)
        expectations(x, y, alpha, beta, s2, p_star, E, Ep)
        if has_cov:
            for i in range(n):
                for j in range(J):
                    E[i, j] = E[i, j] / s2[i, j]
        new_alpha = np.empty((J, 2))
        new_beta = np.empty(J)
        support = np.empty(J)
        m_step(x, y, E, alpha, new_alpha, new_beta, support)
        keep = support > 0.0
        for j in range(J):
            if not keep[j]:
                dropped_zero += 1
        eq = drop_equal(new_alpha, new_beta, support, keep, equ_diff, cos_equ)
        kept = np.flatnonzero(keep)
        for q in range(kept.size):
            if not eq[q]:
                dropped_equal += 1
                keep[kept[q]] = False
        converged = True
        for j in range(J):
            if keep[j]:
                dx = new_beta[j] * new_alpha[j, 0] - beta[j] * alpha[j, 0]
                dy = new_beta[j] * new_alpha[j, 1] - beta[j] * alpha[j, 1]
                moved = np.hypot(dx, dy)
                dot = min(max(new_alpha[j, 0] * alpha[j, 0] + new_alpha[j, 1] * alpha[j, 1], -1.0), 1.0)
                turned = np.arccos(dot)
                if not (moved <= conv_diff and turned <= conv_diff):
                    converged = False
        kept = np.flatnonzero(keep)
        alpha = new_alpha[kept].copy()
        beta = new_beta[kept].copy()
        ids = ids[kept].copy()
        for q in range(kept.size):
            history[n_pass, ids[q], 0] = beta[q]
            history[n_pass, ids[q], 1] = np.arctan2(alpha[q, 1], alpha[q, 0])
    J = beta.size
    s2 = variances(x, y, parts, has_cov, alpha, sigma, m2, floor2, np.empty((n, J)))
    E = np.empty((n, J))
    Ep = np.empty(n)
    expectations(x, y, alpha, beta, s2, p_star, E, Ep)
    return alpha, beta, ids, n_pass, converged, dropped_zero, dropped_equal, history[: n_pass + 1].copy(), E, Ep


@njit
def run_labels(logp, switch_cost):
    # em.run_labels: the Viterbi path over scan order, the phantom as column J.
    n, K = logp.shape
    labels = np.empty(n, dtype=np.intp)
    if n == 0:
        return labels
    back = np.empty((n, K), dtype=np.intp)
    score = logp[0].copy()
    new = np.empty(K)
    for i in range(1, n):
        b = 0
        for k in range(1, K):
            if score[k] > score[b]:
                b = k
        switched = score[b] - switch_cost
        for k in range(K):
            if score[k] >= switched:
                back[i, k] = k
                new[k] = score[k] + logp[i, k]
            else:
                back[i, k] = b
                new[k] = switched + logp[i, k]
        score[:] = new
    last = 0
    for k in range(1, K):
        if score[k] > score[last]:
            last = k
    labels[n - 1] = last
    for i in range(n - 1, 0, -1):
        labels[i - 1] = back[i, labels[i]]
    return labels


#: The kernels by name, as :func:`probseg._compiled.kernels` hands them out.
KERNELS = {"fit": fit, "run_labels": run_labels}
