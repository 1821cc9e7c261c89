"""The truth's variogram (docs/theory.md, Propositions T15 to T17): the lag cost of any linear
filter on a truth that does not move at constant speed, what a memory does to it, its fit.

Each formula is checked against an independent computation (a brute-force double sum, a
truncated impulse response, a closed form) and against Monte Carlo on the manifold with
three truths of known variogram: a geodesic, a random walk on G(n, r) and a smooth random
curve (an integrated autoregressive velocity).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from grassmann_ssr import manifold as mf
from grassmann_ssr import selfexpr, theory
from grassmann_ssr.variogram import (
    PowerVariogram,
    check_truth,
    fit_stream,
    memory_bias,
    memory_variogram,
    raw_window_bias,
    taps_bias,
)


def _brute_bias(g, gamma):
    """T15 as written: sum_i g_i gamma(i) - (1/2) sum_(i,j) g_i g_j gamma(|i - j|)."""
    g = np.asarray(g, dtype=float)
    i = np.arange(g.size)
    return float(g @ gamma(i) - 0.5 * g @ gamma(np.abs(i[:, None] - i[None, :])) @ g)


def _smooth_variogram(q, phi):
    """The variogram of x_t = x_(t-1) + w_t, w an AR(1) velocity of total variance q and
    coefficient phi: Var(w_1 + ... + w_l) = q (l + 2 sum_(d<l) (l - d) phi^d)."""
    def gamma(lags):
        lg = np.abs(np.asarray(lags, dtype=float))
        # Closed form of the sum: l (1 + phi)/(1 - phi) - 2 phi (1 - phi^l)/(1 - phi)^2.
        return q * (lg * (1 + phi) / (1 - phi) - 2 * phi * (1 - phi**lg) / (1 - phi) ** 2)
    return gamma


def test_the_lag_cost_of_a_geodesic_is_the_constant_speed_law():
    # T15 with gamma = v^2 l^2 gives v^2 L_g^2 for every filter (the bias of T2).
    v = 0.003
    geo = PowerVariogram.geodesic(v)
    for g in (theory.ssr_filter(8), theory.ssr_filter(4, "corrected"),
              theory.feedback(theory.ssr_filter(6), 0.7), theory.exponential_filter(0.9)):
        want = v * v * g.lag**2
        assert theory.lag_cost(g, geo) == pytest.approx(want, rel=1e-15)
        assert theory.lag_cost(g, v) == pytest.approx(want, rel=1e-15)
        # ... and the general path (a variogram that is not a PowerVariogram) agrees.
        assert theory.lag_cost(g, lambda lg: v * v * np.asarray(lg, float) ** 2) == \
            pytest.approx(want, rel=1e-7)


@pytest.mark.parametrize("alpha", [0.4, 1.0, 1.5, 2.0])
def test_three_algorithms_for_the_lag_cost_agree(alpha):
    # The double sum itself, the FFT of a truncated impulse response (taps_bias), and the
    # memory's recursions (memory_bias, raw_window_bias): three computations of T15.
    truth = PowerVariogram(1e-4, alpha)
    for beta in (0.0, 0.5, 0.9):
        for k in (1, 2, 8, 21):
            f = np.full(k, 1.0 / k)
            taps = theory.exponential_filter(beta).then(theory.ssr_filter(k)).taps()
            want = taps_bias(taps, truth)
            assert memory_bias(f, beta, truth) == pytest.approx(want, rel=1e-9), (beta, k)
            assert raw_window_bias(beta, truth, 30)[k - 1] == pytest.approx(want, rel=1e-9)
            if beta == 0.0:
                assert _brute_bias(f, truth) == pytest.approx(want, rel=1e-12)
        f = theory.ssr_filter(5, "corrected").taps()
        cascade = theory.exponential_filter(beta).then(theory.ssr_filter(5, "corrected"))
        assert memory_bias(f, beta, truth) == pytest.approx(taps_bias(cascade.taps(), truth),
                                                            rel=1e-9)
    g = theory.feedback(theory.ssr_filter(6), 0.6).impulse_response(400)  # a long IIR filter
    assert taps_bias(g, truth) == pytest.approx(_brute_bias(g, truth), rel=1e-9)


def test_random_walk_closed_forms():
    # gamma = a l: the raw window of k costs a (k - 1)(2k - 1) / (6k); a memory beta costs
    # a beta / (1 - beta^2) ... (its lag cost sum_m h_m m - sum_(d>=1) R_h(d) d), and
    # the memory's stream variogram is a l - 2 a beta (1 - beta^l) / (1 - beta^2) (T16).
    a = 2e-5
    walk = PowerVariogram(a, 1.0)
    for k in (1, 2, 5, 16):
        assert theory.lag_cost(theory.ssr_filter(k), walk) == pytest.approx(
            a * (k - 1) * (2 * k - 1) / (6 * k), rel=1e-12, abs=1e-20)
    for beta in (0.3, 0.8):
        # h_m = (1 - b) b^m: sum h_m m = b / (1 - b); R_h(d) = N_h b^d, sum_d>=1 d b^d = b/(1-b)^2
        want = a * (beta / (1 - beta) - (1 - beta) / (1 + beta) * beta / (1 - beta) ** 2)
        assert theory.lag_cost(theory.exponential_filter(beta), walk) == pytest.approx(
            want, rel=1e-9)
        lags = np.arange(0, 30)
        np.testing.assert_allclose(
            memory_variogram(lags, beta, walk),
            a * lags - 2 * a * beta * (1 - beta**lags) / (1 - beta**2), rtol=1e-10, atol=1e-20)
        # The geodesic passes a memory unchanged: a line filtered is a shifted line.
        np.testing.assert_allclose(memory_variogram(lags, beta, PowerVariogram(a, 2.0)),
                                   a * lags**2.0, rtol=1e-10)


@given(alpha=st.floats(0.25, 2.0), beta=st.floats(0.0, 0.95))
def test_the_uniform_windows_lag_cost_grows_with_k(alpha, beta):
    # The window scans stop once the lag cost alone exceeds the best MSD: that needs the
    # cost to grow with k, after any memory (Proposition T15 (c)).
    b = raw_window_bias(beta, PowerVariogram(1.0, alpha), 200)
    assert np.all(np.diff(b) >= -1e-12 * b[1:])


def _observe(truth, sigma, rng):
    return mf.exp(truth, mf.random_tangent(truth, rng=rng, scale=sigma))


def _truths(kind, T, n, r, rng):
    """A truth stream of known variogram (to first order in the step) and that variogram."""
    U0 = mf.random_point(n, r, rng=rng)
    s = r * (n - r)
    if kind == "geodesic":
        v = 0.002
        H = mf.random_tangent(U0, rng=rng)
        H *= v / np.linalg.norm(H)
        return mf.exp(U0, np.arange(T)[:, None, None] * H), PowerVariogram.geodesic(v)
    if kind == "random walk":
        tau = 0.0015  # per coordinate and frame: E||step||^2 = tau^2 s
        out = [U0]
        for _ in range(T - 1):
            out.append(mf.exp(out[-1], mf.random_tangent(out[-1], rng=rng, scale=tau)))
        return np.stack(out), PowerVariogram(tau * tau * s, 1.0)
    # A smooth random curve: an AR(1) velocity (coefficient phi) integrated in the tangent
    # space at U0, mapped by exp_U0 (distances are the tangent distances to first order).
    phi, q = 0.9, 3e-6  # q: the velocity's total variance per frame
    w = np.empty((T, n, r))
    w[0] = mf.random_tangent(U0, rng=rng, scale=math.sqrt(q / s))
    for t in range(1, T):
        w[t] = phi * w[t - 1] + mf.random_tangent(U0, rng=rng,
                                                   scale=math.sqrt((1 - phi**2) * q / s))
    return mf.exp(U0, np.cumsum(w, axis=0)), _smooth_variogram(q, phi)


@pytest.mark.parametrize("kind", ["geodesic", "random walk", "smooth"])
def test_lag_cost_monte_carlo_on_the_manifold(kind):
    # T15 on the manifold: the Grassmann-consistent SSR (projection affinity, projector
    # mean, raw feed) on noisy observations of each truth, its MSD to the truth against the
    # lag cost of the truth's variogram plus the noise term sigma^2 s / k. The constant-speed
    # law with the same RMS step is far off for the random walk (the test can tell).
    n, r, sigma, T, burn = 10, 2, 0.004, 900, 60
    s = r * (n - r)
    for k in (6, 12):
        msd, cost = [], None
        for seed in range(4):
            rng = np.random.default_rng(100 + seed)
            truth, gamma = _truths(kind, T, n, r, rng)
            obs = _observe(truth, sigma, rng)
            reg = selfexpr.SSR(window=k, affinity="projection", combine="projector", feed="raw")
            y = np.stack([reg.step(x) for x in obs])
            msd.append(np.mean(mf.dist_proj(y[burn:], truth[burn:]) ** 2))
            cost = theory.lag_cost(theory.ssr_filter(k), gamma)
        want = cost + sigma**2 * s / k
        assert np.mean(msd) == pytest.approx(want, rel=0.1), (kind, k)
        assert cost > 0.3 * (want - cost)  # the lag is a real share of what is tested
        if kind == "random walk":  # (the smooth curve is a geodesic at lags below ~10)
            step2 = float(np.asarray(gamma(np.ones(1)))[0])
            geodesic_law = step2 * theory.ssr_filter(k).lag ** 2 + sigma**2 * s / k
            assert abs(geodesic_law / np.mean(msd) - 1) > 0.3


@pytest.mark.parametrize("kind", ["random walk", "smooth"])
def test_memory_variogram_and_cascade_monte_carlo(kind):
    # T16 on the manifold: a memory beta (FuseAlpha(1 - beta), an exponential recursion)
    # on the noisy observations of a random truth. Its stream's variogram is the truth's
    # seen through the memory plus 2 c (1 - beta^l); SSR after it costs memory_bias.
    n, r, sigma, beta, T, burn = 10, 2, 0.004, 0.6, 1200, 100
    s = r * (n - r)
    c = sigma**2 * s * (1 - beta) / (1 + beta)
    lags = np.array([1, 2, 4, 8, 16, 32])
    gams, msd, k = [], [], 6
    for seed in range(4):
        rng = np.random.default_rng(200 + seed)
        truth, gamma = _truths(kind, T, n, r, rng)
        obs = _observe(truth, sigma, rng)
        model = selfexpr.FuseAlpha(1 - beta, retraction="polar")
        X = np.stack([model.step(x) for x in obs])
        gams.append([np.mean(mf.dist_proj(X[burn:-lag], X[burn + lag:]) ** 2) for lag in lags])
        reg = selfexpr.SSR(window=k, affinity="projection", combine="projector", feed="raw")
        y = np.stack([reg.step(x) for x in X])
        msd.append(np.mean(mf.dist_proj(y[burn:], truth[burn:]) ** 2))
    want = memory_variogram(lags, beta, gamma) + 2 * c * (1 - beta**lags)
    np.testing.assert_allclose(np.mean(gams, axis=0), want, rtol=0.08)
    g = theory.total_filter(k, memory=beta)
    law = memory_bias(np.full(k, 1 / k), beta, gamma) + sigma**2 * s * g.noise_gain
    assert np.mean(msd) == pytest.approx(law, rel=0.1)
    assert theory.lag_cost(g, gamma) == pytest.approx(memory_bias(np.full(k, 1 / k), beta,
                                                                  gamma), rel=1e-9)


def test_diagnose_reads_a_random_walk_and_predicts_ssr_post_hoc():
    # T17 end to end on the manifold: an open-placement stream of a random walk on G(10, 2).
    # The exponent is found near 1 (the geodesic fit would force 2), and the predicted best
    # raw window and its ratio match SSR applied post hoc with the measured best window.
    n, r, sigma, T = 10, 2, 0.006, 1600
    s = r * (n - r)
    rng = np.random.default_rng(7)
    truth, gamma = _truths("random walk", T, n, r, rng)
    obs = _observe(truth, sigma, rng)
    d = theory.diagnose(obs, n_boot=60, rng=1)
    assert d.identifiable, d.reason
    lo, hi = d.intervals["truth_exponent"]
    assert lo <= d.truth_exponent <= hi and abs(d.truth_exponent - 1.0) < 0.2
    # Scale and exponent covary; the fitted variogram over the lags the windows use is the
    # truth's (one sample path of a random walk: within 25 %).
    mid = np.array([4.0, 16.0])
    np.testing.assert_allclose(d.truth(mid), gamma(mid), rtol=0.25)
    assert d.noise == pytest.approx(sigma**2 * s, rel=0.1)
    burn = 80
    base = np.mean(mf.dist_proj(obs[burn:], truth[burn:]) ** 2)
    ratios = {}
    for k in range(2, 30):
        reg = selfexpr.SSR(window=k, affinity="projection", combine="projector", feed="raw")
        y = np.stack([reg.step(x) for x in obs])
        ratios[k] = np.mean(mf.dist_proj(y[burn:], truth[burn:]) ** 2) / base
    k_meas = min(ratios, key=ratios.get)
    assert abs(d.best_window["raw"] / k_meas - 1) <= 0.2, (d.best_window["raw"], k_meas)
    assert d.ratio["raw"] == pytest.approx(ratios[d.best_window["raw"]], rel=0.15)
    # The law with the true variogram gives the same window.
    assert theory.optimal_window(sigma, gamma, n, r) == pytest.approx(k_meas, rel=0.2)


def test_help_threshold_with_a_variogram_exponent_separates_help_from_hurt():
    n, r, k = 16, 2, 8
    for alpha, beta, placement in ((1.0, 0.0, "cascade"), (1.5, 0.5, "cascade"),
                              (0.7, 0.5, "feedback")):
        thr = theory.help_threshold(k, n, r, memory=beta, placement=placement, exponent=alpha)
        truth = PowerVariogram(1e-6, alpha)
        for factor, helps in ((1.05, True), (0.95, False)):
            sigma = factor * thr * truth.speed
            rho = theory.predicted_ratio(k, sigma, truth, n, r, memory=beta, placement=placement)
            assert (rho < 1) == helps, (alpha, beta, placement, factor, rho)
    # exponent 2 is the geodesic's threshold.
    assert theory.help_threshold(k, n, r, exponent=2.0) == theory.help_threshold(k, n, r)


def test_the_laws_take_a_truth_variogram_wherever_they_took_a_speed():
    n, r, sigma = 12, 2, 0.01
    walk = PowerVariogram(4e-6, 1.0)
    noise = sigma**2 * r * (n - r)
    for memory, placement in ((0.0, "cascade"), (0.5, "cascade"), (0.5, "feedback")):
        g = theory.total_filter(6, memory=memory, placement=placement)
        h = theory.exponential_filter(memory)
        want = g.msd(walk, noise)
        assert want == pytest.approx(theory.lag_cost(g, walk) + noise * g.noise_gain, rel=1e-15)
        assert theory.predicted_msd(6, sigma, walk, n, r, memory=memory, placement=placement) == \
            pytest.approx(want, rel=1e-12)
        assert theory.predicted_ratio(6, sigma, walk, n, r, memory=memory,
                                      placement=placement) == \
            pytest.approx(want / h.msd(walk, noise), rel=1e-12)
        assert theory.msd_ratio(g, h, walk, noise) == pytest.approx(
            want / h.msd(walk, noise), rel=1e-12)
        assert theory.noise_from_msd(h.msd(walk, noise), walk, h) == pytest.approx(noise,
                                                                                 rel=1e-9)
        # The best window is the brute-force minimiser of the law.
        ks = np.arange(1, 80)
        brute = int(ks[np.argmin(theory.predicted_msd(ks, sigma, walk, n, r, memory=memory,
                                                      placement=placement))])
        assert theory.optimal_window(sigma, walk, n, r, memory=memory,
                                     placement=placement) == brute
    assert theory.optimal_window(sigma, PowerVariogram(0.0, 1.0), n, r) == math.inf


def test_truth_and_variogram_messages():
    for call, exc, want in [
        (lambda: PowerVariogram(-1.0), ValueError, "scale: expected a finite number >= 0, "
                                                   "got -1.0"),
        (lambda: PowerVariogram(1.0, 0.0), ValueError, "exponent: expected a number in (0, 2], "
                                                       "got 0.0"),
        (lambda: PowerVariogram(1.0, 2.5), ValueError, "exponent: expected a finite number in "
                                                       "[0, 2], got 2.5"),
        (lambda: check_truth(lambda lg: np.ones(9)), ValueError,
         "speed: expected a variogram gamma(l), finite, >= 0 and 0 at l = 0, got "
         "[1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0] at l = 0..8"),
        (lambda: theory.optimal_window(0.01, PowerVariogram(1e-6, 1.0), 6, 2, integer=False),
         ValueError, "integer: expected True with a truth variogram (its windows are scanned), "
                     "got False"),
        (lambda: theory.predicted_msd(2.5, 0.01, PowerVariogram(1e-6, 1.0), 6, 2), ValueError,
         "k: expected integer windows with a truth variogram, got 2.5"),
        (lambda: theory.lag_cost("window", 0.01), TypeError, "g: expected a Filter, got str"),
    ]:
        with pytest.raises(exc) as e:
            call()
        assert str(e.value) == want
    assert check_truth(0.5) == 0.5 and PowerVariogram(4e-6).speed == pytest.approx(2e-3)


def test_fit_stream_separates_a_random_walk_from_a_memory():
    # T17's identifiability: a random walk's variogram (a l) and a long memory's error
    # term (~ 2 c (1 - beta) l at short lags) look alike only while beta^L is not small:
    # with the memory decorrelated within the lags, both are recovered.
    lags = np.arange(1.0, 65.0)
    a, c, beta = 1e-5, 4e-4, 0.8
    gamma = a * memory_variogram(lags, beta, PowerVariogram(1.0, 1.0)) + 2 * c * (1 - beta**lags)
    fit = fit_stream(lags, gamma)
    assert fit.exponent == pytest.approx(1.0, abs=2e-3)
    assert fit.memory == pytest.approx(beta, abs=1e-3)
    assert fit.error_variance == pytest.approx(c, rel=1e-2)


def test_the_refinement_basis_is_the_memory_variogram_of_each_grid_point(monkeypatch):
    # fit_stream's refinement reads its columns from a cache (_refined_basis), with the powers
    # of the exponents taken once for the longest memory: the same bits as memory_variogram
    # of each memory's own power grid, on a first call and on a call served from the cache.
    from grassmann_ssr import variogram as vg

    rng = np.random.default_rng(7)
    for max_lag, n_alphas in ((64, 13), (9, 1), (20, 13)):
        lags = np.arange(1.0, max_lag + 1)
        lo, hi = np.sort(rng.uniform(0.25, 2.0, 2))
        alphas = np.linspace(lo, hi, n_alphas)
        betas = np.concatenate([[0.0], np.sort(rng.uniform(0.0, 0.99, 12))])
        want = np.stack([memory_variogram(lags.astype(np.intp), float(b), vg._power_grid(
            alphas, max_lag + 1 + vg._depth(float(b)))) for b in betas], axis=1)
        vg._COLUMNS.clear()
        for _ in range(2):  # computed, then from the cache
            got = vg._refined_basis(lags, alphas, betas)
            assert got.shape == (n_alphas, betas.size, max_lag)
            assert got.tobytes() == want.tobytes()
        # A full cache is emptied before this call's columns go in.
        monkeypatch.setattr(vg, "_COLUMNS_MAX", 20)
        vg._COLUMNS.clear()
        vg._refined_basis(lags, alphas, betas * 0.5 + 1e-3)  # 13 other columns
        assert vg._refined_basis(lags, alphas, betas).tobytes() == want.tobytes()
        assert len(vg._COLUMNS) == betas.size
        monkeypatch.undo()


@given(st.integers(1, 200), st.integers(0, 2**32 - 1))
def test_autocorrelation_is_the_lagged_sum_of_products(n, seed):
    # variogram.autocorrelation (by FFT above 64 taps) against the sum as written, and
    # memory_bias given it is memory_bias computing it.
    from grassmann_ssr.variogram import autocorrelation

    g = np.random.default_rng(seed).standard_normal(n)
    want = np.array([g[: n - d] @ g[d:] for d in range(n)])
    got = autocorrelation(g)
    assert got.shape == (n,)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * float(g @ g))
    truth = PowerVariogram(1e-4, 1.3)
    assert memory_bias(g, 0.6, truth, f_autocorrelation=got) == memory_bias(g, 0.6, truth)
