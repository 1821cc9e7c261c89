"""Tests of grassmann_ssr.selfexpr: SSR operator, invariant form, streaming regularizers.

Each numbered proposition of docs/ssr.md names one of these tests. Independent
oracles: explicit loops over the paper's formulas, ridge regression solved by
``numpy.linalg.lstsq``, Gram matrices recomputed from the buffered states,
Monte Carlo simulations for the first-order constants. Randomness is seeded.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grassmann_ssr import manifold as mf
from grassmann_ssr.selfexpr import (
    AFFINITY_KINDS,
    SSR,
    FixedWindow,
    FuseAlpha,
    Identity,
    affinity,
    combine_window,
    ssr,
)
from grassmann_ssr.theory import predicted_msd
from raised import raised as _message
from strategies import haar_orthogonal, haar_point, seeds

ROW_STOCHASTIC = ("dot", "softmax", "cosine")  # on general states
FLAT_KINDS = ("dot", "softmax", "cosine", "lsr")


# --------------------------------------------------------------------------------------- helpers
def _positive_window(rng, k, shape=(3, 4), spread=0.3):
    """States near a common positive-mean state, so every row of "dot" is well defined."""
    base = rng.standard_normal(shape) + 2.0
    return np.stack([base + spread * rng.standard_normal(shape) for _ in range(k)])


def _near_bases(rng, k, n, r, scale=0.1, U=None):
    U = haar_point(n, r, rng) if U is None else U
    H = mf.random_tangent(np.broadcast_to(U, (k, n, r)), rng=rng, scale=scale)
    return mf.exp(np.broadcast_to(U, (k, n, r)), H), U


def _snapshot(obj):
    out = {}
    for key, val in vars(obj).items():
        if isinstance(val, np.ndarray):
            # Bytes, not values: the unused slots of a warm-up buffer hold
            # whatever np.empty gave, and even those must not change.
            out[key] = ("array", val.dtype, val.shape, val.tobytes())
        else:
            out[key] = copy.deepcopy(val)
    return out


def _assert_unchanged(obj, snap):
    assert _snapshot(obj) == snap


def _sub_dist(A, B):
    return float(np.max(mf.dist_proj(A, B)))


# ---------------------------------------------------------------------- S1: the paper's operator
def test_paper_formula_dot():
    rng = np.random.default_rng(0)
    k = 5
    S = _positive_window(rng, k)
    flat = [s.ravel() for s in S]
    # C_ij = phi(S_i, S_j) / sum_l phi(S_i, S_l) with phi the plain dot product,
    # written as loops straight from Section 3.4 of the paper.
    C = np.zeros((k, k))
    for i in range(k):
        denom = sum(float(flat[i] @ flat[l]) for l in range(k))
        for j in range(k):
            C[i, j] = float(flat[i] @ flat[j]) / denom
    current = sum(C[k - 1, j] * S[j] for j in range(k))
    res = ssr(S)
    np.testing.assert_allclose(res.weights, C, rtol=1e-13)
    np.testing.assert_allclose(res.current, current, rtol=1e-13)
    np.testing.assert_allclose(res.window, np.einsum("ij,jab->iab", C, S), rtol=1e-13)
    assert res.current.shape == S.shape[1:]
    assert res.info.n_degenerate == 0


def test_window_counts_current_state():
    # window=k holds k states including the current one (not the paper's k + 1):
    # a state k steps back has no influence any more.
    rng = np.random.default_rng(1)
    k = 4
    states = [rng.standard_normal(6) + 3.0 for _ in range(k + 1)]
    reg = SSR(window=k, feed="raw")
    outs = [reg.step(s) for s in states]
    assert reg.last_weights.shape == (k,)
    np.testing.assert_allclose(outs[-1], ssr(np.stack(states[1:])).current, rtol=1e-13)
    other = SSR(window=k, feed="raw")
    for s in [100.0 * states[0], *states[1:]]:  # change the evicted state only
        last = other.step(s)
    np.testing.assert_allclose(last, outs[-1], rtol=1e-13)


# -------------------------------------------------------------------- S2, S3: rows, equivariance
@settings(max_examples=60)
@given(seed=seeds(), k=st.integers(1, 7), kind=st.sampled_from((*ROW_STOCHASTIC, "projection")),
       exclude_self=st.booleans(), token=st.booleans())
def test_rows_sum_to_one(seed, k, kind, exclude_self, token):
    rng = np.random.default_rng(seed)
    if kind == "projection":
        S, _ = _near_bases(rng, k, 6, 2, scale=0.5)
        token = False
    else:
        S = rng.standard_normal((k, 3, 4))
    C, info = affinity(S, kind, exclude_self=exclude_self,
                       granularity="token" if token else "state", return_info=True)
    assert C.shape == ((3, k, k) if token else (k, k))
    np.testing.assert_allclose(C.sum(axis=-1), 1.0, atol=1e-12)
    assert np.all(np.isfinite(C))
    if kind in ("softmax", "projection"):
        assert np.all(C >= 0)
    if exclude_self:
        diag = np.diagonal(C, axis1=-2, axis2=-1)
        # Off the identity-row fallback, the diagonal is exactly 0.
        assert np.all(diag[~info.degenerate] == 0)
    # Positive states make every kind non-negative.
    P = np.abs(S) + 0.1 if kind != "projection" else S
    assert np.all(affinity(P, kind, exclude_self=exclude_self) >= 0)


@settings(max_examples=60)
@given(seed=seeds(), k=st.integers(2, 6), kind=st.sampled_from(AFFINITY_KINDS),
       exclude_self=st.booleans())
def test_affinity_permutation_equivariant(seed, k, kind, exclude_self):
    rng = np.random.default_rng(seed)
    if kind == "projection":
        S, _ = _near_bases(rng, k, 5, 2, scale=0.7)
    else:
        S = _positive_window(rng, k, spread=1.0)
    perm = rng.permutation(k)
    C = affinity(S, kind, exclude_self=exclude_self)
    Cp = affinity(S[perm], kind, exclude_self=exclude_self)
    np.testing.assert_allclose(Cp, C[np.ix_(perm, perm)], rtol=1e-10, atol=1e-12)


# ----------------------------------------------------------------- S4: identity and fixed points
@pytest.mark.parametrize("kind", ROW_STOCHASTIC)
def test_window_one_identity(kind):
    rng = np.random.default_rng(2)
    x = rng.standard_normal((4, 3))
    res = ssr(x[None], kind)
    np.testing.assert_array_equal(res.weights, [[1.0]])
    np.testing.assert_allclose(res.current, x, rtol=0, atol=0)
    assert np.array_equal(SSR(window=1, affinity=kind).step(x), x)
    reg = SSR(window=5, affinity=kind)
    assert np.array_equal(reg.step(x), x)  # warm-up: the first window has one state
    U = haar_point(5, 2, rng)
    res = ssr(U[None], "projection", combine="projector")
    assert _sub_dist(res.current, U) < 1e-14


@pytest.mark.parametrize("kind", ROW_STOCHASTIC)
def test_identical_window_fixed_point(kind):
    rng = np.random.default_rng(3)
    x = rng.standard_normal((3, 5))
    S = np.stack([x] * 6)
    res = ssr(S, kind)
    np.testing.assert_allclose(res.window, S, rtol=1e-14, atol=1e-14)
    reg = SSR(window=4, affinity=kind)
    for _ in range(10):
        y = reg.step(x)
    np.testing.assert_allclose(y, x, rtol=1e-14, atol=1e-14)
    # Bases: the same subspace under different representatives is a fixed point
    # of the invariant operator.
    U = haar_point(6, 2, rng)
    Us = np.stack([U @ haar_orthogonal(2, rng) for _ in range(5)])
    res = ssr(Us, "projection", combine="projector")
    assert _sub_dist(res.window, np.broadcast_to(U, Us.shape)) < 1e-13
    np.testing.assert_allclose(res.weights, 0.2, rtol=1e-14)
    # "lsr" is not a fixed point: identical states shrink by k / (k + ridge).
    lsr = ssr(S, "lsr", ridge=0.05).window
    np.testing.assert_allclose(lsr, 6 / 6.05 * S, rtol=1e-12)


# ---------------------------------------------------------------------- S5: basis (in)dependence
def test_dot_linear_basis_dependent():
    # The docs' explicit case: U1 = [e1, e2], U2 = [e1, e3] and U2 Q = [e3, e1].
    e = np.eye(3)
    U1, U2 = e[:, [0, 1]], e[:, [0, 2]]
    a = ssr(np.stack([U1, U2]), "dot", retraction="qr")
    b = ssr(np.stack([U1, U2[:, ::-1]]), "dot", retraction="qr")
    np.testing.assert_allclose(a.weights[-1], [1 / 3, 2 / 3], rtol=1e-15)
    np.testing.assert_allclose(b.weights[-1], [0.0, 1.0], atol=1e-15)
    assert float(mf.dist_proj(a.current, b.current)) == pytest.approx(1 / math.sqrt(5), rel=1e-14)
    assert float(mf.dist_proj(b.current, U2)) < 1e-15
    rng = np.random.default_rng(4)
    S, _ = _near_bases(rng, 4, 6, 2, scale=0.2)
    Q = haar_orthogonal(2, rng)
    T = S.copy()
    T[1] = S[1] @ Q  # the same point of G(6, 2), another basis
    a = ssr(S, "dot", retraction="polar")
    b = ssr(T, "dot", retraction="polar")
    assert not np.allclose(a.weights, b.weights, atol=1e-3)
    assert _sub_dist(a.current, b.current) > 1e-2
    # The extreme case U -> -U: <U_i, -U_j> flips sign and the rows degenerate.
    T[1:] = -S[1:]
    assert ssr(T, "dot").info.n_degenerate > 0 or np.any(ssr(T, "dot").weights < 0)


@settings(max_examples=40)
@given(seed=seeds(), k=st.integers(1, 6), n=st.integers(2, 7), exclude_self=st.booleans())
def test_projection_projector_basis_invariant(seed, k, n, exclude_self):
    rng = np.random.default_rng(seed)
    r = int(rng.integers(1, n))
    S, _ = _near_bases(rng, k, n, r, scale=0.3)
    T = np.stack([s @ haar_orthogonal(r, rng) for s in S])
    a = ssr(S, "projection", combine="projector", exclude_self=exclude_self)
    b = ssr(T, "projection", combine="projector", exclude_self=exclude_self)
    np.testing.assert_allclose(a.weights, b.weights, rtol=1e-12, atol=1e-14)
    assert _sub_dist(a.window, b.window) < 1e-10


def test_projector_returns_the_basis_closest_to_the_target():
    # The mean subspace is basis-invariant; its matrix is the Procrustes-closest
    # basis to the row's target, so it follows the input's representative.
    rng = np.random.default_rng(41)
    X = haar_point(6, 3, rng)
    same = ssr(np.stack([X] * 4), "projection", combine="projector")
    np.testing.assert_allclose(same.window, np.stack([X] * 4), atol=1e-13)
    S, _ = _near_bases(rng, 4, 6, 3, scale=1e-9, U=X)  # nearly equal: tied singular values
    Q = haar_orthogonal(3, rng)
    a = ssr(S, "projection", combine="projector").current
    b = ssr(S @ Q, "projection", combine="projector").current
    np.testing.assert_allclose(b, a @ Q, atol=1e-8)
    reg = SSR(window=4, affinity="projection", combine="projector", feed="raw")
    prev = None
    for s in S:
        y = reg.step(s)
        if prev is not None:
            assert np.abs(y - prev).max() < 1e-8  # no O(1) jumps of the representative
        prev = y
    np.testing.assert_allclose(y, a, atol=1e-8)  # streaming = batch, as matrices


# --------------------------------------------------------------------------------- S6: FuseAlpha
@pytest.mark.parametrize("feed", ["corrected", "raw"])
@pytest.mark.parametrize("alpha", [0.0, 0.3, 1.0])
def test_fuse_alpha_is_two_state_window(feed, alpha):
    rng = np.random.default_rng(5)
    f = FuseAlpha(alpha, feed=feed)
    prev = None
    for _ in range(12):
        x = rng.standard_normal((3, 4))
        y = f.step(x)
        if prev is None:
            np.testing.assert_array_equal(y, x)
            np.testing.assert_array_equal(f.last_weights, [1.0])
        else:
            ref = combine_window(np.stack([prev, x]), [[1.0 - alpha, alpha]])[0]
            np.testing.assert_allclose(y, ref, rtol=1e-15, atol=1e-15)
            np.testing.assert_array_equal(f.last_weights, [1.0 - alpha, alpha])
        prev = y if feed == "corrected" else x
    # feed="corrected" is an exponential moving average: lag (1 - alpha) / alpha
    # frames on a ramp, noise variance factor alpha / (2 - alpha).
    if feed == "corrected" and 0 < alpha < 1:
        ema = FuseAlpha(alpha)
        for t in range(400):
            y = ema.step(np.array([2.0 * t]))
        assert (2.0 * 399 - y[0]) / 2.0 == pytest.approx((1 - alpha) / alpha, rel=1e-9)
        ema = FuseAlpha(alpha)
        for _ in range(100):
            y = ema.step(rng.standard_normal(20_000))
        assert np.var(y) / (alpha / (2 - alpha)) == pytest.approx(1.0, abs=0.05)
    # With bases and a retraction it is the retracted two-state combination.
    g = FuseAlpha(0.4, retraction="polar")
    S, _ = _near_bases(rng, 2, 5, 2)
    g.step(S[0])
    ref = combine_window(S, [[0.6, 0.4]], retraction="polar")[0]
    np.testing.assert_allclose(g.step(S[1]), ref, atol=1e-15)


# ------------------------------------------------------------- FixedWindow: a filter of the stream
@pytest.mark.parametrize("taps", [[1.0], [0.5, 0.3, 0.2], [5 / 6, 2 / 6, -1 / 6]])
def test_fixed_window_is_the_fir_filter_with_warm_up_renormalised(taps):
    # An explicit loop over the definition: y_t = sum_j g_j x_(t-j) / sum_(j < w) g_j.
    from scipy import signal

    rng = np.random.default_rng(3)
    x = rng.standard_normal((15, 2, 3))
    f = FixedWindow(taps)
    out = np.stack([f.step(xt) for xt in x])
    g = np.asarray(taps)
    for t in range(15):
        w = min(t + 1, g.size)
        ref = sum(g[j] * x[t - j] for j in range(w)) / g[:w].sum()
        np.testing.assert_allclose(out[t], ref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(f.last_weights, g[::-1] / g.sum(), atol=1e-15)
    # Past the warm-up it is scipy's FIR filter of the stream (taps summing to 1).
    y = signal.lfilter(g / g.sum(), [1.0], x[:, 0, 0])
    np.testing.assert_allclose(out[g.size - 1 :, 0, 0], y[g.size - 1 :], atol=1e-14)


def test_fixed_window_projector_is_the_weighted_mean_and_rejects_leave_no_trace():
    rng = np.random.default_rng(4)
    S, _ = _near_bases(rng, 4, 6, 2)
    f = FixedWindow([0.4, 0.3, 0.2, 0.1], combine="projector")
    outs = [f.step(U) for U in S]
    ref = combine_window(S, [[0.1, 0.2, 0.3, 0.4]], combine="projector")[0]
    np.testing.assert_allclose(mf.dist_proj(outs[-1], ref), 0.0, atol=1e-13)
    before = copy.deepcopy(f.__dict__)
    for bad in (np.full((6, 2), np.nan), np.ones((6, 2)), np.eye(5)[:, :2]):
        with pytest.raises(ValueError, match=r"^state: "):
            f.step(bad)
        assert f.__dict__.keys() == before.keys()
        assert len(f._window) == len(before["_window"])
        for a, b in zip(f._window, before["_window"], strict=True):
            np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(f.last_weights, before["last_weights"])
    f.reset()
    np.testing.assert_allclose(f.step(S[0]), S[0], atol=1e-14)  # a window of one: itself


@pytest.mark.parametrize(("taps", "combine", "match"), [
    ([], "linear", r"^taps: expected a non-empty 1-D array, got shape \(0,\)$"),
    ([[0.5, 0.5]], "linear", r"^taps: expected a non-empty 1-D array, got shape \(1, 2\)$"),
    ([0.5, np.nan], "linear", r"^taps: expected finite weights"),
    ([-0.5, 1.5], "linear", r"^taps: expected every partial sum .* at j = 0$"),
    ([0.7, 0.5, -0.2], "projector", r"^taps: combine='projector' expects non-negative taps"),
    ([1.0], "mean", r"^combine: "),
])
def test_fixed_window_rejects_bad_taps_by_name(taps, combine, match):
    with pytest.raises(ValueError, match=match):
        FixedWindow(taps, combine=combine)
    with pytest.raises(TypeError, match=r"^taps: "):
        FixedWindow(["a"])


# --------------------------------------------------------------- S8: streaming = window operator
@settings(max_examples=40)
@pytest.mark.filterwarnings("ignore:SSR. with exclude_self=True:UserWarning")
@given(seed=seeds(), window=st.integers(1, 6), kind=st.sampled_from(FLAT_KINDS),
       feed=st.sampled_from(["corrected", "raw"]), token=st.booleans(),
       exclude_self=st.booleans())
def test_streaming_matches_window_operator(seed, window, kind, feed, token, exclude_self):
    rng = np.random.default_rng(seed)
    gran = "token" if token else "state"
    reg = SSR(window=window, affinity=kind, feed=feed, granularity=gran,
              exclude_self=exclude_self)
    kept = []  # what the buffer should hold, tracked independently
    n_deg = 0
    for _ in range(3 * window + 2):
        x = rng.standard_normal((3, 4)) + rng.uniform(-1, 2)
        win = np.stack([*kept[-(window - 1):], x]) if window > 1 else x[None]
        ref = ssr(win, kind, granularity=gran, exclude_self=exclude_self)
        y = reg.step(x)
        np.testing.assert_allclose(y, ref.current, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(reg.last_weights, ref.weights[..., -1, :], rtol=1e-8,
                                   atol=1e-9)
        n_deg += int(ref.info.degenerate[..., -1].sum())
        kept.append(y if feed == "corrected" else x)
    assert reg.n_degenerate == n_deg
    np.testing.assert_allclose(reg.window_states(), np.stack(kept[-window:]), rtol=1e-15)


@pytest.mark.parametrize(
    ("kind", "combine", "retraction", "feed"),
    [("projection", "projector", None, "corrected"), ("projection", "projector", None, "raw"),
     ("softmax", "projector", None, "corrected"), ("dot", "linear", "polar", "corrected"),
     ("projection", "linear", "qr", "raw"), ("cosine", "linear", "polar", "raw")],
)
def test_streaming_bases_matches_window_operator(kind, combine, retraction, feed):
    rng = np.random.default_rng(6)
    U = haar_point(7, 3, rng)
    reg = SSR(window=4, affinity=kind, combine=combine, retraction=retraction, feed=feed)
    kept = []
    for _ in range(11):
        x, _ = _near_bases(rng, 1, 7, 3, scale=0.15, U=U)
        x = x[0]
        win = np.stack([*kept[-3:], x])
        ref = ssr(win, kind, combine=combine, retraction=retraction).current
        y = reg.step(x)
        np.testing.assert_allclose(y, ref, atol=1e-12)
        kept.append(y if feed == "corrected" else x)


@pytest.mark.parametrize(("kind", "feed"), [("dot", "corrected"), ("softmax", "corrected"),
                                             ("dot", "raw"), ("lsr", "corrected")])
def test_incremental_gram_accuracy(kind, feed):
    # 10^4 steps: the kept Gram matrix (one new row per step, and for
    # feed="corrected" the corrected row from algebra) against a direct one.
    rng = np.random.default_rng(7)
    reg = SSR(window=8, affinity=kind, feed=feed)
    base = rng.standard_normal(32)
    X = base + 0.5 * rng.standard_normal((10_000, 32))
    worst = 0.0
    for t in range(10_000):
        reg.step(X[t])
        if t % 997 == 0 or t == 9_999:
            W = reg.window_states()
            G = W @ W.T
            worst = max(worst, np.linalg.norm(reg.gram() - G) / np.linalg.norm(G))
    assert worst <= 1e-12, worst


def test_incremental_gram_mixed_sign_rows():
    # "dot" rows with negative weights take the direct path; still exact.
    rng = np.random.default_rng(8)
    reg = SSR(window=5, affinity="dot")
    negative = 0
    for _ in range(2_000):
        reg.step(rng.standard_normal(6) + 0.3)
        negative += bool(np.any(reg.last_weights < 0))
    W = reg.window_states()
    G = W @ W.T
    assert negative > 100
    assert np.linalg.norm(reg.gram() - G) <= 1e-12 * np.linalg.norm(G)


def test_float32_stream_precision():
    rng = np.random.default_rng(9)
    base = rng.standard_normal((16, 8))
    X = (base + 0.2 * rng.standard_normal((3000, 16, 8))).astype(np.float32)
    reg = SSR(window=8)
    ref = SSR(window=8)
    for t in range(3000):
        y = reg.step(X[t])
        y64 = ref.step(X[t].astype(np.float64))
    assert y.dtype == np.float32 and reg.window_states().dtype == np.float32
    assert reg.gram().dtype == np.float64
    # float32 rounding of the states and of the BLAS products only.
    np.testing.assert_allclose(y, y64, rtol=1e-4, atol=1e-5)
    W = reg.window_states().reshape(8, -1).astype(np.float64)
    G = W @ W.T
    assert np.linalg.norm(reg.gram() - G) <= 1e-5 * np.linalg.norm(G)


# ----------------------------------------------------------------------------- S9: least squares
@pytest.mark.parametrize("exclude_self", [False, True])
def test_lsr_matches_ridge_regression(exclude_self):
    rng = np.random.default_rng(10)
    k, ridge = 5, 0.05
    S = rng.standard_normal((k, 12))
    G = S @ S.T
    lam = ridge * np.mean(np.diag(G))
    C = affinity(S, "lsr", ridge=ridge, exclude_self=exclude_self)
    for i in range(k):
        # min_c ||S_i - sum_j c_j S_j||^2 + lam ||c||^2 (c_i = 0 when excluded):
        # an augmented least-squares problem, solved by lstsq.
        cols = [j for j in range(k) if not (exclude_self and j == i)]
        A = np.vstack([S[cols].T, np.sqrt(lam) * np.eye(len(cols))])
        b = np.concatenate([S[i], np.zeros(len(cols))])
        c = np.zeros(k)
        c[cols] = np.linalg.lstsq(A, b, rcond=None)[0]
        np.testing.assert_allclose(C[i], c, rtol=1e-10, atol=1e-12)
    if not exclude_self:
        assert not np.allclose(C.sum(axis=1), 1.0, atol=1e-3)  # not row-stochastic
        # Eigenvalues of (G + lam I)^-1 G are g / (g + lam) in [0, 1).
        ev = np.linalg.eigvals(C).real
        assert np.all((ev >= -1e-12) & (ev < 1.0))


# ------------------------------------------------------------------------ S10: near-uniform rows
def test_dot_near_uniform_for_similar_norms():
    rng = np.random.default_rng(11)
    for spread in (0.02, 0.1, 0.3):
        S = _positive_window(rng, 8, shape=(16, 16), spread=spread)
        S /= np.linalg.norm(S.reshape(8, -1), axis=1)[:, None, None]  # equal norms
        C_dot = affinity(S, "dot")
        np.testing.assert_allclose(C_dot, affinity(S, "cosine"), rtol=1e-12)  # dot = cosine
        cos = S.reshape(8, -1) @ S.reshape(8, -1).T
        eps = 1.0 - cos.min(axis=1)  # cosines in [1 - eps_i, 1]
        dev = np.abs(8 * C_dot - 1.0).max(axis=1)
        assert np.all(dev <= eps / (1.0 - eps) + 1e-12)
        assert np.all(dev >= 0.1 * eps / (1.0 - eps))  # the bound is not loose by 10x
        # The default softmax temperature makes the logits the cosines: also
        # nearly uniform, max / min weight <= exp(eps).
        C_sm = affinity(S, "softmax")
        ratio = C_sm.max(axis=1) / C_sm.min(axis=1)
        assert np.all(ratio <= np.exp(eps) * (1 + 1e-12))
    # ||Shat_t - mean|| = O(delta^3) for a relative spread delta of equal-norm
    # states: halving delta divides it by about 8.
    base = rng.standard_normal(256)
    E = rng.standard_normal((8, 256))
    dev = []
    for delta in (0.1, 0.05, 0.025):
        S = base / np.linalg.norm(base) + delta * E / 16
        S /= np.linalg.norm(S, axis=1, keepdims=True)
        dev.append(np.linalg.norm(ssr(S).current - S.mean(axis=0)))
    assert 6.5 < dev[0] / dev[1] < 9.5 and 6.5 < dev[1] / dev[2] < 9.5


# -------------------------------------------------------------------------------- S11: the bound
def test_projector_bound_holds_and_is_informative():
    rng = np.random.default_rng(12)
    ratios, informative = [], 0
    for trial in range(300):
        n = int(rng.integers(2, 9))
        r = int(rng.integers(1, n))
        k = int(rng.integers(1, 8))
        scale = 10.0 ** rng.uniform(-3, 0.3)
        Ustar = haar_point(n, r, rng)
        Us, _ = _near_bases(rng, k, n, r, scale=scale, U=Ustar)
        w = rng.dirichlet(np.ones(k))
        if trial % 3 == 0:
            w[rng.random(k) < 0.3] = 0.0
            w = w / w.sum() if w.sum() > 0 else np.full(k, 1.0 / k)
        with np.errstate(all="ignore"):
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", mf.NonUniqueMeanWarning)
                Shat = combine_window(Us, w[None], combine="projector")[0]
        lhs = float(mf.dist_proj(Shat, Ustar))
        rhs = 2.0 * float(w @ mf.dist_proj(Us, Ustar))
        assert lhs <= rhs * (1 + 1e-12) + 1e-14
        if rhs > 0:
            ratios.append(lhs / rhs)
        informative += rhs < math.sqrt(min(r, n - r))  # below the diameter
    assert informative > 200  # the bound says something on most instances
    assert max(ratios) > 0.25  # and is not loose by orders of magnitude


def test_projector_bound_constant_exceeds_one():
    # Lines in R^2: U* at angle 0 with weight 1/2 + delta, U_2 at angle pi/2 - eps.
    # The mean jumps towards pi/4: dist / sum_j w_j d_j -> sqrt(2), so no
    # constant below sqrt(2) can replace the 2 of the bound.
    eps, delta = 1e-3, 1e-5
    line = lambda a: np.array([[np.cos(a)], [np.sin(a)]])  # noqa: E731
    Us = np.stack([line(0.0), line(np.pi / 2 - eps)])
    w = np.array([0.5 + delta, 0.5 - delta])
    Shat = combine_window(Us, w[None], combine="projector")[0]
    lhs = float(mf.dist_proj(Shat, Us[0]))
    mean_dist = float(w @ mf.dist_proj(Us, Us[0]))
    assert lhs / mean_dist > 1.3
    assert lhs <= 2 * mean_dist


# -------------------------------------------------------------------------- S12: noise reduction
@pytest.mark.parametrize("k", [1, 4, 16])
def test_noise_reduction_monte_carlo(k):
    # E dist_proj(Shat, U*)^2 = sigma^2 r (n - r) / k to first order. 400 seeded
    # trials: the standard error of the mean ratio is sqrt(2 / (r (n - r)) / 400)
    # ~ 1.5%; the tolerance 8% is about 5 standard errors, and the second-order
    # terms are O(sigma^2 n) ~ 1e-5 relative.
    rng = np.random.default_rng(13)
    n, r, sigma, M = 10, 3, 1e-3, 400
    Ustar = mf.random_point(n, r, size=(M,), rng=rng)
    base = np.broadcast_to(Ustar[:, None], (M, k, n, r))
    O = mf.exp(base, mf.random_tangent(base, rng=rng, scale=sigma))
    pred = sigma**2 * r * (n - r) / k
    uniform = mf.mean_proj(O)  # uniform weights, the proposition's setting
    assert abs(np.mean(mf.dist_proj(uniform, Ustar) ** 2) / pred - 1) < 0.08
    assert predicted_msd(k, sigma, 0.0, n, r) == pytest.approx(pred, rel=1e-15)
    # The SSR operators themselves (weights uniform up to O(sigma^2)):
    proj = np.stack([ssr(o, "projection", combine="projector").current for o in O[:200]])
    dot = np.stack([ssr(o, "dot", retraction="polar").current for o in O[:200]])
    for est in (proj, dot):
        assert abs(np.mean(mf.dist_proj(est, Ustar[:200]) ** 2) / pred - 1) < 0.12


# ------------------------------------------------------------------------------- S13: lag and k*
# ------------------------------------------------------------- S14: the corrected feed
@pytest.mark.parametrize("k", [2, 3, 5, 8])
def test_corrected_feed_lag_and_variance(k):
    # Uniform weights exactly: softmax with a huge temperature (all logits ~ 0).
    def uniform(feed):
        return SSR(window=k, affinity="softmax", temperature=1e300, feed=feed)

    # (a) Lag on a ramp: (k - 1) / 2 frames raw, k (k - 1) / 2 corrected.
    d, c0 = np.array([1.0, -2.0, 0.5]), np.array([3.0, 1.0, 2.0])
    for feed, lag in (("raw", (k - 1) / 2), ("corrected", k * (k - 1) / 2)):
        reg = uniform(feed)
        T = 60 * k * k  # the recursive filter forgets its start geometrically
        for t in range(T):
            y = reg.step(c0 + t * d)
        np.testing.assert_allclose((c0 + (T - 1) * d - y) / d, lag, rtol=1e-6)
    # (b) Noise: variance factor 1/k raw, 2/(k (k + 1)) corrected, measured on
    # 20000 i.i.d. N(0, 1) coordinates after a burn-in of 4 k^2 steps (standard
    # error of the variance ~1%; the warm-up transient is below 1e-6 relative).
    rng = np.random.default_rng(20 + k)
    for feed, factor in (("raw", 1 / k), ("corrected", 2 / (k * (k + 1)))):
        reg = uniform(feed)
        for _ in range(4 * k * k):
            y = reg.step(rng.standard_normal(20_000))
        assert np.var(y) / factor == pytest.approx(1.0, abs=0.05)


# -------------------------------------------------------------------------- S14: degenerate rows
def test_lsr_exclude_self_row_without_source_falls_back_to_identity():
    x = np.array([1.0, 2.0, 3.0])
    C, info = affinity(x[None], "lsr", exclude_self=True, return_info=True)
    np.testing.assert_array_equal(C, [[1.0]])
    assert info.n_degenerate == 1
    res = ssr(np.eye(2), "lsr", exclude_self=True)  # orthogonal states: no source
    np.testing.assert_array_equal(res.window, np.eye(2))
    assert res.info.n_degenerate == 2
    reg = SSR(window=3, affinity="lsr", exclude_self=True, feed="raw")
    np.testing.assert_array_equal(reg.step(x), x)  # the first state is not zeroed
    assert reg.n_degenerate == 1


def test_degenerate_rows_fall_back_to_identity():
    # All-zero states, anti-correlated states ("dot" row sum <= 0), exclude_self
    # on a window of one: identity rows, counted, never NaN.
    zero = np.zeros((3, 4))
    C, info = affinity(zero, "dot", return_info=True)
    np.testing.assert_array_equal(C, np.eye(3))
    assert info.n_degenerate == 3 and info.degenerate.all()
    for kind in ("cosine", "softmax"):
        C = affinity(zero, kind)
        assert np.all(np.isfinite(C))
    x = np.array([1.0, 2.0])
    C, info = affinity(np.stack([x, -x]), "dot", return_info=True)  # rows sum to 0
    np.testing.assert_array_equal(C, np.eye(2))
    assert info.n_degenerate == 2
    for kind in ROW_STOCHASTIC:
        C, info = affinity(x[None], kind, exclude_self=True, return_info=True)
        np.testing.assert_array_equal(C, [[1.0]])
        assert info.n_degenerate == 1
    C, info = affinity(np.zeros((2, 3)), "softmax", return_info=True)
    assert info.temperature == 1.0  # tau falls back to 1 for an all-zero window
    C, info = affinity(np.zeros((2, 3)), "lsr", return_info=True)  # lam = ridge: C = 0
    np.testing.assert_array_equal(C, np.zeros((2, 2)))
    assert info.n_degenerate == 0
    with pytest.warns(UserWarning, match=r"exclude_self=True and feed='corrected'"):
        reg = SSR(window=3, exclude_self=True)
    y = reg.step(x)
    np.testing.assert_array_equal(y, x)
    assert reg.n_degenerate == 1
    reg.step(-x)
    assert reg.n_degenerate == 2  # row [<-x, x>, 0]: sum -5 <= 0, identity row
    assert np.all(np.isfinite(reg.step(np.zeros(2))))


# ------------------------------------------------------------------------- options and precision
def test_softmax_default_temperature_keeps_logits_order_one():
    rng = np.random.default_rng(15)
    # LayerNorm-like token states (norm^2 = D per token), 256 x 256 for speed;
    # <S, S> ~ N D like CUT3R's 768 x 768.
    base = rng.standard_normal((256, 256))
    S = np.stack([base + 0.5 * rng.standard_normal((256, 256)) for _ in range(4)])
    S = (S - S.mean(-1, keepdims=True)) / S.std(-1, keepdims=True)
    G = S.reshape(4, -1) @ S.reshape(4, -1).T
    C, info = affinity(S, "softmax", return_info=True)
    assert info.temperature == pytest.approx(np.mean(np.diag(G)), rel=1e-12)
    assert C.max() < 0.5  # O(1) logits: several states contribute
    assert affinity(S, "softmax", temperature=1.0).max() > 1 - 1e-12  # raw logits: one-hot
    Ct, info_t = affinity(S, "softmax", granularity="token", return_info=True)
    assert Ct.shape == (256, 4, 4) and np.shape(info_t.temperature) == (256,)
    np.testing.assert_allclose(info_t.temperature, 256.0, rtol=1e-12)


def test_inputs_not_mutated_and_outputs_not_aliased():
    rng = np.random.default_rng(16)
    S = rng.standard_normal((4, 3, 3)) + 1.0
    S0 = S.copy()
    for kind in ("dot", "softmax", "cosine", "lsr"):
        affinity(S, kind)
        ssr(S, kind)
    np.testing.assert_array_equal(S, S0)
    for reg in (SSR(window=3), SSR(window=3, feed="raw"), FuseAlpha(0.5), Identity()):
        outs = []
        for s in S:
            y = reg.step(s)
            assert not np.shares_memory(y, s)
            outs.append(y.copy())
            y[...] = 1e6  # the caller may overwrite the result
        np.testing.assert_array_equal(S, S0)
        reg.reset()
        for s, o in zip(S, outs, strict=True):
            np.testing.assert_array_equal(reg.step(s), o)


def test_memory_independent_of_length_and_reset():
    reg = SSR(window=4)
    rng = np.random.default_rng(17)
    for _ in range(10):
        reg.step(rng.standard_normal(5))
    nbytes = reg._buf.nbytes + reg._gram.nbytes
    for _ in range(1000):
        reg.step(rng.standard_normal(5))
    assert reg._buf.nbytes + reg._gram.nbytes == nbytes
    reg.reset()
    assert reg.last_weights is None and reg.n_degenerate == 0
    y = reg.step(np.ones(7))  # a new shape is fine after reset
    np.testing.assert_array_equal(y, np.ones(7))


def test_repr_round_trips():
    for reg in (SSR(window=3, affinity="softmax", temperature=2.0, feed="raw"),
                FuseAlpha(0.25, feed="raw")):
        again = eval(repr(reg), {"SSR": SSR, "FuseAlpha": FuseAlpha})
        assert repr(again) == repr(reg)
    assert repr(SSR()).startswith("SSR(window=8, affinity='dot', combine='linear'")


def test_identity_regularizer():
    reg = Identity()
    x = np.arange(6.0).reshape(2, 3)
    y = reg.step(x)
    np.testing.assert_array_equal(y, x)
    assert y is not x
    np.testing.assert_array_equal(reg.last_weights, [1.0])
    assert reg.step(x.astype(np.float32)).dtype == np.float64  # dtype of the first state


# ------------------------------------------------------------------------------------- bad input
def test_bad_options():
    with pytest.raises(ValueError, match=r"window: expected an int >= 1, got 0"):
        SSR(window=0)
    with pytest.raises(TypeError, match=r"window: expected an int >= 1"):
        SSR(window=2.5)
    for alpha in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match=r"alpha: expected a finite number in \[0, 1\]"):
            FuseAlpha(alpha)
    msg = r"kind: expected one of 'dot', 'softmax', 'cosine', 'projection', 'lsr', got 'l2'"
    with pytest.raises(ValueError, match=msg):
        affinity(np.ones((2, 3)), "l2")
    with pytest.raises(ValueError, match=r"affinity: expected one of 'dot', 'softmax'"):
        SSR(affinity="l2")
    for tau in (0.0, -1.0, float("inf")):
        with pytest.raises(ValueError, match=r"temperature: expected a finite number > 0"):
            affinity(np.ones((2, 3)), "softmax", temperature=tau)
        with pytest.raises(ValueError, match=r"temperature: expected a finite number > 0"):
            SSR(affinity="softmax", temperature=tau)
    with pytest.raises(ValueError, match=r"ridge: expected a finite number > 0, got 0"):
        affinity(np.ones((2, 3)), "lsr", ridge=0)
    with pytest.raises(ValueError, match=r"combine: expected one of 'linear', 'projector', got"):
        SSR(combine="mean")
    with pytest.raises(ValueError, match=r"feed: expected one of 'corrected', 'raw', got"):
        SSR(feed="both")
    with pytest.raises(ValueError, match=r"retraction: expected one of None, 'polar', 'qr', got"):
        ssr(np.ones((2, 3, 1)), retraction="svd")
    with pytest.raises(ValueError, match=r"granularity: expected one of 'state', 'token', got"):
        affinity(np.ones((2, 3)), granularity="pixel")
    with pytest.raises(ValueError, match=r"granularity: 'token' supports only"):
        SSR(granularity="token", combine="projector")
    with pytest.raises(ValueError, match=r"retraction: affinity='projection' with combine="):
        SSR(affinity="projection", combine="linear")
    with pytest.raises(ValueError, match=r"S: expected a window of shape \(k, \*state_shape\)"):
        affinity(np.ones(3))
    with pytest.raises(ValueError, match=r"S: expected finite entries, got NaN or Inf"):
        affinity(np.array([[1.0, np.nan]]))
    with pytest.raises(TypeError, match=r"S: expected a real numeric array, got dtype complex"):
        affinity(np.ones((2, 2), dtype=complex))
    with pytest.raises(ValueError, match=r"S: expected orthonormal columns"):
        affinity(2 * np.ones((2, 3, 1)), "projection")
    with pytest.raises(ValueError, match=r"S: granularity='token' expects a window of token"):
        affinity(np.ones((2, 3)), granularity="token")


def test_negative_weights_with_projector_rejected():
    rng = np.random.default_rng(18)
    S, _ = _near_bases(rng, 3, 5, 2)
    with pytest.raises(ValueError, match=r"weights: combine='projector' needs non-negative"):
        combine_window(S, [[0.5, -0.2, 0.7]], combine="projector")
    T = S.copy()
    T[0] = -S[0]  # tr(U_0^T U_j) < 0: the "dot" row has a negative weight
    with pytest.raises(ValueError, match=r"weights: combine='projector' needs non-negative"):
        ssr(T, "dot", combine="projector")


def _rejecting_cases():
    rng = np.random.default_rng(19)
    good = rng.standard_normal((3, 4)) + 1.0
    S, _ = _near_bases(rng, 4, 5, 2)
    c, s = np.cos(1.75), np.sin(1.75)
    # tr(U_j^T U_3 R) ~ 2 cos(1.75) < 0 with the buffered bases, 2 with itself:
    # a "dot" row with negative weights and a positive sum.
    neg = S[3] @ np.array([[c, -s], [s, c]])
    cases = []
    for make in (lambda: SSR(window=3), lambda: SSR(window=3, feed="raw"),
                 lambda: SSR(window=3, affinity="softmax", granularity="token"),
                 lambda: FuseAlpha(0.5), lambda: Identity()):
        for bad, match in ((np.ones((4, 3)), r"state: expected shape \(3, 4\)"),
                           (np.full((3, 4), np.nan), r"state: expected finite entries"),
                           (np.full((3, 4), np.inf), r"state: expected finite entries")):
            cases.append((make, [good, good + 1, good + 2, good], bad, match))
        if isinstance(make(), SSR):  # FuseAlpha and Identity form no inner products
            cases.append((make, [good, good + 1, good + 2, good], np.full((3, 4), 1e200),
                          r"state: the squared norm overflows"))
    # A "dot" row with mixed signs: the window holds y = -0.99 x, so the row of x
    # is about [-99, 100] and the correction 198 x is finite while its squared
    # norm (4e4 <x, x>, <x, x> = 1e305) overflows. Rejected after x took the
    # oldest state's slot, which must come back.
    x_big = np.full((3, 4), np.sqrt(1e305 / 12))
    cases.append((lambda: SSR(window=2), [-0.99 * x_big] * 4, x_big,
                  r"state: the correction's squared norm overflows"))
    proj = lambda: SSR(window=3, affinity="dot", combine="projector", feed="raw")  # noqa: E731
    cases.append((proj, list(S[:3]), neg, r"weights: combine='projector' needs non-negative"))
    cases.append((lambda: SSR(window=3, affinity="projection", combine="projector"),
                  list(S[:3]), 2 * S[3],
                  r"state: expected orthonormal columns"))
    return cases


def _rejecting_params() -> list[tuple[int, int]]:
    # A first state of any shape is valid and a window of one has weight [1], so the
    # shape and negative-weight cases need at least one buffered state.
    out = []
    for case, (_, _, _, match) in enumerate(_rejecting_cases()):
        for prefix in (0, 1, 2, 4):
            # A window of one has nothing to overflow with.
            if prefix == 0 and ("expected shape" in match or "non-negative" in match
                                or "correction's" in match):
                continue
            out.append((case, prefix))
    return out


@pytest.mark.parametrize(("case", "prefix"), _rejecting_params())
def test_rejected_step_leaves_state_unchanged(case, prefix):
    make, history, bad, match = _rejecting_cases()[case]
    reg = make()
    for s in history[:prefix]:
        reg.step(s)
    snap = _snapshot(reg)
    with pytest.raises(ValueError, match=match):
        reg.step(bad)
    _assert_unchanged(reg, snap)
    # ... and the stream goes on as if the bad state had never come.
    twin = make()
    for s in history[:prefix]:
        twin.step(s)
    for s in history[prefix:]:
        np.testing.assert_array_equal(reg.step(s), twin.step(s))


def test_an_overflowing_combination_restores_the_slot(monkeypatch):
    # The linear path writes x into its slot before combining; a correction that is not
    # finite (mixed-sign weights) rejects the step, and step puts the old slot back.
    x_big = np.full((3, 4), 1e10)
    reg, twin = SSR(window=2), SSR(window=2)
    for r in (reg, twin):
        r.step(-0.99 * x_big)
        r.step(-0.99 * x_big)
    snap = _snapshot(reg)
    monkeypatch.setattr(reg, "_linear", lambda c_phys, m: np.full((3, 4), np.inf))
    with pytest.raises(ValueError, match=r"state: the correction overflows"):
        reg.step(x_big)
    monkeypatch.undo()
    _assert_unchanged(reg, snap)
    np.testing.assert_array_equal(reg.step(x_big), twin.step(x_big))
    assert twin.last_weights.min() < 0  # mixed signs: the path that keeps a backup


# ------------------------------------------------------------------- the house (issue: seams)
def test_theory_moved_with_a_deprecation_warning():
    from grassmann_ssr import theory

    for name in ("optimal_window", "predicted_msd"):
        with pytest.warns(DeprecationWarning, match=rf"selfexpr.{name} moved to "
                                                     rf"grassmann_ssr.theory.{name}"):
            old = getattr(__import__("grassmann_ssr.selfexpr", fromlist=[name]), name)
        assert old is getattr(theory, name)
    with pytest.raises(AttributeError, match="has no attribute 'nothing'"):
        __import__("grassmann_ssr.selfexpr", fromlist=["x"]).nothing  # noqa: B018


def test_options_after_the_window_are_keyword_only():
    with pytest.raises(TypeError, match="positional"):
        SSR(8, "dot")  # type: ignore[misc]
    with pytest.raises(TypeError, match="positional"):
        FuseAlpha(0.5, "raw")  # type: ignore[misc]
    assert SSR(4).window == 4


def test_every_regularizer_offers_the_streaming_protocol():
    from grassmann_ssr.selfexpr import StreamingRegularizer

    for reg in (SSR(), FuseAlpha(0.5), Identity()):
        assert isinstance(reg, StreamingRegularizer)
        assert reg.n_degenerate == 0 and reg.last_weights is None
    assert not isinstance(object(), StreamingRegularizer)


def test_projector_rejects_a_row_without_weight():
    rng = np.random.default_rng(5)
    U, _ = _near_bases(rng, 3, 6, 2)
    with pytest.raises(ValueError, match=r"weights: combine='projector' needs a positive weight"):
        combine_window(U, [[0.0, 0.0, 0.0]], combine="projector")


def test_a_rejected_first_step_leaves_no_buffer():
    reg = SSR(window=3)
    with pytest.raises(ValueError, match="expected finite entries"):
        reg.step(np.array([1.0, np.nan]))
    assert reg.window_states().shape == (0,) and reg.gram().shape == (0, 0)
    # ... so a stream of another shape may start right away.
    np.testing.assert_array_equal(reg.step(np.ones(3)), np.ones(3))


# ------------------------------------------- boundaries and messages found by a mutation run
# docs/mutation.md: behaviour the tests above left open (the softmax at large logits, the
# overflow fallback, "lsr" rows without a source among rows with one, the retractions' rank
# tests at their bound and at any scale, every message of combine_window).


def _softmax_oracle(G, tau, exclude_self=False):
    """Row softmax of G / tau by scipy (its own max shift), diagonal excluded if asked."""
    from scipy.special import softmax

    logits = G / tau
    if exclude_self:
        logits = np.where(np.eye(G.shape[-1], dtype=bool), -np.inf, logits)
    return softmax(logits, axis=-1)


@pytest.mark.parametrize("exclude_self", [False, True])
def test_softmax_with_logits_far_beyond_the_exponent_range(exclude_self):
    # States of very different norms: the logits of one window span ~1e4, far beyond
    # exp's range (~709), so each row must be shifted by its own max (a shared shift
    # underflows the small rows to 0; none overflows the large ones to inf).
    S = np.array([[100.0, 0.0], [1.0, 2.0], [3.0, 1.0], [99.0, 1.0]])
    G = S @ S.T
    for tau in (1.0, 7.5):
        C, info = affinity(S, "softmax", temperature=tau, exclude_self=exclude_self,
                           return_info=True)
        np.testing.assert_allclose(C, _softmax_oracle(G, tau, exclude_self), rtol=1e-12,
                                   atol=1e-300)
        assert info.n_degenerate == 0 and info.temperature == tau
    # Per token, a given temperature is reported for every token.
    T = np.stack([S, S[::-1]], axis=1)  # (k, N=2, D=2)
    C, info = affinity(T, "softmax", temperature=2.0, granularity="token", return_info=True)
    np.testing.assert_array_equal(info.temperature, [2.0, 2.0])
    np.testing.assert_allclose(C[0], _softmax_oracle(G, 2.0), rtol=1e-12, atol=1e-300)


def test_softmax_default_temperature_is_the_mean_squared_norm():
    rng = np.random.default_rng(40)
    S = rng.standard_normal((5, 3)) + 1.0
    G = S @ S.T
    tau = float(np.mean(np.diag(G)))
    C, info = affinity(S, "softmax", return_info=True)
    assert info.temperature == pytest.approx(tau, rel=1e-15)
    np.testing.assert_allclose(C, _softmax_oracle(G, tau), rtol=1e-13)


def test_overflowing_inner_products_pass_every_state_through():
    # A finite window whose inner products overflow: no weight can be trusted, every row
    # is the identity row and counted as degenerate, for every kind.
    S = np.full((3, 4), 1e200)
    with np.errstate(over="ignore"):
        for kind in FLAT_KINDS:
            C, info = affinity(S, kind, return_info=True)
            np.testing.assert_array_equal(C, np.eye(3))
            assert info.degenerate.tolist() == [True] * 3 and info.n_degenerate == 3
            assert info.temperature is None
            np.testing.assert_array_equal(ssr(S, kind).window, S)
        C = affinity(S.reshape(3, 2, 2), "dot", granularity="token")
        np.testing.assert_array_equal(C, np.broadcast_to(np.eye(3), (2, 3, 3)))


def test_lsr_exclude_self_falls_back_only_on_rows_without_a_source():
    # x and y are correlated, z is orthogonal to both: z has no source (its row is 0 and
    # falls back to e_z), while x and y reconstruct each other as ridge regression says.
    x, y, z = np.array([1.0, 1.0, 0.0]), np.array([1.0, 0.5, 0.0]), np.array([0.0, 0.0, 2.0])
    S = np.stack([x, y, z])
    ridge = 0.1
    C, info = affinity(S, "lsr", exclude_self=True, ridge=ridge, return_info=True)
    assert info.degenerate.tolist() == [False, False, True] and info.n_degenerate == 1
    np.testing.assert_array_equal(C[2], [0.0, 0.0, 1.0])
    lam = ridge * np.mean(np.sum(S * S, axis=1))
    for i, j in ((0, 1), (1, 0)):  # one source: c = <S_i, S_j> / (|S_j|^2 + lam)
        assert C[i, j] == pytest.approx(S[i] @ S[j] / (S[j] @ S[j] + lam), rel=1e-13)
        assert C[i, i] == 0.0 and C[i, 2] == pytest.approx(0.0, abs=1e-15)
    np.testing.assert_allclose(ssr(S, "lsr", exclude_self=True, ridge=ridge).window[2], z,
                               rtol=0, atol=0)


def test_cosine_with_an_all_zero_state():
    # A zero state has no direction: its own row falls back to the identity row, and it
    # gets weight 0 in every other row (not NaN).
    x, y = np.array([3.0, 4.0]), np.array([1.0, 0.0])
    S = np.stack([x, np.zeros(2), y])
    C, info = affinity(S, "cosine", return_info=True)
    assert info.degenerate.tolist() == [False, True, False]
    cos = 0.6  # <x, y> / (|x| |y|)
    np.testing.assert_allclose(C, [[1 / (1 + cos), 0.0, cos / (1 + cos)], [0.0, 1.0, 0.0],
                                   [cos / (1 + cos), 0.0, 1 / (1 + cos)]], rtol=1e-15)


def test_combine_window_messages_name_the_argument():
    rng = np.random.default_rng(42)
    S, _ = _near_bases(rng, 3, 5, 2)
    for call, want in [
        (lambda: combine_window(S, np.ones((2, 2))),
         "C: expected shape (m, 3) or (N, m, 3), got (2, 2)"),
        (lambda: combine_window(S, np.ones(3)), "C: expected shape (m, 3) or (N, m, 3), got (3,)"),
        (lambda: combine_window(S, np.ones((1, 1, 1, 3))),
         "C: expected shape (m, 3) or (N, m, 3), got (1, 1, 1, 3)"),
        (lambda: combine_window(S, [[np.nan, 1.0, 1.0]]),
         "C: expected finite weights, got NaN or Inf"),
        (lambda: combine_window(S, np.ones((4, 2, 3)), combine="projector"),
         "C: per-token weights (N, m, k) support only combine='linear' without retraction"),
        (lambda: combine_window(S, np.ones((4, 2, 3)), retraction="qr"),
         "C: per-token weights (N, m, k) support only combine='linear' without retraction"),
        (lambda: combine_window(np.ones((3, 2, 5)), np.ones((1, 3)), retraction="qr"),
         "retraction: expected a window of bases (k, n, r) with n >= r, got (3, 2, 5)"),
        (lambda: combine_window(np.ones((3, 4)), np.ones((1, 3)), retraction="polar"),
         "retraction: expected a window of bases (k, n, r) with n >= r, got (3, 4)"),
        (lambda: combine_window(S, np.ones((1, 3)), combine="projector", retraction="qr"),
         "retraction: combine='projector' takes none, got 'qr'"),
        (lambda: combine_window(np.ones((3, 4)), np.ones((1, 3)), combine="projector"),
         "S: combine='projector' expects a window of bases (k, n, r), got (3, 4)"),
        (lambda: combine_window(np.ones((3, 5, 2)), np.ones((4, 1, 3))),
         "C: per-token weights (4, 1, 3) need token states (k, 4, D), got (3, 5, 2)"),
        (lambda: combine_window(np.ones((3, 10)), np.ones((4, 1, 3))),
         "C: per-token weights (4, 1, 3) need token states (k, 4, D), got (3, 10)"),
        (lambda: combine_window(np.ones(3), [[1.0]]),
         "S: expected a window of shape (k, *state_shape) with k >= 1 and non-empty states, "
         "got (3,)"),
        (lambda: combine_window(np.stack([S[0], -S[0]]), [[0.5, 0.5]], retraction="qr"),
         "retraction='qr': the combination is rank deficient (A: expected full column rank "
         "2, got numerically rank-deficient columns)"),
        (lambda: combine_window(np.stack([S[0], -S[0]]), [[0.5, 0.5]], retraction="polar"),
         "retraction='polar': the combination is rank deficient (smallest singular value 0)"),
    ]:
        assert _message(call) == (ValueError, want)
    exc, msg = _message(lambda: combine_window(S, [[-0.25, 0.5, 0.75]], combine="projector"))
    assert exc is ValueError
    assert msg.startswith("weights: combine='projector' needs non-negative weights (a "
                          "weighted extrinsic mean), got min -0.25; use a non-negative")


def test_combine_window_square_bases_and_partial_rows():
    # n == r is a (trivial) basis: retractions accept it, and the polar factor of an
    # orthogonal combination is orthogonal.
    rng = np.random.default_rng(43)
    Q = np.stack([haar_orthogonal(3, rng) for _ in range(2)])
    out = combine_window(Q, [[0.5, 0.5]], retraction="polar")[0]
    np.testing.assert_allclose(out.T @ out, np.eye(3), atol=1e-14)
    # m < k rows with "projector": row i is the mean expressed closest to state k - m + i.
    S, _ = _near_bases(rng, 4, 6, 2, scale=0.05)
    W = np.array([[0.1, 0.2, 0.3, 0.4], [0.4, 0.3, 0.2, 0.1]])
    out = combine_window(S, W, combine="projector")
    for i in range(2):
        mean = mf.mean_proj(S, W[i])
        np.testing.assert_allclose(out[i], mf.align(mean, S[2 + i]), atol=1e-13)


@pytest.mark.parametrize("retraction", ["polar", "qr"])
def test_retractions_are_scale_invariant_and_their_rank_test_is_relative(retraction):
    # The retracted basis of c X is that of X for every c > 0: both rank tests compare the
    # smallest singular value or pivot with max(n, r) eps (n eps) times the largest.
    rng = np.random.default_rng(44)
    S, _ = _near_bases(rng, 2, 6, 3)
    ref = combine_window(S, [[0.5, 0.5]], retraction=retraction)
    for c in (1e-30, 1e30):
        np.testing.assert_allclose(combine_window(S, [[0.5 * c, 0.5 * c]],
                                                  retraction=retraction), ref, atol=1e-14)
    if retraction == "polar":
        # The bound: singular values (1, t) with t = max(n, r) eps are rank deficient, the
        # next double above is not (the SVD of these columns is exact).
        for n in (3, 5):
            X = np.zeros((1, n, 2))
            X[0, 0, 0], X[0, 1, 1] = 1.0, n * np.finfo(np.float64).eps
            with pytest.raises(ValueError, match=r"^retraction='polar': the combination is "):
                combine_window(X, [[1.0]], retraction="polar")
            X[0, 1, 1] = np.nextafter(X[0, 1, 1], 1.0)
            np.testing.assert_array_equal(combine_window(X, [[1.0]], retraction="polar")[0],
                                          np.eye(n)[:, :2])


def test_streaming_messages_name_the_argument():
    warn = pytest.warns(UserWarning, match="exclude_self=True")
    for call, exc, want in [
        (lambda: SSR().step(3.0), ValueError, "state: expected a non-empty array, got shape ()"),
        (lambda: Identity().step(np.ones(0)), ValueError,
         "state: expected a non-empty array, got shape (0,)"),
        (lambda: SSR(granularity="token").step(np.ones(3)), ValueError,
         "state: granularity='token' expects a token state (N, D), got (3,)"),
        (lambda: SSR(retraction="qr").step(np.ones((2, 5))), ValueError,
         "state: expected a basis (n, r) with n >= r, got (2, 5)"),
        (lambda: SSR(affinity="projection", combine="projector").step(np.ones(5)), ValueError,
         "state: expected a basis (n, r) with n >= r, got (5,)"),
        (lambda: FuseAlpha(0.5, retraction="qr").step(np.ones((2, 5))), ValueError,
         "state: a retraction expects a basis (n, r) with n >= r, got (2, 5)"),
        (lambda: SSR(granularity="token", affinity="projection"), ValueError,
         "granularity: 'token' supports only combine='linear' without retraction and the "
         "affinities 'dot', 'softmax', 'cosine', 'lsr'"),
        (lambda: SSR(granularity="token", retraction="qr"), ValueError,
         "granularity: 'token' supports only combine='linear' without retraction and the "
         "affinities 'dot', 'softmax', 'cosine', 'lsr'"),
        (lambda: SSR(combine="projector", retraction="polar"), ValueError,
         "retraction: combine='projector' takes none, got 'polar'"),
        (lambda: SSR(affinity="projection", combine="linear"), ValueError,
         "retraction: affinity='projection' with combine='linear' and feed='corrected' needs "
         "'polar' or 'qr' so that the window holds bases, got None"),
        (lambda: SSR(exclude_self=1), TypeError, "exclude_self: expected a bool, got int"),
        (lambda: affinity(np.ones((2, 3)), exclude_self="yes"), TypeError,
         "exclude_self: expected a bool, got str"),
        (lambda: affinity(np.ones((2, 3, 1)), "projection", granularity="token"), ValueError,
         "granularity: kind='projection' supports only 'state', got 'token'"),
        (lambda: affinity(np.ones((2, 3)), "projection"), ValueError,
         "S: kind='projection' expects a window of bases (k, n, r), got (2, 3)"),
        (lambda: affinity(np.ones((2, 3)), "lsr", ridge=-1.0), ValueError,
         "ridge: expected a finite number > 0, got -1.0"),
        (lambda: SSR(affinity="lsr", ridge=0.0), ValueError,
         "ridge: expected a finite number > 0, got 0.0"),
    ]:
        assert _message(call) == (exc, want)
    reg = SSR(window=2)
    reg.step(np.ones(3))
    assert _message(lambda: reg.step(np.ones(4))) == (
        ValueError, "state: expected shape (3,) (the shape of the buffered states), got (4,); "
                    "call reset() to start a sequence of another shape")
    with warn:
        SSR(exclude_self=True)


def test_streaming_output_dtypes():
    # float32 stays float32 (buffers and result); every other dtype is float64.
    for dtype, want in ((np.float32, np.float32), (np.float16, np.float64),
                        (np.int64, np.float64), (np.float64, np.float64)):
        for reg in (SSR(window=3), SSR(window=3, granularity="token"), FuseAlpha(0.5),
                    Identity()):
            for _ in range(3):
                y = reg.step(np.arange(1, 7).reshape(2, 3).astype(dtype))
            assert y.dtype == want, (type(reg).__name__, dtype)
        assert reg.step(np.ones((2, 3))).dtype == want  # the first state's dtype is kept


@pytest.mark.parametrize("granularity", ["state", "token"])
@pytest.mark.parametrize("feed", ["raw", "corrected"])
@pytest.mark.parametrize("kind", ["dot", "softmax", "cosine"])
def test_streaming_step_allocates_nothing_of_the_states_size_but_its_result(
    granularity, feed, kind
):
    # docs/ssr.md "Cost": at steady state a step with convex weights makes no
    # temporary of the state's size (no copy on admission, no norm or mask
    # temporaries); the one state-sized allocation is the returned state. The
    # (N, k, k) Gram blocks of token granularity are 2 % of a state here.
    import tracemalloc

    rng = np.random.default_rng(7)
    base = rng.standard_normal((16, 4096)).astype(np.float32)
    states = [base + np.float32(0.1) * rng.standard_normal(base.shape, dtype=np.float32)
              for _ in range(12)]
    reg = SSR(window=4, affinity=kind, feed=feed, granularity=granularity)
    for s in states[:6]:
        reg.step(s)
    tracemalloc.start()
    try:
        start = tracemalloc.get_traced_memory()[0]
        out = reg.step(states[6])
        peak = tracemalloc.get_traced_memory()[1] - start
    finally:
        tracemalloc.stop()
    assert np.all(reg.last_weights >= 0)  # the convex path is what is measured
    assert out.nbytes <= peak < 1.1 * out.nbytes, peak / out.nbytes


def test_rejected_states_messages_and_fuse_alpha_keeps_no_alias():
    nan = np.array([1.0, np.nan])
    for reg in (SSR(window=2), FuseAlpha(0.5), Identity()):
        assert _message(lambda reg=reg: reg.step(nan)) == (
            ValueError, "state: expected finite entries, got NaN or Inf (step rejected)")
    assert _message(lambda: SSR(window=2).step(np.full(3, 1e200))) == (
        ValueError, "state: the squared norm overflows the floating-point range (step rejected)")
    # feed="raw" keeps the raw state: a copy, so a caller reusing its buffer changes nothing.
    a, b = np.array([4.0, 0.0]), np.array([0.0, 8.0])
    f = FuseAlpha(0.25, feed="raw")
    f.step(a)
    a[...] = 1e6
    np.testing.assert_array_equal(f.step(b), [3.0, 2.0])
    # A square basis (n == r) is a basis: the retraction takes it.
    rng = np.random.default_rng(45)
    g = FuseAlpha(0.5, retraction="polar")
    Q = haar_orthogonal(3, rng)
    g.step(Q)
    c, s = np.cos(0.3), np.sin(0.3)
    y = g.step(Q @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(y.T @ y, np.eye(3), atol=1e-14)
    # reset() releases the buffers: the inspection methods see an empty regularizer.
    reg = SSR(window=3)
    reg.step(np.ones(2))
    reg.reset()
    assert reg.gram().shape == (0, 0) and reg.window_states().shape == (0,)


def test_moved_laws_warning_text():
    with pytest.warns(DeprecationWarning) as rec:
        __import__("grassmann_ssr.selfexpr", fromlist=["optimal_window"]).optimal_window  # noqa: B018
    assert str(rec[0].message) == (
        "grassmann_ssr.selfexpr.optimal_window moved to grassmann_ssr.theory.optimal_window; "
        "the old import path is deprecated and will be removed in version 0.3")


@pytest.mark.parametrize("granularity", ["state", "token"])
def test_inspection_during_the_warm_up(granularity):
    # Before the window fills, gram() and window_states() hold the m states seen so far.
    rng = np.random.default_rng(46)
    reg = SSR(window=5, granularity=granularity, feed="raw")
    X = rng.standard_normal((2, 3, 4)) + 1.0
    for x in X:
        reg.step(x)
    np.testing.assert_array_equal(reg.window_states(), X)
    G = np.einsum("ind,jnd->nij", X, X) if granularity == "token" else np.einsum(
        "ind,jnd->ij", X, X)
    assert reg.gram().shape == G.shape
    np.testing.assert_allclose(reg.gram(), G, rtol=1e-14)


def test_gaps_of_the_partial_run():
    rng = np.random.default_rng(47)
    S, _ = _near_bases(rng, 3, 5, 2)
    assert _message(lambda: combine_window(S, [[-0.25, 0.5, 0.75]], combine="projector")) == (
        ValueError, "weights: combine='projector' needs non-negative weights (a weighted "
                    "extrinsic mean), got min -0.25; use a non-negative affinity such as "
                    "'projection', 'softmax' or 'dot' on positively correlated states")
    zero_row = "weights: combine='projector' needs a positive weight in every row, got a row " \
               "of zeros"
    assert _message(lambda: combine_window(S, [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]],
                                           combine="projector")) == (ValueError, zero_row)
    assert _message(lambda: FuseAlpha(0.5, feed="x")) == (
        ValueError, "feed: expected one of 'corrected', 'raw', got 'x'")
    assert _message(lambda: FuseAlpha(0.5, retraction="svd")) == (
        ValueError, "retraction: expected one of None, 'polar', 'qr', got 'svd'")
    # Rank-one bases: the polar rank test and its message on a single column.
    u = S[0][:, :1]
    assert _message(lambda: combine_window(np.stack([u, -u]), [[0.5, 0.5]], retraction="polar")
                    ) == (ValueError, "retraction='polar': the combination is rank deficient "
                                      "(smallest singular value 0)")
    e = np.eye(3)[:, :2]
    f = e * [1.0, -1.0]  # span(e1, e2) again; the mean of e and f is [e1, 0]
    assert _message(lambda: combine_window(np.stack([e, f]), [[0.5, 0.5]], retraction="polar")
                    ) == (ValueError, "retraction='polar': the combination is rank deficient "
                                      "(smallest singular value 0)")
    # A square basis and a non-finite basis with a streaming retraction.
    Q = haar_orthogonal(3, rng)
    np.testing.assert_allclose(SSR(retraction="polar").step(Q), Q, atol=1e-14)
    assert _message(lambda: SSR(retraction="qr").step(np.full((3, 2), np.nan))) == (
        ValueError, "state: expected finite entries, got NaN or Inf (step rejected)")


def test_a_rejected_overflowing_step_with_distinct_slots(monkeypatch):
    # Mixed-sign weights over distinct buffered states: the rejected step restores exactly
    # the one slot it overwrote, silently (no floating-point warning), with its message.
    import warnings

    x = np.full((3, 4), 1e10)
    reg, twin = SSR(window=3), SSR(window=3)
    for r in (reg, twin):
        r.step(-0.5 * x)
        r.step(0.3 * x)
    snap = _snapshot(reg)
    monkeypatch.setattr(reg, "_linear", lambda c_phys, m: np.full((3, 4), np.inf))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _message(lambda: reg.step(x)) == (
            ValueError, "state: the correction overflows the floating-point range (step "
                        "rejected)")
    monkeypatch.undo()
    _assert_unchanged(reg, snap)
    np.testing.assert_array_equal(reg.step(x), twin.step(x))
    assert twin.last_weights.min() < 0 < twin.last_weights.max()


def test_the_streaming_regularizers_name_a_bad_granularity_and_an_overflowing_correction():
    # Found by the full mutation run of issue 18: SSR's own check of `granularity` (not the
    # affinity function's) and the whole message of a correction whose squared norm
    # overflows.
    assert _message(lambda: SSR(granularity="pixel")) == (
        ValueError, "granularity: expected one of 'state', 'token', got 'pixel'")
    x_big = np.full((3, 4), np.sqrt(1e305 / 12))
    reg = SSR(window=2)
    for _ in range(2):
        reg.step(-0.99 * x_big)
    assert _message(lambda: reg.step(x_big)) == (
        ValueError, "state: the correction's squared norm overflows (step rejected)")


# ------------------------------------------------- gaps the full mutation run of issue 18 found
def test_a_rows_degeneracy_is_its_own_not_the_windows():
    # A tiny state among unit ones: its row's sum is tiny against the window's total mass
    # but not against its own, so its weights are its inner products normalised, not the
    # identity fallback; every row is then exactly G_i / sum(G_i).
    rng = np.random.default_rng(41)
    X = np.abs(rng.standard_normal((3, 5))) + 0.5
    X[2] *= 1e-14
    C, info = affinity(X, "dot", return_info=True)
    G = X @ X.T
    assert not info.degenerate.any() and info.n_degenerate == 0
    np.testing.assert_allclose(C, G / G.sum(axis=1, keepdims=True), rtol=1e-14)


def test_the_degenerate_decision_does_not_depend_on_the_windows_scale():
    # x and -(1 - d) x: the row of x sums to d |x|^2 > 0 (kept: d is far above the 1e-12
    # threshold), the other to -d (1 - d) |x|^2 < 0 (degenerate), at every scale.
    x = np.array([1.0, 2.0, -0.5, 0.25])
    d = 1e-9
    ref_C, ref = affinity(np.stack([x, -(1 - d) * x]), "dot", return_info=True)
    assert ref.degenerate.tolist() == [False, True]
    for a in (1e-6, 1e-3, 1e3, 1e6):
        C, info = affinity(a * np.stack([x, -(1 - d) * x]), "dot", return_info=True)
        assert info.degenerate.tolist() == [False, True], a
        np.testing.assert_allclose(C, ref_C, rtol=1e-6)


def test_lsr_weights_do_not_depend_on_scale_per_window_and_per_token():
    # The ridge is relative to the mean squared norm: of the window (state granularity)
    # and of each token's own window (token granularity), small scales included.
    rng = np.random.default_rng(42)
    S = rng.standard_normal((4, 3, 5))
    for exclude_self in (False, True):
        ref = affinity(S, "lsr", exclude_self=exclude_self)
        for a in (1e-4, 0.5, 1e4):
            np.testing.assert_allclose(affinity(a * S, "lsr", exclude_self=exclude_self),
                                       ref, rtol=1e-9, atol=1e-12)
        tok = affinity(S, "lsr", exclude_self=exclude_self, granularity="token")
        T = S.copy()
        T[:, 1, :] *= 1e-3  # one token's window scaled: its weights stay; others' too
        np.testing.assert_allclose(
            affinity(T, "lsr", exclude_self=exclude_self, granularity="token"), tok,
            rtol=1e-9, atol=1e-12)


def test_overflowing_inner_products_warn_nothing_and_count_every_token_row():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the fallback is documented: no stray warning
        C, info = affinity(np.full((3, 4), 1e200), "dot", return_info=True)
        assert info.n_degenerate == 3
        np.testing.assert_array_equal(C, np.eye(3))
        Ct, it = affinity(np.full((3, 2, 2), 1e200), "dot", granularity="token",
                          return_info=True)
    np.testing.assert_array_equal(Ct, np.broadcast_to(np.eye(3), (2, 3, 3)))
    assert it.degenerate.shape == (2, 3) and it.degenerate.all() and it.n_degenerate == 6


def test_empty_windows_and_states_are_named_and_a_single_entry_is_a_window():
    msg = ("S: expected a window of shape (k, *state_shape) with k >= 1 and non-empty "
           "states, got {}")
    for shape in ((0, 3), (2, 0), (3,)):
        assert _message(lambda sh=shape: affinity(np.ones(sh))) == (
            ValueError, msg.format(shape))
    np.testing.assert_array_equal(affinity(np.ones((1, 1))), [[1.0]])


def test_whole_messages_of_combine_window_and_of_a_state_that_is_not_real():
    assert _message(lambda: combine_window(np.ones((2, 3)), [[0.5, 0.5]], combine="x")) == (
        ValueError, "combine: expected one of 'linear', 'projector', got 'x'")
    kind, message = _message(lambda: combine_window(np.ones((2, 3, 1)), [[0.5, 0.5]],
                                                    combine="projector"))
    assert kind is ValueError and message.startswith("S: expected orthonormal columns")
    assert _message(lambda: SSR().step(np.ones(3, complex))) == (
        TypeError, "state: expected a real numeric array, got dtype complex128")
    assert _message(lambda: SSR(retraction="svd")) == (
        ValueError, "retraction: expected one of None, 'polar', 'qr', got 'svd'")


@pytest.mark.parametrize(("affinity_kind", "combine", "retraction"),
                         [("projection", "linear", "polar"), ("projection", "projector", None),
                          ("dot", "projector", None)])
def test_a_basis_is_required_wherever_the_kernel_or_the_mean_needs_one(
        affinity_kind, combine, retraction):
    # The projection kernel and the projector mean are defined on orthonormal bases only:
    # a state that is not one is rejected at once, whatever the other option.
    rng = np.random.default_rng(43)
    S = mf.random_point(6, 2, size=2, rng=rng)
    reg = SSR(3, affinity=affinity_kind, combine=combine, retraction=retraction)
    reg.step(S[0])
    kind, message = _message(lambda: reg.step(2 * S[1]))
    assert kind is ValueError and message.startswith("state: expected orthonormal columns")


def test_a_given_temperature_streams_the_batch_operators_weights():
    # SSR passes its temperature to the weights: each step's weights are the last row of
    # the batch softmax affinity at that temperature (not the default one).
    rng = np.random.default_rng(44)
    X = rng.standard_normal((6, 3, 4))
    for tau in (0.05, 3.0):
        reg = SSR(4, affinity="softmax", feed="raw", temperature=tau)
        for t in range(6):
            reg.step(X[t])
            win = X[max(0, t - 3): t + 1]
            np.testing.assert_allclose(reg.last_weights,
                                       affinity(win, "softmax", temperature=tau)[-1],
                                       rtol=1e-12, atol=1e-15)
        assert not np.allclose(reg.last_weights, affinity(X[2:6], "softmax")[-1])


def test_the_default_temperature_is_the_mean_squared_norm_at_any_scale():
    rng = np.random.default_rng(45)
    S = rng.standard_normal((4, 3, 5))
    for a in (0.01, 0.3, 10.0):  # below and above 1
        _, info = affinity(a * S, "softmax", return_info=True)
        assert type(info.temperature) is float  # one window, one temperature: a float
        assert info.temperature == pytest.approx(np.mean(np.sum((a * S) ** 2, axis=(1, 2))),
                                                 rel=1e-14)
    _, tok = affinity(S, "softmax", granularity="token", temperature=2.0, return_info=True)
    assert isinstance(tok.temperature, np.ndarray) and tok.temperature.tolist() == [2.0] * 3
    with np.errstate(over="ignore"):
        _, over = affinity(np.full((3, 4), 1e200), "dot", return_info=True)
    assert over.degenerate.dtype == bool


def test_float32_bases_come_back_float32_on_every_bases_path():
    rng = np.random.default_rng(46)
    B = mf.random_point(6, 2, size=4, rng=rng).astype(np.float32)
    for aff, comb, retr in (("projection", "projector", None), ("projection", "linear", "polar"),
                            ("dot", "linear", "qr")):
        for feed in ("raw", "corrected"):
            reg = SSR(3, affinity=aff, combine=comb, retraction=retr, feed=feed)
            assert all(reg.step(b).dtype == np.float32 for b in B), (aff, comb, retr, feed)


def test_a_zero_token_is_counted_once_per_step():
    # Positive tokens have positive "dot" rows; an all-zero token's row is zero, the one
    # degenerate row of every step, and passes through as zero.
    rng = np.random.default_rng(47)
    reg = SSR(3, granularity="token", feed="raw")
    for t in range(5):
        x = np.abs(rng.standard_normal((3, 4))) + 0.5
        x[0] = 0.0
        out = reg.step(x)
        assert reg.n_degenerate == t + 1
        np.testing.assert_array_equal(out[0], 0.0)


def test_overflow_is_rejected_with_its_message_and_no_floating_point_warning():
    import warnings

    for gran in ("state", "token"):
        reg = SSR(3, granularity=gran)
        reg.step(np.ones((3, 4)))
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            with pytest.raises(ValueError, match=r"^state: the squared norm overflows"):
                reg.step(np.full((3, 4), 1e200))
        with warnings.catch_warnings():  # finite inner products whose row sums overflow
            warnings.simplefilter("error")
            C, info = affinity(np.full((3, 1), 1e154), "dot", return_info=True)
        np.testing.assert_array_equal(C, np.eye(3))
        assert info.n_degenerate == 3
