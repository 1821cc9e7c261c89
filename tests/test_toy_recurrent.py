"""Tests of grassmann_ssr.toy_recurrent: convergence, drift, determinism, cost, bad input.

The equations of docs/testbed.md are re-implemented here from scratch (plain
NumPy) and compared with one model step; convergence and noise claims are
checked over several seeds. Streaming regularizers are local stubs that follow
the protocol of CONTRACT.md (reset, step, last_weights), plus one integration
test with grassmann_ssr.selfexpr.SSR.
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grassmann_ssr import manifold as M
from grassmann_ssr.selfexpr import SSR, Identity
from grassmann_ssr.toy_recurrent import (
    MODES,
    PreparedStream,
    RunResult,
    ToyAttention,
    ToyFactorization,
    ToyTracker,
    make_model,
    prepare_stream,
    run,
)
from grassmann_ssr.trajectories import (
    Burst,
    DroppedFrames,
    IIDNoise,
    LowTexture,
    Occlusion,
    frames,
    make_trajectory,
)

N_DIM, R_DIM, M_TOK = 12, 3, 32  # the configuration whose convergence docs/testbed.md states
TRACKER_FRAMES = 60  # frames to dist_proj < 1e-8, tracker (Proposition TB7)
ATTENTION_FRAMES = {"overwrite": 150, "gated": 300}  # frames to < 1e-8, attention (TB10)
ATTENTION_FLOOR = 1e-13  # the attention read-out's floor after convergence (TB10)

MODELS = [("tracker", {}), ("attention", {"update": "overwrite"}),
          ("attention", {"update": "gated"})]
MODEL_IDS = ["tracker", "attention-overwrite", "attention-gated"]
# The same generic properties, with the factorization model (docs/real_motion.md) added.
ALL_MODELS = [*MODELS, ("factorization", {"lam": 0.9})]
ALL_IDS = [*MODEL_IDS, "factorization"]


class Recorder:
    """A protocol-conforming regularizer: returns ``f(state)``, counts and records the calls."""

    def __init__(self, f=None) -> None:
        self.f = f if f is not None else (lambda s: s.copy())
        self.calls: list[np.ndarray] = []
        self.last_weights = None
        self.n_degenerate = 0
        self.resets = 0

    def reset(self) -> None:
        self.calls = []
        self.last_weights = None
        self.resets += 1

    def step(self, state):
        self.calls.append(np.array(state, copy=True))
        self.last_weights = np.array([0.25, 0.75]) if len(self.calls) > 1 else np.array([1.0])
        return self.f(np.asarray(state))


def _qr_basis(A: np.ndarray) -> np.ndarray:
    """Independent oracle of the QR basis with diag(R) > 0."""
    Q, R = np.linalg.qr(A)
    return Q * np.sign(np.diag(R))


def _rms(X: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    return X / np.sqrt(np.mean(X**2, axis=1, keepdims=True) + eps)


# --------------------------------------------------------------------------- equations
def test_tracker_step_is_the_documented_power_iteration() -> None:
    # Proposition TB6 (equation): S_t = orth(gamma S (S^T S) + F^T (F S) / m), Y = F S_t.
    rng = np.random.default_rng(0)
    model = ToyTracker(7, 2, gamma=0.7, rng=1)
    S0 = model.state
    F = rng.standard_normal((5, 7))
    out = model.step(F)
    expect = _qr_basis(0.7 * S0 @ (S0.T @ S0) + F.T @ (F @ S0) / 5)
    np.testing.assert_allclose(out.state, expect, atol=1e-14)
    np.testing.assert_allclose(out.Y, F @ expect, atol=1e-13)
    np.testing.assert_allclose(out.reconstruction, F @ expect @ expect.T, atol=1e-13)
    resid = np.linalg.norm(F - F @ expect @ expect.T) / np.linalg.norm(F)
    assert abs(out.recon_error - resid) < 1e-14


@pytest.mark.parametrize("update", ["overwrite", "gated"])
def test_attention_step_is_the_documented_update(update) -> None:
    # Proposition TB8 (equations): L = (S + P) F^T / (tau sqrt D), S_new = RMS(S + softmax(L) F);
    # gated: beta = sigmoid(mean_j L), S_t = beta S_new + (1 - beta) S.
    rng = np.random.default_rng(2)
    model = ToyAttention(6, 2, N=5, update=update, temperature=0.7, rng=3)
    S, P = model.state, model.P
    F = rng.standard_normal((4, 6))
    L = (S + P) @ F.T / (0.7 * np.sqrt(6))
    A = np.exp(L) / np.exp(L).sum(axis=1, keepdims=True)
    new = _rms(S + A @ F)
    if update == "gated":
        beta = 1 / (1 + np.exp(-L.mean(axis=1, keepdims=True)))
        new = beta * new + (1 - beta) * S
    out = model.step(F)
    np.testing.assert_allclose(out.state, new, atol=1e-13)
    # Read-out: the top-2 right singular subspace of the state.
    V = np.linalg.svd(new)[2][:2].T
    assert float(M.dist_proj(out.readout, V)) < 1e-12
    # The initial state and P have unit RMS per token (P scaled by `positional`).
    np.testing.assert_allclose(np.mean(S**2, axis=1), 1.0, rtol=1e-10)
    np.testing.assert_allclose(np.mean(P**2, axis=1), 1.0, rtol=1e-10)


@settings(max_examples=50)
@given(seed=st.integers(0, 2**32 - 1), N=st.integers(2, 8), D=st.integers(3, 8),
       r=st.integers(1, 2))
def test_rms_norm_keeps_the_span_and_layernorm_does_not(seed, N, D, r) -> None:
    # Proposition TB9: a positive row scaling keeps the row span, hence the read-out of a state
    # whose rows lie in an r-dimensional subspace; mean-centring (LayerNorm) moves it.
    rng = np.random.default_rng(seed)
    r = min(r, N)
    B = rng.standard_normal((r, D))
    X = rng.standard_normal((N, r)) @ B  # rows in span(B^T), rank r
    model = ToyAttention(D, r, N=N, rng=0)
    V_rms = model.readout(_rms(X))
    assert float(M.dist_proj(V_rms, _qr_basis(B.T))) < 1e-10
    # LayerNorm's centring right-multiplies by I - 11^T / D: the read-out becomes orthogonal
    # to the all-ones vector, which a generic subspace is not.
    Vc = model.readout(X - X.mean(axis=1, keepdims=True))
    ones = np.ones(D) / np.sqrt(D)
    assert np.abs(ones @ Vc).max() < 1e-10
    assert float(M.dist_proj(Vc, _qr_basis(B.T))) > 1e-6


# --------------------------------------------------------------------------- convergence
@pytest.mark.parametrize("seed", range(5))
def test_tracker_converges_on_a_noise_free_static_scene(seed) -> None:
    # Proposition TB7: dist_proj < 1e-8 within TRACKER_FRAMES frames, and it stays there.
    tr = make_trajectory("static", N_DIM, R_DIM, 100, rng=seed)
    res = run(ToyTracker(N_DIM, R_DIM, rng=seed + 100), frames(tr, M_TOK, 0.0, rng=seed + 200))
    assert res.deviations[0] > 1e-2  # it starts far from U*
    assert np.all(res.deviations[TRACKER_FRAMES - 1 :] < 1e-8)
    assert np.all(res.recon_errors[TRACKER_FRAMES - 1 :] < 1e-8)


@pytest.mark.parametrize("update", ["overwrite", "gated"])
@pytest.mark.parametrize("seed", range(3))
def test_attention_read_out_converges_to_its_floor(update, seed) -> None:
    # Proposition TB10: below 1e-8 within ATTENTION_FRAMES[update], below the floor afterwards.
    T = 2 * ATTENTION_FRAMES[update]
    tr = make_trajectory("static", N_DIM, R_DIM, T, rng=seed)
    model = ToyAttention(N_DIM, R_DIM, update=update, rng=seed + 100)
    res = run(model, frames(tr, M_TOK, 0.0, rng=seed + 200))
    k = ATTENTION_FRAMES[update]
    assert res.deviations[0] > 1e-2
    assert np.all(res.deviations[k - 1 :] < 1e-8)
    assert np.all(res.deviations[T // 2 + 50 :] < ATTENTION_FLOOR)


def test_content_only_queries_collapse_the_attention_state() -> None:
    # Proposition TB11: with positional=0 the state tokens synchronise (a common input drives
    # them), the state loses rank, and its top-r read-out is lost; the fixed query embedding
    # keeps the tokens apart.
    tr = make_trajectory("static", N_DIM, R_DIM, 1000, rng=0)
    fr = frames(tr, M_TOK, 0.0, rng=1)
    out = {}
    for pos in (0.0, 1.0):
        model = ToyAttention(N_DIM, R_DIM, N=6, temperature=0.1, positional=pos, rng=2)
        res = run(model, fr)
        s = np.linalg.svd(res.final_state, compute_uv=False)
        out[pos] = (res.deviations[-100:].max(), s[R_DIM - 1] / s[0])
    assert out[0.0][0] > 0.5 and out[0.0][1] < 1e-8
    assert out[1.0][0] < ATTENTION_FLOOR and out[1.0][1] > 1e-2


# --------------------------------------------------------------------------- drift
@pytest.mark.parametrize(("mode", "kw"), ALL_MODELS, ids=ALL_IDS)
def test_deviation_grows_with_the_noise_level(mode, kw) -> None:
    # Proposition TB12: the mean deviation after burn-in, averaged over seeds, increases with the
    # token noise (monotone in expectation; 6 seeds, 3 levels a factor 4 apart).
    levels = (0.01, 0.04, 0.16)
    means = []
    for noise in levels:
        devs = []
        for seed in range(6):
            tr = make_trajectory("static", N_DIM, R_DIM, 250, rng=seed)
            model = make_model(mode, N_DIM, R_DIM, rng=seed + 1, **kw)
            res = run(model, frames(tr, M_TOK, noise, rng=seed + 2), keep_weights=False)
            devs.append(res.deviations[150:].mean())
        means.append(float(np.mean(devs)))
    assert means[0] < means[1] < means[2]
    # On a static scene the stationary deviation is about proportional to the noise.
    assert means[2] > 4 * means[0]


@pytest.mark.parametrize(("mode", "kw"), MODELS, ids=MODEL_IDS)
def test_occlusion_and_low_texture_make_the_state_drift(mode, kw) -> None:
    # Replaced tokens (an occluder) and rank-deficient frames raise the deviation while they
    # last; the recurrence carries the error past their end.
    tr = make_trajectory("smooth", N_DIM, R_DIM, 300, rng=4, speed=0.01)
    bad = slice(200, 240)
    clean = frames(tr, M_TOK, 0.02, rng=5)
    occl = frames(tr, M_TOK, 0.02, rng=5,
                  occlusion=Occlusion(frames=bad, fraction=0.5, mode="replace"))
    low = frames(tr, M_TOK, 0.02, rng=5, low_texture=LowTexture(frames=bad, rank=1))
    base = run(make_model(mode, N_DIM, R_DIM, rng=6, **kw), clean).deviations
    for fr in (occl, low):
        dev = run(make_model(mode, N_DIM, R_DIM, rng=6, **kw), fr).deviations
        np.testing.assert_array_equal(dev[:200], base[:200])
        assert dev[bad].mean() > 2 * base[bad].mean()


def test_injected_drift_reaches_the_model_through_observed_frames() -> None:
    tr = make_trajectory("static", N_DIM, R_DIM, 120, rng=7,
                         drift=[IIDNoise(0.001), Burst(start=80, length=10, sigma=0.3)])
    res = run(ToyTracker(N_DIM, R_DIM, rng=8), frames(tr, M_TOK, 0.0, rng=9, source="observed"))
    assert res.deviations[80:90].mean() > 10 * res.deviations[60:80].mean()


# --------------------------------------------------------------------------- hook
@pytest.mark.parametrize(("mode", "kw"), ALL_MODELS, ids=ALL_IDS)
def test_the_corrected_state_is_what_the_next_step_receives(mode, kw) -> None:
    # Algorithm 1: the regularizer sees S_t after the Interaction; its output is S_t for the
    # next step. A regularizer that replaces the state by a fixed Z makes every step start at Z.
    n, r = 8, 2
    model = make_model(mode, n, r, rng=0, **kw)
    Z = np.array(model.state) * 0.5 + 0.1  # any finite state of the right shape
    if mode == "tracker":
        Z = _qr_basis(np.random.default_rng(1).standard_normal((n, r)))
    reg = Recorder(lambda s: Z.copy())
    F = np.random.default_rng(2).standard_normal((3, 6, n))
    outs = [model.step(F[t], regularizer=reg) for t in range(3)]
    twin = make_model(mode, n, r, rng=0, **kw)
    for t in (1, 2):
        twin._S = Z.copy()  # the state the hook handed on
        ref = twin.step(F[t])
        np.testing.assert_array_equal(outs[t].raw_state, ref.state)
        np.testing.assert_array_equal(reg.calls[t], outs[t].raw_state)
        np.testing.assert_array_equal(outs[t].state, Z)
    np.testing.assert_array_equal(outs[2].weights, [0.25, 0.75])
    assert float(M.dist_proj(outs[2].readout, model.readout(Z))) < 1e-12


@pytest.mark.parametrize(("mode", "kw"), ALL_MODELS, ids=ALL_IDS)
def test_identity_regularizer_changes_nothing(mode, kw) -> None:
    tr = make_trajectory("smooth", 8, 2, 40, rng=3, speed=0.02)
    fr = frames(tr, 10, 0.05, rng=4)
    a = run(make_model(mode, 8, 2, rng=5, **kw), fr)
    reg = Recorder()
    b = run(make_model(mode, 8, 2, rng=5, **kw), fr, reg)
    assert a.deviations.tobytes() == b.deviations.tobytes()
    assert a.final_state.tobytes() == b.final_state.tobytes()
    assert reg.resets == 1 and len(reg.calls) == 40
    assert a.weights == [None] * 40
    assert [w.tolist() for w in b.weights[:2]] == [[1.0], [0.25, 0.75]]
    np.testing.assert_array_equal(b.raw_deviations, b.deviations)


@pytest.mark.parametrize(("mode", "kw", "gran"),
                         [("tracker", {}, "state"), ("attention", {"update": "gated"}, "token")])
def test_runs_with_selfexpr_ssr(mode, kw, gran) -> None:
    selfexpr = pytest.importorskip("grassmann_ssr.selfexpr")
    tr = make_trajectory("smooth", 8, 2, 30, rng=6, speed=0.02)
    fr = frames(tr, 10, 0.1, rng=7)
    reg = selfexpr.SSR(window=4, granularity=gran)
    res = run(make_model(mode, 8, 2, rng=8, **kw), fr, reg)
    assert isinstance(res, RunResult)
    assert np.all(np.isfinite(res.deviations))
    assert [np.shape(w)[-1] for w in res.weights[:5]] == [1, 2, 3, 4, 4]
    # The regularizer acted: the state passed on differs from the Interaction's output.
    assert np.any(res.deviations != res.raw_deviations)


def test_regularizer_output_is_validated() -> None:
    model = ToyTracker(6, 2, rng=0)
    F = np.ones((4, 6)) + np.arange(24.0).reshape(4, 6)
    with pytest.raises(ValueError, match=r"regularizer: expected a finite state of shape "
                                         r"\(6, 2\), got shape \(6, 3\)"):
        model.step(F, regularizer=Recorder(lambda s: np.zeros((6, 3))))
    with pytest.raises(ValueError, match=r"regularizer: .* with NaN or Inf"):
        model.step(F, regularizer=Recorder(lambda s: s * np.nan))
    before = model.state
    with pytest.raises(ValueError, match=r"regularizer: expected a state with a rank-2 "
                                         r"read-out.*the model state is unchanged"):
        model.step(F, regularizer=Recorder(lambda s: np.zeros_like(s)))
    assert model.state.tobytes() == before.tobytes()


# --------------------------------------------------------------------------- skip policy
@pytest.mark.parametrize(("mode", "kw"), ALL_MODELS, ids=ALL_IDS)
def test_masked_frames_are_skipped(mode, kw) -> None:
    # Proposition TB14: valid False -> state unchanged, regularizer not called, recon NaN,
    # deviation of the held state recorded; NaN tokens there are never read.
    tr = make_trajectory("smooth", 8, 2, 20, rng=0, speed=0.02,
                         drift=[DroppedFrames(frames=[5, 6, 12])])
    fr = frames(tr, 10, 0.05, rng=1)
    tokens = fr.tokens.copy()
    tokens[6] = np.nan
    reg = Recorder()
    res = run(make_model(mode, 8, 2, rng=2, **kw), tokens, reg, truth=tr.truth, valid=fr.valid,
              keep_states=True, keep_readouts=True)
    skipped = np.array([5, 6, 12])
    assert np.flatnonzero(~res.updated).tolist() == skipped.tolist()
    assert len(reg.calls) == 17
    for t in skipped:
        assert res.states[t].tobytes() == res.states[t - 1].tobytes()
        assert np.isnan(res.recon_errors[t]) and res.weights[t] is None
        assert res.deviations[t] == float(M.dist_proj(res.readouts[t - 1], tr.truth[t]))
    assert np.all(np.isfinite(np.delete(res.recon_errors, skipped)))


def test_non_finite_frames_raise_or_are_skipped() -> None:
    tr = make_trajectory("static", 8, 2, 10, rng=0)
    fr = frames(tr, 6, 0.01, rng=1)
    tokens = fr.tokens.copy()
    tokens[3, 2, 1] = np.inf
    model = ToyTracker(8, 2, rng=2)
    with pytest.raises(ValueError, match=r"frames: expected finite tokens, got NaN or Inf in "
                                         r"frame 3 "):
        run(model, tokens, truth=tr.truth)
    res = run(model, tokens, truth=tr.truth, nonfinite="skip", keep_states=True)
    assert res.updated.tolist() == [True] * 3 + [False] + [True] * 6
    assert res.states[3].tobytes() == res.states[2].tobytes()
    # A non-finite token that is masked out is not read either.
    mask = np.ones((10, 6), dtype=bool)
    mask[3, 2] = False
    res2 = run(model, tokens, truth=tr.truth, token_mask=mask)
    assert res2.updated.all()
    # A frame whose tokens are all masked is skipped.
    mask[4] = False
    assert not run(model, tokens, token_mask=mask).updated[4]


def test_bad_input_names_the_argument() -> None:
    model = ToyTracker(8, 3, rng=0)
    memoryless = ToyFactorization(8, 3, lam=0.0, rng=0)
    good = np.ones((5, 4, 8))
    cases = [
        (lambda: run(model, np.ones((5, 4, 7))), ValueError,
         r"frames: expected token width n=8, got 7 \(shape \(5, 4, 7\)\)"),
        (lambda: run(model, np.ones((0, 4, 8))), ValueError, r"frames: expected T >= 1 frames"),
        (lambda: run(memoryless, np.ones((5, 2, 8))), ValueError,
         r"frames: expected m >= r=3 tokens per frame \(ToyFactorization has no memory to "
         r"hold the directions a frame does not span\), got m=2 \(shape \(5, 2, 8\)\)"),
        (lambda: run(model, np.ones((5, 0, 8))), ValueError,
         r"frames: expected m >= 1 tokens per frame, got m=0"),
        (lambda: run(model, np.ones((4, 8))), ValueError, r"frames: expected shape \(T, m, n\)"),
        (lambda: run(model, good.astype(complex)), TypeError, r"frames: expected a real numeric"),
        (lambda: run(model, good, truth=np.ones((5, 8, 3))), ValueError,
         r"truth: expected orthonormal columns"),
        (lambda: run(model, good, truth=np.broadcast_to(np.eye(8)[:, :3], (4, 8, 3))),
         ValueError, r"truth: expected shape \(5, 8, 3\), got \(4, 8, 3\)"),
        (lambda: run(model, good, valid=np.ones(4, bool)), ValueError,
         r"valid: expected a bool array of shape \(5,\)"),
        (lambda: run(model, good, token_mask=np.ones((5, 3), bool)), ValueError,
         r"token_mask: expected a bool array of shape \(5, 4\)"),
        (lambda: run(model, good, nonfinite="zero"), ValueError,
         r"nonfinite: expected one of 'raise', 'skip', got 'zero'"),
        (lambda: run("model", good), TypeError,
         r"model: expected a toy model \(ToyTracker, ToyAttention, ToyFactorization\), got str"),
        (lambda: model.step(np.ones((4, 7))), ValueError,
         r"tokens: expected shape \(m, n\) with n=8, got \(4, 7\)"),
        (lambda: memoryless.step(np.ones((2, 8))), ValueError,
         r"tokens: expected m >= r=3 tokens per frame \(ToyFactorization has no memory"),
        (lambda: model.step(np.ones((0, 8))), ValueError, r"tokens: expected m >= 1 tokens"),
        (lambda: model.step(np.full((4, 8), np.nan)), ValueError,
         r"tokens: expected finite valid tokens"),
        (lambda: make_model("lstm", 8, 3), ValueError,
         r"mode: expected one of 'tracker', 'attention', 'factorization', got 'lstm'"),
        (lambda: ToyTracker(3, 3), ValueError,
         r"n, r: expected integers with 1 <= r < n, got n=3, r=3"),
        (lambda: ToyTracker(8, 3, gamma=0.0), ValueError, r"gamma: expected a finite number > 0"),
        (lambda: ToyTracker(8, 3, init=np.ones((8, 3))), ValueError, r"init: expected ortho"),
        (lambda: ToyTracker(8, 3, init=np.eye(8)[:, :2]), ValueError,
         r"init: expected shape \(8, 3\), got \(8, 2\)"),
        (lambda: ToyAttention(8, 3, N=2), ValueError, r"N: expected an int >= r=3"),
        (lambda: ToyAttention(8, 3, update="mean"), ValueError,
         r"update: expected one of 'overwrite', 'gated', got 'mean'"),
        (lambda: ToyAttention(8, 3, temperature=0), ValueError, r"temperature: expected"),
        (lambda: ToyAttention(8, 3, positional=-1), ValueError, r"positional: expected"),
        (lambda: ToyAttention(8, 3, N=4, init=np.ones((4, 7))), ValueError,
         r"init: expected a finite array of shape \(4, 8\), got shape \(4, 7\)"),
        (lambda: ToyFactorization(8, 3, lam=1.5), ValueError,
         r"lam: expected a finite number in \[0, 1\], got 1.5"),
        (lambda: ToyFactorization(8, 3, align="svd"), ValueError,
         r"align: expected one of 'rotation', 'sign', got 'svd'"),
        (lambda: ToyFactorization(8, 3, regularize_on="tokens"), ValueError,
         r"regularize_on: expected one of 'state', 'basis', got 'tokens'"),
        (lambda: ToyFactorization(8, 3, init=np.ones((8, 2))), ValueError,
         r"init: expected a finite array of shape \(8, 3\), got shape \(8, 2\)"),
        (lambda: ToyFactorization(8, 3, init=np.full((8, 3), np.nan)), ValueError,
         r"init: expected a finite array of shape \(8, 3\), got shape \(8, 3\) with NaN"),
    ]
    for call, exc, msg in cases:
        with pytest.raises(exc, match=msg):
            call()
    assert MODES == ("tracker", "attention", "factorization")


def test_inputs_are_not_mutated() -> None:
    tr = make_trajectory("smooth", 8, 2, 10, rng=0)
    fr = frames(tr, 6, 0.05, rng=1)
    tokens, truth = fr.tokens.copy(), tr.truth.copy()
    reg = Recorder()
    run(ToyAttention(8, 2, rng=2), fr, reg)
    run(ToyTracker(8, 2, rng=2), fr.tokens, reg, truth=tr.truth)
    np.testing.assert_array_equal(fr.tokens, tokens)
    np.testing.assert_array_equal(tr.truth, truth)


# --------------------------------------------------------------------------- determinism
@settings(max_examples=15)
@given(seed=st.integers(0, 2**32 - 1), which=st.sampled_from(range(4)))
def test_same_seed_same_bytes(seed, which) -> None:
    mode, kw = ALL_MODELS[which]
    tr = make_trajectory("segments", 8, 2, 30, rng=seed, segment_length=10)
    fr = frames(tr, 8, 0.1, rng=seed)
    a = run(make_model(mode, 8, 2, rng=seed, **kw), fr, keep_states=True)
    model = make_model(mode, 8, 2, rng=np.random.default_rng(seed), **kw)
    b = run(model, fr, keep_states=True)
    c = run(model, fr, keep_states=True)  # run() resets the model: a re-run is identical
    for x in (b, c):
        assert x.states.tobytes() == a.states.tobytes()
        assert x.deviations.tobytes() == a.deviations.tobytes()
        assert x.recon_errors.tobytes() == a.recon_errors.tobytes()


# --------------------------------------------------------------------------- cost
@pytest.mark.parametrize(("mode", "kw"), ALL_MODELS, ids=ALL_IDS)
def test_no_n_by_n_matrix_and_memory_independent_of_T(mode, kw) -> None:
    # Proposition TB15: per-frame work O(m n r) (tracker) / O(N m D) (attention): with
    # n = 4000 an n x n float64 matrix would take 128 MB; the run's peak stays far below it.
    n, r, m = 4000, 2, 8
    tr = make_trajectory("static", n, r, 4, rng=0)
    fr = frames(tr, m, 0.01, rng=1)
    model = make_model(mode, n, r, rng=2, **({"N": 8} | kw if mode == "attention" else kw))
    tracemalloc.start()
    run(model, fr)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 4_000_000  # bytes; n x n would be 128_000_000
    # Memory independent of T: the peak grows only by the requested per-frame outputs (four
    # (T,) arrays, at most 8 bytes an entry) and the transient of the truth's validation
    # (two (T, r, r) float64 arrays in manifold.check_basis); a stored state per frame would
    # add N D 8 or n r 8 bytes more per frame.
    r2, T1, T2 = 2, 50, 1000
    peaks = []
    for T in (T1, T2):
        trT = make_trajectory("static", 10, r2, T, rng=0)
        frT = frames(trT, 8, 0.01, rng=1)
        mT = make_model(mode, 10, r2, rng=2, **kw)
        tracemalloc.start()
        run(mT, frT, keep_weights=False)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    per_frame = 4 * 8 + 2 * r2 * r2 * 8
    assert peaks[1] - peaks[0] < (T2 - T1) * per_frame + 8192


@pytest.mark.parametrize(("mode", "kw"), MODELS, ids=MODEL_IDS)
def test_init_in_the_truth_skips_the_transient(mode, kw) -> None:
    # Both models accept an initial state; started in span U*(0) they are at the noise floor
    # from the first frame (what a sweep that ignores the convergence transient wants).
    tr = make_trajectory("static", N_DIM, R_DIM, 40, rng=0)
    fr = frames(tr, M_TOK, 0.0, rng=1)
    U = tr.truth[0]
    if mode == "tracker":
        init = U
    else:
        init = np.random.default_rng(2).standard_normal((4 * R_DIM, R_DIM)) @ U.T
    model = make_model(mode, N_DIM, R_DIM, init=init, rng=3, **kw)
    res = run(model, fr)
    assert res.deviations.max() < 1e-12
    other = make_model(mode, N_DIM, R_DIM, rng=3, **kw)
    if mode == "attention":
        np.testing.assert_array_equal(model.P, other.P)
    assert run(other, fr).deviations[0] > 1e-2


# ----------------------------------------------------------------- the regularizer protocol
def test_run_accepts_any_object_with_the_streaming_protocol() -> None:
    class Halve:
        """A user's regularizer: pulls the state halfway to its first value."""

        def __init__(self) -> None:
            self.last_weights = None
            self.n_degenerate = 0
            self.first = None
            self.resets = 0

        def reset(self) -> None:
            self.first, self.resets = None, self.resets + 1

        def step(self, state):
            self.first = state.copy() if self.first is None else self.first
            self.last_weights = np.array([0.5, 0.5])
            self.n_degenerate += 1
            return 0.5 * (state + self.first)

    tr = make_trajectory("smooth", 6, 2, 12, rng=0, speed=0.02)
    reg = Halve()
    res = run(ToyTracker(6, 2, init=tr.truth[0], rng=1), frames(tr, 8, 0.01, rng=2),
              regularizer=reg)
    assert reg.resets == 1 and res.n_degenerate == 12
    assert all(np.array_equal(w, [0.5, 0.5]) for w in res.weights)


def test_run_rejects_a_regularizer_without_the_protocol() -> None:
    class StepOnly:
        def step(self, state):
            return state

    tr = make_trajectory("static", 6, 2, 3, rng=0)
    with pytest.raises(TypeError, match=r"regularizer: expected a streaming regularizer .*"
                                        r"got StepOnly"):
        run(ToyTracker(6, 2, rng=1), frames(tr, 8, 0.0, rng=2), regularizer=StepOnly())


# --------------------------------------------------------------- fewer tokens than the rank
@pytest.mark.parametrize(("mode", "kw"), ALL_MODELS, ids=ALL_IDS)
def test_models_with_memory_accept_fewer_tokens_than_the_rank(mode, kw) -> None:
    # Proposition TB17: two tokens per frame (m = 2 < r = 3), each frame a new random pair of
    # directions of a static subspace; a model whose state enters its update converges anyway.
    tr = make_trajectory("static", N_DIM, R_DIM, 600, rng=0)
    model = make_model(mode, N_DIM, R_DIM, rng=2, **kw)
    assert model.has_memory
    res = run(model, frames(tr, 2, 0.0, rng=1))
    assert res.deviations[0] > 1e-2
    assert res.deviations[-100:].max() < 1e-9


def test_a_model_without_memory_rejects_fewer_tokens_than_the_rank() -> None:
    # Proposition TB17: the base class declares no memory (a new model must opt in); lam = 0
    # makes the factorization memoryless: it needs m >= r and is then the per-frame SVD.
    from grassmann_ssr.toy_recurrent import _ToyModel

    assert _ToyModel.has_memory is False
    assert ToyTracker.has_memory and ToyAttention.has_memory
    model = ToyFactorization(8, 3, lam=0.0, rng=0)
    assert not model.has_memory and ToyFactorization(8, 3, lam=1e-9).has_memory
    with pytest.raises(ValueError, match=r"frames: expected m >= r=3 tokens per frame"):
        run(model, np.ones((4, 2, 8)))
    F = np.random.default_rng(1).standard_normal((5, 8))
    out = model.step(F)
    top = np.linalg.svd(F)[2][:3].T  # the frame's own top-3 right singular subspace
    assert float(M.dist_proj(out.readout, top)) < 1e-12


# --------------------------------------------------------------- the factorization model
def _orthographic_stream(P, F, rng, *, step=5 * np.pi / 180, deform=0.0):
    """Views (F, 2, P) and truth (F, P, 3) of a shape seen by a camera turning about an axis.

    Written independently of grassmann_ssr.mocap: the camera is scipy's rotation about a
    random axis, the shape X_t = X0 + deform sin(0.05 t) D (centred), the view R_t[:2] X_t^T.
    """
    from scipy.spatial.transform import Rotation

    g = np.random.default_rng(rng)
    X0, D = g.standard_normal((P, 3)), g.standard_normal((P, 3))
    axis = g.standard_normal(3)
    axis /= np.linalg.norm(axis)
    R0 = Rotation.random(random_state=g)
    views, truth = np.empty((F, 2, P)), np.empty((F, P, 3))
    for t in range(F):
        X = X0 + deform * np.sin(0.05 * t) * D
        X = X - X.mean(axis=0)
        R = (Rotation.from_rotvec(step * t * axis) * R0).as_matrix()
        views[t] = R[:2] @ X.T
        truth[t] = _qr_basis(X)
    return views, truth


@pytest.mark.parametrize("align", ["rotation", "sign"])
@pytest.mark.parametrize("seed", range(4))
def test_factorization_step_is_the_rank_r_truncation_of_the_forgotten_moment(align, seed) -> None:
    # Proposition RM4: L_t L_t^T = [lam L L^T + W^T W]_r (checked against an eigendecomposition
    # of the n x n matrix); the representative is the Procrustes one (L_t^T L_(t-1) symmetric
    # positive semidefinite) or the singular pairs with signs agreeing with L_(t-1); the
    # read-out is the polar factor and Head(Y) the projection of the view onto it.
    rng = np.random.default_rng(seed)
    n, r, lam = 9, 3, 0.7
    L0 = rng.standard_normal((n, r)) * np.array([3.0, 1.0, 0.2])
    model = ToyFactorization(n, r, lam=lam, align=align, init=L0, rng=0)
    W = rng.standard_normal((2, n))
    out = model.step(W)
    L = out.state
    ev, V = np.linalg.eigh(lam * L0 @ L0.T + W.T @ W)
    tol = 1e-12 * ev[-1]
    np.testing.assert_allclose(L @ L.T, (V[:, -r:] * ev[-r:]) @ V[:, -r:].T, atol=tol)
    G = L.T @ L0
    if align == "rotation":
        np.testing.assert_allclose(G, G.T, atol=tol)
        assert np.linalg.eigvalsh(G + G.T).min() > -tol
    else:
        np.testing.assert_allclose(L.T @ L, np.diag(ev[::-1][:r]), atol=tol)
        assert np.all(np.diag(G) >= 0)
    B = out.readout
    H = B.T @ L
    np.testing.assert_allclose(B.T @ B, np.eye(r), atol=1e-14)
    np.testing.assert_allclose(H, H.T, atol=tol)
    assert np.linalg.eigvalsh(H + H.T).min() > -tol
    np.testing.assert_allclose(B @ H, L, atol=tol)
    np.testing.assert_allclose(out.Y, W @ B, atol=1e-13)
    resid = np.linalg.norm(W - W @ B @ B.T) / np.linalg.norm(W)
    assert abs(out.recon_error - resid) < 1e-14


@pytest.mark.parametrize("lam", [0.3, 0.9, 1.0])
def test_factorization_is_exact_on_a_rigid_scene_seen_by_a_turning_camera(lam) -> None:
    # Proposition RM6: two views from different directions span the rigid shape; the memory
    # then has rank 3 all along, so its truncation loses nothing and L L^T is the whole
    # forgotten sum of the views; a camera that does not turn never sees the third direction.
    P, F = 12, 60
    views, truth = _orthographic_stream(P, F, rng=0)
    res = run(ToyFactorization(P, 3, lam=lam, rng=1), views, truth=truth)
    assert res.deviations[0] > 1e-2  # one view spans two of the three directions
    assert res.deviations[1:].max() < 1e-12
    assert res.recon_errors[1:].max() < 1e-12
    full = sum(lam ** (F - 1 - k) * views[k].T @ views[k] for k in range(F))
    L = res.final_state
    np.testing.assert_allclose(L @ L.T, full, atol=1e-12 * np.abs(full).max())
    still = np.broadcast_to(views[:1], views.shape)
    assert run(ToyFactorization(P, 3, lam=lam, rng=1), still, truth=truth).deviations.min() > 1e-2


def test_factorization_averages_noise_on_a_rigid_scene() -> None:
    # Proposition RM6: on a rigid scene a longer memory only averages (no lag): the mean
    # deviation after burn-in falls as lam grows (3 seeds, noise 1 % of the views' RMS).
    P, F = 20, 400
    means = []
    for lam in (0.5, 0.9, 0.98):
        devs = []
        for seed in range(3):
            views, truth = _orthographic_stream(P, F, rng=seed)
            g = np.random.default_rng(seed + 10)
            noisy = views + 0.01 * np.sqrt(np.mean(views**2)) * g.standard_normal(views.shape)
            noisy -= noisy.mean(axis=2, keepdims=True)
            devs.append(run(ToyFactorization(P, 3, lam=lam, rng=1), noisy,
                            truth=truth).deviations[200:].mean())
        means.append(float(np.mean(devs)))
    assert means[0] > 1.5 * means[1] > 2.25 * means[2]


def test_factorization_read_out_while_the_memory_has_rank_below_r() -> None:
    # Proposition RM7: L_0 = 0 reads out the completion basis E; after one view (rank 2) the
    # read-out is the view's row space plus the direction of E farthest from it (here the top
    # eigenvector of (I - P_W) E E^T (I - P_W)); the regularizer is not called until rank 3.
    n = 10
    model = ToyFactorization(n, 3, lam=0.9, rng=4)
    E = model.completion
    assert float(M.dist_proj(model.readout(np.zeros((n, 3))), E)) < 1e-14
    rng = np.random.default_rng(5)
    W = rng.standard_normal((2, n))
    reg = Recorder()
    out = model.step(W, regularizer=reg)
    assert reg.calls == [] and out.weights is None
    Pw = W.T @ np.linalg.pinv(W.T)
    Rm = (np.eye(n) - Pw) @ E
    v = np.linalg.eigh(Rm @ Rm.T)[1][:, -1]
    assert float(M.dist_proj(out.readout, _qr_basis(np.column_stack([W.T, v])))) < 1e-12
    s = np.linalg.svd(out.state, compute_uv=False)
    assert s[2] < 1e-14 * s[0]
    out2 = model.step(rng.standard_normal((2, n)), regularizer=reg)
    assert len(reg.calls) == 1 and out2.weights is not None


def test_factorization_depends_on_its_state_only_through_the_memory() -> None:
    # Proposition RM5: the representative (align, or a rotated init) changes L, not L L^T:
    # without a regularizer the read-outs agree to rounding.
    views, truth = _orthographic_stream(15, 120, rng=2, deform=0.3)
    views = views + 0.01 * np.random.default_rng(3).standard_normal(views.shape)
    L0 = np.random.default_rng(4).standard_normal((15, 3))
    Q = _qr_basis(np.random.default_rng(5).standard_normal((3, 3)))
    runs = [run(ToyFactorization(15, 3, lam=0.8, align=a, init=i, rng=1), views, truth=truth,
                keep_states=True)
            for a, i in (("rotation", L0), ("sign", L0), ("rotation", L0 @ Q))]
    for other in runs[1:]:
        np.testing.assert_allclose(other.deviations, runs[0].deviations, atol=1e-10)
        mem = np.einsum("tpr,tqr->tpq", other.states, other.states)
        ref = np.einsum("tpr,tqr->tpq", runs[0].states, runs[0].states)
        np.testing.assert_allclose(mem, ref, atol=1e-10 * np.abs(ref).max())


def test_ssr_dot_acts_on_the_weighted_state() -> None:
    # Proposition RM8: with regularize_on="state" SSR combines the states L_j themselves, with
    # weights <L_t, L_j>_F / sum_l <L_t, L_l>_F (recomputed here from the raw states); the
    # result depends on the representative (align), and on a converged rigid scene (every
    # L_j spanning the shape) it keeps the read-out exact.
    views, truth = _orthographic_stream(15, 80, rng=6, deform=0.3)
    model = ToyFactorization(15, 3, lam=0.8, rng=1)
    reg = SSR(window=3, affinity="dot", feed="raw")
    raws: list[np.ndarray] = []
    for t in range(80):
        out = model.step(views[t], regularizer=reg)
        if out.weights is None:
            continue
        raws = [*raws[-2:], out.raw_state]
        g = np.array([np.sum(out.raw_state * Lj) for Lj in raws])
        np.testing.assert_allclose(out.weights, g / g.sum(), rtol=1e-12)
        np.testing.assert_allclose(out.state, np.tensordot(g / g.sum(), np.array(raws), 1),
                                   atol=1e-12 * np.abs(out.raw_state).max())
    devs = [run(ToyFactorization(15, 3, lam=0.8, align=a, rng=1), views,
                SSR(window=8, affinity="dot"), truth=truth).deviations
            for a in ("rotation", "sign")]
    assert np.abs(devs[0] - devs[1]).max() > 1e-6
    rigid, rtruth = _orthographic_stream(15, 80, rng=7)
    res = run(ToyFactorization(15, 3, lam=0.8, rng=1), rigid, SSR(window=8, affinity="dot"),
              truth=rtruth)
    assert res.deviations[1:].max() < 1e-12


def test_grassmann_ssr_acts_on_the_polar_factor() -> None:
    # Proposition RM9: with regularize_on="basis" the regularizer gets the polar factor B of
    # L = B H; the state passed on is L' = B' H, B' the basis of the regularizer's subspace
    # closest to B: the same Gram matrix (eigenvalues kept), the regularizer's span, and
    # B'^T B symmetric positive semidefinite (the smallest rotation). Basis-invariant SSR is
    # then invariant to the representative, and the identity changes nothing.
    views, truth = _orthographic_stream(15, 60, rng=8, deform=0.3)
    ssr = SSR(window=4, affinity="projection", combine="projector", feed="raw")
    seen: list[tuple[np.ndarray, np.ndarray]] = []

    def spy(state):
        out = ssr.step(state)
        seen.append((np.array(state), out))
        return out

    model = ToyFactorization(15, 3, lam=0.8, regularize_on="basis", rng=1)
    for t in range(60):
        n_before = len(seen)
        out = model.step(views[t], regularizer=Recorder(spy))
        if len(seen) == n_before:
            continue
        B, X = seen[-1]
        L, Lp = out.raw_state, out.state
        H = B.T @ L
        tol = 1e-12 * np.abs(L).max() ** 2
        np.testing.assert_allclose(B.T @ B, np.eye(3), atol=1e-14)
        np.testing.assert_allclose(B @ H, L, atol=1e-12 * np.abs(L).max())
        np.testing.assert_allclose(Lp.T @ Lp, L.T @ L, atol=tol)
        assert float(M.dist_proj(_qr_basis(Lp), X)) < 1e-12
        Bp = out.readout
        np.testing.assert_allclose(Bp @ H, Lp, atol=1e-12 * np.abs(L).max())
        C = Bp.T @ B
        np.testing.assert_allclose(C, C.T, atol=1e-12)
        assert np.linalg.eigvalsh(C + C.T).min() > -1e-12
    devs = [run(ToyFactorization(15, 3, lam=0.8, align=a, regularize_on="basis", rng=1), views,
                SSR(window=8, affinity="projection", combine="projector"), truth=truth).deviations
            for a in ("rotation", "sign")]
    np.testing.assert_allclose(devs[0], devs[1], atol=1e-9)
    plain = run(ToyFactorization(15, 3, lam=0.8, rng=1), views, truth=truth, keep_states=True)
    same = run(ToyFactorization(15, 3, lam=0.8, regularize_on="basis", rng=1), views,
               Identity(), truth=truth, keep_states=True)
    np.testing.assert_allclose(same.states, plain.states, atol=1e-12 * np.abs(plain.states).max())


def test_both_ssr_variants_run_on_the_factorization() -> None:
    # Proposition RM8/RM9 through run(): the paper's SSR on the state, the Grassmann SSR on the
    # polar factor; a basis-needing regularizer on the state is refused with the remedy named.
    views, truth = _orthographic_stream(15, 40, rng=9, deform=0.3)
    for on, reg in (("state", SSR(window=8, affinity="dot", feed="raw")),
                    ("basis", SSR(window=8, affinity="projection", combine="projector"))):
        res = run(ToyFactorization(15, 3, lam=0.8, regularize_on=on, rng=1), views, reg,
                  truth=truth)
        assert np.all(np.isfinite(res.deviations)) and res.n_degenerate == 0
        assert res.weights[0] is None  # one view: the memory has rank 2
        assert [np.shape(w)[-1] for w in res.weights[1:10]] == [1, 2, 3, 4, 5, 6, 7, 8, 8]
        assert np.any(res.deviations != res.raw_deviations)
    with pytest.raises(ValueError, match=r"regularizer: rejected the state L_t \(state: expected "
                                         r"orthonormal columns.*regularize_on='basis'"):
        run(ToyFactorization(15, 3, lam=0.8, rng=1), views,
            SSR(affinity="projection", combine="projector"), truth=truth)


@pytest.mark.parametrize(("mode", "on"), [(mode, "state") for mode in MODES]
                         + [("factorization", "basis")])
def test_the_raw_readout_is_readout_of_the_raw_state_byte_for_byte(mode, on):
    # step reuses the Interaction's basis as the raw read-out only where it is readout()'s own
    # computation on the same array: the bytes must be those of readout(raw_state).
    kw = {"regularize_on": on, "lam": 0.8} if mode == "factorization" else {}
    model = make_model(mode, 8, 2, rng=1, **kw)
    reg = SSR(window=4, affinity="projection", combine="projector") if on == "basis" else SSR(4)
    tr = make_trajectory("smooth", 8, 2, 12, rng=0, speed=0.02)
    fr = frames(tr, 16, 0.05, rng=2)
    model.reset()
    for t in range(12):
        out = model.step(fr.tokens[t], regularizer=reg if t % 2 else None)
        assert out.raw_readout.tobytes() == model.readout(out.raw_state).tobytes()
        assert out.readout.tobytes() == model.readout(out.state).tobytes()


def test_a_regularizer_cannot_touch_the_raw_readout_through_its_input():
    # regularize_on="basis" hands the regularizer a copy of the polar factor, which is also
    # the step's raw read-out: a regularizer that writes into its input changes neither.
    class Scribbler(Identity):
        def step(self, state):
            out = super().step(state)
            state[...] = 0.0
            return out

    tr = make_trajectory("smooth", 8, 3, 6, rng=0, speed=0.02)
    fr = frames(tr, 16, 0.05, rng=2)
    plain = run(ToyFactorization(8, 3, regularize_on="basis", rng=1), fr, Identity(),
                keep_readouts=True)
    scribbled = run(ToyFactorization(8, 3, regularize_on="basis", rng=1), fr, Scribbler(),
                    keep_readouts=True)
    np.testing.assert_array_equal(scribbled.raw_deviations, plain.raw_deviations)
    np.testing.assert_array_equal(scribbled.readouts, plain.readouts)


def test_prepare_stream_fills_defaults_from_frames_and_takes_overrides() -> None:
    # The input half of run, on its own: a Frames object supplies its truth and masks, an
    # array none; anything given explicitly wins; the tokens are neither copied nor cast.
    model = ToyTracker(8, 2, rng=0)
    tr = make_trajectory("smooth", 8, 2, 6, rng=1, speed=0.02,
                         drift=[DroppedFrames(frames=[2, 4])])
    fr = frames(tr, 5, 0.05, rng=2)
    st = prepare_stream(model, fr)
    assert isinstance(st, PreparedStream)
    assert st.tokens is fr.tokens
    np.testing.assert_array_equal(st.valid, fr.valid)
    np.testing.assert_array_equal(st.token_mask, fr.token_mask)
    np.testing.assert_array_equal(st.truth, fr.truth)
    assert not st.valid.all()  # the dropped frames came through
    mine = np.ones(6, bool)
    over = prepare_stream(model, fr, truth=tr.observed, valid=mine)
    np.testing.assert_array_equal(over.valid, mine)
    np.testing.assert_array_equal(over.truth, tr.observed)
    raw = prepare_stream(model, fr.tokens.astype(np.float32))
    assert raw.truth is None and raw.tokens.dtype == np.float32
    assert raw.valid.shape == (6,) and raw.valid.all()
    assert raw.token_mask.shape == (6, 5) and raw.token_mask.all()
    # The same checks and messages as run's, before any model state is touched.
    model.step(fr.tokens[0])
    before = model.state.copy()
    with pytest.raises(ValueError, match=r"valid: expected a bool array of shape \(6,\)"):
        prepare_stream(model, fr, valid=np.ones(5, bool))
    with pytest.raises(TypeError, match=r"model: expected a toy model"):
        prepare_stream(object(), fr)
    np.testing.assert_array_equal(model.state, before)


@pytest.mark.parametrize("mode", ["tracker", "attention", "factorization"])
def test_run_without_raw_deviations_changes_nothing_else(mode):
    """keep_raw_deviations=False skips the raw read-out only: every other output is the
    same bytes (the tracker's raw read-out is a QR of its own, left out then)."""
    tr = make_trajectory("smooth", 9, 2, 40, rng=3, speed=0.05)
    fr = frames(tr, 6, 0.1, rng=4)
    kwargs = {"regularize_on": "basis"} if mode == "factorization" else {}
    runs = []
    for keep in (True, False):
        model = make_model(mode, 9, 2, rng=5, **kwargs)
        reg = SSR(window=4, affinity="projection", combine="projector") if (
            mode == "factorization") else SSR(window=4)
        runs.append(run(model, fr, regularizer=reg, keep_states=True, keep_readouts=True,
                        keep_raw_deviations=keep))
    full, lean = runs
    assert lean.raw_deviations is None and full.raw_deviations.shape == (40,)
    for name in ("deviations", "recon_errors", "updated", "states", "readouts", "final_state"):
        np.testing.assert_array_equal(getattr(lean, name), getattr(full, name), err_msg=name)
    for a, b in zip(lean.weights, full.weights, strict=True):
        np.testing.assert_array_equal(a, b)
