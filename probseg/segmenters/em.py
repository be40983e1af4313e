r"""Expectation-Maximization line segmenter (thesis §5.5, §7.5, §8.1, §9.2).

The model :math:`\Theta = \{\Theta_1 \dots \Theta_J\}` is a set of lines in
vector form :math:`\Theta_j = (\alpha_j, \beta_j)`: a unit normal
:math:`\alpha_j` and a signed distance :math:`\beta_j`, so that the residual
of point :math:`z_i` is :math:`d_{ij} = \alpha_j \cdot z_i - \beta_j`
(eqs. 11-12, 49-52). A phantom model :math:`\Theta_*` with the uniform
density :math:`p(z|\Theta_*) = 1/z_{max}` takes the points that no line
explains (eq. 55).

E-step (eqs. 63-64), with :math:`p_{ij} = N(d_{ij}; 0, s_{ij}^2)` and
:math:`p_* = 1/z_{max}`:

.. math::

    E[c_{ij}] = \frac{p_{ij}}{p_* + \sum_k p_{ik}}, \qquad
    E[c_{i*}] = \frac{p_*}{p_* + \sum_k p_{ik}}.

This is eq. 63 with numerator and denominator multiplied by
:math:`1/\sqrt{2\pi\sigma^2}`. With one :math:`\sigma` for all points (the
thesis) :math:`s_{ij} = \sigma`. With a :class:`~probseg.gating.MahalanobisGate`
each point gets its own variance for each line,
:math:`s_{ij}^2 = \alpha_j^T \mathrm{Cov}_{P_i} \alpha_j + \sigma_{model}^2`
(eq. 46's :math:`G^T \mathrm{Cov}_P G` with :math:`G = \alpha_j`); by
default ``sigma`` floors them while EM searches and a last stage refines with
the per-point variances alone (see :class:`EM`, ``sigma_floor``).

M-step, derived afresh because eqs. 65-75 carry index typos (:math:`\alpha_i`
and :math:`\beta_i` for :math:`\alpha_j, \beta_j`, a missing square in 65,
:math:`\sum_k E[c_{kj}]\alpha_j` in the denominator of 71, and
:math:`E[c_{kj}]` outside its sum in 75). Per line :math:`j`, with weights
:math:`w_i = E[c_{ij}] / s_{ij}^2` (the :math:`1/s^2` is constant for a fixed
:math:`\sigma`; per-point variances are held at their current values during
the step), minimise

.. math::

    L_j = \sum_i w_i (\alpha_j \cdot z_i - \beta_j)^2
          - \lambda_j (\alpha_j \cdot \alpha_j - 1).

:math:`\partial L_j / \partial \beta_j = 0` gives
:math:`\beta_j = \alpha_j \cdot \bar z` with the weighted mean
:math:`\bar z = \sum_i w_i z_i / \sum_i w_i` (the corrected eq. 71).
Substituted back, :math:`\partial L_j / \partial \alpha_j = 0` gives
:math:`A_j \alpha_j = \lambda_j \alpha_j` (eq. 74) with the weighted scatter

.. math::

    a_{st} = \sum_i w_i z_{is} z_{it}
             - \frac{(\sum_i w_i z_{is})(\sum_k w_k z_{kt})}{\sum_k w_k},
             \qquad s, t \in \{1, 2\}

(the corrected eq. 75), and :math:`L_j = \alpha_j^T A_j \alpha_j = \lambda_j`,
so the normal is the eigenvector of the *smaller* eigenvalue. For a
symmetric 2x2 matrix that eigenvector is closed-form: the major axis has the
angle :math:`\frac12 \mathrm{atan2}(2 a_{12}, a_{11} - a_{22})` and the normal
is perpendicular to it. All lines are solved at once.

Model management (§5.5): a line whose responsibilities have all underflowed
to zero is a *zero vector* (its :math:`A_j` is the zero matrix) and is dropped
after every pass; of two lines closer than ``equ_diff`` / ``equ_angle`` the
one with less support is dropped after every pass; after each convergence a
line whose points (``covered_share`` of them: all, by default) the gate
accepts for other lines is dropped (the competing lines of Fig. 19, which
the parameter test misses when a short segment leaves their angles far
apart), then the lines that are the most likely model of fewer than
``min_points`` points, and ``num_new_lines`` lines through two random points
are added, with (``seed_runs``) the TLS line of each piece of the stretches
of points the model leaves unexplained.

Reading the model (``generatePointgroups``): by default not point by point
but as the most likely labelling of the scan in beam order, where a change
of model between consecutive points costs ``switch_cost`` nats
(:func:`run_labels`, a Viterbi path); a run of one line shorter than
``min_points`` belongs to no group.

Exit (§5.5 pseudo-code, §7.5). The pseudo-code breaks when
``Ep_mean < MIN_EP_MEAN OR num_Ep_max < MIN_EP_NUM_MAX OR em_cnt <
MAX_EM_ITERATIONS OR conv_cnt < MAX_EM_CONVERGENCES``; the last two tests are
inverted (as written EM would stop at its first convergence). Implemented is
what the text describes: at a convergence, stop when the mean phantom
expectation is below ``max_ep_mean`` (scaled for scans of more than
``ep_mean_points`` points), or fewer than ``max_ep_maxima`` points
have the phantom as their most likely model, or at least ``max_iterations``
passes or ``max_convergences`` convergences have been made. As §7.5 says,
EM only stops at a convergence, so it may run past ``max_iterations``;
``iteration_cap`` is a hard limit on passes for a model that never converges.

The E/M passes of :func:`em_fit` and the Viterbi recursion of
:func:`run_labels` run compiled (:mod:`probseg.segmenters._em_compiled`),
the passes agreeing with the numpy ones to about 1e-15 per pass, the
labelling exactly.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar, Sequence

import numpy as np

from .. import _compiled
from ..errors import ConfigError, NonFiniteError, ShapeError
from ..gating import EuclideanGate, Gate
from ..gaussian import ScanPoints, point_line_residual_variance
from ..geometry import Line
from .base import Grouping, PointGroup, as_generator

__all__ = ["EM", "EMFit", "em_fit", "em_expectations", "grid_lines", "run_labels", "INITS"]

#: Model initialisations (§7.5, Table 5).
INITS = ("random", "grid_big", "grid_medium", "grid_small")

_TINY = np.finfo(np.float64).tiny
_ROOT2 = np.sqrt(2.0)


def grid_lines(kind: str) -> np.ndarray:
    """The systematic initial models of §7.5 (Table 5), as (J, 2) ``(rho, theta)``.

    Lines with normals ``theta`` in ``{pi/2, pi/4, 0, -pi/4}`` (§7.5), laid
    over the forward half plane of a 180° scanner with 8.1 m range. The
    thesis gives the counts and spacings, not the exact lines (its footnote
    21 calls them arbitrary test models); these are:

    * ``grid_big`` (17): ``x = 2, 4, 6, 8``; ``y = -8 ... 8`` every 2 m;
      diagonals ``x ± y = 4, 8`` (rho = 2.83 and 5.66 m, the √8 spacing).
    * ``grid_medium`` (13): ``x = 2, 4, 6, 8``; ``y = -6 ... 6`` every 2 m;
      diagonals ``x ± y = 4``.
    * ``grid_small`` (7): ``x = 4, 8``; ``y = -4, 0, 4``; one diagonal per
      direction, ``x ± y = 4 √2`` (rho = 4 m).

    Raises
    ------
    ConfigError
        For an unknown kind.
    """
    half = np.pi / 4
    if kind == "grid_big":
        vertical, horizontal, diagonal = [2, 4, 6, 8], range(-8, 9, 2), [2 * _ROOT2, 4 * _ROOT2]
    elif kind == "grid_medium":
        vertical, horizontal, diagonal = [2, 4, 6, 8], range(-6, 7, 2), [2 * _ROOT2]
    elif kind == "grid_small":
        vertical, horizontal, diagonal = [4, 8], [-4, 0, 4], [4.0]
    else:
        raise ConfigError(f"unknown grid {kind!r}; use grid_big, grid_medium or grid_small")
    rows = [(float(x), 0.0) for x in vertical]
    rows += [(float(y), np.pi / 2) for y in horizontal]  # thesis form: signed rho
    rows += [(float(r), t) for r in diagonal for t in (half, -half)]
    return np.array(rows, dtype=np.float64)


# --------------------------------------------------------------------------
# Numeric kernels
# --------------------------------------------------------------------------


def _as_model(lines: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(alpha (J, 2), beta (J,))`` from Lines or a (J, 2) ``(rho, theta)`` array."""
    if isinstance(lines, np.ndarray) and lines.dtype != object:
        rt = np.asarray(lines, dtype=np.float64).reshape(-1, 2) if lines.size else np.zeros((0, 2))
    else:
        seq = list(lines)
        rt = np.array([[ln.rho, ln.theta] if isinstance(ln, Line) else list(ln) for ln in seq],
                      dtype=np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(rt)):
        raise NonFiniteError("initial lines hold NaN or infinity")
    return np.column_stack((np.cos(rt[:, 1]), np.sin(rt[:, 1]))), rt[:, 0].copy()


def _covariance_parts(cov: np.ndarray) -> np.ndarray:
    """``(S_00, 2 S_01, S_11)`` of (N, 2, 2) covariances, (N, 3)."""
    return np.column_stack((cov[:, 0, 0], 2.0 * cov[:, 0, 1], cov[:, 1, 1]))


def _variances(alpha: np.ndarray, cov: np.ndarray | None, sigma: float, model_sigma: float,
               floor: float = 0.0) -> np.ndarray | float:
    """``s_ij^2``: sigma^2, or ``max(alpha_j^T Cov_i alpha_j + model_sigma^2, floor^2)`` (N, J).

    ``cov`` is (N, 2, 2), or its :func:`_covariance_parts` (N, 3) when the
    caller evaluates many models against the same points.
    """
    if cov is None:
        return sigma * sigma
    parts = _covariance_parts(cov) if cov.ndim == 3 else cov
    c, s = alpha[:, 0], alpha[:, 1]
    # S_00 c^2 + 2 S_01 c s + S_11 s^2 for all points and lines in one product.
    s2 = parts @ np.stack((c * c, c * s, s * s))
    s2 += model_sigma * model_sigma
    return np.maximum(s2, floor * floor, out=s2) if floor > 0 else s2


#: Below this argument numpy's vectorised exp leaves its fast path (the
#: result is subnormal or zero), 15-100 times slower per element.
_EXP_FAST_MIN = -700.0
#: At and below this argument exp is exactly 0 in float64.
_EXP_ZERO_AT = -746.0


def _exp_in_place(x: np.ndarray) -> np.ndarray:
    """``np.exp(x, out=x)`` with results below the smallest normal float set to 0.

    In the E-step most points lie metres from most lines, where the Gaussian
    underflows: with sigma = 0.02 m every point beyond 0.77 m of a line. Such
    arguments are set to a fast one (numpy's vectorised exp leaves its fast
    path for them) and their results put back: 0, or ``exp`` itself where it
    is still a normal number. A subnormal density carries only a few
    significant bits, so a line that only such points support would move
    with the rounding of the last bits of its distances; as 0, that line's
    support is zero and it leaves as a zero vector (the thesis's rule), the
    same on every path.
    """
    low = x < _EXP_FAST_MIN
    if not low.any():
        return np.exp(x, out=x)
    band = low & (x > _EXP_ZERO_AT)
    kept = np.exp(x[band]) if band.any() else None
    np.maximum(x, _EXP_FAST_MIN, out=x)
    np.exp(x, out=x)
    x[low] = 0.0
    if kept is not None:
        kept[kept < _TINY] = 0.0
        x[band] = kept
    return x


def em_expectations(xy: np.ndarray, alpha: np.ndarray, beta: np.ndarray, s2: np.ndarray | float,
                    z_max: float) -> tuple[np.ndarray, np.ndarray]:
    """E-step (eqs. 63-64): responsibilities ``E (N, J)`` and phantom ``Ep (N,)``.

    Parameters
    ----------
    xy : ndarray, shape (N, 2)
    alpha : ndarray, shape (J, 2)
        Unit normals.
    beta : ndarray, shape (J,)
    s2 : float or ndarray, shape (N, J)
        Residual variances ``s_ij^2``.
    z_max : float
        Range of the phantom's uniform density, m.
    """
    d = xy @ alpha.T
    d -= beta[None, :]
    # exp(-0.5 d^2 / s2) / sqrt(2 pi s2) in place, in that order of operations.
    P = d * -0.5
    P *= d
    P /= s2
    _exp_in_place(P)
    P /= np.sqrt(2.0 * np.pi * s2)
    p_star = 1.0 / z_max
    den = p_star + P.sum(axis=1)
    P /= den[:, None]
    return P, p_star / den


def _m_step(xy: np.ndarray, W: np.ndarray, alpha_old: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M-step (corrected eqs. 65-75) for all lines at once.

    Returns
    -------
    alpha, beta : the new lines; a line without direction in its data (all
        weight on one spot) keeps its old normal through the weighted mean.
    support : ndarray, shape (J,)
        ``sum_i w_ij``; 0 marks a zero vector.
    """
    support = W.sum(axis=0)
    ok = support > _TINY
    Wn = W / np.where(ok, support, 1.0)[None, :]  # normalised: tiny weights keep full precision
    zbar = Wn.T @ xy  # (J, 2) weighted means, one product
    # Weighted scatter about the means (per unit weight), from the centred
    # points: sum w z z^T - zbar zbar^T cancels catastrophically when one
    # point carries nearly all of a line's weight, and the direction test
    # below would then judge rounding noise.
    qx = xy[:, 0:1] - zbar[:, 0]
    qy = xy[:, 1:2] - zbar[:, 1]
    a11 = np.einsum("ij,ij->j", Wn, qx * qx)
    a12 = np.einsum("ij,ij->j", Wn, qx * qy)
    a22 = np.einsum("ij,ij->j", Wn, qy * qy)
    spread = np.hypot(a11 - a22, 2.0 * a12)
    directed = spread > 1e-12 * np.maximum(a11 + a22, _TINY)
    phi = 0.5 * np.arctan2(2.0 * a12, a11 - a22)  # major axis; the normal is perpendicular
    alpha = np.where(directed[:, None], np.column_stack((-np.sin(phi), np.cos(phi))), alpha_old)
    # Eigenvectors have no sign: keep each normal on the side of its old one.
    flip = np.einsum("ij,ij->i", alpha, alpha_old) < 0
    alpha[flip] = -alpha[flip]
    beta = np.einsum("ij,ij->i", alpha, zbar)
    support = np.where(ok, support, 0.0)
    return alpha, beta, support


def _drop_equal(alpha: np.ndarray, beta: np.ndarray, support: np.ndarray, equ_diff: float,
                equ_angle: float) -> np.ndarray:
    """Keep-mask after dropping near-duplicate lines, the better supported one of a pair surviving."""
    J = beta.size
    keep = np.ones(J, dtype=bool)
    if J < 2:
        return keep
    cosang = alpha @ alpha.T
    sign = np.where(cosang < 0, -1.0, 1.0)
    same_angle = np.abs(cosang) >= np.cos(equ_angle)
    same_offset = np.abs(beta[:, None] - sign * beta[None, :]) <= equ_diff
    equal = same_angle & same_offset
    np.fill_diagonal(equal, False)
    if not equal.any():  # the common case: no pair to resolve
        return keep
    for j in np.argsort(-support, kind="stable"):
        if keep[j]:
            twins = equal[j] & keep
            twins[j] = False
            keep[twins] = False
    return keep


def _drop_covered(points: ScanPoints, alpha: np.ndarray, beta: np.ndarray, E: np.ndarray, Ep: np.ndarray,
                  gate: Gate, share: float) -> np.ndarray:
    """Keep-mask after dropping lines whose points other lines explain (Fig. 19).

    Line ``j`` is covered when the gate accepts at least ``share`` of the
    points whose most likely model it is for some other surviving line: it
    explains little that the rest of the model does not. Lines are visited
    from the least supported up, so of two competing lines the one with more
    points stays.
    """
    J = beta.size
    keep = np.ones(J, dtype=bool)
    if J < 2:
        return keep
    best = np.argmax(E, axis=1)
    mine = E[np.arange(E.shape[0]), best] > Ep
    votes = np.bincount(best[mine], minlength=J)
    # accepted[i, k]: does line k explain point i (only the points that have a line).
    rows = np.flatnonzero(mine)
    xy = points.xy[rows]
    d = xy @ alpha.T - beta[None, :]
    if gate.needs_variance:
        c = points.cov[rows]
        a0, a1 = alpha[:, 0][None, :], alpha[:, 1][None, :]
        var = c[:, 0, 0][:, None] * a0 * a0 + 2.0 * c[:, 0, 1][:, None] * a0 * a1 + c[:, 1, 1][:, None] * a1 * a1
        ok = np.asarray(gate.accept(d.ravel(), var.ravel()), dtype=bool).reshape(d.shape)
    else:
        r = np.repeat(points.ranges[rows], J)
        ok = np.asarray(gate.accept(d.ravel(), ranges=r), dtype=bool).reshape(d.shape)
    owner = best[rows]
    # With every other line in the model, is each point explained by one of
    # them? Lines only leave, so a line not covered now is never covered:
    # when none is, the visit below would drop nothing (the common case).
    by_others = ok.sum(axis=1) - ok[np.arange(rows.size), owner] > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        covered_at_most = np.bincount(owner, weights=by_others, minlength=J) / votes
    if not np.any(covered_at_most >= share):
        return keep
    for j in np.argsort(votes, kind="stable"):
        mask = owner == j
        others = keep.copy()
        others[j] = False
        if votes[j] == 0 or not others.any():
            continue
        if np.mean(ok[mask][:, others].any(axis=1)) >= share:
            keep[j] = False
    return keep


@dataclass(frozen=True, eq=False)
class EMFit:
    """Result of :func:`em_fit`.

    Attributes
    ----------
    alpha : ndarray, shape (J, 2)
        Unit normals of the surviving lines.
    beta : ndarray, shape (J,)
        Their signed distances (``alpha . z = beta``).
    responsibilities : ndarray, shape (N, J)
        ``E[c_ij]`` for the returned lines (one E-step after the last M-step).
    phantom : ndarray, shape (N,)
        ``E[c_i*]``.
    iterations : int
        E/M passes made.
    converged : bool
        Whether the last pass moved every line by at most ``conv_diff``.
    dropped_zero, dropped_equal : int
        Lines dropped as zero vectors and as near-duplicates.
    history : ndarray, shape (iterations + 1, J0, 2)
        ``(beta, theta)`` of every initial line after each pass, NaN once
        dropped (for plots such as Fig. 53).
    """

    alpha: np.ndarray
    beta: np.ndarray
    responsibilities: np.ndarray
    phantom: np.ndarray
    iterations: int
    converged: bool
    dropped_zero: int
    dropped_equal: int
    history: np.ndarray

    @property
    def lines(self) -> tuple[Line, ...]:
        """The lines in normal form (``rho >= 0``)."""
        theta = np.arctan2(self.alpha[:, 1], self.alpha[:, 0])
        return tuple(Line.from_params(float(b), float(t)) for b, t in zip(self.beta, theta))


def em_fit(
    xy: Any,
    lines0: Any,
    sigma: float = 0.02,
    *,
    cov: Any = None,
    model_sigma: float = 0.0,
    z_max: float = 8.1,
    conv_diff: float = 0.01,
    max_iterations: int = 100,
    equ_diff: float = 0.05,
    equ_angle: float = float(np.deg2rad(3.0)),
    sigma_floor: float = 0.0,
) -> EMFit:
    """Run E/M passes from ``lines0`` until the model converges (one EM stage).

    Every pass is an E-step (eqs. 63-64), an M-step (corrected eqs. 65-75),
    and the per-pass model management: zero vectors and near-duplicates are
    dropped. Converged means that every surviving line's foot point
    ``beta * alpha`` moved by at most ``conv_diff`` metres and its normal by at
    most ``conv_diff`` radians (the angle test keeps a line through the origin,
    whose foot point does not move, from passing while it turns).

    Parameters
    ----------
    xy : array_like, shape (N, 2)
        Points, m.
    lines0 : sequence of Line, or array_like (J, 2) of ``(rho, theta)``
        The initial model (signed rho allowed).
    sigma : float
        The common standard deviation ``sigma`` of eq. 54, m. Ignored when
        ``cov`` is given.
    cov : array_like, shape (N, 2, 2), optional
        Point covariances: each point then has its own residual variance
        ``alpha^T Cov alpha + model_sigma^2`` per line.
    model_sigma : float
        Added in quadrature to the per-point variances, m.
    z_max : float
        Phantom density ``1 / z_max`` (eq. 55), m.
    conv_diff : float
        Convergence threshold (§7.5: 0.005-0.025 m; §8.1: 0.01 m).
    max_iterations : int
        Passes at most; ``converged`` is False when they run out.
    equ_diff, equ_angle : float
        Two lines are equal (EQU_DIFF) when their normals differ by at most
        ``equ_angle`` rad (either sign) and their distances by at most
        ``equ_diff`` m.
    sigma_floor : float
        With ``cov``: lower bound of the per-point standard deviations, m.

    Returns
    -------
    EMFit

    Raises
    ------
    ShapeError, NonFiniteError, ConfigError
    """
    z = np.asarray(xy, dtype=np.float64)
    if z.ndim != 2 or z.shape[1] != 2:
        raise ShapeError(f"xy must have shape (N, 2), got {z.shape}")
    if not np.all(np.isfinite(z)):
        raise NonFiniteError(f"point {int(np.flatnonzero(~np.isfinite(z).all(axis=1))[0])} is not finite")
    C = None
    if cov is not None:
        C = np.asarray(cov, dtype=np.float64)
        if C.shape != (z.shape[0], 2, 2):
            raise ShapeError(f"cov must have shape ({z.shape[0]}, 2, 2), got {C.shape}")
    for name, value in (("sigma", sigma), ("z_max", z_max), ("conv_diff", conv_diff)):
        if not (np.isfinite(value) and value > 0):
            raise ConfigError(f"{name} must be finite and > 0, got {value!r}")
    alpha, beta = _as_model(lines0)
    kernels = _compiled.kernels("em")
    if kernels is not None:
        parts = np.zeros((0, 3)) if C is None else np.ascontiguousarray(_covariance_parts(C))
        out = kernels["fit"](np.ascontiguousarray(z[:, 0]), np.ascontiguousarray(z[:, 1]), parts, C is not None,
                             np.ascontiguousarray(alpha), np.ascontiguousarray(beta), float(sigma),
                             float(model_sigma) ** 2, float(sigma_floor) ** 2, float(z_max), float(conv_diff),
                             int(max_iterations), float(equ_diff), float(np.cos(equ_angle)))
        alpha, beta, _, n_pass, converged, dropped_zero, dropped_equal, history, E, Ep = out
        return EMFit(alpha=alpha, beta=beta, responsibilities=E, phantom=Ep, iterations=int(n_pass),
                     converged=bool(converged), dropped_zero=int(dropped_zero), dropped_equal=int(dropped_equal),
                     history=history)
    J0 = beta.size
    ids = np.arange(J0)  # which initial line each surviving line is
    history = np.full((max_iterations + 1, J0, 2), np.nan)
    history[0] = np.column_stack((beta, np.arctan2(alpha[:, 1], alpha[:, 0])))
    dropped_zero = dropped_equal = 0
    converged = J0 == 0 or z.shape[0] == 0
    C = None if C is None else _covariance_parts(C)
    n_pass = 0
    while not converged and n_pass < max_iterations and beta.size:
        n_pass += 1
        s2 = _variances(alpha, C, sigma, model_sigma, sigma_floor)
        E, _ = em_expectations(z, alpha, beta, s2, z_max)
        W = E / s2 if C is not None else E
        new_alpha, new_beta, support = _m_step(z, W, alpha)
        moved = np.hypot(*(new_beta[:, None] * new_alpha - beta[:, None] * alpha).T)
        turned = np.arccos(np.clip(np.einsum("ij,ij->i", new_alpha, alpha), -1.0, 1.0))
        keep = support > 0.0
        dropped_zero += int((~keep).sum())
        eq = _drop_equal(new_alpha[keep], new_beta[keep], support[keep], equ_diff, equ_angle)
        dropped_equal += int((~eq).sum())
        keep[np.flatnonzero(keep)[~eq]] = False
        converged = bool(np.all((moved[keep] <= conv_diff) & (turned[keep] <= conv_diff)))
        alpha, beta, ids = new_alpha[keep], new_beta[keep], ids[keep]
        history[n_pass, ids, 0] = beta
        history[n_pass, ids, 1] = np.arctan2(alpha[:, 1], alpha[:, 0])
    s2 = _variances(alpha, C, sigma, model_sigma, sigma_floor)
    E, Ep = em_expectations(z, alpha, beta, s2, z_max)
    return EMFit(alpha=alpha, beta=beta, responsibilities=E, phantom=Ep, iterations=n_pass,
                 converged=bool(converged), dropped_zero=dropped_zero, dropped_equal=dropped_equal,
                 history=history[: n_pass + 1])


def _random_lines(xy: np.ndarray, k: int, rng: np.random.Generator, seeds: np.ndarray | None = None,
                  span: int | None = None) -> np.ndarray:
    """``k`` lines through two distinct random points, as (k, 2) ``(rho, theta)``.

    Parameters
    ----------
    seeds : ndarray of int, optional
        Positions the first point is drawn from (default: all).
    span : int, optional
        The second point is at most ``span`` positions (scan order) from the
        first; ``None`` draws it from all points (the thesis).
    """
    n = xy.shape[0]
    if k <= 0 or n < 2:
        return np.zeros((0, 2))
    pool = np.arange(n) if seeds is None or seeds.size == 0 else seeds
    tries = 4 * k
    i = pool[rng.integers(0, pool.size, size=tries)]
    if span is None:
        j = rng.integers(0, n - 1, size=tries)
        j = j + (j >= i)  # distinct positions
    else:
        step = rng.integers(1, span + 1, size=tries) * rng.choice(np.array([-1, 1]), size=tries)
        j = i + step
        j = np.where((j < 0) | (j >= n), i - step, j)  # reflect at the ends of the scan
        j = np.clip(j, 0, n - 1)
    e = xy[j] - xy[i]
    ok = (i != j) & (np.hypot(e[:, 0], e[:, 1]) > 0.0)  # duplicates define no line
    i, e = i[ok][:k], e[ok][:k]
    theta = np.arctan2(e[:, 0], -e[:, 1])  # a normal of the direction
    rho = xy[i, 0] * np.cos(theta) + xy[i, 1] * np.sin(theta)
    return np.column_stack((rho, theta))


def run_labels(E: np.ndarray, Ep: np.ndarray, switch_cost: float) -> np.ndarray:
    r"""Each point's model in the most likely labelling of the scan: the reading by runs.

    The thesis's ``generatePointgroups`` gives every point its most likely
    model on its own. In a scan, consecutive points mostly lie on the same
    wall, so the labelling here is the most likely sequence of models
    ``c_1 .. c_N`` along the scan order (a hidden Markov chain, solved by the
    Viterbi recursion), where a change of model between consecutive points
    costs ``switch_cost`` nats:

    .. math::

        \max_{c} \sum_i \log E[c_{i c_i}] - \lambda \, |\{i : c_i \ne c_{i-1}\}|.

    ``log E`` differs from the log-likelihood ``log p(z_i | Theta_j)`` by the
    denominator of eq. 63, the same for every model of a point, so the
    responsibilities serve as emission scores. A point that two lines
    explain about equally (where two lines cross, or along a short wall that
    lies within a few sigma of a neighbour's line) goes with its
    neighbours instead of to whichever line is a hair closer; a point far
    off its neighbours' line still changes model whenever its evidence
    outweighs the two changes, ``2 * switch_cost``.

    Parameters
    ----------
    E : ndarray, shape (N, J)
        Responsibilities of the lines (:func:`em_expectations`), points in
        scan order.
    Ep : ndarray, shape (N,)
        The phantom's.
    switch_cost : float
        Nats per change of model (>= 0; 0 gives each point its most likely
        model).

    Returns
    -------
    ndarray of intp, shape (N,)
        Line index per point, -1 for the phantom. Ties go to the earlier
        line, and a point stays with its predecessor's model on a tie.
    """
    n = E.shape[0]
    with np.errstate(divide="ignore"):
        logp = np.log(np.maximum(np.column_stack((E, Ep)), _TINY))
    kernels = _compiled.kernels("em")
    if kernels is not None:
        labels = kernels["run_labels"](np.ascontiguousarray(logp), float(switch_cost))
    else:
        labels = np.empty(n, dtype=np.intp)
        if n:
            K = logp.shape[1]
            stay = np.arange(K)
            back = np.empty((n, K), dtype=np.intp)
            score = logp[0].copy()
            for i in range(1, n):
                b = int(np.argmax(score))
                switched = score[b] - switch_cost
                kept = score >= switched
                back[i] = np.where(kept, stay, b)
                score = np.where(kept, score, switched) + logp[i]
            labels[-1] = int(np.argmax(score))
            for i in range(n - 1, 0, -1):
                labels[i - 1] = back[i, labels[i]]
    J = E.shape[1]
    return np.where(labels == J, -1, labels)


def _point_labels(E: np.ndarray, Ep: np.ndarray) -> np.ndarray:
    """Each point's most likely model on its own (the thesis), -1 for the phantom (also on a tie)."""
    if E.shape[1] == 0:
        return np.full(E.shape[0], -1, dtype=np.intp)
    best = np.argmax(E, axis=1)
    return np.where(E[np.arange(E.shape[0]), best] > Ep, best, -1)


def _short_runs(labels: np.ndarray, min_points: int) -> np.ndarray:
    """Mask of the points in runs of one line label (consecutive positions) shorter than ``min_points``."""
    n = labels.size
    if n == 0:
        return np.zeros(0, dtype=bool)
    starts = np.flatnonzero(np.r_[True, labels[1:] != labels[:-1]])
    lengths = np.diff(np.r_[starts, n])
    return np.repeat(lengths < min_points, lengths) & (labels >= 0)


def _split_pieces(points: ScanPoints, free: np.ndarray, gate: Gate, min_points: int) -> tuple[np.ndarray, np.ndarray]:
    """The pieces of the stretches of ``free`` points, cut where the gate splits them (§5.2).

    A stretch is a run of consecutive positions in ``free`` of at least
    ``min_points`` points; :func:`probseg.segmenters.split_merge.split_intervals`
    splits it at the point farthest from the chord while the gate rejects a
    point, and each piece between two vertices (both included) of at least
    ``min_points`` points, not all at one spot, is returned as its first and
    last position.
    """
    from .split_merge import _position_changes, split_intervals

    edge = np.diff(np.r_[0, free.astype(np.int8), 0])
    first, last = np.flatnonzero(edge == 1), np.flatnonzero(edge == -1) - 1
    long = last - first + 1 >= min_points
    first, last = first[long], last[long]
    if not first.size:
        return first, last
    vertices = np.sort(np.concatenate((first, last, split_intervals(points, gate, first, last))))
    stretch = np.searchsorted(first, vertices, side="right") - 1
    same = stretch[1:] == stretch[:-1]  # consecutive vertices of one stretch bound a piece
    lo, hi = vertices[:-1][same], vertices[1:][same]
    moved = _position_changes(points.xy)
    keep = (hi - lo + 1 >= min_points) & (moved[hi] > moved[lo])
    return lo[keep], hi[keep]


def _unexplained_lines(points: ScanPoints, free: np.ndarray, gate: Gate, min_points: int) -> np.ndarray:
    """The TLS line of each piece of the stretches of unexplained points, as (k, 2) ``(rho, theta)``.

    The pieces are :func:`_split_pieces`'; each line is eq. 76's total least
    squares, the M-step's eigenproblem (eqs. 65-75) with unit weights
    (:func:`probseg.postprocess._tls_lines`).
    """
    from ..postprocess import _tls_lines  # the batched TLS of §6.2, without covariances

    lo, hi = _split_pieces(points, free, gate, min_points)
    if not lo.size:
        return np.zeros((0, 2))
    sizes = hi - lo + 1
    bounds = np.concatenate(([0], np.cumsum(sizes)))
    flat = np.arange(int(bounds[-1])) - np.repeat(bounds[:-1] - lo, sizes)
    rho, theta = _tls_lines(points, flat, bounds)
    lines = np.column_stack((rho, theta))
    return lines[np.isfinite(rho)]


def _line_information_cov(xy: np.ndarray, cov: np.ndarray, w: np.ndarray, rho: float, theta: float,
                          model_sigma: float) -> np.ndarray | None:
    """Covariance of a responsibility-weighted line: inverse EIF information (eqs. 33-38).

    ``I = sum_i E_ij H_i H_i^T / s_i^2`` with ``H_i = (-1, -x sin + y cos)``
    and ``s_i^2 = G^T Cov_i G + model_sigma^2``. None when singular (all
    weight on one spot).
    """
    c, s = np.cos(theta), np.sin(theta)
    s2 = cov[:, 0, 0] * c * c + 2.0 * cov[:, 0, 1] * c * s + cov[:, 1, 1] * s * s + model_sigma**2
    q = w / np.maximum(s2, _TINY)
    h = -xy[:, 0] * s + xy[:, 1] * c
    i11, i12, i22 = q.sum(), -(q @ h), q @ (h * h)
    det = i11 * i22 - i12 * i12
    if not det > 1e-12 * max(i11 * i22, 1e-300):
        return None
    return np.array([[i22, -i12], [-i12, i11]]) / det


# --------------------------------------------------------------------------
# The segmenter
# --------------------------------------------------------------------------

#: The last stage of a Mahalanobis EM refines the found lines with the
#: per-point variances (about 0.011 m for a SICK point), finer than ``sigma``:
#: it converges at §8.1's 0.01 m however loose ``EM.conv_diff`` is.
_REFINE_CONV_DIFF = 0.01


@dataclass(frozen=True)
class EM:
    """EM segmenter (thesis §5.5, §7.5; defaults §8.1 and §7.5).

    Parameters
    ----------
    sigma : float
        Common residual standard deviation of eq. 54, m (§7.5: 0.02). With a
        MahalanobisGate each point uses its own variance instead.
    z_max : float, optional
        Phantom density ``1 / z_max``, m (the thesis's 8.1 m maximum range).
        ``None`` (the default) uses the scan's farthest point, so that the
        phantom stays a uniform density over the ranges actually measured,
        whatever the sensor.
    init : {"random", "grid_big", "grid_medium", "grid_small"}
        Initial model (§7.5; §8.1 uses the medium grid). ``random`` starts
        with ``num_new_lines`` random two-point lines.
    init_lines : tuple of Line, optional
        A warm start (§9.2): these lines replace ``init``, e.g. the previous
        scan's lines. See :meth:`with_warm_start`.
    num_new_lines : int
        Random two-point lines added after each convergence (§7.5: 3-8;
        the time measurements use 3).
    pair_span : int, optional
        The second point of a random line is at most this many positions
        from the first in scan order. ``None`` draws both anywhere, as the
        thesis does; then a line rarely has both points on one short wall
        (two points of a 20-point box face among 360: 0.3 %), and walls
        are found only by chance.
    seed_from_phantom : bool
        Draw the first point of each added line among the points whose most
        likely model is the phantom: the points the model does not yet
        explain. ``False`` draws from all points (the thesis). The thesis
        rejects a *systematic* search for new lines as too slow (§5.5);
        this costs nothing, since the phantom expectations are at hand.
    seed_runs : bool
        After each convergence, also add the TLS line of every piece of the
        stretches of unexplained points (:func:`_unexplained_lines`): points
        the model reading gives to the phantom or to a line in a run of fewer
        than ``min_points`` points, in stretches of consecutive positions cut
        where the gate splits them (§5.2's split at the point farthest from
        the chord). Not in the thesis, whose fixed ``num_new_lines`` random
        lines leave a scan of many short walls mostly unexplained when
        §8.1's 20 iterations run out. ``False`` adds the random lines only
        (the thesis). See ``switch_cost`` for the figures.
    switch_cost : float, optional
        The reading by runs (:func:`run_labels`): a point's model is read
        from the most likely labelling of the whole scan in beam order, where
        a change of model between consecutive points costs ``switch_cost``
        nats (3: a change about every 20 points, ``e^-3 = 0.05``), and a run
        of one line shorter than ``min_points`` is given to no line. It is
        the reading of the final groups and of the unexplained points at
        each convergence. ``None`` is the thesis's ``generatePointgroups``:
        each point to its most likely line on its own, when that line's
        responsibility is at least ``min_responsibility``. Not in the thesis:
        with tens of lines in the model every line crosses many walls, and
        the points of a short wall near a crossing went one by one to the
        lines that pass within a few sigma of them, in pieces too small to
        keep. Measured (issue #4 acceptance, TP / FP, Euclidean gate; the
        full table is in docs/segmenters-hough-em.md): random polygons
        0.882 / 0.101 with pieces of 7 unexplained points as seeds and the
        per-point reading, 0.935 / 0.069 with both changes and
        ``covered_share`` = 1. It reads the points as a scan, in beam
        order (as :class:`~probseg.gaussian.ScanPoints` of a scan are); a
        cloud without beam order wants ``None``, and ``seed_runs=False``.
    max_iterations : int
        Max. Iterations (§8.1: 20). Checked at convergences only.
    max_convergences : int
        Stop after this many convergences (not given in the thesis).
    conv_diff : float
        Convergence Threshold, m, see :func:`em_fit`: 0.025, the top of the
        thesis's range (§7.5: 0.005-0.025 m); §8.1 uses 0.01. EM here only
        groups the points: every segment's line is fitted again to its
        members (§6.2), so the threshold need not be finer than the noise.
        What it sets is how many convergences, and so how many rounds of
        new lines, fit into ``max_iterations``: a diagonal grid line that
        turns half a degree a pass for 20 passes toward one short wall ends
        a whole run at 0.01 m before any line is added. Over 24 laboratory
        scans 0.01 m finds 0.867 of the walls and 0.025 m finds 0.992, with
        fewer passes (26.2 to 19.0 a scan); `EM(conv_diff=0.01)` is §8.1.
    equ_diff, equ_angle : float
        EQU_DIFF: near-duplicate lines (m, rad); not given in the thesis.
    max_ep_mean : float
        Maximum Phantom Expectation Mean (§8.1: 0.04), for a scan of
        ``ep_mean_points`` points.
    ep_mean_points : int, optional
        The scan size ``max_ep_mean`` was set for: the thesis's 361 beams,
        where 0.04 is about 14 points the model leaves to the phantom. A scan
        of ``N`` more points stops below ``max_ep_mean * ep_mean_points / N``,
        the same count: on a 1081-beam scan 0.04 would let a 40-point wall
        go unexplained (simulated Hokuyo corridor, 24 scans: TP 0.871 →
        0.929, FP 0.044 → 0.037, 13.9 → 17.1 passes). Smaller scans keep
        ``max_ep_mean``. None: ``max_ep_mean`` whatever the scan size.
    max_ep_maxima : int
        Number of Phantom Expectation Maxima (§8.1: 3).
    min_points : int
        Minimum Number of Points (§8.1: 5), also NUM_MIN_VOTES.
    max_distance : float, optional
        Point-line distance of the default Euclidean gate for the final
        groups, m; ``None`` means ``3 * sigma``.
    min_responsibility : float
        With ``switch_cost=None``: a point joins its most likely line only
        when that line's responsibility is at least this (and more than the
        phantom's).
    iteration_cap : int
        Hard limit on E/M passes in total.
    covered_share : float
        At a convergence, a line is dropped when the gate accepts this share
        of its points for other lines (competing lines, Fig. 19); EM
        then goes on without counting the convergence. Not in the thesis,
        whose parameter test (EQU_DIFF) misses two lines that split a short
        wall at slightly different angles. The default 1 drops only a line
        all of whose points another line explains: the reading by runs gives
        a wall that two competing lines share to one of them, and a lower
        share dropped the line of a short wall whose points lie within the
        gate of a crossing line (0.8, the default before the reading by runs:
        random polygons 0.920 / 0.077 against 0.935 / 0.069).
    sigma_floor : bool
        With a MahalanobisGate: while EM searches (all stages with model
        management), ``sigma`` is a floor under the per-point standard
        deviations; one last stage from the found model then runs with the
        per-point variances alone. The thesis finds EM unusable below
        ``sigma`` = 0.018 m (§7.5: short walls fragment into lines through
        two or three points), and a SICK point's own standard deviation with
        ``model_sigma`` = 0.01 is about 0.011 m. ``False`` uses the per-point
        variances throughout.

    Notes
    -----
    A passed gate replaces the default in every thresholded decision: it
    decides the final membership, and a MahalanobisGate also switches the
    E and M steps to per-point variances ``alpha^T Cov_P alpha +
    model_sigma^2``, and the membership test to eq. 46 with the line's
    covariance from the responsibility-weighted EIF information.
    """

    sigma: float = 0.02
    z_max: float | None = None
    init: str = "grid_medium"
    init_lines: tuple[Line, ...] | None = None
    num_new_lines: int = 3
    pair_span: int | None = 5
    seed_from_phantom: bool = True
    seed_runs: bool = True
    switch_cost: float | None = 3.0
    max_iterations: int = 20
    max_convergences: int = 10
    conv_diff: float = 0.025
    equ_diff: float = 0.05
    equ_angle: float = float(np.deg2rad(3.0))
    max_ep_mean: float = 0.04
    ep_mean_points: int | None = 361
    max_ep_maxima: int = 3
    min_points: int = 5
    max_distance: float | None = None
    min_responsibility: float = 0.5
    iteration_cap: int = 200
    sigma_floor: bool = True
    covered_share: float = 1.0

    name: ClassVar[str] = "em"
    filters_outliers: ClassVar[bool] = True
    refines_ends: ClassVar[bool] = True

    def __post_init__(self) -> None:
        if self.init not in INITS:
            raise ConfigError(f"unknown EM init {self.init!r}; use one of {', '.join(INITS)}")
        for attr in ("sigma", "z_max", "conv_diff", "equ_diff", "equ_angle"):
            value = getattr(self, attr)
            if attr == "z_max" and value is None:
                continue
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"EM.{attr} must be finite and > 0, got {value!r}")
        for attr, low in (("num_new_lines", 0), ("max_iterations", 1), ("max_convergences", 1),
                          ("max_ep_maxima", 0), ("min_points", 2), ("iteration_cap", 1)):
            value = getattr(self, attr)
            if int(value) != value or value < low:
                raise ConfigError(f"EM.{attr} must be an integer >= {low}, got {value!r}")
        if not (0.0 <= self.max_ep_mean <= 1.0):
            raise ConfigError(f"EM.max_ep_mean must be in [0, 1], got {self.max_ep_mean!r}")
        if self.ep_mean_points is not None and (isinstance(self.ep_mean_points, bool)
                                                or int(self.ep_mean_points) != self.ep_mean_points
                                                or self.ep_mean_points < 1):
            raise ConfigError(f"EM.ep_mean_points must be None or an integer >= 1, got {self.ep_mean_points!r}")
        if self.pair_span is not None and (int(self.pair_span) != self.pair_span or self.pair_span < 1):
            raise ConfigError(f"EM.pair_span must be None or an integer >= 1, got {self.pair_span!r}")
        if not isinstance(self.seed_runs, (bool, np.bool_)):
            raise ConfigError(f"EM.seed_runs must be True or False, got {self.seed_runs!r}")
        if self.switch_cost is not None and (isinstance(self.switch_cost, bool)
                                             or not isinstance(self.switch_cost, (int, float, np.number))
                                             or not (np.isfinite(self.switch_cost) and self.switch_cost >= 0)):
            raise ConfigError(f"EM.switch_cost must be None or a finite number >= 0, got {self.switch_cost!r}")
        if not (0.0 < self.covered_share <= 1.0):
            raise ConfigError(f"EM.covered_share must be in (0, 1], got {self.covered_share!r}")
        if not (0.0 <= self.min_responsibility <= 1.0):
            raise ConfigError(f"EM.min_responsibility must be in [0, 1], got {self.min_responsibility!r}")
        if self.max_distance is not None and not (np.isfinite(self.max_distance) and self.max_distance > 0):
            raise ConfigError(f"EM.max_distance must be finite and > 0, got {self.max_distance!r}")
        if self.init_lines is not None:
            object.__setattr__(self, "init_lines", tuple(self.init_lines))
            for ln in self.init_lines:
                if not isinstance(ln, Line):
                    raise ConfigError(f"EM.init_lines must hold Line objects, got {type(ln).__name__}")

    def with_warm_start(self, lines: Sequence[Line] | Grouping) -> "EM":
        """A copy that starts from ``lines`` (§9.2), e.g. the previous scan's.

        ``lines`` may be Lines or a previous :class:`Grouping` (its groups'
        line hypotheses are used).
        """
        if isinstance(lines, Grouping):
            lines = [g.line for g in lines.groups if g.line is not None]
        return dataclasses.replace(self, init_lines=tuple(lines))

    def default_gate(self) -> EuclideanGate:
        """``EuclideanGate(max_distance or 3 * sigma)``."""
        return EuclideanGate(self.max_distance if self.max_distance is not None else 3.0 * self.sigma)

    def _labels(self, E: np.ndarray, Ep: np.ndarray) -> np.ndarray:
        """Each point's model as this EM reads it (:attr:`switch_cost`), -1 for the phantom."""
        if self.switch_cost is None or E.shape[1] == 0:
            return _point_labels(E, Ep)
        return run_labels(E, Ep, self.switch_cost)

    def _initial_model(self, xy: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        if self.init_lines is not None:
            return np.array([[ln.rho, ln.theta] for ln in self.init_lines], dtype=np.float64).reshape(-1, 2)
        if self.init == "random":
            return _random_lines(xy, self.num_new_lines, rng, None, self.pair_span)
        return grid_lines(self.init)

    def groups(self, points: ScanPoints, gate: Gate | None = None, rng: Any = None) -> Grouping:
        """Run EM with model management and read the groups off the final model.

        Returns
        -------
        Grouping
            One group per final model line that is the most likely model of at
            least ``min_points`` accepted points, with that line (covariance
            from the weighted EIF information when the gate needs variances,
            zeros otherwise). Diagnostics: ``iterations``, ``convergences``,
            ``stopped_by`` (``phantom_mean``, ``phantom_maxima``,
            ``max_iterations``, ``max_convergences``, ``iteration_cap`` or
            ``no_points``), ``final_iterations`` (passes of the last,
            per-point-variance stage; 0 without it), ``ep_mean`` and ``n_ep_maxima`` per convergence,
            ``n_initial_lines``, ``lines_added`` (``run_lines_added`` of them
            from :attr:`seed_runs`), ``dropped_zero``,
            ``dropped_equal``, ``dropped_covered``, ``dropped_min_voted``, ``lines`` (final
            ``(rho, theta)``, normal form), ``responsibilities`` (N, J),
            ``phantom`` (N,), ``discarded_groups`` (lines with too few
            points), ``phantom_points`` (points the reading gives to the
            phantom), ``short_run_points`` (points the reading by runs gives
            to a line in a run shorter than ``min_points``, left out; 0 with
            ``switch_cost=None``), ``rejected_points`` (by responsibility or gate),
            ``unassigned`` (beam indices in no group) and ``n_unassigned``.
        """
        gate = self.default_gate() if gate is None else gate
        rng = as_generator(rng)
        xy = points.xy
        n = len(points)
        max_ep_mean = self.max_ep_mean
        if self.ep_mean_points is not None and n > self.ep_mean_points:
            max_ep_mean *= self.ep_mean_points / n  # the same count of unexplained points
        mahal = bool(gate.needs_variance)
        model_sigma = float(getattr(gate, "model_sigma", 0.0)) if mahal else 0.0
        cov = points.cov if mahal else None
        floor = self.sigma if (mahal and self.sigma_floor) else 0.0
        z_max = self.z_max if self.z_max is not None else max(float(np.max(points.ranges)) if n else 1.0, 1e-3)
        fit_args = dict(sigma=self.sigma, cov=cov, model_sigma=model_sigma, z_max=z_max,
                        conv_diff=self.conv_diff, equ_diff=self.equ_diff, equ_angle=self.equ_angle,
                        sigma_floor=floor)
        model = self._initial_model(xy, rng)
        diag: dict[str, Any] = {"n_initial_lines": int(model.shape[0]), "ep_mean": [], "n_ep_maxima": [],
                                "lines_added": 0, "run_lines_added": 0, "dropped_zero": 0, "dropped_equal": 0,
                                "dropped_covered": 0, "dropped_min_voted": 0}
        passes = convergences = 0
        stopped_by = "no_points" if n == 0 else ""
        while n and not stopped_by:
            fit = em_fit(xy, model, max_iterations=self.iteration_cap - passes, **fit_args)
            passes += fit.iterations
            diag["dropped_zero"] += fit.dropped_zero
            diag["dropped_equal"] += fit.dropped_equal
            alpha, beta = fit.alpha, fit.beta
            if not fit.converged:
                stopped_by = "iteration_cap"
                model = np.column_stack((beta, np.arctan2(alpha[:, 1], alpha[:, 0])))
                break
            E, Ep = fit.responsibilities, fit.phantom
            if beta.size > 1:
                # Competing lines (Fig. 19): drop a line whose points another
                # explains; the survivor must then take them over, so the model
                # has not converged yet: go on without counting a convergence.
                keep = _drop_covered(points, alpha, beta, E, Ep, gate, self.covered_share)
                if not keep.all():
                    diag["dropped_covered"] += int((~keep).sum())
                    model = np.column_stack((beta[keep], np.arctan2(alpha[keep, 1], alpha[keep, 0])))
                    if passes >= self.iteration_cap:
                        stopped_by = "iteration_cap"
                    continue
            convergences += 1
            # terminateMinVoted: lines that are the most likely model of too few points.
            if beta.size:
                best = np.argmax(E, axis=1)
                line_wins = E[np.arange(n), best] > Ep
                votes = np.bincount(best[line_wins], minlength=beta.size)
                keep = votes >= self.min_points
                diag["dropped_min_voted"] += int((~keep).sum())
                alpha, beta = alpha[keep], beta[keep]
                s2 = _variances(alpha, cov, self.sigma, model_sigma, floor)
                E, Ep = em_expectations(xy, alpha, beta, s2, z_max)
            ep_mean = float(Ep.mean())
            n_ep_max = int(np.count_nonzero(Ep >= (E.max(axis=1) if beta.size else 0.0)))
            diag["ep_mean"].append(ep_mean)
            diag["n_ep_maxima"].append(n_ep_max)
            if ep_mean < max_ep_mean:
                stopped_by = "phantom_mean"
            elif n_ep_max < self.max_ep_maxima:
                stopped_by = "phantom_maxima"
            elif passes >= self.max_iterations:
                stopped_by = "max_iterations"
            elif convergences >= self.max_convergences:
                stopped_by = "max_convergences"
            elif passes >= self.iteration_cap:
                stopped_by = "iteration_cap"
            theta = np.arctan2(alpha[:, 1], alpha[:, 0])
            model = np.column_stack((beta, theta))
            if not stopped_by:
                unexplained = Ep >= (E.max(axis=1) if beta.size else 0.0)
                seeds = np.flatnonzero(unexplained) if self.seed_from_phantom else None
                new = _random_lines(xy, self.num_new_lines, rng, seeds, self.pair_span)
                if self.seed_runs:
                    labels = self._labels(E, Ep)
                    free = (labels < 0) | _short_runs(labels, self.min_points)
                    runs = _unexplained_lines(points, free, gate, self.min_points)
                    diag["run_lines_added"] += int(runs.shape[0])
                    new = np.concatenate((runs, new))
                diag["lines_added"] += int(new.shape[0])
                model = np.concatenate((model, new))
        diag["final_iterations"] = 0
        if n and floor > 0 and model.shape[0]:
            # Last stage: the per-point variances alone refine the found lines.
            fit = em_fit(xy, model, max_iterations=max(self.iteration_cap - passes, 1),
                         **{**fit_args, "sigma_floor": 0.0, "conv_diff": min(self.conv_diff, _REFINE_CONV_DIFF)})
            diag["final_iterations"] = fit.iterations
            diag["dropped_zero"] += fit.dropped_zero
            diag["dropped_equal"] += fit.dropped_equal
            model = np.column_stack((fit.beta, np.arctan2(fit.alpha[:, 1], fit.alpha[:, 0])))
        diag["iterations"] = passes
        diag["convergences"] = convergences
        diag["stopped_by"] = stopped_by
        if n == 0:
            model = np.zeros((0, 2))
        return self._read_groups(points, model, gate, cov, model_sigma, z_max, diag)

    def _read_groups(self, points: ScanPoints, model: np.ndarray, gate: Gate, cov: np.ndarray | None,
                     model_sigma: float, z_max: float, diag: dict[str, Any]) -> Grouping:
        """generatePointgroups: each point to its line in the reading (:attr:`switch_cost`), if the gate accepts it."""
        xy = points.xy
        n = len(points)
        alpha, beta = _as_model(model)
        s2 = _variances(alpha, cov, self.sigma, model_sigma)
        E, Ep = em_expectations(xy, alpha, beta, s2, z_max) if n else (np.zeros((0, beta.size)), np.zeros(0))
        theta = np.arctan2(alpha[:, 1], alpha[:, 0])
        diag["lines"] = np.column_stack((beta, theta)) if beta.size else np.zeros((0, 2))
        diag["responsibilities"] = E
        diag["phantom"] = Ep
        assigned = np.full(n, -1)
        phantom_points = rejected = short_run_points = 0
        if beta.size and n and self.switch_cost is not None:
            assigned = run_labels(E, Ep, self.switch_cost)
            phantom_points = int(np.count_nonzero(assigned < 0))
        elif beta.size and n:
            best = np.argmax(E, axis=1)
            e_best = E[np.arange(n), best]
            wins = e_best > Ep
            phantom_points = int((~wins).sum())
            ok = wins & (e_best >= self.min_responsibility)
            assigned[ok] = best[ok]
            rejected = int((wins & ~ok).sum())
        else:
            phantom_points = n
        line_covs: list[np.ndarray | None] = [None] * beta.size
        for j in range(beta.size):
            members = np.flatnonzero(assigned == j)
            if not members.size:
                continue
            if gate.needs_variance:
                line_covs[j] = _line_information_cov(xy[members], points.cov[members], E[members, j],
                                                     float(beta[j]), float(theta[j]), model_sigma)
                d, var = point_line_residual_variance(xy[members], points.cov[members], float(beta[j]),
                                                      float(theta[j]), line_covs[j])
                ok = np.asarray(gate.accept(d, var), dtype=bool)
            else:
                d = xy[members] @ alpha[j] - beta[j]
                ok = np.asarray(gate.accept(d, ranges=points.ranges[members]), dtype=bool)
            rejected += int((~ok).sum())
            assigned[members[~ok]] = -1
        if self.switch_cost is not None:
            # After the gate, whose rejections end runs: a run this short
            # is no wall's, and drop_small would only lose it later.
            short = _short_runs(assigned, self.min_points)
            short_run_points = int(np.count_nonzero(short))
            assigned[short] = -1
        groups: list[PointGroup] = []
        discarded = 0
        for j in range(beta.size):
            members = np.flatnonzero(assigned == j)
            if members.size < self.min_points or np.all(xy[members] == xy[members[:1]]):
                # too few points, or all at one spot: no line
                discarded += 1
                assigned[members] = -1
                continue
            groups.append(PointGroup(indices=np.sort(points.indices[members]),
                                     line=Line.from_params(float(beta[j]), float(theta[j]), line_covs[j])))
        groups.sort(key=lambda g: int(g.indices[0]))
        diag["discarded_groups"] = discarded
        diag["phantom_points"] = phantom_points
        diag["short_run_points"] = short_run_points
        diag["rejected_points"] = rejected
        diag["unassigned"] = np.asarray(points.indices[assigned < 0])
        diag["n_unassigned"] = int((assigned < 0).sum())
        return Grouping(groups=tuple(groups), diagnostics=diag)
