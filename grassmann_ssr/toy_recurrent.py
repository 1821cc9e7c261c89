"""A small recurrent reconstructor shaped like CUT3R, with a regularizer hook.

The paper's forward pass (Sec. 3.2) is ``F_t = Enc(I_t)``,
``[S_t, Y_t] = Interaction(S_{t-1}, F_t)``, ``Head(Y_t)``; Algorithm 1 applies
SSR to ``S_t`` after the update, and the corrected state is what the next step
receives. This module implements that loop with three Interaction modes behind
one interface, so that the drift of the state arises from the recurrence
itself (noise, occlusion, low texture entering through the tokens), not only
from noise added to the states:

``"tracker"`` (:class:`ToyTracker`)
    The state is an orthonormal basis ``(n, r)`` updated by one power
    iteration on an exponentially forgotten rank-r memory plus the frame's
    token covariance. Per frame ``O(m n r)``; no ``n x n`` matrix is formed.
``"attention"`` (:class:`ToyAttention`)
    A CUT3R-like token state ``(N, D)``, ``D = n``, updated by cross-attention
    to the frame tokens with a residual and an RMS normalisation; the update
    overwrites the state (CUT3R) or is gated per state token (TTT3R). Per frame
    ``O(N m D)`` (with ``N <= m``, see :class:`ToyAttention`).
``"factorization"`` (:class:`ToyFactorization`)
    A streaming reconstructor for orthographic structure from motion: the
    state ``L`` ``(n, r)`` is a square root of the rank-r truncation of the
    exponentially forgotten second moment of the views (sequential
    factorization [6]_); its span estimates the affine shape of the n points
    [7]_. Per frame ``O(n (r + m)^2)``. Its frames are the ``m = 2`` rows of
    one view, fewer than ``r = 3``: a model with memory (``has_memory``)
    accepts such frames.

The frames of :func:`grassmann_ssr.trajectories.frames` are already tokens: the
encoder is the identity (plus validation). Equations, the choice of the
normalisation and the measured convergence are in ``docs/testbed.md``
(Propositions TB6-TB17); the factorization model in ``docs/real_motion.md``.

References
----------
.. [1] H. Deng, Y. Mao, Y. He, Y. Dai, "Self-Expressive Sequence
   Regularization: A Training-Free Approach for Streaming 3D Reconstruction",
   2026 (Sec. 3.2, Algorithm 1).
.. [2] Q. Wang, Y. Zhang, A. Holynski, A. A. Efros, A. Kanazawa, "Continuous
   3D Perception Model with Persistent State" (CUT3R), CVPR 2025.
.. [3] X. Chen, Y. Chen, Y. Xiu, A. Geiger, A. Chen, "TTT3R: 3D Reconstruction
   as Test-Time Training", ICLR 2026.
.. [4] B. Zhang, R. Sennrich, "Root Mean Square Layer Normalization",
   NeurIPS 2019.
.. [5] G. H. Golub, C. F. Van Loan, "Matrix Computations", 4th ed., Johns
   Hopkins University Press, 2013, Sec. 8.2.4 (orthogonal iteration).
.. [6] T. Morita, T. Kanade, "A Sequential Factorization Method for
   Recovering Shape and Motion from Image Streams", IEEE TPAMI 19(8),
   858-867, 1997.
.. [7] C. Tomasi, T. Kanade, "Shape and Motion from Image Streams under
   Orthography: a Factorization Method", IJCV 9(2), 137-154, 1992.
   :doi:`10.1007/BF00129684`
.. [8] C. Davis, W. M. Kahan, "The Rotation of Eigenvectors by a
   Perturbation. III", SIAM J. Numer. Anal. 7(1), 1-46, 1970 (the direct
   rotation). :doi:`10.1137/0707001`
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import manifold
from ._lapack import singular_values, svd_thin
from ._validation import (
    as_generator,
    check_dims,
    check_int,
    check_positive,
    check_range,
    choice,
)
from .selfexpr import StreamingRegularizer
from .trajectories import Frames

__all__ = [
    "MODES",
    "PreparedStream",
    "RunResult",
    "StepOutput",
    "ToyAttention",
    "ToyFactorization",
    "ToyTracker",
    "make_model",
    "prepare_stream",
    "run",
]

Array = NDArray[np.float64]

# Frames per batch of the deviations that run() measures (a buffer of 2 x 64 bases).
_DEV_CHUNK = 64

#: Interaction modes of :func:`make_model`.
MODES = ("tracker", "attention", "factorization")
#: Update rules of :class:`ToyAttention`.
UPDATES = ("overwrite", "gated")


@dataclass(frozen=True)
class StepOutput:
    """What one step of a toy model produced.

    Attributes
    ----------
    state : ndarray, shape state_shape
        The state passed on to the next step (after the regularizer).
    raw_state : ndarray, shape state_shape
        The Interaction's output, before the regularizer.
    readout, raw_readout : ndarray, shape (n, r)
        Orthonormal bases of the Grassmann read-out of ``state`` / ``raw_state``.
    Y : ndarray, shape (m_valid, r) or None
        Output tokens (coefficients of the valid tokens in the raw read-out).
    reconstruction : ndarray, shape (m_valid, n) or None
        ``Head(Y_t)``.
    recon_error : float
        ``||F_t - Head(Y_t)||_F / ||F_t||_F`` over the valid tokens (0 for an
        all-zero frame); NaN on a skipped frame.
    weights : ndarray or None
        A copy of the regularizer's ``last_weights``; None if it was not called
        (a skipped frame; a :class:`ToyFactorization` memory of rank below r).
    updated : bool
        False on a skipped frame (state unchanged, regularizer not called).
    """

    state: Array
    raw_state: Array
    readout: Array
    raw_readout: Array
    Y: Array | None
    reconstruction: Array | None
    recon_error: float
    weights: NDArray[Any] | None
    updated: bool


class _ToyModel(ABC):
    """Shared machinery: validation, the skip policy, the regularizer hook, the head.

    A model declares ``has_memory``: True when its state enters its own update,
    so that a frame with fewer tokens than the rank (``m < r``, e.g. the two
    rows of an orthographic view of a 3-dimensional shape) adds to what the
    state already holds. Such frames are accepted by a model with memory and
    rejected by one without (docs/testbed.md, Proposition TB17). The default
    is False, so a new model must opt in.
    """

    mode: str = ""
    has_memory: bool = False
    # True where _interaction's basis IS readout(S_new), computed by readout's own code
    # on that very array: step then reuses it as the raw read-out (the same bytes).
    # False for ToyTracker, whose basis is the state itself, not orth(state).
    _head_is_readout: bool = False

    def __init__(self, n: int, r: int) -> None:
        self.n, self.r = check_dims(n, r)
        self._S0: Array
        self._S: Array

    # -- interface -----------------------------------------------------------------------
    @property
    def state_shape(self) -> tuple[int, ...]:
        """Shape of the state."""
        return tuple(self._S0.shape)

    @property
    def state(self) -> Array:
        """A copy of the current state."""
        return self._S.copy()

    def reset(self) -> None:
        """Return to the initial state (drawn once, at construction)."""
        self._S = self._S0.copy()

    @abstractmethod
    def readout(self, S: ArrayLike) -> Array:
        """The Grassmann read-out of a state, an ``(n, r)`` orthonormal basis."""

    @abstractmethod
    def _interaction(self, S: Array, F: Array) -> tuple[Array, Array, Array]:
        """One recurrent update from state ``S`` and valid tokens ``F``: ``(S_new, Y, B)``.

        ``B`` is the head's orthonormal basis, ``Y = F B`` the output tokens.
        """

    def encode(self, tokens: ArrayLike, token_mask: ArrayLike | None = None) -> Array:
        """Enc: validate a frame of tokens and return its valid tokens as float64.

        Parameters
        ----------
        tokens : array_like, shape (m, n)
            One frame, ``m >= 1``; ``m >= r`` unless the model has memory
            (:attr:`has_memory`).
        token_mask : array_like of bool, shape (m,), optional
            False for missing tokens (dropped before the Interaction).

        Returns
        -------
        ndarray, shape (m_valid, n)

        Raises
        ------
        ValueError
            On a wrong shape or width, no token, ``m < r`` for a model
            without memory, or non-finite valid tokens.
        """
        F = np.asarray(tokens)
        if F.dtype.kind not in "fiu":
            raise TypeError(f"tokens: expected a real numeric array, got dtype {F.dtype}")
        if F.ndim != 2 or F.shape[1] != self.n:
            raise ValueError(
                f"tokens: expected shape (m, n) with n={self.n}, got {F.shape}"
            )
        self._check_token_count(F.shape[0], "tokens", f"got m={F.shape[0]}")
        if token_mask is not None:
            mk = np.asarray(token_mask)
            if mk.dtype != bool or mk.shape != (F.shape[0],):
                raise ValueError(
                    f"token_mask: expected a bool array of shape ({F.shape[0]},), got "
                    f"dtype {mk.dtype} and shape {mk.shape}"
                )
            F = F[mk]
        F = F.astype(np.float64, copy=True)
        if not np.isfinite(F).all():
            raise ValueError("tokens: expected finite valid tokens, got NaN or Inf")
        return F

    def _regularizable(self, S_raw: Array) -> bool:
        """Whether the regularizer is called on this state (always, unless a model says not)."""
        return True

    def _regularize(self, S_raw: Array, regularizer: StreamingRegularizer) -> Array:
        """The hook of Algorithm 1: the regularizer's output for ``S_raw``, validated.

        A model whose state is not what a regularizer expects overrides this
        (:class:`ToyFactorization` with ``regularize_on="basis"``).
        """
        return _finite_of_shape(
            regularizer.step(S_raw.copy()), S_raw.shape, "regularizer", "state"
        )

    def _readout_failed(self, exc: ValueError) -> ValueError:
        """The error for a regularizer output whose read-out failed (one wording everywhere)."""
        return ValueError(
            f"regularizer: expected a state with a rank-{self.r} read-out, got one whose "
            f"read-out failed ({exc}); the model state is unchanged"
        )

    def _check_token_count(self, m: int, name: str, got: str) -> None:
        """``m`` tokens per frame: at least one, and at least r without memory."""
        if m < 1:
            raise ValueError(f"{name}: expected m >= 1 tokens per frame, {got}")
        if m < self.r and not self.has_memory:
            raise ValueError(
                f"{name}: expected m >= r={self.r} tokens per frame ({type(self).__name__} "
                f"has no memory to hold the directions a frame does not span), {got}"
            )

    def step(
        self,
        tokens: ArrayLike,
        *,
        valid: bool = True,
        token_mask: ArrayLike | None = None,
        regularizer: StreamingRegularizer | None = None,
    ) -> StepOutput:
        """One step of Algorithm 1: Enc, Interaction, Head, then the regularizer.

        Parameters
        ----------
        tokens : array_like, shape (m, n)
            The frame's tokens ``F_t``.
        valid : bool, optional
            The update mask (CUT3R). False skips the frame: the state is
            unchanged, the regularizer is not called and ``tokens`` is not
            read. A frame whose ``token_mask`` is all False is skipped too.
        token_mask : array_like of bool, shape (m,), optional
            False for missing tokens.
        regularizer : selfexpr.StreamingRegularizer, optional
            Applied to ``S_t`` after the Interaction; its output is the state
            the next step receives, and its ``last_weights`` are copied.
            :class:`ToyFactorization` does not call it while its memory has
            rank below r.

        Returns
        -------
        StepOutput

        Raises
        ------
        ValueError
            On bad tokens (see :meth:`encode`), or a regularizer output of the
            wrong shape or with non-finite entries.
        """
        return self._step(tokens, valid, token_mask, regularizer, raw_readout=True)

    def _step(
        self,
        tokens: ArrayLike,
        valid: bool,
        token_mask: ArrayLike | None,
        regularizer: StreamingRegularizer | None,
        raw_readout: bool,
        valid_tokens: Array | None = None,
    ) -> StepOutput:
        """:meth:`step`; with ``raw_readout=False`` the raw read-out is left out (None)
        where the Interaction's basis is not the read-out (for :func:`run` without raw
        deviations: one read-out per step less, the same state and read-out).

        ``valid_tokens``: the frame's valid tokens, already masked and checked finite by
        :func:`run` (whose stream :func:`prepare_stream` validated), which :meth:`encode`
        would only check and copy again.
        """
        S_prev = self._S
        if valid and token_mask is not None and not np.asarray(token_mask).any():
            valid = False  # nothing observed: the same as a masked frame
        if not valid:
            B = self.readout(S_prev)
            return StepOutput(
                S_prev.copy(), S_prev.copy(), B, B.copy(), None, None, float("nan"), None, False
            )
        if valid_tokens is None:
            F = self.encode(tokens, token_mask)
        else:  # a fresh array (boolean indexing copies): no second copy
            F = valid_tokens.astype(np.float64, copy=False)
        S_raw, Y, B_head = self._interaction(S_prev, F)
        # Head: rebuild the tokens from their coefficients in the Interaction's basis.
        recon = Y @ B_head.T
        nF = _frobenius(F)
        err = _frobenius(F - recon) / nF if nF > 0 else 0.0
        weights = None
        if regularizer is not None and self._regularizable(S_raw):
            S_new = self._regularize(S_raw, regularizer)
            lw = regularizer.last_weights
            weights = None if lw is None else np.array(lw, dtype=np.float64, copy=True)
        else:
            S_new = S_raw
        # The read-out is always computed by readout() from the state itself, so that a
        # regularizer returning the same bytes gives the same read-out bytes; where the
        # Interaction's basis is that very computation (_head_is_readout), it is reused.
        if self._head_is_readout:
            B_raw = B_head
        else:
            B_raw = self.readout(S_raw) if raw_readout or S_new is S_raw else None
        if S_new is S_raw:
            B = B_raw
        else:
            try:
                B = self.readout(S_new)
            except ValueError as exc:  # e.g. a linear combination of bases that cancels
                raise self._readout_failed(exc) from None
        self._S = S_new.copy()
        return StepOutput(S_new.copy(), S_raw, B, B_raw, Y, recon, err, weights, True)


def _frobenius(X: Array) -> float:
    """``float(numpy.linalg.norm(X))`` for a float64 array, by numpy's own formula.

    ``sqrt(x . x)`` over the flattened array, as ``numpy.linalg.norm`` computes the
    Frobenius norm (the same bits), without its per-call dispatch: twice per step.
    """
    x = X.ravel(order="K")
    return math.sqrt(x.dot(x))


def _finite_of_shape(a: ArrayLike, shape: tuple[int, ...], name: str, what: str) -> Array:
    """``a`` as float64 (not copied if it is), finite and of ``shape``; else a ValueError.

    ``name`` is the argument (``"init"``, ``"regularizer"``) and ``what`` the
    word for the value in the message (``"array"``, ``"state"``).
    """
    S = np.asarray(a, dtype=np.float64)
    if S.shape != shape or not np.isfinite(S).all():
        raise ValueError(
            f"{name}: expected a finite {what} of shape {shape}, got shape {S.shape}"
            + ("" if S.shape != shape else " with NaN or Inf")
        )
    return S


def _finite_init(init: ArrayLike, shape: tuple[int, int]) -> Array:
    """An initial state given by the user: a finite float64 copy of the state's shape."""
    return _finite_of_shape(np.array(init, dtype=np.float64, copy=True), shape, "init", "array")


class ToyTracker(_ToyModel):
    """Subspace tracker: the state is an orthonormal basis of G(n, r).

    Parameters
    ----------
    n, r : int
        Ambient and subspace dimension, ``1 <= r < n``.
    gamma : float, optional
        Forgetting factor of the memory, ``> 0`` (larger: longer memory).
    init : array_like, shape (n, r), optional
        Initial state (orthonormal). Default: a Haar point drawn from ``rng``.
    rng : numpy.random.Generator, int or None, optional
        Source of the initial state.

    Notes
    -----
    Interaction (one orthogonal iteration [5]_ on the memory
    ``M_t = gamma S_{t-1} S_{t-1}^T + F_t^T F_t / m``, applied to ``S_{t-1}``
    without forming it):

    .. math:: S_t = \\mathrm{orth}\\big(\\gamma S_{t-1} (S_{t-1}^T S_{t-1})
              + F_t^T (F_t S_{t-1}) / m\\big),\\quad Y_t = F_t S_t,\\quad
              \\mathrm{Head}(Y_t) = Y_t S_t^T,

    ``orth`` the QR basis with ``diag(R) > 0`` (``manifold.orthonormalize``),
    ``m`` the number of valid tokens. ``S_{t-1}^T M_t S_{t-1}`` is positive
    definite for ``gamma > 0``, so the update never loses rank. Cost
    ``O(m n r + n r^2) = O(m n r)`` for ``m >= r``. If a regularizer returns a
    non-orthonormal basis (a linear combination of bases), the memory term
    ``S (S^T S) = (S S^T) S`` uses it as is: a shrunken state carries less
    memory. The read-out is ``orth(S)``. docs/testbed.md, Propositions TB6, TB7.

    Examples
    --------
    >>> import numpy as np
    >>> from grassmann_ssr.trajectories import make_trajectory, frames
    >>> tr = make_trajectory("static", 8, 2, 60, rng=0)
    >>> res = run(ToyTracker(8, 2, rng=1), frames(tr, m=16, noise=0.0, rng=2))
    >>> bool(res.deviations[-1] < 1e-8)
    True
    """

    mode = "tracker"
    has_memory = True  # gamma S S^T is part of every update (gamma > 0)

    def __init__(
        self,
        n: int,
        r: int,
        *,
        gamma: float = 0.9,
        init: ArrayLike | None = None,
        rng: np.random.Generator | int | None = None,
    ) -> None:
        super().__init__(n, r)
        self.gamma = check_positive(gamma, "gamma", allow_zero=False)
        if init is None:
            S0 = manifold.random_point(self.n, self.r, rng=as_generator(rng))
        else:
            S0 = manifold.check_basis(init, "init").copy()
            if S0.shape != (self.n, self.r):
                raise ValueError(f"init: expected shape ({self.n}, {self.r}), got {S0.shape}")
        self._S0 = S0
        self._S = S0.copy()

    def readout(self, S: ArrayLike) -> Array:
        """Orthonormal basis of the state's span, ``orth(S)``, shape (n, r)."""
        return manifold.orthonormalize(S)

    def _interaction(self, S: Array, F: Array) -> tuple[Array, Array, Array]:
        m = F.shape[0]
        # Power step on gamma S S^T + F^T F / m, right-multiplied by S: O(n r^2 + m n r).
        A = self.gamma * (S @ (S.T @ S)) + F.T @ (F @ S) / m
        S_new = manifold.orthonormalize(A)
        Y = F @ S_new  # coefficients of the tokens in the new basis
        return S_new, Y, S_new


def _rms_norm(X: Array, eps: float) -> Array:
    """Row-wise RMS normalisation ``x / sqrt(mean(x^2) + eps)`` (scale only, [4]_)."""
    # The mean as numpy.mean computes it (the sum, then one division by the count),
    # without its per-call dispatch: twice per step of an attention model.
    return X / np.sqrt((X * X).sum(axis=-1, keepdims=True) / X.shape[-1] + eps)


def _sigmoid(x: Array) -> Array:
    # Two branches, so exp never overflows for logits of either sign.
    out = np.empty_like(x)
    pos = x >= 0
    out[pos] = 1.0 / (1.0 + np.exp(-x[pos]))
    ex = np.exp(x[~pos])
    out[~pos] = ex / (1.0 + ex)
    return out


class ToyAttention(_ToyModel):
    """CUT3R-like token state updated by cross-attention to the frame tokens.

    Parameters
    ----------
    n, r : int
        Token width ``D = n`` and read-out rank ``r``, ``1 <= r < n``.
    N : int, optional
        Number of state tokens, ``N >= r``. Default ``4 r``.
    update : {"overwrite", "gated"}, optional
        ``"overwrite"`` (CUT3R: the new state replaces the old on every valid
        frame) or ``"gated"`` (TTT3R: per-token gate).
    temperature : float, optional
        Softmax temperature ``tau > 0``.
    positional : float, optional
        Scale of the fixed per-token query embedding ``P`` (``>= 0``). It keeps
        the state tokens distinct; 0 gives content-only queries, under which
        the tokens synchronise and the state loses rank over long streams
        (docs/testbed.md, Proposition TB11).
    eps : float, optional
        The RMS normalisation's epsilon (``>= 0``).
    init : array_like, shape (N, n), optional
        Initial state (finite), used as given; e.g. ``Z @ U.T`` to start in
        ``span U`` and skip the convergence transient. Default: seeded
        Gaussian tokens of unit RMS.
    rng : numpy.random.Generator, int or None, optional
        Source of the initial state and of ``P`` (fixed weights, no training);
        ``P`` is the same with or without ``init``.

    Notes
    -----
    Interaction, with ``S = S_{t-1}`` (N, D) and ``F = F_t`` (m, D):

    .. math:: L = (S + P) F^T / (\\tau \\sqrt{D}),\\quad A = \\mathrm{softmax}_{rows}(L),
              \\quad S_{new} = \\mathrm{RMS}(S + A F),

    ``RMS(x) = x / sqrt(mean(x^2) + eps)`` per row. Overwrite: ``S_t = S_new``.
    Gated: ``beta_i = sigmoid(mean_j L_ij)``, ``S_t = beta S_new + (1 - beta)
    S_{t-1}`` (row-wise). The projections are the identity (a trained model has
    learned ``W_q, W_k, W_v``; identity values keep the updates in the span of
    the tokens, so the ground truth stays comparable, and keep the cost at
    ``O(N m D)``). RMS normalisation multiplies each row by a positive number,
    which leaves the row span unchanged; LayerNorm's mean-centring would
    right-multiply by ``I - 11^T / D``, projecting every subspace onto the
    complement of the all-ones vector. The read-out is the top-r right
    singular subspace of ``S_t`` (O(N D min(N, D)), within ``O(N m D)`` when
    ``N <= m``); ``Y_t = F_t B_t`` with ``B_t`` that read-out, ``Head(Y_t) =
    Y_t B_t^T``. docs/testbed.md, Propositions TB8-TB10.

    Examples
    --------
    >>> from grassmann_ssr.trajectories import make_trajectory, frames
    >>> tr = make_trajectory("static", 8, 2, 200, rng=0)
    >>> res = run(ToyAttention(8, 2, rng=1), frames(tr, m=16, noise=0.0, rng=2))
    >>> bool(res.deviations[-1] < 1e-10)
    True
    """

    mode = "attention"
    has_memory = True  # the residual S + A F (and the gate) carries the previous state
    _head_is_readout = True  # _interaction's B = readout(S_new)

    def __init__(
        self,
        n: int,
        r: int,
        *,
        N: int | None = None,
        update: str = "overwrite",
        temperature: float = 1.0,
        positional: float = 1.0,
        eps: float = 1e-12,
        init: ArrayLike | None = None,
        rng: np.random.Generator | int | None = None,
    ) -> None:
        super().__init__(n, r)
        if N is None:
            N = 4 * self.r
        self.N = check_int(N, "N")
        if self.N < self.r:
            raise ValueError(f"N: expected an int >= r={self.r} state tokens, got {self.N}")
        self.update = choice(update, UPDATES, "update")
        self.temperature = check_positive(temperature, "temperature", allow_zero=False)
        self.positional = check_positive(positional, "positional")
        self.eps = check_positive(eps, "eps")
        g = as_generator(rng)
        # Initial state: seeded "learnable tokens", RMS-normalised like every later state.
        self._S0 = _rms_norm(g.standard_normal((self.N, self.n)), self.eps)
        self.P = positional * _rms_norm(g.standard_normal((self.N, self.n)), self.eps)
        if init is not None:
            self._S0 = _finite_init(init, (self.N, self.n))
        self._S = self._S0.copy()

    def readout(self, S: ArrayLike) -> Array:
        """Top-r right singular subspace of the state, an (n, r) orthonormal basis."""
        X = np.asarray(S, dtype=np.float64)
        if X.shape != (self.N, self.n):
            raise ValueError(f"S: expected shape ({self.N}, {self.n}), got {X.shape}")
        _, _, Vt = svd_thin(X)
        return Vt[: self.r].T.copy()

    def logits(self, S: ArrayLike, F: ArrayLike) -> Array:
        """Cross-attention logits ``(S + P) F^T / (tau sqrt(D))``, shape (N, m)."""
        return (np.asarray(S) + self.P) @ np.asarray(F).T / (
            self.temperature * math.sqrt(self.n)
        )

    def _interaction(self, S: Array, F: Array) -> tuple[Array, Array, Array]:
        L = self.logits(S, F)  # O(N m D)
        A = np.exp(L - L.max(axis=1, keepdims=True))  # stable softmax over the frame tokens
        A /= A.sum(axis=1, keepdims=True)
        S_new = _rms_norm(S + A @ F, self.eps)  # residual, then scale-only normalisation
        if self.update == "gated":
            beta = _sigmoid(L.mean(axis=1))[:, None]
            S_new = beta * S_new + (1.0 - beta) * S
        B = self.readout(S_new)
        return S_new, F @ B, B


#: Representatives of :class:`ToyFactorization`'s state (how ``L_t`` is aligned to ``L_(t-1)``).
ALIGNS = ("rotation", "sign")
#: Where a regularizer acts on :class:`ToyFactorization`'s state.
REGULARIZE_ON = ("state", "basis")


class ToyFactorization(_ToyModel):
    """Streaming rank-r factorization: the state is a square root of a forgotten second moment.

    The streaming reconstructor of orthographic structure from motion
    (sequential factorization [6]_): the frame's tokens ``W_t`` (m, n) are the
    centred 2D rows of an orthographic view of n points, and the state
    ``L_t`` (n, r) keeps the rank-r truncation of the exponentially forgotten
    second moment of the views, whose column space estimates the affine shape
    ``span X_t`` (docs/real_motion.md).

    Parameters
    ----------
    n, r : int
        Number of points ``n = P`` and rank ``r`` (3 for 3D shapes),
        ``1 <= r < n``.
    lam : float, optional
        Forgetting factor ``lambda`` in [0, 1]. ``lam = 0`` keeps no memory
        (each frame alone; such a model needs ``m >= r`` tokens per frame),
        ``lam = 1`` forgets nothing.
    align : {"rotation", "sign"}, optional
        The representative of ``L_t`` among the ``L Q`` (Q orthogonal) with
        the same ``L L^T``: "rotation" the one closest to ``L_(t-1)``
        (orthogonal Procrustes: continuous through crossings of the
        singular values), "sign" ``U_r diag(s_r)`` with each column's sign
        agreeing with ``L_(t-1)`` (columns are the singular pairs, their norms
        the square roots of the memory's eigenvalues). The model itself
        depends on ``L L^T`` only; a regularizer that combines states
        linearly sees the difference.
    regularize_on : {"state", "basis"}, optional
        Where the regularizer of :func:`run` acts. "state": on ``L_t`` itself,
        as Algorithm 1 applies SSR to the state (a regularizer that needs
        orthonormal bases rejects it). "basis": on the polar factor ``B_t``
        of ``L_t = B_t H_t``, the read-out; the regularizer's subspace gets the
        memory back as ``L' = B' H_t``, ``B'`` the basis of that subspace
        closest to ``B_t`` (Notes).
    init : array_like, shape (n, r), optional
        The initial state ``L_0`` (finite, any rank). Default zeros: no memory.
    rng : numpy.random.Generator, int or None, optional
        Source of the completion basis ``E`` (a Haar point of G(n, r)) that
        completes the read-out while the memory has rank below r.

    Notes
    -----
    Interaction: with ``U s V^T`` the SVD of ``[sqrt(lam) L_(t-1), W_t^T]``
    (n, r + m) and ``s`` truncated to its top r values (values at rounding,
    ``<= n eps s_1``, set to 0),

    .. math:: L_t = U_r \\mathrm{diag}(s_r) Q_t,\\qquad
              L_t L_t^T = [\\lambda L_{t-1} L_{t-1}^T + W_t^T W_t]_r,

    ``[.]_r`` the best rank-r approximation (Eckart-Young) and ``Q_t`` the
    alignment (``align``). Read-out: the polar factor ``B`` of ``L = B H``
    (``B = U V^T`` from the thin SVD of L), an orthonormal basis of
    ``span L``; where L has rank k < r its ``r - k`` missing columns of U are
    the top left singular vectors of ``(I - U_k U_k^T) E``. ``Y_t = W_t B_t``,
    ``Head(Y_t) = Y_t B_t^T`` (its error is the part of the view outside the
    estimated shape). With ``regularize_on="basis"`` the regularizer gets
    ``B_t``, and its output ``X`` is mapped to ``L' = B' H_t`` with
    ``B' = orth(X) Q``, Q orthogonal and closest to ``B_t``: ``L' = R L_t``,
    ``R`` the direct rotation from ``span L_t`` to ``span X``, so the
    memory's eigenvalues are kept and only its subspace moves. The regularizer
    is not called while the memory has rank below r (its read-out is then
    partly the completion). Cost per frame ``O(n (r + m)^2)``; no ``n x n``
    matrix is formed. docs/real_motion.md, Propositions RM4-RM11.

    Examples
    --------
    >>> import numpy as np
    >>> from grassmann_ssr import manifold
    >>> X = np.random.default_rng(0).standard_normal((8, 3))      # a rigid shape, 8 points
    >>> X -= X.mean(axis=0)
    >>> a = 0.1 * np.arange(4)                                     # the camera turns 0.1 rad/frame
    >>> views = [np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0]]) @ X.T for t in a]
    >>> res = run(ToyFactorization(8, 3, lam=0.9, rng=1), np.array(views),
    ...           truth=np.broadcast_to(manifold.orthonormalize(X), (4, 8, 3)))
    >>> bool(res.deviations[-1] < 1e-12)            # two distinct views span the shape
    True
    """

    mode = "factorization"
    _head_is_readout = True  # _interaction's B = readout(L), by _polar as readout computes it

    def __init__(
        self,
        n: int,
        r: int,
        *,
        lam: float = 0.9,
        align: str = "rotation",
        regularize_on: str = "state",
        init: ArrayLike | None = None,
        rng: np.random.Generator | int | None = None,
    ) -> None:
        super().__init__(n, r)
        self.lam = check_range(lam, "lam", 0.0, 1.0)
        self.align = choice(align, ALIGNS, "align")
        self.regularize_on = choice(regularize_on, REGULARIZE_ON, "regularize_on")
        self.completion = manifold.random_point(self.n, self.r, rng=as_generator(rng))
        self._tol = self.n * float(np.finfo(np.float64).eps)  # relative rank tolerance
        shape = (self.n, self.r)
        self._S0 = np.zeros(shape) if init is None else _finite_init(init, shape)
        self._S = self._S0.copy()
        # (L, B, H, rank L) of the last Interaction, L = B H: _regularizable and the basis
        # path of _regularize reuse the factors of the very array they get instead of
        # another SVD.
        self._raw_polar: tuple[Array, Array, Array, int] | None = None

    @property
    def has_memory(self) -> bool:  # type: ignore[override]
        """True for ``lam > 0``: the previous state enters every update."""
        return self.lam > 0

    # -- the state's factors -------------------------------------------------------------
    def _rank(self, s: Array) -> int:
        """Numerical rank from singular values in descending order (0 for all zeros)."""
        return int(np.sum(s > self._tol * s[0])) if s[0] > 0 else 0

    def _polar(self, L: Array) -> tuple[Array, Array, int]:
        """``L = B H`` and ``rank L``: B (n, r) orthonormal, spanning ``span L`` completed by
        E; H (r, r) >= 0."""
        U, s, Vt = svd_thin(L)
        k = self._rank(s)
        if k < self.r:
            s = np.where(np.arange(self.r) < k, s, 0.0)
            Uk = U[:, :k]
            # The directions of E farthest from span L complete the basis (rank of the
            # projected E is >= r - k, since E has rank r).
            R = self.completion - Uk @ (Uk.T @ self.completion)
            U = np.concatenate([Uk, svd_thin(R)[0][:, : self.r - k]], 1)
        return U @ Vt, (Vt.T * s) @ Vt, k

    def readout(self, S: ArrayLike) -> Array:
        """The polar factor of the state, an (n, r) orthonormal basis of its span (completed).

        Defined for every state: where ``L`` has rank k < r (``L_0 = 0``, one
        view seen) its span is completed by the ``r - k`` directions of the
        completion basis farthest from it (class Notes).
        """
        L = np.asarray(S, dtype=np.float64)
        if L.shape != (self.n, self.r):
            raise ValueError(f"S: expected shape ({self.n}, {self.r}), got {L.shape}")
        return self._polar(L)[0]

    def _interaction(self, S: Array, F: Array) -> tuple[Array, Array, Array]:
        X = np.concatenate([np.sqrt(self.lam) * S, F.T], axis=1)  # (n, r + m)
        U, s, _ = svd_thin(X)
        s = s[: self.r]
        # Directions at rounding level are absent, exactly: the memory's rank is explicit.
        s = np.where(s > self._tol * s[0], s, 0.0) if s[0] > 0 else s
        L = U[:, : self.r] * s
        if self.align == "rotation":
            L = manifold.align(L, S)
        else:
            sign = np.sign(np.sum(L * S, axis=0))
            L = L * np.where(sign == 0, 1.0, sign)
        # readout(L) is _polar(L)[0] (L is already a float64 array of the state's shape).
        B, H, k = self._polar(L)
        self._raw_polar = (L, B, H, k)
        return L, F @ B, B

    def _regularizable(self, S_raw: Array) -> bool:
        # A memory of rank < r has no r-dimensional estimate yet (its read-out is partly
        # the completion basis): a regularizer would average that arbitrary completion
        # into later states, so it is not called until the memory has full rank.
        cached = self._raw_polar
        if cached is not None and cached[0] is S_raw:
            return cached[3] == self.r  # the rank _polar found, by the same _rank test
        return self._rank(singular_values(S_raw)) == self.r

    def _regularize(self, S_raw: Array, regularizer: StreamingRegularizer) -> Array:
        if self.regularize_on == "state":
            try:
                out = regularizer.step(S_raw.copy())
            except ValueError as exc:
                raise ValueError(
                    f"regularizer: rejected the state L_t ({exc}); the state of "
                    "ToyFactorization is a weighted basis (its columns carry the memory's "
                    "energy), so a regularizer that needs orthonormal bases must act on its "
                    "polar factor: ToyFactorization(..., regularize_on='basis')"
                ) from exc
            return _finite_of_shape(out, S_raw.shape, "regularizer", "state")
        cached = self._raw_polar
        B, H = cached[1:3] if cached is not None and cached[0] is S_raw else self._polar(S_raw)[:2]
        # A copy: B may also be the step's raw read-out, which the regularizer must not touch.
        X = _finite_of_shape(regularizer.step(B.copy()), B.shape, "regularizer", "state")
        try:
            Y = manifold.orthonormalize(X)
        except ValueError as exc:
            raise self._readout_failed(exc) from None
        return manifold.align(Y, B) @ H


def make_model(
    mode: str, n: int, r: int, **kwargs: Any
) -> ToyTracker | ToyAttention | ToyFactorization:
    """Build a toy model by mode name.

    Parameters
    ----------
    mode : {"tracker", "attention", "factorization"}
    n, r : int
    **kwargs
        Passed to :class:`ToyTracker`, :class:`ToyAttention` or
        :class:`ToyFactorization`.

    Returns
    -------
    ToyTracker, ToyAttention or ToyFactorization

    Raises
    ------
    ValueError
        On an unknown mode.

    Examples
    --------
    >>> make_model("attention", 6, 2, N=4, update="gated", rng=0).state_shape
    (4, 6)
    """
    cls = {"tracker": ToyTracker, "attention": ToyAttention, "factorization": ToyFactorization}
    return cls[choice(mode, MODES, "mode")](n, r, **kwargs)


@dataclass(frozen=True)
class RunResult:
    """Per-frame outputs of :func:`run`.

    Attributes
    ----------
    deviations : ndarray, shape (T,) or None
        ``dist_proj(readout(S_t), U*(t))`` of the state passed on (after the
        regularizer); None without a truth.
    raw_deviations : ndarray, shape (T,) or None
        The same for the Interaction's output, before the regularizer.
    recon_errors : ndarray, shape (T,)
        Relative reconstruction errors; NaN on skipped frames.
    weights : list of (ndarray or None)
        The regularizer's ``last_weights`` per frame (None where it was not
        called); empty if ``keep_weights`` is False.
    updated : ndarray of bool, shape (T,)
        False on skipped frames.
    states : ndarray, shape ``(T, *state_shape)`` or None
    readouts : ndarray, shape (T, n, r) or None
    final_state : ndarray, shape state_shape
    n_degenerate : int
        The regularizer's ``n_degenerate`` at the end (0 if it has none).
    """

    deviations: Array | None
    raw_deviations: Array | None
    recon_errors: Array
    weights: list[NDArray[Any] | None]
    updated: NDArray[np.bool_]
    states: Array | None
    readouts: Array | None
    final_state: Array
    n_degenerate: int


def _check_model(model: Any) -> None:
    if not isinstance(model, _ToyModel):
        raise TypeError(
            "model: expected a toy model (ToyTracker, ToyAttention, ToyFactorization), got "
            f"{type(model).__name__}"
        )


@dataclass(frozen=True)
class PreparedStream:
    """A token stream checked against a model, with its masks and truth filled in.

    What :func:`prepare_stream` returns and :func:`run` consumes.

    Attributes
    ----------
    tokens : ndarray, shape (T, m, n)
        The frames as given (not copied, not cast).
    valid : ndarray of bool, shape (T,)
        The update mask.
    token_mask : ndarray of bool, shape (T, m)
        The token mask.
    truth : ndarray, shape (T, n, r), or None
        The ground truth, checked as orthonormal bases.
    """

    tokens: NDArray[Any]
    valid: NDArray[np.bool_]
    token_mask: NDArray[np.bool_]
    truth: Array | None


def prepare_stream(
    model: ToyTracker | ToyAttention | ToyFactorization,
    frames: Frames | ArrayLike,
    truth: ArrayLike | None = None,
    *,
    valid: ArrayLike | None = None,
    token_mask: ArrayLike | None = None,
) -> PreparedStream:
    """Check a stream against a model and fill in its defaults (the input half of :func:`run`).

    A :class:`~grassmann_ssr.trajectories.Frames` supplies its own truth and
    masks unless they are given; an array gets no truth and all-True masks.
    Finiteness is not checked here: :func:`run` checks each valid frame's
    valid tokens as it reaches them (its ``nonfinite`` policy), so that no
    temporary of the stream's size is formed.

    Parameters
    ----------
    model, frames, truth, valid, token_mask
        As for :func:`run`.

    Returns
    -------
    PreparedStream

    Raises
    ------
    TypeError
        If ``model`` is not a toy model or ``frames`` not a real numeric array.
    ValueError
        If ``frames`` has the wrong rank or width, ``T = 0``, ``m = 0`` or ``m < r``
        for a model without memory; if ``truth``, ``valid`` or ``token_mask`` have
        the wrong shape, or ``truth`` is not orthonormal.

    Examples
    --------
    >>> from grassmann_ssr.trajectories import make_trajectory, frames
    >>> tr = make_trajectory("smooth", 8, 2, 5, rng=0, speed=0.01)
    >>> st = prepare_stream(make_model("tracker", 8, 2, rng=1), frames(tr, 16, 0.05, rng=2))
    >>> st.tokens.shape, st.valid.all(), st.truth.shape
    ((5, 16, 8), np.True_, (5, 8, 2))
    """
    _check_model(model)
    if isinstance(frames, Frames):
        X = frames.tokens
        valid = frames.valid if valid is None else valid
        token_mask = frames.token_mask if token_mask is None else token_mask
        truth = frames.truth if truth is None else truth
    else:
        X = np.asarray(frames)
    if X.dtype.kind not in "fiu":
        raise TypeError(f"frames: expected a real numeric array, got dtype {X.dtype}")
    if X.ndim != 3:
        raise ValueError(f"frames: expected shape (T, m, n), got {X.shape}")
    T, m, n = X.shape
    if T == 0:
        raise ValueError("frames: expected T >= 1 frames, got T = 0")
    if n != model.n:
        raise ValueError(f"frames: expected token width n={model.n}, got {n} (shape {X.shape})")
    model._check_token_count(m, "frames", f"got m={m} (shape {X.shape})")
    vm = np.ones(T, dtype=bool) if valid is None else np.asarray(valid)
    if vm.dtype != bool or vm.shape != (T,):
        raise ValueError(
            f"valid: expected a bool array of shape ({T},), got dtype {vm.dtype}, "
            f"shape {vm.shape}"
        )
    tm = np.ones((T, m), dtype=bool) if token_mask is None else np.asarray(token_mask)
    if tm.dtype != bool or tm.shape != (T, m):
        raise ValueError(
            f"token_mask: expected a bool array of shape ({T}, {m}), got dtype {tm.dtype}, "
            f"shape {tm.shape}"
        )
    U = None
    if truth is not None:
        U = manifold.check_basis(truth, "truth")
        if U.shape != (T, model.n, model.r):
            raise ValueError(
                f"truth: expected shape ({T}, {model.n}, {model.r}), got {U.shape}"
            )
    return PreparedStream(X, vm, tm, U)


def run(
    model: ToyTracker | ToyAttention | ToyFactorization,
    frames: Frames | ArrayLike,
    regularizer: StreamingRegularizer | None = None,
    truth: ArrayLike | None = None,
    *,
    valid: ArrayLike | None = None,
    token_mask: ArrayLike | None = None,
    keep_states: bool = False,
    keep_readouts: bool = False,
    keep_weights: bool = True,
    keep_raw_deviations: bool = True,
    nonfinite: str = "raise",
) -> RunResult:
    """Run a toy model over a stream in closed loop with a regularizer (Algorithm 1).

    Parameters
    ----------
    model : ToyTracker, ToyAttention or ToyFactorization
        Reset before the run.
    frames : Frames or array_like, shape (T, m, n)
        The token stream, ``T >= 1``, width ``n``, ``m >= 1`` tokens per
        frame and ``m >= r`` unless the model has memory
        (``model.has_memory``; e.g. the two rows of an orthographic view, m = 2,
        for a rank-3 :class:`ToyFactorization`).
    regularizer : selfexpr.StreamingRegularizer, optional
        Reset before the run; ``step`` is called once per updated frame, its
        ``last_weights`` copied after each step and its ``n_degenerate`` read
        at the end (the whole protocol; see
        :class:`grassmann_ssr.selfexpr.StreamingRegularizer`).
    truth : array_like, shape (T, n, r), optional
        Ground truth; defaults to ``frames.truth`` for a :class:`Frames`.
    valid : array_like of bool, shape (T,), optional
        Update mask; defaults to ``frames.valid`` (all True for an array).
    token_mask : array_like of bool, shape (T, m), optional
        Defaults to ``frames.token_mask`` (all True for an array).
    keep_states, keep_readouts, keep_weights : bool, optional
        Which per-frame outputs to store (the model itself holds one state:
        memory beyond the stored outputs does not grow with T).
    keep_raw_deviations : bool, optional
        False: ``raw_deviations`` is None, and the raw state's read-out is not
        computed where the Interaction does not give it (:class:`ToyTracker`
        with a regularizer: one QR per step less). Every other output is the
        same, bit for bit.
    nonfinite : {"raise", "skip"}, optional
        A valid frame with NaN or Inf among its valid tokens raises
        (``"raise"``) or is skipped like a masked frame (``"skip"``).

    Returns
    -------
    RunResult

    Raises
    ------
    ValueError
        If ``frames`` has the wrong rank or width, ``T = 0``, ``m = 0``,
        ``m < r`` for a model without memory, or
        non-finite valid tokens (with ``nonfinite="raise"``); if ``truth``,
        ``valid`` or ``token_mask`` have the wrong shape.
    TypeError
        If ``model`` is not a toy model, or ``regularizer`` does not offer the
        streaming protocol.

    Notes
    -----
    Skip policy (CUT3R's update mask): a frame with ``valid`` False is skipped:
    the state is unchanged, the regularizer is not called, the deviation of the
    held state is recorded and ``recon_errors`` is NaN there.
    docs/testbed.md, Proposition TB14.

    Examples
    --------
    >>> from grassmann_ssr.trajectories import make_trajectory, frames
    >>> tr = make_trajectory("smooth", 8, 2, 30, rng=0, speed=0.01)
    >>> res = run(make_model("tracker", 8, 2, rng=1), frames(tr, 16, 0.05, rng=2))
    >>> res.deviations.shape, res.updated.all()
    ((30,), np.True_)
    """
    _check_model(model)
    choice(nonfinite, ("raise", "skip"), "nonfinite")
    if regularizer is not None and not isinstance(regularizer, StreamingRegularizer):
        raise TypeError(
            "regularizer: expected a streaming regularizer (reset(), step(state), "
            f"last_weights, n_degenerate; see selfexpr.StreamingRegularizer), got "
            f"{type(regularizer).__name__}"
        )
    stream = prepare_stream(model, frames, truth, valid=valid, token_mask=token_mask)
    X, vm, tm, U = stream.tokens, stream.valid, stream.token_mask, stream.truth
    T = X.shape[0]
    model.reset()
    if regularizer is not None:
        regularizer.reset()
    dev = np.empty(T) if U is not None else None
    raw_dev = np.empty(T) if U is not None and keep_raw_deviations else None
    recon = np.empty(T)
    updated = np.empty(T, dtype=bool)
    weights: list[NDArray[Any] | None] = []
    states = np.empty((T, *model.state_shape)) if keep_states else None
    readouts = np.empty((T, model.n, model.r)) if keep_readouts else None
    # The deviations are measured in batches of _DEV_CHUNK frames: one distance call per
    # batch instead of two per frame (the same values, bit for bit), with a buffer whose
    # size does not depend on T. The truth was validated once, above; each batch of
    # read-outs is validated once, so the distances themselves skip the checks.
    kinds = 2 if raw_dev is not None else 1  # read-outs measured: the state's, the raw one
    chunk = np.empty((kinds, min(_DEV_CHUNK, T), model.n, model.r)) if U is not None else None
    for t in range(T):
        ok = bool(vm[t])
        # Non-finite valid tokens of a valid frame (the only entries the model reads); checked
        # frame by frame so that no temporary of the stream's size is formed.
        valid_tokens = X[t][tm[t]] if ok else None
        if ok and not np.isfinite(valid_tokens).all():
            if nonfinite == "raise":
                raise ValueError(
                    f"frames: expected finite tokens, got NaN or Inf in frame {t} (pass "
                    "nonfinite='skip' to skip such frames, or mask them with valid=False)"
                )
            ok = False
        out = model._step(X[t], ok, tm[t], regularizer, raw_readout=raw_dev is not None,
                          valid_tokens=valid_tokens)
        if chunk is not None:
            i = t % chunk.shape[1]
            chunk[0, i] = out.readout
            if raw_dev is not None:
                chunk[1, i] = out.raw_readout
            if i == chunk.shape[1] - 1 or t == T - 1:
                frames_done = slice(t - i, t + 1)
                B = manifold.check_basis(chunk[:, : i + 1], "readout")
                dev[frames_done] = manifold.dist_proj(B[0], U[frames_done], check=False)
                if raw_dev is not None:
                    raw_dev[frames_done] = manifold.dist_proj(B[1], U[frames_done],
                                                              check=False)
        recon[t] = out.recon_error
        updated[t] = out.updated
        if keep_weights:
            weights.append(out.weights)
        if states is not None:
            states[t] = out.state
        if readouts is not None:
            readouts[t] = out.readout
    n_deg = int(regularizer.n_degenerate) if regularizer is not None else 0
    return RunResult(dev, raw_dev, recon, weights, updated, states, readouts, model.state, n_deg)
