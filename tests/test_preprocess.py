"""Range filter and outlier filter (thesis §4)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from probseg.errors import ConfigError
from probseg.gating import EuclideanGate, MahalanobisGate
from probseg.gaussian import ScanPoints
from probseg.preprocess import (
    OUTLIER,
    OUTSIDE_USABLE_RANGE,
    outlier_filter,
    preprocess,
    range_filter,
    spacing_excess,
)
from probseg.preprocess import _sparse_rounds as _sparse_rounds_unpatched
from probseg.scan import HOKUYO_UTM30LX, SICK_LMS200, BeamStatus, Scan

STEP = np.deg2rad(0.5)
ANGLES = -np.pi / 2 + STEP * np.arange(361)


def wall_ranges(rho: float = 2.0) -> np.ndarray:
    """A wall ``x = rho`` seen by a 180° SICK; beams that miss it see 7 m."""
    c = np.cos(ANGLES)
    return np.where(c > 0.3, rho / np.maximum(c, 1e-9), 7.0)


def points_of(ranges: np.ndarray, angles: np.ndarray = ANGLES) -> ScanPoints:
    scan = Scan.from_ranges(ranges, angles, range_max=8.191, sensor=SICK_LMS200)
    return ScanPoints.from_scan(scan)


# -- range filter ----------------------------------------------------------

def test_range_filter_counts_every_reason_and_keeps_the_rest():
    r = wall_ranges()
    r[[3, 4]] = np.nan
    r[10] = np.inf
    r[11] = -np.inf
    r[20] = 8.191  # the SICK's "no return" code
    r[30] = 9.5  # above range_max
    r[40] = 0.01  # below range_min
    scan = Scan.from_ranges(r, ANGLES, range_min=0.05, range_max=8.191, sensor=SICK_LMS200, sentinels=(8.191,))
    out = range_filter(scan)
    assert out.removed == {"nan": 2, "no_return": 1, "too_close": 1, "below_min": 1, "above_max": 1, "sentinel": 1}
    np.testing.assert_array_equal(out.removed_indices["nan"], [3, 4])
    np.testing.assert_array_equal(out.removed_indices["sentinel"], [20])
    assert out.indices.size + out.n_removed == 361
    # Nothing is kept twice or lost: survivors and removed partition the beams.
    allidx = np.sort(np.concatenate([out.indices, *out.removed_indices.values()]))
    np.testing.assert_array_equal(allidx, np.arange(361))


def test_range_filter_tighter_interval_cuts_valid_beams():
    r = wall_ranges()
    r[50] = 8.15  # valid for the device, but above the thesis's 8.1 m (§4.1)
    scan = Scan.from_ranges(r, ANGLES, range_max=8.191, sensor=SICK_LMS200)
    out = range_filter(scan, range_max=8.1)
    np.testing.assert_array_equal(out.removed_indices[OUTSIDE_USABLE_RANGE], [50])
    out = range_filter(scan, range_min=2.5, range_max=8.1)
    cut = out.removed_indices[OUTSIDE_USABLE_RANGE]
    assert np.all((r[cut] < 2.5) | (r[cut] > 8.1))
    assert np.all((r[out.indices] >= 2.5) & (r[out.indices] <= 8.1))
    assert out.removed[OUTSIDE_USABLE_RANGE] == cut.size == 361 - out.indices.size


@pytest.mark.parametrize("lo, hi", [(-1.0, None), (None, 0.0), (3.0, 2.0), (np.nan, None)])
def test_range_filter_rejects_bad_interval(lo, hi):
    scan = Scan.from_ranges(wall_ranges(), ANGLES, sensor=SICK_LMS200)
    with pytest.raises(ConfigError, match="range_"):
        range_filter(scan, lo, hi)


# -- outlier filter ----------------------------------------------------------

def test_single_spike_is_removed_and_wall_kept():
    r = wall_ranges()
    r[180] = 1.2  # 0.8 m in front of a 2 m wall: far from both neighbours
    out = outlier_filter(points_of(r))
    np.testing.assert_array_equal(out.removed_indices[OUTLIER], [180])
    assert out.indices.size == 360 and out.rounds == 1


def test_pair_of_close_outliers_is_kept():
    # Two adjacent readings that agree with each other are each other's neighbour (§4.2).
    r = wall_ranges()
    r[180] = r[181] = 1.2
    out = outlier_filter(points_of(r))
    assert out.removed == {}


def test_scan_endpoint_with_a_far_only_neighbour_is_removed():
    r = np.full(60, 2.0)
    r[0] = 4.0  # its only neighbour is 2 m away
    a = np.deg2rad(0.5) * np.arange(60)
    out = outlier_filter(points_of(r, a))
    np.testing.assert_array_equal(out.removed_indices[OUTLIER], [0])
    r[0] = 2.0
    r[-1] = 2.05  # 5 cm from its neighbour at 2 m: within 6 % of range
    assert outlier_filter(points_of(r, a)).removed == {}


def test_removed_point_stops_being_a_neighbour():
    # A spike between A (whose other neighbour is far) and B, with A close to B.
    # A is isolated while the spike is there, but must survive once the spike goes.
    a = np.deg2rad(0.5) * np.arange(40)
    r = np.full(40, 2.0)
    r[:19] = 5.0  # a far object before A
    r[19] = 2.0  # A
    r[20] = 1.0  # the spike
    out = outlier_filter(points_of(r, a))
    np.testing.assert_array_equal(out.removed_indices[OUTLIER], [20])


def test_scattered_clutter_is_removed_in_a_few_rounds():
    # 16 readings whose ranges differ pairwise by >= 15 %: each is far from every
    # other, so all are outliers, also after their neighbours went.
    n = 16
    order = (np.arange(n) * 7) % n  # a fixed permutation
    r = 1.15 ** order
    a = np.deg2rad(0.5) * np.arange(n)
    out = outlier_filter(points_of(r, a))
    assert out.removed[OUTLIER] == n and out.indices.size == 0
    assert out.rounds <= 6


def test_fixed_point_no_survivor_is_isolated(rng):
    # Random clutter mixed with a wall: after filtering, every survivor has a near neighbour.
    r = wall_ranges()
    hit = rng.choice(361, 60, replace=False)
    r[hit] = rng.uniform(0.5, 6.0, hit.size)
    pts = points_of(r)
    gate = EuclideanGate(per_metre=0.06)
    out = outlier_filter(pts, gate)
    keep = pts.take(pts.positions_of(out.indices))
    d = np.hypot(*np.diff(keep.xy, axis=0).T)
    near_next = np.append(d <= 0.06 * keep.ranges[:-1], False)
    near_prev = np.insert(d <= 0.06 * keep.ranges[1:], 0, False)
    assert np.all(near_next | near_prev)
    assert out.indices.size + out.removed[OUTLIER] == 361
    # Survivors that are clutter must have a near clutter or wall neighbour, but
    # most of the wall must survive: at most the wall beams next to clutter go.
    wall = np.setdiff1d(np.flatnonzero(np.cos(ANGLES) > 0.3), hit)
    assert np.isin(wall, out.indices).mean() > 0.95


def test_mahalanobis_gate_keeps_a_clean_wall_and_removes_spike():
    r = wall_ranges()
    clean = outlier_filter(points_of(r), MahalanobisGate(alpha=0.01, model_sigma=0.01))
    assert clean.removed == {}  # incidences up to 72.5° are within the 80° allowance
    r[180] = 1.7  # 30 cm in front of the wall
    out = outlier_filter(points_of(r), MahalanobisGate(alpha=0.01, model_sigma=0.01))
    np.testing.assert_array_equal(out.removed_indices[OUTLIER], [180])
    np.testing.assert_array_equal(outlier_filter(points_of(r)).removed_indices[OUTLIER], [180])


def test_spacing_excess_is_zero_within_the_allowed_spacing():
    diff = np.array([[0.05, 0.0], [0.2, 0.0]])
    r = np.array([2.0, 2.0])
    step = np.full(2, np.deg2rad(0.5))
    out = spacing_excess(diff, r, r, step, 80.0)
    allowed = 2.0 * np.deg2rad(0.5) / np.cos(np.deg2rad(80.0))
    np.testing.assert_allclose(out[0], 0.0)
    np.testing.assert_allclose(out[1], [0.2 - allowed, 0.0])


def test_same_input_same_result_and_bad_parameters():
    pts = points_of(wall_ranges())
    a, b = outlier_filter(pts), outlier_filter(pts)
    np.testing.assert_array_equal(a.indices, b.indices)
    with pytest.raises(ConfigError, match="max_rounds"):
        outlier_filter(pts, max_rounds=0)
    with pytest.raises(ConfigError, match="max_incidence"):
        outlier_filter(pts, MahalanobisGate(), max_incidence_deg=90.0)


def test_preprocess_chains_both_filters():
    r = wall_ranges()
    r[5] = np.nan
    r[180] = 1.2
    scan = Scan.from_ranges(r, ANGLES, range_max=8.191, sensor=SICK_LMS200)
    out = preprocess(scan, range_max=6.0)
    assert out.removed["nan"] == 1 and out.removed[OUTLIER] == 1
    assert 180 not in out.points.indices and 5 not in out.points.indices
    assert np.all(out.points.ranges <= 6.0)
    assert len(out.points) + sum(out.removed.values()) == 361
    assert preprocess(scan, filter_outliers=False).outlier_rounds == 0


def test_outlier_filter_says_when_it_stops_at_max_rounds():
    from probseg.errors import ProbsegWarning

    rng = np.random.default_rng(0)
    r = rng.uniform(1.0, 8.0, 361)
    points = ScanPoints.from_polar(r, np.deg2rad(np.linspace(-90, 90, 361)), SICK_LMS200.polar_covariances(r))
    with pytest.warns(ProbsegWarning, match="max_rounds=1"):
        capped = outlier_filter(points, max_rounds=1)
    full = outlier_filter(points)
    assert not capped.converged and full.converged
    assert full.rounds > 1 and len(full.indices) < len(capped.indices)


# -- the compiled rounds (probseg._preprocess_compiled) equal the numpy path --

KERNEL_GATES = [
    None,
    EuclideanGate(threshold=0.05),
    EuclideanGate(threshold=0.02, per_metre=0.03),
    EuclideanGate(per_metre=0.01),
    MahalanobisGate(),
    MahalanobisGate(alpha=0.05, model_sigma=0.01),
    MahalanobisGate(alpha=0.2, model_sigma=0.002),
    MahalanobisGate(alpha=1e-6),
]


def _both_paths(points, gate=None, **kw):
    """The outlier filter with the kernels and on the numpy paths; any warning is ignored."""
    import warnings

    from probseg import _compiled

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        got = outlier_filter(points, gate, **kw)
        with _compiled.numpy_paths():
            want = outlier_filter(points, gate, **kw)
    return got, want


def _assert_same_filter(got, want, label=""):
    np.testing.assert_array_equal(got.indices, want.indices, err_msg=label)
    assert got.indices.dtype == want.indices.dtype, label
    assert got.rounds == want.rounds, label
    assert got.converged == want.converged, label
    assert got.removed == want.removed, label
    assert got.removed_indices.keys() == want.removed_indices.keys(), label
    for reason, idx in want.removed_indices.items():
        np.testing.assert_array_equal(got.removed_indices[reason], idx, err_msg=label)


def _kernel_judges(points, gate, max_incidence_deg=80.0, max_rounds=64):
    """Whether the kernel decided (rather than handing the points to numpy)."""
    from probseg.preprocess import DEFAULT_OUTLIER_GATE, _compiled_rounds

    gate = DEFAULT_OUTLIER_GATE if gate is None else gate
    return _compiled_rounds(points, gate, max_incidence_deg, max_rounds) is not None


def _cluttered(rng, n, clutter, sensor=SICK_LMS200):
    """Walls at a few ranges, a fraction ``clutter`` of beams replaced by random ranges."""
    angles = -np.pi / 2 + min(STEP, 1.5 * np.pi / n) * np.arange(n)
    r = np.repeat(rng.uniform(1.0, 6.0, n // 20 + 1), 20)[:n] + rng.normal(0.0, 0.005, n)
    hit = rng.random(n) < clutter
    r[hit] = rng.uniform(0.3, 7.5, int(hit.sum()))
    return ScanPoints.from_scan(Scan.from_ranges(r, angles, range_max=8.191, sensor=sensor))


@pytest.mark.parametrize("gate", KERNEL_GATES, ids=repr)
@pytest.mark.parametrize("clutter", [0.0, 0.05, 0.3, 0.9])
def test_compiled_outlier_rounds_equal_numpy_on_cluttered_scans(rng, gate, clutter):
    # Up to 64 isolated points numpy walks them alone, beyond it runs over
    # arrays of all points: high clutter takes the second path.
    for _ in range(3):
        points = _cluttered(rng, int(rng.integers(2, 900)), clutter)
        assert _kernel_judges(points, gate)
        for max_rounds in (1, 2, 3, 64):
            for incidence in (0.0, 80.0):
                got, want = _both_paths(points, gate, max_rounds=max_rounds, max_incidence_deg=incidence)
                _assert_same_filter(got, want, f"n={len(points)} max_rounds={max_rounds} incidence={incidence}")


@pytest.fixture(scope="module")
def log_scans(carmen_dir):
    """25 scans of every recorded log: (label, scan)."""
    from probseg.evaluate.datasets import load_frames

    logs = sorted(carmen_dir.glob("*.log.gz"))
    if not logs:
        pytest.skip(f"no *.log.gz in {carmen_dir}")
    return [(f"{log.name} scan {k}", frame.scan) for log in logs for k, frame in enumerate(load_frames(log, 25))]


@pytest.fixture(scope="module")
def log_points(log_scans):
    """The scans of :func:`log_scans` as points: (label, points)."""
    return [(label, ScanPoints.from_scan(scan)) for label, scan in log_scans]


@pytest.mark.parametrize("gate", [None, EuclideanGate(threshold=0.05), MahalanobisGate(),
                                  MahalanobisGate(model_sigma=0.01)], ids=repr)
def test_compiled_outlier_rounds_equal_numpy_on_recorded_logs(log_points, gate):
    for label, points in log_points:
        for max_rounds in (1, 64):
            got, want = _both_paths(points, gate, max_rounds=max_rounds)
            _assert_same_filter(got, want, f"{label} max_rounds={max_rounds}")


@st.composite
def _random_scans(draw):
    """Walls over runs of beams with spikes, gaps and repeated ranges, from either sensor."""
    n = draw(st.integers(0, 400))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    step = draw(st.sampled_from([STEP, np.deg2rad(0.25)]))
    phi = -np.pi / 2 + step * np.arange(n)
    r = np.full(n, 7.0)
    cuts = np.sort(rng.integers(0, n + 1, draw(st.integers(0, 6))))
    for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, n]):
        rho, theta = draw(st.floats(0.3, 6.0)), draw(st.floats(-1.2, 1.2))
        r[lo:hi] = np.clip(rho / np.maximum(np.cos(phi[lo:hi] - theta), 0.05), 0.05, 8.0)
    r = r + rng.normal(0.0, draw(st.sampled_from([0.0, 0.003, 0.03])), n)
    spikes = rng.random(n) < draw(st.sampled_from([0.0, 0.02, 0.2, 0.7]))
    r[spikes] = rng.uniform(0.1, 8.0, int(spikes.sum()))
    if draw(st.booleans()):
        r = np.round(r, 1)  # repeated ranges: exact ties of the distances
    r[rng.random(n) < draw(st.sampled_from([0.0, 0.1]))] = np.nan  # invalid beams: neighbours across a gap
    sensor = draw(st.sampled_from([SICK_LMS200, HOKUYO_UTM30LX]))
    return Scan.from_ranges(r, phi, range_max=8.191, sensor=sensor)


def _random_points():
    return _random_scans().map(ScanPoints.from_scan)


@st.composite
def _kernel_gates(draw):
    if draw(st.booleans()):
        return EuclideanGate(threshold=draw(st.sampled_from([0.0, 0.01, 0.05, 0.2])),
                             per_metre=draw(st.sampled_from([0.01, 0.06])))
    return MahalanobisGate(alpha=draw(st.sampled_from([1e-6, 0.01, 0.05, 0.5])),
                           model_sigma=draw(st.sampled_from([0.0, 0.002, 0.02])))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(points=_random_points(), gate=_kernel_gates(), max_rounds=st.sampled_from([1, 2, 3, 64]),
       incidence=st.sampled_from([0.0, 60.0, 80.0, 89.0]))
def test_compiled_outlier_rounds_equal_numpy_on_random_scans(points, gate, max_rounds, incidence):
    got, want = _both_paths(points, gate, max_rounds=max_rounds, max_incidence_deg=incidence)
    _assert_same_filter(got, want)


@pytest.mark.parametrize("world", ["corridor", "office", "hokuyo:corridor", "rangenoise:laboratory"])
def test_compiled_outlier_rounds_equal_numpy_on_simulated_scans(world):
    from probseg.evaluate.datasets import load_frames

    for frame in load_frames(world, 6, seed=3):
        points = ScanPoints.from_scan(frame.scan)
        for gate in KERNEL_GATES:
            got, want = _both_paths(points, gate)
            _assert_same_filter(got, want, f"{world} {gate!r}")


def test_compiled_outlier_rounds_equal_numpy_when_max_rounds_ends_the_work(rng, monkeypatch):
    # The last allowed round removes the last isolated point: converged, by
    # both numpy walks (few isolated points, or all points) and the kernel;
    # one round fewer leaves some isolated: not converged.
    import probseg.preprocess as pre

    sparse_walks = []
    monkeypatch.setattr(pre, "_sparse_rounds", lambda *a: sparse_walks.append(1) or _sparse_rounds_unpatched(*a))
    walks = set()
    for clutter in (0.02, 0.05, 0.6, 0.8):
        for _ in range(4):
            points = _cluttered(rng, 361, clutter)
            full = outlier_filter(points)
            for allowed, done in ((full.rounds, True), (full.rounds - 1, False)):
                if allowed < 1:
                    continue
                walked = len(sparse_walks)
                got, want = _both_paths(points, max_rounds=allowed)
                walks.add(len(sparse_walks) > walked)
                _assert_same_filter(got, want, f"clutter {clutter}, {allowed} rounds")
                assert want.converged is done, f"clutter {clutter}, {allowed} rounds"
    assert walks == {True, False}  # both numpy walks were exercised


@pytest.mark.parametrize("n", [0, 1, 2, 3, 4])
def test_compiled_outlier_rounds_equal_numpy_on_tiny_sets(n):
    for r in ([1.0, 1.01, 1.02, 1.03], [1.0, 3.0, 1.02, 5.0], [1.0, 3.0, 5.0, 7.0], [2.0, 2.0, 4.0, 4.0]):
        points = points_of(np.array(r[:n]), STEP * np.arange(n))
        for gate in KERNEL_GATES:
            got, want = _both_paths(points, gate)
            _assert_same_filter(got, want, f"{r[:n]} {gate!r}")
            got, want = _both_paths(points, gate, max_rounds=1)
            _assert_same_filter(got, want, f"{r[:n]} {gate!r} max_rounds=1")


def test_compiled_outlier_rounds_equal_numpy_when_every_point_is_isolated():
    # Ranges that differ pairwise by >= 15 %: every point goes, in several rounds.
    for n in (5, 16, 70, 300):
        order = (np.arange(n) * 7) % n
        r = 1.15 ** (order % 30)
        points = points_of(r, STEP * np.arange(n))
        for gate in (None, EuclideanGate(threshold=0.01), MahalanobisGate(alpha=0.5)):
            for max_rounds in (1, 2, 64):
                got, want = _both_paths(points, gate, max_rounds=max_rounds)
                _assert_same_filter(got, want, f"n={n} {gate!r} max_rounds={max_rounds}")


def test_compiled_outlier_rounds_equal_numpy_on_coincident_points():
    # Repeated readings at one bearing: zero differences; with a bearing noise
    # of zero their summed covariance is singular, which the kernel leaves to
    # numpy's checked path (distance 0 for an exact match, inf otherwise).
    from probseg.scan import SensorModel

    r = np.array([2.0, 2.0, 2.0, 3.0, 3.0, 2.0, 2.0, 5.0])
    a = np.array([0.0, 0.0, 0.0, 0.01, 0.01, 0.02, 0.02, 0.03])
    for sensor in (SICK_LMS200, SensorModel(sigma_range=0.01, sigma_bearing=0.0)):
        points = ScanPoints.from_polar(r, a, sensor.polar_covariances(r))
        for gate in KERNEL_GATES:
            got, want = _both_paths(points, gate)
            _assert_same_filter(got, want, f"{sensor.sigma_bearing} {gate!r}")
    singular = ScanPoints.from_polar(r, a, SensorModel(sigma_range=0.01, sigma_bearing=0.0).polar_covariances(r))
    assert not _kernel_judges(singular, MahalanobisGate())
    assert _kernel_judges(singular, EuclideanGate(threshold=0.05))


def test_compiled_outlier_filter_raises_what_numpy_raises():
    from probseg import _compiled
    from probseg.errors import CovarianceError, NonFiniteError

    good = points_of(wall_ranges())
    cov = good.cov.copy()
    cov[100, 0, 0] = np.nan
    bad_cov = ScanPoints(good.xy, cov, good.polar, good.polar_cov, good.indices)
    xy = good.xy.copy()
    xy[200] = np.nan
    bad_xy = ScanPoints(xy, good.cov, good.polar, good.polar_cov, good.indices)
    cov = good.cov.copy()
    cov[50, 0, 1] += 1e-3  # not symmetric
    asymmetric = ScanPoints(good.xy, cov, good.polar, good.polar_cov, good.indices)
    cases = [(bad_cov, MahalanobisGate(), CovarianceError), (bad_xy, None, NonFiniteError),
             (bad_xy, MahalanobisGate(model_sigma=0.01), NonFiniteError),
             (asymmetric, MahalanobisGate(), CovarianceError)]
    for points, gate, error in cases:
        with pytest.raises(error) as numpy_error, _compiled.numpy_paths():
            outlier_filter(points, gate)
        with pytest.raises(error) as kernel_error:
            outlier_filter(points, gate)
        assert str(kernel_error.value) == str(numpy_error.value)
    # A Euclidean gate never reads the covariances.
    got, want = _both_paths(bad_cov)
    _assert_same_filter(got, want)
    assert _kernel_judges(bad_cov, None)


def test_custom_gates_and_odd_arguments_take_the_numpy_path(rng):
    from probseg.gating import EuclideanGate as Base

    class Halved(Base):
        """A subclass: the kernel does not know its test."""

        def accept(self, residual, variance=None, dof=1, ranges=None):
            return super().accept(2.0 * np.asarray(residual), variance, dof, ranges)

    points = _cluttered(rng, 361, 0.2)
    gate = Halved(threshold=0.05)
    assert not _kernel_judges(points, gate)
    got, want = _both_paths(points, gate)
    _assert_same_filter(got, want)
    assert got.n_removed > outlier_filter(points, EuclideanGate(threshold=0.05)).n_removed
    # A fractional or huge max_rounds: the same comparison rounds < max_rounds.
    for max_rounds in (1.5, 2.5, 10**30, float("inf")):
        got, want = _both_paths(points, max_rounds=max_rounds)
        _assert_same_filter(got, want, f"max_rounds={max_rounds}")


@pytest.mark.parametrize("gate", KERNEL_GATES[::2], ids=repr)
def test_compiled_preprocess_equals_numpy(gate):
    from probseg import _compiled

    r = wall_ranges()
    r[[40, 41, 180, 300]] = [0.8, 6.5, 1.2, np.nan]
    scan = Scan.from_ranges(r, ANGLES, range_max=8.191, sensor=SICK_LMS200)
    got = preprocess(scan, range_max=6.0, gate=gate)
    with _compiled.numpy_paths():
        want = preprocess(scan, range_max=6.0, gate=gate)
    np.testing.assert_array_equal(got.points.indices, want.points.indices)
    np.testing.assert_array_equal(got.points.xy, want.points.xy)
    np.testing.assert_array_equal(got.points.cov, want.points.cov)
    assert got.removed == want.removed and got.outlier_rounds == want.outlier_rounds


# -- the compiled points of a scan (diagonal_points) equal the numpy path ----

def _assert_same_points(got, want, label=""):
    for name in ("xy", "cov", "polar", "polar_cov", "indices"):
        a, b = getattr(got, name), getattr(want, name)
        assert a.dtype == b.dtype and a.shape == b.shape, f"{label} {name}"
        assert a.tobytes() == b.tobytes(), f"{label} {name}"  # bit for bit, signed zeros included


def _points_both_ways(scan, indices=None):
    from probseg import _compiled

    got = ScanPoints.from_scan(scan, indices)
    with _compiled.numpy_paths():
        want = ScanPoints.from_scan(scan, indices)
    return got, want


def test_compiled_points_equal_numpy_on_recorded_logs(log_scans):
    for label, scan in log_scans:
        got, want = _points_both_ways(scan)
        _assert_same_points(got, want, label)


@pytest.mark.parametrize("world", ["corridor", "office", "random_polygons", "hokuyo:corridor",
                                   "rangenoise:laboratory"])
def test_compiled_points_equal_numpy_on_simulated_scans(world):
    from probseg.evaluate.datasets import load_frames

    for frame in load_frames(world, 4, seed=5):
        got, want = _points_both_ways(frame.scan)
        _assert_same_points(got, want, world)
        some = frame.scan.indices[frame.scan.valid][::3]
        got, want = _points_both_ways(frame.scan, some)
        _assert_same_points(got, want, f"{world}, a subset")


@settings(max_examples=60, deadline=None)
@given(scan=_random_scans())
def test_compiled_points_equal_numpy_on_random_scans(scan):
    got, want = _points_both_ways(scan)
    _assert_same_points(got, want)


def test_points_of_an_empty_scan_and_of_a_sensor_with_a_scalar_sigma():
    from dataclasses import dataclass

    from probseg.scan import SensorModel

    scan = Scan.from_ranges(np.full(5, np.nan), STEP * np.arange(5), sensor=SICK_LMS200)
    got, want = _points_both_ways(scan)
    _assert_same_points(got, want, "no valid beam")
    assert len(got) == 0

    @dataclass(frozen=True)
    class Flat(SensorModel):
        """A sensor model whose range sigma is one number, not one per beam."""

        def range_sigma(self, ranges):
            return 0.02

    scan = Scan.from_ranges(wall_ranges(), ANGLES, range_max=8.191, sensor=Flat())
    got, want = _points_both_ways(scan)
    _assert_same_points(got, want, "scalar sigma")
    assert np.all(got.polar_cov[:, 0, 0] == 0.02**2)


# -- the compiled range filter (beam_status) equals the numpy path -----------

def _assert_same_range_filter(scan, label=""):
    from probseg import _compiled
    from probseg.preprocess import _range_filter

    got, got_positions = _range_filter(scan)
    with _compiled.numpy_paths():
        want, want_positions = _range_filter(scan)
    np.testing.assert_array_equal(got_positions, want_positions, err_msg=label)
    assert got_positions.dtype == want_positions.dtype, label
    _assert_same_filter(got, want, label)
    assert list(got.removed) == list(want.removed), label  # the reasons in the same order


def test_compiled_range_filter_equals_numpy_on_recorded_logs(log_scans):
    for label, scan in log_scans:
        _assert_same_range_filter(scan, label)


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(0, 400), bad=st.sampled_from([0.0, 0.1, 0.5, 1.0]))
def test_compiled_range_filter_equals_numpy_on_every_kind_of_reading(seed, n, bad):
    rng = np.random.default_rng(seed)
    r = rng.uniform(0.01, 9.0, n)
    hit = rng.random(n) < bad
    r[hit] = rng.choice([np.nan, np.inf, -np.inf, 0.0, -1.0, 8.191, 20.0, 0.005], int(hit.sum()))
    scan = Scan.from_ranges(r, -np.pi / 2 + STEP * np.arange(n), range_min=0.02, range_max=10.0,
                            sensor=SICK_LMS200, sentinels=(8.191,))
    _assert_same_range_filter(scan, f"seed {seed}")
    got = range_filter(scan)
    assert got.indices.size + got.n_removed == n


def test_compiled_range_filter_leaves_unknown_codes_and_intervals_to_numpy():
    from probseg import _compiled
    from probseg.errors import InvalidInputError

    scan = Scan.from_ranges(wall_ranges(), ANGLES, range_max=8.191, sensor=SICK_LMS200)
    for code in (9, -3):
        status = np.zeros(361, dtype=np.int8)
        status[[5, 7]] = [BeamStatus.NAN, code]
        bad = scan.replace(status=status)
        with pytest.raises(InvalidInputError, match=f"beam 7 has an unknown status code {code}"):
            range_filter(bad)
        with pytest.raises(InvalidInputError, match=f"beam 7 has an unknown status code {code}"), \
                _compiled.numpy_paths():
            range_filter(bad)
    # A tighter interval: the numpy path, with the kernel's own beams unchanged.
    r = wall_ranges()
    r[[3, 4]] = np.nan
    scan = Scan.from_ranges(r, ANGLES, range_max=8.191, sensor=SICK_LMS200)
    out = range_filter(scan, range_max=5.0)
    assert out.removed["nan"] == 2 and out.removed[OUTSIDE_USABLE_RANGE] > 0
