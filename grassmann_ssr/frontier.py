"""The lag–noise frontier of causal filters, and the bounds it gives SSR.

In the linearised regime of ``docs/theory.md`` (truth at constant speed ``v``,
i.i.d. tangent noise ``sigma`` per coordinate, ``s = r (n - r)`` coordinates,
``q = sigma^2 s / v^2`` in frames squared) a unit-DC filter ``g`` of the
observations has ``MSD = v^2 (L^2 + q N)``, ``L`` its lag and ``N`` its noise
gain (Propositions T1, T2). This module places SSR, a model's memory and the
classical trackers in that ``(L, N)`` plane (docs/theory.md, Section 6,
Propositions T9 to T14).

Public API
----------
retuned_memory, exponential_frontier, frontier_ratio
    Raw-feed SSR inside an exponential memory's loop is that memory retuned
    (T9); a uniform window and an exponential memory share the frontier
    ``N = 1 / (2 L + 1)`` (T10); a filter's noise gain over that frontier.
convex_frontier, ramp_filter, best_memory, best_convex, convex_bound
    The least noise gain of a causal filter with non-negative taps at a given
    lag, a decreasing ramp (T11); the best-tuned memory, the best convex
    filter and their MSD ratio ``B(q)``, the most any convex-weight
    regularizer can gain over the tuned memory on constant-speed motion (T12).
second_moment, acceleration_bias
    The bias of any filter under constant acceleration (T13).
line_fit_filter, line_fit_noise_gain, alpha_beta_filter, alpha_beta_noise_gain, kalman_gains
    Filters with signed taps that cancel the lag (T13): the least-squares
    line fit (the Gauss–Markov bound of a growing window), the steady-state
    alpha-beta filter and the constant-velocity Kalman gains from the
    tracking index.
projection_outlier_weights, outlier_influence, outlier_break_even, gate_false_rejection
    One outlier frame against SSR with the projection affinity, against an
    exponential memory, and against an innovation gate (T14).

References
----------
.. [1] P. R. Kalata, "The tracking index: a generalized parameter for
   alpha-beta and alpha-beta-gamma target trackers", IEEE Trans. Aerospace
   and Electronic Systems 20(2), 1984.
.. [2] T. R. Benedict, G. W. Bordner, "Synthesis of an optimal set of radar
   track-while-scan smoothing equations", IRE Trans. Automatic Control 7(4),
   1962.
.. [3] Y. Bar-Shalom, X. R. Li, T. Kirubarajan, "Estimation with
   Applications to Tracking and Navigation", Wiley, 2001.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from ._lazy import scipy_special
from ._validation import check_int, check_positive, check_range, check_window_size
from .theory import Filter

__all__ = [
    "acceleration_bias",
    "alpha_beta_filter",
    "alpha_beta_noise_gain",
    "best_convex",
    "best_memory",
    "convex_bound",
    "convex_frontier",
    "exponential_frontier",
    "frontier_ratio",
    "gate_false_rejection",
    "kalman_gains",
    "line_fit_filter",
    "line_fit_noise_gain",
    "outlier_break_even",
    "outlier_influence",
    "projection_outlier_weights",
    "ramp_filter",
    "retuned_memory",
    "second_moment",
]

Array = np.ndarray


def _check_filter(f: object, name: str = "f") -> Filter:
    if not isinstance(f, Filter):
        raise TypeError(f"{name}: expected a theory.Filter, got {type(f).__name__}")
    return f


def _check_lag(lag: ArrayLike) -> Array:
    try:
        lags = np.asarray(lag, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"lag: expected real numbers (frames), got {lag!r}") from None
    if not np.all(np.isfinite(lags)) or np.any(lags < 0):
        raise ValueError(f"lag: expected finite lags >= 0 (frames), got {lag!r}")
    return lags


def _check_q(q: float) -> float:
    return check_positive(q, "q", allow_zero=False)


# --------------------------------------------------------------------------- T9, T10
def retuned_memory(k: int, memory: float) -> float:
    r"""The exponential memory equivalent to raw-feed SSR inside a memory's loop.

    Parameters
    ----------
    k : int
        SSR's window, ``>= 1`` (uniform weights, raw feed).
    memory : float
        The model's exponential memory ``beta`` in ``[0, 1)``.

    Returns
    -------
    float
        ``beta_eq = (k - 1 + 2 beta) / (k + 1)``: ``feedback(ssr_filter(k, "raw"),
        beta)`` has the lag and the noise gain of ``exponential_filter(beta_eq)``.

    Raises
    ------
    ValueError
        ``k < 1`` or ``memory`` outside ``[0, 1)``.

    Notes
    -----
    The loop has ``2 L + 1 = (k + beta) / (1 - beta)`` and
    ``N = (1 - beta) / (k + beta)`` (docs/theory.md, Proposition T9); the
    memory with ``(1 + beta_eq) / (1 - beta_eq) = 2 L + 1`` is ``beta_eq``.

    Examples
    --------
    >>> from grassmann_ssr.theory import exponential_filter, feedback, ssr_filter
    >>> retuned_memory(7, 0.5)
    0.875
    >>> g, h = feedback(ssr_filter(7, "raw"), 0.5), exponential_filter(0.875)
    >>> round(g.lag - h.lag, 9), round(g.noise_gain - h.noise_gain, 12)
    (0.0, 0.0)
    """
    k = check_window_size(k, "k")
    beta = check_range(memory, "memory", 0.0, 1.0)
    if beta >= 1.0:
        raise ValueError(f"memory: expected a number in [0, 1), got {memory!r}")
    return (k - 1.0 + 2.0 * beta) / (k + 1.0)


def exponential_frontier(lag: ArrayLike) -> Array | float:
    r"""The noise gain ``1 / (2 L + 1)`` of an exponential memory, or a uniform window, at lag L.

    Parameters
    ----------
    lag : float or array_like
        Lag(s) in frames, ``>= 0``.

    Returns
    -------
    float or ndarray

    Notes
    -----
    ``exponential_filter(beta)``: ``L = beta / (1 - beta)``, ``N = (1 - beta) /
    (1 + beta) = 1 / (2 L + 1)``; ``ssr_filter(k, "raw")``: ``L = (k - 1) / 2``,
    ``N = 1 / k = 1 / (2 L + 1)`` (docs/theory.md, Proposition T10).

    Examples
    --------
    >>> exponential_frontier(3.5)          # a window of 8 and a memory of 7 / 9
    0.125
    """
    lags = _check_lag(lag)
    out = 1.0 / (2.0 * lags + 1.0)
    return float(out) if out.ndim == 0 else out


def frontier_ratio(f: Filter) -> float:
    r"""``N_g (2 L_g + 1)``: a filter's noise gain over the exponential frontier at its lag.

    1 on the frontier, above 1 for a filter that a retuned memory beats at
    equal lag, below 1 for one that beats every memory at its lag (the
    convex frontier reaches 8/9, Proposition T11).

    Parameters
    ----------
    f : theory.Filter
        A stable filter with unit DC gain and lag ``>= 0``.

    Returns
    -------
    float

    Raises
    ------
    ValueError
        An unstable filter, a DC gain other than 1, a negative lag.
    TypeError
        ``f`` is not a :class:`~grassmann_ssr.theory.Filter`.

    Examples
    --------
    >>> from grassmann_ssr.theory import feedback, ssr_filter
    >>> round(frontier_ratio(feedback(ssr_filter(8, "raw"), 0.5)), 12)
    1.0
    >>> round(frontier_ratio(feedback(ssr_filter(8, "corrected"), 0.5)), 4)
    1.2856
    """
    f = _check_filter(f)
    if not f.stable:
        raise ValueError("f: expected a stable filter (poles inside the unit circle)")
    if not abs(f.dc_gain - 1.0) <= 1e-9:
        raise ValueError(f"f: expected unit DC gain, got {f.dc_gain!r}")
    lag = f.lag
    if lag < -1e-12:
        raise ValueError(f"f: expected a lag >= 0, got {lag!r} (a filter that extrapolates)")
    return f.noise_gain * (2.0 * lag + 1.0)


# --------------------------------------------------------------------------- T11, T12
def _ramp_coefficients(lag: float) -> tuple[int, float, float]:
    """Support ``m`` and the line ``g_j = lam + mu j`` of the convex frontier at ``lag``."""
    m = math.floor(3.0 * lag) + 2
    lam = (2.0 * (2 * m - 1) - 6.0 * lag) / (m * (m + 1))
    mu = 12.0 * (lag - (m - 1) / 2.0) / (m * (m - 1) * (m + 1))
    return m, lam, mu


def _piece_noise_gain(m: int, lag: float) -> float:
    """``N_m(L) = lam + mu L`` on the piece of support ``m`` (a quadratic in L)."""
    a = 2.0 * (2 * m - 1) / (m * (m + 1))
    b = -12.0 / (m * (m + 1))
    c = 12.0 / (m * (m - 1) * (m + 1))
    return a + lag * (b + c * lag)


def convex_frontier(lag: ArrayLike) -> Array | float:
    r"""The least noise gain of a causal filter with non-negative taps, unit DC gain and lag L.

    Parameters
    ----------
    lag : float or array_like
        Lag(s) in frames, ``>= 0``.

    Returns
    -------
    float or ndarray
        ``N*(L) = min sum_j g_j^2`` subject to ``sum_j g_j = 1``,
        ``sum_j j g_j = L``, ``g_j >= 0``.

    Raises
    ------
    ValueError
        A negative or non-finite lag.

    Notes
    -----
    The minimiser is the ramp ``g_j = lam + mu j`` on ``j = 0 .. m - 1``,
    ``m = floor(3 L) + 2``, with

    .. math:: \lambda = \frac{2(2m-1) - 6L}{m(m+1)}, \qquad
              \mu = \frac{12\,(L - (m-1)/2)}{m(m-1)(m+1)}, \qquad
              N^*(L) = \lambda + \mu L

    (docs/theory.md, Proposition T11); at ``L = (m - 1)/3`` the ramp is
    proportional to ``m - j`` and ``N* = 2 (2m + 1) / (3 m (m + 1))``.
    ``N*(L) (2 L + 1)`` tends to 8/9 as ``L`` grows.

    Examples
    --------
    >>> round(convex_frontier(1.0), 12)    # m = 4: 2 * 9 / (3 * 4 * 5)
    0.3
    >>> convex_frontier(0.0)               # the identity
    1.0
    """
    lags = _check_lag(lag)
    out = np.empty(lags.shape)
    flat = out.reshape(-1)
    for i, L in enumerate(lags.reshape(-1)):
        _, lam, mu = _ramp_coefficients(float(L))
        flat[i] = lam + mu * float(L)
    return float(out) if out.ndim == 0 else out


def ramp_filter(lag: float) -> Filter:
    """The convex-frontier optimum at a lag: the decreasing ramp, as a FIR :class:`Filter`.

    Parameters
    ----------
    lag : float
        Lag in frames, ``>= 0``.

    Returns
    -------
    theory.Filter
        ``b = (g_0, ..., g_(m-1))``, ``a = [1]``; unit DC gain, lag ``lag``,
        noise gain :func:`convex_frontier` of ``lag`` (Proposition T11).

    Raises
    ------
    ValueError
        A negative or non-finite lag.

    Examples
    --------
    >>> f = ramp_filter(1.0)
    >>> f.b.round(12).tolist()             # proportional to 4, 3, 2, 1
    [0.4, 0.3, 0.2, 0.1]
    >>> round(f.lag, 12), round(f.noise_gain, 12)
    (1.0, 0.3)
    """
    L = float(_check_lag(lag))
    m, lam, mu = _ramp_coefficients(L)
    # The last tap is exactly 0 at L = (m - 2)/3; rounding may make it -1e-17.
    g = np.maximum(lam + mu * np.arange(m), 0.0)
    # At L = (m - 2)/3 the last tap is an exact 0 that rounding leaves at about eps times
    # the first: it is dropped (the ramp then has m - 1 taps, the previous piece's end).
    if g[-1] <= 16 * np.finfo(np.float64).eps * g[0]:
        g = g[:-1]
    return Filter(g, [1.0])


def best_memory(q: float) -> tuple[float, float]:
    r"""The best-tuned exponential memory on constant-speed motion.

    Parameters
    ----------
    q : float
        ``sigma^2 s / v^2`` (frames squared), ``> 0``.

    Returns
    -------
    memory : float
        ``beta* = L / (1 + L)``, ``L`` the root of ``L (2 L + 1)^2 = q``.
    msd : float
        ``min_L (L^2 + q / (2 L + 1))``: the MSD over ``v^2``.

    Raises
    ------
    ValueError
        ``q <= 0`` or not finite.

    Notes
    -----
    ``d/dL (L^2 + q/(2L+1)) = 2 L - 2 q / (2 L + 1)^2`` is increasing, with one
    root (docs/theory.md, Proposition T12).

    Examples
    --------
    >>> beta, msd = best_memory(9.0)       # L (2L + 1)^2 = 9 at L = 1
    >>> round(beta, 12), round(msd, 12)
    (0.5, 4.0)
    """
    q = _check_q(q)
    # The increasing cubic 4L^3 + 4L^2 + L - q; its root lies in (0, cbrt(q / 4)].
    lo, hi = 0.0, (q / 4.0) ** (1.0 / 3.0)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid * (2 * mid + 1) ** 2 < q:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 4 * np.finfo(float).eps * hi:
            break
    L = 0.5 * (lo + hi)
    return L / (1.0 + L), L * L + q / (2.0 * L + 1.0)


def best_convex(q: float) -> tuple[float, float]:
    r"""The best filter with non-negative taps on constant-speed motion: lag and MSD.

    Parameters
    ----------
    q : float
        ``sigma^2 s / v^2`` (frames squared), ``> 0``.

    Returns
    -------
    lag : float
        The minimiser of ``L^2 + q N*(L)``.
    msd : float
        Its value, the MSD over ``v^2``; :func:`ramp_filter` of ``lag`` attains it.

    Raises
    ------
    ValueError
        ``q <= 0`` or not finite.

    Notes
    -----
    ``f(L) = L^2 + q N*(L)`` is convex and continuously differentiable
    (``N*`` is the value of a convex program in the right-hand side of a
    linear constraint, and its slope, the constraint's multiplier, is
    continuous). On the piece of support ``m`` its slope at the right end
    ``L = (m - 1)/3`` is ``2 (m - 1)/3 - 4 q / (m (m + 1))``, so the minimiser
    lies on the smallest piece with ``m^3 - m >= 6 q``, at

    .. math:: L^* = \frac{6 q (m - 1)}{m (m - 1)(m + 1) + 12 q}

    (docs/theory.md, Proposition T12).

    Examples
    --------
    >>> lag, msd = best_convex(1.0)        # m = 2: L* = 6 / 18
    >>> round(lag, 6), round(msd, 6)
    (0.333333, 0.666667)
    """
    q = _check_q(q)
    m = max(2, round((6.0 * q) ** (1.0 / 3.0)))
    # Exact integer arithmetic against 6 q: step to the smallest m with m^3 - m >= 6 q.
    while m > 2 and (m - 1) ** 3 - (m - 1) >= 6.0 * q:
        m -= 1
    while m**3 - m < 6.0 * q:
        m += 1
    L = 6.0 * q * (m - 1) / (m * (m - 1) * (m + 1) + 12.0 * q)
    return L, L * L + q * _piece_noise_gain(m, L)


def convex_bound(q: float) -> float:
    r"""``B(q)``: the least MSD ratio of a convex-weight filter to the best-tuned memory.

    Parameters
    ----------
    q : float
        ``sigma^2 s / v^2`` (frames squared), ``> 0``.

    Returns
    -------
    float
        ``min_L (L^2 + q N*(L)) / min_L (L^2 + q / (2L + 1))`` in ``(0, 1]``:
        no filter with non-negative taps (any SSR with non-negative weights,
        in either loop; FuseAlpha; a window; a memory) has an MSD below ``B(q)``
        times the best-tuned memory's under constant speed. Tends to 1 as
        ``q -> 0`` and to ``(8/9)^(2/3) = 0.9245`` as ``q -> inf``.

    Raises
    ------
    ValueError
        ``q <= 0`` or not finite.

    Notes
    -----
    docs/theory.md, Proposition T12.

    Examples
    --------
    >>> round(convex_bound(1.0), 4)
    0.938
    """
    return best_convex(q)[1] / best_memory(q)[1]


# --------------------------------------------------------------------------- T13
def second_moment(f: Filter) -> float:
    r"""``sum_j j^2 g_j / sum_j g_j`` of a stable filter, exactly from its coefficients.

    Parameters
    ----------
    f : theory.Filter
        A stable filter with non-zero DC gain.

    Returns
    -------
    float
        With ``l(D) = log G(D)``: ``l''(1) + l'(1)^2 + l'(1)``, where
        ``l' = b'/b - a'/a`` and ``l'' = b''/b - (b'/b)^2 - a''/a + (a'/a)^2``
        at ``D = 1`` (``G'' / G + G' / G``, and ``G''(1) = sum j (j - 1) g_j``).

    Raises
    ------
    ValueError
        An unstable filter, or one of zero DC gain.
    TypeError
        ``f`` is not a :class:`~grassmann_ssr.theory.Filter`.

    Examples
    --------
    >>> from grassmann_ssr.theory import exponential_filter
    >>> round(second_moment(exponential_filter(0.5)), 12)   # beta (1 + beta) / (1 - beta)^2
    3.0
    """
    f = _check_filter(f)
    if not f.stable:
        raise ValueError("f: expected a stable filter (its moments diverge otherwise)")

    def moments(c: Array) -> tuple[float, float, float]:
        j = np.arange(c.size, dtype=np.float64)
        return float(c.sum()), float(j @ c), float((j * (j - 1)) @ c)

    b0, b1, b2 = moments(f.b)
    a0, a1, a2 = moments(f.a)
    if b0 == 0.0:
        raise ValueError("f: expected a non-zero DC gain, got b(1) = 0")
    d1 = b1 / b0 - a1 / a0
    d2 = b2 / b0 - (b1 / b0) ** 2 - a2 / a0 + (a1 / a0) ** 2
    return d2 + d1 * d1 + d1


def acceleration_bias(f: Filter, acceleration: float, speed: float = 0.0) -> float:
    r"""The steady bias of a unit-DC filter on a truth with constant acceleration.

    Parameters
    ----------
    f : theory.Filter
        Stable, unit DC gain.
    acceleration : float
        ``a``: the truth is ``p(t) = p_0 + v_0 t + a t^2 / 2`` along one
        tangent direction.
    speed : float, optional
        The truth's current speed ``v = p'(t)`` (default 0).

    Returns
    -------
    float
        ``E[y_t] - p(t) = -v L_g + (a / 2) sum_j j^2 g_j``, from
        ``p(t - j) = p(t) - j v + a j^2 / 2`` (docs/theory.md, Proposition T13).
        It does not depend on ``t``.

    Raises
    ------
    ValueError
        An unstable filter, a DC gain other than 1, a non-finite number.

    Examples
    --------
    >>> round(acceleration_bias(line_fit_filter(8), 1.0), 12)    # -(k-1)(k-2)/12
    -3.5
    >>> round(acceleration_bias(alpha_beta_filter(0.5, 0.2), 1.0), 12)   # -(1-alpha)/beta
    -2.5
    """
    f = _check_filter(f)
    a = check_range(acceleration, "acceleration", -math.inf, math.inf)
    v = check_range(speed, "speed", -math.inf, math.inf)
    if not abs(f.dc_gain - 1.0) <= 1e-9:
        raise ValueError(f"f: expected unit DC gain, got {f.dc_gain!r}")
    return -v * f.lag + 0.5 * a * second_moment(f)


def line_fit_filter(k: int) -> Filter:
    r"""The least-squares line fit over the last ``k`` frames, read at the current frame.

    Parameters
    ----------
    k : int
        The window, ``>= 2`` (a line needs two points).

    Returns
    -------
    theory.Filter
        FIR taps ``g_j = (2 (2k - 1) - 6 j) / (k (k + 1))``, ``j = 0 .. k - 1``:
        unit DC gain, lag 0, noise gain :func:`line_fit_noise_gain` of ``k``,
        ``sum_j j^2 g_j = -(k - 1)(k - 2)/6`` (docs/theory.md, Proposition T13).

    Raises
    ------
    ValueError
        ``k < 2``.

    Examples
    --------
    >>> line_fit_filter(3).b.round(12).tolist()     # (5, 2, -1) / 6
    [0.833333333333, 0.333333333333, -0.166666666667]
    """
    k = check_int(k, "k", 2)
    j = np.arange(k, dtype=np.float64)
    return Filter((2.0 * (2 * k - 1) - 6.0 * j) / (k * (k + 1.0)), [1.0])


def line_fit_noise_gain(frames: int) -> float:
    r"""``2 (2t - 1) / (t (t + 1))``: the Gauss–Markov bound of ``t`` frames on a line.

    The variance (in units of ``sigma^2`` per coordinate) of the best linear
    unbiased estimate of the current position from ``t`` noisy frames of a
    truth at constant velocity: the least-squares line fit read at its end
    (docs/theory.md, Proposition T13). No linear estimator unbiased for every
    constant-velocity truth does better with ``t`` frames.

    Parameters
    ----------
    frames : int
        ``t >= 2``.

    Returns
    -------
    float

    Raises
    ------
    ValueError
        ``frames < 2``.

    Examples
    --------
    >>> line_fit_noise_gain(2)     # two frames: the current one extrapolated, 2 x2 - x1
    1.0
    """
    t = check_int(frames, "frames", 2)
    return 2.0 * (2 * t - 1) / (t * (t + 1.0))


def _check_alpha_beta(alpha: float, beta: float) -> tuple[float, float]:
    a = check_range(alpha, "alpha", 0.0, 2.0)
    b = check_range(beta, "beta", 0.0, 4.0)
    if not (0.0 < a < 2.0 and 0.0 < b < 4.0 - 2.0 * a):
        raise ValueError(f"alpha, beta: expected the stable region 0 < alpha < 2, 0 < beta < "
                         f"4 - 2 alpha, got alpha={alpha!r}, beta={beta!r}")
    return a, b


def alpha_beta_filter(alpha: float, beta: float) -> Filter:
    r"""The steady-state alpha-beta tracker as a filter of the observations.

    Predict ``p- = p + u``, correct ``p = p- + alpha (x - p-)``,
    ``u = u + beta (x - p-)`` (``u`` the velocity per frame).

    Parameters
    ----------
    alpha, beta : float
        Gains in the stable region ``0 < alpha < 2``, ``0 < beta < 4 - 2 alpha``.

    Returns
    -------
    theory.Filter
        From the observations to the corrected position:

        .. math:: G(D) = \frac{\alpha + (\beta - \alpha) D}
                  {1 - (2 - \alpha - \beta) D + (1 - \alpha) D^2},

        unit DC gain and lag 0 (docs/theory.md, Proposition T13).

    Raises
    ------
    ValueError
        Gains outside the stable region.

    Examples
    --------
    >>> f = alpha_beta_filter(0.5, 0.2)
    >>> round(f.lag, 12), round(f.noise_gain, 6)
    (0.0, 0.428571)
    """
    a, b = _check_alpha_beta(alpha, beta)
    return Filter([a, b - a], [1.0, -(2.0 - a - b), 1.0 - a])


def alpha_beta_noise_gain(alpha: float, beta: float) -> float:
    r"""The noise gain of the steady-state alpha-beta tracker, in closed form.

    Parameters
    ----------
    alpha, beta : float
        Gains in the stable region (see :func:`alpha_beta_filter`).

    Returns
    -------
    float
        .. math:: N = \frac{2\alpha^2 + 2\beta - 3\alpha\beta}{\alpha (4 - 2\alpha - \beta)}

        (Benedict and Bordner [2]_; Kalata [1]_): the variance of the corrected
        position over the measurement variance.

    Raises
    ------
    ValueError
        Gains outside the stable region.

    Examples
    --------
    >>> round(alpha_beta_noise_gain(0.5, 0.2), 6)
    0.428571
    """
    a, b = _check_alpha_beta(alpha, beta)
    return (2.0 * a * a + 2.0 * b - 3.0 * a * b) / (a * (4.0 - 2.0 * a - b))


def kalman_gains(tracking_index: float) -> tuple[float, float]:
    r"""Steady-state gains of the constant-velocity Kalman filter from the tracking index.

    The model (discrete white-noise acceleration, Bar-Shalom et al. [3]_): per
    coordinate ``p' = p + u + w / 2``, ``u' = u + w``, ``var(w) = sigma_a^2``,
    observed with noise of variance ``sigma^2``; one frame per step.

    Parameters
    ----------
    tracking_index : float
        Kalata's ``lambda = sigma_a / sigma`` [1]_ (one frame per step), ``> 0``.

    Returns
    -------
    alpha, beta : float
        With ``rho = sqrt(lambda^2 + 8 lambda)``,

        .. math:: \alpha = \frac{2 \rho}{\lambda + 4 + \rho}, \qquad
                  \beta = \frac{4 \lambda}{\lambda + 4 + \rho},

        Kalata's closed form written without its cancellation (equal to
        ``-(lambda^2 + 8 lambda - (lambda + 4) rho) / 8`` and
        ``(lambda^2 + 4 lambda - lambda rho) / 4``). The posterior position
        variance is ``alpha sigma^2`` per coordinate (docs/theory.md,
        Proposition T13).

    Raises
    ------
    ValueError
        ``tracking_index <= 0`` or not finite (no process noise has no steady
        state: the gains fall to 0 as the growing-window line fit, see
        :func:`line_fit_noise_gain`).

    Examples
    --------
    >>> kalman_gains(1.0)
    (0.75, 0.5)
    """
    lam = check_positive(tracking_index, "tracking_index", allow_zero=False)
    # sqrt(lam) * sqrt(lam + 8), not sqrt(lam^2 + 8 lam): no overflow for a large index.
    rho = math.sqrt(lam) * math.sqrt(lam + 8.0)
    den = lam + 4.0 + rho
    return 2.0 * rho / den, 4.0 * lam / den


# --------------------------------------------------------------------------- T14
def _check_outlier(window: int, sq_distance: float, r: int) -> tuple[int, float, int]:
    k = check_window_size(window)
    r = check_int(r, "r", 1)
    d2 = check_range(sq_distance, "sq_distance", 0.0, float(r))
    return k, d2, r


def projection_outlier_weights(window: int, sq_distance: float, r: int) -> tuple[float, float]:
    r"""SSR's weight on one outlier state with the projection affinity (full window).

    The window holds ``window - 1`` identical clean states and one outlier at
    squared projection distance ``d^2 = sq_distance`` from them; the affinity
    is ``phi_ij = ||U_i^T U_j||_F^2 = r - d_ij^2``, rows normalised
    (``selfexpr.affinity(kind="projection")``).

    Parameters
    ----------
    window : int
        SSR's window ``k >= 1``.
    sq_distance : float
        ``d^2 = dist_proj^2`` in ``[0, r]``.
    r : int
        The subspaces' dimension, ``>= 1``.

    Returns
    -------
    own : float
        The outlier's weight on itself, at its own frame:
        ``r / (r + (k - 1)(r - d^2))``.
    after : float
        Its weight in each of the ``k - 1`` raw-feed windows after it (the
        current state clean): ``(r - d^2) / (k r - d^2)``.

    Raises
    ------
    ValueError
        ``window < 1``, ``r < 1``, ``sq_distance`` outside ``[0, r]``.

    Notes
    -----
    docs/theory.md, Proposition T14.

    Examples
    --------
    >>> projection_outlier_weights(8, 0.0, 2)    # no outlier: uniform
    (0.125, 0.125)
    >>> projection_outlier_weights(8, 2.0, 2)    # orthogonal: kept at its frame, then dropped
    (1.0, 0.0)
    """
    k, d2, r = _check_outlier(window, sq_distance, r)
    own = r / (r + (k - 1) * (r - d2))
    after = (r - d2) / (k * r - d2) if k > 1 else 0.0
    return own, after


def outlier_influence(window: int, sq_distance: float, r: int) -> tuple[float, float]:
    r"""The first-order squared influence of one outlier frame on raw-feed SSR, over ``d^2``.

    Parameters
    ----------
    window, sq_distance, r
        As in :func:`projection_outlier_weights`.

    Returns
    -------
    own : float
        ``w_own^2``: the squared displacement of the output at the outlier's
        frame, over ``d^2``.
    total : float
        ``w_own^2 + (k - 1) w_after^2``: summed over the frames it reaches.
        The exponential memory ``beta`` has ``(1 - beta)^2`` and
        ``(1 - beta)/(1 + beta)`` (its noise gain), which at SSR's lag,
        ``beta = (k - 1)/(k + 1)``, is ``1/k``, the uniform window's
        (docs/theory.md, Proposition T14).

    Raises
    ------
    ValueError
        As :func:`projection_outlier_weights`.

    Examples
    --------
    >>> own, total = outlier_influence(8, 0.5, 2)
    >>> round(own, 4), round(total, 4), total < 1 / 8
    (0.0256, 0.0912, True)
    """
    k, d2, r = _check_outlier(window, sq_distance, r)
    own, after = projection_outlier_weights(k, d2, r)
    return own * own, own * own + (k - 1) * after * after


def outlier_break_even(window: int) -> float:
    r"""The outlier distance, as ``d^2 / r``, below which SSR's total influence is the smaller.

    Parameters
    ----------
    window : int
        SSR's window ``k >= 3`` (``k = 2`` never wins: its total is at least
        ``1/2``).

    Returns
    -------
    float
        ``x*`` in ``(0, 1)``: for ``0 < d^2 / r < x*`` the projection-affinity
        window's total squared influence (:func:`outlier_influence`) is below
        ``1/k``, the uniform window's and the equal-lag memory's; above it,
        the outlier's own frame (weight near 1) dominates.

    Raises
    ------
    ValueError
        ``window < 3``.

    Notes
    -----
    With ``u = 1 - x``, the total is ``1 / (1 + (k-1) u)^2 + (k-1) u^2 /
    (k - 1 + u)^2``; setting it to ``1/k`` and clearing the denominators gives
    the quartic ``k (k-1+u)^2 + k (k-1) u^2 (1+(k-1)u)^2 - (1+(k-1)u)^2
    (k-1+u)^2 = 0``, with the root ``u = 1`` (no outlier) and one root in
    ``(0, 1)``, returned as ``1 - u`` (docs/theory.md, Proposition T14).

    Examples
    --------
    >>> round(outlier_break_even(8), 4)
    0.7211
    """
    k = check_int(window, "window", 3)
    P = np.polynomial.Polynomial
    own_den = P([1.0, k - 1.0])       # 1 + (k-1) u
    after_den = P([k - 1.0, 1.0])     # k - 1 + u
    u = P([0.0, 1.0])
    poly = k * after_den**2 + k * (k - 1) * u**2 * own_den**2 - own_den**2 * after_den**2
    roots = poly.roots()
    real = roots[np.abs(roots.imag) <= 1e-9].real
    inside = real[(real > 1e-9) & (real < 1.0 - 1e-9)]
    if inside.size != 1:  # pragma: no cover - the proposition says exactly one
        raise AssertionError(f"expected one root in (0, 1), got {real}")
    return float(1.0 - inside[0])


def gate_false_rejection(threshold: float, coordinates: int) -> float:
    r"""The rate at which an innovation gate rejects a clean frame.

    The gate rejects a frame whose innovation (observation minus prediction)
    has squared norm above ``c^2`` times its mean, ``E ||nu||^2 = s sigma_nu^2``
    for Gaussian innovations of ``s`` i.i.d. coordinates.

    Parameters
    ----------
    threshold : float
        ``c > 0``, in units of the innovation's root-mean-square norm.
    coordinates : int
        ``s >= 1``.

    Returns
    -------
    float
        ``P(chi^2_s > c^2 s)`` (docs/theory.md, Proposition T14).

    Raises
    ------
    ValueError
        ``threshold <= 0``, ``coordinates < 1``.

    Examples
    --------
    >>> round(gate_false_rejection(2.0, 1), 4)    # |N(0, 1)| > 2
    0.0455
    """
    c = check_positive(threshold, "threshold", allow_zero=False)
    s = check_int(coordinates, "coordinates", 1)
    # P(chi^2_s > x) is the regularised upper incomplete gamma Q(s/2, x/2).
    return float(scipy_special().gammaincc(0.5 * s, 0.5 * c * c * s))
