"""The velocity-aware regularizer in the real-motion study: its gains, its two placements.

:class:`grassmann_ssr.alphabeta.GeodesicAlphaBeta` (docs/alphabeta.md) runs in
the study as four regularizers (:data:`VELOCITY`): with and without its
innovation gate, and either *fed back* (inside the factorization's loop, on its
read-out basis, where the study runs SSR) or *post hoc* (over the read-out
stream of the model alone, which it does not change).

The gains are chosen without the truth: :func:`tracking_index_from_stream`
reads Kalata's tracking index from the model alone's read-out stream at the
run's memory, by the moments of its second differences (docs/real_motion.md,
Proposition RM14), and
:meth:`~grassmann_ssr.alphabeta.GeodesicAlphaBeta.from_tracking_index` turns it
into the steady-state gains of the constant-velocity Kalman filter. A user has
that stream before installing the filter; nothing here reads the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from grassmann_ssr import manifold
from grassmann_ssr.alphabeta import DEFAULT_GATE, GeodesicAlphaBeta

__all__ = ["INDEX_RANGE", "MIN_FRAMES", "PLACEMENTS", "VELOCITY", "VelocitySpec", "full_rank_from",
           "post_hoc", "second_difference_moments", "tracking_index_from_stream"]

#: Where the filter acts: inside the model's loop, or over the model alone's read-outs.
PLACEMENTS = ("fed back", "post hoc")
#: The tracking index is clipped to this range: below it the gains keep a memory far
#: longer than any sequence (an estimated acceleration of 0), above it the filter passes
#: the stream through (an estimated noise of 0: nothing to smooth).
INDEX_RANGE = (1e-3, 1e3)
#: The fewest frames :func:`tracking_index_from_stream` reads (three lags of second
#: differences).
MIN_FRAMES = 5


@dataclass(frozen=True)
class VelocitySpec:
    """The geodesic alpha-beta filter as a regularizer of the study.

    ``gate`` is the innovation gate's threshold (None: no gate);
    ``placement`` is one of :data:`PLACEMENTS`. The gains are not part of the
    specification: each run reads them from its own stream.

    Examples
    --------
    >>> VelocitySpec(3.0, "post hoc").build(1.0)
    GeodesicAlphaBeta(alpha=0.75, beta=0.5, gate=3.0, scale_frames=20.0, min_scale=1e-08)
    """

    gate: float | None
    placement: str
    name: str = "alphabeta"

    def __post_init__(self) -> None:
        if self.placement not in PLACEMENTS:
            raise ValueError(f"placement: expected one of {PLACEMENTS}, got {self.placement!r}")

    @property
    def label(self) -> str:
        """The family's name and options, as a cell id would show them."""
        gate = "none" if self.gate is None else repr(self.gate)
        return f"alphabeta(gate={gate},{self.placement})"

    def build(self, tracking_index: float) -> GeodesicAlphaBeta:
        """The filter with the Kalman gains of ``tracking_index`` (and the gate)."""
        return GeodesicAlphaBeta.from_tracking_index(tracking_index, gate=self.gate)


#: The study's velocity-aware regularizers, by the label rows and cell ids carry.
VELOCITY = {
    "alphabeta": VelocitySpec(None, "fed back"),
    "alphabeta gated": VelocitySpec(DEFAULT_GATE, "fed back"),
    "alphabeta post hoc": VelocitySpec(None, "post hoc"),
    "alphabeta gated post hoc": VelocitySpec(DEFAULT_GATE, "post hoc"),
}


def second_difference_moments(stream: np.ndarray) -> tuple[float, float, float]:
    """``(g0, g1, g2)``: the autocovariances at lags 0, 1, 2 of a stream's second differences.

    Parameters
    ----------
    stream : ndarray, shape (T, n, r)
        Orthonormal bases, ``T >= 5``, each representative continuous with
        the one before (a model's read-outs are; others are aligned here).

    Returns
    -------
    g0, g1, g2 : float
        Means of ``<D_t, D_(t+j)>_F`` over t, with
        ``D_t = log(Y_t, Y_(t+1)) + log(Y_t, Y_(t-1))`` the second
        difference at ``Y_t`` (tangent at ``Y_t``; to first order in the
        steps, the second difference of tangent coordinates). A tangent at a
        neighbour is compared through the representatives' alignment, exact
        to first order in the steps.
    """
    Y = np.asarray(stream, dtype=np.float64)
    if Y.ndim != 3 or Y.shape[0] < MIN_FRAMES:
        raise ValueError(f"stream: expected shape (T, n, r) with T >= {MIN_FRAMES}, got "
                         f"{Y.shape}")
    aligned = [Y[0]]
    for t in range(1, Y.shape[0]):
        aligned.append(manifold.align(Y[t], aligned[-1]))
    A = np.stack(aligned)
    mid = A[1:-1]
    D = manifold.log(mid, A[2:]) + manifold.log(mid, A[:-2])
    g = [float(np.mean(np.sum(D[: D.shape[0] - j] * D[j:], axis=(-2, -1)))) for j in range(3)]
    return g[0], g[1], g[2]


#: Least squares of (g0, g1, g2) on (sigma_a^2, sigma^2): the second differences of the
#: white-acceleration model are an MA(2) with these autocovariances (Proposition RM14).
_DESIGN = np.array([[0.5, 6.0], [0.25, -4.0], [0.0, 1.0]])


def tracking_index_from_stream(stream: np.ndarray) -> float:
    """Kalata's tracking index ``sigma_a / sigma`` estimated from a stream, without the truth.

    Parameters
    ----------
    stream : ndarray, shape (T, n, r)
        Orthonormal bases (:func:`second_difference_moments`), ``T >= 5``.

    Returns
    -------
    float
        ``sqrt(a / s)``, clipped to :data:`INDEX_RANGE`, where ``(a, s)`` is
        the least-squares fit of the second differences' autocovariances
        ``(g0, g1, g2)`` by those of the white-acceleration model,
        ``(a/2 + 6 s, a/4 - 4 s, s)`` (docs/real_motion.md, Proposition
        RM14): ``a`` the acceleration's variance and ``s`` the noise's, per
        tangent coordinate. ``s <= 0`` (no white noise to see) gives the
        upper end, ``a <= 0`` the lower one.

    Examples
    --------
    >>> import numpy as np
    >>> from grassmann_ssr import manifold
    >>> g = np.random.default_rng(0)
    >>> U0, T = np.eye(6)[:, :2], 2000
    >>> w = 2e-6 * g.standard_normal((T, 4, 2))             # white acceleration, sigma_a
    >>> u = np.cumsum(w, 0); path = np.cumsum(u - w / 2, 0)  # p' = p + u + w/2, u' = u + w
    >>> H = np.zeros((T, 6, 2)); H[:, 2:] = path + 2e-6 * g.standard_normal((T, 4, 2))
    >>> est = tracking_index_from_stream(manifold.exp(U0, H))
    >>> bool(0.8 < est < 1.25)   # the truth: sigma_a / sigma = 1
    True
    """
    g = np.array(second_difference_moments(stream))
    a, s = np.linalg.lstsq(_DESIGN, g, rcond=None)[0]
    low, high = INDEX_RANGE
    if not s > 0:
        return high
    if not a > 0:
        return low
    return float(min(max(math.sqrt(a / s), low), high))


def full_rank_from(states: np.ndarray) -> int:
    """The first frame whose factorization state has full rank (``len(states)`` if none).

    The model calls a regularizer from that frame on
    (:class:`grassmann_ssr.toy_recurrent.ToyFactorization`: a memory of lower
    rank has no estimate yet); the post hoc filter starts there too. The rank
    tolerance is the model's: singular values above ``n eps s_1``.
    """
    s = np.linalg.svd(np.asarray(states), compute_uv=False)
    n = states.shape[-2]
    tol = n * float(np.finfo(np.float64).eps)
    full = (s[:, 0] > 0) & np.all(s > tol * s[:, :1], axis=1)
    hits = np.flatnonzero(full)
    return int(hits[0]) if hits.size else len(states)


def post_hoc(readouts: np.ndarray, updated: np.ndarray, start: int,
             regularizer: GeodesicAlphaBeta) -> np.ndarray:
    """The filter run over a model's read-out stream, which it does not change; ``(T, n, r)``.

    Frames before ``start`` pass unchanged (no estimate yet), and so does a
    frame the model did not update before the filter's first step; a frame it
    did not update later repeats the filter's last output (the filter counts
    steps, as it does inside the loop).
    """
    regularizer.reset()
    out = np.array(readouts, dtype=np.float64, copy=True)
    last = None
    for t in range(start, len(out)):
        if updated[t]:
            last = regularizer.step(readouts[t])
        if last is not None:
            out[t] = last
    return out
