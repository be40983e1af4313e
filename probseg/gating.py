"""Gates: one interface wherever the thesis has a threshold (§3.3.1, §3.3.5).

A gate answers "is this residual small enough?" for a batch of residuals.
:class:`EuclideanGate` compares lengths with a threshold (absolute, or per
metre of range). :class:`MahalanobisGate` runs the chi-square hypothesis test
``D^2 <= chi2_{1-alpha, dof}`` of eq. 15 on ``D^2 = d^T (S + model_sigma^2 I)^-1 d``.

Callers check ``gate.needs_variance`` before they compute variances, so a
Euclidean pipeline never pays for covariance propagation: that time
difference is exactly what the thesis's §7.1 study measures.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .errors import ConfigError, NonFiniteError, ShapeError
from .gaussian import mahalanobis_squared

__all__ = ["Gate", "EuclideanGate", "MahalanobisGate", "chi2_threshold", "chi2_thresholds", "sidak_alpha", "accept_jointly", "make_gate"]


@functools.lru_cache(maxsize=256)
def chi2_threshold(alpha: float, dof: int = 1) -> float:
    """Upper ``1 - alpha`` quantile of the chi-square distribution (eq. 15).

    ``chi2_threshold(0.05, 1) = 3.84`` and ``chi2_threshold(0.05, 2) = 5.99``.

    Raises
    ------
    ConfigError
        When ``alpha`` is not in (0, 1) or ``dof < 1``.
    """
    if not (0.0 < alpha < 1.0):
        raise ConfigError(f"alpha must be in (0, 1), got {alpha!r}")
    if int(dof) != dof or dof < 1:
        raise ConfigError(f"dof must be a positive integer, got {dof!r}")
    from scipy.stats import chi2

    return float(chi2.ppf(1.0 - alpha, int(dof)))


def sidak_alpha(alpha: float, n: int) -> float:
    """Per-test level that keeps ``n`` independent tests at family level ``alpha``.

    ``1 - (1 - alpha) ** (1 / n)`` (Šidák). Testing the farthest of ``n``
    points at level ``alpha`` rejects a correct line with probability
    ``1 - (1 - alpha) ** n``: 92 % for 50 points at 5 %. Split and merge
    decisions are about the whole set, so they test each point at this level.
    """
    if n <= 1:
        return float(alpha)
    return float(-np.expm1(np.log1p(-alpha) / n))


def accept_jointly(gate: "Gate", residual: Any, variance: Any = None, dof: int = 1, ranges: Any = None) -> np.ndarray:
    """Per-residual acceptance for a decision about the whole set.

    "Split this interval?" and "do all points fit the merged line?" ask
    whether *all* residuals are consistent together. A gate that knows how to
    answer that (``MahalanobisGate`` with ``familywise=True``) provides
    ``accept_jointly``; any other gate is asked point by point, which for a
    Euclidean threshold is the same question.
    """
    joint = getattr(gate, "accept_jointly", None)
    if joint is not None:
        return joint(residual, variance, dof=dof, ranges=ranges)
    return gate.accept(residual, variance, dof=dof, ranges=ranges)


@runtime_checkable
class Gate(Protocol):
    """The gate interface.

    Attributes
    ----------
    needs_variance : bool
        Whether :meth:`accept` uses ``variance``. Callers skip variance
        propagation when it is False.
    """

    needs_variance: bool

    def accept(
        self, residual: Any, variance: Any = None, dof: int = 1, ranges: Any = None
    ) -> np.ndarray:
        """Boolean acceptance per residual.

        Parameters
        ----------
        residual : array_like, shape (N,) for dof 1, (N, dof) otherwise
        variance : array_like, shape (N,) or (N, dof, dof), optional
            Needed when ``needs_variance``.
        dof : int
            Degrees of freedom of one residual.
        ranges : array_like, shape (N,), optional
            Ranges of the points involved, for range-relative thresholds.
        """
        ...


def _require_numbers(gate: Any, *names: str) -> None:
    for name in names:
        value = getattr(gate, name)
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise ConfigError(f"{type(gate).__name__}.{name} must be a number, got {value!r}")


def _residual_norm(residual: Any, dof: int) -> np.ndarray:
    r = np.asarray(residual, dtype=np.float64)
    if dof == 1:
        return np.abs(r)
    if r.shape[-1] != dof:
        raise ShapeError(f"residual must have last dimension {dof}, got shape {r.shape}")
    return np.sqrt(np.sum(r * r, axis=-1))


@dataclass(frozen=True)
class EuclideanGate:
    """Accept ``|residual| <= threshold + per_metre * range``.

    Parameters
    ----------
    threshold : float
        Absolute part, m.
    per_metre : float
        Range-relative part, m per m of range (thesis §4.2 and §6.1 use
        0.05-0.08). When non-zero, :meth:`accept` needs ``ranges``.
    """

    threshold: float = 0.0
    per_metre: float = 0.0
    needs_variance: bool = False

    def __post_init__(self) -> None:
        _require_numbers(self, "threshold", "per_metre")
        if not (np.isfinite(self.threshold) and self.threshold >= 0):
            raise ConfigError(f"EuclideanGate.threshold must be finite and >= 0, got {self.threshold!r}")
        if not (np.isfinite(self.per_metre) and self.per_metre >= 0):
            raise ConfigError(f"EuclideanGate.per_metre must be finite and >= 0, got {self.per_metre!r}")
        if self.threshold == 0 and self.per_metre == 0:
            raise ConfigError("EuclideanGate needs threshold > 0 or per_metre > 0")
        if self.needs_variance:
            raise ConfigError("EuclideanGate never needs variances")

    def limit(self, ranges: Any = None) -> np.ndarray | float:
        """The threshold in metres, per point when range-relative."""
        if self.per_metre == 0.0:
            return self.threshold
        if ranges is None:
            raise ConfigError("a range-relative EuclideanGate needs the points' ranges")
        return self.threshold + self.per_metre * np.asarray(ranges, dtype=np.float64)

    def accept(self, residual: Any, variance: Any = None, dof: int = 1, ranges: Any = None) -> np.ndarray:
        """See :meth:`Gate.accept`; ``variance`` is ignored.

        Raises
        ------
        NonFiniteError
            For a NaN residual (it is neither near nor far).
        ShapeError
            When ``ranges`` does not give one range per residual.
        """
        norm = _residual_norm(residual, dof)
        limit = self.limit(ranges)
        if np.isnan(norm.sum()):
            raise NonFiniteError(f"residual {int(np.flatnonzero(np.isnan(norm.ravel()))[0])} is NaN")
        if np.ndim(limit) and np.shape(limit) != norm.shape:
            # Ranges may broadcast over a batch of residual rows (RANSAC's trials), never the other way.
            try:
                ok = np.broadcast_shapes(np.shape(limit), norm.shape) == norm.shape
            except ValueError:
                ok = False
            if not ok:
                raise ShapeError(f"ranges has shape {np.shape(limit)}, the residuals {norm.shape}")
        return norm <= limit


@dataclass(frozen=True)
class MahalanobisGate:
    """Chi-square test on the squared Mahalanobis distance (eqs. 13-15).

    Accept ``d^T (S + model_sigma^2 I)^-1 d <= chi2.ppf(1 - alpha, dof)``.

    Parameters
    ----------
    alpha : float
        Probability of rejecting a correct hypothesis (0.05 gives 3.84 for
        one degree of freedom, §3.3.5).
    model_sigma : float
        Extra standard deviation, m, added in quadrature to the variance of
        each residual component. Real walls are not perfect lines and the
        sensor's systematic error alone is ±15 mm (§2.1); a few millimetres
        to centimetres keeps a gate from splitting a real wall on every
        bump.
    familywise : bool
        For decisions about a whole set of ``n`` points (:func:`accept_jointly`:
        Split & Merge's split test, the overlap merge test), test each point at
        the Šidák level :func:`sidak_alpha` so that a correct line is rejected
        with probability ``alpha`` as a whole, not ``1 - (1 - alpha)^n``.
        Not in the thesis, whose per-point test splits long walls almost
        surely once the noise model is tight. ``False`` reproduces it.
    """

    alpha: float = 0.05
    model_sigma: float = 0.0
    familywise: bool = True
    needs_variance: bool = True

    def __post_init__(self) -> None:
        _require_numbers(self, "alpha", "model_sigma")
        # Checked here rather than by chi2_threshold, which would import scipy
        # when a default gate is built at import time.
        if not (0.0 < self.alpha < 1.0):
            raise ConfigError(f"MahalanobisGate.alpha must be in (0, 1), got {self.alpha!r}")
        if not (np.isfinite(self.model_sigma) and self.model_sigma >= 0):
            raise ConfigError(f"MahalanobisGate.model_sigma must be finite and >= 0, got {self.model_sigma!r}")
        if not self.needs_variance:
            raise ConfigError("MahalanobisGate always needs variances")

    def threshold(self, dof: int = 1) -> float:
        """The chi-square threshold for ``dof`` degrees of freedom."""
        return chi2_threshold(self.alpha, dof)

    def squared_distance(self, residual: Any, variance: Any, dof: int = 1) -> np.ndarray:
        """``D^2`` per residual, with ``model_sigma`` included."""
        if variance is None:
            raise ConfigError("MahalanobisGate.accept needs the residuals' variances")
        r = np.asarray(residual, dtype=np.float64)
        v = np.asarray(variance, dtype=np.float64)
        m2 = self.model_sigma**2
        if dof == 1:
            return mahalanobis_squared(r, v + m2)
        if m2:
            v = v + m2 * _identity(dof)
        return mahalanobis_squared(r, v)

    def accept(self, residual: Any, variance: Any = None, dof: int = 1, ranges: Any = None) -> np.ndarray:
        """See :meth:`Gate.accept`; ``ranges`` is ignored."""
        return self.squared_distance(residual, variance, dof) <= self.threshold(dof)

    def accept_jointly(self, residual: Any, variance: Any = None, dof: int = 1, ranges: Any = None) -> np.ndarray:
        """Per-residual acceptance at the family-wise level (see ``familywise``)."""
        d2 = self.squared_distance(residual, variance, dof)
        return d2 <= _family_threshold(self.alpha, self.familywise, int(d2.size), dof)


_CHI2_TABLES: dict[float, np.ndarray] = {}


def chi2_thresholds(alpha: float, dof: Any) -> np.ndarray:
    """:func:`chi2_threshold` for an array of degrees of freedom at once.

    Kept in a table per ``alpha`` that grows by doubling, so that a log of
    scans costs a handful of quantile evaluations instead of one per group.
    """
    chi2_threshold(alpha, 1)  # validates alpha
    given = np.asarray(dof)
    k = given.astype(np.intp)
    if k.size == 0:
        return np.zeros(k.shape)
    if not np.all(k == given):
        raise ConfigError(f"dof must be positive integers, got {given.ravel()[np.flatnonzero(k != given)[0]]!r}")
    if k.min() < 1:
        raise ConfigError(f"dof must be positive integers, got {int(k.min())}")
    return _chi2_table(alpha, int(k.max())).take(k)


def _chi2_table(alpha: float, max_dof: int) -> np.ndarray:
    """The read-only table behind :func:`chi2_thresholds`: entry ``k`` is the quantile at ``k`` dof.

    Entry 0 is NaN; the table covers at least ``max_dof``. For the compiled
    kernels, which look quantiles up themselves; ``alpha`` is not validated.
    """
    table = _CHI2_TABLES.get(alpha)
    if table is None or table.size <= max_dof:
        from scipy.stats import chi2

        size = max(64, 1 << int(max_dof).bit_length())
        table = np.concatenate(([np.nan], chi2.ppf(1.0 - alpha, np.arange(1, size + 1))))
        table.flags.writeable = False
        _CHI2_TABLES[alpha] = table
    return table


@functools.lru_cache(maxsize=4096)
def _family_threshold(alpha: float, familywise: bool, n: int, dof: int) -> float:
    level = sidak_alpha(alpha, n) if familywise else alpha
    if level <= 0.0:  # pragma: no cover - only for absurd n
        return float("inf")
    return chi2_threshold(level, dof)


@functools.lru_cache(maxsize=16)
def _identity(dof: int) -> np.ndarray:
    eye = np.eye(dof)
    eye.flags.writeable = False
    return eye


def make_gate(kind: str, *, threshold: float | None = None, per_metre: float = 0.0,
              alpha: float = 0.05, model_sigma: float = 0.0) -> Gate:
    """A gate from a name, as the CLI and the experiments spell it.

    Parameters
    ----------
    kind : {"euclidean", "mahalanobis"}
    threshold, per_metre : float
        For the Euclidean gate.
    alpha, model_sigma : float
        For the Mahalanobis gate.
    """
    name = kind.lower()
    if name == "euclidean":
        if threshold is None and per_metre == 0.0:
            raise ConfigError("a Euclidean gate needs a threshold")
        return EuclideanGate(threshold=threshold or 0.0, per_metre=per_metre)
    if name == "mahalanobis":
        return MahalanobisGate(alpha=alpha, model_sigma=model_sigma)
    raise ConfigError(f"unknown gate {kind!r}: use 'euclidean' or 'mahalanobis'")
