"""Time the full pipeline per scan for every method and both gates (issue #4).

Datasets: the 361-beam ``csail`` CARMEN log from ``../shared/data`` (skipped
with a message when absent) and a simulated 1081-beam Hokuyo UTM-30LX
sequence through the corridor world. For every method and gate it prints the
median milliseconds per scan and the stage breakdown (preprocess, segment,
postprocess), as a Markdown table. Each scan is segmented once per
configuration after a warm-up pass; configurations are interleaved scan by
scan so that machine load affects all of them alike.

With ``--baseline`` every configuration also runs on probseg's numpy paths
(:func:`probseg._compiled.numpy_paths`, the code before the compiled
kernels; same segments), interleaved scan by scan in the same process, and
the table gains that median and the ratio.

Run: ``python benchmarks/segmenters.py [--scans N] [--single-thread] [--baseline]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np


def _limit_threads() -> None:
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=60, help="scans per dataset")
    parser.add_argument("--data", default=None, help="folder with carmen/csail-corrected.log.gz")
    parser.add_argument("--single-thread", action="store_true", help="limit BLAS to one thread (one core)")
    parser.add_argument("--methods", default=None, help="comma-separated subset of methods")
    parser.add_argument("--baseline", action="store_true",
                        help="also time the numpy paths (no compiled kernels), interleaved, and print the ratio")
    args = parser.parse_args()
    if args.single_thread:
        _limit_threads()

    from probseg._compiled import numpy_paths
    from probseg.evaluate.datasets import load_frames
    from probseg.evaluate.experiments import METHODS
    from probseg.pipeline import segment

    methods = tuple(args.methods.split(",")) if args.methods else METHODS
    data = Path(args.data) if args.data else Path(__file__).resolve().parents[2] / "shared" / "data"
    csail = data / "carmen" / "csail-corrected.log.gz"
    datasets = {}
    if csail.exists():
        datasets["csail (361 beams)"] = [f.scan for f in load_frames(csail, args.scans)]
    else:
        print(f"# {csail} not found: skipping the recorded log", file=sys.stderr)
    datasets["sim Hokuyo corridor (1081 beams)"] = [f.scan for f in load_frames("hokuyo:corridor", args.scans)]

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}, numpy {np.__version__}")
    print()
    extra = " numpy paths ms/scan | ratio |" if args.baseline else ""
    print(f"| dataset | method | gate | median ms/scan | preprocess | segment | postprocess | segments/scan |{extra}")
    print("|---|---|---|---|---|---|---|---|" + ("---|---|" if args.baseline else ""))
    for name, scans in datasets.items():
        configs = [(m, g) for m in methods for g in (None, "mahalanobis")]
        times = {c: [] for c in configs}
        base = {c: [] for c in configs}
        counts = {c: [] for c in configs}
        for m, g in configs:  # warm-up: imports, caches, kernel compilation or cache loading
            segment(scans[0], m, gate=g, rng=0)
            with numpy_paths():
                segment(scans[0], m, gate=g, rng=0)
        for k, scan in enumerate(scans):
            for c in configs:
                r = segment(scan, c[0], gate=c[1], rng=k)
                times[c].append((r.timings.total, r.timings.preprocess, r.timings.segment, r.timings.postprocess))
                counts[c].append(r.n_segments)
                if args.baseline:
                    with numpy_paths():
                        b = segment(scan, c[0], gate=c[1], rng=k)
                    base[c].append(b.timings.total)
        for (m, g) in configs:
            t = np.median(np.array(times[(m, g)]), axis=0) * 1e3
            row = (f"| {name} | {m} | {g or 'euclidean'} | {t[0]:.3f} | {t[1]:.3f} | {t[2]:.3f} | {t[3]:.3f} "
                   f"| {np.mean(counts[(m, g)]):.1f} |")
            if args.baseline:
                b0 = float(np.median(base[(m, g)])) * 1e3
                row += f" {b0:.3f} | {t[0] / b0:.2f} |"
            print(row)
            sys.stdout.flush()


if __name__ == "__main__":
    t0 = time.perf_counter()
    main()
    print(f"\n(benchmark took {time.perf_counter() - t0:.1f} s)", file=sys.stderr)
