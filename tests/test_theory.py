"""Tests of grassmann_ssr.theory: the lag/variance laws against Monte Carlo and closed forms.

Each law of docs/ssr.md (Propositions S12 to S14) and docs/theory.md names one
of these tests. Independent checks: Monte Carlo simulations of the operators of
grassmann_ssr.selfexpr on noisy geodesics (seeded), brute-force minimisation on
a grid, and the closed forms of the derivations.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import signal

from grassmann_ssr import manifold as mf
from grassmann_ssr import selfexpr
from grassmann_ssr.selfexpr import SSR
from grassmann_ssr.theory import (
    Filter,
    exponential_filter,
    fuse_alpha_filter,
    msd_ratio,
    noise_from_msd,
    optimal_window,
    predicted_msd,
    ssr_filter,
    total_filter,
)


# ------------------------------------------------------------------------------- S13: lag and k*
def _noisy_geodesic(rng, M, K, n, r, sigma, speed):
    U0 = mf.random_point(n, r, size=(M,), rng=rng)
    V = mf.random_tangent(U0, rng=rng)
    V *= speed / np.linalg.norm(V, axis=(-2, -1), keepdims=True)
    ts = np.arange(K)[None, :, None, None]
    truth = mf.exp(np.broadcast_to(U0[:, None], (M, K, n, r)), ts * V[:, None])
    obs = mf.exp(truth, mf.random_tangent(truth, rng=rng, scale=sigma))
    return truth, obs


def test_lag_msd_monte_carlo():
    # Truth moves along a geodesic at speed v per frame; uniform causal windows
    # of k raw observations. Measured MSD(k) within 10% of
    # v^2 (k - 1)^2 / 4 + sigma^2 r (n - r) / k, and the measured best window
    # within one of optimal_window (400 seeded trials, common random numbers).
    rng = np.random.default_rng(14)
    n, r, sigma, M, K = 8, 2, 0.01, 400, 14
    speed = math.sqrt(2 * sigma**2 * r * (n - r) / 125)  # k* ~ 5
    truth, obs = _noisy_geodesic(rng, M, K, n, r, sigma, speed)
    ks = np.arange(1, K + 1)
    measured = np.array(
        [np.mean(mf.dist_proj(mf.mean_proj(obs[:, K - k:]), truth[:, -1]) ** 2) for k in ks]
    )
    predicted = predicted_msd(ks, sigma, speed, n, r)
    np.testing.assert_allclose(measured / predicted, 1.0, atol=0.1)
    k_star = optimal_window(sigma, speed, n, r)
    assert abs(int(ks[np.argmin(measured)]) - k_star) <= 1
    # The streaming regularizer (feed="raw", invariant form) at k*: the same MSD.
    err = []
    for m in range(150):
        reg = SSR(window=k_star, affinity="projection", combine="projector", feed="raw")
        for t in range(K):
            y = reg.step(obs[m, t])
        err.append(float(mf.dist_proj(y, truth[m, -1])) ** 2)
    assert abs(np.mean(err) / predicted[k_star - 1] - 1) < 0.15


def test_optimal_window_minimises_predicted_msd():
    for sigma, speed, n, r in [(0.01, 0.002, 6, 2), (0.05, 1e-4, 20, 3), (0.01, 0.5, 5, 1),
                               (1e-3, 1e-3, 4, 2)]:
        ks = np.arange(1, 5000)
        f = predicted_msd(ks, sigma, speed, n, r)
        assert optimal_window(sigma, speed, n, r) == int(ks[np.argmin(f)])
        kc = optimal_window(sigma, speed, n, r, integer=False)
        a = 2 * sigma**2 * r * (n - r) / speed**2
        assert kc**3 - kc**2 == pytest.approx(a, rel=1e-10)
    # k* ~ (sigma / v)^(2/3): scaling sigma / v by 8 scales k* by 4 (large k*).
    k1 = optimal_window(0.01, 1e-5, 6, 2, integer=False)
    k2 = optimal_window(0.08, 1e-5, 6, 2, integer=False)
    assert k2 / k1 == pytest.approx(4.0, rel=1e-3)
    # Large a = 2 sigma^2 r (n - r) / v^2: k_c = a^(1/3) + 1/3 + O(a^(-1/3)).
    a = 2 * 0.01**2 * 8 / 1e-10
    assert k1 == pytest.approx(a ** (1 / 3) + 1 / 3, rel=1e-5)
    assert optimal_window(0.01, 0.0, 6, 2) == math.inf
    with pytest.raises(ValueError, match=r"n, r: expected integers with 1 <= r < n, got n=3"):
        optimal_window(0.01, 0.1, 3, 3)  # G(3, 3) is a single point: nothing to filter
    for sigma, speed, n, r in [(0.01, 0.002, 6, 2), (0.05, 1e-5, 20, 3), (0.02, 0.3, 5, 1)]:
        ks = np.arange(1, 3000)
        f = predicted_msd(ks, sigma, speed, n, r, feed="corrected")
        assert optimal_window(sigma, speed, n, r, feed="corrected") == int(ks[np.argmin(f)])
        kc = optimal_window(sigma, speed, n, r, feed="corrected", integer=False)
        grid = np.linspace(max(1.0, kc - 0.5), kc + 0.5, 2001)
        fg = predicted_msd(grid, sigma, speed, n, r, feed="corrected")
        assert abs(grid[np.argmin(fg)] - kc) <= 1e-3


# ------------------------------------------------------------- S14: the corrected feed
def test_corrected_feed_msd_monte_carlo():
    # The Grassmann version: SSR("projection", "projector", feed="corrected") on a
    # noisy geodesic, in steady state, against predicted_msd(feed="corrected").
    rng = np.random.default_rng(21)
    n, r, sigma, M, K, k = 6, 2, 0.01, 150, 60, 3
    speed = 2e-4
    truth, obs = _noisy_geodesic(rng, M, K, n, r, sigma, speed)
    err = []
    for m in range(M):
        reg = SSR(window=k, affinity="projection", combine="projector")
        for t in range(K):
            y = reg.step(obs[m, t])
        err.append(float(mf.dist_proj(y, truth[m, -1])) ** 2)
    pred = predicted_msd(k, sigma, speed, n, r, feed="corrected")
    assert abs(np.mean(err) / pred - 1) < 0.2


# ------------------------------------------------------------- review: extreme theory inputs
@pytest.mark.parametrize("feed", ["raw", "corrected"])
def test_optimal_window_is_infinite_when_speed_squared_underflows(feed):
    # speed = 1e-200 is positive, but speed**2 underflows to 0: the truth is static
    # at float precision, as for speed == 0 (no ZeroDivisionError, no OverflowError).
    assert 1e-200 > 0 and 1e-200**2 == 0.0
    assert optimal_window(1.0, 1e-200, 8, 2, feed=feed) == math.inf
    assert optimal_window(1.0, 1e-200, 8, 2, feed=feed, integer=False) == math.inf
    assert optimal_window(1.0, 0.0, 8, 2, feed=feed) == math.inf


@pytest.mark.parametrize("feed", ["raw", "corrected"])
def test_optimal_window_beyond_the_float_range_is_infinite(feed):
    # Noise so large that sigma^2 overflows, and (raw) a = 2 c / v^2 overflowing
    # with v^2 > 0 subnormal: every bracketing or root would leave the float range.
    assert optimal_window(1e200, 1.0, 8, 2, feed=feed) == math.inf
    if feed == "raw":
        assert 1e-160**2 > 0
        assert optimal_window(1.0, 1e-160, 8, 2, feed=feed) == math.inf
    # A large but representable minimiser is still finite and is a true minimiser.
    kc = optimal_window(1.0, 1e-100, 8, 2, feed=feed, integer=False)
    assert math.isfinite(kc) and kc > 1e30
    if feed == "raw":
        a = 2 * 12 / 1e-200
        assert kc * kc * (kc - 1) == pytest.approx(a, rel=1e-10)


def test_optimal_window_with_a_huge_speed_is_one():
    # speed**2 overflows to inf: any lag costs infinitely much, so k* = 1 (no warning,
    # no OverflowError from a float power).
    with np.errstate(all="raise"):
        assert optimal_window(0.01, 1e200, 8, 2) == 1
        assert optimal_window(0.01, 1e200, 8, 2, feed="corrected") == 1


@pytest.mark.parametrize("fn", ["optimal_window", "predicted_msd"])
@pytest.mark.parametrize("arg", ["sigma", "speed"])
def test_theory_functions_name_a_non_numeric_argument(fn, arg):
    kwargs = {"sigma": 0.01, "speed": 0.002, "n": 6, "r": 2, arg: "abc"}
    with pytest.raises(TypeError, match=rf"{arg}: expected a finite number .*got str"):
        if fn == "optimal_window":
            optimal_window(**kwargs)
        else:
            predicted_msd(3, **kwargs)


# ================================================================ filters (docs/theory.md)
from scipy import linalg  # noqa: E402

from grassmann_ssr import trajectories  # noqa: E402
from grassmann_ssr.theory import (  # noqa: E402
    cascade_raw_noise_gain,
    diagnose,
    feedback,
    help_threshold,
    memory_from_step_response,
    predicted_ratio,
)

FILTER_CASES = [(k, feed, beta, placement) for k in (1, 2, 3, 8, 24)
                for feed in ("raw", "corrected")
                for beta in (0.0, 0.3, 0.85) for placement in ("cascade", "feedback")]


def _lyapunov_noise_gain(g: Filter) -> float:
    """Sum of squared taps from a state-space realisation (an independent algorithm)."""
    order = max(g.a.size, g.b.size)
    num, den = np.zeros(order), np.zeros(order)
    num[: g.b.size], den[: g.a.size] = g.b, g.a
    if order == 1:
        return float(num[0] ** 2)
    A, B, C, D = signal.tf2ss(num, den)
    P = linalg.solve_discrete_lyapunov(A, B @ B.T)
    return float(D[0, 0] ** 2 + (C @ P @ C.T)[0, 0])


@pytest.mark.parametrize(("k", "feed", "beta", "placement"), FILTER_CASES)
def test_filter_lag_and_noise_gain_match_the_impulse_response(k, feed, beta, placement):
    # T1: the exact lag and noise gain against the impulse response computed by the
    # recursion itself (long enough for the tail to vanish) and against a Lyapunov
    # solution; every filter has unit DC gain and is stable.
    g = total_filter(k, feed=feed, memory=beta, placement=placement)
    assert g.stable and g.dc_gain == pytest.approx(1.0, abs=1e-12)
    h = g.impulse_response(200_000)
    assert abs(h[-1]) < 1e-14  # the tail has vanished: the sums below are complete
    assert g.lag == pytest.approx(float(np.arange(h.size) @ h), rel=1e-9, abs=1e-12)
    assert g.noise_gain == pytest.approx(float(h @ h), rel=1e-9)
    assert g.noise_gain == pytest.approx(_lyapunov_noise_gain(g), rel=1e-9)


@pytest.mark.parametrize("k", [1, 2, 5, 8, 31])
@pytest.mark.parametrize("beta", [0.0, 0.2, 0.6, 0.95])
def test_cascade_closed_forms(k, beta):
    # T3: lags add under a cascade, and the raw feed's noise gain has a closed form.
    for feed, lag_f in (("raw", (k - 1) / 2), ("corrected", k * (k - 1) / 2)):
        g = total_filter(k, feed=feed, memory=beta, placement="cascade")
        assert g.lag == pytest.approx(beta / (1 - beta) + lag_f, rel=1e-12, abs=1e-12)
    g = total_filter(k, feed="raw", memory=beta, placement="cascade")
    assert cascade_raw_noise_gain(k, beta) == pytest.approx(g.noise_gain, rel=1e-12)
    # ... an explicit double sum over the taps of f (1/k each) and h's autocovariance
    n_h = (1 - beta) / (1 + beta)
    pairs = sum(n_h * beta ** abs(i - j) for i in range(k) for j in range(k)) / k**2
    assert cascade_raw_noise_gain(k, beta) == pytest.approx(pairs, rel=1e-12)


@pytest.mark.parametrize("k", [1, 2, 4, 8, 16])
@pytest.mark.parametrize("beta", [0.0, 0.3, 0.9])
def test_feedback_matches_a_simulated_loop_and_its_closed_form_lags(k, beta):
    # T4: simulate the loop itself (z_t = beta y_(t-1) + (1 - beta) x_t, y = SSR(z)) on a
    # unit impulse, with the streaming SSR of uniform weights; the filter algebra gives
    # the same impulse response, and the lags of both feeds have closed forms.
    for feed, lag in (("raw", (k - 1) / 2 + beta * (k + 1) / (2 * (1 - beta))),
                      ("corrected", (k * (k - 1) / 2 + beta) / (1 - beta))):
        reg = selfexpr.SSR(window=k, affinity="softmax", temperature=1e300, feed=feed)
        y_prev, ys = 0.0, []
        t0, T = 2 * k, 400  # the impulse comes once the window is full (steady state)
        for t in range(t0 + T):
            x = 1.0 if t == t0 else 0.0
            z = beta * y_prev + (1 - beta) * x
            # uniform weights on scalars: a constant offset keeps them positive
            y_prev = float(reg.step(np.array([z + 1.0]))[0]) - 1.0
            ys.append(y_prev)
        g = feedback(ssr_filter(k, feed), beta)
        np.testing.assert_allclose(ys[t0:], g.impulse_response(T), atol=1e-12)
        assert g.lag == pytest.approx(lag, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("k", [2, 4, 8, 16])
@pytest.mark.parametrize("beta", [0.1, 0.5, 0.9])
def test_feedback_adds_lag_to_the_cascade(k, beta):
    # T5: inside the loop the window's lag is paid again through the memory:
    # raw feed, L_feedback - L_cascade = beta (k - 1) / (2 (1 - beta)) > 0.
    cas = total_filter(k, memory=beta, placement="cascade")
    fb = total_filter(k, memory=beta, placement="feedback")
    assert fb.lag - cas.lag == pytest.approx(beta * (k - 1) / (2 * (1 - beta)), rel=1e-12)
    # ... so SSR needs more noise per unit of speed to help inside the loop.
    assert help_threshold(k, 16, 2, memory=beta, placement="feedback") > help_threshold(
        k, 16, 2, memory=beta, placement="cascade")


def test_help_threshold_separates_help_from_hurt():
    # T3/T5: on either side of (sigma / v)* the predicted ratio is < 1 and > 1.
    for placement in ("cascade", "feedback"):
        for feed in ("raw", "corrected"):
            for beta in (0.0, 0.5, 0.8):
                k, v = 8, 0.01
                t = help_threshold(k, 16, 2, feed=feed, memory=beta, placement=placement)
                assert math.isfinite(t)
                hi = predicted_ratio(k, 1.05 * t * v, v, 16, 2, feed=feed, memory=beta,
                                     placement=placement)
                lo = predicted_ratio(k, 0.95 * t * v, v, 16, 2, feed=feed, memory=beta,
                                     placement=placement)
                assert hi < 1 < lo
                at = predicted_ratio(k, t * v, v, 16, 2, feed=feed, memory=beta,
                                     placement=placement)
                assert at == pytest.approx(1.0, rel=1e-9)
    # Open loop, raw feed: sqrt(k (k - 1) / (4 s)).
    assert help_threshold(8, 16, 2) == pytest.approx(math.sqrt(8 * 7 / (4 * 28)), rel=1e-12)


def test_memory_zero_is_the_open_loop_law():
    # predicted_msd with memory=0 is the closed form of S13/S14 for either loop, and the
    # filter algebra agrees with it.
    ks = np.arange(1, 30)
    for feed in ("raw", "corrected"):
        base = predicted_msd(ks, 0.02, 0.003, 16, 2, feed=feed)
        for placement in ("cascade", "feedback"):
            np.testing.assert_array_equal(
                predicted_msd(ks, 0.02, 0.003, 16, 2, feed=feed, memory=0.0,
                              placement=placement), base)
        alg = [total_filter(int(k), feed=feed).msd(0.003, 0.02**2 * 28) for k in ks]
        np.testing.assert_allclose(alg, base, rtol=1e-12)


def test_optimal_window_with_memory_is_the_brute_force_minimiser():
    for feed in ("raw", "corrected"):
        for placement in ("cascade", "feedback"):
            for beta, sigma, v in ((0.3, 0.02, 0.004), (0.8, 0.02, 0.002), (0.5, 0.01, 0.01)):
                k = optimal_window(sigma, v, 16, 2, feed=feed, memory=beta, placement=placement)
                ks = np.arange(1, 80)
                assert k < 40  # well inside the brute-force range
                f = predicted_msd(ks, sigma, v, 16, 2, feed=feed, memory=beta, placement=placement)
                assert k == int(ks[np.argmin(f)])
    with pytest.raises(ValueError, match=r"integer: expected True with memory > 0"):
        optimal_window(0.01, 0.001, 16, 2, memory=0.5, integer=False)
    assert optimal_window(0.01, 0.0, 16, 2, memory=0.5) == math.inf
    assert optimal_window(0.01, 1e-7, 16, 2, memory=0.5, max_window=8) == math.inf


def _ema_then_ssr(obs, beta, k, feed, placement):
    """A model with exponential memory (FuseAlpha, corrected feed) and SSR after or inside it."""
    model = selfexpr.FuseAlpha(1 - beta, retraction="polar")
    reg = selfexpr.SSR(window=k, affinity="projection", combine="projector", feed=feed)
    y = None
    out = []
    for x in obs:
        if placement == "cascade":
            y = reg.step(model.step(x))
        else:  # the model updates from the regularized state: feed y back as its memory
            z = x if y is None else mf.orthonormalize((1 - beta) * x + beta * y)
            y = reg.step(z)
        out.append(y)
    return np.stack(out)


@pytest.mark.parametrize("placement", ["cascade", "feedback"])
def test_msd_law_with_memory_monte_carlo(placement):
    # T2-T5 on the manifold: a noisy geodesic seen through an exponential memory with the
    # Grassmann-consistent SSR after it or inside its loop; the steady-state MSD against
    # the law (60 seeded trials of 80 frames, past a transient of ~30; 15 % tolerance, about
    # three Monte Carlo standard errors).
    n, r, sigma, speed, K, M = 8, 2, 0.01, 0.002, 80, 60
    rng = np.random.default_rng(31)
    truth, obs = _noisy_geodesic(rng, M, K, n, r, sigma, speed)
    for feed, k, beta in (("raw", 6, 0.5), ("corrected", 3, 0.4)):
        err = [float(mf.dist_proj(_ema_then_ssr(obs[i], beta, k, feed, placement)[-1],
                                  truth[i, -1])) ** 2 for i in range(M)]
        pred = predicted_msd(k, sigma, speed, n, r, feed=feed, memory=beta, placement=placement)
        assert abs(np.mean(err) / pred - 1) < 0.15, (feed, np.mean(err), pred)


def test_tracker_memory_is_gamma_over_one_plus_gamma():
    # T6: with many tokens the tracker's step response is exponential with
    # beta = gamma / (1 + gamma); the lag-matched memory recovers it.
    from grassmann_ssr.toy_recurrent import ToyTracker, run

    n, r, delta = 10, 2, 1e-3
    rng = np.random.default_rng(2)
    for gamma in (0.5, 2.0):
        resp = []
        for _ in range(4):
            U0 = mf.random_point(n, r, rng=rng)
            H = mf.random_tangent(U0, rng=rng)
            H /= np.linalg.norm(H)
            truth = np.stack([U0] + [mf.exp(U0, delta * H)] * 60)
            Z = rng.standard_normal((truth.shape[0], 4000, r))
            res = run(ToyTracker(n, r, gamma=gamma, init=U0), np.einsum("tmr,tnr->tmn", Z, truth),
                      truth=truth, keep_readouts=True)
            L = mf.log(np.broadcast_to(U0, res.readouts.shape), res.readouts)
            resp.append(np.einsum("tij,ij->t", L, H)[1:] / delta)
        beta = memory_from_step_response(np.mean(resp, axis=0))
        assert beta == pytest.approx(gamma / (1 + gamma), abs=0.01)


def test_memory_from_step_response_contract():
    t = np.arange(300)
    assert memory_from_step_response(1 - 0.9 ** (t + 1)) == pytest.approx(0.9, abs=1e-12)
    assert memory_from_step_response(np.ones(5)) == 0.0
    with pytest.raises(ValueError, match=r"response: expected a step response that settles"):
        memory_from_step_response(1 - 0.99 ** (t[:50] + 1))
    with pytest.raises(ValueError, match=r"response: expected a finite 1-D array"):
        memory_from_step_response([1.0, np.nan])


def test_filter_contract():
    with pytest.raises(ValueError, match=r"a, b: expected non-empty coefficients"):
        Filter([1.0], [0.0, 1.0])
    with pytest.raises(ValueError, match=r"memory: expected a number in \[0, 1\)"):
        exponential_filter(1.0)
    with pytest.raises(ValueError, match=r"placement: expected one of 'cascade', 'feedback'"):
        total_filter(4, memory=0.5, placement="inside")
    with pytest.raises(TypeError, match=r"ssr: expected a Filter"):
        feedback([1.0], 0.5)
    with pytest.raises(ValueError, match=r"k: expected a window k >= 2"):
        help_threshold(1, 16, 2)
    assert Filter([1.0], [1.0, -1.5]).noise_gain == math.inf  # unstable
    f = exponential_filter(0.5)
    with pytest.raises(ValueError):
        f.b[0] = 2.0  # read-only coefficients


# ================================================================ the diagnostic
def _exp_stream(rng, T, n, r, sigma, speed, beta):
    """A geodesic truth seen through an exponential memory of i.i.d. tangent noise."""
    tr = trajectories.make_trajectory("smooth", n, r, T, rng=rng, speed=speed,
                                      drift=[trajectories.IIDNoise(sigma)])
    model = selfexpr.FuseAlpha(1 - beta, retraction="polar")
    return np.stack([model.step(x) for x in tr.observed]), tr.truth


def test_variogram_law_monte_carlo():
    # T7: E d(S_t, S_(t+l))^2 = v^2 l^2 + 2 c (1 - beta^l), c = sigma^2 s (1-beta)/(1+beta).
    n, r, sigma, speed, beta = 10, 2, 0.01, 0.002, 0.6
    s = r * (n - r)
    gams = []
    for seed in range(6):
        X, _ = _exp_stream(seed, 2000, n, r, sigma, speed, beta)
        X = X[100:]  # past the start-up transient
        gams.append([np.mean(mf.dist_proj(X[:-lag], X[lag:]) ** 2) for lag in (1, 2, 4, 8, 16)])
    lags = np.array([1, 2, 4, 8, 16])
    c = sigma**2 * s * (1 - beta) / (1 + beta)
    pred = speed**2 * lags**2 + 2 * c * (1 - beta**lags)
    np.testing.assert_allclose(np.mean(gams, axis=0), pred, rtol=0.05)


@pytest.mark.parametrize(("beta", "ratio"), [(0.0, 4.0), (0.0, 16.0), (0.5, 8.0), (0.8, 16.0)])
def test_diagnose_recovers_speed_noise_and_memory(beta, ratio):
    # T8: on streams whose error model is the one assumed, the estimates fall within
    # their intervals' reach of the truth and the prediction of the best window and
    # ratio matches the law evaluated with the true parameters.
    n, r, sigma = 16, 2, 0.01
    speed = sigma / ratio
    X, _ = _exp_stream(7, 1500, n, r, sigma, speed, beta)
    d = diagnose(X[50:], n_boot=60, rng=1)
    assert d.identifiable, d.reason
    assert d.speed == pytest.approx(speed, rel=0.1)
    assert d.sigma == pytest.approx(sigma, rel=0.1)
    assert d.memory == pytest.approx(beta, abs=0.05)
    lo, hi = d.intervals["speed"]
    assert lo <= d.speed <= hi
    for feed in ("raw", "corrected"):
        k_true = optimal_window(sigma, speed, n, r, feed=feed, memory=beta) if beta else \
            optimal_window(sigma, speed, n, r, feed=feed)
        assert abs(d.best_window[feed] - k_true) <= max(1, 0.2 * k_true)
        rho = predicted_ratio(k_true, sigma, speed, n, r, feed=feed, memory=beta)
        assert d.predicted_ratio(k_true, feed) == pytest.approx(rho, rel=0.15)


def test_diagnose_flags_a_memory_longer_than_the_lags():
    X, _ = _exp_stream(3, 400, 16, 2, 0.01, 0.0005, 0.97)
    d = diagnose(X, max_lag=20, n_boot=0)
    assert not d.identifiable
    assert "have not decorrelated within max_lag = 20" in d.reason


def test_diagnose_works_on_token_states_with_the_frobenius_metric():
    # Token states (not bases): the same law in the Frobenius metric. A random walk of
    # states along a line plus i.i.d. noise: v and the noise are read back.
    rng = np.random.default_rng(4)
    T, N, D, v, sigma = 800, 6, 5, 0.003, 0.02
    direction = rng.standard_normal((N, D))
    direction /= np.linalg.norm(direction)
    X = 1.0 + v * np.arange(T)[:, None, None] * direction + sigma * rng.standard_normal((T, N, D))
    d = diagnose(X, n_boot=0)
    assert d.metric == "frobenius" and d.sigma is None
    assert d.speed == pytest.approx(v, rel=0.1)
    assert d.noise == pytest.approx(sigma**2 * N * D, rel=0.1)
    assert d.memory < 0.05


def test_diagnose_bad_input():
    U = mf.random_point(6, 2, size=40, rng=0)
    with pytest.raises(ValueError, match=r"states: expected at least 2 \* max_lag = 64 states"):
        diagnose(U, max_lag=32)
    with pytest.raises(ValueError, match=r"max_lag: expected at least 4 lags"):
        diagnose(U, max_lag=3)
    bad = U.copy()
    bad[7, 0, 0] = np.nan
    with pytest.raises(ValueError, match=r"states: expected finite states, got NaN or Inf in "
                                         r"state 7"):
        diagnose(bad)
    with pytest.raises(ValueError, match=r"states: expected states of one shape, got \(6, 2\) "
                                         r"at index 0 and \(6, 3\) at index 5"):
        diagnose([U[0]] * 5 + [np.zeros((6, 3))] + [U[0]] * 40)
    with pytest.raises(ValueError, match=r"metric='projection' expects orthonormal bases"):
        diagnose(2 * U, metric="projection")
    with pytest.raises(ValueError, match=r"metric: expected one of 'auto', 'projection'"):
        diagnose(U, metric="l1")
    with pytest.raises(TypeError, match=r"states: expected real numeric states"):
        diagnose(U.astype(complex))
    with pytest.raises(TypeError, match=r"^rng: expected"):
        diagnose(U, rng="x")
    before = U.copy()
    diagnose(U, n_boot=5)
    np.testing.assert_array_equal(U, before)  # the input is not mutated


def test_tracker_noise_and_ssr_in_its_loop_follow_the_law():
    # T6 + T4 on the toy tracker itself: its effective noise per coordinate is
    # sigma^2 + eta^2 / m (the drift and the frame's token noise), its memory
    # gamma / (1 + gamma), and SSR inside its loop changes its MSD as the feedback law
    # says (6 seeds of 300 frames, the second half; 12 % tolerance).
    from grassmann_ssr.toy_recurrent import ToyTracker, run

    n, r, m, eta, sigma, gamma = 16, 2, 64, 0.05, 0.02, 1.0
    s, beta = r * (n - r), gamma / (1 + gamma)
    noise = (sigma**2 + eta**2 / m) * s

    def msd(speed, reg):
        out = []
        for seed in range(6):
            tr = trajectories.make_trajectory("smooth", n, r, 300, rng=seed, speed=speed,
                                              drift=[trajectories.IIDNoise(sigma)])
            fr = trajectories.frames(tr, m, eta, rng=seed + 99, source="observed")
            res = run(ToyTracker(n, r, gamma=gamma, init=tr.truth[0]), fr,
                      regularizer=None if reg is None else reg(), truth=tr.truth)
            out.append(np.mean(res.deviations[150:] ** 2))
        return float(np.mean(out))

    base = msd(0.005, None)
    assert base == pytest.approx(exponential_filter(beta).msd(0.005, noise), rel=0.12)
    for feed, k in (("raw", 8), ("corrected", 3)):
        meas = msd(0.005, lambda feed=feed, k=k: selfexpr.SSR(window=k, feed=feed)) / base
        pred = total_filter(k, feed=feed, memory=beta, placement="feedback").msd(0.005, noise) / \
            exponential_filter(beta).msd(0.005, noise)
        assert meas == pytest.approx(pred, rel=0.12), (feed, meas, pred)


def test_docs_threshold_table_matches_help_threshold():
    # The table of docs/theory.md, Section 2, is what help_threshold computes.
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "theory.md").read_text()
    head = next(line for line in text.splitlines() if line.startswith("| memory $\\beta$"))
    betas = [float(x) for x in head.strip("|").split("|")[1:]]
    for placement in ("cascade", "feedback"):
        row = next(line for line in text.splitlines()
                   if line.startswith("| $(\\sigma/v)^*$, " + placement))
        quoted = [float(x) for x in row.strip("|").split("|")[1:]]
        for beta, q in zip(betas, quoted, strict=True):
            t = help_threshold(8, 16, 2, memory=beta, placement=placement)
            assert q == pytest.approx(t, abs=0.006), (placement, beta, q, t)


def test_experiments_recipe_runs_as_written():
    # docs/experiments.md, "Will SSR help my model?": its doctest block runs and prints
    # what the page says.
    import doctest
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "experiments.md").read_text()
    start = text.index("## Will SSR help my model?")
    block = text[text.index("```python\n", start) + len("```python\n"):]
    block = block[: block.index("\n```")]
    test = doctest.DocTestParser().get_doctest(block, {}, "recipe", "docs/experiments.md", 0)
    runner = doctest.DocTestRunner(optionflags=doctest.NORMALIZE_WHITESPACE)
    runner.run(test)
    assert test.examples and runner.failures == 0


# ------------------------------------------------- the diagnostic's statistics, piece by piece
# Found untested by a mutation run (docs/mutation.md): the variogram fit on exact model
# curves, the lagged distances against explicit loops, the bootstrap's degenerate case.
from grassmann_ssr.theory import _sq_distances  # noqa: E402
from grassmann_ssr.variogram import (  # noqa: E402
    PowerVariogram,
    fit_stream,
    memory_variogram,
)


@pytest.mark.parametrize(("v2", "c", "beta"), [
    (1e-4, 1e-3, 0.5),
    (4e-6, 2e-4, 0.93),  # on the geometric part of the grid
    (2e-5, 5e-4, 0.0),  # no memory: the noise is flat from lag 1
    (3e-5, 0.0, None),  # pure motion: no noise term, beta is not identified
    (0.0, 7e-4, 0.3),  # pure noise: no motion term
])
def test_fit_variogram_recovers_an_exact_model(v2, c, beta):
    # The geodesic model of T8 (exponent fixed at 2) on exact model curves.
    lags = np.arange(1.0, 33.0)
    b = 0.0 if beta is None else beta
    gamma = v2 * lags**2 + 2 * c * (1 - b**lags)
    fit = fit_stream(lags, gamma, exponent=2.0)
    v2_f, c_f, beta_f = fit.scale, fit.error_variance, fit.memory
    assert v2_f >= 0 and c_f >= 0 and 0 <= beta_f < 1 and fit.exponent == 2.0
    # The fit is the model at the returned parameters, and it reproduces the curve.
    np.testing.assert_allclose(fit.fitted, v2_f * lags**2 + 2 * c_f * (1 - beta_f**lags),
                               rtol=1e-9)
    np.testing.assert_allclose(fit.fitted, gamma, rtol=1e-4)
    assert v2_f == pytest.approx(v2, rel=1e-3, abs=1e-9 * c)
    assert c_f == pytest.approx(c, rel=1e-3, abs=1e-9 * v2)
    if beta is not None and c > 0:
        assert beta_f == pytest.approx(beta, abs=1e-4)


@pytest.mark.parametrize(("a", "alpha", "c", "beta"), [
    (1e-4, 2.0, 1e-3, 0.5),    # a geodesic: the exponent is found to be 2
    (1e-5, 1.0, 1e-4, 0.5),    # a random walk behind a memory
    (1e-5, 1.4, 3e-4, 0.8),
    (2e-6, 0.6, 1e-4, 0.0),    # open loop, a truth that turns back on itself
    (3e-6, 1.5, 0.0, None),    # no error term
])
def test_fit_stream_recovers_the_truth_variogram_and_the_memory(a, alpha, c, beta):
    # T17 on exact model curves, a power truth seen through the memory (T16) plus the
    # errors: every parameter is recovered, and the fit is the model at them.
    lags = np.arange(1.0, 41.0)
    b = 0.0 if beta is None else beta
    gamma = a * memory_variogram(lags, b, PowerVariogram(1.0, alpha)) + 2 * c * (1 - b**lags)
    fit = fit_stream(lags, gamma)
    np.testing.assert_allclose(fit.fitted, gamma, rtol=1e-4)
    assert fit.exponent == pytest.approx(alpha, abs=2e-3)
    assert fit.scale == pytest.approx(a, rel=1e-2)
    assert fit.error_variance == pytest.approx(c, rel=1e-2, abs=1e-9)
    if beta is not None and c > 0:
        assert fit.memory == pytest.approx(beta, abs=1e-3)
    model = fit.scale * memory_variogram(lags, fit.memory, PowerVariogram(1.0, fit.exponent)) \
        + 2 * fit.error_variance * (1 - fit.memory**lags)
    np.testing.assert_allclose(fit.fitted, model, rtol=1e-12)


@pytest.mark.parametrize("metric", ["projection", "frobenius"])
def test_sq_distances_are_the_lagged_squared_distances(metric):
    rng = np.random.default_rng(5)
    T, max_lag = 12, 4
    X = mf.random_point(5, 2, size=T, rng=rng)
    D = _sq_distances(X, max_lag, metric)
    assert D.shape == (max_lag, T - max_lag)
    for lag in range(1, max_lag + 1):
        for t in range(T - max_lag):
            A, B = X[t], X[t + lag]
            if metric == "projection":
                # ||P_A - P_B||_F^2 / 2 = r - ||A^T B||_F^2 (the projection distance squared)
                want = 2 - np.sum((A.T @ B) ** 2)
            else:
                want = np.sum((A - B) ** 2)
            assert D[lag - 1, t] == pytest.approx(want, rel=1e-12, abs=1e-15)


def test_diagnose_bootstrap_of_one_block_is_the_estimate_itself():
    # A block as long as the series: every replicate resamples the series unchanged, so
    # each interval collapses onto its point estimate.
    X, _ = _exp_stream(2, 200, 8, 2, 0.01, 0.002, 0.3)
    d = diagnose(X, max_lag=10, n_boot=3, block=10_000)
    for key, point in (("speed", d.speed), ("noise", d.noise), ("memory", d.memory),
                       ("error_variance", d.error_variance), ("ratio/raw", d.ratio["raw"]),
                       ("best_window/corrected", d.best_window["corrected"])):
        assert d.intervals[key] == (pytest.approx(point, rel=1e-12),) * 2


def test_window_checks_name_the_argument_k():
    # The filters and laws take the window as `k`: their messages name `k`, not `window`.
    for call in (lambda k: ssr_filter(k), lambda k: cascade_raw_noise_gain(k, 0.5),
                 lambda k: help_threshold(k, 16, 2)):
        with pytest.raises(ValueError, match=r"^k: expected an int >= 1, got 0$"):
            call(0)
        with pytest.raises(TypeError, match=r"^k: expected an int >= 1, got 2.0$"):
            call(2.0)
        with pytest.raises(TypeError, match=r"^k: expected an int >= 1, got True$"):
            call(True)


def test_stream_distances_are_those_diagnose_fits():
    # stream_distances gives the distances diagnose measures, bit for bit, and
    # diagnose_distances on them is diagnose, for both metrics and a fixed exponent.
    from grassmann_ssr.theory import diagnose_distances, stream_distances

    X, _ = _exp_stream(4, 300, 8, 2, 0.01, 0.002, 0.4)
    max_lag, m = 12, 300 - 12
    by_hand = np.array([[2.0 - np.sum((X[t].T @ X[t + lag]) ** 2) for t in range(m)]
                        for lag in range(1, max_lag + 1)])
    for metric, coordinates in (("auto", 2 * 6), ("frobenius", None)):
        D = stream_distances(X, max_lag=max_lag, metric=metric)
        assert D.sq_distances.shape == (max_lag, m) and D.coordinates == coordinates
        assert D.metric == ("projection" if metric == "auto" else "frobenius")
        if D.metric == "projection":
            np.testing.assert_allclose(D.sq_distances, by_hand, rtol=1e-9, atol=1e-15)
        for exponent in (None, 2.0):
            want = diagnose(X, max_lag=max_lag, metric=metric, n_boot=10, rng=2,
                            exponent=exponent)
            got = diagnose_distances(D.sq_distances, metric=D.metric,
                                     coordinates=D.coordinates, n_boot=10, rng=2,
                                     exponent=exponent)
            assert repr(got) == repr(want)
    assert stream_distances(X).sq_distances.shape == (64, 300 - 64)  # min(64, T // 4)
    with pytest.raises(ValueError, match=r"^max_lag: expected at least 4 lags, got 3"):
        stream_distances(X, max_lag=3)
    with pytest.raises(ValueError, match=r"^metric: "):
        stream_distances(X, metric="cosine")


def test_diagnose_distances_is_diagnose_from_distances_computed_by_hand():
    # The distances of a stream of bases, by an explicit placement over lags and times (r minus
    # the squared Frobenius norm of A^T B): the fit and bootstrap give diagnose's result.
    from grassmann_ssr.theory import block_bootstrap_indices, diagnose_distances

    X, _ = _exp_stream(4, 300, 8, 2, 0.01, 0.002, 0.4)
    max_lag, m = 12, 300 - 12
    D = np.array([[2.0 - np.sum((X[t].T @ X[t + lag]) ** 2) for t in range(m)]
                  for lag in range(1, max_lag + 1)])
    want = diagnose(X, max_lag=max_lag, n_boot=20, rng=5)
    got = diagnose_distances(D, metric="projection", coordinates=2 * 6, n_boot=20, rng=5)
    assert got.metric == want.metric == "projection"
    assert got.best_window == want.best_window and got.identifiable == want.identifiable
    for name in ("speed", "noise", "sigma", "memory", "error_variance"):
        assert getattr(got, name) == pytest.approx(getattr(want, name), rel=1e-9), name
    for key, (lo, hi) in want.intervals.items():
        assert got.intervals[key] == (pytest.approx(lo, rel=1e-9), pytest.approx(hi, rel=1e-9))
    np.testing.assert_allclose(got.variogram, want.variogram, rtol=1e-12)
    # Without coordinates there is no per-coordinate sigma.
    assert diagnose_distances(D, n_boot=0).sigma is None
    for bad, err, msg in [
        (D[0], ValueError, r"^sq_distances: expected shape \(max_lag, m\), got \(288,\)$"),
        (D[:3], ValueError, r"^max_lag: expected at least 4 lags, got 3"),
        (D[:, :5], ValueError, r"^states: expected at least 2 \* max_lag = 24 states"),
        (-D, ValueError, r"^sq_distances: expected finite, non-negative"),
        (np.where(D > D.mean(), np.nan, D), ValueError, r"^sq_distances: expected finite"),
        (D.astype(str), TypeError, r"^sq_distances: expected real numbers"),
    ]:
        with pytest.raises(err, match=msg):
            diagnose_distances(bad)
    with pytest.raises(ValueError, match=r"^metric: "):
        diagnose_distances(D, metric="auto")
    with pytest.raises(ValueError, match=r"^coordinates: "):
        diagnose_distances(D, coordinates=0)
    assert block_bootstrap_indices(5, 5, 2).tolist() == [[0, 1, 2, 3, 4]] * 2


def test_block_bootstrap_indices_are_blocks_of_consecutive_times():
    from grassmann_ssr.theory import block_bootstrap_indices

    m, b = 23, 5
    idx = block_bootstrap_indices(m, b, 400, rng=1)
    assert idx.shape == (400, m) and idx.dtype.kind == "i"
    starts = idx[:, ::b]  # each block begins at a multiple of b; the last one is cut
    assert starts.min() == 0 and starts.max() == m - b  # every start in [0, m - b] is drawn
    for j in range(1, b):
        cols = idx[:, j::b]
        np.testing.assert_array_equal(cols, starts[:, : cols.shape[1]] + j)
    # The same seed gives the same replicates; no replicate is empty.
    np.testing.assert_array_equal(idx, block_bootstrap_indices(m, b, 400, rng=1))
    assert block_bootstrap_indices(m, b, 0).shape == (0, m)
    for args, msg in [((0, 1, 1), r"^m: "), ((5, 0, 1), r"^block: "),
                      ((5, 6, 1), r"^block: expected at most m = 5, got 6$"),
                      ((5, 2, -1), r"^n_boot: ")]:
        with pytest.raises(ValueError, match=msg):
            block_bootstrap_indices(*args)


# ------------------------------------------- defaults, scalars and edges (a mutation run's gaps)
def test_predicted_ratio_defaults_shapes_and_degenerate_models():
    # Open loop, raw feed (the defaults): rho = (v^2 (k - 1)^2 / 4 + c / k) / c, c = sigma^2 s.
    sigma, v, n, r = 0.02, 0.003, 16, 2
    c = sigma**2 * r * (n - r)
    ks = np.arange(1, 6)
    want = (v**2 * (ks - 1) ** 2 / 4 + c / ks) / c
    got = predicted_ratio(ks, sigma, v, n, r)
    assert isinstance(got, np.ndarray) and got.shape == (5,)
    np.testing.assert_allclose(got, want, rtol=1e-13)
    one = predicted_ratio(3, sigma, v, n, r)
    assert type(one) is float and one == pytest.approx(want[2], rel=1e-13)
    assert predicted_ratio(3, sigma, v, n, r, feed="raw", memory=0.0, placement="cascade") == one
    # No noise: a model without memory is exact, so any lag makes the ratio infinite (k = 2)
    # and k = 1 is 0 / 0; neither raises nor warns.
    with np.errstate(all="raise"):
        assert predicted_ratio(2, 0.0, v, n, r) == math.inf
        assert math.isnan(predicted_ratio(1, 0.0, v, n, r))
        assert np.isnan(predicted_ratio(ks, 0.0, 0.0, n, r)).all()


def test_diagnosis_predicted_ratio_defaults_and_a_static_exact_stream():
    import dataclasses

    from grassmann_ssr.theory import diagnose_distances

    lags = np.arange(1.0, 9.0)
    v2, c, beta = 1e-5, 4e-4, 0.3
    gamma = v2 * lags**2 + 2 * c * (1 - beta**lags)
    d = diagnose_distances(np.repeat(gamma[:, None], 16, axis=1), n_boot=0)
    noise, mem = d.noise, d.memory
    for k in (1, 3, 6):
        g = total_filter(k, feed="raw", memory=mem, placement="cascade")
        want = g.msd(d.speed, noise) / exponential_filter(mem).msd(d.speed, noise)
        assert d.predicted_ratio(k) == pytest.approx(want, rel=1e-13)
        assert d.predicted_ratio(k) == d.predicted_ratio(k, "raw", "cascade")
    # A static stream without noise: the model's MSD is 0, so no ratio is defined.
    static = dataclasses.replace(d, speed=0.0, truth_scale=0.0, noise=0.0)
    assert math.isnan(static.predicted_ratio(3))


def test_filter_impulse_response_length():
    f = ssr_filter(3)
    np.testing.assert_allclose(f.impulse_response(1), [1 / 3], rtol=1e-15)
    np.testing.assert_allclose(f.impulse_response(5), [1 / 3] * 3 + [0.0] * 2, rtol=1e-15)
    for bad, exc, msg in ((0, ValueError, r"^length: expected an int >= 1, got 0$"),
                          (2.0, TypeError, r"^length: expected an int, got float 2.0$")):
        with pytest.raises(exc, match=msg):
            f.impulse_response(bad)


def test_block_bootstrap_indices_default_seed_and_a_series_of_one():
    from grassmann_ssr.theory import block_bootstrap_indices

    np.testing.assert_array_equal(block_bootstrap_indices(30, 4, 5),
                                  block_bootstrap_indices(30, 4, 5, rng=0))
    assert block_bootstrap_indices(1, 1, 3).tolist() == [[0], [0], [0]]


# ----------------------------------------------------- optimal_window against mpmath, its ties
@pytest.mark.parametrize("a", [1e-6, 0.3, 4.0, 250.0, 1e6, 1e15, 1e40, 1e120])
def test_optimal_window_raw_is_the_root_of_the_cubic_to_rounding(a):
    # k_c is the real root > 1 of k^2 (k - 1) = a, a = 2 sigma^2 s / v^2: against mpmath
    # at 50 digits (np.roots alone is far off for large a; Newton polishes it).
    import mpmath

    n, r, v = 6, 2, 1e-3
    sigma = math.sqrt(a * v * v / (2 * r * (n - r)))
    a_eff = 2.0 * (sigma * sigma * r * (n - r)) / (v * v)  # the a the function sees
    with mpmath.workdps(50):
        roots = mpmath.polyroots([1, -1, 0, -mpmath.mpf(a_eff)], maxsteps=200, extraprec=200)
        root = max(mpmath.re(z) for z in roots if abs(mpmath.im(z)) < 1e-30 * abs(z))
    kc = optimal_window(sigma, v, n, r, integer=False)
    assert kc == pytest.approx(float(root), rel=4e-16)


@pytest.mark.parametrize("ratio", [0.05, 1.0, 30.0, 1e5, 1e30])
def test_optimal_window_corrected_is_the_root_of_the_slope(ratio):
    # The stationary point of v^2 k^2 (k - 1)^2 / 4 + 2 c / (k (k + 1)), by mpmath; the
    # bisection stops at a relative width of 1e-14.
    import mpmath

    n, r, v = 5, 1, 1e-2
    sigma = ratio * v
    c = sigma * sigma * r * (n - r)
    with mpmath.workdps(50):
        def slope(k):
            q = k * (k + 1)
            return (mpmath.mpf(v) ** 2 * k * (k - 1) * (2 * k - 1) / 2
                    - 2 * mpmath.mpf(c) * (2 * k + 1) / (q * q))
        lo, hi = mpmath.mpf(1), mpmath.mpf(2)
        while slope(hi) < 0:
            lo, hi = hi, 2 * hi
        for _ in range(200):  # bisection at 50 digits
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if slope(mid) < 0 else (lo, mid)
        root = (lo + hi) / 2
    kc = optimal_window(sigma, v, n, r, feed="corrected", integer=False)
    assert kc == pytest.approx(float(root), rel=2e-14)


def test_optimal_window_ties_go_to_the_smaller_window():
    # Exact ties of the MSD between floor(k_c) and ceil(k_c): raw feed, G(3, 1), v = 1,
    # sigma = 1.5 gives MSD(2) = MSD(3) = 2.5; corrected feed, G(7, 1), sigma = 0.5 gives
    # MSD(1) = MSD(2) = 1.5 (every operation exact in binary).
    np.testing.assert_array_equal(predicted_msd(np.array([2.0, 3.0]), 1.5, 1.0, 3, 1), 2.5)
    assert optimal_window(1.5, 1.0, 3, 1) == 2
    assert 2 < optimal_window(1.5, 1.0, 3, 1, integer=False) < 3
    np.testing.assert_array_equal(
        predicted_msd(np.array([1.0, 2.0]), 0.5, 1.0, 7, 1, feed="corrected"), 1.5)
    assert optimal_window(0.5, 1.0, 7, 1, feed="corrected") == 1
    # ... and just off the tie the better window wins.
    assert optimal_window(1.5 * (1 + 1e-9), 1.0, 3, 1) == 3
    assert optimal_window(0.5 * (1 + 1e-9), 1.0, 7, 1, feed="corrected") == 2
    assert type(optimal_window(1.5, 1.0, 3, 1)) is int


# ----------------------------------------------------------- the diagnostic's fit and bootstrap
def _nnls_fit(lags, gamma):
    """The relative-residual fit of the variogram by scipy: NNLS for (v^2, c) at each beta,
    the best beta on a fine grid then refined by a bounded scalar minimiser."""
    from scipy.optimize import minimize_scalar, nnls

    w = 1.0 / gamma
    def fit(beta):
        A = np.stack([lags**2 * w, 2 * (1 - beta**lags) * w], axis=1)
        x, res = nnls(A, gamma * w)
        return res**2, x
    grid = np.linspace(0.0, 0.995, 400)
    i = int(np.argmin([fit(b)[0] for b in grid]))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    best = minimize_scalar(lambda b: fit(b)[0], bounds=(lo, hi), method="bounded",
                           options={"xatol": 1e-10})
    cands = [(fit(b)[0], b) for b in (lo, hi, best.x, grid[i])]
    res, beta = min(cands)
    return res, beta, fit(beta)[1]


@pytest.mark.parametrize(("v2", "c", "beta", "wobble"), [
    (1e-4, 1e-3, 0.5137, 0.0),  # off every grid point: the refinements find it
    (2e-5, 4e-4, 0.9612, 0.0),  # on the geometric part of the grid
    (1e-5, 6e-4, 0.37, 0.05),  # noisy: the least-squares optimum, not the truth
    (0.0, 6e-4, 0.42, -0.004),  # a curve bending down: v^2 would be negative -> 0
    (3e-5, 1e-7, 0.6, 0.02),  # nearly no noise
])
def test_fit_variogram_is_the_constrained_least_squares_optimum(v2, c, beta, wobble):
    lags = np.arange(1.0, 25.0)
    gamma = v2 * lags**2 + 2 * c * (1 - beta**lags)
    gamma = gamma * (1 + wobble * np.sin(1.7 * lags))
    if v2 == 0:
        gamma = gamma + wobble * 2 * c * lags / lags[-1]
    fit = fit_stream(lags, gamma, exponent=2.0)  # the geodesic model (T8)
    v2_f, c_f, beta_f, fitted = fit.scale, fit.error_variance, fit.memory, fit.fitted
    res_f = float(np.sum((fitted / gamma - 1) ** 2))
    res_o, beta_o, (v2_o, c_o) = _nnls_fit(lags, gamma)
    assert v2_f >= 0 and c_f >= 0
    # As good as scipy's optimum, up to the grid's resolution in beta (~1e-5).
    assert res_f <= res_o * (1 + 1e-4) + 1e-8
    if wobble == 0:
        assert beta_f == pytest.approx(beta, abs=2e-5)
        assert v2_f == pytest.approx(v2, rel=1e-4) and c_f == pytest.approx(c, rel=1e-4)
    elif c_o > 1e-6:
        assert beta_f == pytest.approx(beta_o, abs=1e-3)
        assert c_f == pytest.approx(c_o, rel=1e-2, abs=1e-12)
        assert v2_f == pytest.approx(v2_o, rel=1e-2, abs=1e-12)
    if v2 == 0:
        assert v2_f == 0.0


def _model_distances(lags, v2, c, beta, m, rng=None, spread=0.0):
    gamma = v2 * lags**2 + 2 * c * (1 - beta**lags)
    D = np.repeat(gamma[:, None], m, axis=1)
    if rng is not None:
        D = D * rng.lognormal(0.0, spread, size=D.shape)
    return D


def test_diagnosis_is_consistent_with_its_fit_and_the_laws():
    # Every reported quantity follows from the fitted (v^2, c, beta) as documented, and
    # the predictions are the laws' (optimal_window, predicted_ratio) at those values.
    from grassmann_ssr.theory import diagnose_distances

    lags = np.arange(1.0, 13.0)
    n, r = 10, 2
    D = _model_distances(lags, 4e-6, 3e-4, 0.55, 40)
    d = diagnose_distances(D, metric="projection", coordinates=r * (n - r), n_boot=0)
    assert d.metric == "projection" and d.identifiable and d.reason == "ok"
    np.testing.assert_array_equal(d.lags, lags)
    np.testing.assert_array_equal(d.variogram, D.mean(axis=1))
    np.testing.assert_allclose(d.fitted, d.truth_part + d.error_part, rtol=1e-12)
    np.testing.assert_allclose(d.error_part, 2 * d.error_variance * (1 - d.memory**lags),
                               rtol=1e-15)
    np.testing.assert_allclose(d.truth_part, d.truth_scale * memory_variogram(
        lags, d.memory, PowerVariogram(1.0, d.truth_exponent)), rtol=1e-15)
    assert d.speed == pytest.approx(math.sqrt(d.truth_scale), rel=1e-15)
    assert d.truth == PowerVariogram(d.truth_scale, d.truth_exponent)
    assert d.noise == pytest.approx(d.error_variance * (1 + d.memory) / (1 - d.memory),
                                    rel=1e-14)
    assert d.sigma == pytest.approx(math.sqrt(d.noise / (r * (n - r))), rel=1e-15)
    for feed in ("raw", "corrected"):
        k = d.best_window[feed]
        # The diagnostic's own scans (prefix sums, T15 after the memory) against the laws'
        # (a Filter per window, its truncated impulse response).
        assert k == optimal_window(d.sigma, d.truth, n, r, feed=feed, memory=d.memory)
        assert d.ratio[feed] == pytest.approx(d.predicted_ratio(k, feed), rel=1e-9)
        assert d.ratio[feed] == pytest.approx(
            predicted_ratio(k, d.sigma, d.truth, n, r, feed=feed, memory=d.memory), rel=1e-9)
    assert all(math.isnan(lo) and math.isnan(hi) for lo, hi in d.intervals.values())
    assert set(d.intervals) == {"speed", "noise", "memory", "error_variance", "truth_scale",
                                "truth_exponent", "best_window/raw", "best_window/corrected",
                                "ratio/raw", "ratio/corrected"}
    # Pure noise (no motion): no truth part, so no best window: NaN with the reason, never
    # a finite-looking ratio of 0 or an infinite window; pure motion: k = 1.
    d = diagnose_distances(_model_distances(lags, 0.0, 5e-4, 0.4, 16), n_boot=0)
    assert not d.identifiable and d.reason.startswith("the truth's motion is not resolved")
    assert all(math.isnan(x) for x in (*d.best_window.values(), *d.ratio.values()))
    assert math.isnan(d.predicted_ratio(4))
    d = diagnose_distances(_model_distances(lags, 3e-5, 0.0, 0.0, 16), n_boot=0)
    assert d.noise == 0.0 and d.best_window == {"raw": 1, "corrected": 1}
    assert d.ratio == {"raw": 1.0, "corrected": 1.0}


def test_diagnose_distances_bootstrap_is_percentiles_of_resampled_fits():
    # The intervals are the 2.5 and 97.5 percentiles of the estimates on the moving-block
    # resamples of the columns, with the default block max(max_lag, round(T^(1/3))):
    # recomputed here from block_bootstrap_indices and fits without a bootstrap.
    from grassmann_ssr.theory import block_bootstrap_indices, diagnose_distances

    rng = np.random.default_rng(50)
    lags = np.arange(1.0, 5.0)
    m = 420  # T = 424, T^(1/3) = 7.51: the default block is 8 > max_lag = 4
    D = _model_distances(lags, 2e-5, 3e-4, 0.3, m, rng, spread=0.3)
    for block, got in ((8, diagnose_distances(D, n_boot=8, rng=7)),
                       (4, diagnose_distances(D, n_boot=8, block=4, rng=7))):
        reps = [diagnose_distances(D[:, idx], n_boot=0)
                for idx in block_bootstrap_indices(m, block, 8, np.random.default_rng(7))]
        for key, get in (("speed", lambda e: e.speed), ("noise", lambda e: e.noise),
                         ("memory", lambda e: e.memory),
                         ("error_variance", lambda e: e.error_variance),
                         ("truth_scale", lambda e: e.truth_scale),
                         ("truth_exponent", lambda e: e.truth_exponent),
                         ("ratio/raw", lambda e: e.ratio["raw"]),
                         ("best_window/corrected", lambda e: e.best_window["corrected"])):
            vals = np.array([get(e) for e in reps], dtype=float)
            want = (np.percentile(vals, 2.5), np.percentile(vals, 97.5))
            assert got.intervals[key] == (pytest.approx(want[0], rel=1e-12),
                                          pytest.approx(want[1], rel=1e-12)), (block, key)


def test_diagnose_distances_reasons_name_the_cause():
    from grassmann_ssr.theory import diagnose_distances

    lags = np.arange(1.0, 9.0)
    d = diagnose_distances(_model_distances(lags, 1e-6, 3e-4, 0.9, 16), n_boot=0)
    assert not d.identifiable
    assert d.reason == (f"the errors have not decorrelated within max_lag = 8 frames (memory "
                        f"{d.memory:.3f}); record a longer stream or raise max_lag")
    assert d.memory == pytest.approx(0.9, abs=1e-4)
    # A short stream whose columns disagree in shape: the ratio's interval is wide.
    rng = np.random.default_rng(51)
    a, b = rng.lognormal(0, 3, 12), rng.lognormal(0, 3, 12)
    D = (np.outer(lags**2, a) * 1e-5 + np.outer(2 * (1 - 0.2**lags), b) * 3e-4)
    d = diagnose_distances(D, n_boot=15, block=4, rng=3)
    point = diagnose_distances(D, n_boot=0)
    assert point.identifiable and point.ratio["raw"] > 0   # no bootstrap: nothing to doubt
    import re
    got = re.fullmatch(r"the predicted ratio is not determined \(95 % interval (\S+) to "
                       r"(\S+)\); record a longer stream", d.reason)
    assert got, d.reason
    lo, hi = float(got[1]), float(got[2])
    assert not (lo > 0 and hi / lo <= 2.0)
    # Not identifiable: every prediction NaN, with its interval.
    assert not d.identifiable and math.isnan(d.ratio["raw"]) and math.isnan(
        d.best_window["corrected"]) and math.isnan(d.intervals["ratio/raw"][0])


def test_diagnose_stream_options_and_messages():
    U = mf.random_point(6, 2, size=40, rng=0)
    d = diagnose(U, n_boot=0)
    np.testing.assert_array_equal(d.lags, np.arange(1.0, 11.0))  # min(64, T // 4) = 10
    assert d.metric == "projection" and d.sigma == pytest.approx(math.sqrt(d.noise / 8))
    assert diagnose(2 * U, n_boot=0).metric == "frobenius"  # "auto": not bases
    assert diagnose(np.swapaxes(U, 1, 2), n_boot=0).metric == "frobenius"  # (T, 2, 6)
    assert diagnose(U, metric="frobenius", n_boot=0).metric == "frobenius"
    assert diagnose(list(U), n_boot=0).variogram.tolist() == d.variogram.tolist()
    for call, exc, want in [
        (lambda: diagnose([]), ValueError, "states: expected a stream of states, got none"),
        (lambda: diagnose(np.ones(40)), ValueError,
         "states: expected shape (T, *state_shape) with non-empty states, got (40,)"),
        (lambda: diagnose(np.ones((40, 0))), ValueError,
         "states: expected shape (T, *state_shape) with non-empty states, got (40, 0)"),
        (lambda: diagnose(2 * U, metric="projection"), ValueError,
         "states: metric='projection' expects orthonormal bases (T, n, r), got shape "
         "(40, 6, 2) that are not"),
        (lambda: diagnose(U, max_lag=2.0), TypeError, "max_lag: expected an int, got float 2.0"),
        (lambda: diagnose(U, n_boot=-1), ValueError, "n_boot: expected an int >= 0, got -1"),
        (lambda: diagnose(U, block=0), ValueError, "block: expected an int >= 1, got 0"),
        (lambda: diagnose(U, max_lag=3), ValueError,
         "max_lag: expected at least 4 lags, got 3 (a stream of 40 states gives T // 4 = 10; "
         "record at least 16)"),
        (lambda: diagnose(U, max_lag=21), ValueError,
         "states: expected at least 2 * max_lag = 42 states for lags up to 21, got 40"),
        (lambda: diagnose(np.array([["a"] * 3] * 40)), TypeError,
         "states: expected real numeric states, got dtype <U1"),
    ]:
        with pytest.raises(exc) as e:
            call()
        assert str(e.value) == want
    assert diagnose(U, max_lag=20, n_boot=0).lags.size == 20  # T = 2 max_lag is enough


def test_memory_from_step_response_edges_and_messages():
    assert memory_from_step_response([1.0]) == 0.0  # one frame, already there
    # Only the last value must have settled: L = 1 + 0.5 + 0.1 = 1.6, beta = L / (1 + L).
    assert memory_from_step_response([0.0, 0.5, 0.9, 1.0]) == pytest.approx(1.6 / 2.6, rel=1e-15)
    for bad, want in [
        (np.ones((3, 3)), "response: expected a finite 1-D array, got shape (3, 3)"),
        ([], "response: expected a finite 1-D array, got shape (0,)"),
        ([0.0, 0.1, 0.5], "response: expected a step response that settles at 1 within the "
                          "record, got 0.5 at its end (record more frames)"),
        ([1.5, 1.5, 1.0], "response: expected a lagging response (sum of 1 - r_t >= 0), got -1"),
    ]:
        with pytest.raises(ValueError) as e:
            memory_from_step_response(bad)
        assert str(e.value) == want


def test_diagnose_streams_of_vectors_and_the_first_odd_state():
    # A stream of plain vectors (T, D) is a stream of states (Frobenius distance).
    rng = np.random.default_rng(52)
    X = np.cumsum(0.01 * rng.standard_normal((64, 3)), axis=0)
    d = diagnose(X, n_boot=0)
    assert d.metric == "frobenius" and d.lags.size == 16
    with pytest.raises(ValueError) as e:
        diagnose([np.zeros((6, 3))] + [np.eye(6)[:, :2]] * 40)
    assert str(e.value) == ("states: expected states of one shape, got (6, 3) at index 0 and "
                            "(6, 2) at index 1")


def test_predicted_msd_messages_and_the_diagnostics_defaults():
    for k, want in ((0, "k: expected window sizes >= 1, got 0"),
                    ([1, 0.5], "k: expected window sizes >= 1, got [1, 0.5]"),
                    (np.inf, "k: expected window sizes >= 1, got inf"),
                    (np.nan, "k: expected window sizes >= 1, got nan")):
        with pytest.raises(ValueError) as e:
            predicted_msd(k, 0.01, 0.001, 6, 2)
        assert str(e.value) == want
    with pytest.raises(ValueError) as e:
        predicted_msd(2, 0.01, 0.001, 6, 2, feed="x")
    assert str(e.value) == "feed: expected one of 'corrected', 'raw', got 'x'"
    # diagnose: at most 64 lags by default; the bootstrap's default seed is 0.
    rng = np.random.default_rng(53)
    X = np.cumsum(0.01 * rng.standard_normal((260, 2)), axis=0)
    assert diagnose(X, n_boot=0).lags.size == 64  # T // 4 = 65
    a, b = diagnose(X[:40], n_boot=4), diagnose(X[:40], n_boot=4, rng=0)
    assert a.intervals.keys() == b.intervals.keys()
    np.testing.assert_array_equal([a.intervals[k] for k in a.intervals],  # NaN == NaN here
                                  [b.intervals[k] for k in a.intervals])


def test_diagnose_distances_checks_its_own_options():
    from grassmann_ssr.theory import diagnose_distances

    lags = np.arange(1.0, 9.0)
    D = _model_distances(lags, 1e-5, 3e-4, 0.4, 16)
    for kwargs, exc, want in [
        ({"n_boot": -1}, ValueError, "n_boot: expected an int >= 0, got -1"),
        ({"n_boot": 2, "block": 0}, ValueError, "block: expected an int >= 1, got 0"),
        ({"coordinates": 0}, ValueError, "coordinates: expected an int >= 1, got 0"),
    ]:
        with pytest.raises(exc) as e:
            diagnose_distances(D, **kwargs)
        assert str(e.value) == want
    d = diagnose_distances(D, coordinates=1, n_boot=0)
    assert d.sigma == pytest.approx(math.sqrt(d.noise), rel=1e-15)
    # A zero distance (two equal states) is a distance like any other.
    Z = D.copy()
    Z[:, 3] = 0.0
    assert diagnose_distances(Z, n_boot=0).variogram == pytest.approx(D.mean(axis=1) * 15 / 16)
    # Pure noise: no truth motion resolved, so no prediction (NaN, and the reason).
    d = diagnose_distances(_model_distances(lags, 0.0, 5e-4, 0.4, 16), n_boot=3)
    assert math.isnan(d.ratio["raw"]) and not d.identifiable
    assert d.reason.startswith("the truth's motion is not resolved")


def test_law_messages_and_scalar_returns_with_memory():
    for call, want in [
        (lambda: predicted_msd(2.5, 0.01, 0.001, 6, 2, memory=0.5),
         "k: expected integer windows with memory > 0, got 2.5"),
        (lambda: predicted_msd(2, 0.01, 0.001, 6, 2, placement="x"),
         "placement: expected one of 'cascade', 'feedback', got 'x'"),
        (lambda: optimal_window(0.0, 0.001, 6, 2), "sigma: expected a finite number > 0, got 0.0"),
        (lambda: optimal_window(0.01, 0.001, 6, 2, feed="x"),
         "feed: expected one of 'corrected', 'raw', got 'x'"),
        (lambda: optimal_window(0.01, 0.001, 6, 2, placement="x"),
         "placement: expected one of 'cascade', 'feedback', got 'x'"),
        (lambda: optimal_window(0.01, 0.001, 6, 2, memory=0.5, max_window=0),
         "max_window: expected an int >= 1, got 0"),
    ]:
        with pytest.raises(ValueError) as e:
            call()
        assert str(e.value) == want
    one = predicted_msd(3, 0.01, 0.001, 6, 2, memory=0.5)
    assert type(one) is float
    K = np.array([[1, 2], [3, 4]])
    grid = predicted_msd(K, 0.01, 0.001, 6, 2, memory=0.5)
    assert grid.shape == (2, 2) and grid[1, 0] == one


def test_remaining_messages_and_warning_free_intervals():
    import warnings

    from grassmann_ssr.theory import diagnose_distances

    with pytest.raises(ValueError) as e:
        optimal_window(0.01, 0.001, 16, 2, memory=0.5, integer=False)
    assert str(e.value) == ("integer: expected True with memory > 0 (the filter of a model with "
                            "memory is defined for integer windows only), got False")
    assert type(predicted_msd(3, 0.01, 0.001, 6, 2)) is float
    lags = np.arange(1.0, 9.0)
    D = _model_distances(lags, 1e-5, 3e-4, 0.4, 16)
    assert diagnose_distances(D, n_boot=2, block=1).intervals["speed"][0] > 0  # blocks of 1
    # Pure noise: no replicate has a best window; the intervals come without a warning.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d = diagnose_distances(_model_distances(lags, 0.0, 5e-4, 0.4, 16), n_boot=3)
    assert math.isnan(d.best_window["raw"]) and math.isnan(d.intervals["best_window/raw"][1])


def test_feedbacks_message_and_the_bootstraps_defaults():
    # Found by the full mutation run of issue 18. The placement takes a Filter, and says what it
    # got; diagnose_distances' documented defaults are 200 replicates drawn with seed 0.
    from grassmann_ssr.theory import diagnose_distances

    with pytest.raises(TypeError) as e:
        feedback("window", 0.5)
    assert str(e.value) == "ssr: expected a Filter, got str"
    lags = np.arange(1.0, 5.0)
    D = _model_distances(lags, 1e-5, 3e-4, 0.4, 24, rng=np.random.default_rng(3), spread=0.3)

    def bounds(d):  # every interval, as one array (NaN-aware comparison below)
        return np.array([d.intervals[key] for key in sorted(d.intervals)])

    default = bounds(diagnose_distances(D))
    np.testing.assert_array_equal(default, bounds(diagnose_distances(D, n_boot=200, rng=0)))
    for other in ({"n_boot": 199, "rng": 0}, {"n_boot": 200, "rng": 1}):
        moved = bounds(diagnose_distances(D, **other))
        assert not np.array_equal(default, moved, equal_nan=True), other


def test_the_memory_scan_settles_the_window_exactly_at_its_stopping_point():
    # The scan stops at the first window whose lag term alone exceeds the best MSD so far
    # (no larger window can win); computed here from the filters themselves.
    sigma, v, n, r = 0.02, 0.002, 6, 2
    noise = sigma * sigma * r * (n - r)
    for memory, placement in ((0.5, "cascade"), (0.3, "feedback")):
        best_k, best = 1, total_filter(1, memory=memory, placement=placement).msd(v, noise)
        k = 2
        while True:
            g = total_filter(k, memory=memory, placement=placement)
            if v * v * g.lag ** 2 > best:
                break
            if g.msd(v, noise) < best:
                best_k, best = k, g.msd(v, noise)
            k += 1
        stop = k
        assert optimal_window(sigma, v, n, r, memory=memory, placement=placement) == best_k
        assert optimal_window(sigma, v, n, r, memory=memory, placement=placement,
                              max_window=stop) == best_k
        assert optimal_window(sigma, v, n, r, memory=memory, placement=placement,
                              max_window=stop - 1) == math.inf


def test_a_filters_coefficients_are_flat_normalised_finite_and_read_only():
    f = Filter(np.array([[0.5], [0.5]]), 1.0)          # any shape, a scalar: flattened
    assert f.b.shape == (2,) and f.a.shape == (1,)
    g = Filter([2.0], [2.0, -1.0])                        # a[0] != 1: both divided by it
    np.testing.assert_array_equal(g.b, [1.0])
    np.testing.assert_array_equal(g.a, [1.0, -0.5])
    for coeff in (g.b, g.a):
        assert not coeff.flags.writeable
        with pytest.raises(ValueError, match="read-only"):
            coeff[0] = 3.0
    for b, a in (([np.nan], [1.0]), ([1.0], [1.0, np.inf])):
        with pytest.raises(ValueError) as e:
            Filter(b, a)
        assert str(e.value) == "a, b: expected finite coefficients, got NaN or Inf"


def test_the_filters_name_their_bad_options():
    for call, want in [
        (lambda: ssr_filter(3, "both"), "feed: expected one of 'corrected', 'raw', got 'both'"),
        (lambda: exponential_filter(-0.1), "memory: expected a finite number in [0, 1], got -0.1"),
        (lambda: exponential_filter(1.5), "memory: expected a finite number in [0, 1], got 1.5"),
        (lambda: exponential_filter(1.0), "memory: expected a number in [0, 1) (1 never "
                                          "forgets the start, no steady state), got 1.0"),
    ]:
        with pytest.raises(ValueError) as e:
            call()
        assert str(e.value) == want


def test_the_fit_is_scale_equivariant_and_exact_on_a_pure_drift():
    # Scaling every distance by a scales v^2 and the noise by a and leaves the memory: the
    # fit works on relative residuals, whatever the units of the states (bases in radians,
    # token states in their own units). A noiseless geodesic's variogram is fitted exactly.
    from grassmann_ssr.theory import diagnose_distances

    lags = np.arange(1.0, 13.0)
    D = _model_distances(lags, 4e-6, 3e-4, 0.55, 40, rng=np.random.default_rng(5), spread=0.2)
    ref = diagnose_distances(D, n_boot=0, coordinates=16)
    for a in (1e-8, 1e-3, 1e3, 1e8):
        d = diagnose_distances(a * D, n_boot=0, coordinates=16)
        assert d.speed == pytest.approx(ref.speed * math.sqrt(a), rel=1e-12), a
        assert d.noise == pytest.approx(ref.noise * a, rel=1e-12), a
        assert d.memory == ref.memory, a
    for a in (1e-8, 1.0, 1e8):  # the one-coefficient fits, at every scale too
        drift = diagnose_distances(a * _model_distances(lags, 4e-6, 0.0, 0.5, 40), n_boot=0,
                                   coordinates=16)
        assert drift.speed ** 2 == pytest.approx(4e-6 * a, rel=1e-12)
        assert drift.noise <= 1e-9 * drift.variogram[0]
        noise = diagnose_distances(a * _model_distances(lags, 0.0, 3e-4, 0.5, 40), n_boot=0,
                                   coordinates=16)
        # No truth part to speak of (at most 1e-9 of the variogram at the largest lag).
        assert noise.speed**2 * lags[-1] ** 2 <= 1e-9 * noise.variogram[-1]
        assert noise.memory == pytest.approx(0.5, abs=1e-12)
        assert noise.noise == pytest.approx(9e-4 * a, rel=1e-12)


# -- the formulas the studies share: FuseAlpha's filter, the MSD ratio, the calibrated noise ---
@pytest.mark.parametrize("feed", ["corrected", "raw"])
@given(alpha=st.floats(0.05, 1.0), seed=st.integers(0, 2**16))
def test_fuse_alpha_filter_is_fuse_alphas_own_recursion(feed: str, alpha: float,
                                                        seed: int) -> None:
    # Stream a scalar signal through selfexpr.FuseAlpha itself. Its first output is x_0;
    # with x_0 = 0 the rest is the filter's response from rest (zero initial state).
    x = np.random.default_rng(seed).standard_normal(40)
    x[0] = 0.0
    fuse = selfexpr.FuseAlpha(alpha, feed=feed)
    simulated = np.array([fuse.step(np.array([xt]))[0] for xt in x])
    f = fuse_alpha_filter(alpha, feed)
    np.testing.assert_allclose(signal.lfilter(f.b, f.a, x), simulated, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("feed", ["corrected", "raw"])
@pytest.mark.parametrize("alpha", [0.2, 0.5, 0.9, 1.0])
def test_fuse_alpha_filter_lag_and_noise_gain_from_fuse_alphas_impulse_response(
        feed: str, alpha: float) -> None:
    # The impulse response of FuseAlpha (a unit input after a zero first state), summed by
    # hand: the lag sum_j j g_j and the noise gain sum_j g_j^2 of the filter.
    fuse = selfexpr.FuseAlpha(alpha, feed=feed)
    fuse.step(np.zeros(1))
    g = np.array([fuse.step(np.array([1.0 if t == 0 else 0.0]))[0] for t in range(4000)])
    f = fuse_alpha_filter(alpha, feed)
    assert g.sum() == pytest.approx(1.0, rel=1e-12)
    assert f.lag == pytest.approx(float(np.arange(g.size) @ g), rel=1e-9, abs=1e-12)
    assert f.noise_gain == pytest.approx(float(g @ g), rel=1e-9)
    # The closed forms of the docstring.
    lag, gain = (((1 - alpha) / alpha, alpha / (2 - alpha)) if feed == "corrected"
                 else (1 - alpha, alpha**2 + (1 - alpha) ** 2))
    assert f.lag == pytest.approx(lag, rel=1e-12, abs=1e-15)
    assert f.noise_gain == pytest.approx(gain, rel=1e-12)


def test_fuse_alpha_filter_is_not_exponential_of_alpha_but_of_one_minus_alpha() -> None:
    # FuseAlpha(0.5) is exponential_filter(0.5) only because 1 - 0.5 = 0.5.
    assert fuse_alpha_filter(0.25).lag == exponential_filter(0.75).lag == 3.0
    assert exponential_filter(0.25).lag != fuse_alpha_filter(0.25).lag
    np.testing.assert_array_equal(fuse_alpha_filter(0.5).a, exponential_filter(0.5).a)


def test_fuse_alpha_filter_refuses_what_has_no_steady_state() -> None:
    with pytest.raises(ValueError, match=r"^alpha: expected a number in \(0, 1\] with the "
                                         r"corrected feed"):
        fuse_alpha_filter(0.0)
    assert fuse_alpha_filter(0.0, "raw").lag == 1.0  # the previous observation: one frame
    with pytest.raises(ValueError, match=r"^alpha: expected a finite number in \[0, 1\]"):
        fuse_alpha_filter(1.5)
    with pytest.raises(ValueError, match=r"^feed: "):
        fuse_alpha_filter(0.5, "both")


@given(k=st.integers(1, 32), beta=st.floats(0.0, 0.95), speed=st.floats(0.0, 0.05),
       noise=st.floats(1e-8, 1e-2))
def test_msd_ratio_is_the_ratio_of_the_two_laws(k: int, beta: float, speed: float,
                                                noise: float) -> None:
    g = total_filter(k, feed="raw", memory=beta, placement="feedback")
    h = exponential_filter(beta)
    # The law of each filter summed from its impulse response (an independent computation).
    def law(f):
        r = f.impulse_response(6000)
        return speed**2 * float(np.arange(r.size) @ r) ** 2 + noise * float(r @ r)
    assert msd_ratio(g, h, speed, noise) == pytest.approx(law(g) / law(h), rel=1e-6)


def test_msd_ratio_agrees_with_predicted_ratio_and_refuses_bad_input() -> None:
    sigma, v, n, r = 0.02, 0.004, 16, 2
    noise = sigma * sigma * r * (n - r)
    for k, feed in [(1, "raw"), (8, "raw"), (8, "corrected")]:
        g = total_filter(k, feed=feed, memory=0.6, placement="cascade")
        assert msd_ratio(g, exponential_filter(0.6), v, noise) == pytest.approx(
            predicted_ratio(k, sigma, v, n, r, feed=feed, memory=0.6), rel=1e-12)
    assert math.isnan(msd_ratio(ssr_filter(4), ssr_filter(1), 0.0, 0.0))
    with pytest.raises(TypeError, match=r"^h: expected a Filter, got float"):
        msd_ratio(ssr_filter(4), 0.5, v, noise)
    with pytest.raises(ValueError, match=r"^noise: expected a finite number >= 0"):
        msd_ratio(ssr_filter(4), ssr_filter(1), v, -1e-4)
    with pytest.raises(ValueError, match=r"^speed: expected a finite number >= 0"):
        msd_ratio(ssr_filter(4), ssr_filter(1), math.nan, 1e-4)


@given(beta=st.floats(0.0, 0.95), speed=st.floats(0.0, 0.05), noise=st.floats(0.0, 1e-2))
def test_noise_from_msd_inverts_the_law(beta: float, speed: float, noise: float) -> None:
    h = exponential_filter(beta)
    got = noise_from_msd(h.msd(speed, noise), speed, h)
    assert got == pytest.approx(noise, rel=1e-9, abs=1e-12 * max(1.0, speed**2 * h.lag**2))


def test_noise_from_msd_clips_at_zero_and_refuses_bad_input() -> None:
    h = exponential_filter(0.9)  # lag 9
    assert noise_from_msd(0.5 * (0.01 * 9) ** 2, 0.01, h) == 0.0
    with pytest.raises(ValueError, match=r"^msd: expected a finite number >= 0"):
        noise_from_msd(-1.0, 0.01, h)
    with pytest.raises(TypeError, match=r"^model: expected a Filter, got str"):
        noise_from_msd(1e-3, 0.01, "h")
    with pytest.raises(ValueError, match=r"^model: expected a stable filter"):
        noise_from_msd(1e-3, 0.01, Filter([1.0], [1.0, -2.0]))


def test_the_studies_formulas_name_their_bad_arguments_whole():
    from grassmann_ssr.theory import fuse_alpha_filter, msd_ratio, noise_from_msd

    h = exponential_filter(0.5)
    for call, kind, want in [
        (lambda: fuse_alpha_filter(1.5), ValueError,
         "alpha: expected a finite number in [0, 1], got 1.5"),
        (lambda: fuse_alpha_filter(1.5, "raw"), ValueError,
         "alpha: expected a finite number in [0, 1], got 1.5"),
        (lambda: fuse_alpha_filter(0.0), ValueError,
         "alpha: expected a number in (0, 1] with the corrected feed (0 never forgets the "
         "first state, no steady state), got 0.0"),
        (lambda: msd_ratio("x", h, 0.01, 0.001), TypeError, "g: expected a Filter, got str"),
        (lambda: msd_ratio(h, "x", 0.01, 0.001), TypeError, "h: expected a Filter, got str"),
        (lambda: noise_from_msd(1e-3, -1.0, h), ValueError,
         "speed: expected a finite number >= 0, got -1.0"),
    ]:
        with pytest.raises(kind) as e:
            call()
        assert str(e.value) == want
    assert fuse_alpha_filter(1.0).lag == 0.0  # the bounds themselves are valid
    assert fuse_alpha_filter(0.0, "raw").lag == 1.0


def test_the_fit_pushes_a_coefficient_to_zero_at_every_scale():
    # A curve bending down (no drift can fit it: v^2 -> 0) and one curving up faster than
    # l^2 (no noise: c -> 0) take the one-coefficient fits; the fits scale with the data.
    from grassmann_ssr.theory import diagnose_distances

    lags = np.arange(1.0, 13.0)
    bend = 2 * 6e-4 * (1 - 0.42**lags) * (1 - 0.004 * np.sin(1.7 * lags))
    bend = bend - 0.004 * 2 * 6e-4 * lags / lags[-1]
    up = 4e-6 * lags**2 * (1 + 0.05 * lags)
    for curve, drift_only in ((bend, False), (up, True)):
        D = np.repeat(curve[:, None], 30, axis=1)
        ref = diagnose_distances(D, n_boot=0, coordinates=16)
        # The bending curve is noise only, the one curving up drift only: the fit keeps the
        # coefficient that can follow the curve.
        assert (ref.noise == 0.0 < ref.speed) if drift_only else (ref.speed == 0.0 < ref.noise)
        for a in (1e-8, 1e8):
            d = diagnose_distances(a * D, n_boot=0, coordinates=16)
            assert d.speed == pytest.approx(ref.speed * math.sqrt(a), rel=1e-12, abs=0.0)
            assert d.noise == pytest.approx(ref.noise * a, rel=1e-12, abs=0.0)
            assert d.memory == ref.memory


def test_the_old_keyword_loop_still_works_with_a_warning_until_0_3() -> None:
    # theory's `loop` is now `placement` (the sweep's "loop" is its base model).
    import inspect

    from grassmann_ssr import theory

    new = total_filter(8, memory=0.5, placement="feedback")
    with pytest.warns(DeprecationWarning, match=r"total_filter\(\): the keyword 'loop' is now "
                                                r"called 'placement'.*removed in version 0\.3"):
        old = total_filter(8, memory=0.5, loop="feedback")
    np.testing.assert_array_equal(old.taps(), new.taps())
    assert "placement" in inspect.signature(theory.Diagnosis.predicted_ratio).parameters
    for fn, args in ((predicted_msd, (8, 0.02, 0.003, 16, 2)),
                     (predicted_ratio, (8, 0.02, 0.003, 16, 2)),
                     (optimal_window, (0.02, 0.003, 16, 2)),
                     (help_threshold, (8, 16, 2))):
        with pytest.warns(DeprecationWarning, match="'loop' is now called 'placement'"):
            assert fn(*args, memory=0.5, loop="feedback") == fn(*args, memory=0.5,
                                                                 placement="feedback")
        assert "placement" in inspect.signature(fn).parameters
        assert "loop" not in inspect.signature(fn).parameters
    with pytest.raises(TypeError, match=r"got both 'loop' and 'placement'"):
        total_filter(8, memory=0.5, loop="cascade", placement="feedback")
    with pytest.warns(DeprecationWarning, match="theory.LOOPS is now called PLACEMENTS"):
        assert theory.LOOPS == theory.PLACEMENTS == ("cascade", "feedback")
    with pytest.raises(AttributeError, match="has no attribute 'LOOPZ'"):
        theory.LOOPZ  # noqa: B018


@given(st.integers(1, 40), st.floats(0.0, 0.99))
def test_the_diagnostic_noise_gain_of_the_corrected_feed_needs_no_stability_check(k, beta):
    # _predict takes the corrected feed's noise gain after a memory without finding its poles
    # (_stable_noise_gain): every such filter is stable, so it is Filter.noise_gain, and the
    # sum of its squared impulse response.
    from grassmann_ssr.theory import _stable_noise_gain

    g = total_filter(k, feed="corrected", memory=beta)
    assert g.stable
    assert _stable_noise_gain(g.b, g.a) == g.noise_gain
    assert g.noise_gain == pytest.approx(float(np.sum(g.taps() ** 2)), rel=1e-9)
