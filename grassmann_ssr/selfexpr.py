"""Affinities, the SSR window operator and the streaming regularizers.

This module is the NumPy oracle of Self-expressive Sequence Regularization
(SSR) [1]_: the operator as the paper states it (Section 3.4, Algorithm 1),
with every choice the paper leaves open made an explicit option, and beside it
the basis-invariant form that the Grassmann view calls for (projection kernel
[4]_ and weighted extrinsic mean). Derivations and proofs: ``docs/ssr.md``
(propositions S1 to S16).

Window convention
-----------------
A window ``S`` has shape ``(k, *state_shape)``; index 0 is the OLDEST state,
index ``k - 1`` the CURRENT one. ``C[i, j]`` is the weight of source state
``j`` in the reconstruction of target state ``i``, ``Shat = C S``, and the
current state's correction uses the LAST row,
``Shat_t = sum_j C[k - 1, j] S[j]``. The window size ``k`` counts the current
state: the paper writes ``W_t = [t - k, ..., t]``, which holds ``k + 1``
states, while calling ``k`` "the total length of the window"; we follow the
latter reading (``k`` states in total, the current one included), so the
paper's ``k = 8`` is ``window=8`` here (docs, Proposition S1).

Public API
----------
affinity, ssr, combine_window
    The batch window operator.
SSR, FuseAlpha, FixedWindow, Identity
    Streaming regularizers sharing one protocol: ``reset()``,
    ``step(state) -> state``, ``last_weights``, ``n_degenerate``.
StreamingRegularizer
    The protocol the streaming regularizers share and that
    :func:`grassmann_ssr.toy_recurrent.run` calls.
AFFINITY_KINDS, COMBINES, FEEDS, GRANULARITIES, RETRACTIONS
    The option vocabularies (one definition, used by every backend and by
    the experiments).

The lag/variance laws (``predicted_msd``, ``optimal_window``) moved to
:mod:`grassmann_ssr.theory`; importing them from here still works in this
release and warns with a ``DeprecationWarning``.

References
----------
.. [1] Deng, Mao, He, Dai, "Self-Expressive Sequence Regularization: A
   Training-Free Approach for Streaming 3D Reconstruction", 2026.
.. [2] C.-Y. Lu, H. Min, Z.-Q. Zhao, L. Zhu, D.-S. Huang, S. Yan, "Robust
   and efficient subspace segmentation via least squares regression",
   ECCV 2012, :doi:`10.1007/978-3-642-33786-4_26`.
.. [3] E. Elhamifar, R. Vidal, "Sparse subspace clustering: algorithm,
   theory, and applications", IEEE TPAMI 35(11), 2013,
   :doi:`10.1109/TPAMI.2013.57`.
.. [4] J. Hamm, D. D. Lee, "Grassmann discriminant analysis: a unifying view
   on subspace-based learning", ICML 2008, :doi:`10.1145/1390156.1390204`.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from ._validation import (
    Parameter,
    check_bool,
    check_optional_positive,
    check_parameters,
    check_positive,
    check_range,
    choice,
    eye,
    real_array,
    warn_if_output_frozen,
)
from .manifold import align, check_basis, mean_proj, orthonormalize, projection_kernel

__all__ = [
    "AFFINITY_KINDS",
    "COMBINES",
    "DEGENERATE_RTOL",
    "FEEDS",
    "GRANULARITIES",
    "RETRACTIONS",
    "SSR",
    "SSR_PARAMETERS",
    "AffinityInfo",
    "FixedWindow",
    "FuseAlpha",
    "Identity",
    "SSRResult",
    "StreamingRegularizer",
    "affinity",
    "combine_window",
    "ssr",
]

Array = np.ndarray

#: Valid values of ``affinity(kind=...)`` and of ``SSR(affinity=...)``.
AFFINITY_KINDS = ("dot", "softmax", "cosine", "projection", "lsr")
#: Valid values of ``combine``: a linear combination (the paper's) or the extrinsic mean.
COMBINES = ("linear", "projector")
#: Valid values of ``retraction`` (None: no retraction).
RETRACTIONS = (None, "polar", "qr")
#: Valid values of ``feed``: what the window keeps, the corrected or the incoming states.
FEEDS = ("corrected", "raw")
#: Valid values of ``granularity``: one affinity per state, or one per token position.
GRANULARITIES = ("state", "token")
#: Degenerate-row threshold of :func:`affinity`, for every backend: a row with
#: ``sum_l phi_l <= DEGENERATE_RTOL * sum_l |phi_l|`` (or a non-finite sum) falls back
#: to the identity row. This catches sum <= 0 (the "dot" kind on anti-correlated
#: states), an all-zero row (all-zero states; exclude_self on a window of one) and
#: cancellation down to rounding, where the normalised weights would be noise of size
#: 1 / 1e-12. The same constant in every dtype, so that a backend takes the oracle's
#: branch wherever the row is not within rounding of the threshold (the canonical
#: cases keep a clear margin; docs/backends.md).
DEGENERATE_RTOL = 1e-12
#: The options of :class:`SSR`, declared once, in the order they are checked: every
#: backend checks its options against this table (or a restriction of it to what the
#: backend implements), so that a value is accepted or rejected alike, message for
#: message (``torch_backend.check_options``).
SSR_PARAMETERS = (
    Parameter("window", "window", 8),
    Parameter("affinity", "choice", "dot", AFFINITY_KINDS),
    Parameter("combine", "choice", "linear", COMBINES),
    Parameter("feed", "choice", "corrected", FEEDS),
    Parameter("temperature", "optional_positive", None),
    Parameter("exclude_self", "bool", False),
    Parameter("granularity", "choice", "state", GRANULARITIES),
    Parameter("retraction", "choice", None, RETRACTIONS),
    Parameter("ridge", "positive", 1e-2),
)


# --------------------------------------------------------------------------- results
@dataclass(frozen=True)
class AffinityInfo:
    """Diagnostics of :func:`affinity`.

    Attributes
    ----------
    degenerate : ndarray of bool, shape (k,) or (N, k)
        Rows that fell back to the identity row (see :func:`affinity`).
    n_degenerate : int
        ``degenerate.sum()``.
    temperature : float or ndarray or None
        The softmax temperature used (per token for token granularity);
        None for the other kinds.
    """

    degenerate: Array
    n_degenerate: int
    temperature: float | Array | None


@dataclass(frozen=True)
class SSRResult:
    """Result of :func:`ssr`.

    Attributes
    ----------
    window : ndarray, shape ``(k, *state_shape)``
        The corrected window, row i the reconstruction of state i.
    current : ndarray, shape state_shape
        ``window[-1]``, the corrected current state.
    weights : ndarray, shape (k, k) or (N, k, k)
        The affinity ``C`` used.
    info : AffinityInfo
        Diagnostics of the affinity.
    """

    window: Array
    current: Array
    weights: Array
    info: AffinityInfo


# --------------------------------------------------------------------------- validation
def _check_window(S: ArrayLike, name: str = "S") -> Array:
    a = real_array(S, name)
    if a.ndim < 2 or a.shape[0] < 1 or a.size == 0:
        raise ValueError(
            f"{name}: expected a window of shape (k, *state_shape) with k >= 1 and non-empty "
            f"states, got {a.shape}"
        )
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: expected finite entries, got NaN or Inf")
    return a


# --------------------------------------------------------------------------- weights
def _normalise_rows(phi: Array) -> tuple[Array, Array]:
    """Row-normalise ``phi`` (..., m, k); degenerate rows -> identity row e_i.

    Row ``i`` of an ``(m, k)`` block is replaced by ``e_(k - m + i)``, so for a
    square block it is ``e_i`` and for the last row alone it is the current
    state.
    """
    if phi.shape[:-1] == (1,):
        return _normalise_one_row(phi)
    with np.errstate(invalid="ignore", over="ignore"):
        s = phi.sum(axis=-1)
        mass = np.abs(phi).sum(axis=-1)
        # |s| <= mass entry by entry (both sums use one summation order, and
        # rounding is monotone), so a finite mass implies a finite s.
        degenerate = ~np.isfinite(mass) | (s <= DEGENERATE_RTOL * mass)
        C = phi / np.where(degenerate, 1.0, s)[..., None]
    if degenerate.any():
        m, k = phi.shape[-2:]
        identity_rows = eye(k)[k - m :]
        C = np.where(degenerate[..., None], np.broadcast_to(identity_rows, C.shape), C)
    return C, degenerate


def _normalise_one_row(phi: Array) -> tuple[Array, Array]:
    """:func:`_normalise_rows` of a (1, k) block (a streaming state step's last row).

    The same reductions over the same k contiguous values, so the same bits, with the
    degeneracy test on two Python floats instead of five array operations.
    """
    with np.errstate(invalid="ignore", over="ignore"):
        s = float(phi.sum())
        mass = float(np.abs(phi).sum())
    if math.isfinite(mass) and not s <= DEGENERATE_RTOL * mass:
        # s > rtol * mass >= |phi_j| rtol: the quotients are at most 1 / rtol, no overflow.
        return phi / s, np.zeros(1, dtype=bool)
    identity = np.zeros_like(phi)
    identity[0, -1] = 1.0
    return identity, np.ones(1, dtype=bool)


def _weights_from_gram(
    G: Array,
    kind: str,
    *,
    temperature: float | None,
    exclude_self: bool,
    ridge: float,
    last_row: bool = False,
) -> tuple[Array, Array, float | Array | None]:
    """The affinity from the window Gram matrix ``G`` (..., k, k), float64.

    Returns all k rows, or with ``last_row=True`` only the last one, as a
    (..., 1, k) block (what the streaming step needs; every row is computed
    from its own entries of ``G`` and from ``diag G``, by the same operations
    in both cases). This single function serves both :func:`affinity` and
    :class:`SSR`, so the batch operator and the streaming one compute their
    weights identically from their Gram matrices (docs, Proposition S8).
    """
    k = G.shape[-1]
    m = 1 if last_row else k
    # True at each row's own state (read only with exclude_self).
    self_mask = eye(k, bool)[k - m :] if exclude_self else None
    tau: float | Array | None = None
    if not np.isfinite(G).all():
        # Overflowing inner products (states near the float limit): no weights
        # can be trusted, every row passes its state through.
        C = np.broadcast_to(eye(k)[k - m :], (*G.shape[:-2], m, k)).copy()
        degenerate = np.ones((*G.shape[:-2], m), dtype=bool)
        return C, degenerate, tau
    if kind == "lsr":
        # Ridge relative to the window's mean squared norm, so that the
        # operator does not depend on the scale of the states; an all-zero
        # window has G = 0 and then any lam > 0 gives C = 0 (= the states).
        scale = np.mean(np.diagonal(G, axis1=-2, axis2=-1), axis=-1)
        lam = np.where(scale > 0, ridge * scale, ridge)[..., None, None]
        A = G + lam * eye(k)
        if exclude_self:
            # Lu et al. (2012), diag(Z) = 0: Z = -D diag(D)^-1, D = (G + lam I)^-1,
            # column j of Z reconstructs sample j; with targets as rows,
            # C = Z^T, i.e. C_ij = -D_ij / D_ii (D symmetric).
            D = np.linalg.inv(A)
            d = np.diagonal(D, axis1=-2, axis2=-1)
            C = -D / d[..., :, None]
            C = np.where(eye(k, bool), 0.0, C)
        else:
            # (G + lam I)^-1 G, which commutes with G, so rows and columns agree.
            C = np.linalg.solve(A, G)
        C = C[..., k - m :, :]
        degenerate = ~np.isfinite(C).all(axis=-1)
        if exclude_self:
            # A row with no source at all (a window of one; a state orthogonal to
            # every other) would return a zero state: take the identity fallback.
            degenerate |= (C == 0.0).all(axis=-1)
        if degenerate.any():
            C = np.where(degenerate[..., None], eye(k)[k - m :], C)
        return C, degenerate, tau
    rows = G[..., k - m :, :]
    if kind in ("dot", "projection"):
        phi = rows.copy()
    elif kind == "cosine":
        norms = np.sqrt(np.diagonal(G, axis1=-2, axis2=-1))
        denom = norms[..., k - m :, None] * norms[..., None, :]
        with np.errstate(invalid="ignore", divide="ignore"):
            phi = np.where(denom > 0, rows / np.where(denom > 0, denom, 1.0), 0.0)
    elif kind == "softmax":
        if temperature is None:
            # Default tau = mean squared norm of the window's states: the
            # logits G_ij / tau are then cosine-like, O(1), whatever the size
            # of a state (CUT3R's flattened state has <S, S> ~ 768 * 768).
            mean_sq = np.mean(np.diagonal(G, axis1=-2, axis2=-1), axis=-1)
            tau_arr = np.where(mean_sq > 0, mean_sq, 1.0)
        else:
            tau_arr = np.full(G.shape[:-2], temperature)
        tau = float(tau_arr) if tau_arr.ndim == 0 else tau_arr
        logits = rows / tau_arr[..., None, None]
        if exclude_self:
            logits = np.where(self_mask, -np.inf, logits)
        row_max = logits.max(axis=-1, keepdims=True)
        # Stable softmax: subtract the row max; a row of -inf only (exclude_self
        # on a window of one) has no weights and becomes degenerate below.
        finite_max = np.isfinite(row_max)
        with np.errstate(invalid="ignore"):
            phi = np.where(finite_max, np.exp(logits - np.where(finite_max, row_max, 0.0)), 0.0)
    else:  # pragma: no cover - validated by the callers
        raise AssertionError(kind)
    if exclude_self and kind != "softmax":
        phi = np.where(self_mask, 0.0, phi)
    C, degenerate = _normalise_rows(phi)
    return C, degenerate, tau


def _gram(S: Array, kind: str, granularity: str) -> Array:
    """Window Gram matrix in float64: (k, k), or (N, k, k) per token."""
    k = S.shape[0]
    if kind == "projection":
        return projection_kernel(S)
    X = S.astype(np.float64, copy=False)
    if granularity == "token":
        return np.einsum("ind,jnd->nij", X, X)
    Xf = X.reshape(k, -1)
    # An inner product beyond the float range is inf: the rows it reaches fall back to
    # identity rows (the documented fallback, counted), so BLAS's overflow flag is not a
    # warning here (einsum, for tokens, raises none either).
    with np.errstate(over="ignore", invalid="ignore"):
        return Xf @ Xf.T


def affinity(
    S: ArrayLike,
    kind: str = "dot",
    *,
    temperature: float | None = None,
    exclude_self: bool = False,
    granularity: str = "state",
    ridge: float = 1e-2,
    return_info: bool = False,
) -> Array | tuple[Array, AffinityInfo]:
    r"""Self-expressive affinity ``C`` of a window of states.

    Parameters
    ----------
    S : array_like, shape ``(k, *state_shape)``
        The window, oldest state first, current state last. A state may be a
        basis ``(n, r)``, a token state ``(N, D)`` or any array; it is
        flattened for ``granularity="state"``.
    kind : {"dot", "softmax", "cosine", "projection", "lsr"}, optional
        The similarity (Notes). Default "dot", the paper's.
    temperature : float, optional
        Softmax temperature ``tau > 0``; default the window's mean squared
        norm ``mean_i G_ii`` (per token for token granularity), 1 when that
        is 0. Validated for every kind, used only by "softmax".
    exclude_self : bool, optional
        Zero the diagonal of ``phi`` before row normalisation, as classic
        self-expressive clustering does [3]_; for "lsr" use the closed form
        with ``diag(C) = 0`` of [2]_.
    granularity : {"state", "token"}, optional
        "state": one affinity over flattened states, ``C`` is (k, k).
        "token": states are (N, D), one affinity per token position over the
        window, ``C`` is (N, k, k) (TTT3R's per-token granularity).
    ridge : float, optional
        Relative ridge of "lsr": ``lam = ridge * mean_i G_ii`` (``ridge`` when
        that mean is 0). Must be > 0.
    return_info : bool, optional
        Also return an :class:`AffinityInfo`.

    Returns
    -------
    C : ndarray, shape (k, k) or (N, k, k)
        ``C[..., i, j]``: weight of source ``j`` in the reconstruction of
        target ``i``. float64 whatever the input precision.
    info : AffinityInfo
        Only with ``return_info=True``.

    Raises
    ------
    ValueError
        Unknown ``kind`` or ``granularity`` (the message lists the valid
        ones), ``temperature <= 0``, ``ridge <= 0``, a window of the wrong
        shape, NaN or Inf in ``S``, "projection" on non-bases or with token
        granularity.
    TypeError
        Non-real ``S``.

    Notes
    -----
    With the Gram matrix ``G_ij = <vec S_i, vec S_j>`` (per token for token
    granularity), ``phi`` is: "dot" ``G`` (the paper's non-normalised dot
    product; entries may be negative, rows still sum to 1); "softmax"
    ``exp(G_ij / tau)``, computed with the row max subtracted; "cosine"
    ``G_ij / (||S_i|| ||S_j||)`` (0 where a norm is 0); "projection"
    ``||U_i^T U_j||_F^2`` (bases only, Hamm and Lee [4]_: basis-invariant,
    never negative). Then

    .. math:: C_{ij} = \phi_{ij} / \sum_l \phi_{il}

    (docs, Proposition S1). "lsr" is the least-squares self-expression of
    Lu et al. [2]_, ``C = (G + lam I)^{-1} G``; it is NOT row-stochastic (its
    rows do not sum to 1 and may hold negative entries; its eigenvalues
    ``g / (g + lam)``, g those of G, lie in [0, 1)), docs, Proposition S9.

    A degenerate row of a row-stochastic kind (sum not finite, or
    ``sum_l phi_il <= 1e-12 sum_l |phi_il|``, which covers a sum <= 0 and an
    all-zero row) falls back to the identity row ``e_i``: state ``i`` passes
    unchanged. The event is counted in ``info``; no NaN is ever returned
    (docs, Proposition S10). For "lsr" a non-finite row falls back likewise.

    References
    ----------
    See the module docstring.

    Examples
    --------
    >>> import numpy as np
    >>> S = np.array([[1.0, 0.0], [1.0, 1.0]])
    >>> affinity(S)                      # rows: <S_i, S_j> / sum_l <S_i, S_l>
    array([[0.5       , 0.5       ],
           [0.33333333, 0.66666667]])
    >>> C, info = affinity(np.zeros((2, 3)), return_info=True)
    >>> C, info.n_degenerate             # all-zero states: identity rows
    (array([[1., 0.],
           [0., 1.]]), 2)
    """
    kind = choice(kind, AFFINITY_KINDS, "kind")
    granularity = choice(granularity, GRANULARITIES, "granularity")
    tau = check_optional_positive(temperature, "temperature")
    lam = check_positive(ridge, "ridge", allow_zero=False)
    exclude_self = check_bool(exclude_self, "exclude_self")
    A = _check_window(S)
    if granularity == "token" and A.ndim != 3:
        raise ValueError(
            f"S: granularity='token' expects a window of token states (k, N, D), got {A.shape}"
        )
    if kind == "projection":
        if granularity != "state":
            raise ValueError("granularity: kind='projection' supports only 'state', got 'token'")
        if A.ndim != 3:
            raise ValueError(
                f"S: kind='projection' expects a window of bases (k, n, r), got {A.shape}"
            )
        A = check_basis(A, "S")
    G = _gram(A, kind, granularity)
    C, degenerate, tau_used = _weights_from_gram(
        G, kind, temperature=tau, exclude_self=exclude_self, ridge=lam
    )
    if return_info:
        return C, AffinityInfo(degenerate, int(degenerate.sum()), tau_used)
    return C


# `ssr` and `SSR` take a parameter named `affinity` (the contract's spelling).
_affinity = affinity


# --------------------------------------------------------------------------- combination
def _retract(X: Array, retraction: str | None) -> Array:
    """Map a stack of (n, r) combinations back to orthonormal bases."""
    if retraction is None:
        return X
    if retraction == "qr":
        try:
            return orthonormalize(X)
        except ValueError as e:
            raise ValueError(f"retraction='qr': the combination is rank deficient ({e})") from e
    # Polar factor U V^T of X = U s V^T: the closest orthonormal matrix to X
    # in Frobenius norm; undefined (not unique) when X is rank deficient.
    U, s, Vt = np.linalg.svd(X, full_matrices=False)
    n, r = X.shape[-2:]
    tol = max(n, r) * np.finfo(np.float64).eps * s[..., :1]
    if np.any(s[..., -1:] <= tol):
        raise ValueError(
            "retraction='polar': the combination is rank deficient "
            f"(smallest singular value {float(s[..., -1].min()):.3g})"
        )
    return U @ Vt


def _check_projector_weights(C: Array) -> None:
    """Weights of an extrinsic mean: non-negative, with a positive sum in every row."""
    if (C < 0).any():
        raise ValueError(
            "weights: combine='projector' needs non-negative weights (a weighted extrinsic "
            f"mean), got min {float(C.min()):.3g}; use a non-negative affinity such as "
            "'projection', 'softmax' or 'dot' on positively correlated states"
        )
    if (C.sum(axis=-1) <= 0).any():
        raise ValueError(
            "weights: combine='projector' needs a positive weight in every row, got a row "
            "of zeros"
        )


def combine_window(
    S: ArrayLike,
    C: ArrayLike,
    *,
    combine: str = "linear",
    retraction: str | None = None,
) -> Array:
    """Apply given weights to a window: ``Shat = C S`` or row-wise extrinsic means.

    Parameters
    ----------
    S : array_like, shape ``(k, *state_shape)``
        The window, oldest first.
    C : array_like, shape (m, k) or (N, m, k)
        Weights, one row per target; (N, m, k) is per token, for token states
        ``S`` of shape (k, N, D).
    combine : {"linear", "projector"}, optional
        "linear": ``Shat_i = sum_j C_ij S_j`` (the paper's). "projector": row
        ``i`` is ``manifold.mean_proj(S, weights=C[i])``, the
        Grassmann-consistent form (bases only, ``C >= 0``).
    retraction : {None, "polar", "qr"}, optional
        For "linear" on bases: map each combination back to an orthonormal
        basis (polar factor, or ``manifold.orthonormalize``).

    Returns
    -------
    ndarray, shape ``(m, *state_shape)``
        float64. For "projector" a basis of the mean subspace, the one closest
        to the row's own target state (orthogonal Procrustes), so a window of
        identical bases returns that basis.

    Raises
    ------
    ValueError
        Unknown option, mismatched shapes, negative weights with
        "projector", a rank-deficient combination with a retraction.

    Warns
    -----
    manifold.NonUniqueMeanWarning
        With "projector", when a row's mean is not unique (a tie between
        eigenvalues r and r + 1 of the weighted projector sum).

    Notes
    -----
    The streaming regularizers compute exactly this for the last row, and
    ``FuseAlpha(alpha)`` is this with the fixed row ``[1 - alpha, alpha]`` on
    the two-state window (docs, Proposition S6).

    Examples
    --------
    >>> import numpy as np
    >>> combine_window(np.array([[0.0, 2.0], [4.0, 0.0]]), [[0.75, 0.25]])
    array([[1. , 1.5]])
    """
    combine = choice(combine, COMBINES, "combine")
    retraction = choice(retraction, RETRACTIONS, "retraction")
    A = _check_window(S)
    W = np.asarray(C, dtype=np.float64)
    k = A.shape[0]
    if W.ndim not in (2, 3) or W.shape[-1] != k:
        raise ValueError(f"C: expected shape (m, {k}) or (N, m, {k}), got {W.shape}")
    if not np.all(np.isfinite(W)):
        raise ValueError("C: expected finite weights, got NaN or Inf")
    bases = A.ndim == 3 and A.shape[1] >= A.shape[2]
    if (combine == "projector" or retraction is not None) and W.ndim == 3:
        raise ValueError("C: per-token weights (N, m, k) support only combine='linear' "
                         "without retraction")
    if retraction is not None and not bases:
        raise ValueError(
            f"retraction: expected a window of bases (k, n, r) with n >= r, got {A.shape}"
        )
    if combine == "projector":
        if retraction is not None:
            raise ValueError(f"retraction: combine='projector' takes none, got {retraction!r}")
        if A.ndim != 3:
            raise ValueError(
                f"S: combine='projector' expects a window of bases (k, n, r), got {A.shape}"
            )
        U = check_basis(A, "S")
        _check_projector_weights(W)
        # Row i reconstructs state k - m + i: express its mean in the basis
        # closest to that state's, so the output is a function of the subspace
        # and the target (not of rounding inside a cluster of singular values).
        # U was validated above: the mean need not check the bases again.
        mean = mean_proj(U[None], W, check=False)
        return align(mean, U[U.shape[0] - W.shape[-2] :])
    X = A.astype(np.float64, copy=False)
    if W.ndim == 3:
        if X.ndim != 3 or X.shape[1] != W.shape[0]:
            raise ValueError(
                f"C: per-token weights {W.shape} need token states (k, {W.shape[0]}, D), "
                f"got {X.shape}"
            )
        # Shat[i, n] = sum_j C[n, i, j] S[j, n]
        return np.einsum("nij,jnd->ind", W, X)
    out = (W @ X.reshape(k, -1)).reshape((W.shape[0], *X.shape[1:]))
    return _retract(out, retraction)


def ssr(
    S: ArrayLike,
    affinity: str = "dot",
    *,
    combine: str = "linear",
    retraction: str | None = None,
    **affinity_kwargs: Any,
) -> SSRResult:
    """The SSR window operator: ``Shat = C S`` with ``C = affinity(S)``.

    Parameters
    ----------
    S : array_like, shape ``(k, *state_shape)``
        The window, oldest first, current state last.
    affinity : str, optional
        The affinity kind, see :func:`affinity`. Default "dot" (the paper's).
    combine : {"linear", "projector"}, optional
        See :func:`combine_window`.
    retraction : {None, "polar", "qr"}, optional
        See :func:`combine_window` (bases and "linear" only).
    **affinity_kwargs
        ``temperature``, ``exclude_self``, ``granularity``, ``ridge`` of
        :func:`affinity`.

    Returns
    -------
    SSRResult
        ``window`` ``(k, *state_shape)`` float64, ``current = window[-1]`` (the
        paper's ``Shat_t = sum_j C_kj S_j``), ``weights`` C, ``info``.

    Raises
    ------
    ValueError, TypeError
        As :func:`affinity` and :func:`combine_window`.

    Notes
    -----
    Algorithm 1 of [1]_: compute ``C^(t)`` by similarity over the window,
    then ``Shat = C^(t) S_t`` (docs, Proposition S1). ``k`` counts the current
    state (module docstring). With "projection" and "projector" the result
    does not depend on the bases chosen for the states; with "dot" and
    "linear" it does (docs, Proposition S5).

    Examples
    --------
    >>> import numpy as np
    >>> res = ssr(np.array([[1.0, 0.0], [1.0, 1.0]]))
    >>> res.current                      # 1/3 * [1, 0] + 2/3 * [1, 1]
    array([1.        , 0.66666667])
    """
    C, info = _affinity(S, affinity, return_info=True, **affinity_kwargs)
    window = combine_window(S, C, combine=combine, retraction=retraction)
    return SSRResult(window=window, current=window[-1], weights=C, info=info)


# --------------------------------------------------------------------------- streaming
def _buffer_dtype(x: Array) -> np.dtype:
    # float32 states stay float32 in the buffers (half the bytes a step reads);
    # everything else is the float64 reference precision.
    return np.dtype(np.float32) if x.dtype == np.float32 else np.dtype(np.float64)


@runtime_checkable
class StreamingRegularizer(Protocol):
    """What a streaming regularizer offers, and all that :func:`toy_recurrent.run` uses.

    :class:`SSR`, :class:`FuseAlpha` and :class:`Identity` implement it; so may
    any object of the user's. ``run`` calls :meth:`reset` once before the
    stream, :meth:`step` once per updated frame (never on a skipped one),
    copies :attr:`last_weights` after each step, and reads
    :attr:`n_degenerate` once at the end.

    Attributes
    ----------
    last_weights : ndarray or None
        The weights of the last step over the window, oldest first (None
        before the first step).
    n_degenerate : int
        Steps (or token rows) that fell back to passing the state unchanged.
    """

    last_weights: Array | None
    n_degenerate: int

    def reset(self) -> None:
        """Forget every state seen; the next step starts a new sequence."""

    def step(self, state: ArrayLike) -> Array:
        """Return the regularized state; may keep ``state`` (a copy) in a window."""


class _Streaming:
    """The base of this module's regularizers (the :class:`StreamingRegularizer` protocol)."""

    last_weights: Array | None
    n_degenerate: int

    def __init__(self) -> None:
        self.last_weights = None
        self.n_degenerate = 0
        self._shape: tuple[int, ...] | None = None
        self._dtype: np.dtype | None = None

    def reset(self) -> None:
        """Forget every state seen; the next step starts a new sequence."""
        self.last_weights = None
        self.n_degenerate = 0
        self._shape = None
        self._dtype = None

    def _check_state(self, state: ArrayLike) -> Array:
        """Validate the type and shape, and cast to the buffer dtype, without mutating anything.

        Finiteness is not checked here: the caller checks it (through the
        squared norms it computes anyway) and reports a NaN or Inf with
        :meth:`_reject_non_finite`.
        """
        x = real_array(state, "state")
        if x.ndim < 1 or x.size == 0:
            raise ValueError(f"state: expected a non-empty array, got shape {x.shape}")
        if self._shape is not None and x.shape != self._shape:
            raise ValueError(
                f"state: expected shape {self._shape} (the shape of the buffered states), "
                f"got {x.shape}; call reset() to start a sequence of another shape"
            )
        dtype = self._dtype if self._dtype is not None else _buffer_dtype(x)
        if x.dtype != dtype:
            x = x.astype(dtype)
        return x

    @staticmethod
    def _reject_non_finite(x: Array) -> None:
        if not np.isfinite(x).all():
            raise ValueError("state: expected finite entries, got NaN or Inf (step rejected)")
        raise ValueError(
            "state: the squared norm overflows the floating-point range (step rejected)"
        )


class Identity(_Streaming):
    """No regularization: ``step`` returns a copy of the state.

    Examples
    --------
    >>> import numpy as np
    >>> reg = Identity()
    >>> reg.step(np.ones(2)), reg.last_weights
    (array([1., 1.]), array([1.]))
    """

    def step(self, state: ArrayLike) -> Array:
        """Return a copy of ``state`` (float32 kept, other dtypes float64).

        Parameters
        ----------
        state : array_like, shape state_shape
            The current state.

        Returns
        -------
        ndarray, shape state_shape
        """
        x = self._check_state(state)
        if not np.isfinite(x).all():
            self._reject_non_finite(x)
        self._shape, self._dtype = x.shape, x.dtype
        self.last_weights = np.ones(1)
        return np.array(x, copy=True)


class FuseAlpha(_Streaming):
    """Two-state fusion of the paper's Appendix A: ``Shat_t = alpha S_t + (1 - alpha) S_prev``.

    Parameters
    ----------
    alpha : float
        Weight of the current state, in [0, 1]. ``alpha = 1`` is the identity.
    feed : {"corrected", "raw"}, optional
        ``S_prev`` is the previous corrected state (an exponential moving
        average) or the previous raw state.
    retraction : {None, "polar", "qr"}, optional
        For bases: map each fusion back to an orthonormal basis.

    Attributes
    ----------
    last_weights : ndarray or None
        ``[1 - alpha, alpha]`` (oldest first), ``[1.]`` at the first step.
    n_degenerate : int
        Always 0.

    Raises
    ------
    ValueError
        ``alpha`` outside [0, 1] or not finite; unknown ``feed`` or
        ``retraction``.

    Notes
    -----
    The first step returns ``S_t``. Each step equals
    ``combine_window([S_prev, S_t], [[1 - alpha, alpha]])``, the two-state
    window operator with a fixed last row (docs, Proposition S6). Arithmetic
    in float64; the result has the dtype of the first state (float32 kept).

    Examples
    --------
    >>> import numpy as np
    >>> f = FuseAlpha(0.25)
    >>> f.step(np.array([4.0])), f.step(np.array([0.0]))
    (array([4.]), array([3.]))
    """

    def __init__(
        self, alpha: float, *, feed: str = "corrected", retraction: str | None = None
    ) -> None:
        super().__init__()
        self.alpha = check_range(alpha, "alpha", 0.0, 1.0)
        self.feed = choice(feed, FEEDS, "feed")
        self.retraction = choice(retraction, RETRACTIONS, "retraction")
        self._prev: Array | None = None

    def __repr__(self) -> str:
        return (
            f"FuseAlpha(alpha={self.alpha!r}, feed={self.feed!r}, "
            f"retraction={self.retraction!r})"
        )

    def reset(self) -> None:
        """Forget the previous state."""
        super().reset()
        self._prev = None

    def step(self, state: ArrayLike) -> Array:
        """Fuse ``state`` with the previous one.

        Parameters
        ----------
        state : array_like, shape state_shape
            The current state (a basis (n, r) when a retraction is set).

        Returns
        -------
        ndarray, shape state_shape
            A new array of the first state's dtype.

        Raises
        ------
        ValueError
            Shape change mid-stream, NaN or Inf, a non-basis shape with a
            retraction; the regularizer is then left exactly as it was.
        """
        x = self._check_state(state)
        if not np.isfinite(x).all():
            self._reject_non_finite(x)
        if self.retraction is not None and not (x.ndim == 2 and x.shape[0] >= x.shape[1]):
            raise ValueError(
                f"state: a retraction expects a basis (n, r) with n >= r, got {x.shape}"
            )
        if self._prev is None:
            out = np.array(x, copy=True)
            weights = np.ones(1)
        else:
            a = self.alpha
            comb = (1.0 - a) * self._prev.astype(np.float64) + a * x.astype(np.float64)
            out = _retract(comb[None], self.retraction)[0].astype(x.dtype)
            weights = np.array([1.0 - a, a])
        prev = out if self.feed == "corrected" else np.array(x, copy=True)
        # Commit (nothing below can fail).
        self._shape, self._dtype = x.shape, x.dtype
        self._prev = prev.copy() if prev is out else prev
        self.last_weights = weights
        return out


class FixedWindow(_Streaming):
    """A window of raw states combined with fixed weights: ``Shat_t = sum_j g_j S_(t-j)``.

    The causal FIR filter ``g`` applied to the stream of states, e.g. the
    convex-frontier ramp of :func:`grassmann_ssr.frontier.ramp_filter` (whose
    ``b`` are the taps) or the line fit of
    :func:`grassmann_ssr.frontier.line_fit_filter`: SSR with the weights fixed
    in advance instead of computed from an affinity.

    Parameters
    ----------
    taps : array_like, shape (m,)
        ``g_0`` (the current state's weight) to ``g_(m-1)`` (the oldest's),
        finite, ``m >= 1``, every partial sum ``g_0 + ... + g_j`` positive.
    combine : {"linear", "projector"}, optional
        As in :func:`combine_window`: the linear combination (the paper's), or
        the weighted extrinsic mean (bases only, taps ``>= 0``).

    Attributes
    ----------
    taps : ndarray, shape (m,)
        The taps as given (float64, read-only).
    last_weights : ndarray or None
        The weights of the last step over the window, oldest first.
    n_degenerate : int
        Always 0.

    Raises
    ------
    TypeError
        ``taps`` not real numbers.
    ValueError
        ``taps`` empty, not one-dimensional or not finite, a partial sum
        ``<= 0``, negative taps with ``combine="projector"``, an unknown
        ``combine``.

    Notes
    -----
    While fewer than ``m`` states have been seen (the first ``m - 1``
    steps), the first ``w`` taps are used, rescaled to unit sum, so every
    output has unit DC gain (a static stream passes unchanged); from then on
    the taps, rescaled by their sum. The window keeps the raw states (the
    ``"raw"`` feed): the regularizer is the linear filter ``b = g``, ``a = [1]``
    of ``docs/theory.md`` (Propositions T1, T11). Arithmetic in float64; the
    result has the dtype of the first state.

    Examples
    --------
    >>> import numpy as np
    >>> f = FixedWindow([0.5, 0.3, 0.2])
    >>> [float(f.step(np.array([x]))[0]) for x in (1.0, 2.0, 3.0, 4.0)]
    [1.0, 1.625, 2.3, 3.3]
    >>> f.last_weights.tolist()
    [0.2, 0.3, 0.5]
    """

    def __init__(self, taps: ArrayLike, *, combine: str = "linear") -> None:
        super().__init__()
        g = real_array(taps, "taps").astype(np.float64)
        if g.ndim != 1 or g.size == 0:
            raise ValueError(f"taps: expected a non-empty 1-D array, got shape {g.shape}")
        if not np.isfinite(g).all():
            raise ValueError("taps: expected finite weights, got NaN or Inf")
        partial = np.cumsum(g)
        if not np.all(partial > 0):
            j = int(np.argmax(partial <= 0))
            raise ValueError(f"taps: expected every partial sum g_0 + ... + g_j > 0 (unit DC "
                             f"gain during warm-up), got {partial[j]!r} at j = {j}")
        self.combine = choice(combine, COMBINES, "combine")
        if self.combine == "projector" and np.any(g < 0):
            raise ValueError("taps: combine='projector' expects non-negative taps, got "
                             f"min {g.min()!r}")
        g.flags.writeable = False
        self.taps = g
        self._window: list[Array] = []

    def __repr__(self) -> str:
        return f"FixedWindow(taps={self.taps.tolist()!r}, combine={self.combine!r})"

    def reset(self) -> None:
        """Forget the window."""
        super().reset()
        self._window = []

    def step(self, state: ArrayLike) -> Array:
        """Combine ``state`` with the previous ``m - 1`` raw states.

        Parameters
        ----------
        state : array_like, shape state_shape
            The current state (a basis (n, r) with ``combine="projector"``).

        Returns
        -------
        ndarray, shape state_shape
            A new array of the first state's dtype.

        Raises
        ------
        ValueError
            Shape change mid-stream, NaN or Inf, a non-basis with
            ``combine="projector"``; the regularizer is then left exactly as
            it was.
        """
        x = self._check_state(state)
        if not np.isfinite(x).all():
            self._reject_non_finite(x)
        if self.combine == "projector":
            if not (x.ndim == 2 and x.shape[0] >= x.shape[1]):
                raise ValueError(f"state: expected a basis (n, r) with n >= r, got {x.shape}")
            check_basis(x, "state")
        window = [*self._window[-(self.taps.size - 1):], np.array(x, copy=True)] \
            if self.taps.size > 1 else [np.array(x, copy=True)]
        w = self.taps[: len(window)][::-1]
        w = w / w.sum()
        out = combine_window(np.stack(window), w[None], combine=self.combine)[0]
        # Commit (nothing below can fail).
        self._shape, self._dtype = x.shape, x.dtype
        self._window = window
        self.last_weights = w
        return out.astype(x.dtype)


@functools.lru_cache(maxsize=4096)
def _ring_order(m: int, full: bool, p: int) -> Array:
    """The physical slots of a ring of m states, oldest first, whose newest is slot p.

    Read-only and shared: a streaming step only indexes with it, and a window of k
    states has at most 2 k distinct orders, so each is built once, not every step.
    """
    order = (p + 1 + np.arange(m)) % m if full else np.arange(m)
    order.flags.writeable = False
    return order


@functools.lru_cache(maxsize=4096)
def _ring_positions(window: int, count: int, head: int) -> _RingPositions:
    """The :class:`_RingPositions` of a push into a ring of ``window`` slots holding
    ``count`` states whose next slot is ``head`` (shared: a step only reads it)."""
    full = count == window
    m = window if full else count + 1
    others = tuple(sl for sl in (slice(0, head), slice(head + 1, m)) if sl.stop > sl.start)
    return _RingPositions(head, m, full, _ring_order(m, full, head), others)


class _RingPositions(NamedTuple):
    """Where a step's state goes in the ring and the window it makes (physical slots)."""

    p: int  # the slot of the new state
    m: int  # states in the window after the push
    full: bool  # the window was full before the push (the oldest state leaves)
    order: Array  # physical slots of the window, oldest first (the new state last)
    others: tuple[slice, ...]  # the slots of the other states, as at most two slices


class SSR(_Streaming):
    """Streaming Self-expressive Sequence Regularization over a sliding window.

    Parameters
    ----------
    window : int, optional
        Number of states in the window, the current one included (the
        paper's k = 8; its ``W_t = [t - k, ..., t]`` would hold k + 1). >= 1.
    affinity : {"dot", "softmax", "cosine", "projection", "lsr"}, optional
        See :func:`affinity`. Default "dot", the paper's.
    combine : {"linear", "projector"}, optional
        See :func:`combine_window`.
    feed : {"corrected", "raw"}, optional
        "corrected": the current state's buffer slot is overwritten with its
        correction, so later windows hold corrected states (a recursive
        filter); "raw": the buffer keeps the incoming states (a finite
        impulse response filter).
    temperature, exclude_self, granularity, ridge
        As in :func:`affinity`.
    retraction : {None, "polar", "qr"}, optional
        As in :func:`combine_window`.

    Attributes
    ----------
    last_weights : ndarray or None
        The last row of ``C`` used at the last step, over the window's states
        oldest first, current last: shape (m,), or (N, m) per token for
        token granularity; None before the first step.
    n_degenerate : int
        Cumulative number of degenerate rows (per token for token
        granularity) that fell back to passing the state unchanged.

    Raises
    ------
    ValueError
        ``window < 1``, an unknown option (the message lists the valid ones),
        ``temperature <= 0``, ``ridge <= 0``, or an inconsistent combination of
        options ("projection" or "projector" with token granularity, a
        retraction with "projector", "projection" with "linear" and
        ``feed="corrected"`` but no retraction).

    Notes
    -----
    Step ``t`` appends ``S_t`` to the ring buffer (evicting the oldest state
    when full), forms the last row ``c`` of ``C`` for the window of
    ``m = min(t, window)`` states, returns ``Shat_t = sum_j c_j S_j`` and, with
    ``feed="corrected"``, stores ``Shat_t`` in place of ``S_t``. The result
    equals ``ssr(window_t).current`` for the same window (docs,
    Proposition S8).

    Cost: the window's Gram matrix is kept and only the new state's row is
    computed, ``O(window)`` inner products per step, and memory does not
    grow with the sequence. With "linear", no retraction, ``feed="corrected"``
    and ``c >= 0`` the Gram row of the corrected state comes from the kept
    matrix, ``<Shat, S_l> = sum_j c_j G_jl`` and ``<Shat, Shat> = c^T G c``, so
    a step reads the window twice (once for the inner products, once for the
    combination). With mixed-sign ``c`` (a "dot" row on anti-correlated
    states, "lsr") the row is recomputed from the data instead, because the
    recursion would amplify rounding by ``sum_j |c_j| > 1`` per step.

    Inspection: ``window_states()`` and ``gram()`` return copies of the
    buffered states and of the kept Gram matrix, oldest first.

    Precision: float32 states are kept in float32 buffers and the result is
    float32; their inner products and the combination use float32 BLAS
    (relative rounding about 1e-7 per inner product) and the Gram matrix and
    weights are float64. Every other dtype is float64 throughout. A step
    whose state is not finite, or whose squared norm overflows, is rejected.

    Examples
    --------
    >>> import numpy as np
    >>> reg = SSR(window=2)
    >>> reg.step(np.array([1.0, 0.0]))           # window of one: unchanged
    array([1., 0.])
    >>> reg.step(np.array([1.0, 1.0]))           # = ssr([[1, 0], [1, 1]]).current
    array([1.        , 0.66666667])
    >>> reg.last_weights
    array([0.33333333, 0.66666667])
    """

    def __init__(
        self,
        window: int = 8,
        *,
        affinity: str = "dot",
        combine: str = "linear",
        feed: str = "corrected",
        temperature: float | None = None,
        exclude_self: bool = False,
        granularity: str = "state",
        retraction: str | None = None,
        ridge: float = 1e-2,
    ) -> None:
        super().__init__()
        opts = check_parameters(SSR_PARAMETERS, {
            "window": window, "affinity": affinity, "combine": combine, "feed": feed,
            "temperature": temperature, "exclude_self": exclude_self,
            "granularity": granularity, "retraction": retraction, "ridge": ridge})
        self.window: int = opts["window"]
        self.affinity: str = opts["affinity"]
        self.combine: str = opts["combine"]
        self.feed: str = opts["feed"]
        self.temperature: float | None = opts["temperature"]
        self.exclude_self: bool = opts["exclude_self"]
        self.granularity: str = opts["granularity"]
        self.retraction: str | None = opts["retraction"]
        self.ridge: float = opts["ridge"]
        if self.granularity == "token" and (
            self.affinity == "projection" or self.combine == "projector" or retraction
        ):
            raise ValueError(
                "granularity: 'token' supports only combine='linear' without retraction and "
                "the affinities 'dot', 'softmax', 'cosine', 'lsr'"
            )
        if self.combine == "projector" and retraction is not None:
            raise ValueError(f"retraction: combine='projector' takes none, got {retraction!r}")
        if (self.affinity == "projection" and self.combine == "linear" and retraction is None
                and self.feed == "corrected"):
            # The corrected states would not be bases, and the projection kernel of
            # the next window would not be defined (the batch operator rejects it).
            raise ValueError(
                "retraction: affinity='projection' with combine='linear' and "
                "feed='corrected' needs 'polar' or 'qr' so that the window holds bases, "
                "got None"
            )
        warn_if_output_frozen(self.exclude_self, self.feed)
        self._needs_basis = self.affinity == "projection" or self.combine == "projector"
        # Bases are combined by a mean or a retraction from a copy of the window; the
        # linear path instead stores x in its slot and combines in place (_combine).
        self._combines_bases = self.combine == "projector" or self.retraction is not None
        self._buf: Array | None = None  # (window, *state_shape), physical ring order
        # (window, window) or (N, window, window), oldest first: logical order, so
        # that the weights read it as it is (no permutation of the matrix per step).
        self._gram: Array | None = None
        self._count = 0  # states held
        self._head = 0  # physical slot of the next state

    def __repr__(self) -> str:
        opts = ", ".join(
            f"{name}={getattr(self, name)!r}"
            for name in ("window", "affinity", "combine", "feed", "temperature",
                         "exclude_self", "granularity", "retraction", "ridge")
        )
        return f"SSR({opts})"

    def reset(self) -> None:
        """Empty the window (buffers are released) and zero the counters."""
        super().reset()
        self._buf = None
        self._gram = None
        self._count = 0
        self._head = 0

    # -- inspection -----------------------------------------------------------------
    def window_states(self) -> Array:
        """The buffered states, oldest first: a copy of shape ``(m, *state_shape)``."""
        if self._buf is None:
            return np.empty((0,))
        m = self._count
        order = _ring_order(m, m == self.window, (self._head - 1) % self.window)
        if self.granularity == "token":
            return np.ascontiguousarray(self._buf[:, order].swapaxes(0, 1))
        return self._buf[order].copy()

    def gram(self) -> Array:
        """The kept Gram matrix (projection kernel for "projection"), oldest first: a copy."""
        if self._gram is None:
            return np.empty((0, 0))
        m = self._count
        return self._gram[..., :m, :m].copy()

    # -- the step -------------------------------------------------------------------
    def step(self, state: ArrayLike) -> Array:
        """Regularize the current state with the window of the last states.

        Parameters
        ----------
        state : array_like, shape state_shape
            The current state: any shape for state granularity, (N, D) for
            token granularity, an orthonormal basis (n, r) for "projection" or
            "projector" (validated), (n, r) with n >= r for a retraction.

        Returns
        -------
        ndarray, shape state_shape
            The corrected state, a new array (never a view of the buffer or
            of the input), float32 for float32 states, float64 otherwise.

        Raises
        ------
        ValueError
            A shape different from the buffered states', NaN or Inf, a
            squared norm that overflows, a non-basis where a basis is needed,
            negative weights with "projector", a rank-deficient combination
            with a retraction. After a rejected step the regularizer is
            exactly as it was before the call.

        Notes
        -----
        The step runs in five phases, each a method: admit the state
        (:meth:`_admit`), its inner products with the window
        (:meth:`_gram_row`, one read of the window), the weights
        (:meth:`_weights`), the combination (:meth:`_combine`, the second
        read) and, for ``feed="corrected"``, the corrected state's Gram row
        (:meth:`_corrected_row`). Nothing is stored before the commit at the
        end, except the one slot :meth:`_combine` overwrites on the linear
        path, which is restored here if the step is then rejected.
        """
        x = self._admit(state)
        first = self._buf is None
        if first:
            self._allocate(x)
        backup = None
        try:
            pos = self._positions()
            g = self._gram_row(pos, x)
            G_new, GL, c, deg_last = self._weights(pos, g)
            convex = self._convex(c)
            if not (convex or self._combines_bases):
                # The linear path overwrites the slot of x before combining; with
                # mixed-sign weights the step may still be rejected (an overflow).
                backup = self._slot(pos.p).copy()
            shat = self._combine(pos, x, c, convex)
            if self.feed == "corrected":
                gh = self._corrected_row(pos, GL, c, shat, convex)
                G_new[..., pos.m - 1, : pos.m] = gh
                G_new[..., : pos.m, pos.m - 1] = gh
        except ValueError:
            if first:  # a rejected first step leaves no buffers behind either
                self._buf = self._gram = None
            elif backup is not None:
                self._slot(pos.p)[...] = backup
            raise

        # Commit (nothing below can fail). The linear path already holds x in
        # its slot, which is what feed="raw" keeps.
        if self.feed == "corrected":
            self._slot(pos.p)[...] = shat
        elif self._combines_bases:
            self._slot(pos.p)[...] = x
        self._gram = G_new
        self._count = pos.m
        self._head = (pos.p + 1) % self.window
        self._shape, self._dtype = x.shape, x.dtype
        self.last_weights = np.array(c, copy=True)
        self.n_degenerate += int(np.count_nonzero(deg_last))
        return shat

    def _admit(self, state: ArrayLike) -> Array:
        """Phase 0: the state's type, shape and (where needed) basis checks; stores nothing."""
        x = self._check_state(state)
        if self.granularity == "token" and x.ndim != 2:
            raise ValueError(
                f"state: granularity='token' expects a token state (N, D), got {x.shape}"
            )
        if self.retraction is not None or self._needs_basis:
            if not (x.ndim == 2 and x.shape[0] >= x.shape[1]):
                raise ValueError(f"state: expected a basis (n, r) with n >= r, got {x.shape}")
            if not np.isfinite(x).all():
                self._reject_non_finite(x)
        if self._needs_basis:
            check_basis(x, "state")
        return x

    def _allocate(self, x: Array) -> None:
        """The buffers, once, at the first step (empty until the first commit).

        Token states are buffered as (N, window, D), so that each token's window
        is one contiguous (window, D) matrix for batched BLAS.
        """
        w = self.window
        if self.granularity == "token":
            self._buf = np.empty((x.shape[0], w, x.shape[1]), dtype=x.dtype)
            self._gram = np.zeros((x.shape[0], w, w))
        else:
            self._buf = np.empty((w, *x.shape), dtype=x.dtype)
            self._gram = np.zeros((w, w))

    def _positions(self) -> _RingPositions:
        """Where the new state goes and the window it makes, in physical slots."""
        return _ring_positions(self.window, self._count, self._head)

    def _gram_row(self, pos: _RingPositions, x: Array) -> Array:
        """Phase 1: the inner products of ``x`` with the window and with itself.

        A NaN or Inf in ``x`` reaches ``<x, x>``, so finiteness is checked there
        instead of by a separate pass over the state.
        """
        g = self._inner(pos.others, x, pos.m, pos.p)
        gp = g[..., pos.p]
        if not (math.isfinite(gp) if gp.ndim == 0 else np.isfinite(gp).all()):
            self._reject_non_finite(x)
        return g

    def _weights(
        self, pos: _RingPositions, g: Array
    ) -> tuple[Array, Array, Array, Array]:
        """Phase 2: the new window's Gram matrix and its last row of weights.

        ``g`` is in physical order. Returns the Gram matrix to keep (window x
        window, oldest first), the window's m x m block of it (contiguous), the
        weights ``c`` in logical order ((m,) or (N, m)) and which rows were
        degenerate. The weights are computed by the function :func:`affinity`
        uses.
        """
        m = pos.m
        if pos.full:
            # The oldest state leaves: entry (i + 1, j + 1) moves to (i, j), which in
            # each C-ordered (m, m) block is one shift of the flat index by m + 1.
            # One long copy per block instead of m - 1 short rows; it also writes
            # wrong values into the last column and row, which are overwritten
            # with the new row just below.
            G_new = np.empty_like(self._gram)
            flat_new = G_new.reshape(*G_new.shape[:-2], m * m)
            flat_old = self._gram.reshape(*G_new.shape[:-2], m * m)
            flat_new[..., : m * m - m - 1] = flat_old[..., m + 1 :]
        else:
            G_new = self._gram.copy()
        g_log = g[..., pos.order]
        G_new[..., m - 1, :m] = g_log
        G_new[..., :m, m - 1] = g_log
        # Contiguous, as the batch operator's matrix is: the weights' reductions
        # then run over the same memory layout (bit-identical results).
        GL = np.ascontiguousarray(G_new[..., :m, :m])
        C, deg, _ = _weights_from_gram(
            GL, self.affinity, temperature=self.temperature, exclude_self=self.exclude_self,
            ridge=self.ridge, last_row=True,
        )
        return G_new, GL, C[..., -1, :], deg[..., -1]

    def _convex(self, c: Array) -> bool:
        """Whether the linear path's row ``c`` is convex-like (``c >= 0``, ``sum <= 1``).

        Such a row cannot overflow and does not amplify rounding, so its
        correction's Gram row may come from algebra (:meth:`_corrected_row`).
        Always False for bases, which are combined by a mean or a retraction.
        """
        if self._combines_bases:
            return False
        if self.affinity != "lsr":
            # Rows normalised to sum 1: a non-negative row sums to 1 within
            # m * eps, so the sum test below cannot fail and is skipped.
            # (The least entry is >= 0 exactly when all are; NaN fails both ways.)
            return bool(c.min() >= 0)
        return bool((c >= 0).all() and (c.sum(axis=-1) <= 1.0 + 1e-9).all())

    def _combine(self, pos: _RingPositions, x: Array, c: Array, convex: bool) -> Array:
        """Phase 3: ``Shat = sum_j c_j S_j``, or the extrinsic mean / a retraction on bases.

        Returns ``Shat`` in the buffer dtype. ``convex`` is :meth:`_convex` of
        ``c``. The linear path overwrites the slot of ``x`` (the caller keeps
        a copy to restore where the step may still be rejected).
        """
        if self._combines_bases:
            # Bases: small states; use the logical window so that the result is
            # what `combine_window` computes on the same window. Every buffered
            # state was validated as a basis when it entered, so the mean runs
            # without re-checking the window each step.
            win = self._buf[pos.order]
            win[-1] = x
            if self.combine == "projector":
                _check_projector_weights(c)
                mean = mean_proj(win[None], c[None], check=False)
                shat64 = align(mean[0], x.astype(np.float64))
            else:
                comb = c @ win.reshape(pos.m, -1).astype(np.float64)
                shat64 = _retract(comb.reshape((1, *x.shape)), self.retraction)[0]
            return shat64.astype(x.dtype)
        c_phys = np.empty_like(c)
        c_phys[..., pos.order] = c
        # The slot is overwritten before the combination so that one BLAS
        # product reads the window once.
        self._slot(pos.p)[...] = x
        shat = self._linear(c_phys, pos.m)
        if not convex and not np.isfinite(shat).all():
            raise ValueError(
                "state: the correction overflows the floating-point range (step rejected)"
            )
        return shat

    def _corrected_row(
        self, pos: _RingPositions, GL: Array, c: Array, shat: Array, convex: bool
    ) -> Array:
        """Phase 4 (``feed="corrected"``): the Gram row of ``Shat``, which replaces ``x``.

        With a convex-like row (:meth:`_convex`: the linear path, on which the
        kernel is bilinear, since ``__init__`` rejects "projection" with
        "linear", ``feed="corrected"`` and no retraction) the row is exact
        algebra on the kept matrix, ``<Shat, S_l> = sum_j c_j G_jl`` and
        ``<Shat, Shat> = c^T G c`` (no third read of the window). Bases, and a
        mixed-sign row, which would amplify rounding by ``sum_j |c_j| > 1`` per
        step, have the row computed from the data instead. The row is returned
        in logical order (oldest first, ``Shat`` last).
        """
        if convex:
            gh = np.einsum("...ij,...j->...i", GL, c)
            gh[..., -1] = np.einsum("...i,...i->...", c, gh)
            return gh
        gh = self._inner(pos.others, shat, pos.m, pos.p)
        if not np.isfinite(gh[..., pos.p]).all():
            raise ValueError("state: the correction's squared norm overflows (step rejected)")
        return gh[..., pos.order]

    def _slot(self, p: int) -> Array:
        """A view of physical slot p of the buffer."""
        return self._buf[:, p] if self.granularity == "token" else self._buf[p]

    def _inner(self, others: tuple[slice, ...], y: Array, m: int, p: int) -> Array:
        """Row of inner products of ``y`` with buffered slots ``others`` and with itself."""
        buf = self._buf
        if self.affinity == "projection":
            # ||B_l^T y||_F^2 without re-validating the buffered states: they were
            # checked on entry or produced as bases (mean or retraction), and a
            # float32-rounded basis would fail a float64-tolerance check.
            g = np.empty(m)
            y64 = y.astype(np.float64)
            for sl in others:
                M = np.einsum("lnp,nq->lpq", buf[sl].astype(np.float64, copy=False), y64)
                g[sl] = np.einsum("lpq,lpq->l", M, M)
            yty = y64.T @ y64
            g[p] = float((yty * yty).sum())
            return g
        if self.granularity == "token":
            # buf is (N, window, D): one batched gemv per token over ALL m slots, the
            # slot p included (its old or unset content gives an entry that is
            # overwritten with <y, y> below). One call over m rows is cheaper than
            # two over the slices around p: a batched call costs N BLAS launches.
            with np.errstate(over="ignore", invalid="ignore"):
                g = np.matmul(buf[:, :m, :], y[:, :, None])[..., 0].astype(np.float64)
                g[:, p] = np.matmul(y[:, None, :], y[:, :, None])[:, 0, 0]
            return g
        d = y.size
        yf = y.reshape(d)
        flat = buf.reshape(buf.shape[0], d)
        g = np.empty(m)
        with np.errstate(over="ignore", invalid="ignore"):
            for sl in others:
                g[sl] = flat[sl] @ yf
            g[p] = yf @ yf
        return g

    def _linear(self, c_phys: Array, m: int) -> Array:
        """``sum_j c_j buf_j`` over the physical slots 0..m-1 (one read of the window)."""
        buf = self._buf
        shape = buf.shape[1:]
        with np.errstate(over="ignore", invalid="ignore"):
            if self.granularity == "token":
                # (N, 1, m) @ (N, m, D): one gemv per token over its window.
                cw = c_phys.astype(buf.dtype)[:, None, :]
                return np.matmul(cw, buf[:, :m, :])[:, 0, :]
            flat = buf.reshape(buf.shape[0], -1)
            return (c_phys.astype(buf.dtype) @ flat[:m]).reshape(shape)


_MOVED_TO_THEORY = ("optimal_window", "predicted_msd")


def __getattr__(name: str) -> Any:
    # The laws moved to grassmann_ssr.theory; the old import path works, with a
    # warning, for one release (0.2) and is then removed.
    if name in _MOVED_TO_THEORY:
        warnings.warn(
            f"grassmann_ssr.selfexpr.{name} moved to grassmann_ssr.theory.{name}; the old "
            "import path is deprecated and will be removed in version 0.3",
            DeprecationWarning,
            stacklevel=2,
        )
        from . import theory

        return getattr(theory, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
