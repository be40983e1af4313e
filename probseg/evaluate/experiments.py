"""The thesis's studies as experiments that anyone can rerun (thesis §7, §8).

Each experiment takes a dataset (see :mod:`probseg.evaluate.datasets`: a
simulated world, a recorded log, or scans), runs the pipeline, and returns a
tidy :class:`~probseg.evaluate.tables.Table`. :mod:`probseg.evaluate.figures`
draws them. ``probseg study NAME`` runs them from the command line.

========================  ============================================  ==========
experiment                question                                      thesis
========================  ============================================  ==========
``uncertainty_vs_time``   what does Mahalanobis gating cost, and buy?   §7.1
``sweeps``                parameters against time and quality           §7.2-7.5
``comparison``            all methods, §8.1 parameters                  §8.1
``robustness``            one line in a uniform point cloud             §8.1
``consistency``           are the covariances calibrated (NEES)?        new
========================  ============================================  ==========

Every experiment is seeded. ``size="small"`` runs in well under a minute and
is what the tests and notebooks use; ``size="full"`` is the real study.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from ..errors import ConfigError
from ..geometry import angle_difference
from .datasets import Frame, dataset_names, load_frames
from .matching import TruthMetrics, split_clutter, truth_metrics
from .ray_metrics import combine_ray_metrics, ray_metrics
from .tables import Table

__all__ = [
    "METHODS",
    "TRUTH_MIN_LENGTH",
    "TRUTH_MIN_HITS",
    "uncertainty_vs_time",
    "sweeps",
    "comparison",
    "robustness",
    "consistency",
    "EXPERIMENTS",
    "run_experiment",
    "score_results",
    "split_clutter",
]

#: Every registered segmenter, in the thesis's order.
METHODS = ("split_merge", "ransac", "split_ransac", "hough_revote", "hough_neighbour", "em")

#: Truth walls that count for the true-positive rate: at least 0.5 m long with
#: at least 10 hits (a shorter or sparser wall cannot meet the §8.1 criteria
#: reliably). Shorter true walls still protect their segments from counting as
#: false positives.
TRUTH_MIN_LENGTH = 0.5
TRUTH_MIN_HITS = 10
#: The noise-aware tolerance of the ``*_3sigma`` columns and of the issue #4
#: acceptance test: a segment also matches a wall inside its own 3σ ellipse
#: (two-sided 3σ tail, NEES <= 11.8); see ``match_segments(covariance_alpha=)``.
TRUTH_COVARIANCE_ALPHA = 0.0027

#: The gate the experiments call "mahalanobis": the pipeline's shortcut.
MAHALANOBIS = "mahalanobis"

_SIZES = {
    # experiment -> size -> (datasets, scans per dataset)
    "uncertainty_vs_time": {
        "small": ("corridor", 6),
        "full": ("corridor,laboratory,office,rangenoise:corridor,hokuyo:corridor", 60),
    },
    "comparison": {"small": ("corridor", 6), "full": ("worlds", 60)},
    "consistency": {"small": ("laboratory", 6), "full": ("corridor,laboratory,office,hokuyo:corridor", 60)},
    "sweeps": {"small": ("laboratory", 3), "full": ("corridor,laboratory", 20)},
}


def _size(experiment: str, size: str) -> tuple[str, int]:
    try:
        return _SIZES[experiment][size]
    except KeyError:
        raise ConfigError(f"size must be 'small' or 'full', got {size!r}") from None


# -- scoring -----------------------------------------------------------------


def score_results(frames: Sequence[Frame], results: Sequence[Any]) -> dict[str, float]:
    """Quality figures of one method's results over a dataset.

    With truth: the :class:`~probseg.evaluate.matching.TruthMetrics` figures
    (TP and FP rates, σΔrho, σΔtheta, fragments, NEES and coverage), over the
    truth walls of at least :data:`TRUTH_MIN_LENGTH` m with
    :data:`TRUTH_MIN_HITS` hits, plus the clutter rate. Always: the ray metrics
    of Schaefer et al. (RMSE, f, J), segments per scan and used points.
    """
    row: dict[str, float] = {}
    rays = [ray_metrics(f.scan, r.segments) for f, r in zip(frames, results)]
    agg = combine_ray_metrics(rays) if rays else {}
    row["segments_per_scan"] = float(np.mean([r.n_segments for r in results])) if results else float("nan")
    row["used_points"] = float(np.mean([r.used_fraction for r in results])) if results else float("nan")
    row["ray_rmse"] = agg.get("rmse_pooled", float("nan"))
    row["ray_f"] = agg.get("f_pooled", float("nan"))
    row["vertices"] = agg.get("vertices_mean", float("nan"))
    with_truth = [(f, r) for f, r in zip(frames, results) if f.truth is not None]
    if with_truth:
        parts, aware, clutter, extracted = [], [], 0, 0
        for f, r in with_truth:
            walls, n_clutter = split_clutter(r.segments, f.truth)
            clutter += n_clutter
            extracted += r.n_segments
            parts.append(truth_metrics(walls, f.truth.segments, min_length=TRUTH_MIN_LENGTH, min_hits=TRUTH_MIN_HITS))
            aware.append(truth_metrics(walls, f.truth.segments, min_length=TRUTH_MIN_LENGTH, min_hits=TRUTH_MIN_HITS,
                                       covariance_alpha=TRUTH_COVARIANCE_ALPHA))
        m = TruthMetrics.combine(parts)
        m3 = TruthMetrics.combine(aware)
        row.update(
            tp_rate=m.tp_rate,
            fp_rate=m.fp_rate,
            tp_rate_3sigma=m3.tp_rate,
            fp_rate_3sigma=m3.fp_rate,
            phantom_rate=m.phantom_rate,
            clutter_rate=clutter / extracted if extracted else float("nan"),
            fragments_per_wall=m.fragments_per_wall,
            length_recovered=m.length_recovered,
            endpoint_error=m.endpoint_error,
            sigma_drho=m.sigma_drho,
            sigma_dtheta_deg=float(np.rad2deg(m.sigma_dtheta)),
            mean_nees=m.mean_nees,
            coverage95=m.coverage,
            matched_pairs=m.n_pairs,
        )
    return row


def _timing_row(results: Sequence[Any]) -> dict[str, float]:
    t = {k: np.array([getattr(r.timings, k) for r in results]) * 1e3 for k in ("preprocess", "segment", "postprocess", "total")}
    return {f"{k}_ms": float(np.median(v)) for k, v in t.items()}


def _run(frames: Sequence[Frame], method: str, gate: Any, seed: int, params: dict[str, Any] | None = None,
         **kwargs: Any) -> list[Any]:
    from ..pipeline import segment

    rng = np.random.default_rng(seed)
    return [segment(f.scan, method, gate=gate, rng=rng, scan_index=f.index, **kwargs, **(params or {}))
            for f in frames]


def _progress(iterable: Iterable[Any], progress: bool, total: int | None = None, desc: str = "") -> Iterable[Any]:
    if not progress:
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, leave=False)


def _datasets(data: Any, default: str) -> list[Any]:
    return dataset_names(default if data is None else data)


def _frames(spec: Any, n: int, seed: int) -> list[Frame]:
    return load_frames(spec, n, seed)


def _gate_label(gate: Any) -> str:
    if gate is None or isinstance(gate, str):
        return gate or "euclidean"
    from ..pipeline import describe_gate

    return describe_gate(gate)


def _label(spec: Any) -> str:
    """A dataset's name in the tables: the spec for a built-in world, the file name for a log."""
    import os

    if isinstance(spec, (str, os.PathLike)):
        text = os.fspath(spec)
        return os.path.basename(text.rstrip("/\\")) if os.sep in text or os.path.exists(text) else text
    return getattr(spec, "name", "scans")


def _warm_up(frames: Sequence[Frame], methods: Sequence[str]) -> None:
    # The first call of a method pays imports and caches; keep that out of the medians.
    if frames:
        for method in methods:
            _run(frames[:1], method, None, 0)
            _run(frames[:1], method, MAHALANOBIS, 0)


# -- 1. uncertainty versus time (§7.1) -------------------------------------------


def uncertainty_vs_time(
    data: Any = None,
    methods: Sequence[str] = METHODS,
    *,
    size: str = "small",
    n_scans: int | None = None,
    seed: int = 0,
    progress: bool = False,
) -> Table:
    """What Mahalanobis gating costs in time and buys in quality (thesis §7.1).

    Every method runs with the Euclidean stage defaults and with the
    ``"mahalanobis"`` gate (alpha 0.05, model_sigma 1 cm) over the same scans;
    the two runs alternate scan by scan so that machine load hits both alike.

    Parameters
    ----------
    data : dataset spec, optional
        Default: the corridor (small) or the corridor, laboratory and office,
        the corridor with range-proportional noise, and the 1081-beam Hokuyo
        corridor (full); any log path works too.
    methods : sequence of str
    size : {"small", "full"}
    n_scans : int, optional
        Scans per dataset; overrides the size's default.
    seed : int
    progress : bool
        Show a progress bar on stderr.

    Returns
    -------
    Table
        One row per dataset × method × gate with the median stage times (ms),
        their increase over the Euclidean run (%), and the quality figures of
        :func:`score_results`. The thesis's stages map as: outlier filter ->
        ``preprocess``, split distances -> ``segment``, inter-segment check ->
        ``postprocess``; it measured +17.83 %, +46 % and +8.62 % for them and
        +6.82 % overall, with "insignificant" differences in the results.
    """
    specs, default_n = _size("uncertainty_vs_time", size)
    n = n_scans or default_n
    rows = []
    for spec in _progress(_datasets(data, specs), progress, desc="datasets"):
        frames = _frames(spec, n, seed)
        _warm_up(frames, methods)
        for method in methods:
            runs: dict[str, list[Any]] = {"euclidean": [], "mahalanobis": []}
            rng_e, rng_m = np.random.default_rng(seed), np.random.default_rng(seed)
            from ..pipeline import segment

            for f in frames:
                runs["euclidean"].append(segment(f.scan, method, gate=None, rng=rng_e, scan_index=f.index))
                runs["mahalanobis"].append(segment(f.scan, method, gate=MAHALANOBIS, rng=rng_m, scan_index=f.index))
            base = _timing_row(runs["euclidean"])
            for gate, results in runs.items():
                timing = _timing_row(results)
                row: dict[str, Any] = {"dataset": _label(spec), "method": method, "gate": gate, "scans": len(frames)}
                row.update(timing)
                for k, v in timing.items():
                    row[k.replace("_ms", "_increase_pct")] = 100.0 * (v / base[k] - 1.0) if base[k] > 0 else float("nan")
                row.update(score_results(frames, results))
                rows.append(row)
    return Table.from_rows("uncertainty_vs_time", rows, {"size": size, "scans": n, "seed": seed})


# -- 2. parameter sweeps (§7.2-7.5) -------------------------------------------------

#: The swept parameters per method (thesis §7.2-7.5).
SWEEPS: dict[str, dict[str, dict[str, tuple[Any, ...]]]] = {
    "small": {
        "split_merge": {"split_threshold": (0.02, 0.08, 0.2)},
        "split_ransac": {"omega": (0.5, 0.8), "z": (0.9, 0.99)},
        "hough_revote": {"theta_step_deg": (2.0, 6.0)},
        "em": {"sigma": (0.01, 0.02), "max_iterations": (20,), "init": ("grid_medium",)},
    },
    "full": {
        "split_merge": {"split_threshold": (0.01, 0.02, 0.04, 0.06, 0.08, 0.1, 0.15, 0.2, 0.3)},
        "ransac": {"omega": (0.1, 0.2, 0.3, 0.5), "z": (0.8, 0.9, 0.99)},
        "split_ransac": {"omega": (0.5, 0.6, 0.7, 0.8, 0.9), "z": (0.8, 0.9, 0.95, 0.99)},
        "hough_revote": {"theta_step_deg": (1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 10.0)},
        "hough_neighbour": {"theta_step_deg": (1.0, 2.0, 4.0)},
        "em": {
            "sigma": (0.01, 0.02, 0.05, 0.1),
            "max_iterations": (5, 10, 20, 50),
            "init": ("grid_big", "grid_medium", "grid_small", "random"),
        },
    },
}

#: Methods whose results depend on the seed: the sweeps report their spread.
_RANDOM_METHODS = ("ransac", "split_ransac", "em")


def _grid(axes: dict[str, tuple[Any, ...]]) -> list[dict[str, Any]]:
    combos: list[dict[str, Any]] = [{}]
    for name, values in axes.items():
        combos = [dict(c, **{name: v}) for c in combos for v in values]
    return combos


def _segmenter_params(params: dict[str, Any]) -> dict[str, Any]:
    out = dict(params)
    if "theta_step_deg" in out:
        out["theta_step"] = float(np.deg2rad(out.pop("theta_step_deg")))
    return out


def sweeps(
    data: Any = None,
    methods: Sequence[str] | None = None,
    *,
    size: str = "small",
    n_scans: int | None = None,
    seeds: int | None = None,
    seed: int = 0,
    progress: bool = False,
) -> Table:
    """Parameters against time and quality (thesis §7.2-7.5).

    Split & Merge's split threshold (Fig. 30), RANSAC's ω and z against time
    and the spread of results over seeds (Figs. 32-34, Table 3), the Hough
    θ-step (Figs. 49-51), and EM's σ, maximum iterations and initial model
    (Table 5, Fig. 58, Table 6). Each combination runs over the same scans;
    the random methods run once per seed and report the spread over seeds.

    Returns
    -------
    Table
        One row per dataset × method × parameter combination: the parameters
        (unset ones NaN), the median total time, the quality figures, and for
        the random methods ``tp_rate_std`` and ``segments_std`` over seeds.
    """
    specs, default_n = _size("sweeps", size)
    n = n_scans or default_n
    n_seeds = seeds or (3 if size == "small" else 10)
    grid = SWEEPS[size] if size in SWEEPS else SWEEPS["small"]
    chosen = tuple(grid) if methods is None else tuple(methods)
    unknown = [m for m in chosen if m not in SWEEPS["full"]]
    if unknown:
        raise ConfigError(f"no sweep defined for {unknown}; sweepable: {', '.join(SWEEPS['full'])}")
    rows = []
    for spec in _datasets(data, specs):
        frames = _frames(spec, n, seed)
        _warm_up(frames, chosen)
        jobs = [(m, p) for m in chosen for p in _grid(grid.get(m, SWEEPS["full"][m]))]
        for method, params in _progress(jobs, progress, total=len(jobs), desc=f"sweeps {_label(spec)}"):
            seed_list = range(seed, seed + (n_seeds if method in _RANDOM_METHODS else 1))
            per_seed = []
            timings = []
            for s in seed_list:
                results = _run(frames, method, None, s, _segmenter_params(params))
                per_seed.append(score_results(frames, results))
                timings.append(_timing_row(results)["total_ms"])
            row: dict[str, Any] = {"dataset": _label(spec), "method": method}
            row.update(params)
            row["seeds"] = len(per_seed)
            row["total_ms"] = float(np.median(timings))
            for key in per_seed[0]:
                row[key] = float(np.mean([p[key] for p in per_seed]))
            if len(per_seed) > 1:
                for key in ("tp_rate", "segments_per_scan", "ray_rmse"):
                    if key in per_seed[0]:
                        row[f"{key}_std"] = float(np.std([p[key] for p in per_seed]))
            rows.append(row)
    return Table.from_rows("sweeps", rows, {"size": size, "scans": n, "seeds": n_seeds, "seed": seed})


# -- 3. comparison (§8.1) ---------------------------------------------------------------


def comparison(
    data: Any = None,
    methods: Sequence[str] = METHODS,
    *,
    gate: Any = None,
    size: str = "small",
    n_scans: int | None = None,
    seed: int = 0,
    progress: bool = False,
) -> Table:
    """All methods on the same scans with the §8.1 parameters (thesis §8.1).

    Reports the median time per stage (Fig. 67), the used points as a
    fraction of the valid points (Table 7: Split & Merge 91 %, RANSAC 73 %,
    Hough 82 %, EM 72 % in the thesis) and the quality figures.
    """
    specs, default_n = _size("comparison", size)
    n = n_scans or default_n
    rows = []
    for spec in _progress(_datasets(data, specs), progress, desc="datasets"):
        frames = _frames(spec, n, seed)
        _warm_up(frames, methods)
        for method in methods:
            results = _run(frames, method, gate, seed)
            row: dict[str, Any] = {"dataset": _label(spec), "method": method,
                                   "gate": _gate_label(gate), "scans": len(frames)}
            row.update(_timing_row(results))
            row.update(score_results(frames, results))
            rows.append(row)
    return Table.from_rows("comparison", rows, {"size": size, "scans": n, "seed": seed})


# -- 4. robustness (§8.1, Fig. 69) -------------------------------------------------------

ROBUSTNESS_METHODS = ("ransac", "hough_revote", "em")
#: What a cloud without beam order needs: RANSAC's pairs from the whole set,
#: every inlier counted instead of the run of beam-order neighbours
#: (RANSAC's and Hough by Revoting's ``connected``), and EM's new lines from
#: random pairs only, not from stretches of unexplained points (``seed_runs``),
#: with each point read on its own, not by runs (``switch_cost``), as in the
#: thesis.
_UNORDERED_PARAMS = {
    "ransac": {"pair_window": None, "connected": False},
    "split_ransac": {"pair_window": None, "connected": False},
    "hough_revote": {"connected": False},
    "em": {"seed_runs": False, "switch_cost": None},
}


@dataclass(frozen=True)
class _Cloud:
    points: Any
    inliers: np.ndarray  # beam indices of the line's points
    rho: float
    theta: float


def _robustness_cloud(inlier_rate: float, n_points: int, rng: np.random.Generator) -> _Cloud:
    """One 1 m line segment in a 1 m x 1 m square of uniform points (Fig. 69).

    The square is centred 3 m in front of the sensor; the line passes through
    the square's centre at a random angle and is clipped to a 1 m long piece
    within the square; its points carry SICK noise. Points are ordered by
    bearing, as a scan would give them.
    """
    from ..gaussian import ScanPoints
    from ..scan import SICK_LMS200

    n_line = int(round(inlier_rate * n_points))
    centre = np.array([3.0, 0.0])
    phi = rng.uniform(-np.pi / 2, np.pi / 2)
    direction = np.array([np.cos(phi), np.sin(phi)])
    # Half-length that keeps the 1 m piece inside the unit square.
    half = min(0.5, 0.5 / max(abs(direction[0]), abs(direction[1])) - 1e-9)
    s = rng.uniform(-half, half, n_line)
    line_xy = centre + s[:, None] * direction
    cloud_xy = centre + rng.uniform(-0.5, 0.5, (n_points - n_line, 2))
    xy = np.vstack((line_xy, cloud_xy))
    r = np.hypot(xy[:, 0], xy[:, 1])
    a = np.arctan2(xy[:, 1], xy[:, 0])
    r = r + rng.normal(0.0, SICK_LMS200.sigma_range, r.size) * (np.arange(r.size) < n_line)
    order = np.argsort(a, kind="stable")
    a_sorted = a[order]
    # Bearings must increase strictly to be beams; nudge exact ties.
    a_sorted = a_sorted + np.arange(a_sorted.size) * 1e-12
    points = ScanPoints.from_polar(r[order], a_sorted, SICK_LMS200.polar_covariances(r[order]))
    inlier_positions = np.flatnonzero(order < n_line)
    normal = np.array([-direction[1], direction[0]])
    rho = float(centre @ normal)
    theta = float(np.arctan2(normal[1], normal[0]))
    if rho < 0:
        rho, theta = -rho, float(angle_difference(theta, -np.pi))
    return _Cloud(points, points.indices[inlier_positions], rho, theta)


def robustness(
    inlier_rates: Sequence[float] = (0.9, 0.7, 0.5, 0.3, 0.2, 0.1, 0.05),
    methods: Sequence[str] = ROBUSTNESS_METHODS,
    *,
    size: str = "small",
    n_seeds: int | None = None,
    n_points: int = 200,
    seed: int = 0,
    progress: bool = False,
) -> Table:
    """Find one segment inside a uniform point cloud (thesis §8.1, Fig. 69).

    ``n_points`` points in a 1 m² square, of which ``inlier_rate`` lie on a
    1 m segment; only the unordered-capable methods run (RANSAC, Hough, EM),
    RANSAC with ``pair_window=None``, RANSAC and Hough with
    ``connected=False`` and EM with ``seed_runs=False, switch_cost=None``, since a cloud has no
    beam order.
    A seed *detects* the line when a group's TLS line lies within 0.05 m and
    2° of the truth and holds at least half the line's points. Fragmentation
    counts the groups that match the line.

    The thesis found EM correct down to 30 %, Hough down to about 10 % (200
    points in 1 m²) and RANSAC fragmenting below 60 %.

    Returns
    -------
    Table
        One row per method × inlier rate: detection rate, mean fragments of
        the detected line, median |Δtheta| (deg) and |Δrho| (m) of the best
        match, the recall of the line's points, and groups per cloud.
    """
    from ..fitting import fit_line_tls
    from ..segmenters import get_segmenter

    seeds = n_seeds or (5 if size == "small" else 100)
    if size not in ("small", "full"):
        raise ConfigError(f"size must be 'small' or 'full', got {size!r}")
    rows = []
    jobs = [(m, p) for m in methods for p in inlier_rates]
    for method, rate in _progress(jobs, progress, total=len(jobs), desc="robustness"):
        if not 0 < rate <= 1:
            raise ConfigError(f"inlier rates must be in (0, 1], got {rate!r}")
        segmenter = get_segmenter(method, **_UNORDERED_PARAMS.get(method, {}))
        detected, fragments, dtheta, drho, recall, n_groups = [], [], [], [], [], []
        for k in range(seeds):
            rng = np.random.default_rng([seed, k])
            cloud = _robustness_cloud(rate, n_points, rng)
            grouping = segmenter.groups(cloud.points, rng=np.random.default_rng([seed, k, 1]))
            matches = []
            for g in grouping.groups:
                if len(g) < 2:
                    continue
                pos = cloud.points.positions_of(g.indices)
                line = fit_line_tls(cloud.points.xy[pos], cloud.points.cov[pos])
                dr = abs(line.rho - cloud.rho)
                dt = abs(float(angle_difference(line.theta, cloud.theta)))
                if dr <= 0.05 and np.rad2deg(dt) <= 2.0:
                    share = np.intersect1d(g.indices, cloud.inliers).size / cloud.inliers.size
                    matches.append((share, dt, dr, g.indices))
            n_groups.append(len(grouping.groups))
            fragments.append(len(matches))
            covered = np.unique(np.concatenate([m[3] for m in matches])) if matches else np.zeros(0, int)
            recall.append(np.intersect1d(covered, cloud.inliers).size / cloud.inliers.size)
            best = max(matches, key=lambda m: m[0]) if matches else None
            detected.append(best is not None and best[0] >= 0.5)
            if best is not None:
                dtheta.append(np.rad2deg(best[1]))
                drho.append(best[2])
        rows.append({
            "method": method,
            "inlier_rate": float(rate),
            "seeds": seeds,
            "detection_rate": float(np.mean(detected)),
            "fragments": float(np.mean(fragments)),
            "recall": float(np.mean(recall)),
            "dtheta_deg_median": float(np.median(dtheta)) if dtheta else float("nan"),
            "drho_median": float(np.median(drho)) if drho else float("nan"),
            "groups_per_cloud": float(np.mean(n_groups)),
        })
    return Table.from_rows("robustness", rows, {"size": size, "seeds": seeds, "n_points": n_points, "seed": seed})


# -- 5. consistency ------------------------------------------------------------------------


def consistency(
    data: Any = None,
    methods: Sequence[str] = METHODS,
    *,
    size: str = "small",
    n_scans: int | None = None,
    seed: int = 0,
    fit: str = "tls",
    progress: bool = False,
) -> Table:
    """Are the segments' covariances calibrated? NEES and 95 % coverage per method and gate.

    For each matched pair of an extracted segment and its truth wall, the
    NEES of (Δrho, Δtheta) under the segment's covariance; a consistent
    estimator has mean NEES 2 and puts 95 % of the truths inside the 95 %
    ellipse. Needs simulated data.
    """
    specs, default_n = _size("consistency", size)
    n = n_scans or default_n
    rows = []
    for spec in _progress(_datasets(data, specs), progress, desc="datasets"):
        frames = _frames(spec, n, seed)
        if not any(f.truth is not None for f in frames):
            raise ConfigError(f"consistency needs ground truth; dataset {_label(spec)!r} has none")
        for method in methods:
            for gate in ("euclidean", MAHALANOBIS):
                results = _run(frames, method, None if gate == "euclidean" else gate, seed, fit=fit)
                score = score_results(frames, results)
                rows.append({
                    "dataset": _label(spec), "method": method, "gate": gate, "fit": fit,
                    "matched_pairs": score.get("matched_pairs", 0),
                    "mean_nees": score.get("mean_nees", float("nan")),
                    "coverage95": score.get("coverage95", float("nan")),
                    "sigma_drho": score.get("sigma_drho", float("nan")),
                    "sigma_dtheta_deg": score.get("sigma_dtheta_deg", float("nan")),
                    "tp_rate": score.get("tp_rate", float("nan")),
                })
    return Table.from_rows("consistency", rows, {"size": size, "scans": n, "seed": seed, "fit": fit})


#: name -> experiment function, for ``probseg study NAME``.
EXPERIMENTS: dict[str, Callable[..., Table]] = {
    "uncertainty_vs_time": uncertainty_vs_time,
    "sweeps": sweeps,
    "comparison": comparison,
    "robustness": robustness,
    "consistency": consistency,
}


def run_experiment(name: str, **kwargs: Any) -> Table:
    """Run the experiment ``name`` with keyword arguments.

    Raises
    ------
    ConfigError
        For an unknown name.
    """
    try:
        func = EXPERIMENTS[name]
    except KeyError:
        raise ConfigError(f"unknown study {name!r}; known: {', '.join(EXPERIMENTS)}") from None
    return func(**kwargs)
