"""A velocity-aware streaming regularizer on G(n, r): the geodesic alpha-beta filter.

SSR, FuseAlpha and every regularizer whose weights are a convex combination
of past states estimate where the truth *was*: on a truth that keeps moving
they lag. The alpha-beta filter of radar tracking [1]_, [2]_ also estimates
the velocity and predicts with it, so under constant speed it has no lag.
:class:`GeodesicAlphaBeta` is that filter written on the Grassmann manifold:
it predicts along the geodesic of its velocity estimate, corrects toward
the observation by a geodesic step, and carries its velocity between tangent
spaces by parallel transport (:func:`grassmann_ssr.manifold.transport`). An
optional innovation gate bounds the influence of outlier frames.

It follows the :class:`grassmann_ssr.selfexpr.StreamingRegularizer` protocol
(``reset``, ``step``, ``last_weights``, ``n_degenerate``), so it runs inside
:func:`grassmann_ssr.toy_recurrent.run` like SSR. The derivations are in
``docs/alphabeta.md`` (Propositions AB1 to AB4). This module imports
:mod:`grassmann_ssr.manifold`, the argument checks and, for the Kalman gains,
:mod:`grassmann_ssr.frontier`.

References
----------
.. [1] T. R. Benedict, G. W. Bordner, "Synthesis of an optimal set of radar
   track-while-scan smoothing equations", IRE Trans. Automatic Control 7(4),
   27-32, 1962. :doi:`10.1109/TAC.1962.1105477`
.. [2] P. R. Kalata, "The tracking index: a generalized parameter for
   alpha-beta and alpha-beta-gamma target trackers", IEEE Trans. Aerospace
   and Electronic Systems 20(2), 174-182, 1984.
   :doi:`10.1109/TAES.1984.310438`
.. [3] A. Edelman, T. A. Arias, S. T. Smith, "The geometry of algorithms with
   orthogonality constraints", SIAM J. Matrix Anal. Appl. 20(2), 303-353,
   1998. :doi:`10.1137/S0895479895290954`
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._validation import check_positive, real_array
from .frontier import kalman_gains
from .manifold import align, check_basis, log, orthonormalize, project_tangent, transport

__all__ = ["DEFAULT_GATE", "GeodesicAlphaBeta"]

Array = NDArray[np.float64]

#: The gate threshold the docs recommend: an innovation more than 3 times the running
#: innovation scale is down-weighted (docs, Proposition AB4).
DEFAULT_GATE = 3.0

# The first innovations only seed the scale (they are averaged, not gated): one innovation
# of a few tangent coordinates can be far below the mean, and gating against it would clip
# ordinary frames.
_SEED_INNOVATIONS = 4


def _check_gains(alpha: Any, beta: Any) -> tuple[float, float]:
    """``0 < alpha <= 1`` and ``0 <= beta < 4 - 2 alpha`` (the filter's stability region)."""
    try:
        a = check_positive(alpha, "alpha", allow_zero=False)
    except ValueError:  # one message for every alpha outside (0, 1]
        a = math.nan
    if not 0.0 < a <= 1.0:
        raise ValueError(f"alpha: expected a finite number in (0, 1], got {alpha!r}")
    b = check_positive(beta, "beta")
    if not b < 4.0 - 2.0 * a:
        raise ValueError(
            f"beta: expected a number in [0, 4 - 2 alpha) = [0, {4.0 - 2.0 * a:g}) (outside it "
            f"the alpha-beta filter is unstable), got {beta!r}"
        )
    return a, b


class GeodesicAlphaBeta:
    """The alpha-beta (constant-velocity) filter on G(n, r), with an optional innovation gate.

    Parameters
    ----------
    alpha : float
        Position gain, ``0 < alpha <= 1``: the fraction of the innovation
        (the geodesic from the prediction to the observation) the estimate
        moves by. ``alpha = 1`` passes the observations through.
    beta : float
        Velocity gain, ``0 <= beta < 4 - 2 alpha`` (the stability region of
        the alpha-beta filter). ``beta = 0`` keeps no velocity: the filter
        is then the geodesic exponential smoother
        ``U <- exp(U, alpha log(U, X))``.
    gate : float or None, optional
        None (default): no gate. A number ``> 0``: innovations longer than
        ``gate`` times the running innovation scale are clipped to that
        length (a Huber weight on both gains); :data:`DEFAULT_GATE` (3) is
        the recommended threshold.
    scale_frames : float, optional
        Memory of the innovation scale, in frames, ``>= 1`` (default 20):
        ``scale^2`` is the mean of the first ``scale_frames`` squared
        innovations, then an exponential moving average with weight
        ``1 / scale_frames`` on each new one. Used only with a gate.
    min_scale : float, optional
        A floor on the scale, in radians, ``>= 0`` (default 1e-8): an
        innovation shorter than ``gate * min_scale`` is never clipped. It
        keeps a noiseless stream, whose innovations are rounding
        (~1e-16), from clipping every real change of speed.

    Attributes
    ----------
    last_weights : ndarray or None
        ``[1 - a, a]``, the geodesic weights of the prediction and of the
        observation in the last estimate (it lies at fraction ``a`` of the
        geodesic from the prediction to the observation), ``a = alpha * w``
        with ``w`` the gate's weight (1 without a gate). ``[1.]`` at the
        first step (the observation itself), ``[0., 1.]`` at the second with
        ``beta > 0`` (the two-point start). None before the first step.
    n_degenerate : int
        Always 0: no step falls back to passing the state unchanged.
    n_gated : int
        Steps whose innovation the gate clipped (``w < 1``).

    Raises
    ------
    TypeError
        A gain or an option that is not a real number.
    ValueError
        ``alpha`` outside (0, 1], ``beta`` outside ``[0, 4 - 2 alpha)``,
        ``gate <= 0``, ``scale_frames < 1``, ``min_scale < 0``, or any of them
        not finite.

    Notes
    -----
    State: the estimate ``U`` (an orthonormal basis) and a velocity ``V``
    tangent at ``U`` (per frame). A step with the observation ``X``
    (docs, Proposition AB1):

    1. predict: ``P = exp(U, V)``, and the velocity carried to ``P``,
       ``V_P = transport(U, V, V)`` (the geodesic's own velocity; parallel
       transport in the closed form of [3]_);
    2. innovation: ``E = log(P, X)``, tangent at ``P``; with a gate,
       ``E <- w E``, ``w = min(1, gate * max(scale, min_scale) / ||E||_F)``;
    3. correct: ``U' = exp(P, alpha E)``, and
       ``V' = transport(P, alpha E, V_P + beta E)``: both terms live at
       ``P``, so their sum is carried to ``U'`` along the correction's
       geodesic.

    Warm-up: the first step sets ``U = X``, ``V = 0`` and returns ``X``;
    the second (``beta > 0``) is the two-point start
    ``U = exp(U_prev, L)`` (the subspace ``X``) and
    ``V = transport(U_prev, L, L)`` with ``L = log(U_prev, X)`` (the velocity
    of the geodesic through the first two observations, at the second). The
    recursion runs from the third step on (from the second with
    ``beta = 0``). On a geodesic at constant speed the prediction is then
    exact: after warm-up the filter tracks the truth with no lag
    (Proposition AB2). For small angles it is the Euclidean alpha-beta
    filter on tangent coordinates, whose stability region and position
    noise gain ``(2 alpha^2 + 2 beta - 3 alpha beta) / (alpha (4 - 2 alpha -
    beta))`` it inherits ([1]_, [2]_; Proposition AB3).

    The gate (Proposition AB4) clips the innovation instead of rejecting the
    frame: a rejected frame would leave a filter whose truth has really
    jumped locked out for good, while a clipped one still moves toward the
    observation by at most ``alpha * gate * scale`` per frame. The scale is
    updated with the clipped innovation (``||w E||^2``), so one outlier
    raises it by a bounded amount, and a lasting rise of the noise is still
    followed.

    Choosing the gains (docs/alphabeta.md, Sec. 4): the steady-state gains
    of the constant-velocity Kalman filter come from
    ``grassmann_ssr.frontier.kalman_gains(tracking_index)``, Kalata's
    tracking index [2]_ being the truth's acceleration (what a
    constant-velocity model cannot predict) over the observation noise per
    tangent coordinate; :meth:`from_tracking_index` builds the filter with
    them. The speed ``v`` and
    the noise ``sigma^2 s`` that :func:`grassmann_ssr.theory.diagnose` reads
    from a stream give ``q = sigma^2 s / v^2`` and ``sigma``. By hand: a
    longer memory (smaller gains, e.g. on the Benedict-Bordner curve
    ``beta = alpha^2 / (2 - alpha)`` [1]_) for a noisier stream, since the
    noise gain falls with both gains; under constant speed there is no lag
    whatever the gains, and on a truth that turns or changes speed the
    filter lags like any constant-velocity filter, by
    ``(1 - alpha) a / beta`` for an acceleration ``a`` (rad per frame^2).

    The representative: the internal estimate is the basis the geodesic
    steps produce (the velocity is a horizontal vector at that basis); the
    returned state is the basis of the same subspace closest to the
    observation passed in (:func:`grassmann_ssr.manifold.align`). All
    arithmetic is in float64; float32 observations are accepted (validated
    at float32's tolerance and re-orthonormalised in float64).

    Examples
    --------
    >>> import numpy as np
    >>> from grassmann_ssr import manifold
    >>> U0 = np.eye(4)[:, :2]
    >>> H = np.zeros((4, 2)); H[2, 0] = 0.05                # 0.05 rad per frame
    >>> truth = [manifold.exp(U0, t * H) for t in range(6)]
    >>> f = GeodesicAlphaBeta(alpha=0.5, beta=0.2)
    >>> out = [f.step(X) for X in truth]
    >>> float(manifold.dist_proj(out[-1], truth[-1])) < 1e-14  # no lag on a geodesic
    True
    >>> f.last_weights
    array([0.5, 0.5])
    """

    last_weights: Array | None
    n_degenerate: int

    def __init__(
        self,
        alpha: float,
        beta: float,
        *,
        gate: float | None = None,
        scale_frames: float = 20.0,
        min_scale: float = 1e-8,
    ) -> None:
        self.alpha, self.beta = _check_gains(alpha, beta)
        self.gate = None if gate is None else check_positive(gate, "gate", allow_zero=False)
        frames = check_positive(scale_frames, "scale_frames", allow_zero=False)
        if frames < 1.0:
            raise ValueError(f"scale_frames: expected a finite number >= 1, got {scale_frames!r}")
        self.scale_frames = frames
        self.min_scale = check_positive(min_scale, "min_scale")
        self.reset()

    @classmethod
    def from_tracking_index(cls, tracking_index: float, **options: Any) -> GeodesicAlphaBeta:
        """The filter with the constant-velocity Kalman filter's steady-state gains.

        Parameters
        ----------
        tracking_index : float
            Kalata's ``lambda = sigma_a / sigma`` (one frame per step): the
            standard deviation of the truth's acceleration per tangent
            coordinate (rad per frame^2) over that of the observation noise,
            ``> 0``. :func:`grassmann_ssr.frontier.kalman_gains` gives the gains.
        **options
            ``gate``, ``scale_frames``, ``min_scale``, as for the constructor.

        Examples
        --------
        >>> GeodesicAlphaBeta.from_tracking_index(1.0)
        GeodesicAlphaBeta(alpha=0.75, beta=0.5, gate=None, scale_frames=20.0, min_scale=1e-08)
        """
        alpha, beta = kalman_gains(tracking_index)
        return cls(alpha, beta, **options)

    def __repr__(self) -> str:
        return (
            f"GeodesicAlphaBeta(alpha={self.alpha!r}, beta={self.beta!r}, gate={self.gate!r}, "
            f"scale_frames={self.scale_frames!r}, min_scale={self.min_scale!r})"
        )

    # -- the protocol ---------------------------------------------------------------
    def reset(self) -> None:
        """Forget the estimate, the velocity and the innovation scale; zero the counters."""
        self.last_weights = None
        self.n_degenerate = 0
        self.n_gated = 0
        self._U: Array | None = None
        self._V: Array | None = None
        self._steps = 0
        self._scale_sq: float | None = None  # running mean of squared (clipped) innovations
        self._n_innovations = 0
        self._last_innovation: float | None = None

    @property
    def n_steps(self) -> int:
        """Steps taken since the last :meth:`reset` (rejected steps do not count)."""
        return self._steps

    @property
    def estimate(self) -> Array | None:
        """A copy of the current estimate (the internal basis), None before the first step."""
        return None if self._U is None else self._U.copy()

    @property
    def velocity(self) -> Array | None:
        """A copy of the velocity, tangent at :attr:`estimate`; None before the first step."""
        return None if self._V is None else self._V.copy()

    @property
    def innovation_scale(self) -> float | None:
        """The running innovation scale ``sqrt(scale^2)`` in radians; None before one."""
        return None if self._scale_sq is None else math.sqrt(self._scale_sq)

    @property
    def last_innovation(self) -> float | None:
        """``||E||_F`` of the last step's innovation, before the gate; None in warm-up."""
        return self._last_innovation

    def step(self, state: ArrayLike) -> Array:
        """Filter one observation.

        Parameters
        ----------
        state : array_like, shape (n, r)
            The observed subspace, an orthonormal basis, of the shape of the
            first state of the sequence.

        Returns
        -------
        ndarray, shape (n, r)
            The estimate, float64: the basis of the estimated subspace
            closest to ``state``. A new array.

        Raises
        ------
        TypeError
            A state that is not real numeric.
        ValueError
            A state that is not an (n, r) orthonormal basis (non-finite
            entries included) or whose shape differs from the first state's
            (call :meth:`reset` to start a sequence of another shape). After
            a rejected step the filter is exactly as it was before the call.
        """
        x = self._admit(state)
        scale_sq, n_innov, gated, innov = self._scale_sq, self._n_innovations, False, None
        if self._U is None:
            # Step 1: the first observation is the estimate; no velocity yet.
            U_new, V_new = x.copy(), np.zeros_like(x)
            weights = np.ones(1)
        elif self._steps == 1 and self.beta > 0:
            # Step 2, the two-point start: the estimate is the observation, reached along the
            # geodesic from the first one, and the velocity that geodesic's own at its end.
            # Every argument below is valid by construction (x was checked on
            # admission, the rest are this filter's own outputs): no re-validation.
            # (transport's return_point: the end point exp(U, L) from the same SVD of L.)
            L = log(self._U, x, check=False)
            U_new, V_new = transport(self._U, L, L, check=False, return_point=True)
            weights = np.array([0.0, 1.0])
        else:
            # Step 1 of the recursion: predict along the velocity's geodesic.
            P, V_P = transport(self._U, self._V, self._V, check=False, return_point=True)
            # Step 2: the innovation, and the gate's weight on it.
            E = log(P, x, check=False)
            e = E.ravel()
            innov = math.sqrt(float(e.dot(e)))  # ||E||_F as np.linalg.norm takes it, same bits
            w = 1.0
            if self.gate is not None:
                w, scale_sq, n_innov = self._gate(innov, scale_sq, n_innov)
                gated = w < 1.0
                E = w * E
            # Step 3: correct by a geodesic step; both V_P and E live at P, so their
            # combination is carried to the new estimate along the correction's geodesic.
            aE = self.alpha * E
            U_new, V_new = transport(P, aE, V_P + self.beta * E, check=False, return_point=True)
            a = self.alpha * w
            weights = np.array([1.0 - a, a])
        # Rounding leaves V_new horizontal to ~eps only; one projection keeps U^T V = 0 from
        # drifting over a long stream (exp's tangent check would reject it eventually).
        V_new = project_tangent(U_new, V_new)
        out = align(U_new, x)
        # Commit (nothing below can fail).
        self._U, self._V = U_new, V_new
        self._steps += 1
        self._scale_sq, self._n_innovations = scale_sq, n_innov
        self._last_innovation = innov
        self.n_gated += int(gated)
        self.last_weights = weights
        return out

    # -- the parts of a step --------------------------------------------------------
    def _admit(self, state: ArrayLike) -> Array:
        """The observation as a float64 orthonormal (n, r) basis; stores nothing."""
        x = real_array(state, "state")
        if x.ndim != 2 or x.shape[0] < x.shape[1] or x.size == 0:
            raise ValueError(
                f"state: expected an orthonormal basis of shape (n, r) with n >= r >= 1, got "
                f"shape {x.shape}"
            )
        if self._U is not None and x.shape != self._U.shape:
            raise ValueError(
                f"state: expected shape {self._U.shape} (the shape of the first state), got "
                f"{x.shape}; call reset() to start a sequence of another shape"
            )
        # The message of check_basis names `state` (finite entries, orthonormal columns).
        # (x may be the caller's array itself: it is only read, and never kept.)
        x = check_basis(x, "state")
        if np.asarray(state).dtype != np.float64:
            # Validated at the input precision: make it a float64-accurate basis.
            x = orthonormalize(x)
        return x

    def _gate(self, innov: float, scale_sq: float | None, n: int) -> tuple[float, float, int]:
        """The gate's weight for an innovation of norm ``innov``, and the updated scale.

        The first innovations seed the scale and are not gated; later ones are clipped to
        ``gate * max(scale, min_scale)``, and the scale takes the clipped one with the weight
        ``max(1 / scale_frames, 1 / n)`` (a plain mean until ``scale_frames`` innovations,
        then an exponential moving average).
        """
        w = 1.0
        if n >= _SEED_INNOVATIONS:
            limit = self.gate * max(math.sqrt(scale_sq), self.min_scale)
            if innov > limit:
                w = limit / innov
        n += 1
        lam = max(1.0 / self.scale_frames, 1.0 / n)
        clipped_sq = (w * innov) ** 2
        scale_sq = clipped_sq if scale_sq is None else (1.0 - lam) * scale_sq + lam * clipped_sq
        return w, scale_sq, n
