"""The segmenter strategy interface (thesis §5).

A segmenter turns the ordered, preprocessed points of one scan into point
groups. It does not fit final lines, check lengths or resolve overlaps: the
shared postprocessing (§6) does that for every segmenter alike. A group may
carry the line hypothesis the segmenter found (RANSAC's consensus line, a
Hough cell, an EM model line), which postprocessing may use as a start.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol, Sequence, runtime_checkable

import numpy as np

from ..errors import ConfigError
from ..gating import Gate
from ..gaussian import ScanPoints
from ..geometry import Line

__all__ = ["PointGroup", "Grouping", "Segmenter", "as_generator", "first_distinct", "run_step"]


@dataclass(frozen=True, eq=False)
class PointGroup:
    """A group of points that a segmenter believes lie on one line.

    Attributes
    ----------
    indices : ndarray of int
        Sorted beam indices into the original scan.
    line : Line or None
        The segmenter's line hypothesis, if it has one.
    """

    indices: np.ndarray
    line: Line | None = None

    def __len__(self) -> int:
        return int(self.indices.size)


@dataclass(frozen=True, eq=False)
class Grouping:
    """What :meth:`Segmenter.groups` returns.

    Attributes
    ----------
    groups : tuple of PointGroup
        In order of increasing first beam index.
    diagnostics : dict
        Method-specific details (iterations, trials, the Hough accumulator
        and its maxima, EM responsibilities ...), for plots and studies.
    """

    groups: tuple[PointGroup, ...]
    diagnostics: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class Segmenter(Protocol):
    """A segmentation strategy: a frozen dataclass of its parameters.

    Attributes
    ----------
    name : str
        Registry name (``split_merge``, ``ransac`` ...).
    filters_outliers : bool
        Whether the pipeline runs the §4.2 outlier filter before this
        segmenter by default (the thesis does for Split & Merge and EM).
    refines_ends : bool
        Whether the pipeline runs :func:`probseg.postprocess.refine_ends` on
        this segmenter's groups when ``SegmentCriteria.refine_ends`` is None
        (the default): True where a group is the points in a band around a
        line, which ends where the band leaves the scan rather than where
        the wall ends. A segmenter without the attribute counts as False.
    """

    name: ClassVar[str]
    filters_outliers: ClassVar[bool]
    refines_ends: ClassVar[bool]

    def groups(self, points: ScanPoints, gate: Gate | None = None,
               rng: np.random.Generator | None = None) -> Grouping:
        """Group the points.

        Parameters
        ----------
        points : ScanPoints
            Preprocessed points of one scan, in beam order.
        gate : Gate, optional
            Replaces the segmenter's default Euclidean gate in every
            thresholded decision; a MahalanobisGate switches them all to
            chi-square tests.
        rng : numpy.random.Generator, optional
            Randomness for RANSAC and EM; a fixed seed when omitted.
        """
        ...


def as_generator(rng: Any) -> np.random.Generator:
    """A Generator from ``None`` (seed 0), a non-negative int seed, a SeedSequence, or a Generator.

    Raises
    ------
    ConfigError
        For anything else (a negative or non-integral seed, a string ...).
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None:
        return np.random.default_rng(0)
    if isinstance(rng, np.random.SeedSequence):
        return np.random.default_rng(rng)
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool) and rng >= 0:
        return np.random.default_rng(int(rng))
    raise ConfigError(f"rng must be None, a non-negative integer seed or a numpy Generator, got {rng!r}")


def first_distinct(arrays: Sequence[np.ndarray]) -> list[int]:
    """Positions of the arrays whose bytes no earlier array has: the first of equal ones, in order.

    One group of points handed over twice adds nothing: Hough by
    neighbourship's candidates and the postprocessing's pieces drop repeats
    with this.
    """
    seen: set[bytes] = set()
    out = []
    for k, a in enumerate(arrays):
        key = a.tobytes()
        if key not in seen:
            seen.add(key)
            out.append(k)
    return out


def run_step(gate: Gate) -> int:
    """How far apart, in beam order, two inliers may be and still continue one run.

    The run rule of RANSAC's and Hough by Revoting's ``connected`` option:
    a group is the longest run of the points its line's gate accepts, and
    the points the line merely crosses elsewhere stay for later lines.

    1 for a band (a Euclidean gate): any point between two inliers, one the
    band rejects or one an earlier group took, ends the run. 2 for a gate
    that uses variances (a chi-square test): it rejects a share ``alpha`` of
    a line's own points by design, so one such point between two inliers
    does not end the run, and two do. A point between stays out of the group.

    Parameters
    ----------
    gate : Gate

    Returns
    -------
    int
    """
    return 2 if gate.needs_variance else 1
