"""Scan sequences as numpy ``.npz`` archives, round-tripping exactly.

Layout (format version 2). For ``S`` scans of ``N_s`` beams, ``T = sum N_s``:

=================  ===========  ===============================================
key                shape/dtype  meaning
=================  ===========  ===============================================
``format``         () str       ``"probseg-scans"``
``version``        () int64     2
``offsets``        (S+1,) int64 beams of scan ``s`` are ``offsets[s]:offsets[s+1]``
``ranges``         (T,) f8      raw ranges, invalid ones as read (NaN, inf, ...)
``angles``         (T,) f8      beam angles, rad
``status``         (T,) i1      :class:`~probseg.scan.BeamStatus` codes
``indices``        (T,) int64   beam indices
``range_min``      (S,) f8      usable range interval, m
``range_max``      (S,) f8
``timestamp``      (S,) f8      seconds; NaN where ``has_timestamp`` is False
``has_timestamp``  (S,) bool
``pose``           (S, 3) f8    laser pose; NaN where ``has_pose`` is False
``has_pose``       (S,) bool
``odom_pose``      (S, 3) f8
``has_odom_pose``  (S,) bool
``sensors``        (K,) str     JSON of each distinct SensorModel's fields
``sensor_index``   (S,) int64   which of ``sensors`` each scan uses
``beams_reversed`` (S,) bool    :attr:`~probseg.scan.Scan.beams_reversed`
=================  ===========  ===============================================

Version 1 archives, which lack ``beams_reversed``, are read with it False.

Floats are stored as float64 and the sensor fields as JSON (whose float
representation reads back bit for bit), so ``read_npz(write_npz(scans))``
gives equal arrays and equal sensor models. No pickles are written or read.
"""

from __future__ import annotations

import dataclasses
import json
import os
import zipfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from ..errors import InvalidInputError, ParseError
from ..scan import BeamStatus, Scan, SensorModel

__all__ = ["read_npz", "write_npz", "NPZ_FORMAT", "NPZ_VERSION"]

NPZ_FORMAT = "probseg-scans"
NPZ_VERSION = 2
#: Versions this reader knows; each one's keys beyond version 1's.
_ADDED_KEYS: dict[int, tuple[str, ...]] = {1: (), 2: ("beams_reversed",)}

_KEYS = (
    "format", "version", "offsets", "ranges", "angles", "status", "indices", "range_min", "range_max",
    "timestamp", "has_timestamp", "pose", "has_pose", "odom_pose", "has_odom_pose", "sensors", "sensor_index",
)


def _sensor_json(sensor: SensorModel) -> str:
    return json.dumps(dataclasses.asdict(sensor), sort_keys=True, allow_nan=True)


def write_npz(path: str | os.PathLike, scans: Iterable[Scan], *, compress: bool = True) -> int:
    """Write a sequence of scans to one ``.npz`` archive.

    Parameters
    ----------
    path : str or path-like
        Output file. numpy appends ``.npz`` when the name lacks it; pass a
        name ending in ``.npz`` to know where the file goes.
    scans : iterable of Scan
        Collected in memory, then written in one go.
    compress : bool
        Use ``np.savez_compressed`` (default) or ``np.savez``.

    Returns
    -------
    int
        Number of scans written.

    Raises
    ------
    InvalidInputError
        When an item is not a Scan or its arrays disagree in length.
    """
    scans = list(scans)
    sensors: dict[str, int] = {}
    sensor_index = np.zeros(len(scans), dtype=np.int64)
    offsets = np.zeros(len(scans) + 1, dtype=np.int64)
    pose = np.full((len(scans), 3), np.nan)
    odom_pose = np.full((len(scans), 3), np.nan)
    timestamp = np.full(len(scans), np.nan)
    for s, scan in enumerate(scans):
        if not isinstance(scan, Scan):
            raise InvalidInputError(f"item {s} is a {type(scan).__name__}, not a Scan")
        n = scan.ranges.size
        for name in ("angles", "status", "indices"):
            if getattr(scan, name).shape != (n,):
                raise InvalidInputError(f"scan {s}: {name} has shape {getattr(scan, name).shape}, ranges has ({n},)")
        offsets[s + 1] = offsets[s] + n
        key = _sensor_json(scan.sensor)
        sensor_index[s] = sensors.setdefault(key, len(sensors))
        if scan.timestamp is not None:
            timestamp[s] = scan.timestamp
        if scan.pose is not None:
            pose[s] = scan.pose
        if scan.odom_pose is not None:
            odom_pose[s] = scan.odom_pose

    def cat(name: str, dtype) -> np.ndarray:
        parts = [np.asarray(getattr(scan, name), dtype=dtype) for scan in scans]
        return np.concatenate(parts) if parts else np.empty(0, dtype=dtype)

    arrays = dict(
        format=np.array(NPZ_FORMAT),
        version=np.array(NPZ_VERSION, dtype=np.int64),
        offsets=offsets,
        ranges=cat("ranges", np.float64),
        angles=cat("angles", np.float64),
        status=cat("status", np.int8),
        indices=cat("indices", np.int64),
        range_min=np.array([scan.range_min for scan in scans], dtype=np.float64),
        range_max=np.array([scan.range_max for scan in scans], dtype=np.float64),
        timestamp=timestamp,
        has_timestamp=np.array([scan.timestamp is not None for scan in scans], dtype=bool),
        pose=pose,
        has_pose=np.array([scan.pose is not None for scan in scans], dtype=bool),
        odom_pose=odom_pose,
        has_odom_pose=np.array([scan.odom_pose is not None for scan in scans], dtype=bool),
        sensors=np.array(list(sensors), dtype=np.str_) if sensors else np.empty(0, dtype=np.str_),
        sensor_index=sensor_index,
        beams_reversed=np.array([bool(scan.beams_reversed) for scan in scans], dtype=bool),
    )
    (np.savez_compressed if compress else np.savez)(path, **arrays)
    return len(scans)


def read_npz(path: str | os.PathLike) -> list[Scan]:
    """Read a scan sequence written by :func:`write_npz`.

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    list of Scan

    Raises
    ------
    InvalidInputError
        When the file does not exist.
    ParseError
        When it is not a probseg scan archive, or its arrays are inconsistent;
        the message names the key.
    """
    p = Path(path)
    if not p.is_file():
        raise InvalidInputError(f"npz file not found: {p}")
    where = str(p)
    with open(p, "rb") as fh:
        magic = fh.read(4)
    # np.load takes anything that is neither a zip nor an .npy header for a
    # pickle, and says so, which misleads about a truncated or foreign file.
    if magic != b"PK\x03\x04":
        raise ParseError(f"not an npz archive: the file does not start with a zip header (first bytes {magic!r})",
                         where)
    try:
        with np.load(p, allow_pickle=False) as data:
            missing = [k for k in _KEYS if k not in data.files]
            if missing:
                raise ParseError(f"not a probseg scan archive: missing {', '.join(missing)}", where)
            arrays = {k: data[k] for k in _KEYS}
            # Read now, checked below once the version is known.
            added = {k: data[k] for k in _ADDED_KEYS[NPZ_VERSION] if k in data.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        if isinstance(exc, ParseError):
            raise
        raise ParseError(f"cannot read npz archive: {exc}", where) from None
    try:
        version = int(arrays["version"])
        offsets = np.asarray(arrays["offsets"]).astype(np.int64)
    except (TypeError, ValueError) as exc:
        raise ParseError(f"version and offsets must be integers: {exc}", where) from None
    if str(arrays["format"]) != NPZ_FORMAT or version not in _ADDED_KEYS:
        raise ParseError(
            f"format {str(arrays['format'])!r} version {version}; "
            f"this reader knows {NPZ_FORMAT!r} versions {', '.join(map(str, _ADDED_KEYS))}",
            where,
        )
    n_scans = offsets.size - 1
    missing = [k for k in _ADDED_KEYS[version] if k not in added]
    if missing:
        raise ParseError(f"version {version} archive without {', '.join(missing)}", where)
    reversed_ = added["beams_reversed"] if version >= 2 else np.zeros(max(n_scans, 0), dtype=bool)
    total = int(offsets[-1]) if offsets.size else -1
    if offsets.ndim != 1 or n_scans < 0 or offsets[0] != 0 or np.any(np.diff(offsets) < 0):
        raise ParseError("offsets must start at 0 and never decrease", where)
    for k in ("ranges", "angles", "status", "indices"):
        if arrays[k].shape != (total,):
            raise ParseError(f"{k} has shape {arrays[k].shape}, offsets say ({total},)", where)
    for k in ("range_min", "range_max", "timestamp", "has_timestamp", "has_pose", "has_odom_pose", "sensor_index"):
        if arrays[k].shape != (n_scans,):
            raise ParseError(f"{k} has shape {arrays[k].shape}, expected ({n_scans},)", where)
    if reversed_.shape != (n_scans,) or reversed_.dtype != np.bool_:
        raise ParseError(f"beams_reversed must be ({n_scans},) bool, got {reversed_.shape} {reversed_.dtype}", where)
    for k in ("pose", "odom_pose"):
        if arrays[k].shape != (n_scans, 3):
            raise ParseError(f"{k} has shape {arrays[k].shape}, expected ({n_scans}, 3)", where)
    try:
        sensors = [SensorModel(**json.loads(str(text))) for text in arrays["sensors"]]
    except (TypeError, ValueError) as exc:
        raise ParseError(f"sensors: cannot rebuild a SensorModel: {exc}", where) from None
    if n_scans and (arrays["sensor_index"].min() < 0 or arrays["sensor_index"].max() >= len(sensors)):
        raise ParseError("sensor_index points outside sensors", where)
    _check_beams(arrays, offsets, where)
    scans = []
    for s in range(n_scans):
        lo, hi = int(offsets[s]), int(offsets[s + 1])
        scans.append(
            Scan(
                ranges=arrays["ranges"][lo:hi].copy(),
                angles=arrays["angles"][lo:hi].copy(),
                status=arrays["status"][lo:hi].astype(np.int8),
                indices=arrays["indices"][lo:hi].astype(np.intp),
                range_min=float(arrays["range_min"][s]),
                range_max=float(arrays["range_max"][s]),
                sensor=sensors[int(arrays["sensor_index"][s])],
                timestamp=float(arrays["timestamp"][s]) if arrays["has_timestamp"][s] else None,
                pose=arrays["pose"][s].copy() if arrays["has_pose"][s] else None,
                odom_pose=arrays["odom_pose"][s].copy() if arrays["has_odom_pose"][s] else None,
                beams_reversed=bool(reversed_[s]),
            )
        )
    return scans


def _check_beams(arrays: dict[str, np.ndarray], offsets: np.ndarray, where: str) -> None:
    """An archive from elsewhere, or a damaged one, must not smuggle in bad beams.

    Valid beams need finite positive ranges, angles must be finite and
    strictly increasing within a scan, statuses must be known codes, and
    beam indices must increase.
    """
    ranges, angles = arrays["ranges"].astype(np.float64), arrays["angles"].astype(np.float64)
    status, indices = arrays["status"], arrays["indices"]
    known = np.isin(status, [int(b) for b in BeamStatus])
    valid = status == BeamStatus.VALID
    bad_valid = valid & ~(np.isfinite(ranges) & (ranges > 0))
    for s in range(offsets.size - 1):
        lo, hi = int(offsets[s]), int(offsets[s + 1])
        for mask, what in ((~known[lo:hi], "has an unknown status code"),
                           (bad_valid[lo:hi], "is marked valid but its range is not a positive finite number"),
                           (~np.isfinite(angles[lo:hi]), "has a non-finite angle")):
            hit = np.flatnonzero(mask)
            if hit.size:
                raise ParseError(f"scan {s}, beam {int(hit[0])} {what}", where)
        for values, what in ((angles[lo:hi], "angles"), (indices[lo:hi], "beam indices")):
            down = np.flatnonzero(np.diff(values) <= 0)
            if down.size:
                raise ParseError(f"scan {s}: {what} must increase, beam {int(down[0]) + 1} does not", where)
