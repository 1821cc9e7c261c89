"""Runs of the studies that test the theory: a model's memory, and the stream diagnostic.

Two kinds of run that are not "a regularizer on a drifting trajectory" (those
are :func:`sweep.cells.simulate`'s), each a pure function of its cell:

``memory`` (:func:`step_response`)
    The response of a closed-loop model to a small step of its truth, from
    noise-free tokens: the fraction of the step its read-out has followed after
    each frame. The report turns it into the model's effective exponential
    memory (``theory.memory_from_step_response``, docs/theory.md, T6).
``diagnostic`` (:func:`diagnostic_run`)
    A model's state stream without any regularizer, given to
    ``theory.diagnose`` (which sees no truth), and SSR applied post hoc to the
    same stream for a grid of windows, measured against the truth: the
    prediction and what it predicts, side by side (docs/theory.md, T8).

The arrays each returns are listed in :data:`sweep.vocab.DIAGNOSIS_LAYOUT` and in the
docstrings; the report reads them from ``arrays.npz``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from grassmann_ssr import manifold, selfexpr, theory, toy_recurrent, trajectories
from studykit.diagnosis import diagnosis_array
from sweep.vocab import DIAGNOSIS_LAYOUT, FEEDS, TOKEN_NOISE, TOKENS_PER_FRAME

__all__ = [
    "aligned_stream",
    "diagnostic_run",
    "make_model",
    "posthoc_ratios",
    "step_response",
]

#: Frames at the initial truth before the step of a memory run (the model settles).
STEP_AT = 20
#: Bootstrap replicates of the diagnostic's intervals in the sweep (its default is 200;
#: 60 keep the study inside the default run's time; the intervals are reported, not claimed).
DIAG_BOOT = 60


Model = toy_recurrent.ToyTracker | toy_recurrent.ToyAttention


def make_model(loop: str, n: int, r: int, U0: np.ndarray, seed: int,
               gamma: float | None = None, temperature: float | None = None) -> Model:
    """The closed-loop model of ``loop``, started in ``span U0`` (the sweep's convention).

    ``gamma`` is the tracker's memory parameter and ``temperature`` the attention
    models' softmax temperature (which sets their memory; the frontier study sweeps
    it); each its model's default when None. The attention models start from
    tokens ``Z U0^T`` with a seeded ``Z``.
    """
    if loop == "tracker":
        kw = {} if gamma is None else {"gamma": gamma}
        return toy_recurrent.make_model("tracker", n, r, init=U0, rng=seed, **kw)
    update = loop.split("-", 1)[1]
    N = 4 * r
    Z = np.random.default_rng(seed + 2_000_003).standard_normal((N, r))
    kw = {} if temperature is None else {"temperature": temperature}
    return toy_recurrent.make_model("attention", n, r, N=N, update=update, init=Z @ U0.T,
                                    rng=seed, **kw)


def step_response(loop: str, n: int, r: int, T: int, step: float, seed: int,
                  gamma: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A model's response to a step of ``step`` radians of its truth at frame ``STEP_AT``.

    Tokens are noise-free (``TOKENS_PER_FRAME`` per frame, in the truth's span), so
    the response is the model's own dynamics. Returns the per-frame deviation
    ``(T,)`` and the response ``r_t`` for ``t >= STEP_AT``: the coordinate of
    ``log_(U0)(read-out)`` along the step's direction, divided by ``step``.
    """
    rng = np.random.default_rng(seed + 3_000_017)
    U0 = manifold.random_point(n, r, rng=rng)
    H = manifold.random_tangent(U0, rng=rng)
    H /= np.linalg.norm(H)
    U1 = manifold.exp(U0, step * H)
    truth = np.concatenate([np.broadcast_to(U0, (STEP_AT, n, r)),
                            np.broadcast_to(U1, (T - STEP_AT, n, r))])
    Z = rng.standard_normal((T, TOKENS_PER_FRAME, r))
    tokens = np.einsum("tmr,tnr->tmn", Z, truth)
    res = toy_recurrent.run(make_model(loop, n, r, U0, seed, gamma), tokens, truth=truth,
                            keep_readouts=True, keep_raw_deviations=False)
    after = res.readouts[STEP_AT:]
    L = manifold.log(np.broadcast_to(U0, after.shape), after)
    return np.asarray(res.deviations), np.einsum("tij,ij->t", L, H) / step


def aligned_stream(X: np.ndarray) -> np.ndarray:
    """Each basis rotated inside its span onto the previous one (orthogonal Procrustes).

    The spans are unchanged; the representatives become continuous, so a
    basis-dependent operator (the paper's dot affinity and linear combination)
    sees near-equal neighbours rather than an SVD's arbitrary signs and rotations.
    """
    out = np.empty_like(X)
    out[0] = X[0]
    for t in range(1, X.shape[0]):
        u, _, vt = np.linalg.svd(X[t].T @ out[t - 1])
        out[t] = X[t] @ (u @ vt)
    return out


def posthoc_ratios(stream: np.ndarray, truth: np.ndarray, windows: Sequence[int],
                   burn: int, feeds: Sequence[str] = FEEDS) -> np.ndarray:
    """MSD of SSR applied post hoc over the stream's MSD, ``(len(feeds), len(windows))``.

    SSR is the paper's operator (dot affinity, linear combination) on the
    aligned stream, from its first frame; both MSDs are over frames
    ``>= burn``, where the window is full.
    """
    X = aligned_stream(stream)
    base = float(np.mean(manifold.dist_proj(stream[burn:], truth[burn:]) ** 2))
    out = np.empty((len(feeds), len(windows)))
    for i, feed in enumerate(feeds):
        for j, k in enumerate(windows):
            reg = selfexpr.SSR(window=int(k), feed=feed)
            y = np.stack([reg.step(x) for x in X])
            d = manifold.dist_proj(manifold.orthonormalize(y[burn:]), truth[burn:])
            out[i, j] = float(np.mean(d * d)) / base
    return out


def diagnostic_run(traj: trajectories.Trajectory, loop: str, seed: int,
                   windows: Sequence[int]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A stream without regularizer, its diagnosis, and SSR post hoc on it.

    Returns the stream's per-frame deviation and the arrays ``diagnosis``
    (:data:`sweep.vocab.DIAGNOSIS_LAYOUT`), ``posthoc`` (:func:`posthoc_ratios` over
    ``windows``, which ``posthoc_windows`` records) and
    ``posthoc_at_prediction`` (``(len(FEEDS),)``: the measured ratio at the
    diagnosed best window of each feed, NaN where that is not finite). The
    first quarter of the stream is a burn-in, left out of both the diagnosis
    and the measurement.
    """
    if loop == "open":
        stream = traj.observed
    else:
        fr = trajectories.frames(traj, TOKENS_PER_FRAME, TOKEN_NOISE, rng=seed + 1_000_003,
                                 source="observed")
        model = make_model(loop, traj.n, traj.r, traj.truth[0], seed)
        stream = toy_recurrent.run(model, fr, keep_readouts=True).readouts
    burn = traj.T // 4
    dev = manifold.dist_proj(stream, traj.truth)
    d = theory.diagnose(stream[burn:], n_boot=DIAG_BOOT, rng=seed)
    diagnosis = diagnosis_array(d, DIAGNOSIS_LAYOUT, tangent_dim=traj.r * (traj.n - traj.r))
    posthoc = posthoc_ratios(stream, traj.truth, windows, burn)
    at_pred = np.full(len(FEEDS), np.nan)
    grid = [int(k) for k in windows]
    for i, feed in enumerate(FEEDS):
        k = d.best_window[feed]
        if not math.isfinite(k):
            continue
        # A predicted window on the grid was measured there (the same run, the same bits).
        at_pred[i] = (posthoc[i, grid.index(int(k))] if int(k) in grid else
                      posthoc_ratios(stream, traj.truth, [int(k)], burn, (feed,))[0, 0])
    arrays = {
        "diagnosis": diagnosis,
        "posthoc": posthoc,
        "posthoc_windows": np.asarray(windows, dtype=np.float64),
        "posthoc_at_prediction": at_pred,
    }
    return np.asarray(dev), arrays
