"""What the postprocessing stages beyond the thesis cost, against the chain without them.

Runs :func:`probseg.pipeline.segment` for every method (each stage's
Euclidean default) on the 361-beam ``csail`` log, once with the default
``SegmentCriteria`` (``assign_corners``, ``trim_ends``,
``split_inconsistent``, ``merge_consistent`` and ``close_corners`` on) and
once with ``SegmentCriteria(consistency_gate=None, end_gate=None,
assign_corners=False)``, the thesis's chain (the baseline), interleaved scan
by scan in one process. Prints the median ms per scan of both, their ratio,
and the trims, splits and merges per scan.

Run: ``python benchmarks/consistency_stages.py [--scans N] [--single-thread]``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=60)
    parser.add_argument("--data", default=None, help="folder with carmen/csail-corrected.log.gz")
    parser.add_argument("--single-thread", action="store_true", help="limit BLAS to one thread")
    args = parser.parse_args()
    if args.single_thread:
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")

    from probseg.evaluate.datasets import load_frames
    from probseg.evaluate.experiments import METHODS
    from probseg.pipeline import segment
    from probseg.postprocess import SegmentCriteria

    data = Path(args.data) if args.data else Path(__file__).resolve().parents[2] / "shared" / "data"
    log = data / "carmen" / "csail-corrected.log.gz"
    if not log.exists():
        raise SystemExit(f"skipped: {log} not found (the recorded logs live in ../shared/data)")
    scans = [f.scan for f in load_frames(log, args.scans)]
    configs = {"baseline": SegmentCriteria(consistency_gate=None, end_gate=None, assign_corners=False),
               "default": SegmentCriteria()}
    print(f"csail, {len(scans)} scans, median ms per scan\n")
    print("| method | without the stages | with them | ratio | trims / scan | splits / scan | merges / scan |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for method in METHODS:
        times: dict[str, list[float]] = {k: [] for k in configs}
        splits = merges = trims = 0
        for scan in scans[:3]:  # warm-up
            for crit in configs.values():
                segment(scan, method, criteria=crit, rng=np.random.default_rng(0))
        for scan in scans:
            for name, crit in configs.items():
                t0 = time.perf_counter()
                r = segment(scan, method, criteria=crit, rng=np.random.default_rng(0))
                times[name].append(time.perf_counter() - t0)
                if name == "default":
                    post = r.diagnostics["postprocess"]
                    splits += post["split_inconsistent"]["n_splits"]
                    merges += post["merge_consistent"]["n_merged"]
                    trims += post["trim_ends"]["n_trimmed"]
        base, new = (1e3 * float(np.median(times[k])) for k in ("baseline", "default"))
        print(f"| {method} | {base:.2f} | {new:.2f} | {new / base:.2f} | {trims / len(scans):.2f} | "
              f"{splits / len(scans):.2f} | {merges / len(scans):.2f} |")


if __name__ == "__main__":
    main()
