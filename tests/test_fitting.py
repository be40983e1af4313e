"""Tests of probseg.fitting: TLS, EIF, EKF, two-point lines, batching (thesis §3.3.4-3.3.5, §6.2)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from probseg import fitting as F
from probseg._jax import jax_modules, x64
from probseg.errors import CovarianceError, FitError, NonFiniteError, ShapeError
from probseg.gaussian import point_line_jacobians, polar_to_cartesian, propagate
from probseg.geometry import Line, angle_difference
from probseg.scan import SICK_LMS200, SensorModel

#: A sensor whose range noise grows with range, for the Monte Carlo study.
RANGE_PROPORTIONAL = SensorModel(
    sigma_range=0.005, sigma_bearing=float(np.deg2rad(0.05)), sigma_range_per_metre=0.005, name="range-proportional"
)


def simulate_wall(rng, sensor, rho, theta, n, half_width, center):
    """Points of a wall ``(rho, theta)`` seen by ``n`` beams around bearing ``center``.

    The true beam direction is the nominal bearing plus bearing noise; the
    range along it gets range noise; the point is reported at the nominal
    bearing, and its covariance is the sensor model at the measured range.
    """
    phi = np.linspace(center - half_width, center + half_width, n)
    phi_true = phi + rng.normal(0.0, sensor.sigma_bearing, n)
    r_true = rho / np.cos(phi_true - theta)
    r = r_true + rng.normal(0.0, 1.0, n) * sensor.range_sigma(r_true)
    return polar_to_cartesian(r, phi, sensor.polar_covariances(r))


def wall(rng, n=100, rho=3.0, theta=0.4, sensor=SICK_LMS200, half_width=0.5):
    return simulate_wall(rng, sensor, rho, theta, n, half_width, theta)


def nees(line, rho, theta):
    e = np.array([line.rho - rho, angle_difference(line.theta, theta)])
    return float(e @ np.linalg.solve(line.cov, e))


# ---------------------------------------------------------------------------
# TLS
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("theta", np.linspace(-np.pi, np.pi, 17)[1:])
def test_tls_keeps_the_quadrant_for_every_orientation(theta):
    # Eq. 76's arctan(a/b)/2 is wrong in half of these; exact points give the exact line.
    rho = 2.5
    t = np.linspace(-1.0, 1.5, 7)
    n, d = np.array([np.cos(theta), np.sin(theta)]), np.array([-np.sin(theta), np.cos(theta)])
    xy = rho * n + t[:, None] * d
    ln = F.fit_line_tls(xy, np.tile(np.eye(2) * 1e-6, (7, 1, 1)))
    assert ln.rho == pytest.approx(rho, abs=1e-12)
    assert abs(angle_difference(ln.theta, theta)) < 1e-12
    assert -np.pi < ln.theta <= np.pi


def _tls_jax(z):
    _, jnp = jax_modules()
    p = z.reshape(-1, 2)
    m = p.mean(axis=0)
    q = p - m
    sxx, sxy, syy = q[:, 0] @ q[:, 0], q[:, 0] @ q[:, 1], q[:, 1] @ q[:, 1]
    theta = 0.5 * jnp.arctan2(-2 * sxy, syy - sxx)
    rho = m[0] * jnp.cos(theta) + m[1] * jnp.sin(theta)
    return jnp.stack((jnp.abs(rho), jnp.where(rho < 0, theta + jnp.pi, theta)))


@pytest.mark.parametrize("theta", [0.3, 2.0, -2.8])
def test_tls_covariance_equals_autodiff_propagation(rng, theta):
    xy, cov = wall(rng, n=40, theta=theta, sensor=RANGE_PROPORTIONAL)
    ln = F.fit_line_tls(xy, cov)
    big = np.zeros((80, 80))
    for k in range(40):
        big[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = cov[k]
    mean, P = propagate(_tls_jax, xy.ravel(), big)
    assert ln.rho == pytest.approx(mean[0], rel=1e-12)
    assert abs(angle_difference(ln.theta, mean[1])) < 1e-12
    np.testing.assert_allclose(ln.cov, P, rtol=1e-9, atol=1e-9 * np.abs(P).max())


def test_tls_without_cov_estimates_isotropic_sigma(rng):
    sigma, n = 0.01, 400
    t = np.linspace(-2, 2, n)
    xy = np.column_stack((3.0 + rng.normal(0, sigma, n), t + rng.normal(0, sigma, n)))
    ln = F.fit_line_tls(xy)
    ref = F.fit_line_tls(xy, np.tile(np.eye(2) * sigma**2, (n, 1, 1)))
    np.testing.assert_allclose(np.sqrt(np.diag(ln.cov)), np.sqrt(np.diag(ref.cov)), rtol=0.1)
    assert ln.theta == ref.theta


def test_fit_line_builds_the_same_line_as_from_params(rng):
    for _ in range(50):
        rho, theta = rng.normal(0, 3), rng.uniform(-4, 4)
        a = rng.normal(size=(2, 2))
        P = a @ a.T
        mine = F._make_line(rho, theta, P)
        ref = Line.from_params(rho, theta, P)
        assert mine.rho == pytest.approx(ref.rho, abs=1e-15)
        assert mine.theta == pytest.approx(ref.theta, abs=1e-14)
        np.testing.assert_array_equal(mine.cov, ref.cov)


# ---------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------


FITS = [
    lambda xy, cov: F.fit_line_tls(xy, cov),
    lambda xy, cov: F.fit_line_eif(xy, cov),
    lambda xy, cov: F.fit_line_eif_closed_form(xy, cov),
    lambda xy, cov: F.fit_line_ekf(xy, cov),
    lambda xy, cov: F.fit_lines_batched([xy], [cov])[0],
]


@pytest.mark.parametrize("fit", FITS)
def test_fit_errors(fit):
    xy = np.array([[1.0, 0.0], [1.0, 1.0], [1.0, 2.0]])
    cov = np.tile(np.eye(2) * 1e-4, (3, 1, 1))
    with pytest.raises(FitError):
        fit(xy[:1], cov[:1])
    bad = xy.copy()
    bad[1, 0] = np.nan
    with pytest.raises(NonFiniteError, match="point 1"):
        fit(bad, cov)
    with pytest.raises(ShapeError):
        fit(xy[:, :1], cov)
    with pytest.raises(ShapeError):
        fit(xy, cov[:2])
    asym = cov.copy()
    asym[2, 0, 1] = 1e-5
    with pytest.raises(CovarianceError, match="point 2"):
        fit(xy, asym)
    neg = cov.copy()
    neg[1] = np.diag([1e-4, -1e-4])
    with pytest.raises(CovarianceError, match="point 1"):
        fit(xy, neg)
    with pytest.raises(FitError):
        fit(np.tile([[2.0, 1.0]], (5, 1)), np.tile(np.eye(2) * 1e-4, (5, 1, 1)))


def test_other_errors():
    with pytest.raises(FitError, match="3 points"):
        F.fit_line_tls([[0.0, 1.0], [1.0, 1.0]])
    with pytest.raises(FitError, match="isotropically"):
        F.fit_line_tls([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    c = np.eye(2) * 1e-4
    with pytest.raises(FitError, match="pair 1"):
        F.two_point_lines([[0, 0], [1, 1]], [[1, 0], [1, 1]], np.stack((c, c)), np.stack((c, c)))
    with pytest.raises(FitError, match="coincide"):
        F.line_through_points([1.0, 2.0], [1.0, 2.0], c, c)
    with pytest.raises(CovarianceError):
        F.line_through_points([1.0, 2.0], [1.0, 3.0], c, np.diag([1e-4, -1e-4]))
    with pytest.raises(FitError, match="point 1"):
        F.fit_line_eif_closed_form([[1, 0], [1, 1], [1, 2]], np.stack((c, np.zeros((2, 2)), c)))
    with pytest.raises(FitError, match="measurement 1"):
        F.eif_fit(F.line_residual, [1.0, 0.0], [[1, 0], [1, 1], [1, 2]], np.stack((c, np.zeros((2, 2)), c)))
    with pytest.raises(FitError, match="group 1"):
        F.fit_lines_batched([[[1, 0], [1, 1]], [[1, 1], [1, 1]]], [np.stack((c, c))] * 2)
    with pytest.raises(ShapeError):
        F.fit_line_eif([[1, 0], [1, 1]], np.stack((c, c)), init=[1.0, 2.0, 3.0])
    same = np.tile([[2.0, 1.0]], (4, 1))
    with pytest.raises(FitError, match="singular"):
        F.eif_fit(F.line_residual, [2.0, 0.0], same, np.tile(c, (4, 1, 1)))
    with pytest.raises(FitError, match="singular"):
        F.fit_line_eif_closed_form(same, np.tile(c, (4, 1, 1)), init=(2.0, 0.0))
    with pytest.raises(FitError, match="singular"):
        F.fit_lines_batched([same], [np.tile(c, (4, 1, 1))], init=[(2.0, 0.0)])


# ---------------------------------------------------------------------------
# Jacobians (eqs. 35, 43)
# ---------------------------------------------------------------------------


def test_jax_jacobians_match_eq_43_and_point_line_jacobians(rng):
    jax, jnp = jax_modules()
    polar = np.column_stack((rng.uniform(0.5, 8, 50), rng.uniform(-np.pi, np.pi, 50)))
    lines = np.column_stack((rng.uniform(0, 8, 50), rng.uniform(-np.pi, np.pi, 50)))
    with x64():
        H = np.asarray(jax.vmap(jax.jacfwd(F.line_residual_polar, 0))(jnp.asarray(lines), jnp.asarray(polar)))
        G = np.asarray(jax.vmap(jax.jacfwd(F.line_residual_polar, 1))(jnp.asarray(lines), jnp.asarray(polar)))
    r, ph, th = polar[:, 0], polar[:, 1], lines[:, 1]
    # Eq. 43: d/d(rho_P, theta_P, rho_L, theta_L).
    G43 = np.column_stack((
        np.sin(ph) * np.sin(th) + np.cos(ph) * np.cos(th),
        r * np.cos(ph) * np.sin(th) - r * np.sin(ph) * np.cos(th),
    ))
    H43 = np.column_stack((-np.ones(50), r * np.sin(ph) * np.cos(th) - r * np.cos(ph) * np.sin(th)))
    np.testing.assert_allclose(G, G43, atol=1e-10)
    np.testing.assert_allclose(H, H43, atol=1e-10)
    xy = np.column_stack((r * np.cos(ph), r * np.sin(ph)))
    with x64():
        Hc = np.asarray(jax.vmap(jax.jacfwd(F.line_residual, 0))(jnp.asarray(lines), jnp.asarray(xy)))
        Gc = np.asarray(jax.vmap(jax.jacfwd(F.line_residual, 1))(jnp.asarray(lines), jnp.asarray(xy)))
    Hn, Gn = [], []
    for k in range(50):
        h, g = point_line_jacobians(xy[k : k + 1], th[k])
        Hn.append(h[0])
        Gn.append(g[0])
    np.testing.assert_allclose(Hc, Hn, atol=1e-10)
    np.testing.assert_allclose(Gc, Gn, atol=1e-10)
    # Polar and Cartesian H agree on the same point (theta-derivative is r sin(phi - theta)).
    np.testing.assert_allclose(Hc, H, atol=1e-10)


# ---------------------------------------------------------------------------
# EIF: autodiff vs closed form, polar vs Cartesian, generic models
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("iterations", [1, 3])
def test_eif_closed_form_matches_autodiff(rng, iterations):
    xy, cov = wall(rng, n=57, theta=-2.2, sensor=RANGE_PROPORTIONAL)
    for init in (None, Line.through_points(xy[0], xy[-1])):
        a = F.fit_line_eif(xy, cov, init=init, iterations=iterations)
        b = F.fit_line_eif_closed_form(xy, cov, init=init, iterations=iterations)
        assert a.rho == pytest.approx(b.rho, rel=1e-9)
        assert abs(angle_difference(a.theta, b.theta)) < 1e-9
        np.testing.assert_allclose(a.cov, b.cov, rtol=1e-9, atol=1e-9 * np.abs(b.cov).max())


def test_eif_polar_and_cartesian_agree_to_first_order(rng):
    sensor = SICK_LMS200
    phi = np.linspace(-0.3, 0.9, 120)
    r = 4.0 / np.cos(phi - 0.3) + rng.normal(0, 0.005, phi.size)
    S = sensor.polar_covariances(r)
    xy, cov = polar_to_cartesian(r, phi, S)
    a = F.fit_line_eif(xy, cov, iterations=2)
    x, P = F.eif_fit(F.line_residual_polar, [a.rho, a.theta], np.column_stack((r, phi)), S, iterations=2)
    assert abs(x[0] - a.rho) < 1e-3 * a.std[0]
    assert abs(x[1] - a.theta) < 1e-3 * a.std[1]
    np.testing.assert_allclose(P, a.cov, rtol=1e-6, atol=1e-6 * np.abs(P).max())


def test_eif_fits_a_user_circle_model(rng):
    _, jnp = jax_modules()

    def circle(state, point):
        return jnp.hypot(point[0] - state[0], point[1] - state[1]) - state[2]

    truth = np.array([1.5, -0.7, 2.0])
    phi = np.linspace(0.2, 1.8, 80)
    sigma = 0.01
    xy = truth[:2] + truth[2] * np.column_stack((np.cos(phi), np.sin(phi))) + rng.normal(0, sigma, (80, 2))
    cov = np.tile(np.eye(2) * sigma**2, (80, 1, 1))
    x, P = F.eif_fit(circle, truth + [0.2, -0.1, 0.15], xy, cov, iterations=8)
    e = x - truth
    assert np.all(np.abs(e) < 3 * np.sqrt(np.diag(P)))
    assert e @ np.linalg.solve(P, e) < 14.16  # chi2(3) 99.7 %
    # Many circles through the same batched code.
    xs, Ps = F.eif_fit_batched(circle, np.tile(x, (3, 1)), [xy, xy[:50], xy[10:]], [cov, cov[:50], cov[10:]], 4)
    np.testing.assert_allclose(xs[0], x, rtol=1e-9)
    np.testing.assert_allclose(Ps[0], P, rtol=1e-9)


def test_eif_vector_residual_is_a_weighted_mean(rng):
    _, jnp = jax_modules()

    def point(state, y):
        return y - state

    y = rng.normal(size=(30, 2))
    a = rng.normal(size=(30, 2, 2))
    S = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(2)
    x, P = F.eif_fit(point, [0.0, 0.0], y, S)
    W = np.linalg.inv(S)
    P_ref = np.linalg.inv(W.sum(axis=0))
    np.testing.assert_allclose(P, P_ref, rtol=1e-9)
    np.testing.assert_allclose(x, P_ref @ np.einsum("nij,nj->i", W, y), rtol=1e-9)


# ---------------------------------------------------------------------------
# Two-point lines (§3.3.5)
# ---------------------------------------------------------------------------


def test_two_point_lines_equal_the_eif_on_two_points(rng):
    K = 30
    p = rng.uniform(-6, 6, (K, 2))
    q = p + rng.uniform(0.05, 3, (K, 1)) * np.column_stack((np.cos(a := rng.uniform(-np.pi, np.pi, K)), np.sin(a)))
    A = rng.normal(size=(K, 2, 2)) * 0.01
    B = rng.normal(size=(K, 2, 2)) * 0.01
    cp = A @ np.swapaxes(A, 1, 2) + 1e-6 * np.eye(2)
    cq = B @ np.swapaxes(B, 1, 2) + 1e-6 * np.eye(2)
    rho, theta, cov = F.two_point_lines(p, q, cp, cq)
    for k in range(K):
        exact = Line.through_points(p[k], q[k])
        assert rho[k] == pytest.approx(exact.rho, abs=1e-12)
        assert abs(angle_difference(theta[k], exact.theta)) < 1e-12
        x, P = F.eif_fit(F.line_residual, [rho[k], theta[k]], np.stack((p[k], q[k])), np.stack((cp[k], cq[k])))
        np.testing.assert_allclose(x, [rho[k], theta[k]], atol=1e-12)  # the state does not move
        np.testing.assert_allclose(cov[k], P, rtol=1e-9, atol=1e-12 * np.abs(P).max())
        ln = F.line_through_points(p[k], q[k], cp[k], cq[k])
        np.testing.assert_allclose(ln.cov, cov[k], rtol=1e-12, atol=1e-15 * np.abs(P).max())
        assert ln.rho == pytest.approx(rho[k], rel=1e-14, abs=1e-15)
        assert abs(angle_difference(ln.theta, theta[k])) < 1e-14


def test_two_point_line_covariance_is_consistent(rng):
    # Monte Carlo over the point noise: the two-point covariance describes the spread.
    p, q = np.array([2.0, -1.0]), np.array([3.0, 1.5])
    cp, cq = np.diag([4e-4, 1e-4]), np.array([[2e-4, 5e-5], [5e-5, 3e-4]])
    ln = F.line_through_points(p, q, cp, cq)
    m = 4000
    pp = rng.multivariate_normal(p, cp, m)
    qq = rng.multivariate_normal(q, cq, m)
    rho, theta, _ = F.two_point_lines(pp, qq, np.tile(cp, (m, 1, 1)), np.tile(cq, (m, 1, 1)))
    e = np.column_stack((rho - ln.rho, angle_difference(theta, ln.theta)))
    np.testing.assert_allclose(np.cov(e.T), ln.cov, rtol=0.1, atol=0.05 * np.abs(ln.cov).max())


# ---------------------------------------------------------------------------
# Batching and recompiles
# ---------------------------------------------------------------------------


def test_batched_fits_equal_unbatched_and_do_not_recompile(rng):
    groups = [wall(rng, n=n, theta=t) for n, t in ((100, 0.3), (120, -1.0), (17, 2.5), (2, 1.0), (361, -3.0))]
    xs = [g[0] for g in groups]
    cs = [g[1] for g in groups]
    lines = F.fit_lines_batched(xs, cs, iterations=2)
    ekf = F.fit_lines_ekf_batched(xs, cs)
    for g, (xy, cov) in enumerate(groups):
        ref = F.fit_line_eif(xy, cov, iterations=2)
        assert lines[g].rho == pytest.approx(ref.rho, rel=1e-9)
        assert abs(angle_difference(lines[g].theta, ref.theta)) < 1e-9
        np.testing.assert_allclose(lines[g].cov, ref.cov, rtol=1e-9)
        ref = F.fit_line_ekf(xy, cov)
        # The EKF's first updates cancel terms of the size of P0, so the
        # summation order of vmap vs a single scan shows at ~eps * P0 / P.
        assert ekf[g].rho == pytest.approx(ref.rho, rel=1e-9)
        assert abs(angle_difference(ekf[g].theta, ref.theta)) < 1e-9
        np.testing.assert_allclose(ekf[g].cov, ref.cov, rtol=1e-6, atol=1e-6 * np.abs(ref.cov).max())
    # Two other lengths in the same bucket (128) and the same batch bucket: no new trace.
    F.fit_lines_batched([xs[0]], [cs[0]])
    before = F._trace_counts()
    F.fit_lines_batched([xs[1]], [cs[1]])
    F.fit_lines_batched([xs[0][:110]], [cs[0][:110]])
    F.fit_line_eif(xs[0][:99], cs[0][:99])
    F.fit_line_eif(xs[1][:70], cs[1][:70])  # eif bucket 128 already traced by fit_line_eif above
    assert F._trace_counts() == before
    assert F.bucket_size(100) == F.bucket_size(120) == 128


def test_batched_init_is_used(rng):
    xy, cov = wall(rng, n=60)
    init = Line.through_points(xy[0], xy[-1])
    a = F.fit_lines_batched([xy], [cov], init=[init])[0]
    b = F.fit_line_eif_closed_form(xy, cov, init=init)
    assert a.rho == pytest.approx(b.rho, rel=1e-9)
    np.testing.assert_allclose(a.cov, b.cov, rtol=1e-9)


# ---------------------------------------------------------------------------
# EKF
# ---------------------------------------------------------------------------


def test_ekf_agrees_with_eif_after_all_points(rng):
    for n, theta in ((361, 0.2), (40, -2.0), (150, 3.0)):
        xy, cov = wall(rng, n=n, theta=theta, sensor=RANGE_PROPORTIONAL)
        e = F.fit_line_eif(xy, cov, iterations=3)
        k = F.fit_line_ekf(xy, cov)
        assert abs(k.rho - e.rho) < 0.02 * e.std[0]
        assert abs(angle_difference(k.theta, e.theta)) < 0.02 * e.std[1]
        np.testing.assert_allclose(k.cov, e.cov, rtol=1e-2, atol=1e-2 * np.abs(e.cov).max())


def test_ekf_update_matches_filterpy(rng):
    from filterpy.kalman import ExtendedKalmanFilter

    xy, cov = wall(rng, n=50, theta=0.9)
    xy = xy[F.spread_order(50)]
    cov = cov[F.spread_order(50)]
    x0 = np.array([2.9, 0.85])
    P0 = np.diag([1.0, 0.5])
    x, P = F.ekf_fit(F.line_residual, x0, P0, xy, cov)

    ekf = ExtendedKalmanFilter(dim_x=2, dim_z=1)
    ekf.x = x0.copy()
    ekf.P = P0.copy()
    for k in range(50):
        rho, th = ekf.x
        H, G = point_line_jacobians(xy[k : k + 1], th)
        R = np.array([[G[0] @ cov[k] @ G[0]]])
        # Pseudo-measurement z = 0 of the residual h(x) = x cos + y sin - rho.
        ekf.update(
            np.zeros(1),
            lambda s, H=H: H,
            lambda s, k=k: np.array([xy[k, 0] * np.cos(s[1]) + xy[k, 1] * np.sin(s[1]) - s[0]]),
            R=R,
        )
    np.testing.assert_allclose(x, ekf.x, rtol=1e-6)
    np.testing.assert_allclose(P, ekf.P, rtol=1e-6, atol=1e-6 * np.abs(P).max())


def test_spread_order_and_options(rng):
    for n in (1, 2, 3, 10, 361):
        o = F.spread_order(n)
        np.testing.assert_array_equal(np.sort(o), np.arange(n))
        assert o[0] == 0 and o[-1 if n == 1 else 1] == n - 1
    xy, cov = wall(rng, n=30)
    given_order = F.fit_line_ekf(xy, cov, order="given")
    assert given_order.cov.shape == (2, 2)
    from probseg.errors import ConfigError, InvalidInputError

    with pytest.raises(ConfigError):
        F.fit_line_ekf(xy, cov, order="random")
    with pytest.raises(InvalidInputError):
        F.fit_line_eif_closed_form(xy, cov, iterations=0)


# ---------------------------------------------------------------------------
# Monte Carlo consistency (required by issue #2)
# ---------------------------------------------------------------------------


def _mc_walls(rng, sensor, count):
    walls = []
    for _ in range(count):
        rho = rng.uniform(0.5, 7.0)
        theta = rng.uniform(-np.pi, np.pi)
        n = int(rng.integers(10, 301))
        beta = min(np.arccos(rho / 8.0), 1.2)  # ranges stay within 8 m
        half = 0.5 * rng.uniform(0.1, 1.0) * 2 * beta
        center = theta + rng.uniform(-(beta - half), beta - half)
        xy, cov = simulate_wall(rng, sensor, rho, theta, n, half, center)
        walls.append((rho, theta, xy, cov))
    return walls


def test_monte_carlo_covariances_are_consistent():
    # 2000 walls, half seen by a SICK LMS200 and half by a sensor with
    # range-proportional noise, at random poses, 0.5-8 m, 10-300 points.
    rng = np.random.default_rng(20260402)
    walls = _mc_walls(rng, SICK_LMS200, 1000) + _mc_walls(rng, RANGE_PROPORTIONAL, 1000)
    xs = [w[2] for w in walls]
    cs = [w[3] for w in walls]
    fits = {
        "tls": [F.fit_line_tls(xy, cov) for xy, cov in zip(xs, cs)],
        "eif": [F.fit_line_eif_closed_form(xy, cov) for xy, cov in zip(xs, cs)],
        "eif_jax": F.fit_lines_batched(xs, cs),
        "ekf": F.fit_lines_ekf_batched(xs, cs),
    }
    for name, lines in fits.items():
        e = np.array([nees(ln, w[0], w[1]) for ln, w in zip(lines, walls)])
        inside = float(np.mean(e <= 5.991))  # chi2(2) 95 %
        print(f"{name}: mean NEES {e.mean():.3f}, inside 95% ellipse {inside:.3f} "
              f"(SICK {e[:1000].mean():.3f}, range-proportional {e[1000:].mean():.3f})")
        assert 1.85 <= e.mean() <= 2.15, (name, e.mean())
        assert 0.93 <= inside <= 0.97, (name, inside)
        # Each sensor alone, over 1000 walls (standard error of the mean 0.063).
        assert 1.75 <= e[:1000].mean() <= 2.25 and 1.75 <= e[1000:].mean() <= 2.25, name
    for a, b in zip(fits["eif"], fits["eif_jax"]):
        assert abs(a.rho - b.rho) < 1e-9 * max(a.rho, 1.0)
        assert abs(angle_difference(a.theta, b.theta)) < 1e-9


# ---------------------------------------------------------------------------
# Properties
# ---------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    rho=st.floats(0.0, 10.0),
    theta=st.floats(-np.pi, np.pi),
    n=st.integers(3, 80),
    seed=st.integers(0, 2**32 - 1),
    length=st.floats(0.05, 5.0),
)
def test_properties_of_fitted_lines(rho, theta, n, seed, length):
    rng = np.random.default_rng(seed)
    nrm, d = np.array([np.cos(theta), np.sin(theta)]), np.array([-np.sin(theta), np.cos(theta)])
    t = np.sort(rng.uniform(-length, length, n))
    if np.ptp(t) < 1e-3:
        return
    sig = rng.uniform(1e-4, 2e-2, n)
    xy = rho * nrm + t[:, None] * d + rng.normal(0, 1, (n, 2)) * sig[:, None]
    cov = np.eye(2) * (sig**2)[:, None, None]
    for fit in (F.fit_line_tls, F.fit_line_eif_closed_form):
        ln = fit(xy, cov)
        rev = fit(xy[::-1], cov[::-1])
        assert ln.rho >= 0.0
        assert -np.pi < ln.theta <= np.pi
        np.testing.assert_array_equal(ln.cov, ln.cov.T)
        assert np.linalg.eigvalsh(ln.cov).min() >= -1e-12 * np.abs(ln.cov).max()
        # Order only changes round-off. An ill-conditioned fit (three points
        # over 5 cm with 2 cm noise: sigma_rho 2.5 m) amplifies it, so the
        # tolerance is a millionth of the line's own standard deviation too.
        sd_rho, sd_theta = np.sqrt(np.diag(ln.cov))
        assert abs(rev.rho - ln.rho) <= max(1e-9 * ln.rho, 1e-12, 1e-6 * sd_rho)
        assert abs(angle_difference(rev.theta, ln.theta)) <= max(1e-9, 1e-6 * sd_theta)
        np.testing.assert_allclose(rev.cov, ln.cov, rtol=1e-7, atol=1e-12 * np.abs(ln.cov).max())
    r, th, c = F.two_point_lines(xy[:1], xy[-1:], cov[:1], cov[-1:])
    assert r[0] >= 0 and -np.pi < th[0] <= np.pi
    assert np.linalg.eigvalsh(c[0]).min() >= -1e-12 * np.abs(c[0]).max()
