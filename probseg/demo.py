"""The demo that ``make demo`` runs: every method on the embedded default data.

``python -m probseg.demo [--scans N] [--out DIR] [--real-scans M]``

1. The simulated corridor sequence (:func:`probseg.sim.default_dataset`, 50
   scans by default), segmented with every registered method and the
   Euclidean stage defaults, and with Split & Merge under the Mahalanobis
   gate too. A table gives segments per scan, used points, median time per
   scan, and the true-positive and false-positive rates against the
   simulator's ground truth (walls of at least 0.5 m and 10 hits).
2. When the recorded logs are there (``../shared/data`` next to the repo, or
   the folder in ``$PROBSEG_DATA``), the first scans of the CSAIL log with
   every method, with the ray metrics of Schaefer et al. (2018) in place of a
   ground truth.

Everything goes into ``demo-output/``: one PNG per method (scan, segments,
95 % covariance ellipses, the sensor as a triangle, axes in metres) and one
JSON Lines file per method (``docs/output-schema.md``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

__all__ = ["main", "data_dir", "RunSummary", "run_method"]

#: Walls that count for the true-positive rate: the issue's acceptance rule.
MIN_WALL_LENGTH = 0.5
MIN_WALL_HITS = 10

#: The recorded log used for the real-data part, and how many scans of it.
REAL_LOG = "csail-corrected.log.gz"


def data_dir() -> Path | None:
    """The shared data folder: ``$PROBSEG_DATA``, or ``shared/data`` next to the repo."""
    env = os.environ.get("PROBSEG_DATA")
    path = Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "data"
    return path if path.is_dir() else None


@dataclass(frozen=True)
class RunSummary:
    """One row of the demo table.

    Attributes
    ----------
    label : str
        Method and gate, e.g. ``split_merge`` or ``split_merge+mahalanobis``.
    scans : int
    segments_per_scan : float
    used_percent : float
        Mean over scans of the used fraction of valid points, %.
    median_ms : float
        Median total time per scan, ms.
    tp_rate, fp_rate : float or None
        Against the simulator's truth; None without truth.
    ray_rmse, ray_f : float or None
        Ray metrics (Schaefer et al. 2018) for data without truth.
    coverage : float or None
        Fraction of matched segments whose true (rho, theta) lies inside the
        segment's 95 % covariance ellipse (0.95 for a consistent covariance).
    """

    label: str
    scans: int
    segments_per_scan: float
    used_percent: float
    median_ms: float
    tp_rate: float | None = None
    fp_rate: float | None = None
    ray_rmse: float | None = None
    ray_f: float | None = None
    coverage: float | None = None


def _truth_rates(results: Sequence[Any], truths: Sequence[Any], covariance_alpha: float | None = None) -> Any:
    """Pooled truth metrics over scans; TP counts walls >= 0.5 m with >= 10 hits.

    A segment is false only when it matches no true wall at all, so a correct
    segment on a short wall is not a false positive just because that wall is
    too small to count for the TP rate. ``covariance_alpha``: also match
    inside the segment's own ellipse (see ``match_segments``).
    """
    from .evaluate import accumulate, truth_metrics

    return accumulate(
        truth_metrics(r.segments, t.segments, min_length=MIN_WALL_LENGTH, min_hits=MIN_WALL_HITS,
                      covariance_alpha=covariance_alpha)
        for r, t in zip(results, truths)
    )


def run_method(label: str, scans: Sequence[Any], method: str, gate: Any = None, *, truths: Sequence[Any] | None = None,
               out_dir: Path, plot_index: int = 0, seed: int = 0, warm_start: bool = False) -> RunSummary:
    """Segment ``scans`` with one method, write its JSONL and PNG, summarise.

    Parameters
    ----------
    label : str
        File stem and table label.
    scans : sequence of Scan
    method : str
        Registry name.
    gate : Gate or str, optional
    truths : sequence of GroundTruth, optional
        Per scan, for TP/FP rates and the figure's dashed true walls.
    out_dir : Path
    plot_index : int
        The scan drawn in the figure.
    seed : int
        Seed of the one Generator for the whole sequence.
    warm_start : bool
        Start each scan from the previous scan's lines (EM, thesis §9.2).
    """
    from .io.results import write_results
    from .pipeline import segment_many
    from .plot import plot_segments, save_figure

    results = list(segment_many(scans, method, gate=gate, rng=np.random.default_rng(seed), warm_start=warm_start))
    write_results(out_dir / f"{label}.jsonl", results, scans=scans)
    k = min(plot_index, len(scans) - 1)
    title = f"{label}: scan {k}, {results[k].n_segments} segments\ngate: {results[k].gate_description}"
    ax = plot_segments(scans[k], results[k], truth=None if truths is None else truths[k], title=title,
                       exaggerate=10.0)
    save_figure(ax, out_dir / f"{label}.png")
    tp = fp = rmse = f = coverage = None
    if truths is not None:
        from .evaluate.experiments import TRUTH_COVARIANCE_ALPHA

        # Detection as in the issue #4 acceptance test (5 cm / 2°, or inside the
        # segment's own 3σ ellipse); the coverage over the pairs the fixed
        # tolerance matches, as the experiments' coverage95.
        metrics = _truth_rates(results, truths, TRUTH_COVARIANCE_ALPHA)
        tp, fp = metrics.tp_rate, metrics.fp_rate
        coverage = _truth_rates(results, truths).coverage
    else:
        from .evaluate.ray_metrics import combine_ray_metrics, ray_metrics

        metrics = combine_ray_metrics([ray_metrics(s, r.segments) for s, r in zip(scans, results)])
        rmse, f = float(metrics["rmse_mean"]), float(metrics["f_mean"])
    return RunSummary(
        label=label,
        scans=len(results),
        segments_per_scan=float(np.mean([r.n_segments for r in results])),
        used_percent=100.0 * float(np.mean([r.used_fraction for r in results])),
        median_ms=float(np.median([1e3 * r.timings.total for r in results])),
        tp_rate=tp,
        fp_rate=fp,
        ray_rmse=rmse,
        ray_f=f,
        coverage=coverage,
    )


def _table(rows: Sequence[RunSummary], truth: bool) -> str:
    def fmt(v: float | None, spec: str) -> str:
        return "n/a" if v is None or not np.isfinite(v) else format(v, spec)

    if truth:
        head = f"{'method':<26}{'seg/scan':>9}{'used %':>8}{'median ms':>11}{'TP rate':>9}{'FP rate':>9}{'95% cov':>9}"
        lines = [head, "-" * len(head)]
        for r in rows:
            lines.append(f"{r.label:<26}{r.segments_per_scan:>9.1f}{r.used_percent:>8.1f}{r.median_ms:>11.2f}"
                         f"{fmt(r.tp_rate, '.3f'):>9}{fmt(r.fp_rate, '.3f'):>9}{fmt(r.coverage, '.3f'):>9}")
    else:
        head = f"{'method':<26}{'seg/scan':>9}{'used %':>8}{'median ms':>11}{'ray RMSE m':>11}{'ray f':>7}"
        lines = [head, "-" * len(head)]
        for r in rows:
            lines.append(f"{r.label:<26}{r.segments_per_scan:>9.1f}{r.used_percent:>8.1f}{r.median_ms:>11.2f}"
                         f"{fmt(r.ray_rmse, '.3f'):>11}{fmt(r.ray_f, '.3f'):>7}")
    return "\n".join(lines)


def _runs() -> list[tuple[str, str, str | None, bool]]:
    """(label, method, gate, warm start) of every row."""
    from .segmenters import REGISTRY

    runs: list[tuple[str, str, str | None, bool]] = [(name, name, None, False) for name in REGISTRY]
    runs.insert(1, ("split_merge+mahalanobis", "split_merge", "mahalanobis", False))
    runs.append(("em+warm_start", "em", None, True))
    return runs


def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo; returns the exit status."""
    parser = argparse.ArgumentParser(prog="python -m probseg.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=50, help="simulated scans (default 50)")
    parser.add_argument("--real-scans", type=int, default=30, help="scans of the recorded log (default 30; 0 skips)")
    parser.add_argument("--out", default="demo-output", help="output folder (default demo-output)")
    args = parser.parse_args(argv)

    from .errors import ProbsegError

    try:
        return _run(args)
    except ProbsegError as exc:
        print(f"probseg demo: error: {exc}", file=sys.stderr)
        return 1


def _run(args: argparse.Namespace) -> int:
    from .sim import default_dataset

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()

    pairs = list(default_dataset(n_scans=args.scans, seed=0))
    scans = [s for s, _ in pairs]
    truths = [t for _, t in pairs]
    print(f"simulated corridor: {len(scans)} scans of {scans[0].n_beams} beams "
          f"({scans[0].sensor.name}), ground truth per scan")
    rows = [run_method(label, scans, method, gate, truths=truths, out_dir=out, plot_index=len(scans) // 2,
                       warm_start=warm)
            for label, method, gate, warm in _runs()]
    print(_table(rows, truth=True))
    print(f"TP rate: walls >= {MIN_WALL_LENGTH} m with >= {MIN_WALL_HITS} hits detected; FP rate: segments "
          "matching no true wall; 95% cov: matched segments whose true line is inside their 95% ellipse.")

    folder = data_dir()
    log = None if folder is None else folder / "carmen" / REAL_LOG
    if args.real_scans > 0 and log is not None and log.is_file():
        import itertools

        from .io import read_scans

        real = list(itertools.islice(read_scans(log), args.real_scans))
        real_out = out / log.name.split(".")[0]
        real_out.mkdir(exist_ok=True)
        print(f"\nrecorded log {log.name}: first {len(real)} scans of {real[0].n_beams} beams")
        rows = [run_method(label, real, method, gate, out_dir=real_out, plot_index=0, warm_start=warm)
                for label, method, gate, warm in _runs()]
        print(_table(rows, truth=False))
        print("ray RMSE and f: Schaefer et al. (IROS 2018) ray metrics; no ground truth on real logs.")
    else:
        print("\nrecorded logs not found (set PROBSEG_DATA to the shared/data folder); real-log part skipped")
    print(f"\nwrote {out}/ (a PNG and a JSON Lines file per method) in {time.perf_counter() - started:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
