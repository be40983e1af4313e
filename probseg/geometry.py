"""Lines, segments and plain geometric relations (thesis §3.1-3.2).

Conventions (see ``docs/conventions.md``):

* A line is in Hessian normal form ``x cos(theta) + y sin(theta) = rho`` with
  ``rho >= 0`` and ``theta`` in ``(-pi, pi]``; its covariance is 2x2 in the
  order (rho, theta).
* Turning a negative ``rho`` into a positive one maps ``(rho, theta)`` to
  ``(-rho, theta + pi)``. The Jacobian of that map is ``diag(-1, 1)``, so the
  covariance's off-diagonal term changes sign.
* Near ``rho = 0`` both normals describe the same line. A fit orients its
  normal from the origin towards the points' centroid, so ``rho`` comes out
  ``>= 0`` and theta stays continuous with the fitted normal; only when the
  fitted ``rho`` is negative (by round-off) is the pair flipped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import CovarianceError, InvalidInputError, NonFiniteError, ShapeError

__all__ = [
    "wrap_angle",
    "angle_difference",
    "normalize_line",
    "check_covariance",
    "Line",
    "Segment",
    "point_line_residual",
    "project_onto_line",
    "line_direction",
    "ray_line_range",
    "ray_segment_range",
    "thesis_to_hessian",
    "anchored_covariance",
]


def wrap_angle(angle: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to ``(-pi, pi]``.

    Works on scalars and arrays; returns the same kind.
    """
    a = np.asarray(angle, dtype=np.float64)
    wrapped = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    # np.mod of a tiny negative number rounds up to 2*pi itself, which would
    # give -pi; that end of the interval is open.
    wrapped = np.where(wrapped <= -np.pi, wrapped + 2.0 * np.pi, wrapped)
    if np.ndim(angle) == 0:
        return float(wrapped)
    return wrapped


def angle_difference(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray | float:
    """``a - b`` wrapped to ``(-pi, pi]``."""
    return wrap_angle(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64))


def normalize_line(rho: np.ndarray | float, theta: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bring line parameters to ``rho >= 0``, ``theta in (-pi, pi]``.

    A negative ``rho``, ``-0.0`` included, becomes ``(-rho, theta + pi)``, so
    the result never carries a sign bit.

    Returns
    -------
    rho, theta : ndarray
        Normalised parameters.
    flipped : ndarray of bool
        Where the sign of ``rho`` was changed; there the covariance's
        off-diagonal term must change sign too.
    """
    rho = np.asarray(rho, dtype=np.float64)
    theta = np.asarray(theta, dtype=np.float64)
    # signbit, not rho < 0: a -0.0 (the thesis form of a line through the
    # origin whose normal points into the left half-plane) keeps its meaning,
    # so that to_thesis / from_thesis round-trip exactly at rho = 0.
    flipped = np.signbit(rho)
    rho = np.where(flipped, -rho, rho)
    theta = wrap_angle(np.where(flipped, theta + np.pi, theta))
    return rho, np.asarray(theta), flipped


def check_covariance(cov: Any, dim: int = 2, name: str = "covariance", atol: float = 1e-12) -> np.ndarray:
    """Validate a covariance matrix, or a stack of them, and return it as float64.

    Parameters
    ----------
    cov : array_like, shape (..., dim, dim)
    dim : int
        Expected matrix size.
    name : str
        Used in error messages.
    atol : float
        Absolute tolerance for symmetry and for negative eigenvalues, scaled by
        the matrix's largest entry.

    Raises
    ------
    ShapeError, CovarianceError
    """
    try:
        c = np.asarray(cov, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be numeric: {exc}") from None
    if c.ndim < 2 or c.shape[-2:] != (dim, dim):
        raise ShapeError(f"{name} must have shape (..., {dim}, {dim}), got {c.shape}")
    if c.shape == (2, 2):
        _check_single_2x2(c, name, atol)
        return c
    finite = np.all(np.isfinite(c), axis=(-2, -1))
    if not np.all(finite):
        raise CovarianceError(f"{name}{_where(~finite)} holds NaN or infinity")
    # Tolerances scale with each matrix's own size: a tiny negative variance
    # must not hide behind a large matrix elsewhere in the stack.
    scale = np.maximum(np.max(np.abs(c), axis=(-2, -1), initial=0.0), 1e-300)
    asym = np.max(np.abs(c - np.swapaxes(c, -1, -2)), axis=(-2, -1))
    bad = asym > atol * scale + 1e-300
    if np.any(bad):
        raise CovarianceError(
            f"{name}{_where(bad)} is not symmetric (largest asymmetry {float(asym.max()):.3g})"
        )
    if dim == 2:
        # Smallest eigenvalue in closed form: several times faster than eigvalsh,
        # and its cancellation error (~eps * scale) is far inside the tolerance.
        a, b, d = c[..., 0, 0], 0.5 * (c[..., 0, 1] + c[..., 1, 0]), c[..., 1, 1]
        low = 0.5 * (a + d) - np.hypot(0.5 * (a - d), b)
    else:
        low = np.min(np.linalg.eigvalsh(0.5 * (c + np.swapaxes(c, -1, -2))), axis=-1)
    bad = low < -1e-9 * scale
    if np.any(bad):
        raise CovarianceError(
            f"{name}{_where(bad)} is not positive semi-definite (smallest eigenvalue {float(low.min()):.3g})"
        )
    return c


def _check_single_2x2(c: np.ndarray, name: str, atol: float) -> None:
    """The checks of :func:`check_covariance` for one 2x2 matrix, in plain floats.

    Lines are built one at a time in many places; array reductions would cost
    about 20 µs per call here, the scalar form about 2 µs.
    """
    a, b1, b2, d = c.ravel().tolist()
    if not all(math.isfinite(v) for v in (a, b1, b2, d)):
        raise CovarianceError(f"{name} holds NaN or infinity")
    scale = max(abs(a), abs(b1), abs(b2), abs(d), 1e-300)
    if abs(b1 - b2) > atol * scale + 1e-300:
        raise CovarianceError(f"{name} is not symmetric (largest asymmetry {abs(b1 - b2):.3g})")
    low = 0.5 * (a + d) - math.hypot(0.5 * (a - d), 0.5 * (b1 + b2))
    if low < -1e-9 * scale:
        raise CovarianceError(f"{name} is not positive semi-definite (smallest eigenvalue {low:.3g})")


def _where(bad: np.ndarray) -> str:
    """``"[i]"`` naming the first offending matrix of a stack, ``""`` for one matrix."""
    if bad.ndim == 0:
        return ""
    first = np.argwhere(bad)[0]
    return "[" + ", ".join(str(int(i)) for i in first) + "]"


@dataclass(frozen=True, eq=False)
class Line:
    """An infinite line ``x cos(theta) + y sin(theta) = rho`` with covariance.

    Construct with :meth:`from_params`, which normalises and checks, or with
    :meth:`through_points`. The plain constructor trusts its input.

    Attributes
    ----------
    rho : float
        Distance of the line from the origin, m, ``>= 0``.
    theta : float
        Angle of the line's normal, rad, in ``(-pi, pi]``.
    cov : ndarray, shape (2, 2)
        Covariance in (rho, theta) order. Zeros when unknown.
    """

    rho: float
    theta: float
    cov: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)))

    @classmethod
    def from_params(cls, rho: float, theta: float, cov: Any = None) -> "Line":
        """Build a normalised line, flipping the covariance with the parameters.

        Raises
        ------
        NonFiniteError
            When ``rho`` or ``theta`` is not finite.
        CovarianceError
            When ``cov`` is not a symmetric PSD 2x2 matrix.
        """
        if not (np.isfinite(rho) and np.isfinite(theta)):
            raise NonFiniteError(f"line parameters must be finite, got rho={rho!r}, theta={theta!r}")
        c = np.zeros((2, 2)) if cov is None else check_covariance(cov, 2, "line covariance").copy()
        r, t, flipped = normalize_line(rho, theta)
        if bool(flipped):
            c = c.copy()
            c[0, 1] = -c[0, 1]
            c[1, 0] = -c[1, 0]
        return cls(float(r), float(t), c)

    @classmethod
    def through_points(cls, p: Any, q: Any) -> "Line":
        """The line through two Cartesian points, without covariance.

        For the covariance use :func:`probseg.fitting.line_through_points`.
        """
        p = np.asarray(p, dtype=np.float64)
        q = np.asarray(q, dtype=np.float64)
        d = q - p
        length = float(np.hypot(d[0], d[1]))
        if not np.isfinite(length) or length == 0.0:
            raise InvalidInputError("a line through two points needs two distinct finite points")
        theta = np.arctan2(d[0], -d[1])  # a normal of the direction; from_params makes rho >= 0
        rho = p[0] * np.cos(theta) + p[1] * np.sin(theta)
        return cls.from_params(float(rho), float(theta))

    @property
    def normal(self) -> np.ndarray:
        """Unit normal ``(cos theta, sin theta)``, the thesis's alpha (eq. 12)."""
        return np.array([np.cos(self.theta), np.sin(self.theta)])

    @property
    def direction(self) -> np.ndarray:
        """Unit direction ``(-sin theta, cos theta)``."""
        return np.array([-np.sin(self.theta), np.cos(self.theta)])

    @property
    def foot(self) -> np.ndarray:
        """The point of the line closest to the origin."""
        return self.rho * self.normal

    @property
    def std(self) -> np.ndarray:
        """Standard deviations of (rho, theta)."""
        return np.sqrt(np.clip(np.diag(self.cov), 0.0, None))

    def residual(self, xy: Any) -> np.ndarray:
        """Signed point-line residuals (eq. 9), shape (N,)."""
        return point_line_residual(xy, self.rho, self.theta)

    def covariance_at(self, point: Any) -> np.ndarray:
        """The covariance of ``(offset at point, theta)`` instead of ``(rho, theta)``.

        See :func:`anchored_covariance`: the same uncertainty, expressed
        where a segment's points are rather than at the foot of the
        origin's perpendicular, where it is close to Gaussian.
        """
        p = np.asarray(point, dtype=np.float64)
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            raise InvalidInputError(f"point must be a finite (x, y), got {point!r}")
        return anchored_covariance(np.array([self.theta]), self.cov[None], p[None])[0]

    def to_thesis(self) -> tuple[float, float, np.ndarray]:
        """Thesis form (eq. 6): signed ``rho``, ``theta`` in ``]-pi/2, pi/2]``.

        Returns
        -------
        rho, theta : float
        cov : ndarray, shape (2, 2)
            Covariance transformed with the same sign flip.
        """
        rho, theta, cov = float(self.rho), float(self.theta), self.cov.copy()
        if -np.pi / 2 < theta <= np.pi / 2:
            return rho, theta, cov
        flipped = theta - np.pi if theta > 0 else theta + np.pi
        if flipped <= -np.pi / 2:
            # theta was pi/2 plus an ulp or two and theta - pi rounded onto the
            # open end -pi/2; the same line within round-off is (rho, pi/2).
            return rho, float(np.pi / 2), cov
        cov[0, 1] = -cov[0, 1]
        cov[1, 0] = -cov[1, 0]
        return -rho, float(flipped), cov

    @classmethod
    def from_thesis(cls, rho: float, theta: float, cov: Any = None) -> "Line":
        """Inverse of :meth:`to_thesis`."""
        return cls.from_params(rho, theta, cov)

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python form for JSON."""
        return {"rho": self.rho, "theta": self.theta, "cov": self.cov.tolist()}

    def __repr__(self) -> str:
        s = self.std
        return f"Line(rho={self.rho:.4f}±{s[0]:.2g}, theta={self.theta:.4f}±{s[1]:.2g})"


def anchored_covariance(theta: np.ndarray, cov: np.ndarray, anchor: np.ndarray) -> np.ndarray:
    """Line covariances moved from ``(rho, theta)`` to ``(offset at anchor, theta)``, shape (K, 2, 2).

    The offset of a line ``(rho, theta)`` at a point ``a`` is
    ``d = rho - a . (cos theta, sin theta)``, the signed distance of the line
    from ``a`` along its normal. With ``h = -a_x sin theta + a_y cos theta``,
    the position of ``a`` along the line, ``J = [[1, -h], [0, 1]]`` and the
    covariance is ``J C J^T`` (first order, exact at the estimate).

    Why: for a segment far from the origin, ``rho`` is the offset at the foot
    of the origin's perpendicular, metres away from the points, and its error
    is mostly the angle's times that lever arm. The errors of a fit then lie
    on the curve ``rho = a_x cos theta + a_y sin theta`` through the points'
    centre, which bends away from the tangent ellipse of ``(rho, theta)`` by
    ``|a| dtheta^2 / 2``: for 5 points at 7 m with 3 cm noise (σθ ≈ 4.5°) the
    NEES of a correct TLS fit in ``(rho, theta)`` has mean 9.5, and 18 % of
    fits lie outside its 3σ ellipse. At an anchor on the segment the
    error is the fit's own: mean 2.0, 0.25 % outside.

    Parameters
    ----------
    theta : ndarray, shape (K,)
    cov : ndarray, shape (K, 2, 2)
        ``(rho, theta)`` covariances.
    anchor : ndarray, shape (K, 2)
        A point on or near each line, m (a segment's midpoint).
    """
    h = -anchor[:, 0] * np.sin(theta) + anchor[:, 1] * np.cos(theta)
    c00, c01, c11 = cov[:, 0, 0], 0.5 * (cov[:, 0, 1] + cov[:, 1, 0]), cov[:, 1, 1]
    out = np.empty((theta.size, 2, 2))
    out[:, 0, 0] = c00 - 2.0 * h * c01 + h * h * c11
    out[:, 0, 1] = out[:, 1, 0] = c01 - h * c11
    out[:, 1, 1] = c11
    return out


def thesis_to_hessian(rho: float, theta: float, cov: Any = None) -> Line:
    """Convert a thesis-form line (eq. 6) to a normalised :class:`Line`."""
    return Line.from_thesis(rho, theta, cov)


@dataclass(frozen=True, eq=False)
class Segment:
    """A finite piece of a :class:`Line`, with the beams that support it.

    Attributes
    ----------
    line : Line
        The fitted infinite line with its covariance.
    start, end : ndarray, shape (2,)
        Endpoints on the line, m, in beam order (start has the lower beam index).
    indices : ndarray of int, shape (n,)
        Sorted beam indices of the member points, into the original scan.
    """

    line: Line
    start: np.ndarray
    end: np.ndarray
    indices: np.ndarray

    @property
    def n_points(self) -> int:
        """Number of member points."""
        return int(self.indices.size)

    @property
    def length(self) -> float:
        """Distance between the endpoints, m."""
        return float(np.hypot(*(self.end - self.start)))

    @property
    def spacing(self) -> float:
        """Mean spacing of adjacent member points along the segment, m (§3.4)."""
        return self.length / max(self.n_points - 1, 1)

    @property
    def density(self) -> float:
        """Member points per metre, ``1 / spacing`` (the unit of ``SegmentCriteria.min_density``); inf at zero length."""
        spacing = self.spacing
        return 1.0 / spacing if spacing > 0 else float("inf")

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python form for JSON (schema in ``docs/output-schema.md``)."""
        return {
            "rho": self.line.rho,
            "theta": self.line.theta,
            "cov": self.line.cov.tolist(),
            "start": [float(v) for v in self.start],
            "end": [float(v) for v in self.end],
            "n_points": self.n_points,
            "indices": [int(i) for i in self.indices],
        }

    def to_ros_message(self) -> dict[str, Any]:
        """Fields of ``laser_line_extraction/LineSegment``.

        ``radius`` and ``angle`` follow our normal form (radius >= 0, angle in
        (-pi, pi]); ``covariance`` is the row-major 2x2 in (radius, angle) order.
        """
        return {
            "radius": self.line.rho,
            "angle": self.line.theta,
            "covariance": [float(v) for v in self.line.cov.ravel()],
            "start": [float(v) for v in self.start],
            "end": [float(v) for v in self.end],
        }

    def __repr__(self) -> str:
        return (
            f"Segment({self.line!r}, start={np.round(self.start, 3).tolist()}, "
            f"end={np.round(self.end, 3).tolist()}, n_points={self.n_points})"
        )


def _as_points(xy: Any, name: str = "xy") -> np.ndarray:
    p = np.asarray(xy, dtype=np.float64)
    if p.ndim == 1 and p.shape == (2,):
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 2:
        raise ShapeError(f"{name} must have shape (N, 2), got {p.shape}")
    return p


def point_line_residual(xy: Any, rho: Any, theta: Any) -> np.ndarray:
    """Signed point-line residual ``d = x cos(theta) + y sin(theta) - rho`` (eq. 9, 11).

    Parameters
    ----------
    xy : array_like, shape (N, 2)
    rho, theta : float or array_like broadcastable to (N,)

    Returns
    -------
    d : ndarray, shape (N,)
        Positive on the far side of the line from the origin.
    """
    p = _as_points(xy)
    return p[:, 0] * np.cos(theta) + p[:, 1] * np.sin(theta) - rho


def line_direction(theta: Any) -> np.ndarray:
    """Unit direction vectors ``(-sin theta, cos theta)``, shape (..., 2)."""
    t = np.asarray(theta, dtype=np.float64)
    return np.stack((-np.sin(t), np.cos(t)), axis=-1)


def project_onto_line(xy: Any, rho: float, theta: float) -> np.ndarray:
    """Orthogonal projections of points onto a line, shape (N, 2)."""
    p = _as_points(xy)
    n = np.array([np.cos(theta), np.sin(theta)])
    d = p @ n - rho
    return p - d[:, None] * n[None, :]


def ray_line_range(angles: Any, rho: float, theta: float) -> np.ndarray:
    """Range along rays from the origin to a line; inf where the ray misses.

    The ray at angle ``phi`` meets the line at ``r = rho / cos(phi - theta)``
    when that is positive.
    """
    phi = np.asarray(angles, dtype=np.float64)
    c = np.cos(phi - theta)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(c > 1e-12, rho / c, np.inf)
    return r


def ray_segment_range(angles: Any, start: Any, end: Any) -> np.ndarray:
    """Range along rays from the origin to a finite segment; inf on a miss.

    Vectorised over rays (N,) and segments: ``start`` and ``end`` may be (2,)
    or (M, 2), giving (N,) or (N, M).
    """
    phi = np.asarray(angles, dtype=np.float64)
    a = np.asarray(start, dtype=np.float64)
    b = np.asarray(end, dtype=np.float64)
    single = a.ndim == 1
    a2 = np.atleast_2d(a)
    b2 = np.atleast_2d(b)
    u = np.stack((np.cos(phi), np.sin(phi)), axis=-1)  # (N, 2)
    e = b2 - a2  # (M, 2)
    # Solve r u = a + s e for r >= 0, s in [0, 1] (2D cross products).
    denom = u[:, None, 0] * e[None, :, 1] - u[:, None, 1] * e[None, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        r = (a2[None, :, 0] * e[None, :, 1] - a2[None, :, 1] * e[None, :, 0]) / denom
        s = (a2[None, :, 0] * u[:, None, 1] - a2[None, :, 1] * u[:, None, 0]) / denom
    hit = (np.abs(denom) > 1e-15) & (r > 0) & (s >= -1e-12) & (s <= 1 + 1e-12)
    out = np.where(hit, r, np.inf)
    return out[:, 0] if single else out
