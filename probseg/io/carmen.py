"""CARMEN log files: a lazy reader and a writer.

A CARMEN log is a text file, often gzipped, with one message per line; the
first token names the message type. This module reads the laser messages
``FLASER``, ``RAWLASER1`` .. ``RAWLASER4`` and ``ROBOTLASER1`` into
:class:`~probseg.scan.Scan` objects, one at a time, and skips every other line
on purpose, counting it in :attr:`CarmenReader.summary`. The field layouts,
the FLASER angle rule and the sentinel rule are in ``docs/io.md``.

Reading is a stream: the reader holds one line and one scan at a time, so a
log of any length reads in bounded memory. With ``sentinel="auto"`` the file
is read twice: a first pass streams every range into a histogram of distinct
values (:mod:`probseg.io.sentinel`) to find the log's "no return" code, the
second pass yields the scans.
"""

from __future__ import annotations

import dataclasses
import gzip
import math
import os
import warnings
import zlib
from collections import Counter
from collections.abc import Collection, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, InvalidInputError, ParseError, ProbsegError
from ..scan import BeamStatus, Scan, SensorModel, classify_ranges
from .common import ProbsegWarning, open_text, open_text_write
from .sentinel import RangeHistogram, SentinelEstimate

__all__ = [
    "LASER_TYPES",
    "IGNORED_TYPES",
    "UNSUPPORTED_LASER_TYPES",
    "LineProblem",
    "CarmenSummary",
    "CarmenReader",
    "read_carmen",
    "write_carmen",
    "flaser_geometry",
]

#: The comment line :func:`write_carmen` puts first (followed by the value);
#: the reader takes that value as the file's "no return" sentinel.
_WRITER_HEADER = ["written", "by", "probseg:", "invalid", "readings", "are", "written", "as"]
#: Second token of a ``# probseg: key value ...`` comment, in which
#: :func:`write_carmen` declares the scan attributes that no CARMEN laser
#: message has a field for. A declaration holds for the laser lines below it,
#: up to the next one.
_DECLARATION_TAG = "probseg:"
#: The keys of a declaration, all required.
_DECLARED_KEYS: tuple[str, ...] = ("range_min", "range_max", "beams_reversed")

#: Laser messages that become scans.
LASER_TYPES: tuple[str, ...] = ("FLASER", "RAWLASER1", "RAWLASER2", "RAWLASER3", "RAWLASER4", "ROBOTLASER1")
#: Non-laser messages that are recognised and skipped on purpose (counted).
IGNORED_TYPES: frozenset[str] = frozenset({"ODOM", "PARAM", "NEFF", "SYNC", "TRUEPOS"})
#: Old or secondary laser formats that are recognised, skipped on purpose and
#: announced once per type with a :class:`ProbsegWarning`.
UNSUPPORTED_LASER_TYPES: frozenset[str] = frozenset(
    {"RLASER", "LASER3", "LASER4", "OLASER", "OLDLASER", "ROBOTLASER0", "ROBOTLASER2"}
)

_COMMENT = "#"
_BLANK = "<blank>"
_MAX_PROBLEMS = 1000  # line problems kept with their line numbers; all are counted
_MAX_WARNINGS = 20  # bad-line warnings issued one by one before they are only counted
_DEG = math.pi / 180.0
#: The reader's default sentinel tolerance, m; the writer keeps valid ranges out of it.
_TOLERANCE = 0.02
_NO_RANGE_MIN = (
    "CARMEN laser messages have no range_min field: scans without a probseg declaration get "
    "range_min = 0.0 m (pass range_min= to choose one)"
)


# ---------------------------------------------------------------------------
# geometry


def flaser_geometry(n_beams: int) -> tuple[float, float, bool]:
    """Beam angles of a ``FLASER`` message, which carries none.

    CARMEN's rule: the first beam is at -90°; the step is 1° for 180 or 181
    beams and 0.5° for 360 or 361 beams. With 180 or 360 beams the last beam
    of the 181 / 361 geometry is simply absent (the scan spans 179° or
    179.5°). Any other count is spread evenly over 180°, first beam at -90°
    and last at +90° (step ``pi / (n - 1)``), which is CARMEN's own fallback
    (``fov / (n - 1)`` with a 180° field of view).

    Parameters
    ----------
    n_beams : int
        Number of readings in the message.

    Returns
    -------
    angle_min, angle_increment : float
        rad.
    standard : bool
        Whether ``n_beams`` is one of the four standard counts.
    """
    if n_beams in (180, 181):
        return -90.0 * _DEG, 1.0 * _DEG, True
    if n_beams in (360, 361):
        return -90.0 * _DEG, 0.5 * _DEG, True
    if n_beams < 2:
        return -90.0 * _DEG, math.pi, False
    return -90.0 * _DEG, math.pi / (n_beams - 1), False


# ---------------------------------------------------------------------------
# summary


@dataclass(frozen=True)
class LineProblem:
    """A line that could not be read.

    Attributes
    ----------
    line : int
        1-based line number.
    message_type : str
        First token of the line.
    reason : str
        What is wrong.
    """

    line: int
    message_type: str
    reason: str


@dataclass(frozen=True)
class CarmenSummary:
    """What a :class:`CarmenReader` has read so far.

    Attributes
    ----------
    path : str
    complete : bool
        Whether the last iteration reached the end of the file.
    lines : int
        Lines read.
    scans : int
        Scans yielded.
    beams : int
        Beams in the yielded scans.
    lines_by_type : dict of str to int
        Every line by its first token; ``"#"`` for comments and ``"<blank>"``
        for empty lines.
    scans_by_type : dict of str to int
        Yielded scans by message type.
    skipped_by_type : dict of str to int
        Lines skipped on purpose: non-laser messages, comments, blank lines,
        unsupported or unselected laser messages, and unknown types.
    unknown_types : dict of str to int
        Message types this reader does not know (each announced once with a
        :class:`ProbsegWarning`); also counted in ``skipped_by_type``.
    unknown_first_line : dict of str to int
        Line of the first occurrence of each unknown type.
    bad_lines : int
        Malformed lines skipped in ``strict=False`` mode (all of them).
    problems : tuple of LineProblem
        The first 1000 of them, with line numbers and reasons.
    truncated : bool
        Whether the file ended in a damaged gzip stream (``strict=False``).
    sentinel : float or None
        The "no return" value applied to every scan, m.
    sentinel_source : str
        ``"auto"`` (detected), ``"user"`` (given) or ``"disabled"``.
    sentinel_estimate : SentinelEstimate or None
        The detector's evidence when ``sentinel="auto"``.
    invalid_beams : dict of str to int
        Invalid beams of the yielded scans by :class:`BeamStatus` name.
    range_min_sources : dict of str to int
        Yielded scans by where their ``range_min`` came from: ``"user"``
        (the ``range_min=`` option), ``"declared"`` (a ``# probseg:``
        comment of :func:`write_carmen`) or ``"default"`` (0.0: no CARMEN
        laser message has a minimum range field).
    range_max_sources : dict of str to int
        Yielded scans by where their ``range_max`` came from: ``"user"``,
        ``"declared"``, ``"maximum_range"`` (the RAWLASER / ROBOTLASER1
        field), ``"sentinel"`` or ``"none"`` (infinity).
    reversed_scans : int
        Yielded scans that a ``# probseg:`` declaration marks
        ``beams_reversed`` (written from a clockwise ROS scan).
    notices : tuple of str
        Other things worth knowing, e.g. a non-standard FLASER beam count.
    """

    path: str
    complete: bool
    lines: int
    scans: int
    beams: int
    lines_by_type: dict[str, int]
    scans_by_type: dict[str, int]
    skipped_by_type: dict[str, int]
    unknown_types: dict[str, int]
    unknown_first_line: dict[str, int]
    bad_lines: int
    problems: tuple[LineProblem, ...]
    truncated: bool
    sentinel: float | None
    sentinel_source: str
    sentinel_estimate: SentinelEstimate | None
    invalid_beams: dict[str, int]
    range_min_sources: dict[str, int]
    range_max_sources: dict[str, int]
    reversed_scans: int
    notices: tuple[str, ...]


@dataclass
class _Tally:
    lines: int = 0
    scans: int = 0
    beams: int = 0
    complete: bool = False
    truncated: bool = False
    bad_lines: int = 0
    lines_by_type: Counter = field(default_factory=Counter)
    scans_by_type: Counter = field(default_factory=Counter)
    skipped_by_type: Counter = field(default_factory=Counter)
    unknown_types: Counter = field(default_factory=Counter)
    unknown_first_line: dict = field(default_factory=dict)
    problems: list = field(default_factory=list)
    invalid: np.ndarray = field(default_factory=lambda: np.zeros(len(BeamStatus), dtype=np.int64))
    range_min_sources: Counter = field(default_factory=Counter)
    range_max_sources: Counter = field(default_factory=Counter)
    reversed_scans: int = 0
    notices: dict = field(default_factory=dict)  # ordered set


# ---------------------------------------------------------------------------
# line parsing


class _LineError(Exception):
    """A malformed line; becomes a ParseError (strict) or a counted skip."""


@dataclass
class _Record:
    ranges: np.ndarray
    angle_min: float
    angle_increment: float
    max_range: float | None
    pose: np.ndarray | None
    odom_pose: np.ndarray | None
    timestamp: float | None
    standard_geometry: bool = True


def _floats(tokens: list[str], first: int, what: str) -> np.ndarray:
    """Parse tokens[...] as float64; ``first`` is the 0-based field number of tokens[0]."""
    try:
        return np.array(tokens, dtype=np.float64)
    except ValueError:
        for k, tok in enumerate(tokens):
            try:
                float(tok)
            except ValueError:
                raise _LineError(f"{what}: field {first + k + 1} ({tok!r}) is not a number") from None
        raise  # unreachable: some token failed above


def _count(tokens: list[str], index: int, what: str) -> int:
    if index >= len(tokens):
        raise _LineError(f"line ends before {what} (field {index + 1})")
    tok = tokens[index]
    try:
        n = int(tok)
    except ValueError:
        raise _LineError(f"{what} (field {index + 1}) must be a non-negative integer, got {tok!r}") from None
    if n < 0:
        raise _LineError(f"{what} (field {index + 1}) must be >= 0, got {n}")
    return n


def _is_number(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def _trailer(tokens: list[str], start: int, kind: str, n: int) -> float | None:
    """Parse the optional ``timestamp hostname logger_timestamp`` tail.

    Old logs (laserazos) stop before it; any prefix of it is accepted. A
    numeric host name means the values are shifted, i.e. the beam count does
    not match the number of readings.
    """
    tail = tokens[start:]
    if len(tail) > 3:
        raise _LineError(
            f"{kind} declares {n} readings but the line has {len(tail) - 3} more field(s) than its layout "
            f"allows: the beam count does not match the number of values"
        )
    if not tail:
        return None
    if not _is_number(tail[0]):
        raise _LineError(
            f"{kind} declares {n} readings, but field {start + 1}, where the timestamp belongs, holds "
            f"{tail[0]!r}: the beam count does not match the number of values, or the timestamp is damaged"
        )
    timestamp = float(tail[0])
    if not math.isfinite(timestamp):
        raise _LineError(f"{kind} timestamp (field {start + 1}) must be finite, got {tail[0]!r}")
    if len(tail) >= 2 and _is_number(tail[1]):
        raise _LineError(
            f"{kind} declares {n} readings but field {start + 2} (the host name) is the number {tail[1]!r}: "
            f"the beam count does not match the number of values"
        )
    if len(tail) == 3:
        _floats(tail[2:], start + 2, f"{kind} logger_timestamp")
    return timestamp


def _parse_flaser(tokens: list[str]) -> _Record:
    # FLASER n r1..rn x y theta odom_x odom_y odom_theta [ipc_timestamp hostname logger_timestamp]
    n = _count(tokens, 1, "FLASER num_readings")
    have = len(tokens) - 2
    if have < n + 6:
        raise _LineError(
            f"truncated FLASER line: it declares {n} readings and needs {n} ranges + 6 pose values, "
            f"but only {have} values follow the count"
        )
    values = _floats(tokens[2 : 2 + n + 6], 2, "FLASER")
    timestamp = _trailer(tokens, 2 + n + 6, "FLASER", n)
    angle_min, angle_increment, standard = flaser_geometry(n)
    return _Record(
        ranges=values[:n],
        angle_min=angle_min,
        angle_increment=angle_increment,
        max_range=None,
        pose=values[n : n + 3],
        odom_pose=values[n + 3 : n + 6],
        timestamp=timestamp,
        standard_geometry=standard,
    )


def _parse_rawlaser(tokens: list[str], *, robot: bool) -> _Record:
    # RAWLASERn laser_type start_angle fov angular_resolution maximum_range accuracy remission_mode
    #           n r1..rn n_rem rem1..rem_nrem [timestamp hostname logger_timestamp]
    # ROBOTLASER1: the same up to the remissions, then laser_pose(3) robot_pose(3) laser_tv laser_rv
    #           forward_safety_dist side_safety_dist turn_axis [timestamp hostname logger_timestamp]
    kind = tokens[0]
    if len(tokens) < 9:
        raise _LineError(f"truncated {kind} line: {len(tokens)} fields, the header alone needs 9")
    header = _floats(tokens[1:8], 1, kind)
    _laser_type, start_angle, _fov, resolution, max_range, _accuracy, _remission_mode = header.tolist()
    n = _count(tokens, 8, f"{kind} num_readings")
    rem_at = 9 + n
    if len(tokens) <= rem_at:
        raise _LineError(
            f"truncated {kind} line: it declares {n} readings but only {len(tokens) - 9} values follow the count"
        )
    ranges = _floats(tokens[9:rem_at], 9, kind)
    n_rem = _count(tokens, rem_at, f"{kind} num_remissions")
    after = rem_at + 1 + n_rem
    n_tail_numbers = 11 if robot else 0
    if len(tokens) < after + n_tail_numbers:
        raise _LineError(
            f"truncated {kind} line: after {n} readings and {n_rem} remissions it needs "
            f"{n_tail_numbers} more values, has {len(tokens) - after}"
        )
    _floats(tokens[rem_at + 1 : after], rem_at + 1, f"{kind} remissions")
    pose = odom_pose = None
    if robot:
        tail = _floats(tokens[after : after + 11], after, kind)
        pose, odom_pose = tail[0:3], tail[3:6]
    timestamp = _trailer(tokens, after + n_tail_numbers, kind, n)
    if not (math.isfinite(start_angle) and math.isfinite(resolution) and resolution > 0):
        raise _LineError(f"{kind}: start_angle ({start_angle!r}) and angular_resolution ({resolution!r}) "
                         f"must be finite, the resolution > 0")
    usable_max = max_range if math.isfinite(max_range) and max_range > 0 else None
    return _Record(ranges, start_angle, resolution, usable_max, pose, odom_pose, timestamp)


def _parse_laser(tokens: list[str]) -> _Record:
    kind = tokens[0]
    if kind == "FLASER":
        return _parse_flaser(tokens)
    return _parse_rawlaser(tokens, robot=(kind == "ROBOTLASER1"))


@dataclass(frozen=True)
class _Declared:
    """The scan attributes a ``# probseg:`` comment declares for the lines below it."""

    range_min: float
    range_max: float
    beams_reversed: bool

    @classmethod
    def of(cls, scan: Scan) -> "_Declared":
        """What :func:`write_carmen` declares for ``scan``."""
        return cls(float(scan.range_min), float(scan.range_max), bool(scan.beams_reversed))


def _is_declaration(tokens: list[str]) -> bool:
    return len(tokens) >= 2 and tokens[0] == _COMMENT and tokens[1] == _DECLARATION_TAG


def _parse_declaration(tokens: list[str]) -> _Declared:
    """Parse ``# probseg: range_min <m> range_max <m> beams_reversed <0|1>`` (keys in any order).

    Raises
    ------
    _LineError
        On a missing, unknown or repeated key, a value that is not a number,
        or an unusable interval.
    """
    pairs = tokens[2:]
    if len(pairs) % 2:
        raise _LineError(f"probseg declaration: expected 'key value' pairs, got {' '.join(pairs)!r}")
    values: dict[str, float | bool] = {}
    for k in range(0, len(pairs), 2):
        key, text = pairs[k], pairs[k + 1]
        if key not in _DECLARED_KEYS:
            raise _LineError(
                f"probseg declaration: unknown key {key!r} (field {k + 3}); known: {', '.join(_DECLARED_KEYS)}"
            )
        if key in values:
            raise _LineError(f"probseg declaration: {key} given twice")
        if key == "beams_reversed":
            if text not in ("0", "1"):
                raise _LineError(f"probseg declaration: beams_reversed (field {k + 4}) must be 0 or 1, got {text!r}")
            values[key] = text == "1"
        else:
            values[key] = float(_floats([text], k + 3, f"probseg declaration {key}")[0])
    missing = [key for key in _DECLARED_KEYS if key not in values]
    if missing:
        raise _LineError(f"probseg declaration: missing {', '.join(missing)}")
    low, high = float(values["range_min"]), float(values["range_max"])
    if not (math.isfinite(low) and low >= 0 and high > low):
        raise _LineError(f"probseg declaration: need 0 <= range_min < range_max, got {low!r} and {high!r}")
    return _Declared(range_min=low, range_max=high, beams_reversed=bool(values["beams_reversed"]))


def _range_interval(
    max_range: float | None,
    declared: _Declared | None,
    user_min: float | None,
    user_max: float | None,
    sentinel: float | None,
) -> tuple[float, str, float, str]:
    """A scan's ``(range_min, source, range_max, source)``, first choice first.

    No CARMEN laser message has a minimum range, so ``range_min`` is the
    reader's option, else a probseg declaration, else 0.0. ``range_max`` is
    the option, else the declaration, else the message's ``maximum_range``,
    else the sentinel, else infinity.
    """
    if user_min is not None:
        low, low_source = user_min, "user"
    elif declared is not None:
        low, low_source = declared.range_min, "declared"
    else:
        low, low_source = 0.0, "default"
    if user_max is not None:
        high, high_source = user_max, "user"
    elif declared is not None:
        high, high_source = declared.range_max, "declared"
    elif max_range is not None:
        high, high_source = max_range, "maximum_range"
    elif sentinel is not None:
        high, high_source = sentinel, "sentinel"
    else:
        high, high_source = math.inf, "none"
    if not low < high:
        # Name where each end came from: a declaration in the file can meet an option of the caller.
        raise _LineError(f"range_min {low!r} ({_SOURCE_WORDS[low_source]}) is not below "
                         f"range_max {high!r} ({_SOURCE_WORDS[high_source]})")
    return low, low_source, high, high_source


_SOURCE_WORDS = {
    "user": "the reader's option",
    "declared": "the file's '# probseg:' declaration",
    "default": "the default",
    "maximum_range": "the message's maximum_range",
    "sentinel": "the log's sentinel",
    "none": "no limit",
}


def _ranges_only(tokens: list[str]) -> np.ndarray:
    """The readings of a laser line, for the sentinel pass (no scan built)."""
    return _parse_laser(tokens).ranges


# ---------------------------------------------------------------------------
# the reader


class CarmenReader:
    """A lazy, re-iterable reader of one CARMEN log. Build it with :func:`read_carmen`.

    Iterating yields :class:`~probseg.scan.Scan` objects in file order and
    fills :attr:`summary` as it goes. Each new iteration starts at the top of
    the file and starts a fresh summary.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        strict: bool = True,
        sentinel: float | str | None = "auto",
        sensor: SensorModel | None = None,
        range_min: float | None = None,
        range_max: float | None = None,
        sentinel_tolerance: float = _TOLERANCE,
        message_types: Collection[str] | None = None,
    ):
        self.path = Path(path)
        if not self.path.is_file():
            raise InvalidInputError(f"CARMEN log not found: {self.path}")
        if isinstance(sentinel, str):
            if sentinel != "auto":
                raise ConfigError(f"sentinel must be 'auto', None or a number, got {sentinel!r}")
        elif sentinel is not None:
            try:
                sentinel = float(sentinel)
            except (TypeError, ValueError):
                raise ConfigError(f"sentinel must be 'auto', None or a number, got {sentinel!r}") from None
            if not (math.isfinite(sentinel) and sentinel > 0):
                raise ConfigError(f"sentinel must be finite and > 0, got {sentinel!r}")
        if range_min is not None and not (math.isfinite(range_min) and range_min >= 0):
            raise ConfigError(f"range_min must be None or finite and >= 0, got {range_min!r}")
        if range_max is not None and not (range_max > (0.0 if range_min is None else range_min)):
            raise ConfigError(f"range_max ({range_max!r}) must exceed range_min ({range_min!r}) and 0")
        if not (math.isfinite(sentinel_tolerance) and sentinel_tolerance >= 0):
            raise ConfigError(f"sentinel_tolerance must be finite and >= 0, got {sentinel_tolerance!r}")
        if message_types is None:
            selected = frozenset(LASER_TYPES)
        else:
            selected = frozenset(message_types)
            unknown = sorted(selected - set(LASER_TYPES))
            if unknown or not selected:
                raise ConfigError(f"message_types must be a non-empty subset of {LASER_TYPES}, got {sorted(selected)}")
        self.strict = bool(strict)
        self.sensor = sensor
        self.range_min = None if range_min is None else float(range_min)
        self.range_max = None if range_max is None else float(range_max)
        self.sentinel_tolerance = float(sentinel_tolerance)
        self.message_types = selected
        self._sentinel_arg = sentinel
        self._estimate: SentinelEstimate | None = None
        self._resolved = sentinel != "auto"
        self._tally = _Tally()

    def __repr__(self) -> str:
        return f"CarmenReader({str(self.path)!r}, strict={self.strict}, sentinel={self._sentinel_arg!r})"

    # -- sentinel ----------------------------------------------------------
    @property
    def sentinel_estimate(self) -> SentinelEstimate | None:
        """The detector's result (runs the first pass if needed); None unless ``sentinel="auto"``."""
        self._resolve_sentinel()
        return self._estimate

    @property
    def sentinel(self) -> float | None:
        """The sentinel applied to every scan, m (runs the detection pass if needed)."""
        self._resolve_sentinel()
        if self._sentinel_arg == "auto":
            return None if self._estimate is None else self._estimate.value
        return self._sentinel_arg  # type: ignore[return-value]

    @property
    def sentinel_source(self) -> str:
        """``"auto"`` (detected), ``"user"`` (given) or ``"disabled"``."""
        if self._sentinel_arg == "auto":
            return "auto"
        return "disabled" if self._sentinel_arg is None else "user"

    def _resolve_sentinel(self) -> None:
        if self._resolved:
            return
        hist = RangeHistogram()
        declared: float | None = None
        for line_no, tokens in self._lines(quiet=True):
            if tokens and tokens[0] in self.message_types:
                try:
                    hist.add(_ranges_only(tokens))
                except _LineError:
                    continue  # reported, with its line number, by the reading pass
            elif declared is None and tokens[:1] == ["#"] and tokens[1:-1] == _WRITER_HEADER:
                try:
                    declared = float(tokens[-1])
                except ValueError:
                    pass
        estimate = hist.detect(tolerance=max(self.sentinel_tolerance, 1e-3))
        if declared is not None and math.isfinite(declared):
            # Our own writer said which value stands for "no return"; a few
            # such readings are no spike, so the header decides.
            estimate = dataclasses.replace(estimate, value=declared)
        self._estimate = estimate
        self._resolved = True

    # -- lines -------------------------------------------------------------
    def _lines(self, quiet: bool = False) -> Iterator[tuple[int, list[str]]]:
        """(line number, tokens) of every line; a damaged gzip stream raises or ends it.

        ``quiet`` (the sentinel pass) ends a damaged stream without a warning;
        the reading pass that follows reports it.
        """
        path = str(self.path)
        line_no = 0
        handle = open_text(self.path)
        try:
            with handle:
                for line_no, line in enumerate(handle, 1):
                    yield line_no, line.split()
        except (EOFError, zlib.error, gzip.BadGzipFile) as exc:
            # gzip raises EOFError on a cut stream, zlib.error or BadGzipFile on
            # corrupt data. Report the line reached.
            reason = f"damaged or truncated gzip stream after line {line_no} ({type(exc).__name__}: {exc})"
            if self.strict:
                raise ParseError(reason, path, line_no + 1) from None
            if quiet:
                return
            self._tally.truncated = True
            self._tally.notices[reason] = None
            warnings.warn(ProbsegWarning(f"{path}:{line_no + 1}: {reason}; stopped there"), stacklevel=3)

    # -- iteration ---------------------------------------------------------
    def __iter__(self) -> Iterator[Scan]:
        return self._scans()

    def _scans(self) -> Iterator[Scan]:
        self._resolve_sentinel()
        sentinel = self.sentinel
        tally = self._tally = _Tally()
        path = str(self.path)
        warned_types: set[str] = set()
        declared: _Declared | None = None
        for line_no, tokens in self._lines():
            tally.lines += 1
            kind = tokens[0] if tokens else _BLANK
            if kind.startswith(_COMMENT):
                kind = _COMMENT
            tally.lines_by_type[kind] += 1
            if kind in self.message_types:
                try:
                    record = _parse_laser(tokens)
                    scan, low_source, high_source = self._make_scan(record, sentinel, declared)
                except (_LineError, ProbsegError) as exc:
                    self._bad_line(path, line_no, kind, str(exc), tally)
                    continue
                if not record.standard_geometry:
                    tally.notices[
                        f"FLASER with {record.ranges.size} beams (not 180/181/360/361): "
                        f"angles spread evenly over 180 deg"
                    ] = None
                tally.scans += 1
                tally.beams += scan.n_beams
                tally.scans_by_type[kind] += 1
                tally.invalid += np.bincount(scan.status.astype(np.intp), minlength=len(BeamStatus))
                tally.range_min_sources[low_source] += 1
                tally.range_max_sources[high_source] += 1
                tally.reversed_scans += scan.beams_reversed
                if low_source == "default":
                    tally.notices[_NO_RANGE_MIN] = None
                yield scan
                continue
            if _is_declaration(tokens):
                try:
                    declared = _parse_declaration(tokens)
                except _LineError as exc:
                    # Scans below then get the defaults, which the summary's
                    # range_min_sources shows.
                    declared = None
                    self._bad_line(path, line_no, kind, str(exc), tally)
                    continue
            tally.skipped_by_type[kind] += 1
            if kind in IGNORED_TYPES or kind in (_COMMENT, _BLANK) or kind in LASER_TYPES:
                continue
            if kind not in warned_types:
                warned_types.add(kind)
                if kind in UNSUPPORTED_LASER_TYPES:
                    message = f"{path}:{line_no}: {kind} messages are not supported and are skipped (counted in summary)"
                else:
                    message = f"{path}:{line_no}: unknown message type {kind!r} skipped (counted in summary)"
                warnings.warn(ProbsegWarning(message), stacklevel=2)
            if kind not in UNSUPPORTED_LASER_TYPES:
                tally.unknown_types[kind] += 1
                tally.unknown_first_line.setdefault(kind, line_no)
        tally.complete = not tally.truncated

    def _bad_line(self, path: str, line_no: int, kind: str, reason: str, tally: _Tally) -> None:
        if self.strict:
            raise ParseError(reason, path, line_no)
        tally.bad_lines += 1
        tally.skipped_by_type[kind] += 1
        if len(tally.problems) < _MAX_PROBLEMS:
            tally.problems.append(LineProblem(line_no, kind, reason))
        if tally.bad_lines <= _MAX_WARNINGS:
            warnings.warn(ProbsegWarning(f"{path}:{line_no}: skipped {kind} line: {reason}"), stacklevel=3)
        if tally.bad_lines == _MAX_WARNINGS:
            warnings.warn(
                ProbsegWarning(f"{path}: {_MAX_WARNINGS} bad lines; further ones are only counted in the summary"),
                stacklevel=3,
            )

    def _make_scan(
        self, record: _Record, sentinel: float | None, declared: _Declared | None
    ) -> tuple[Scan, str, str]:
        """The scan of one laser line, and where its range_min and range_max came from."""
        sentinels = [] if sentinel is None else [sentinel]
        range_min, low_source, range_max, high_source = _range_interval(
            record.max_range, declared, self.range_min, self.range_max, sentinel
        )
        if record.max_range is not None:
            # CARMEN marks "no return" with a reading at maximum_range.
            sentinels.append(record.max_range)
        scan = Scan.from_laserscan(
            record.ranges,
            record.angle_min,
            record.angle_increment,
            range_min,
            range_max,
            sensor=self.sensor,
            timestamp=record.timestamp,
            pose=record.pose,
            odom_pose=record.odom_pose,
        )
        status = classify_ranges(scan.ranges, scan.range_min, scan.range_max, tuple(sentinels), self.sentinel_tolerance)
        reversed_ = declared is not None and declared.beams_reversed
        return scan.replace(status=status, beams_reversed=reversed_), low_source, high_source

    # -- summary -----------------------------------------------------------
    @property
    def summary(self) -> CarmenSummary:
        """A snapshot of what the current (or last) iteration has read."""
        t = self._tally
        estimate = self._estimate if self._sentinel_arg == "auto" else None
        return CarmenSummary(
            path=str(self.path),
            complete=t.complete,
            lines=t.lines,
            scans=t.scans,
            beams=t.beams,
            lines_by_type=dict(t.lines_by_type),
            scans_by_type=dict(t.scans_by_type),
            skipped_by_type=dict(t.skipped_by_type),
            unknown_types=dict(t.unknown_types),
            unknown_first_line=dict(t.unknown_first_line),
            bad_lines=t.bad_lines,
            problems=tuple(t.problems),
            truncated=t.truncated,
            sentinel=self.sentinel if self._resolved else None,
            sentinel_source=self.sentinel_source,
            sentinel_estimate=estimate,
            invalid_beams={s.name.lower(): int(t.invalid[s]) for s in BeamStatus if s != BeamStatus.VALID and t.invalid[s]},
            range_min_sources=dict(t.range_min_sources),
            range_max_sources=dict(t.range_max_sources),
            reversed_scans=t.reversed_scans,
            notices=tuple(t.notices),
        )


def read_carmen(
    path: str | os.PathLike,
    *,
    strict: bool = True,
    sentinel: float | str | None = "auto",
    sensor: SensorModel | None = None,
    range_min: float | None = None,
    range_max: float | None = None,
    sentinel_tolerance: float = _TOLERANCE,
    message_types: Collection[str] | None = None,
) -> CarmenReader:
    """Read the laser scans of a CARMEN log, lazily.

    Parameters
    ----------
    path : str or path-like
        The log, plain or gzipped (detected by the magic bytes, not the name).
    strict : bool
        True: a malformed line raises :class:`~probseg.errors.ParseError` with
        the file and line number. False: it is skipped with a
        :class:`ProbsegWarning` and counted in the summary.
    sentinel : "auto", float or None
        The "no return" reading. ``"auto"`` detects it from the data with a
        first pass over the file (see :mod:`probseg.io.sentinel`); a number
        uses that value; None disables the test (NaN, ±inf and
        ``maximum_range`` readings are still invalid).
    sensor : SensorModel, optional
        Noise model given to every scan.
    range_min : float, optional
        Readings below are invalid (``BeamStatus.BELOW_MIN``), m. No CARMEN
        laser message carries a minimum range, so the default is the value a
        ``# probseg:`` declaration of :func:`write_carmen` gives for the lines
        below it, else 0.0 (``summary.range_min_sources`` and
        ``summary.notices`` say which).
    range_max : float, optional
        Readings above are invalid. Default: a ``# probseg:`` declaration,
        else the message's ``maximum_range`` field (RAWLASER, ROBOTLASER1),
        else the sentinel, else infinity.
    sentinel_tolerance : float
        A reading within this distance of the sentinel or of
        ``maximum_range`` is a sentinel, m.
    message_types : collection of str, optional
        Which of :data:`LASER_TYPES` to yield (default all); the others are
        skipped and counted.

    Returns
    -------
    CarmenReader
        Iterable of :class:`~probseg.scan.Scan`; ``.summary`` reports what
        was read, skipped and detected.

    Raises
    ------
    InvalidInputError
        When the file does not exist.
    ConfigError
        On an invalid option.
    ParseError
        While iterating, in strict mode, on a malformed line or a damaged
        gzip stream.

    Examples
    --------
    >>> reader = read_carmen("intel-corrected.log.gz")       # doctest: +SKIP
    >>> scans = list(reader)                                 # doctest: +SKIP
    >>> reader.summary.sentinel                              # doctest: +SKIP
    81.83
    """
    return CarmenReader(
        path,
        strict=strict,
        sentinel=sentinel,
        sensor=sensor,
        range_min=range_min,
        range_max=range_max,
        sentinel_tolerance=sentinel_tolerance,
        message_types=message_types,
    )


# ---------------------------------------------------------------------------
# the writer


def _fits_flaser(scan: Scan) -> bool:
    n = scan.n_beams
    angle_min, step, standard = flaser_geometry(n)
    if not standard:
        return False
    expected = angle_min + step * np.arange(n)
    return bool(np.max(np.abs(scan.angles - expected)) <= 1e-9)


def _uniform_step(scan: Scan, index: int) -> float:
    a = scan.angles
    if a.size < 2:
        raise InvalidInputError(f"scan {index} has {a.size} beam(s); CARMEN needs at least 2 to state a resolution")
    step = (a[-1] - a[0]) / (a.size - 1)
    deviation = float(np.max(np.abs(a - (a[0] + step * np.arange(a.size)))))
    if deviation > 1e-9:
        raise InvalidInputError(
            f"scan {index}: beam angles are not evenly spaced (off by up to {deviation:.3g} rad); "
            f"CARMEN laser messages need a constant angular resolution"
        )
    return float(step)


def _fmt(values: Iterable[float]) -> str:
    # repr of a Python float is the shortest string that reads back exactly.
    return " ".join(repr(float(v)) for v in values)


def write_carmen(
    path: str | os.PathLike,
    scans: Iterable[Scan],
    *,
    message: str = "auto",
    sentinel: float = 81.91,
    precision: int | None = 3,
    default_pose: Any = None,
    hostname: str = "probseg",
) -> int:
    """Write scans as a CARMEN log (gzipped when ``path`` ends in ``.gz``).

    Parameters
    ----------
    path : str or path-like
        Output file.
    scans : iterable of Scan
        Consumed lazily; written in order.
    message : {"auto", "FLASER", "ROBOTLASER1"}
        ``"FLASER"`` refuses a scan whose angles are not the FLASER geometry
        (:func:`flaser_geometry`); ``"ROBOTLASER1"`` writes every scan with
        its own start angle and resolution; ``"auto"`` writes FLASER where the
        geometry fits and ROBOTLASER1 otherwise.
    sentinel : float
        Value written for every invalid beam, m. It is also the
        ``maximum_range`` of ROBOTLASER1 lines, so a reader marks those
        beams invalid again (in FLASER lines the reader's sentinel detection
        finds it, or pass ``sentinel=`` to :func:`read_carmen`). Valid
        ranges must lie below it.
    precision : int or None
        Decimal places of the ranges (3: mm). None writes the shortest
        exact representation. A valid range whose rounded value would read
        back invalid (0, below ``range_min``, above ``range_max``, at the
        sentinel) is written exactly, and so is the sentinel, so that no
        beam changes validity. Poses, angles and timestamps are always
        written exactly.
    default_pose : (x, y, theta), optional
        Written for a scan whose pose or odometry pose is None. Without it
        such a scan is refused, since both message types require poses.
    hostname : str
        The host name field.

    Returns
    -------
    int
        Number of scans written.

    Raises
    ------
    InvalidInputError
        On a scan that cannot be written faithfully, e.g. a valid beam that
        would read back invalid even written exactly; the message names the
        scan by its position in ``scans``, and the beam.

    Notes
    -----
    A scan with a timestamp gets ``timestamp hostname timestamp`` at the end
    of its line; a scan without one gets no trailing fields, and is read back
    with ``timestamp=None``. Invalid beams read back as
    ``BeamStatus.SENTINEL``: the reason code is not stored in the format.

    No CARMEN laser message has a field for a scan's ``range_min`` or its
    ``beams_reversed`` flag, and the ``maximum_range`` of ROBOTLASER1 holds
    the sentinel (CARMEN's "no return" code), so these are declared, exactly,
    in a ``# probseg: range_min <m> range_max <m> beams_reversed <0|1>``
    comment before the first scan and wherever they change.
    :func:`read_carmen` applies it to the lines below; other CARMEN tools skip
    it as a comment.
    """
    if message not in ("auto", "FLASER", "ROBOTLASER1"):
        raise ConfigError(f"message must be 'auto', 'FLASER' or 'ROBOTLASER1', got {message!r}")
    if not (math.isfinite(sentinel) and sentinel > 0):
        raise ConfigError(f"sentinel must be finite and > 0, got {sentinel!r}")
    if precision is not None and not (isinstance(precision, int) and 0 <= precision <= 17):
        raise ConfigError(f"precision must be None or an int in 0..17, got {precision!r}")
    if not hostname or any(c.isspace() for c in hostname) or _is_number(hostname):
        raise ConfigError(f"hostname must be a non-numeric token without spaces, got {hostname!r}")
    fallback = None
    if default_pose is not None:
        fallback = np.asarray(default_pose, dtype=np.float64)
        if fallback.shape != (3,) or not np.all(np.isfinite(fallback)):
            raise ConfigError(f"default_pose must be three finite numbers, got {default_pose!r}")
    count = 0
    declared: _Declared | None = None
    with open_text_write(path) as out:
        out.write("# " + " ".join(_WRITER_HEADER) + f" {sentinel!r}\n")
        for index, scan in enumerate(scans):
            attributes = _Declared.of(scan)
            if attributes != declared:
                # Only when they change: a log from one sensor gets one line.
                out.write(_declaration_line(attributes))
                declared = attributes
            out.write(_carmen_line(scan, index, message, sentinel, precision, fallback, hostname))
            count += 1
    return count


def _declaration_line(attributes: _Declared) -> str:
    """The ``# probseg:`` comment that carries what CARMEN messages cannot, exactly."""
    return (
        f"# {_DECLARATION_TAG} range_min {attributes.range_min!r} range_max {attributes.range_max!r} "
        f"beams_reversed {int(attributes.beams_reversed)}\n"
    )


def _read_back_status(values: np.ndarray, scan: Scan, sentinel: float) -> np.ndarray:
    """The status :func:`read_carmen` (default options) gives ``values`` written for ``scan``.

    The reader takes the interval from the declaration and the sentinel from
    the header (for ROBOTLASER1 it is also ``maximum_range``), with the
    default tolerance.
    """
    return classify_ranges(values, scan.range_min, scan.range_max, (sentinel,), _TOLERANCE)


def _range_tokens(scan: Scan, index: int, sentinel: float, precision: int | None) -> list[str]:
    """The range fields of one scan, each reading back with the beam's validity.

    Invalid beams are the sentinel, written exactly: rounded to ``precision``
    it could land outside the reader's tolerance and inside the interval. A
    valid beam is rounded to ``precision`` unless the rounded value would
    read back invalid (at 0, below ``range_min``, above ``range_max`` or at
    the sentinel); such a beam is written exactly instead.

    Raises
    ------
    InvalidInputError
        For a valid beam that would read back invalid even written exactly,
        e.g. one within the reader's tolerance of the sentinel.
    """
    valid = scan.valid
    too_far = np.flatnonzero(valid & (scan.ranges >= sentinel - _TOLERANCE))
    if too_far.size:
        j = int(too_far[0])
        raise InvalidInputError(
            f"scan {index}, beam {j}: valid range {float(scan.ranges[j])!r} is not below the sentinel {sentinel!r} "
            f"(minus the reader's {_TOLERANCE} m tolerance); pass a larger sentinel"
        )
    exact_status = _read_back_status(scan.ranges, scan, sentinel)
    lost = np.flatnonzero(valid & (exact_status != BeamStatus.VALID))
    if lost.size:
        j = int(lost[0])
        raise InvalidInputError(
            f"scan {index}, beam {j}: valid range {float(scan.ranges[j])!r} would read back as "
            f"{BeamStatus(int(exact_status[j])).name} (interval [{scan.range_min!r}, {scan.range_max!r}], "
            f"sentinel {sentinel!r} +- {_TOLERANCE} m)"
        )
    if precision is None:
        return [repr(v) for v in np.where(valid, scan.ranges, sentinel).tolist()]
    tokens = [f"{v:.{precision}f}" if ok else repr(sentinel) for v, ok in zip(scan.ranges.tolist(), valid.tolist())]
    # Rounding moves a value by at most half a unit of the last decimal, so
    # only beams that close to a threshold can change status: parse just those.
    at_risk = np.flatnonzero(valid & _near_thresholds(scan, sentinel, 10.0**-precision))
    if at_risk.size:
        rounded = np.array([float(tokens[j]) for j in at_risk.tolist()])
        lost = at_risk[_read_back_status(rounded, scan, sentinel) != BeamStatus.VALID]
        for j in lost.tolist():
            tokens[j] = repr(float(scan.ranges[j]))
    return tokens


def _near_thresholds(scan: Scan, sentinel: float, margin: float) -> np.ndarray:
    """Beams within ``margin`` of a value where the reader's status changes.

    Those are 0, ``range_min``, ``range_max`` and the edges of the sentinel's
    tolerance band (see :func:`~probseg.scan.classify_ranges`).
    """
    r = scan.ranges
    near = np.zeros(r.shape, dtype=bool)
    for edge in (0.0, scan.range_min, scan.range_max, sentinel - _TOLERANCE, sentinel + _TOLERANCE):
        if math.isfinite(edge):
            near |= np.abs(r - edge) <= margin
    return near


def _carmen_line(
    scan: Scan, index: int, message: str, sentinel: float, precision: int | None, fallback, hostname: str
) -> str:
    range_text = " ".join(_range_tokens(scan, index, sentinel, precision))
    poses = []
    for name in ("pose", "odom_pose"):
        p = getattr(scan, name)
        if p is None:
            if fallback is None:
                raise InvalidInputError(f"scan {index} has no {name}; CARMEN needs one (pass default_pose=)")
            p = fallback
        poses.append(p)
    pose_text = _fmt(np.concatenate(poses))
    trailer = "" if scan.timestamp is None else f" {scan.timestamp!r} {hostname} {scan.timestamp!r}"
    kind = message
    if message == "auto":
        kind = "FLASER" if _fits_flaser(scan) else "ROBOTLASER1"
    if kind == "FLASER":
        if not _fits_flaser(scan):
            raise InvalidInputError(
                f"scan {index}: {scan.n_beams} beams from {scan.angles[0]:.6g} rad are not the FLASER geometry "
                f"(-90 deg start, 1 deg for 180/181 beams, 0.5 deg for 360/361); use message='ROBOTLASER1' or 'auto'"
            )
        return f"FLASER {scan.n_beams} {range_text} {pose_text}{trailer}\n"
    step = _uniform_step(scan, index)
    fov = step * (scan.n_beams - 1)
    accuracy = scan.sensor.sigma_range
    header = f"0 {float(scan.angles[0])!r} {fov!r} {step!r} {sentinel!r} {accuracy!r} 0"
    return f"ROBOTLASER1 {header} {scan.n_beams} {range_text} 0 {pose_text} 0 0 0 0 0{trailer}\n"
