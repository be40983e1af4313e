"""Sensor models and ordered laser scans.

A :class:`Scan` holds the beams of one sweep in the order the sensor produced
them, following ROS ``sensor_msgs/LaserScan``: beam ``i`` has the angle
``angle_min + i * angle_increment`` in the sensor frame (x forward, y left,
counter-clockwise angles). Readings that carry no range (NaN, ±inf, outside
``[range_min, range_max]``, or a log's "no return" sentinel) stay in the scan
and are marked invalid with a reason code, so that nothing is lost and the
number of invalid beams between two points (thesis §3.4) is always known.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np

from .errors import InvalidInputError, NonFiniteError, ShapeError

__all__ = [
    "BeamStatus",
    "SensorModel",
    "SICK_LMS200",
    "HOKUYO_UTM30LX",
    "Scan",
]


class BeamStatus(IntEnum):
    """Why a beam is valid or not. Stored per beam in :attr:`Scan.status`."""

    VALID = 0
    NAN = 1  #: REP 117: NaN is an erroneous or invalid reading.
    NO_RETURN = 2  #: REP 117: +inf means nothing was detected within range.
    TOO_CLOSE = 3  #: REP 117: -inf means an object closer than range_min.
    BELOW_MIN = 4  #: a finite reading below range_min, or not positive (no point lies at the sensor).
    ABOVE_MAX = 5  #: a finite reading above range_max.
    SENTINEL = 6  #: a log's "no return" code (8.191, 81.91, 32.767 m ...).


@dataclass(frozen=True)
class SensorModel:
    """Noise model of a range sensor, in metres and radians.

    The polar covariance of a reading at range ``r`` is
    ``diag(sigma_range(r)**2, sigma_bearing**2)`` (thesis eq. 44), with

    ``sigma_range(r) = sqrt(sigma_range**2 + (sigma_range_per_metre * r)**2)``

    for ``r <= far_range`` and ``sigma_range_far`` in place of ``sigma_range``
    beyond. The range-proportional term is added in quadrature because it comes
    from an independent cause (beam divergence and incidence effects grow with
    range).

    Parameters
    ----------
    sigma_range : float
        1-sigma statistical range error, m.
    sigma_bearing : float
        1-sigma bearing error, rad.
    sigma_range_per_metre : float
        Optional range-proportional 1-sigma term, m per m of range.
    systematic_range : float
        Bound of the systematic range error, m (±). Not part of the random
        covariance; it is what :class:`~probseg.gating.MahalanobisGate`'s
        ``model_sigma`` can absorb.
    far_range : float
        Beyond ``far_range`` the base range sigma is ``sigma_range_far``.
        The default, inf, disables the second regime.
    sigma_range_far : float or None
        The base range sigma beyond ``far_range``, m; needed when
        ``far_range`` is finite.
    name : str
        A label for reports.
    angle_min, angle_increment, n_beams, range_min, range_max : float or int, optional
        The nominal scan geometry of the device, used by the simulator and as
        documentation. Readers take the geometry from the data, not from here.
    """

    sigma_range: float = 0.01
    sigma_bearing: float = float(np.deg2rad(0.1))
    sigma_range_per_metre: float = 0.0
    systematic_range: float = 0.0
    far_range: float = float("inf")
    sigma_range_far: float | None = None
    name: str = "generic"
    angle_min: float | None = None
    angle_increment: float | None = None
    n_beams: int | None = None
    range_min: float | None = None
    range_max: float | None = None

    def __post_init__(self) -> None:
        for attr in ("sigma_range", "sigma_bearing", "sigma_range_per_metre", "systematic_range"):
            value = getattr(self, attr)
            if not np.isfinite(value) or value < 0:
                raise InvalidInputError(f"SensorModel.{attr} must be finite and >= 0, got {value!r}")
        if self.sigma_range == 0 and self.sigma_bearing == 0 and self.sigma_range_per_metre == 0:
            raise InvalidInputError("SensorModel needs a non-zero noise term: all sigmas are 0")
        if np.isfinite(self.far_range) and not (
            self.sigma_range_far is not None and np.isfinite(self.sigma_range_far) and self.sigma_range_far >= 0
        ):
            raise InvalidInputError("SensorModel.far_range is set, so sigma_range_far must be finite and >= 0")

    def range_sigma(self, ranges: np.ndarray | float) -> np.ndarray:
        """1-sigma range error at each range, m."""
        r = np.asarray(ranges, dtype=np.float64)
        base = np.where(r > self.far_range, self.sigma_range_far, self.sigma_range) if math.isfinite(
            self.far_range
        ) else self.sigma_range
        return np.sqrt(base**2 + (self.sigma_range_per_metre * r) ** 2)

    def polar_covariances(self, ranges: np.ndarray) -> np.ndarray:
        """Polar covariances ``diag(sigma_r(r)^2, sigma_phi^2)``, shape (N, 2, 2)."""
        r = np.asarray(ranges, dtype=np.float64)
        cov = np.zeros(r.shape + (2, 2))
        cov[..., 0, 0] = self.range_sigma(r) ** 2
        cov[..., 1, 1] = self.sigma_bearing**2
        return cov

    def replace(self, **changes: Any) -> "SensorModel":
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


#: SICK LMS 200. Statistical error 5 mm (1 sigma) and systematic ±15 mm from the
#: SICK data sheet as quoted in thesis §2.1; bearing sigma 0.0125° as used for
#: thesis Fig. 8 (§3.3.5). 361 beams at 0.5° over 180°; in mm mode the 13-bit
#: range word saturates at 8.191 m, which is the "no return" code.
SICK_LMS200 = SensorModel(
    sigma_range=0.005,
    sigma_bearing=float(np.deg2rad(0.0125)),
    systematic_range=0.015,
    name="SICK LMS200",
    angle_min=float(-np.pi / 2),
    angle_increment=float(np.deg2rad(0.5)),
    n_beams=361,
    range_min=0.0,
    range_max=8.191,
)

#: Hokuyo UTM-30LX. The data sheet gives an *accuracy* of ±30 mm for 0.1-10 m and
#: ±50 mm for 10-30 m. That is a tolerance bound on the whole error, systematic
#: part included, not a standard deviation. Reading it as the 3-sigma bound of a
#: zero-mean Gaussian gives sigma_r = 30/3 = 10 mm up to 10 m and 50/3 ≈ 16.7 mm
#: beyond: the largest random sigma for which 99.7 % of readings stay inside the
#: stated bounds. Since part of the bound is systematic, the true random sigma
#: is at most this, so the choice errs towards larger point covariances (fewer
#: good points rejected by a Mahalanobis gate) without claiming the far looser
#: 1- or 2-sigma readings (30 or 15 mm), which would let a gate accept clutter
#: several centimetres off a wall. The systematic part is declared separately as
#: ``systematic_range`` (the ±30 mm bound) for a gate's ``model_sigma``.
#: The data sheet gives no bearing accuracy; the beam angle is quantised to the
#: 0.25° step, and a uniform error over one step has sigma = 0.25°/sqrt(12) ≈ 0.072°
#: (a modelling choice, far larger than the SICK's 0.0125°).
#: 1081 beams at 0.25° over 270°, 0.1-30 m.
HOKUYO_UTM30LX = SensorModel(
    sigma_range=0.010,
    sigma_bearing=float(np.deg2rad(0.25) / np.sqrt(12.0)),
    systematic_range=0.030,
    far_range=10.0,
    sigma_range_far=0.050 / 3.0,
    name="Hokuyo UTM-30LX",
    angle_min=float(np.deg2rad(-135.0)),
    angle_increment=float(np.deg2rad(0.25)),
    n_beams=1081,
    range_min=0.1,
    range_max=30.0,
)


def _as_1d_float(name: str, values: Any) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be numeric: {exc}") from None
    if arr.ndim != 1:
        raise ShapeError(f"{name} must be one-dimensional, got shape {arr.shape}")
    return arr


def _as_float(name: str, value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{name} must be a number, got {value!r}") from None


def classify_ranges(
    ranges: np.ndarray,
    range_min: float,
    range_max: float,
    sentinels: tuple[float, ...] = (),
    sentinel_tolerance: float = 1e-6,
) -> np.ndarray:
    """Per-beam :class:`BeamStatus` codes for raw ranges (REP 117).

    Parameters
    ----------
    ranges : ndarray, shape (N,)
        Raw ranges, m; NaN and ±inf allowed.
    range_min, range_max : float
        Usable range interval, m. Readings outside are invalid.
    sentinels : tuple of float
        Values that mean "no return" in this log (checked before the range test).
    sentinel_tolerance : float
        Absolute tolerance of the sentinel comparison, m.

    Returns
    -------
    status : ndarray of int8, shape (N,)
    """
    r = np.asarray(ranges, dtype=np.float64)
    status = np.zeros(r.shape, dtype=np.int8)
    status[np.isnan(r)] = BeamStatus.NAN
    status[np.isposinf(r)] = BeamStatus.NO_RETURN
    status[np.isneginf(r)] = BeamStatus.TOO_CLOSE
    finite = np.isfinite(r)
    if not all(np.isfinite(v) for v in sentinels):
        # NaN and +-inf already have their REP 117 meaning; a sentinel is a finite code.
        raise InvalidInputError(f"sentinels must be finite, got {tuple(sentinels)!r}")
    for value in sentinels:
        status[finite & (np.abs(r - value) <= sentinel_tolerance)] = BeamStatus.SENTINEL
    free = finite & (status == BeamStatus.VALID)
    # A range of 0 is a dropout code of many drivers, never a point at the sensor.
    status[free & ((r < range_min) | (r <= 0.0))] = BeamStatus.BELOW_MIN
    status[free & (r > range_max)] = BeamStatus.ABOVE_MAX
    return status


@dataclass(frozen=True, eq=False)
class Scan:
    """One ordered laser sweep.

    Build it with :meth:`from_laserscan` or :meth:`from_ranges`, which check
    their input; the plain constructor trusts its arguments.

    Attributes
    ----------
    ranges : ndarray, shape (N,)
        Raw ranges as read, m. Invalid beams keep their raw value (NaN, inf, a
        sentinel), so that writers can round-trip them.
    angles : ndarray, shape (N,)
        Beam angles in the sensor frame, rad.
    status : ndarray of int8, shape (N,)
        :class:`BeamStatus` per beam.
    indices : ndarray of int, shape (N,)
        Beam indices, ``0..N-1`` for a full scan.
    range_min, range_max : float
        Usable range interval, m.
    sensor : SensorModel
        The noise model.
    timestamp : float or None
        Seconds.
    pose : ndarray, shape (3,), or None
        Laser pose (x, y, theta) in the world frame, as the log gives it.
    odom_pose : ndarray, shape (3,), or None
        Robot odometry pose (x, y, theta).
    beams_reversed : bool
        True when the beams are the source's in reverse order: a source that
        sweeps clockwise (a ROS ``LaserScan`` with a negative
        ``angle_increment``) is put in counter-clockwise order when read, so
        beam ``i`` here is beam ``n_beams - 1 - i`` of the source message.
        Readers set it and probseg's writers keep it, so that beam indices
        can be mapped back to the recording.
    """

    ranges: np.ndarray
    angles: np.ndarray
    status: np.ndarray
    indices: np.ndarray
    range_min: float = 0.0
    range_max: float = float("inf")
    sensor: SensorModel = field(default_factory=SensorModel)
    timestamp: float | None = None
    pose: np.ndarray | None = None
    odom_pose: np.ndarray | None = None
    beams_reversed: bool = False

    # -- construction -----------------------------------------------------
    @classmethod
    def from_laserscan(
        cls,
        ranges: Any,
        angle_min: float,
        angle_increment: float,
        range_min: float = 0.0,
        range_max: float = float("inf"),
        *,
        sensor: SensorModel | None = None,
        timestamp: float | None = None,
        pose: Any = None,
        odom_pose: Any = None,
        sentinels: tuple[float, ...] = (),
    ) -> "Scan":
        """Build a scan from ``sensor_msgs/LaserScan``-style fields.

        Parameters
        ----------
        ranges : array_like, shape (N,)
            Ranges, m. NaN and ±inf are accepted and marked invalid (REP 117).
        angle_min : float
            Angle of beam 0, rad.
        angle_increment : float
            Angle step between beams, rad; must be finite and > 0.
        range_min, range_max : float
            Usable range interval, m.
        sensor : SensorModel, optional
            Noise model; a generic model when omitted.
        timestamp, pose, odom_pose : optional
            Metadata, kept as given.
        sentinels : tuple of float
            Finite values that mean "no return" in this source.

        Raises
        ------
        InvalidInputError
            On a non-finite or non-positive increment, a non-finite angle_min,
            or an invalid range interval.
        """
        r = _as_1d_float("ranges", ranges)
        angle_min = _as_float("angle_min", angle_min)
        angle_increment = _as_float("angle_increment", angle_increment)
        if not np.isfinite(angle_min):
            raise NonFiniteError(f"angle_min must be finite, got {angle_min!r}")
        if not np.isfinite(angle_increment):
            raise NonFiniteError(f"angle_increment must be finite, got {angle_increment!r}")
        if angle_increment <= 0:
            raise InvalidInputError(
                f"angle_increment must be > 0 (beams ordered counter-clockwise), got {angle_increment!r}"
            )
        angles = angle_min + angle_increment * np.arange(r.size, dtype=np.float64)
        return cls.from_ranges(
            r,
            angles,
            range_min=range_min,
            range_max=range_max,
            sensor=sensor,
            timestamp=timestamp,
            pose=pose,
            odom_pose=odom_pose,
            sentinels=sentinels,
        )

    @classmethod
    def from_ranges(
        cls,
        ranges: Any,
        angles: Any = None,
        *,
        angle_min: float | None = None,
        angle_increment: float | None = None,
        range_min: float = 0.0,
        range_max: float = float("inf"),
        sensor: SensorModel | None = None,
        timestamp: float | None = None,
        pose: Any = None,
        odom_pose: Any = None,
        sentinels: tuple[float, ...] = (),
    ) -> "Scan":
        """Build a scan from arrays.

        Give either ``angles`` (one per beam, strictly increasing) or
        ``angle_min`` and ``angle_increment``. See :meth:`from_laserscan`.

        Raises
        ------
        ShapeError
            When ``ranges`` and ``angles`` differ in length or are not 1-D.
        NonFiniteError
            When an angle is not finite.
        InvalidInputError
            When angles do not increase, or the range interval is invalid.
        """
        r = _as_1d_float("ranges", ranges)
        if angles is None:
            if angle_min is None or angle_increment is None:
                raise InvalidInputError("give either angles, or angle_min and angle_increment")
            return cls.from_laserscan(
                r, angle_min, angle_increment, range_min, range_max,
                sensor=sensor, timestamp=timestamp, pose=pose, odom_pose=odom_pose, sentinels=sentinels,
            )
        a = _as_1d_float("angles", angles)
        if a.size != r.size:
            raise ShapeError(f"ranges has {r.size} beams but angles has {a.size}")
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise NonFiniteError(f"angle of beam {int(bad[0])} is not finite ({a[bad[0]]!r})")
        if a.size > 1:
            steps = np.diff(a)
            down = np.flatnonzero(steps <= 0)
            if down.size:
                i = int(down[0])
                raise InvalidInputError(
                    f"angles must increase strictly: beam {i + 1} ({a[i + 1]!r}) is not after beam {i} ({a[i]!r})"
                )
        if a.size > 1 and a[-1] - a[0] > 2.0 * np.pi * (1.0 + 1e-9):
            raise InvalidInputError(
                f"the beams span {a[-1] - a[0]:.6g} rad, more than one turn (2 pi): angles must be in radians"
            )
        range_min = _scalar("range_min", range_min)
        range_max = _scalar("range_max", range_max)
        if not (np.isfinite(range_min) and range_min >= 0):
            raise InvalidInputError(f"range_min must be finite and >= 0, got {range_min!r}")
        if np.isnan(range_max) or range_max <= range_min:
            raise InvalidInputError(f"range_max ({range_max!r}) must exceed range_min ({range_min!r})")
        if timestamp is not None:
            timestamp = _scalar("timestamp", timestamp)
            if not np.isfinite(timestamp):
                raise NonFiniteError(f"timestamp must be finite, got {timestamp!r}")
        if sensor is not None and not isinstance(sensor, SensorModel):
            raise InvalidInputError(f"sensor must be a SensorModel, got {type(sensor).__name__}")
        if np.ndim(sentinels) == 0:
            sentinels = () if sentinels is None else (sentinels,)
        sentinel_values = tuple(_scalar("sentinel", v) for v in sentinels)
        return cls(
            ranges=r,
            angles=a,
            status=classify_ranges(r, range_min, range_max, sentinel_values),
            indices=np.arange(r.size, dtype=np.intp),
            range_min=float(range_min),
            range_max=float(range_max),
            sensor=sensor if sensor is not None else SensorModel(),
            timestamp=timestamp,
            pose=_optional_pose("pose", pose),
            odom_pose=_optional_pose("odom_pose", odom_pose),
        )

    # -- views ------------------------------------------------------------
    @property
    def n_beams(self) -> int:
        """Number of beams, valid or not."""
        return int(self.ranges.size)

    @property
    def valid(self) -> np.ndarray:
        """Boolean mask of beams with a usable range."""
        return self.status == BeamStatus.VALID

    @property
    def n_valid(self) -> int:
        """Number of valid beams."""
        return int(np.count_nonzero(self.valid))

    def invalid_counts(self) -> dict[str, int]:
        """Number of invalid beams per :class:`BeamStatus` name (zeros omitted)."""
        counts = np.bincount(self.status.astype(np.intp), minlength=len(BeamStatus))
        return {s.name.lower(): int(counts[s]) for s in BeamStatus if s != BeamStatus.VALID and counts[s]}

    def cartesian(self) -> np.ndarray:
        """Cartesian beam end points of the valid beams, shape (M, 2)."""
        v = self.valid
        r, a = self.ranges[v], self.angles[v]
        return np.column_stack((r * np.cos(a), r * np.sin(a)))

    def replace(self, **changes: Any) -> "Scan":
        """A copy with some fields changed (no re-validation)."""
        return dataclasses.replace(self, **changes)


def _scalar(name: str, value: Any) -> float:
    """A float from a user option, or an InvalidInputError naming the option."""
    try:
        return float(value)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{name} must be a number, got {value!r}") from None


def _optional_pose(name: str, pose: Any) -> np.ndarray | None:
    if pose is None:
        return None
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (3,):
        raise ShapeError(f"{name} must be (x, y, theta), got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise NonFiniteError(f"{name} must be finite, got {p.tolist()}")
    return p
