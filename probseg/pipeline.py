"""The segmentation pipeline: one scan through one straight pipe.

``scan -> range filter -> ScanPoints -> outlier filter -> Segmenter.groups()
-> postprocess -> SegmentationResult`` (see ``docs/design.md``). The same gate
goes to every stage, so a whole pipeline switches from Euclidean thresholds
to chi-square Mahalanobis tests in one argument, which is what the thesis's
uncertainty-versus-time study (§7.1) varies. Each stage is timed with
:func:`time.perf_counter`, as in the thesis's Tables 2-4.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Iterable, Iterator

import numpy as np

from .errors import ConfigError, InvalidInputError
from .gating import EuclideanGate, Gate, MahalanobisGate
from .gaussian import ScanPoints
from .geometry import Line, Segment
from .scan import Scan
from .segmenters import get_segmenter
from .segmenters.base import Segmenter, as_generator

__all__ = [
    "DEFAULT_MODEL_SIGMA",
    "StageTimings",
    "SegmentationResult",
    "resolve_gate",
    "describe_gate",
    "make_segmenter",
    "segment",
    "segment_many",
    "gate_kind",
    "gate_params",
]

#: ``model_sigma`` of the gate that the string ``"mahalanobis"`` stands for, m.
#: Real walls are not perfect lines and a SICK's systematic error alone is
#: ±15 mm (§2.1); 1 cm keeps a chi-square test from splitting a real wall on
#: every bump while staying well below the 8 cm Euclidean split threshold.
DEFAULT_MODEL_SIGMA = 0.01

#: Significance of the gate that the string ``"mahalanobis"`` stands for (§3.3.5).
DEFAULT_ALPHA = 0.05


@dataclass(frozen=True)
class StageTimings:
    """Wall-clock seconds per pipeline stage (thesis Tables 2-4).

    Attributes
    ----------
    preprocess : float
        Range filter, point construction with covariances, outlier filter.
    segment : float
        The segmenter's ``groups()``.
    postprocess : float
        Gap split, fits, overlaps, endpoints, length check (§6).
    total : float
        The whole call, including bookkeeping between the stages.
    """

    preprocess: float
    segment: float
    postprocess: float
    total: float

    def as_dict(self) -> dict[str, float]:
        """Seconds per stage."""
        return dataclasses.asdict(self)

    def milliseconds(self) -> dict[str, float]:
        """Milliseconds per stage, as the JSON output writes them."""
        return {k: 1e3 * v for k, v in dataclasses.asdict(self).items()}


@dataclass(frozen=True, eq=False)
class SegmentationResult:
    """What :func:`segment` returns for one scan.

    Attributes
    ----------
    segments : tuple of Segment
        The extracted segments with (rho, theta) covariances, sorted by first
        beam index.
    n_beams : int
        Beams in the scan, valid or not.
    n_valid : int
        Valid beams (the denominator of :attr:`used_fraction`).
    n_points_used : int
        Distinct beams that belong to at least one segment (a corner point
        shared by two segments counts once).
    used_fraction : float
        ``n_points_used / n_valid``; 0.0 for a scan without valid beams.
    timings : StageTimings
        Seconds per stage.
    diagnostics : dict
        ``{"range_filter": ..., "outlier_filter": ..., "segmenter": ...,
        "postprocess": ...}``: what each stage removed and why, and the
        segmenter's own details. ``"skipped"`` says why the segmenter did
        not run, when it did not.
    method : str
        The segmenter's registry name.
    gate : Gate or None
        The gate passed to every stage; None means each stage's own default.
    timestamp : float or None
        The scan's timestamp, s.
    scan_index : int or None
        Position of the scan in its sequence, when known.
    """

    segments: tuple[Segment, ...]
    n_beams: int
    n_valid: int
    n_points_used: int
    used_fraction: float
    timings: StageTimings
    diagnostics: dict[str, Any] = field(default_factory=dict)
    method: str = ""
    gate: Gate | None = None
    timestamp: float | None = None
    scan_index: int | None = None

    @property
    def n_segments(self) -> int:
        """Number of segments."""
        return len(self.segments)

    @property
    def gate_description(self) -> str:
        """A one-line description of the gate, for reports."""
        return describe_gate(self.gate)

    @property
    def lines(self) -> tuple[Line, ...]:
        """The segments' lines with their covariances."""
        return tuple(s.line for s in self.segments)


def resolve_gate(gate: Gate | str | None) -> Gate | None:
    """The gate object a ``gate`` argument stands for.

    Parameters
    ----------
    gate : Gate, str or None
        ``None`` or ``"euclidean"``: every stage uses its own Euclidean
        default (split 0.08 m, gap 0.05 m per metre, ...).
        ``"mahalanobis"``: ``MahalanobisGate(alpha=0.05,
        model_sigma=DEFAULT_MODEL_SIGMA)`` for every stage. A Gate object is
        used as given by every stage.

    Raises
    ------
    ConfigError
        For an unknown name or an object that is not a Gate.
    """
    if gate is None:
        return None
    if isinstance(gate, str):
        name = gate.strip().lower()
        if name in ("euclidean", "default"):
            return None
        if name == "mahalanobis":
            return MahalanobisGate(alpha=DEFAULT_ALPHA, model_sigma=DEFAULT_MODEL_SIGMA)
        raise ConfigError(f"unknown gate {gate!r}: use 'euclidean', 'mahalanobis' or a Gate object")
    if not (hasattr(gate, "accept") and hasattr(gate, "needs_variance")):
        raise ConfigError(f"gate must be a Gate (with accept() and needs_variance), got {type(gate).__name__}")
    return gate


def gate_kind(gate: Gate | None) -> str:
    """``"default"``, ``"euclidean"``, ``"mahalanobis"`` or ``"custom"``."""
    if gate is None:
        return "default"
    if isinstance(gate, EuclideanGate):
        return "euclidean"
    if isinstance(gate, MahalanobisGate):
        return "mahalanobis"
    return "custom"


def gate_params(gate: Gate | None) -> dict[str, Any]:
    """The gate's parameters as plain numbers (for JSON); empty when unknown."""
    if gate is None or not dataclasses.is_dataclass(gate):
        return {}
    out: dict[str, Any] = {}
    for f in dataclasses.fields(gate):
        if f.name == "needs_variance":
            continue
        value = getattr(gate, f.name)
        if isinstance(value, (bool, int, float, str)) or value is None:
            out[f.name] = value
    return out


def describe_gate(gate: Gate | None) -> str:
    """``"euclidean (stage defaults)"``, ``"mahalanobis(alpha=0.05, model_sigma=0.01)"`` ..."""
    kind = gate_kind(gate)
    if kind == "default":
        return "euclidean (stage defaults)"
    params = gate_params(gate)
    if kind == "custom":
        return repr(gate)
    return f"{kind}(" + ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in params.items()) + ")"


def make_segmenter(method: str | Segmenter, **params: Any) -> Segmenter:
    """A segmenter from a registry name and parameters, or an instance as given.

    Raises
    ------
    ConfigError
        For an unknown name or parameter, for parameters given together with
        an instance, or for an object without ``groups()``.
    """
    if isinstance(method, str):
        return get_segmenter(method, **params)
    if params:
        raise ConfigError(
            f"segmenter parameters {sorted(params)} were given with a {type(method).__name__} instance; "
            "set them on the instance instead"
        )
    if not callable(getattr(method, "groups", None)):
        raise ConfigError(f"method must be a registry name or a Segmenter, got {type(method).__name__}")
    return method


def _method_name(segmenter: Segmenter) -> str:
    return str(getattr(segmenter, "name", type(segmenter).__name__))


@functools.lru_cache(maxsize=1)
def _default_criteria() -> Any:
    # SegmentCriteria is frozen and validates itself on construction (about
    # 20 µs), so one default instance serves every call.
    from .postprocess import SegmentCriteria

    return SegmentCriteria()


def _refining(criteria: Any) -> Any:
    """The criteria with ``refine_ends`` on, for a segmenter whose groups are bands (``refines_ends``).

    Built once per criteria (a replace validates again, about 20 µs), except
    for criteria that hold an unhashable custom gate, which are built anew.
    """
    try:
        return _refining_cached(criteria)
    except TypeError:
        return _with_refinement(criteria)


def _with_refinement(criteria: Any) -> Any:
    import dataclasses

    return dataclasses.replace(criteria, refine_ends=True)


_refining_cached = functools.lru_cache(maxsize=8)(_with_refinement)


def _criteria(criteria: Any) -> Any:
    if criteria is None:
        return _default_criteria()
    from .postprocess import SegmentCriteria

    if not isinstance(criteria, SegmentCriteria):
        raise ConfigError(f"criteria must be a SegmentCriteria, got {type(criteria).__name__}")
    return criteria


def segment(
    scan: Scan,
    method: str | Segmenter = "split_merge",
    gate: Gate | str | None = None,
    criteria: Any = None,
    rng: np.random.Generator | int | None = None,
    *,
    outlier_filter: bool | None = None,
    fit: str = "tls",
    scan_index: int | None = None,
    **params: Any,
) -> SegmentationResult:
    """Segment one scan into line segments with covariances.

    Parameters
    ----------
    scan : Scan
        The scan, in beam order.
    method : str or Segmenter
        A registry name (``split_merge``, ``ransac``, ``split_ransac``,
        ``hough_revote``, ``hough_neighbour``, ``em``) or a segmenter instance.
    gate : Gate, str or None
        One gate for every thresholded decision of every stage; see
        :func:`resolve_gate`. ``None`` keeps each stage's Euclidean default.
    criteria : SegmentCriteria, optional
        Postprocessing criteria (§3.4, §8.1 defaults when omitted). Where
        its ``refine_ends`` is None (the default), the end refinement runs
        for the segmenters whose ``refines_ends`` is True, those whose
        groups are bands around a line.
    rng : numpy.random.Generator or int, optional
        Randomness for RANSAC and EM; seed 0 when omitted.
    outlier_filter : bool, optional
        Run the §4.2 outlier filter. By default it runs for the segmenters
        whose ``filters_outliers`` is True (Split & Merge, EM), as in the
        thesis, and not for the voting ones (RANSAC, Hough).
    fit : {"tls", "eif"}
        The final line fit of postprocessing (§6.2).
    scan_index : int, optional
        Position of the scan in its sequence, kept in the result.
    **params
        Segmenter parameters, when ``method`` is a name.

    Returns
    -------
    SegmentationResult

    Raises
    ------
    ConfigError
        For an unknown method, parameter or gate.
    InvalidInputError
        When ``scan`` is not a Scan.
    ProbsegError
        Whatever a stage raises on a degenerate input (e.g. a FitError).

    Notes
    -----
    When fewer than ``criteria.min_points`` points survive preprocessing, no
    segment could pass postprocessing, so the segmenter is not run; the result
    is empty and ``diagnostics["skipped"]`` says why. A scan without valid
    beams therefore gives an empty result, not an error, so that one empty
    scan does not stop a stream.
    """
    segmenter = make_segmenter(method, **params)
    return _segment(scan, segmenter, resolve_gate(gate), _criteria(criteria), as_generator(rng),
                    outlier_filter, fit, scan_index)


def _segment(
    scan: Scan,
    segmenter: Segmenter,
    gate: Gate | None,
    criteria: Any,
    rng: np.random.Generator,
    outlier_filter: bool | None,
    fit: str,
    scan_index: int | None,
) -> SegmentationResult:
    from . import postprocess as post
    from . import preprocess as pre

    if not isinstance(scan, Scan):
        raise InvalidInputError(f"segment() needs a Scan, got {type(scan).__name__}")
    if fit not in ("tls", "eif"):
        raise ConfigError(f"fit must be 'tls' or 'eif', got {fit!r}")
    filter_outliers = bool(segmenter.filters_outliers) if outlier_filter is None else bool(outlier_filter)
    diagnostics: dict[str, Any] = {}

    t0 = time.perf_counter()
    ranged, positions = pre._range_filter(scan)
    diagnostics["range_filter"] = {"removed": ranged.removed, "removed_indices": ranged.removed_indices}
    # The range filter's positions are valid beams in order: no need to check them again.
    points = ScanPoints._of_valid_beams(scan, positions)
    if filter_outliers and len(points) > 0:
        # outlier_filter with its defaults, which need no checks; its
        # surviving positions spare a search for the surviving beam indices.
        kept, alive = pre._outlier_filter(points, gate)
        diagnostics["outlier_filter"] = {"removed": kept.removed, "removed_indices": kept.removed_indices,
                                         "rounds": kept.rounds, "converged": kept.converged}
        if alive.size != len(points):
            points = points.take(alive)
    else:
        diagnostics["outlier_filter"] = {"skipped": "off" if not filter_outliers else "no points"}
    t1 = time.perf_counter()

    if len(points) < criteria.min_points:
        # No group can reach min_points, so the segmenter would only find
        # nothing (or fail on a degenerate input); say so instead.
        diagnostics["skipped"] = (
            f"{len(points)} points after preprocessing, fewer than min_points={criteria.min_points}"
        )
        groups: tuple = ()
        diagnostics["segmenter"] = {}
    else:
        grouping = segmenter.groups(points, gate=gate, rng=rng)
        groups = tuple(grouping.groups)
        diagnostics["segmenter"] = dict(grouping.diagnostics)
    t2 = time.perf_counter()

    if groups:
        if criteria.refine_ends is None and getattr(segmenter, "refines_ends", False):
            criteria = _refining(criteria)
        processed = post.postprocess(points, groups, criteria=criteria, gate=gate, fit=fit)
        segments = tuple(processed.segments)
        diagnostics["postprocess"] = dict(processed.diagnostics)
    else:
        segments = ()
        diagnostics["postprocess"] = {}
    t3 = time.perf_counter()

    if segments:
        # Distinct beams over all segments: a mask over the beams, not np.unique's sort.
        beams = np.concatenate([s.indices for s in segments])
        top = int(beams.max())
        if top < 4 * scan.n_beams + 64 and int(beams.min()) >= 0:
            hit = np.zeros(top + 1, dtype=bool)
            hit[beams] = True
            used = int(np.count_nonzero(hit))
        else:  # beam indices far from 0..n_beams-1 (a hand-made scan): count without a mask
            used = int(np.unique(beams).size)
    else:
        used = 0
    n_valid = ranged.indices.size  # range_filter without an interval keeps exactly the valid beams
    t4 = time.perf_counter()
    return SegmentationResult(
        segments=segments,
        n_beams=scan.n_beams,
        n_valid=n_valid,
        n_points_used=used,
        used_fraction=used / n_valid if n_valid else 0.0,
        timings=StageTimings(preprocess=t1 - t0, segment=t2 - t1, postprocess=t3 - t2, total=t4 - t0),
        diagnostics=diagnostics,
        method=_method_name(segmenter),
        gate=gate,
        timestamp=scan.timestamp,
        scan_index=scan_index,
    )


def _warm_started(segmenter: Segmenter, lines: tuple[Line, ...]) -> Segmenter:
    """The segmenter started from the previous scan's lines (thesis §9.2)."""
    if callable(getattr(segmenter, "with_warm_start", None)):
        return segmenter.with_warm_start(lines)  # type: ignore[attr-defined]
    if dataclasses.is_dataclass(segmenter) and "init_lines" in {f.name for f in dataclasses.fields(segmenter)}:
        return dataclasses.replace(segmenter, init_lines=lines)  # type: ignore[type-var]
    raise ConfigError(f"{_method_name(segmenter)} does not support a warm start")


def segment_many(
    scans: Iterable[Scan],
    method: str | Segmenter = "split_merge",
    gate: Gate | str | None = None,
    criteria: Any = None,
    rng: np.random.Generator | int | None = None,
    *,
    outlier_filter: bool | None = None,
    fit: str = "tls",
    progress: bool = False,
    total: int | None = None,
    warm_start: bool = False,
    start_index: int = 0,
    **params: Any,
) -> Iterator[SegmentationResult]:
    """Segment a stream of scans lazily, one result per scan.

    The segmenter, gate and criteria are built once; one Generator serves
    the whole stream, so a seed fixes every scan's result. Memory stays
    bounded: a scan is read, segmented and handed on before the next.

    Parameters
    ----------
    scans : iterable of Scan
    method, gate, criteria, rng, outlier_filter, fit, **params
        As for :func:`segment`.
    progress : bool
        Show a tqdm progress bar on stderr.
    total : int, optional
        Number of scans, for the progress bar; ``len(scans)`` when it has one.
    warm_start : bool
        Start each scan's segmenter from the previous scan's lines (EM,
        thesis §9.2). Needs a segmenter with ``with_warm_start(lines)`` or an
        ``init_lines`` field.
    start_index : int
        ``scan_index`` of the first scan.

    Yields
    ------
    SegmentationResult
    """
    base = make_segmenter(method, **params)
    the_gate = resolve_gate(gate)
    the_criteria = _criteria(criteria)
    generator = as_generator(rng)
    if fit not in ("tls", "eif"):
        raise ConfigError(f"fit must be 'tls' or 'eif', got {fit!r}")
    if warm_start:
        _warm_started(base, ())  # fail before the first scan, not after it
    if total is None and hasattr(scans, "__len__"):
        total = len(scans)  # type: ignore[arg-type]
    iterable: Iterable[Scan] = scans
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(scans, total=total, file=sys.stderr, unit="scan", desc=_method_name(base), leave=False)
        iterable = bar
    segmenter = base
    try:
        for k, scan in enumerate(iterable):
            result = _segment(scan, segmenter, the_gate, the_criteria, generator, outlier_filter, fit,
                              start_index + k)
            if warm_start:
                segmenter = _warm_started(base, result.lines) if result.segments else base
            yield result
    finally:
        if bar is not None:
            bar.close()
