"""Points as Gaussians: covariance propagation and residual variances (thesis §3.3).

The generic tool is :func:`propagate`, first-order propagation of a Gaussian
through any function written in ``jax.numpy`` (eqs. 28-32). Eq. 32 of the
thesis writes ``Sigma_u^{-1}``; the correct first-order result is
``J Sigma_u J^T`` with the covariance itself, which is what is computed here.

The per-scan hot paths (polar to Cartesian for all points, point-line residual
variances) are closed-form numpy. Tests check them against the jax Jacobians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ._jax import jax_modules, x64
from .errors import CovarianceError, NonFiniteError, ShapeError
from .geometry import check_covariance
from .scan import Scan

__all__ = [
    "ScanPoints",
    "propagate",
    "polar_to_cartesian",
    "point_line_jacobians",
    "point_line_jacobians_polar",
    "point_line_residual_variance",
    "point_point_difference",
    "mahalanobis_squared",
]


def propagate(f: Callable[[Any], Any], mean: Any, cov: Any) -> tuple[np.ndarray, np.ndarray]:
    """First-order propagation of a Gaussian through ``f`` (eqs. 28-32).

    Parameters
    ----------
    f : callable
        A function of one vector written with ``jax.numpy``; it may return a
        scalar or a vector.
    mean : array_like, shape (n,)
        Mean of the input.
    cov : array_like, shape (n, n)
        Covariance of the input.

    Returns
    -------
    mean_out : ndarray, shape (m,)
        ``f(mean)`` (eq. 31).
    cov_out : ndarray, shape (m, m)
        ``J cov J^T`` with ``J = jacfwd(f)(mean)`` (eq. 32, with the typo
        ``Sigma^{-1}`` corrected to ``Sigma``).

    Raises
    ------
    NonFiniteError, CovarianceError, ShapeError
    """
    mu = np.atleast_1d(np.asarray(mean, dtype=np.float64))
    if mu.ndim != 1:
        raise ShapeError(f"mean must be a vector, got shape {mu.shape}")
    if not np.all(np.isfinite(mu)):
        raise NonFiniteError("mean holds NaN or infinity")
    sigma = check_covariance(np.atleast_2d(cov), mu.size, "cov")
    jax, jnp = jax_modules()
    with x64():
        x = jnp.asarray(mu)
        y = jnp.atleast_1d(f(x))
        J = jnp.atleast_2d(jax.jacfwd(lambda v: jnp.atleast_1d(f(v)))(x))
        out = np.asarray(y, dtype=np.float64)
        J = np.asarray(J, dtype=np.float64).reshape(out.size, mu.size)
    if not (np.all(np.isfinite(out)) and np.all(np.isfinite(J))):
        raise NonFiniteError(f"f or its Jacobian is not finite at the mean {mu.tolist()}")
    cov_out = J @ sigma @ J.T
    return out, 0.5 * (cov_out + cov_out.T)


def polar_to_cartesian(
    ranges: np.ndarray, angles: np.ndarray, polar_cov: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Cartesian means and covariances of polar points, all at once.

    ``x = r cos(phi)``, ``y = r sin(phi)``; the covariance is ``J S J^T`` with
    ``J = [[cos, -r sin], [sin, r cos]]`` (eq. 27 with the Jacobian of eq. 29).

    Parameters
    ----------
    ranges, angles : ndarray, shape (N,)
    polar_cov : ndarray, shape (N, 2, 2)
        Covariances in (range, bearing) order.

    Returns
    -------
    xy : ndarray, shape (N, 2)
    cov : ndarray, shape (N, 2, 2)
    """
    r = np.asarray(ranges, dtype=np.float64)
    a = np.asarray(angles, dtype=np.float64)
    P = np.asarray(polar_cov, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    xy = np.empty(r.shape + (2,))
    xy[:, 0] = r * c
    xy[:, 1] = r * s
    # J P J^T with J = [[c, -r s], [s, r c]], written out per entry: a batched
    # (N, 2, 2) matmul costs several times more for these small matrices.
    rs, rc = r * s, r * c
    p00, p01, p10, p11 = P[:, 0, 0], P[:, 0, 1], P[:, 1, 0], P[:, 1, 1]
    jp00, jp01 = c * p00 - rs * p10, c * p01 - rs * p11
    jp10, jp11 = s * p00 + rc * p10, s * p01 + rc * p11
    cov = np.empty(r.shape + (2, 2))
    cov[:, 0, 0] = jp00 * c - jp01 * rs
    cov[:, 1, 1] = jp10 * s + jp11 * rc
    cov[:, 0, 1] = 0.5 * ((jp00 * s + jp01 * rc) + (jp10 * c - jp11 * rs))
    cov[:, 1, 0] = cov[:, 0, 1]
    return xy, cov


def _cartesian_of_diagonal(
    r: np.ndarray, a: np.ndarray, var_r: np.ndarray, var_phi: float
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`polar_to_cartesian` for ``polar_cov = diag(var_r, var_phi)`` (eq. 44), fewer passes."""
    c, s = np.cos(a), np.sin(a)
    rs, rc = r * s, r * c
    xy = np.empty(r.shape + (2,))
    xy[:, 0] = rc
    xy[:, 1] = rs
    ac, as_ = var_r * c, var_r * s
    bs, bc = var_phi * rs, var_phi * rc
    cov = np.empty(r.shape + (2, 2))
    cov[:, 0, 0] = ac * c + bs * rs
    cov[:, 1, 1] = as_ * s + bc * rc
    cov[:, 0, 1] = ac * s - bs * rc
    cov[:, 1, 0] = cov[:, 0, 1]
    return xy, cov


def _points_kernel() -> Callable[..., Any] | None:
    """The compiled :meth:`ScanPoints._of_valid_beams`, or None for the numpy path."""
    # Imported here: probseg._compiled imports the gates, which import this module.
    from . import _compiled

    kernels = _compiled.kernels("preprocess")
    return None if kernels is None else kernels["diagonal_points"]


@dataclass(frozen=True, eq=False)
class ScanPoints:
    """Valid points of a scan as Gaussians, in beam order.

    Attributes
    ----------
    xy : ndarray, shape (N, 2)
        Cartesian means, m.
    cov : ndarray, shape (N, 2, 2)
        Cartesian covariances.
    polar : ndarray, shape (N, 2)
        (range, bearing) means.
    polar_cov : ndarray, shape (N, 2, 2)
        Polar covariances ``diag(sigma_r^2, sigma_phi^2)`` (eq. 44).
    indices : ndarray of int, shape (N,)
        Beam indices into the original scan, strictly increasing.
    """

    xy: np.ndarray
    cov: np.ndarray
    polar: np.ndarray
    polar_cov: np.ndarray
    indices: np.ndarray

    @classmethod
    def from_scan(cls, scan: Scan, indices: Any = None) -> "ScanPoints":
        """Points of the valid beams of ``scan``, or of the given beam indices.

        Parameters
        ----------
        scan : Scan
        indices : array_like of int, optional
            Beam indices to keep (for example the survivors of the outlier
            filter). They must be valid beams of the scan.

        Raises
        ------
        ShapeError
            When an index is out of range, not a valid beam, or not increasing.
        """
        if indices is None:
            keep = np.flatnonzero(scan.valid)
        else:
            raw = np.asarray(indices)
            if raw.ndim != 1:
                raise ShapeError(f"indices must be 1-D, got shape {raw.shape}")
            if raw.size and not np.issubdtype(raw.dtype, np.integer):
                whole = np.asarray(raw, dtype=np.float64)
                if not np.all(np.isfinite(whole) & (whole == np.round(whole))):
                    raise ShapeError(f"indices must be whole beam indices, got {raw[:5].tolist()}...")
            beams = raw.astype(np.intp)
            if beams.size > 1 and np.any(np.diff(beams) <= 0):
                raise ShapeError("indices must be strictly increasing")
            # Beam indices, not positions: a sub-scan's beams keep their numbers.
            keep = np.searchsorted(scan.indices, beams)
            found = (keep < scan.n_beams) & (scan.indices.take(np.minimum(keep, max(scan.n_beams - 1, 0)))
                                             == beams) if scan.n_beams else np.zeros(beams.size, bool)
            missing = np.flatnonzero(~found)
            if missing.size:
                raise ShapeError(f"beam index {int(beams[missing[0]])} is not among the scan's beams")
            invalid = np.flatnonzero(~scan.valid[keep])
            if invalid.size:
                raise ShapeError(f"beam {int(beams[invalid[0]])} is not a valid reading")
        return cls._of_valid_beams(scan, keep)

    @classmethod
    def _of_valid_beams(cls, scan: Scan, keep: np.ndarray) -> "ScanPoints":
        """Points of the beams at the positions ``keep``, which must be valid and increasing.

        No check: for callers whose positions are valid by construction (the
        pipeline's range filter). The scan checked its beams and the sensor
        model builds valid covariances, so the per-point checks of
        :meth:`from_polar` are skipped too.
        """
        r = scan.ranges.take(keep)
        a = scan.angles.take(keep)
        sensor = scan.sensor
        var_r = sensor.range_sigma(r) ** 2
        var_phi = sensor.sigma_bearing**2
        kernel = _points_kernel()
        if (kernel is not None and isinstance(var_r, np.ndarray) and var_r.shape == r.shape
                and r.dtype == a.dtype == var_r.dtype == np.float64):
            # Some twenty array passes in one: the kernel takes numpy's
            # cosines, sines and variances, so the numbers are the same.
            xy, cov, polar, pc = kernel(r, a, np.cos(a), np.sin(a), var_r, float(var_phi))
            return cls(xy=xy, cov=cov, polar=polar, polar_cov=pc, indices=scan.indices.take(keep))
        pc = np.zeros(r.shape + (2, 2))
        pc[:, 0, 0] = var_r
        pc[:, 1, 1] = var_phi
        xy, cov = _cartesian_of_diagonal(r, a, var_r, var_phi)
        polar = np.empty(r.shape + (2,))
        polar[:, 0] = r
        polar[:, 1] = a
        return cls(xy=xy, cov=cov, polar=polar, polar_cov=pc, indices=scan.indices.take(keep))

    @classmethod
    def from_polar(cls, ranges: Any, angles: Any, polar_cov: Any, indices: Any = None) -> "ScanPoints":
        """Points from polar means and covariances.

        Raises
        ------
        ShapeError, NonFiniteError, CovarianceError
        """
        r = np.asarray(ranges, dtype=np.float64).ravel()
        a = np.asarray(angles, dtype=np.float64).ravel()
        if r.shape != a.shape:
            raise ShapeError(f"ranges ({r.size}) and angles ({a.size}) differ in length")
        bad = np.flatnonzero(~(np.isfinite(r) & np.isfinite(a)))
        if bad.size:
            raise NonFiniteError(f"point {int(bad[0])} has a non-finite range or angle")
        pc = np.asarray(polar_cov, dtype=np.float64)
        if pc.shape != (r.size, 2, 2):
            raise ShapeError(f"polar_cov must have shape ({r.size}, 2, 2), got {pc.shape}")
        check_covariance(pc, 2, "polar_cov")
        idx = np.arange(r.size, dtype=np.intp) if indices is None else np.asarray(indices, dtype=np.intp)
        if idx.shape != r.shape:
            raise ShapeError(f"indices ({idx.size}) and ranges ({r.size}) differ in length")
        if idx.size > 1 and np.any(np.diff(idx) <= 0):
            raise ShapeError("indices must be strictly increasing (they are beam indices in scan order)")
        return cls._build(r, a, pc, idx)

    @classmethod
    def _build(cls, r: np.ndarray, a: np.ndarray, pc: np.ndarray, idx: np.ndarray) -> "ScanPoints":
        xy, cov = polar_to_cartesian(r, a, pc)
        return cls(xy=xy, cov=cov, polar=np.column_stack((r, a)), polar_cov=pc, indices=idx)

    def __len__(self) -> int:
        return int(self.indices.size)

    @property
    def ranges(self) -> np.ndarray:
        """Measured ranges, m."""
        return self.polar[:, 0]

    @property
    def angles(self) -> np.ndarray:
        """Beam angles, rad."""
        return self.polar[:, 1]

    def take(self, positions: Any) -> "ScanPoints":
        """The points at the given positions (not beam indices) of this set."""
        p = np.asarray(positions)
        if p.dtype != bool and p.size and (p.min() < 0 or p.max() >= len(self)):
            bad = p[(p < 0) | (p >= len(self))].ravel()[0]
            raise ShapeError(f"position {int(bad)} is outside these {len(self)} points")
        if p.dtype == bool or p.ndim != 1:
            return ScanPoints(self.xy[p], self.cov[p], self.polar[p], self.polar_cov[p], self.indices[p])
        # ndarray.take gathers rows several times faster than fancy indexing, same result.
        return ScanPoints(self.xy.take(p, axis=0), self.cov.take(p, axis=0), self.polar.take(p, axis=0),
                          self.polar_cov.take(p, axis=0), self.indices.take(p))

    def positions_of(self, beam_indices: Any) -> np.ndarray:
        """Positions in this set of the given beam indices.

        Raises
        ------
        ShapeError
            When a beam index is not in this set.
        """
        b = np.asarray(beam_indices, dtype=np.intp)
        if b.size == 0:
            return np.zeros(b.shape, dtype=np.intp)
        if len(self) == 0:
            raise ShapeError(f"beam index {int(b.flat[0])} is not among these points (there are none)")
        pos = np.searchsorted(self.indices, b)
        # mode="clip" maps a position past the end to the last point, which then differs.
        found = self.indices.take(pos, mode="clip") == b
        if not found.all():
            raise ShapeError(f"beam index {int(b[~found].flat[0])} is not among these points")
        return pos


def point_line_jacobians(xy: np.ndarray, theta: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians of ``d = x cos(theta) + y sin(theta) - rho``, Cartesian points.

    Returns
    -------
    H : ndarray, shape (N, 2)
        ``dd/d(rho, theta) = (-1, -x sin(theta) + y cos(theta))``.
    G : ndarray, shape (N, 2)
        ``dd/d(x, y) = (cos(theta), sin(theta))``.

    Notes
    -----
    In polar point coordinates (eq. 43) ``G`` becomes
    ``(cos(phi - theta), -r sin(phi - theta))``; the two agree through the
    polar-to-Cartesian Jacobian, which a test checks against jax.
    """
    p = np.asarray(xy, dtype=np.float64)
    t = np.asarray(theta, dtype=np.float64)
    c, s = np.cos(t), np.sin(t)
    H = np.empty(p.shape)
    H[:, 0] = -1.0
    H[:, 1] = -p[:, 0] * s + p[:, 1] * c
    G = np.empty(p.shape)
    G[:, 0] = c
    G[:, 1] = s
    return H, G


def point_line_jacobians_polar(
    polar: np.ndarray, theta: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians of the point-line residual for polar points (eq. 43).

    The residual is ``f = r sin(phi) sin(theta) + r cos(phi) cos(theta) - rho``
    (eq. 10), that is ``r cos(phi - theta) - rho``.

    Parameters
    ----------
    polar : ndarray, shape (N, 2)
        (range, bearing) of the points.
    theta : float or ndarray, shape (N,)
        Normal angle of the line.

    Returns
    -------
    H : ndarray, shape (N, 2)
        ``df/d(rho_L, theta_L) = (-1, r sin(phi - theta))``.
    G : ndarray, shape (N, 2)
        ``df/d(r, phi) = (cos(phi - theta), -r sin(phi - theta))``.
    """
    p = np.asarray(polar, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ShapeError(f"polar must have shape (N, 2), got {p.shape}")
    r = p[:, 0]
    delta = p[:, 1] - np.asarray(theta, dtype=np.float64)
    c, s = np.cos(delta), np.sin(delta)
    H = np.column_stack((-np.ones_like(r), r * s))
    G = np.column_stack((c, -r * s))
    return H, G


def point_line_residual_variance(
    xy: np.ndarray, cov: np.ndarray, rho: float, theta: float, line_cov: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Signed residuals and their variances ``H^T Cov_L H + G^T Cov_P G`` (eq. 46).

    Parameters
    ----------
    xy : ndarray, shape (N, 2)
        Point means.
    cov : ndarray, shape (N, 2, 2)
        Point covariances (Cartesian).
    rho, theta : float
        The line.
    line_cov : ndarray, shape (2, 2), optional
        The line's covariance in (rho, theta) order; omitted means an exact line.

    Returns
    -------
    d : ndarray, shape (N,)
        Residuals (eq. 9).
    var : ndarray, shape (N,)
        Their first-order variances (eq. 46), treating point and line as
        independent (eq. 45).
    """
    p = np.asarray(xy, dtype=np.float64)
    cov = np.asarray(cov, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ShapeError(f"xy must have shape (N, 2), got {p.shape}")
    if cov.shape != (p.shape[0], 2, 2):
        raise ShapeError(f"cov must have shape ({p.shape[0]}, 2, 2), got {cov.shape}")
    if line_cov is not None:
        line_cov = np.asarray(line_cov, dtype=np.float64)
        if line_cov.shape != (2, 2):
            raise ShapeError(f"line_cov must have shape (2, 2), got {line_cov.shape}")
    c, s = float(np.cos(theta)), float(np.sin(theta))
    x, y = p[:, 0], p[:, 1]
    d = x * c + y * s - rho
    # G^T Cov_P G with G = (cos, sin), written out to avoid (N,2,2) temporaries;
    # the scalar products first, so that each term is one pass over the points.
    var = cov[:, 0, 0] * (c * c) + cov[:, 0, 1] * (2.0 * c * s) + cov[:, 1, 1] * (s * s)
    if line_cov is not None:
        h1 = y * c - x * s  # dd/dtheta, H = (-1, h1)
        l00, l01, l11 = float(line_cov[0, 0]), float(line_cov[0, 1]), float(line_cov[1, 1])
        # H^T Cov_L H = l00 - 2 l01 h1 + l11 h1^2
        var += (l11 * h1 - 2.0 * l01) * h1 + l00
    return d, var


def point_point_difference(
    xy_a: np.ndarray, cov_a: np.ndarray, xy_b: np.ndarray, cov_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Differences of independent Gaussian points and their covariances.

    Returns
    -------
    diff : ndarray, shape (N, 2)
        ``xy_b - xy_a``.
    cov : ndarray, shape (N, 2, 2)
        ``cov_a + cov_b``.
    """
    a = np.asarray(xy_a, dtype=np.float64)
    b = np.asarray(xy_b, dtype=np.float64)
    ca = np.asarray(cov_a, dtype=np.float64)
    cb = np.asarray(cov_b, dtype=np.float64)
    if a.shape != b.shape or a.shape[-1:] != (2,):
        raise ShapeError(f"xy_a and xy_b must both have shape (N, 2), got {a.shape} and {b.shape}")
    want = a.shape + (2,)
    if ca.shape != want or cb.shape != want:
        raise ShapeError(f"cov_a and cov_b must have shape {want}, got {ca.shape} and {cb.shape}")
    return b - a, ca + cb


def _first(mask: np.ndarray) -> int:
    """Index along the first axis of the first True entry of ``mask``."""
    if mask.ndim == 0:
        return 0
    return int(np.unravel_index(int(np.argmax(mask)), mask.shape)[0])


def _mahalanobis_fast(d: np.ndarray, S: np.ndarray) -> np.ndarray | None:
    """:func:`mahalanobis_squared` for the common case, or None to take the checked path.

    The common case is finite differences with positive variances (or 2x2
    covariances with a positive determinant). It is recognised from two
    reductions instead of the elementwise checks, which cost more than the
    arithmetic for the short batches of a split test: a NaN or infinity in
    ``d`` or ``S`` makes the control sum non-finite, and an overflow only
    sends the call to the checked path. The numbers are the checked path's.
    """
    if d.ndim == 1:
        if S.shape != d.shape or d.size == 0 or not S.min() > 0.0:
            return None
        q = d * d / S
        # A NaN or infinity in d reaches q; an infinite variance reaches the sum of S.
        return q if math.isfinite(float(q.sum()) + float(S.sum())) else None
    if d.ndim == 2 and d.shape[1] == 2 and S.shape == d.shape + (2,) and d.shape[0]:
        if not math.isfinite(float(d.sum()) + float(S.sum())):
            return None
        a, b, c = S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]
        det = a * c - b * b
        # det > 0 with a > 0 is positive definite; the symmetry test is exact
        # because every covariance probseg builds is symmetrised.
        if not (det.min() > 0.0 and a.min() > 0.0) or not np.array_equal(b, S[:, 1, 0]):
            return None
        d0, d1 = d[:, 0], d[:, 1]
        return (c * d0**2 - 2.0 * b * d0 * d1 + a * d1**2) / det
    return None


def mahalanobis_squared(diff: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distances ``d^T S^-1 d`` (eq. 13), vectorised.

    Parameters
    ----------
    diff : ndarray, shape (N,) or (N, k)
    cov : ndarray, shape (N,) or (N, k, k)
        Variances for scalar differences, covariances otherwise.
    """
    d = np.asarray(diff, dtype=np.float64)
    S = np.asarray(cov, dtype=np.float64)
    fast = _mahalanobis_fast(d, S)
    if fast is not None:
        return fast
    if not np.all(np.isfinite(d)):
        raise NonFiniteError(f"difference {_first(~np.isfinite(d))} holds NaN or infinity")
    if not np.all(np.isfinite(S)):
        raise CovarianceError(f"covariance {_first(~np.isfinite(S))} holds NaN or infinity")
    if d.ndim == 1:
        S = np.broadcast_to(S, d.shape) if S.ndim == 0 else S
        if S.shape != d.shape:
            raise ShapeError(f"variances must have the shape of the differences {d.shape}, got {S.shape}")
        if np.any(S < 0):
            raise CovarianceError(f"variance {int(np.flatnonzero(S < 0)[0])} is negative")
        # A zero variance is an exact value: distance 0 when it matches, inf otherwise.
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(S > 0, d * d / S, np.where(d == 0, 0.0, np.inf))
    k = d.shape[-1]
    if S.shape != d.shape + (k,):
        raise ShapeError(f"covariances must have shape {d.shape + (k,)} for differences of shape {d.shape}, got {S.shape}")
    if d.shape[-1] == 2 and S.shape[-2:] == (2, 2):
        # Closed-form 2x2 inverse: much faster than a batched solve for small N.
        a, b, c = S[..., 0, 0], S[..., 0, 1], S[..., 1, 1]
        asym = np.abs(b - S[..., 1, 0]) > 1e-12 * np.maximum(np.abs(a), np.abs(c))
        if np.any(asym):
            raise CovarianceError(f"covariance {_first(asym)} is not symmetric")
        neg = (a < 0) | (c < 0) | (a * c - b * b < -1e-12 * np.maximum(a * a, c * c))
        if np.any(neg):
            raise CovarianceError(f"covariance {_first(neg)} is not positive semi-definite")
        det = a * c - b * b
        q = c * d[..., 0] ** 2 - 2.0 * b * d[..., 0] * d[..., 1] + a * d[..., 1] ** 2
        exact = np.all(d == 0, axis=-1)  # a zero difference is at distance 0 under any covariance, as in 1-D
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(det > 0, q / det, np.where(exact, 0.0, np.inf))
    try:
        x = np.linalg.solve(S, d[..., None])[..., 0]
    except np.linalg.LinAlgError:
        raise CovarianceError("a covariance in mahalanobis_squared is singular") from None
    return np.einsum("...i,...i->...", d, x)
