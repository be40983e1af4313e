"""Segmentation results as JSON Lines: one JSON object per scan.

The format is documented, as a JSON Schema, in ``docs/output-schema.md``; the
same schema is :data:`RESULT_SCHEMA` here, and :func:`validate_result` checks
an object against it (a small validator for the subset of JSON Schema that the
schema uses, so that jsonschema is not a dependency).

Lines follow the library's conventions: ``x cos(theta) + y sin(theta) = rho``
with ``rho >= 0`` and ``theta`` in (-pi, pi], the covariance in (rho, theta)
order, metres and radians, endpoints and beam indices in the sensor frame of
the scan. Timings are milliseconds.
"""

from __future__ import annotations

import contextlib
import gzip
import io
import json
import math
import os
import sys
from typing import IO, Any, Iterable, Iterator, Mapping

import numpy as np

from ..errors import InvalidInputError, NonFiniteError, ParseError
from ..geometry import Line, Segment
from ..scan import Scan

__all__ = [
    "SCHEMA_VERSION",
    "SCHEMA_VERSIONS",
    "RESULT_SCHEMA",
    "result_to_json",
    "segment_from_json",
    "segments_from_json",
    "write_results",
    "read_results",
    "validate_result",
    "validate",
]

#: Version of the per-scan JSON object that this module writes. Bump the
#: major number on any change that can break a reader; the minor number when
#: a field is added that a reader of the same major version may ignore.
SCHEMA_VERSION = "1.1"
#: Versions that :func:`validate_result` accepts, oldest first. 1.1 added
#: ``beams_reversed``.
SCHEMA_VERSIONS: tuple[str, ...] = ("1.0", "1.1")

_NUMBER = {"type": "number"}
_POINT = {"type": "array", "items": _NUMBER, "minItems": 2, "maxItems": 2}
_COUNTS = {"type": "object", "additionalProperties": {"type": "integer", "minimum": 0}}

#: JSON Schema (draft 2020-12) of one line of a results file.
RESULT_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": "https://probseg.invalid/schema/result-1.1.json",
    "title": "probseg segmentation result of one scan",
    "type": "object",
    "required": [
        "schema_version", "scan_index", "timestamp", "method", "gate",
        "timings_ms", "n_beams", "n_valid", "used_points", "used_fraction", "segments",
    ],
    # beams_reversed came with 1.1: absent in 1.0 objects, required from 1.1 on.
    "if": {"properties": {"schema_version": {"const": "1.0"}}},
    "then": {"not": {"required": ["beams_reversed"]}},
    "else": {"required": ["beams_reversed"]},
    "additionalProperties": False,
    "properties": {
        "schema_version": {"enum": list(SCHEMA_VERSIONS)},
        "scan_index": {"type": "integer", "minimum": 0},
        "timestamp": {"type": ["number", "null"]},
        "method": {"type": "string", "minLength": 1},
        "gate": {
            "type": "object",
            "required": ["kind", "description", "params"],
            "additionalProperties": False,
            "properties": {
                "kind": {"enum": ["default", "euclidean", "mahalanobis", "custom"]},
                "description": {"type": "string"},
                "params": {"type": "object", "additionalProperties": {"type": ["number", "string", "boolean", "null"]}},
            },
        },
        "timings_ms": {
            "type": "object",
            "required": ["preprocess", "segment", "postprocess", "total"],
            "additionalProperties": False,
            "properties": {
                "preprocess": {"type": "number", "minimum": 0},
                "segment": {"type": "number", "minimum": 0},
                "postprocess": {"type": "number", "minimum": 0},
                "total": {"type": "number", "minimum": 0},
            },
        },
        "n_beams": {"type": "integer", "minimum": 0},
        "beams_reversed": {"type": ["boolean", "null"]},
        "n_valid": {"type": "integer", "minimum": 0},
        "used_points": {"type": "integer", "minimum": 0},
        "used_fraction": {"type": "number", "minimum": 0, "maximum": 1},
        "removed": {
            "type": "object",
            "additionalProperties": False,
            "properties": {"range_filter": _COUNTS, "outlier_filter": _COUNTS},
        },
        "segments": {
            "type": "array",
            "items": {
                "type": "object",
                "required": ["rho", "theta", "cov", "start", "end", "n_points", "indices"],
                "additionalProperties": False,
                "properties": {
                    "rho": {"type": "number", "minimum": 0},
                    "theta": {"type": "number", "minimum": -math.pi, "maximum": math.pi},
                    "cov": {"type": "array", "items": _POINT, "minItems": 2, "maxItems": 2},
                    "start": _POINT,
                    "end": _POINT,
                    "n_points": {"type": "integer", "minimum": 1},
                    "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}, "minItems": 1},
                },
            },
        },
    },
}


# -- validation ----------------------------------------------------------------
_TYPES: dict[str, Any] = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, list),
    "string": lambda v: isinstance(v, str),
    "boolean": lambda v: isinstance(v, bool),
    "null": lambda v: v is None,
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
}


def _errors(value: Any, schema: Mapping[str, Any], where: str) -> Iterator[str]:
    """Every way ``value`` breaks ``schema``, as ``"<json path>: <problem>"``."""
    if "type" in schema:
        kinds = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
        if not any(_TYPES[k](value) for k in kinds):
            yield f"{where}: expected {' or '.join(kinds)}, got {type(value).__name__} {value!r:.60}"
            return
    if "const" in schema and value != schema["const"]:
        yield f"{where}: must be {schema['const']!r}, got {value!r:.60}"
    if "enum" in schema and value not in schema["enum"]:
        yield f"{where}: must be one of {schema['enum']}, got {value!r:.60}"
    if _TYPES["number"](value):
        if isinstance(value, float) and not math.isfinite(value):
            yield f"{where}: must be finite, got {value!r}"
        if "minimum" in schema and value < schema["minimum"]:
            yield f"{where}: {value!r} is below the minimum {schema['minimum']}"
        if "maximum" in schema and value > schema["maximum"]:
            yield f"{where}: {value!r} is above the maximum {schema['maximum']}"
    if isinstance(value, str) and len(value) < schema.get("minLength", 0):
        yield f"{where}: string shorter than {schema['minLength']}"
    if isinstance(value, list):
        if len(value) < schema.get("minItems", 0):
            yield f"{where}: {len(value)} items, at least {schema['minItems']} needed"
        if "maxItems" in schema and len(value) > schema["maxItems"]:
            yield f"{where}: {len(value)} items, at most {schema['maxItems']} allowed"
        if "items" in schema:
            for i, item in enumerate(value):
                yield from _errors(item, schema["items"], f"{where}[{i}]")
    if "not" in schema and not any(True for _ in _errors(value, schema["not"], where)):
        banned = schema["not"].get("required") if set(schema["not"]) == {"required"} else None
        yield (f"{where}: field {', '.join(map(repr, banned))} not allowed here" if banned
               else f"{where}: must not match {schema['not']}")
    if "if" in schema:
        branch = "then" if not any(True for _ in _errors(value, schema["if"], where)) else "else"
        if branch in schema:
            yield from _errors(value, schema[branch], where)
    if isinstance(value, dict):
        for key in schema.get("required", ()):
            if key not in value:
                yield f"{where}: missing required field {key!r}"
        props = schema.get("properties", {})
        extra = schema.get("additionalProperties", True)
        for key, item in value.items():
            if key in props:
                yield from _errors(item, props[key], f"{where}.{key}")
            elif extra is False:
                yield f"{where}: unexpected field {key!r}"
            elif isinstance(extra, dict):
                yield from _errors(item, extra, f"{where}.{key}")


def validate(value: Any, schema: Mapping[str, Any]) -> list[str]:
    """Problems of ``value`` against a JSON Schema; an empty list when valid.

    Supports the keywords that :data:`RESULT_SCHEMA` uses: ``type`` (one or a
    list), ``const``, ``enum``, ``required``, ``properties``,
    ``additionalProperties`` (bool or schema), ``items``, ``minItems``,
    ``maxItems``, ``minimum``, ``maximum``, ``minLength``, ``not`` and
    ``if`` / ``then`` / ``else``. Numbers must also be finite, since JSON has
    no NaN.
    """
    return list(_errors(value, schema, "$"))


def validate_result(obj: Any) -> None:
    """Check one results object against :data:`RESULT_SCHEMA` and its invariants.

    Beyond the schema: ``n_points`` equals the number of indices, indices are
    strictly increasing and inside the scan, each covariance is symmetric
    positive semi-definite, ``used_points <= n_valid <= n_beams``, and
    ``beams_reversed`` is present exactly from version 1.1 on.

    Raises
    ------
    InvalidInputError
        Naming the first problems, by JSON path.
    """
    problems = validate(obj, RESULT_SCHEMA)
    if not problems:
        if not obj["used_points"] <= obj["n_valid"] <= obj["n_beams"]:
            problems.append("$: need used_points <= n_valid <= n_beams")
        for k, seg in enumerate(obj["segments"]):
            idx = seg["indices"]
            if seg["n_points"] != len(idx):
                problems.append(f"$.segments[{k}]: n_points {seg['n_points']} != {len(idx)} indices")
            if any(b <= a for a, b in zip(idx, idx[1:])):
                problems.append(f"$.segments[{k}].indices: not strictly increasing")
            if idx and idx[-1] >= obj["n_beams"]:
                problems.append(f"$.segments[{k}].indices: beam {idx[-1]} outside the scan's {obj['n_beams']}")
            c = np.asarray(seg["cov"], dtype=np.float64)
            scale = max(float(np.abs(c).max()), 1e-300)
            if abs(c[0, 1] - c[1, 0]) > 1e-9 * scale or np.linalg.eigvalsh(c).min() < -1e-9 * scale:
                problems.append(f"$.segments[{k}].cov: not symmetric positive semi-definite")
    if problems:
        if any("'beams_reversed'" in p for p in problems):
            problems = [p + " (beams_reversed came with schema 1.1: absent in 1.0, required from 1.1 on)"
                        if "'beams_reversed'" in p else p for p in problems]
        more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
        version = obj.get("schema_version") if isinstance(obj, dict) else None
        version = version if version in SCHEMA_VERSIONS else SCHEMA_VERSION
        raise InvalidInputError(f"result does not match schema {version}: " + "; ".join(problems[:3]) + more)


# -- conversion ----------------------------------------------------------------
def _finite(value: float, where: str) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise NonFiniteError(f"{where} is {v!r}; JSON output needs finite numbers")
    return v


def _segment_to_json(seg: Segment, where: str) -> dict[str, Any]:
    line = seg.line
    cov = np.asarray(line.cov, dtype=np.float64)
    return {
        "rho": _finite(line.rho, f"{where}.rho"),
        "theta": _finite(line.theta, f"{where}.theta"),
        "cov": [[_finite(cov[i, j], f"{where}.cov") for j in range(2)] for i in range(2)],
        "start": [_finite(v, f"{where}.start") for v in np.asarray(seg.start).ravel()],
        "end": [_finite(v, f"{where}.end") for v in np.asarray(seg.end).ravel()],
        "n_points": int(seg.n_points),
        "indices": [int(i) for i in np.asarray(seg.indices).ravel()],
    }


def result_to_json(result: Any, scan_index: int | None = None, *, scan: Scan | None = None) -> dict[str, Any]:
    """The JSON object of one :class:`~probseg.pipeline.SegmentationResult`.

    Parameters
    ----------
    result : SegmentationResult
    scan_index : int, optional
        Position of the scan in its input; ``result.scan_index`` when omitted.
    scan : Scan, optional
        The scan the result came from. Its
        :attr:`~probseg.scan.Scan.beams_reversed` becomes
        ``"beams_reversed"``, which tells how ``indices`` map to the source
        message; without it the field is ``null`` (not known), since the
        result does not carry it.

    Returns
    -------
    dict
        Plain Python values that match :data:`RESULT_SCHEMA`.

    Raises
    ------
    InvalidInputError
        When no scan index is known, or ``scan`` has another number of beams
        than the result.
    NonFiniteError
        When a value is NaN or infinite (JSON cannot carry it; it would mean a
        bug upstream, so it is not silently written as null).
    """
    from ..pipeline import describe_gate, gate_kind, gate_params

    index = result.scan_index if scan_index is None else scan_index
    if index is None:
        raise InvalidInputError("result_to_json needs a scan_index (the result carries none)")
    where = f"scan {int(index)}"
    if scan is not None and scan.n_beams != result.n_beams:
        raise InvalidInputError(
            f"{where}: the scan given has {scan.n_beams} beams but the result {result.n_beams}; not its scan"
        )
    removed: dict[str, dict[str, int]] = {}
    for stage in ("range_filter", "outlier_filter"):
        counts = result.diagnostics.get(stage, {}).get("removed")
        if counts is not None:
            removed[stage] = {str(k): int(v) for k, v in counts.items()}
    ts = result.timestamp
    return {
        "schema_version": SCHEMA_VERSION,
        "scan_index": int(index),
        "timestamp": None if ts is None else _finite(ts, f"{where}: timestamp"),
        "method": str(result.method),
        "gate": {
            "kind": gate_kind(result.gate),
            "description": describe_gate(result.gate),
            "params": gate_params(result.gate),
        },
        "timings_ms": {k: max(0.0, v) for k, v in result.timings.milliseconds().items()},
        "n_beams": int(result.n_beams),
        "beams_reversed": None if scan is None else bool(scan.beams_reversed),
        "n_valid": int(result.n_valid),
        "used_points": int(result.n_points_used),
        "used_fraction": float(result.used_fraction),
        "removed": removed,
        "segments": [_segment_to_json(s, f"{where}: segment {k}") for k, s in enumerate(result.segments)],
    }


def segment_from_json(obj: Mapping[str, Any]) -> Segment:
    """A :class:`~probseg.geometry.Segment` from one entry of ``"segments"``."""
    line = Line.from_params(float(obj["rho"]), float(obj["theta"]), np.asarray(obj["cov"], dtype=np.float64))
    return Segment(
        line=line,
        start=np.asarray(obj["start"], dtype=np.float64),
        end=np.asarray(obj["end"], dtype=np.float64),
        indices=np.asarray(obj["indices"], dtype=np.intp),
    )


def segments_from_json(obj: Mapping[str, Any]) -> tuple[Segment, ...]:
    """The segments of one results object."""
    return tuple(segment_from_json(s) for s in obj["segments"])


# -- files -------------------------------------------------------------------
@contextlib.contextmanager
def _open(target: Any, mode: str) -> Iterator[IO[str]]:
    if hasattr(target, "write" if mode == "w" else "read"):
        yield target
        return
    path = os.fspath(target)
    if path == "-":
        yield sys.stdout if mode == "w" else sys.stdin
        return
    if path.endswith(".gz"):
        with gzip.open(path, mode + "t", encoding="utf-8") as f:
            yield f
    else:
        with open(path, mode, encoding="utf-8", newline="\n") as f:
            yield f


def write_results(path_or_file: Any, results: Iterable[Any], *, start_index: int = 0,
                  flush: bool = False, scans: Iterable[Any] | None = None) -> int:
    """Write results as JSON Lines, one object per scan, as they arrive.

    Parameters
    ----------
    path_or_file : str, os.PathLike or text file
        A path (``.gz`` is gzipped; ``"-"`` is stdout) or an open text file.
    results : iterable of SegmentationResult or dict
        Results (their ``scan_index``, else ``start_index`` + position), or
        objects already made by :func:`result_to_json`.
    start_index : int
        Scan index of the first result that carries none.
    flush : bool
        Flush after every line (for a pipe that a reader follows).
    scans : iterable of Scan, optional
        The scan of each result, in the same order, so that every line says
        whether its beams were reversed (``beams_reversed``, otherwise null).
        Consumed alongside ``results``, one per result (a ready-made dict
        keeps its own field but takes its scan); it must not run out first.

    Returns
    -------
    int
        The number of lines written.

    Raises
    ------
    InvalidInputError
        When ``scans`` runs out before ``results``.
    """
    n = 0
    scan_iter = None if scans is None else iter(scans)
    with _open(path_or_file, "w") as f:
        for k, result in enumerate(results):
            scan = None
            if scan_iter is not None:  # one scan per result, a ready-made dict's too
                try:
                    scan = next(scan_iter)
                except StopIteration:
                    raise InvalidInputError(f"write_results: scans ran out at result {k}") from None
            obj = result if isinstance(result, dict) else result_to_json(
                result, result.scan_index if result.scan_index is not None else start_index + k, scan=scan)
            f.write(json.dumps(obj, allow_nan=False, separators=(",", ":")) + "\n")
            if flush:
                f.flush()
            n += 1
    return n


def read_results(path_or_file: Any, *, validate_objects: bool = True) -> Iterator[dict[str, Any]]:
    """Read a JSON Lines results file lazily, one dict per scan.

    Parameters
    ----------
    path_or_file : str, os.PathLike or text file
    validate_objects : bool
        Check each object with :func:`validate_result`.

    Raises
    ------
    ParseError
        For a line that is not JSON, or (with ``validate_objects``) does not
        match the schema; it names the file and the line number.
    """
    name = getattr(path_or_file, "name", None)
    name = str(name) if name is not None else (
        None if isinstance(path_or_file, io.IOBase) else os.fspath(path_or_file))
    with _open(path_or_file, "r") as f:
        for number, text in enumerate(f, start=1):
            if not text.strip():
                continue
            try:
                obj = json.loads(text)
            except json.JSONDecodeError as exc:
                raise ParseError(f"not a JSON object: {exc.msg} at column {exc.colno}", name, number) from None
            if validate_objects:
                try:
                    validate_result(obj)
                except InvalidInputError as exc:
                    raise ParseError(str(exc), name, number) from None
            yield obj
