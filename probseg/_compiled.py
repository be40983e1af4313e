"""Loading probseg's compiled kernels (numba).

Some steps of a segmenter are loops of many small, data-dependent steps (an
interval stack, a shrinking vertex list, a revote loop), where each numpy call
costs more than its arithmetic. Those loops have numba kernels next to the
numpy code they mirror (``segmenters/_*_compiled.py``,
``_postprocess_compiled.py``, ``_preprocess_compiled.py``); this module loads
them.

A kernel module (and numba) is imported on first use, and numba compiles
its kernels on their first call or loads them from its on-disk cache, so
``import probseg`` does not pay for it. Set ``PROBSEG_COMPILED=0`` in the
environment to run the numpy paths only (read once, at the first use in a
process). Without numba the numpy paths run, with the same results; a
:class:`~probseg.errors.ProbsegWarning` says so once.

A kernel that meets a value it cannot judge (a NaN or infinite residual, a
variance that is not positive) returns :data:`UNJUDGED` instead of a result,
and its caller reruns the numpy path, which raises the error that names the
problem.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import os
import warnings
from typing import Any, Callable, Iterator

from .errors import ProbsegWarning
from .gating import EuclideanGate, MahalanobisGate

__all__ = ["ENV_SWITCH", "OK", "UNJUDGED", "gate_parameters", "kernels", "numpy_paths"]

#: The environment variable that switches the kernels off (``0``).
ENV_SWITCH = "PROBSEG_COMPILED"

#: Status codes of the kernels.
OK = 0
UNJUDGED = 1

#: Gate kinds the kernels implement.
EUCLIDEAN = 0
MAHALANOBIS = 1

#: Why RANSAC's draw loop stopped.
RANSAC_TOO_FEW_POINTS = 0
RANSAC_MAX_FAILURES = 1

#: The kernel modules, by the name callers ask for.
_MODULES = {
    "split_merge": "probseg.segmenters._split_merge_compiled",
    "hough": "probseg.segmenters._hough_compiled",
    "ransac": "probseg.segmenters._ransac_compiled",
    "em": "probseg.segmenters._em_compiled",
    "postprocess": "probseg._postprocess_compiled",
    "preprocess": "probseg._preprocess_compiled",
}

_forced_off = False


def kernels(name: str) -> dict[str, Callable[..., Any]] | None:
    """The kernels of one module: a key of ``_MODULES`` (``"split_merge"``, ``"preprocess"`` ...).

    None when they are switched off (:data:`ENV_SWITCH`, :func:`numpy_paths`)
    or numba cannot be imported; the caller then runs its numpy path.
    """
    return None if _forced_off else _load(name)


def gate_parameters(gate: Any, limit: float | None = None,
                    dof: int = 1) -> tuple[int, float, float, float, float] | None:
    """``(kind, threshold, per_metre, model_sigma^2, chi2 limit)`` of a built-in gate, as the kernels take it.

    None for any other gate (a subclass included): only the two built-in
    gates' tests are compiled. ``limit`` replaces a MahalanobisGate's
    ``threshold(dof)`` (a family-wise level, for instance).
    """
    if type(gate) is EuclideanGate:
        return EUCLIDEAN, float(gate.threshold), float(gate.per_metre), 0.0, 0.0
    if type(gate) is MahalanobisGate:
        chi2 = float(gate.threshold(dof)) if limit is None else float(limit)
        return MAHALANOBIS, 0.0, 0.0, float(gate.model_sigma) ** 2, chi2
    return None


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
def _load(name: str) -> dict[str, Callable[..., Any]] | None:
    if os.environ.get(ENV_SWITCH, "1").strip() == "0":
        return None
    try:
        # The kernels are module-level functions, so that numba's on-disk
        # cache finds them again in the next process (closures that call
        # other kernels are compiled anew every time).
        module = importlib.import_module(_MODULES[name])
    except ImportError as exc:  # pragma: no cover - numba is a dependency
        warnings.warn(f"numba is not importable ({exc}); probseg runs its slower numpy paths",
                      ProbsegWarning, stacklevel=3)
        return None
    return module.KERNELS
