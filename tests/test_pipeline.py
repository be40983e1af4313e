"""End-to-end tests of the pipeline (issue #4): acceptance on the simulated
worlds, invariants on random and degenerate scans, determinism, timings."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from probseg.errors import ConfigError, InvalidInputError, ProbsegError
from probseg.gating import EuclideanGate, MahalanobisGate
from probseg.io.results import result_to_json, validate_result
from probseg.pipeline import (
    DEFAULT_MODEL_SIGMA,
    SegmentationResult,
    resolve_gate,
    segment,
    segment_many,
)
from probseg.postprocess import SegmentCriteria
from probseg.scan import SICK_LMS200, Scan
from probseg.segmenters import REGISTRY, get_segmenter

METHODS = tuple(REGISTRY)
RUNS = [(m, None) for m in METHODS] + [("split_merge", "mahalanobis")]
WORLDS = ("corridor", "laboratory", "office", "random_polygons")

# The acceptance rule.
MIN_WALL_LENGTH = 0.5
MIN_WALL_HITS = 10
MIN_TP_RATE = 0.9
MAX_FP_RATE = 0.1
#: A segment matches a wall within the fixed 5 cm / 2° tolerance, or when the
#: wall lies inside the segment's own 3σ ellipse (NEES <= 11.8, the two-sided
#: 3σ tail): a recovered line within 3σ of the truth. The fixed tolerance alone
#: is out of reach with a noisy sensor even for a perfect grouping (see
#: test_the_fixed_tolerance_is_out_of_reach_for_a_perfect_grouping).
COVARIANCE_ALPHA = 0.0027


# -- simulated scenes -------------------------------------------------------------
#: Scans per world: 90-260 walls and 100-600 segments a SICK world, so that a
#: rate 0.03 from its target does not pass or fail by the draw of the scans.
#: At 8 scans EM in the laboratory met the targets and at 24 it did not (at
#: §8.1's 0.01 m convergence). A random polygon is a new world per scan (3 to
#: 60 edges), so its rates vary far more from scan to scan: Split & Merge's FP
#: rate was 0.085-0.135 over five seeds of 40 scans; 200 scans (2500 walls,
#: 5000 segments) pin it to about 0.01.
N_SCENE_SCANS = {"corridor": 24, "laboratory": 24, "office": 24, "random_polygons": 200}


@functools.cache
def scenes(world: str) -> tuple[tuple[Scan, object], ...]:
    """Seeded scans with ground truth of one built-in world.

    The experiments' own datasets (:func:`probseg.evaluate.datasets.simulated_frames`):
    the corridor along its path; the laboratory and office from poses around
    their default pose; a new random polygon (3 to 60 vertices, Schaefer et
    al.'s sensor) per scan.
    """
    from probseg.evaluate.datasets import simulated_frames

    return tuple((f.scan, f.truth) for f in simulated_frames(world, N_SCENE_SCANS[world], seed=3))


def truth_rates(results, truths, covariance_alpha: float | None = COVARIANCE_ALPHA) -> tuple[float, float, int, int]:
    """Pooled TP rate (kept walls detected) and FP rate (segments matching no wall).

    Segments fitted to round objects (people, table legs, bins: the office's
    circles) are real structure but not walls; they are counted apart as
    clutter (:func:`probseg.evaluate.split_clutter`), neither as walls found
    nor as false positives. Everything else that matches no truth wall
    (:data:`COVARIANCE_ALPHA`) is a false positive. A wall counts as found
    when a segment matches it, or covers it while matching another piece of
    the same wall (one segment across a table leg's shadow).
    """
    from probseg.evaluate import split_clutter, truth_metrics

    detected = walls = false = extracted = 0
    for result, truth in zip(results, truths):
        wall_like, _ = split_clutter(result.segments, truth)
        m = truth_metrics(wall_like, truth.segments, min_length=MIN_WALL_LENGTH, min_hits=MIN_WALL_HITS,
                          covariance_alpha=covariance_alpha)
        detected += m.n_detected
        walls += m.n_truth
        false += m.n_false
        extracted += m.n_extracted
    return detected / max(walls, 1), false / max(extracted, 1), walls, extracted


@functools.cache
def acceptance(world: str, method: str, gate: str | None) -> tuple[float, float, int, int]:
    pairs = scenes(world)
    results = list(segment_many([s for s, _ in pairs], method, gate=gate, rng=np.random.default_rng(0)))
    return truth_rates(results, [t for _, t in pairs])


def test_the_fixed_tolerance_is_out_of_reach_for_a_perfect_grouping():
    """Why the acceptance matches within the segment's own 3σ as well.

    The oracle groups each scan's points by the wall they really hit and runs
    the shared postprocessing: a perfect segmenter. Against the fixed 5 cm / 2°
    tolerance alone it misses the targets on the random polygons (3 cm range
    noise: 10 points over 0.5 m give σθ near 4°); with the 3σ ellipse it
    meets them on every world, with half the false positives allowed.
    """
    from probseg.gaussian import ScanPoints
    from probseg.postprocess import SegmentCriteria, postprocess
    from probseg.segmenters.base import PointGroup

    # The grouping is the truth's: no stage may join or cut it.
    as_grouped = SegmentCriteria(consistency_gate=None)

    strict, aware = {}, {}
    for world in WORLDS:
        results = []
        for scan, truth in scenes(world):
            points = ScanPoints.from_scan(scan)
            groups = [PointGroup(np.intersect1d(t.indices, points.indices)) for t in truth.segments]
            results.append(postprocess(points, [g for g in groups if g.indices.size >= 5], as_grouped))
        strict[world] = truth_rates(results, [t for _, t in scenes(world)], covariance_alpha=None)[:2]
        aware[world] = truth_rates(results, [t for _, t in scenes(world)])[:2]
    assert strict["random_polygons"][0] < MIN_TP_RATE or strict["random_polygons"][1] > MAX_FP_RATE
    for world in WORLDS:
        tp, fp = aware[world]
        assert tp >= MIN_TP_RATE and fp <= MAX_FP_RATE / 2, (world, tp, fp)


#: (world, run) pairs that did not reach the acceptance figures when this test
#: was written (the report to the lead lists the measured TP and FP rates).
#: They are strict xfails: once a segmenter meets the target the test reports
#: XPASS as a failure, and its entry must be deleted here. The thresholds
#: themselves are never lowered.
KNOWN_BELOW_TARGET: set[tuple[str, str]] = set()


def _acceptance_cases():
    for world in WORLDS:
        for method, gate in RUNS:
            run = f"{method}-{gate or 'euclidean'}"
            marks = ()
            if (world, run) in KNOWN_BELOW_TARGET:
                marks = (pytest.mark.xfail(strict=True, reason=f"{run} on {world} is below the issue #4 "
                                                               "acceptance figures (TP >= 0.9, FP <= 0.1)"),)
            yield pytest.param(world, method, gate, id=f"{world}-{run}", marks=marks)


@pytest.mark.parametrize("world,method,gate", list(_acceptance_cases()))
def test_acceptance_tp_and_fp_on_built_in_worlds(world, method, gate):
    tp, fp, walls, extracted = acceptance(world, method, gate)
    assert walls > 0
    assert tp >= MIN_TP_RATE, f"{method}/{gate or 'euclidean'} on {world}: TP {tp:.3f} over {walls} walls"
    assert fp <= MAX_FP_RATE, f"{method}/{gate or 'euclidean'} on {world}: FP {fp:.3f} over {extracted} segments"


# -- invariants on random and degenerate scans ------------------------------------------
ANGLE_STEP = float(np.deg2rad(0.5))


def make_scan(ranges) -> Scan:
    r = np.asarray(ranges, dtype=np.float64)
    return Scan.from_ranges(r, angle_min=-np.pi / 2, angle_increment=ANGLE_STEP, sensor=SICK_LMS200)


def check_invariants(scan: Scan, result: SegmentationResult, criteria: SegmentCriteria) -> None:
    assert isinstance(result, SegmentationResult)
    valid = scan.valid
    seen: dict[int, int] = {}
    for seg in result.segments:
        idx = np.asarray(seg.indices)
        assert seg.n_points >= criteria.min_points
        assert np.all(np.diff(idx) > 0), "indices sorted and unique"
        assert idx.min() >= 0 and idx.max() < scan.n_beams
        assert np.all(valid[idx]), "members are valid beams"
        values = np.r_[seg.line.rho, seg.line.theta, seg.line.cov.ravel(), seg.start, seg.end]
        assert np.all(np.isfinite(values))
        assert seg.line.rho >= 0 and -np.pi < seg.line.theta <= np.pi
        c = seg.line.cov
        assert np.allclose(c, c.T, rtol=1e-9, atol=1e-18)
        assert np.linalg.eigvalsh(c).min() >= -1e-12 * max(np.abs(c).max(), 1e-300)
        assert seg.length >= criteria.min_length - 1e-12
        for i in idx:
            seen[int(i)] = seen.get(int(i), 0) + 1
    shared = [i for i, n in seen.items() if n > 1]
    for i in shared:
        # A corner point: shared by at most two segments, at an end of each.
        owners = [s for s in result.segments if i in s.indices]
        assert len(owners) == 2, f"beam {i} in {len(owners)} segments"
        for s in owners:
            assert i in (s.indices[0], s.indices[-1]), f"shared beam {i} inside a segment"
    union = set(seen)
    assert result.n_points_used == len(union)
    assert result.n_valid == scan.n_valid
    assert 0.0 <= result.used_fraction <= 1.0
    if scan.n_valid:
        assert result.used_fraction == pytest.approx(len(union) / scan.n_valid)
    validate_result(result_to_json(result, 0))


def run_or_clear_error(scan: Scan, method: str, gate=None) -> None:
    criteria = SegmentCriteria()
    try:
        result = segment(scan, method, gate=gate, criteria=criteria, rng=np.random.default_rng(1))
    except ProbsegError as exc:
        assert str(exc), "a ProbsegError must say what is wrong"
        return
    check_invariants(scan, result, criteria)


def _collinear(n: int) -> np.ndarray:
    phi = -np.pi / 2 + ANGLE_STEP * np.arange(n)
    return 2.0 / np.cos(phi - np.deg2rad(-80.0 + 0.5 * n / 2))


DEGENERATE = {
    "empty": np.zeros(0),
    "all_invalid": np.full(40, np.nan),
    "all_inf": np.full(40, np.inf),
    "one_point": np.r_[np.full(10, np.nan), 2.0, np.full(10, np.nan)],
    "two_points": np.r_[2.0, 2.0, np.full(10, np.nan)],
    "collinear": np.abs(_collinear(60)),
    "duplicates_at_origin": np.zeros(30),
    "repeated_range": np.full(50, 3.0),
    "single_huge_range": np.r_[np.full(20, 2.0), 1e6, np.full(20, 2.0)],
    "alternating_nan": np.where(np.arange(80) % 2 == 0, 2.5, np.nan),
    "zero_run_inside_wall": np.r_[np.full(20, 2.0), np.zeros(8), np.full(20, 2.0)],
}


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("case", list(DEGENERATE))
def test_degenerate_scans_give_clear_error_or_valid_output(method, case):
    run_or_clear_error(make_scan(DEGENERATE[case]), method)


@pytest.mark.parametrize("case", ["collinear", "repeated_range", "alternating_nan", "single_huge_range"])
def test_degenerate_scans_with_mahalanobis_gate(case):
    run_or_clear_error(make_scan(DEGENERATE[case]), "split_merge", gate="mahalanobis")


@st.composite
def random_ranges(draw):
    """Scans of a few random walls over beam runs, then corrupted: spikes, NaN, inf, zeros, huge."""
    n = draw(st.integers(0, 200))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    phi = -np.pi / 2 + ANGLE_STEP * np.arange(n)
    r = np.full(n, np.nan)
    cuts = np.sort(rng.integers(0, n + 1, draw(st.integers(0, 4))))
    for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, n]):
        rho = draw(st.floats(0.1, 8.0))
        theta = draw(st.floats(-np.pi, np.pi))
        with np.errstate(divide="ignore"):
            wall = rho / np.cos(phi[lo:hi] - theta)
        r[lo:hi] = np.where((wall > 0) & (wall < 30.0), wall, np.inf)
    r = r + rng.normal(0.0, draw(st.sampled_from([0.0, 0.005, 0.03])), n)
    corrupt = rng.random(n) < draw(st.sampled_from([0.0, 0.05, 0.3, 0.9]))
    kinds = rng.integers(0, 5, n)
    r = np.where(corrupt & (kinds == 0), np.nan, r)
    r = np.where(corrupt & (kinds == 1), np.inf, r)
    r = np.where(corrupt & (kinds == 2), rng.uniform(0.05, 30.0, n), r)
    r = np.where(corrupt & (kinds == 3), 0.0, r)
    r = np.where(corrupt & (kinds == 4), 1e6, r)
    return r


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(ranges=random_ranges(), method=st.sampled_from(METHODS), gate=st.sampled_from([None, "mahalanobis"]))
def test_random_scans_give_clear_error_or_valid_output(ranges, method, gate):
    run_or_clear_error(make_scan(ranges), method, gate)


# -- determinism, timings, options -------------------------------------------------------
def _content(result: SegmentationResult) -> str:
    obj = result_to_json(result, 0)
    obj.pop("timings_ms")
    return json.dumps(obj, sort_keys=True)


@pytest.mark.parametrize("method", ["ransac", "split_ransac", "em"])
def test_same_seed_gives_identical_output(method):
    scans = [s for s, _ in scenes("corridor")[:3]]
    a = [_content(r) for r in segment_many(scans, method, rng=np.random.default_rng(7))]
    b = [_content(r) for r in segment_many(scans, method, rng=np.random.default_rng(7))]
    assert a == b
    one = _content(segment(scans[0], method, rng=5))
    assert one == _content(segment(scans[0], method, rng=np.random.default_rng(5)))


@pytest.mark.parametrize("method", METHODS)
def test_stage_timings_present_and_positive(method):
    scan = scenes("corridor")[0][0]
    result = segment(scan, method)
    t = result.timings
    assert t.preprocess > 0 and t.segment > 0 and t.postprocess > 0
    assert t.total >= t.preprocess + t.segment + t.postprocess
    ms = result_to_json(result, 0)["timings_ms"]
    assert ms["total"] == pytest.approx(1e3 * t.total)
    assert result.method == method
    assert result.timestamp == scan.timestamp
    assert result.n_segments > 0


def test_result_carries_metadata_and_diagnostics():
    scan = scenes("corridor")[1][0]
    result = segment(scan, "split_merge", scan_index=4)
    assert result.scan_index == 4
    assert set(result.diagnostics) >= {"range_filter", "outlier_filter", "segmenter", "postprocess"}
    removed = result.diagnostics["range_filter"]["removed"]
    assert sum(removed.values()) == scan.n_beams - scan.n_valid
    assert result.gate is None and "euclidean" in result.gate_description


def test_mahalanobis_shortcut_is_one_argument():
    gate = resolve_gate("mahalanobis")
    assert isinstance(gate, MahalanobisGate)
    assert gate.alpha == 0.05 and gate.model_sigma == DEFAULT_MODEL_SIGMA
    assert resolve_gate("euclidean") is None and resolve_gate(None) is None
    scan = scenes("corridor")[2][0]
    a = segment(scan, "split_merge", gate="mahalanobis")
    b = segment(scan, "split_merge", gate=MahalanobisGate(alpha=0.05, model_sigma=DEFAULT_MODEL_SIGMA))
    assert _content(a) == _content(b)
    assert a.gate_description.startswith("mahalanobis(")
    assert result_to_json(a, 0)["gate"]["kind"] == "mahalanobis"


def test_bad_configuration_raises_config_error():
    scan = scenes("corridor")[0][0]
    with pytest.raises(ConfigError, match="unknown gate"):
        segment(scan, gate="manhattan")
    with pytest.raises(ConfigError, match="unknown segmenter"):
        segment(scan, "no_such_method")
    with pytest.raises(ConfigError, match="instance"):
        segment(scan, get_segmenter("split_merge"), split_threshold=0.1)
    with pytest.raises(ConfigError, match="fit"):
        segment(scan, fit="svd")
    with pytest.raises(InvalidInputError, match="Scan"):
        segment(np.ones(10))


def test_segmenter_parameters_reach_the_segmenter():
    scan = scenes("corridor")[0][0]
    by_name = segment(scan, "split_merge", split_threshold=0.005)
    by_instance = segment(scan, get_segmenter("split_merge", split_threshold=0.005))
    default = segment(scan, "split_merge")
    assert _content(by_name) == _content(by_instance)
    assert _content(by_name) != _content(default)
    with pytest.raises(ConfigError, match="split_merge"):
        segment(scan, "split_merge", no_such_parameter=1)


def _spiky_scan() -> tuple[Scan, int]:
    scan = scenes("corridor")[0][0]
    r = scan.ranges.copy()
    k = int(np.flatnonzero(scan.valid & (scan.ranges < 4.0))[len(r) // 4])
    r[k] = r[k] * 0.5  # a lone point half-way to the wall
    return scan.replace(ranges=r), k


def test_outlier_filter_defaults_and_switch():
    scan, k = _spiky_scan()
    on = segment(scan, "split_merge")
    assert k in on.diagnostics["outlier_filter"]["removed_indices"]["outlier"]
    off = segment(scan, "split_merge", outlier_filter=False)
    assert "skipped" in off.diagnostics["outlier_filter"]
    hough = segment(scan, "hough_revote")
    assert "skipped" in hough.diagnostics["outlier_filter"]
    forced = segment(scan, "hough_revote", outlier_filter=True)
    assert k in forced.diagnostics["outlier_filter"]["removed_indices"]["outlier"]
    for result in (on, off, hough, forced):
        check_invariants(scan, result, SegmentCriteria())


def test_one_gate_reaches_every_stage(monkeypatch):
    """A passed gate goes to the outlier filter, the segmenter and postprocessing."""
    import probseg.postprocess as post
    import probseg.preprocess as pre

    seen = {}
    # The pipeline calls outlier_filter's body, _outlier_filter, for its surviving positions.
    real_filter, real_post = pre._outlier_filter, post.postprocess

    def spy_filter(points, gate=None, *args):
        seen["outlier_filter"] = gate
        return real_filter(points, gate, *args)

    def spy_post(points, groups, criteria=None, gate=None, fit="tls"):
        seen["postprocess"] = gate
        return real_post(points, groups, criteria=criteria, gate=gate, fit=fit)

    class Spy:
        name = "spy"
        filters_outliers = True

        def groups(self, points, gate=None, rng=None):
            seen["segmenter"] = gate
            return get_segmenter("split_merge").groups(points, gate=gate, rng=rng)

    monkeypatch.setattr(pre, "_outlier_filter", spy_filter)
    monkeypatch.setattr(post, "postprocess", spy_post)
    gate = MahalanobisGate(alpha=0.01, model_sigma=0.02)
    result = segment(scenes("corridor")[0][0], Spy(), gate=gate)
    assert seen == {"outlier_filter": gate, "segmenter": gate, "postprocess": gate}
    assert result.method == "spy" and result.n_segments > 0
    seen.clear()
    segment(scenes("corridor")[0][0], Spy(), gate=EuclideanGate(0.05))
    assert all(isinstance(g, EuclideanGate) for g in seen.values()) and len(seen) == 3


def test_segment_many_is_lazy_and_numbers_scans():
    good = [s for s, _ in scenes("corridor")[:2]]

    def stream():
        yield good[0]
        yield good[1]
        raise RuntimeError("read too far")

    it = segment_many(stream(), "split_merge", start_index=10)
    first = next(it)
    second = next(it)
    assert (first.scan_index, second.scan_index) == (10, 11)
    with pytest.raises(RuntimeError, match="read too far"):
        next(it)


def test_segment_many_progress_bar_goes_to_stderr(capsys):
    scans = [s for s, _ in scenes("corridor")[:2]]
    results = list(segment_many(scans, "hough_revote", progress=True))
    captured = capsys.readouterr()
    assert len(results) == 2
    assert captured.out == ""
    assert "scan" in captured.err


def test_eif_fit_switch_gives_close_lines():
    scan = scenes("corridor")[0][0]
    tls = segment(scan, "split_merge", fit="tls")
    eif = segment(scan, "split_merge", fit="eif")
    assert tls.n_segments == eif.n_segments
    for a, b in zip(tls.segments, eif.segments):
        sigma = np.sqrt(np.diag(a.line.cov))
        assert abs(a.line.rho - b.line.rho) <= 3 * sigma[0] + 1e-6


def test_warm_start_passes_previous_lines_between_scans():
    scans = [s for s, _ in scenes("corridor")[:3]]
    seen = []

    class Warm:
        name = "warm"
        filters_outliers = False

        def __init__(self, lines=None):
            self.lines = lines

        def with_warm_start(self, lines):
            return Warm(tuple(lines))

        def groups(self, points, gate=None, rng=None):
            seen.append(self.lines)
            return get_segmenter("hough_revote").groups(points, gate=gate, rng=rng)

    results = list(segment_many(scans, Warm(), warm_start=True))
    assert seen[0] is None
    for previous, lines in zip(results[:-1], seen[1:]):
        assert [ln.rho for ln in lines] == [s.line.rho for s in previous.segments]
    em = list(segment_many(scans, "em", warm_start=True, rng=np.random.default_rng(0)))
    assert len(em) == 3 and all(r.n_segments > 0 for r in em)
    with pytest.raises(ConfigError, match="warm start"):
        list(segment_many(scans, "split_merge", warm_start=True))


def test_tls_pipeline_never_imports_jax():
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from probseg.sim import default_dataset\n"
        "from probseg.pipeline import segment\n"
        "from probseg.segmenters import REGISTRY\n"
        "scan, _ = next(iter(default_dataset(n_scans=2, seed=0)))\n"
        "for m in REGISTRY:\n"
        "    segment(scan, m)\n"
        "segment(scan, 'split_merge', gate='mahalanobis')\n"
        "print('JAX', 'jax' in sys.modules)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "JAX False" in proc.stdout


@pytest.mark.parametrize("bad", ["a", -1, 1.5, True])
def test_bad_rng_is_a_config_error(bad):
    scan, _ = scenes("laboratory")[0]
    with pytest.raises(ConfigError, match="rng must be"):
        segment(scan, "ransac", rng=bad)


def test_wrong_types_at_the_stage_boundaries_are_probseg_errors():
    from probseg.gaussian import ScanPoints
    from probseg.preprocess import outlier_filter, range_filter

    scan, _ = scenes("laboratory")[0]
    with pytest.raises(ConfigError, match="criteria must be a SegmentCriteria"):
        segment(scan, criteria={"min_points": 3})
    with pytest.raises(InvalidInputError, match="range_filter needs a Scan"):
        range_filter([1.0, 2.0])
    with pytest.raises(InvalidInputError, match="outlier_filter needs ScanPoints"):
        outlier_filter([1.0, 2.0, 3.0])
    points = ScanPoints.from_scan(scan)
    with pytest.raises(ProbsegError, match="outside these"):
        points.take([-1])


@pytest.mark.parametrize("method", ["split_merge", "ransac", "hough_revote", "em"])
def test_segment_covariances_are_calibrated_end_to_end(method):
    """The whole chain's (rho, theta) covariances cover the truth at their nominal rate.

    30 laboratory scans (SICK LMS200), segments matched to the simulator's
    walls: the 95 % ellipse must hold the true line in 95 % of about 380
    pairs (binomial sd 0.011) and the mean NEES must be near 2. Without the
    stages beyond the thesis (corner ownership, end trim, consistency split
    and merge) the coverage was 0.89-0.94 and the mean NEES 2.7-6.
    """
    from probseg.evaluate import accumulate, split_clutter, truth_metrics
    from probseg.evaluate.datasets import simulated_frames

    parts = []
    for frame in simulated_frames("laboratory", 30, seed=7):
        result = segment(frame.scan, method, rng=np.random.default_rng(0))
        walls, _ = split_clutter(result.segments, frame.truth)
        parts.append(truth_metrics(walls, frame.truth.segments, min_length=MIN_WALL_LENGTH, min_hits=MIN_WALL_HITS))
    total = accumulate(parts)
    assert total.n_pairs > 300
    assert 0.92 <= total.coverage <= 0.98, (method, total.coverage, total.n_pairs)
    assert 1.6 <= total.mean_nees <= 2.5, (method, total.mean_nees)


def test_the_end_refinement_runs_by_default_for_the_band_segmenters_only():
    """``SegmentCriteria.refine_ends`` None: on for a segmenter whose ``refines_ends`` is True; a bool decides."""
    from probseg.segmenters import segmenter_class

    scans = [s for s, _ in scenes("random_polygons")[:40]]
    for method in METHODS:
        band = segmenter_class(method).refines_ends
        assert band is (method != "split_merge")
        for criteria, on in ((None, band), (SegmentCriteria(refine_ends=False), False),
                             (SegmentCriteria(refine_ends=True), True)):
            moved = sum(r.diagnostics["postprocess"]["refine_ends"]["n_refined"]
                        for r in segment_many(scans, method, criteria=criteria, rng=np.random.default_rng(0)))
            assert (moved > 0) is on, (method, criteria, moved)


def test_the_end_refinement_takes_criteria_with_an_unhashable_custom_gate():
    """The refined criteria are cached by value; a custom gate without a hash must still work."""
    from dataclasses import dataclass

    @dataclass  # eq without frozen: no __hash__
    class BandGate:
        threshold: float = 0.05
        needs_variance: bool = False

        def accept(self, residual, variance=None, dof=1, ranges=None):
            r = np.asarray(residual, dtype=np.float64)
            return (np.abs(r) if dof == 1 else np.linalg.norm(r, axis=-1)) <= self.threshold

    scan = scenes("office")[0][0]
    custom = segment(scan, "ransac", criteria=SegmentCriteria(merge_gate=BandGate()))
    builtin = segment(scan, "ransac", criteria=SegmentCriteria(merge_gate=EuclideanGate(0.05)))
    a, b = custom.diagnostics["postprocess"]["refine_ends"], builtin.diagnostics["postprocess"]["refine_ends"]
    assert a["n_refined"] == b["n_refined"]
    np.testing.assert_array_equal(a["refined_indices"], b["refined_indices"])
    assert [s.indices.tolist() for s in custom.segments] == [s.indices.tolist() for s in builtin.segments]
