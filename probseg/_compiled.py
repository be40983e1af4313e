"""Loading probseg's compiled kernels (numba).

Some steps of a segmenter are loops of many small, data-dependent steps (an
interval stack, a shrinking vertex list, a revote loop), where each numpy call
costs more than its arithmetic. Those loops have numba kernels next to the
numpy code they mirror (``segmenters/_*_compiled.py``); this module loads
them.

numba is imported and a module's kernels are compiled (or loaded from
numba's on-disk cache) on first use, so ``import probseg`` does not pay for
it. Set ``PROBSEG_COMPILED=0`` in the environment to run the numpy paths only
(read once, at the first use in a process). Without numba the numpy paths
run, with the same results; a :class:`~probseg.errors.ProbsegWarning` says
so once.

A kernel that meets a value it cannot judge (a NaN or infinite residual, a
variance that is not positive) returns :data:`UNJUDGED` instead of a result,
and its caller reruns the numpy path, which raises the error that names the
problem.
"""

from __future__ import annotations

import contextlib
import functools
import os
import warnings
from typing import Any, Callable, Iterator

from .errors import ProbsegWarning

__all__ = ["ENV_SWITCH", "OK", "UNJUDGED", "load", "numpy_paths"]

#: The environment variable that switches the kernels off (``0``).
ENV_SWITCH = "PROBSEG_COMPILED"

#: Status codes of the kernels.
OK = 0
UNJUDGED = 1


_forced_off = False


def load(builder: Callable[[], dict[str, Callable[..., Any]]]) -> dict[str, Callable[..., Any]] | None:
    """The kernels ``builder`` makes, or None when they are switched off or numba cannot be imported."""
    return None if _forced_off else _load(builder)


@contextlib.contextmanager
def numpy_paths() -> Iterator[None]:
    """Run the numpy paths inside the block (not thread-safe): for baselines and comparisons.

    ``benchmarks/segmenters.py --baseline`` times every configuration both
    ways in one process.
    """
    global _forced_off
    before = _forced_off
    _forced_off = True
    try:
        yield
    finally:
        _forced_off = before


@functools.lru_cache(maxsize=None)
def _load(builder: Callable[[], dict[str, Callable[..., Any]]]) -> dict[str, Callable[..., Any]] | None:
    if os.environ.get(ENV_SWITCH, "1").strip() == "0":
        return None
    try:
        return builder()
    except ImportError as exc:  # pragma: no cover - numba is a dependency
        warnings.warn(f"numba is not importable ({exc}); probseg runs its slower numpy paths",
                      ProbsegWarning, stacklevel=3)
        return None


def njit() -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """numba's ``njit`` with probseg's options: cached on disk, no fast-math (IEEE results)."""
    import numba

    return numba.njit(cache=True, nogil=True)
