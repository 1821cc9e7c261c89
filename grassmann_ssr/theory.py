"""The laws of SSR's lag and noise: what a window costs and what it buys.

In the linearised regime of ``docs/ssr.md`` (Propositions S12 to S14: truth on
a geodesic at speed ``v`` per frame, i.i.d. isotropic tangent noise ``sigma``
per coordinate, ``s = r (n - r)`` coordinates, weights close to uniform) a
streaming regularizer is a linear filter of the observations, and its mean
squared deviation from the truth is a lag term plus a noise term. This module
holds those laws; :mod:`grassmann_ssr.selfexpr` holds the operators.

Public API
----------
predicted_msd, optimal_window, predicted_ratio, help_threshold
    The first-order bias/variance law of a causal uniform window on a noisy
    geodesic (Propositions S12 to S14), extended to a model with an
    exponential memory in either loop (docs/theory.md, T2 to T5): the MSD,
    the best window, the ratio to the model alone, the help/hurt boundary.
Filter, ssr_filter, exponential_filter, fuse_alpha_filter
    SSR's feeds, FuseAlpha and a model's memory as rational filters, with their
    lag and exact noise gain (T1, T3).
feedback, total_filter, cascade_raw_noise_gain
    Their cascade and feedback (T3, T4).
msd_ratio, noise_from_msd
    The MSD ratio of two filters on one stream (T2, T5), and the noise that
    calibrates a model's filter on its measured MSD.
memory_from_step_response
    A nonlinear model's effective (lag-matched) exponential memory (T6).
lag_cost, PowerVariogram
    What a filter's lag costs on a truth that is not a geodesic: a linear
    functional of the truth's variogram (T15, :mod:`grassmann_ssr.variogram`).
    Every law above that takes a ``speed`` also takes such a variogram.
diagnose, Diagnosis, diagnose_distances, stream_distances, block_bootstrap_indices
    The truth's variogram, the noise and the memory from a state stream
    alone, and the predicted effect of SSR on it (T7, T8, T15 to T17); the
    same from lagged squared distances computed elsewhere (a stream too large
    for memory) or once for several fits, and the moving-block bootstrap it uses.

References
----------
.. [1] H. Deng, Y. Mao, Y. He, Y. Dai, "Self-Expressive Sequence
   Regularization: A Training-Free Approach for Streaming 3D Reconstruction",
   2026 (the window-size ablation this module explains).
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from . import variogram as _vg
from ._lazy import scipy_signal
from ._validation import (
    as_generator,
    check_dims,
    check_int,
    check_positive,
    check_range,
    check_window_size,
    choice,
    renamed_keyword,
)
from .manifold import check_basis, dist_proj
from .selfexpr import FEEDS
from .variogram import PowerVariogram, check_truth

__all__ = [
    "METRICS",
    "PLACEMENTS",
    "Diagnosis",
    "Filter",
    "PowerVariogram",
    "StreamDistances",
    "block_bootstrap_indices",
    "cascade_raw_noise_gain",
    "diagnose",
    "diagnose_distances",
    "exponential_filter",
    "feedback",
    "fuse_alpha_filter",
    "help_threshold",
    "lag_cost",
    "memory_from_step_response",
    "msd_ratio",
    "noise_from_msd",
    "optimal_window",
    "predicted_msd",
    "predicted_ratio",
    "ssr_filter",
    "stream_distances",
    "total_filter",
]

Array = np.ndarray


def _msd_terms(ks: Array, feed: str) -> tuple[Array, Array]:
    """Lag (frames) and noise-variance factor of a uniform causal window of k states."""
    if feed == "raw":
        # FIR moving average of k raw states: centre (k - 1) / 2 frames back,
        # variance of a mean of k i.i.d. terms.
        return (ks - 1.0) / 2.0, 1.0 / ks
    # feed="corrected": y_t = (x_t + y_(t-1) + ... + y_(t-k+1)) / k, an AR filter
    # with lag k (k - 1) / 2 and sum of squared impulse response 2 / (k (k + 1))
    # (docs, Proposition S14).
    return ks * (ks - 1.0) / 2.0, 2.0 / (ks * (ks + 1.0))


@renamed_keyword("loop", "placement", removed_in="0.3")
def predicted_msd(
    k: ArrayLike, sigma: float, speed: float, n: int, r: int, *, feed: str = "raw",
    memory: float = 0.0, placement: str = "cascade",
) -> Array | float:
    r"""First-order mean squared deviation of a causal uniform window on a noisy geodesic.

    Parameters
    ----------
    k : int or array_like of int
        Window size(s), >= 1, the current state included.
    sigma : float
        Standard deviation of each of the ``r (n - r)`` tangent coordinates
        of the i.i.d. noise (``manifold.random_tangent(scale=sigma)``).
    speed : float or PowerVariogram or callable
        Speed of the truth along its geodesic, in distance per frame; or the
        truth's variogram (:class:`PowerVariogram`, or a callable of the
        lags), whose lag cost is :func:`lag_cost` (docs/theory.md, T15).
    n, r : int
        The Grassmannian G(n, r).
    feed : {"raw", "corrected"}, optional
        The window of :class:`SSR`: raw observations (a moving average,
        default) or corrected states (a recursive filter, in steady state).
    memory : float, optional
        The exponential memory ``beta`` in ``[0, 1)`` of the model whose
        states SSR regularizes (:func:`exponential_filter`); 0 (default): the
        open loop, SSR on the observations themselves.
    placement : {"cascade", "feedback"}, optional
        With ``memory > 0``: SSR on the model's output (default), or inside
        its loop (Algorithm 1, :func:`feedback`).

    Returns
    -------
    float or ndarray
        ``E dist_proj(Shat_t, U(t))^2`` to first order (shape of ``k``).

    Raises
    ------
    ValueError
        ``k < 1``, negative or non-finite ``sigma`` or ``speed``, invalid
        ``n, r`` or ``feed``.
    TypeError
        ``sigma`` or ``speed`` is not a number.

    Notes
    -----
    For ``feed="raw"``

    .. math:: \mathrm{MSD}(k) \approx \frac{v^2 (k-1)^2}{4}
              + \frac{\sigma^2 r (n - r)}{k}:

    the lag bias of a uniform average over the positions ``t - k + 1, ..., t``
    (its centre is ``(k - 1) / 2`` frames behind) plus the variance of the
    mean of k i.i.d. tangent noises; the cross term has mean 0 (docs,
    Propositions S12 and S13). For ``feed="corrected"`` the lag is
    ``k (k - 1) / 2`` frames and the variance factor ``2 / (k (k + 1))``:
    ``v^2 k^2 (k - 1)^2 / 4 + 2 sigma^2 r (n - r) / (k (k + 1))`` (docs,
    Proposition S14). Valid for small angles (lag times ``v`` and
    ``sigma sqrt(r (n - r))`` much smaller than 1), uniform weights (what
    the "dot" affinity nearly is on similar states, Proposition S7), the
    extrinsic mean or a linear combination with a retraction (equal to first
    order). With ``memory > 0`` the same law holds for the total filter ``g``
    from the observations to SSR's output, ``v^2 L_g^2 + sigma^2 s N_g``
    (docs/theory.md, Propositions T2 to T5; ``k`` must then be an integer).

    Examples
    --------
    >>> predicted_msd(1, sigma=0.01, speed=0.001, n=5, r=2)  # k = 1: the noise alone
    0.0006
    >>> predicted_msd(3, sigma=0.0, speed=0.001, n=5, r=2, feed="corrected")  # lag 3
    9e-06
    >>> round(predicted_msd(1, 0.0, 0.001, 5, 2, memory=0.5), 15)  # the model's lag, 1
    1e-06
    """
    ks = np.asarray(k, dtype=np.float64)
    if not np.all(np.isfinite(ks)) or np.any(ks < 1):
        raise ValueError(f"k: expected window sizes >= 1, got {k!r}")
    s = check_positive(sigma, "sigma")
    v = check_truth(speed, "speed")
    n, r = check_dims(n, r)
    feed = choice(feed, FEEDS, "feed")
    beta = _check_memory(memory)
    placement = choice(placement, PLACEMENTS, "placement")
    if not isinstance(v, float):
        if np.any(ks != np.round(ks)):
            raise ValueError(f"k: expected integer windows with a truth variogram, got {k!r}")
        noise = _noise_total(s, n, r)
        out = np.array([
            total_filter(int(kk), feed=feed, memory=beta, placement=placement).msd(v, noise)
            for kk in ks.reshape(-1)]).reshape(ks.shape)
        return float(out) if out.ndim == 0 else out
    if beta > 0.0:
        if np.any(ks != np.round(ks)):
            raise ValueError(f"k: expected integer windows with memory > 0, got {k!r}")
        noise = _noise_total(s, n, r)
        out = np.array([_msd_with_memory(int(kk), v, noise, feed, beta, placement)
                        for kk in ks.reshape(-1)]).reshape(ks.shape)
        return float(out) if out.ndim == 0 else out
    lag, var = _msd_terms(ks, feed)
    out = (v * lag) ** 2 + _noise_total(s, n, r) * var
    return float(out) if out.ndim == 0 else out


def _raw_feed_root(a: float) -> float:
    """The real root ``k > 1`` of ``k^2 (k - 1) = a`` (``a > 0``); inf beyond the float range.

    ``g(k) = k^3 - k^2 - a`` has ``g(1) = -a < 0`` and is increasing on
    ``[2/3, inf)``, so the root above 1 is unique: the companion-matrix roots
    give it, and three Newton steps polish it.
    """
    if not math.isfinite(a):
        return math.inf  # k* ~ a^(1/3) is beyond what floats can compute
    roots = np.roots([1.0, -1.0, 0.0, -a])
    real = roots[np.abs(roots.imag) <= 1e-9 * np.abs(roots)].real
    kc = float(real[real >= 1.0].max())
    for _ in range(3):
        # Newton on k^2 (k - 1) - a, written with products so that a root near the
        # top of the float range cannot overflow a power.
        kk = kc * kc
        kc -= (kk * kc - kk - a) / (3 * kk - 2 * kc)
    return kc if math.isfinite(kc) else math.inf


def _corrected_feed_root(v2: float, c: float) -> float:
    """The stationary point ``k >= 1`` of the corrected feed's MSD; inf beyond the float range.

    ``dMSD/dk = v^2 k (k - 1)(2k - 1) / 2 - 2 c (2k + 1) / (k (k + 1))^2`` is
    increasing on ``[1, inf)`` (an increasing minus a decreasing term) and
    negative at ``k = 1``: its root is bracketed by doubling, then bisected.
    """
    def slope(k: float) -> float:
        q = k * (k + 1)
        return v2 * k * (k - 1) * (2 * k - 1) / 2 - 2 * c * (2 * k + 1) / (q * q)

    lo, hi = 1.0, 2.0
    # Capped doubling: the root exceeds every finite hi (or the slope stops being
    # finite) only when it is beyond the float range; report inf then.
    for _ in range(1100):
        sl = slope(hi)
        if not (math.isfinite(hi) and not math.isnan(sl)):
            return math.inf
        if sl >= 0:
            break
        lo, hi = hi, 2 * hi
    else:
        return math.inf
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if slope(mid) < 0:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-14 * hi:
            break
    return 0.5 * (lo + hi)


@renamed_keyword("loop", "placement", removed_in="0.3")
def optimal_window(
    sigma: float, speed: float, n: int, r: int, *, feed: str = "raw", integer: bool = True,
    memory: float = 0.0, placement: str = "cascade", max_window: int = 4096,
) -> int | float:
    r"""The window that minimises :func:`predicted_msd`.

    Parameters
    ----------
    sigma : float
        Noise standard deviation per tangent coordinate, > 0.
    speed : float or PowerVariogram or callable
        Speed of the truth per frame, >= 0; or the truth's variogram (then
        the integer windows are scanned as with ``memory > 0``, the lag term
        being :func:`lag_cost`, docs/theory.md T15; ``integer`` must be True).
    n, r : int
        The Grassmannian G(n, r).
    feed : {"raw", "corrected"}, optional
        As in :func:`predicted_msd`.
    integer : bool, optional
        True (default): the best integer window, ``floor(k_c)`` or
        ``ceil(k_c)`` (the MSD is convex in k on [1, inf)), ties to the
        smaller. False: the continuous minimiser ``k_c >= 1`` (open loop
        only: a filter of a model with memory is defined for integer k).
    memory, placement : optional
        The model's exponential memory and where SSR sits, as in
        :func:`predicted_msd`. With ``memory > 0`` the integer windows are
        scanned from 1 until the lag term alone, ``v^2 L_g(k)^2``, exceeds the
        best MSD found (the lag grows with k, so no larger window can win).
    max_window : int, optional
        The largest window scanned with ``memory > 0``; ``math.inf`` is
        returned when the scan has not settled the minimiser by then (the
        lag term has not yet exceeded the best MSD found, so a larger window
        could still win), even if the best window found is the true one.

    Returns
    -------
    int or float
        ``math.inf`` when ``speed == 0`` (a static truth: the longer the
        better), and likewise when ``speed**2`` underflows to 0 or the
        minimiser is too large for floating point (its computation would
        overflow: the truth is static at the working precision).

    Raises
    ------
    ValueError
        ``sigma <= 0``, ``speed < 0``, either not finite, invalid ``n, r``
        or ``feed``.
    TypeError
        ``sigma`` or ``speed`` is not a number.

    Notes
    -----
    ``feed="raw"``: ``d MSD / dk = 0`` is the cubic
    ``k^2 (k - 1) = a``, ``a = 2 sigma^2 r (n - r) / v^2``, with one root
    ``k_c > 1``, ``k_c = a^(1/3) + 1/3 + O(a^(-1/3))``:

    .. math:: k^* \approx \left(\frac{2\sigma^2 r (n-r)}{v^2}\right)^{1/3}
              \propto (\sigma / v)^{2/3}

    (docs, Proposition S13). ``feed="corrected"``: the root of
    ``v^2 k (k - 1)(2k - 1) / 2 = 2 sigma^2 r (n - r) (2k + 1) / (k (k + 1))^2``,
    ``k^* ~ (4 sigma^2 r (n - r) / v^2)^(1/6) ~ (sigma / v)^(1/3)`` (docs,
    Proposition S14).

    Examples
    --------
    >>> optimal_window(sigma=0.01, speed=0.002, n=6, r=2)
    8
    >>> round(optimal_window(0.01, 0.002, 6, 2, integer=False), 3)
    7.717
    >>> optimal_window(0.01, 0.002, 6, 2, feed="corrected")
    3
    """
    s = check_positive(sigma, "sigma", allow_zero=False)
    v = check_truth(speed, "speed")
    n, r = check_dims(n, r)
    feed = choice(feed, FEEDS, "feed")
    beta = _check_memory(memory)
    placement = choice(placement, PLACEMENTS, "placement")
    max_window = check_int(max_window, "max_window", 1)
    if not isinstance(v, float):
        if not integer:
            raise ValueError("integer: expected True with a truth variogram (its windows are "
                             "scanned), got False")
        if float(np.asarray(v(np.ones(1)))[0]) == 0.0:
            return math.inf  # a truth that does not move: the longer the better
        return _scan_truth(v, _noise_total(s, n, r), feed, beta, placement, max_window)
    # Products, not powers: a float power raises OverflowError where a product gives inf.
    v2 = v * v
    if v2 == 0:
        # speed == 0, or so small that speed**2 underflows: static at this precision.
        return math.inf
    if beta > 0.0:
        if not integer:
            raise ValueError("integer: expected True with memory > 0 (the filter of a model "
                             "with memory is defined for integer windows only), got False")
        return _scan_windows(v, _noise_total(s, n, r), feed, beta, placement, max_window)
    c = _noise_total(s, n, r)
    if not math.isfinite(c):
        return math.inf  # noise beyond the float range: no finite window suffices
    kc = _raw_feed_root(2.0 * c / v2) if feed == "raw" else _corrected_feed_root(v2, c)
    if not math.isfinite(kc):
        return math.inf
    if not integer:
        return kc
    lo_k, hi_k = max(1, math.floor(kc)), max(1, math.ceil(kc))
    with np.errstate(over="ignore"):  # an MSD beyond the float range is inf: never the min
        f = predicted_msd(np.array([lo_k, hi_k], dtype=np.float64), s, v, n, r, feed=feed)
    return int(lo_k if f[0] <= f[1] else hi_k)


def cascade_raw_noise_gain(k: int, memory: float) -> float:
    r"""Closed form of ``N_g`` for a raw-feed window of k after an exponential memory.

    .. math:: N_g = \frac{1 - \beta}{(1 + \beta) k^2}\Big(k + 2\sum_{\tau=1}^{k-1}
              (k - \tau)\beta^\tau\Big)

    (docs/theory.md, Proposition T3): the autocovariance of the memory's
    output, ``N_h beta^|tau|``, summed over the window's pairs of taps.

    Examples
    --------
    >>> k, beta = 8, 0.6
    >>> bool(abs(cascade_raw_noise_gain(k, beta) - total_filter(k, memory=beta).noise_gain)
    ...      < 1e-15)
    True
    """
    k = check_window_size(k, "k")
    beta = _check_memory(memory)
    tau = np.arange(1, k)
    pairs = k + 2.0 * float(np.sum((k - tau) * beta**tau))
    return (1.0 - beta) / (1.0 + beta) * pairs / (k * k)


def _lag_and_noise_gain(k: int, feed: str, beta: float, placement: str) -> tuple[float, float]:
    """The total filter's lag and noise gain, in closed form where one serves (T3)."""
    if feed == "raw" and placement == "cascade":
        return beta / (1.0 - beta) + (k - 1) / 2.0, cascade_raw_noise_gain(k, beta)
    g = total_filter(k, feed=feed, memory=beta, placement=placement)
    return g.lag, g.noise_gain


def _msd_with_memory(k: int, v: float, noise: float, feed: str, beta: float,
                     placement: str) -> float:
    lag, n_g = _lag_and_noise_gain(k, feed, beta, placement)
    return v * v * lag * lag + noise * n_g


def _scan(base: float, terms: Any, noise: float, max_window: int) -> int | float:
    """The integer k minimising ``lag_term(k) + noise * noise_gain(k)`` (ties to the smaller).

    ``base`` is the MSD at k = 1 and ``terms(k)`` returns ``(lag_term, noise_gain)``.
    The lag term grows with k, so the scan stops at the first k whose lag term
    alone exceeds the best MSD; inf when it has not stopped by ``max_window``.
    """
    best_k, best = 1, base
    for k in range(2, max_window + 1):
        lag_term, n_g = terms(k)
        if lag_term > best:
            return best_k  # no larger window can do better
        value = lag_term + noise * n_g
        if value < best:
            best_k, best = k, value
    return math.inf


def _scan_windows(v: float, noise: float, feed: str, beta: float, placement: str,
                  max_window: int) -> int | float:
    """:func:`_scan` for a truth at constant speed ``v``: the lag term is ``v^2 L^2``."""

    def terms(k: int) -> tuple[float, float]:
        lag, n_g = _lag_and_noise_gain(k, feed, beta, placement)
        return v * v * lag * lag, n_g

    return _scan(exponential_filter(beta).msd(v, noise), terms, noise, max_window)


def _scan_truth(truth: Any, noise: float, feed: str, beta: float, placement: str,
                max_window: int) -> int | float:
    """:func:`_scan` with a truth variogram: the lag term is :func:`lag_cost`.

    The stopping rule needs the lag cost to grow with k, which holds for the
    uniform window and its cascades (docs/theory.md, Proposition T15 (c)).
    """

    def terms(k: int) -> tuple[float, float]:
        g = total_filter(k, feed=feed, memory=beta, placement=placement)
        return lag_cost(g, truth), g.noise_gain

    return _scan(exponential_filter(beta).msd(truth, noise), terms, noise, max_window)


# --------------------------------------------------------------------------- filters
#: How SSR meets a model with memory: applied to its output (``"cascade"``: the
#: state is not fed back, as when SSR post-processes a recorded stream), or inside
#: its loop (``"feedback"``: the corrected state is what the next update receives,
#: the paper's Algorithm 1).
PLACEMENTS = ("cascade", "feedback")

# A filter whose impulse response has not decayed below this fraction of its
# largest value after `_MAX_TAPS` taps is treated as too long for a finite stream.
_MAX_TAPS = 1_000_000


@dataclass(frozen=True)
class Filter:
    r"""A causal linear filter ``y = (b(D) / a(D)) x`` of a stream, ``D`` the delay.

    The linearised regime makes every regularizer, and every model with an
    exponential memory, such a filter of the observations' tangent
    coordinates (docs/theory.md, Proposition T1). ``b`` and ``a`` hold the
    coefficients of the powers ``D^0, D^1, ...``; ``a[0] = 1``, so the
    recursion is ``y_t = sum_j b_j x_(t-j) - sum_(j>=1) a_j y_(t-j)``
    (:func:`scipy.signal.lfilter`'s convention).

    Attributes
    ----------
    b, a : ndarray
        Numerator and denominator coefficients, float64, read-only.

    Notes
    -----
    Every filter built by this module has unit DC gain, ``b(1) / a(1) = 1``
    (a static truth passes unbiased), and its poles (the roots of
    ``z^N a(1 / z)``) inside the unit circle. Then ``g_j``, the impulse
    response, has

    .. math:: L_g = \sum_j j\, g_j = \frac{b'(1)}{b(1)} - \frac{a'(1)}{a(1)},
              \qquad N_g = \sum_j g_j^2,

    the lag (frames) and the noise gain; ``N_g`` is computed exactly from a
    state-space realisation and a discrete Lyapunov equation, not from a
    truncated impulse response.
    """

    b: Array
    a: Array

    def __post_init__(self) -> None:
        b = np.array(self.b, dtype=np.float64).reshape(-1)
        a = np.array(self.a, dtype=np.float64).reshape(-1)
        if a.size == 0 or a[0] == 0 or b.size == 0:
            raise ValueError(f"a, b: expected non-empty coefficients with a[0] != 0, got "
                             f"b={b.tolist()}, a={a.tolist()}")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            raise ValueError("a, b: expected finite coefficients, got NaN or Inf")
        b, a = b / a[0], a / a[0]
        b.flags.writeable = False
        a.flags.writeable = False
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "a", a)

    # -- algebra ---------------------------------------------------------------------
    def then(self, other: Filter) -> Filter:
        """The cascade ``other`` after ``self``: ``y = other(self(x))``."""
        return Filter(np.convolve(self.b, other.b), np.convolve(self.a, other.a))

    @property
    def poles(self) -> Array:
        """The poles (roots of ``z^N a(1/z)``), empty for a finite impulse response."""
        a = np.trim_zeros(self.a, "b")
        return np.roots(a) if a.size > 1 else np.empty(0)

    @property
    def stable(self) -> bool:
        """All poles strictly inside the unit circle."""
        p = self.poles
        return bool(np.all(np.abs(p) < 1.0)) if p.size else True

    # -- what the law needs ----------------------------------------------------------
    @property
    def dc_gain(self) -> float:
        """``b(1) / a(1) = sum_j g_j``."""
        return float(self.b.sum() / self.a.sum())

    @property
    def lag(self) -> float:
        """``L_g = sum_j j g_j`` (frames), exact from the coefficients."""
        j_b = np.arange(self.b.size)
        j_a = np.arange(self.a.size)
        return float((j_b @ self.b) / self.b.sum() - (j_a @ self.a) / self.a.sum())

    @property
    def noise_gain(self) -> float:
        """``N_g = sum_j g_j^2``: the variance factor of i.i.d. input noise, exact.

        ``inf`` for an unstable filter. Computed from the autocovariance
        equations of the ARMA recursion (Proposition T1), a linear system of
        the denominator's size, not from a truncated impulse response.
        """
        if not self.stable:
            return math.inf
        return _stable_noise_gain(self.b, self.a)

    def impulse_response(self, length: int) -> Array:
        """``g_0, ..., g_(length - 1)`` by the recursion itself (an independent check)."""
        length = check_int(length, "length", 1)
        x = np.zeros(length)
        x[0] = 1.0
        return scipy_signal().lfilter(self.b, self.a, x)

    def msd(self, speed: Any, noise: float) -> float:
        """``v^2 L_g^2 + noise N_g``, the law of Proposition T2 (``noise = sigma^2 s``).

        ``speed`` may be a truth variogram (:class:`PowerVariogram` or a callable):
        the lag term is then :func:`lag_cost` (Proposition T15).
        """
        if isinstance(speed, (int, float, np.floating, np.integer)):
            return speed * speed * self.lag**2 + noise * self.noise_gain
        return lag_cost(self, speed) + noise * self.noise_gain

    def taps(self, tail: float = 1e-15) -> Array:
        """The impulse response, cut where what is left is below ``tail`` (of the total
        absolute weight, with a margin for a lag cost growing like ``j^2``).

        Raises
        ------
        ValueError
            An unstable filter, or one that needs more than 1 000 000 taps.
        """
        if not self.stable:
            raise ValueError(f"filter: expected a stable filter, got poles {self.poles.tolist()}")
        p = self.poles
        rho = float(np.max(np.abs(p))) if p.size else 0.0
        n = self.b.size
        if rho > 0:
            d = math.log(tail) / math.log(rho)
            n += int(d + 2.0 * math.log(max(d, 2.0)) / -math.log(rho)) + 2
        if n > _MAX_TAPS:
            raise ValueError(f"filter: its impulse response needs {n} taps (pole radius "
                             f"{rho:.6g}), more than {_MAX_TAPS}")
        return self.impulse_response(n)


def _stable_noise_gain(b: Array, a: Array) -> float:
    """:attr:`Filter.noise_gain` of a filter known to be stable (no check of its poles)."""
    p, q = a.size - 1, b.size - 1
    if p == 0:
        return float(b @ b)
    # Multiply y_t + sum_i a_i y_(t-i) = sum_j b_j e_(t-j) by y_(t-tau) and take
    # means (unit white noise e): sum_i a_i c_|tau-i| = sum_(j>=tau) b_j g_(j-tau),
    # tau = 0..p, for the autocovariances c_0..c_p; N_g = c_0.
    g = scipy_signal().lfilter(b, a, np.eye(1, q + 1)[0])
    rhs = np.zeros(p + 1)
    for tau in range(min(p, q) + 1):
        rhs[tau] = b[tau:] @ g[: q + 1 - tau]
    rows = np.arange(p + 1)
    M = np.zeros((p + 1, p + 1))
    for i in range(p + 1):  # one coefficient at a time: its (row, column) pairs are distinct
        M[rows, np.abs(rows - i)] += a[i]
    return float(np.linalg.solve(M, rhs)[0])


def ssr_filter(k: int, feed: str = "raw") -> Filter:
    """SSR with uniform weights over a window of ``k`` states, as a linear filter.

    Parameters
    ----------
    k : int
        Window size, the current state included, ``>= 1``.
    feed : {"raw", "corrected"}, optional
        "raw": the moving average ``y_t = (x_t + ... + x_(t-k+1)) / k``;
        "corrected": the recursion ``y_t = (x_t + y_(t-1) + ... + y_(t-k+1)) / k``
        (docs/ssr.md, Propositions S13 and S14).

    Returns
    -------
    Filter

    Examples
    --------
    >>> f = ssr_filter(4, "corrected")
    >>> f.lag, round(f.noise_gain, 12)          # k (k - 1) / 2 and 2 / (k (k + 1))
    (6.0, 0.1)
    """
    k = check_window_size(k, "k")
    if choice(feed, FEEDS, "feed") == "raw":
        return Filter(np.full(k, 1.0 / k), [1.0])
    return Filter([1.0 / k], np.concatenate([[1.0], np.full(k - 1, -1.0 / k)]))


def exponential_filter(memory: float) -> Filter:
    """A model's exponential memory: ``y_t = beta y_(t-1) + (1 - beta) x_t``.

    Parameters
    ----------
    memory : float
        ``beta`` in ``[0, 1)``: the fraction of the previous state that an
        update keeps (0: no memory, the state is the latest observation).

    Returns
    -------
    Filter
        Lag ``beta / (1 - beta)``, noise gain ``(1 - beta) / (1 + beta)``.

    Examples
    --------
    >>> h = exponential_filter(0.5)
    >>> h.lag, round(h.noise_gain, 12)
    (1.0, 0.333333333333)
    """
    beta = _check_memory(memory)
    return Filter([1.0 - beta], [1.0, -beta])


def feedback(ssr: Filter, memory: float) -> Filter:
    r"""The closed loop of a model with exponential memory and a regularizer inside it.

    The model updates from the regularized state, ``z_t = beta y_(t-1) + (1 -
    beta) x_t``, and the regularizer maps the model's outputs to ``y = A z``
    (its window holding the ``z``'s for the raw feed, its own outputs for the
    corrected feed; both are ``Y = A(D) Z``). Eliminating ``Z``:

    .. math:: G(D) = \frac{(1 - \beta)\, b_A(D)}{a_A(D) - \beta D\, b_A(D)}

    (docs/theory.md, Proposition T4).

    Parameters
    ----------
    ssr : Filter
        The regularizer ``A`` (e.g. :func:`ssr_filter`).
    memory : float
        The model's ``beta`` in ``[0, 1)``.

    Returns
    -------
    Filter
        From the observations ``x`` to the regularized states ``y``.

    Examples
    --------
    >>> round(feedback(ssr_filter(1), 0.5).lag, 12)    # k = 1: the model alone
    1.0
    """
    beta = _check_memory(memory)
    if not isinstance(ssr, Filter):
        raise TypeError(f"ssr: expected a Filter, got {type(ssr).__name__}")
    shifted = np.concatenate([[0.0], ssr.b])  # D b_A(D)
    size = max(ssr.a.size, shifted.size)
    a = np.zeros(size)
    a[: ssr.a.size] += ssr.a
    a[: shifted.size] -= beta * shifted
    return Filter((1.0 - beta) * ssr.b, a)


@renamed_keyword("loop", "placement", removed_in="0.3")
def total_filter(k: int, *, feed: str = "raw", memory: float = 0.0,
                 placement: str = "cascade") -> Filter:
    """From the observations to SSR's output, for a model of the given memory.

    ``memory = 0`` is the open loop (the observations go straight into SSR);
    otherwise ``placement`` says whether SSR filters the model's output
    (:func:`exponential_filter` then :func:`ssr_filter`) or sits inside its loop
    (:func:`feedback`). ``k = 1`` is the model alone.

    Examples
    --------
    >>> total_filter(8, memory=0.0).lag                  # the open loop: (k - 1) / 2
    3.5
    >>> round(total_filter(8, memory=0.5, placement="cascade").lag, 12)   # lags add
    4.5
    """
    beta = _check_memory(memory)
    placement = choice(placement, PLACEMENTS, "placement")
    f = ssr_filter(k, feed)
    if beta == 0.0:
        return f
    if placement == "cascade":
        return exponential_filter(beta).then(f)
    return feedback(f, beta)


def fuse_alpha_filter(alpha: float, feed: str = "corrected") -> Filter:
    r"""FuseAlpha's two-state fusion as a linear filter, for any ``alpha`` and feed.

    :class:`grassmann_ssr.selfexpr.FuseAlpha` returns ``y_t = alpha x_t +
    (1 - alpha) p_(t-1)``, where ``p`` is what it keeps as the previous state:
    its own output for the corrected feed, the previous observation for the
    raw feed (the paper's Appendix A [1]_).

    Parameters
    ----------
    alpha : float
        The weight of the current state, in ``(0, 1]`` for the corrected feed
        (``alpha = 0`` never forgets the first state: no steady state) and in
        ``[0, 1]`` for the raw feed. ``alpha = 1`` is the identity.
    feed : {"corrected", "raw"}, optional
        FuseAlpha's feed (its default: corrected).

    Returns
    -------
    Filter
        Corrected: ``y_t = alpha x_t + (1 - alpha) y_(t-1)``, the exponential
        filter of memory ``1 - alpha`` (lag ``(1 - alpha) / alpha``, noise gain
        ``alpha / (2 - alpha)``). Raw: ``y_t = alpha x_t + (1 - alpha)
        x_(t-1)``, a two-tap average (lag ``1 - alpha``, noise gain ``alpha^2 +
        (1 - alpha)^2``).

    Raises
    ------
    ValueError
        ``alpha`` outside its range, or an unknown ``feed``.

    Notes
    -----
    From the first step on, FuseAlpha's output equals this filter's applied to
    the stream with ``x_(-1) = y_(-1) = x_0`` (it returns ``x_0`` at the first
    step): the recursion is the filter's.

    Examples
    --------
    >>> f = fuse_alpha_filter(0.25)
    >>> f.lag, round(f.noise_gain, 12)          # (1 - a) / a and a / (2 - a)
    (3.0, 0.142857142857)
    >>> fuse_alpha_filter(0.25, "raw").lag      # 1 - a
    0.75
    """
    feed = choice(feed, FEEDS, "feed")
    if feed == "raw":
        a = check_range(alpha, "alpha", 0.0, 1.0)
        return Filter([a, 1.0 - a], [1.0])
    a = check_range(alpha, "alpha", 0.0, 1.0)
    if a == 0.0:
        raise ValueError("alpha: expected a number in (0, 1] with the corrected feed (0 never "
                         "forgets the first state, no steady state), got 0.0")
    return Filter([a], [1.0, -(1.0 - a)])


def lag_cost(g: Filter, truth: Any) -> float:
    r"""What a filter's lag costs on a moving truth: the bias term of its MSD.

    Parameters
    ----------
    g : Filter
        A stable filter of unit DC gain (e.g. :func:`total_filter`).
    truth : float or PowerVariogram or callable
        The truth's speed ``v`` per frame (a geodesic), or its variogram
        ``gamma_u(l) = E d(U(t), U(t + l))^2`` (:class:`PowerVariogram`, or any
        callable of an array of lags with ``gamma_u(0) = 0``).

    Returns
    -------
    float
        ``E ||sum_i g_i (u_(t-i) - u_t)||^2 = sum_i g_i gamma_u(i) - (1/2)
        sum_(i,j) g_i g_j gamma_u(|i - j|)`` (docs/theory.md, Proposition T15);
        ``v^2 L_g^2`` for a geodesic, exactly (the closed form is used for a
        speed and for a :class:`PowerVariogram` of exponent 2).

    Raises
    ------
    TypeError
        ``g`` is not a :class:`Filter`, or ``truth`` neither a number nor a callable.
    ValueError
        A bad speed or variogram; an unstable filter.

    Examples
    --------
    >>> g = ssr_filter(8)                                    # lag 3.5
    >>> round(lag_cost(g, 0.01) / 0.01**2, 12)
    12.25
    >>> walk = PowerVariogram(1e-4, 1.0)                     # a random walk: (k-1)(2k-1)/(6k)
    >>> round(lag_cost(g, walk) / 1e-4, 12)
    2.1875
    """
    if not isinstance(g, Filter):
        raise TypeError(f"g: expected a Filter, got {type(g).__name__}")
    t = check_truth(truth, "truth")
    if isinstance(t, float):
        return t * t * g.lag**2
    if isinstance(t, PowerVariogram) and t.exponent == 2.0:
        return t.scale * g.lag**2
    return _vg.taps_bias(g.taps(), t)


def msd_ratio(g: Filter, h: Filter, speed: float, noise: float) -> float:
    """The MSD of filter ``g`` over that of filter ``h``, on the same stream.

    Parameters
    ----------
    g, h : Filter
        E.g. a model with a regularizer (:func:`total_filter`, :func:`feedback`)
        and the model alone (:func:`exponential_filter`).
    speed : float or PowerVariogram or callable
        The truth's speed ``v`` per frame, ``>= 0``, or its variogram
        (:func:`lag_cost`).
    noise : float
        ``sigma^2 s``, the variance per frame of the i.i.d. error, ``>= 0``.

    Returns
    -------
    float
        ``(v^2 L_g^2 + noise N_g) / (v^2 L_h^2 + noise N_h)`` (docs/theory.md,
        Propositions T2 and T5; with a variogram the lag terms are
        :func:`lag_cost`, T15); NaN where the denominator is 0 (a static,
        noise-free stream: nothing to compare).

    Raises
    ------
    TypeError
        ``g`` or ``h`` is not a :class:`Filter`.
    ValueError
        ``speed`` or ``noise`` negative or not finite.

    Examples
    --------
    >>> round(msd_ratio(ssr_filter(8), ssr_filter(1), 0.0, 1e-4), 12)   # static: 1 / k
    0.125
    >>> msd_ratio(ssr_filter(8), ssr_filter(1), 0.0, 0.0)
    nan
    """
    for name, f in (("g", g), ("h", h)):
        if not isinstance(f, Filter):
            raise TypeError(f"{name}: expected a Filter, got {type(f).__name__}")
    speed = check_truth(speed, "speed")
    noise = check_positive(noise, "noise")
    base = h.msd(speed, noise)
    return g.msd(speed, noise) / base if base > 0 else math.nan


def noise_from_msd(msd: float, speed: float, model: Filter) -> float:
    """The noise ``sigma^2 s`` that makes ``model``'s MSD equal a measured one.

    Parameters
    ----------
    msd : float
        The measured mean squared deviation of the model alone, ``>= 0``.
    speed : float or PowerVariogram or callable
        The truth's speed ``v`` per frame, ``>= 0``, or its variogram.
    model : Filter
        The model's filter ``h`` (e.g. :func:`exponential_filter`), stable.

    Returns
    -------
    float
        ``max(msd - v^2 L_h^2, 0) / N_h``: Proposition T2 solved for the noise
        (docs/theory.md); with a variogram the lag term is :func:`lag_cost`
        (T15); 0 where the lag alone accounts for the MSD.

    Raises
    ------
    TypeError
        ``model`` is not a :class:`Filter`.
    ValueError
        ``msd`` or ``speed`` negative or not finite, or ``model`` unstable.

    Examples
    --------
    >>> h = exponential_filter(0.5)             # lag 1, noise gain 1/3
    >>> round(noise_from_msd(h.msd(0.01, 3e-4), 0.01, h), 12)
    0.0003
    >>> noise_from_msd(1e-5, 0.01, h)           # less than the lag's v^2 L^2 = 1e-4
    0.0
    """
    if not isinstance(model, Filter):
        raise TypeError(f"model: expected a Filter, got {type(model).__name__}")
    msd = check_positive(msd, "msd")
    speed = check_truth(speed, "speed")
    gain = model.noise_gain
    if not math.isfinite(gain):
        raise ValueError("model: expected a stable filter (finite noise gain), got poles "
                         f"{model.poles.tolist()}")
    return max(msd - lag_cost(model, speed), 0.0) / gain


def _check_memory(memory: Any) -> float:
    beta = check_range(memory, "memory", 0.0, 1.0)
    if beta >= 1.0:
        raise ValueError(f"memory: expected a number in [0, 1) (1 never forgets the start, "
                         f"no steady state), got {memory!r}")
    return beta


# --------------------------------------------------------------------------- laws with memory
def _noise_total(sigma: float, n: int, r: int) -> float:
    # sigma * sigma, not sigma**2: a float power raises OverflowError where a product gives inf.
    return sigma * sigma * r * (n - r)


@renamed_keyword("loop", "placement", removed_in="0.3")
def predicted_ratio(
    k: ArrayLike, sigma: float, speed: float, n: int, r: int, *, feed: str = "raw",
    memory: float = 0.0, placement: str = "cascade",
) -> Array | float:
    r"""Predicted MSD with SSR over the MSD of the same model without it.

    Parameters
    ----------
    k : int or array_like of int
        Window size(s), ``>= 1``.
    sigma, speed, n, r
        As in :func:`predicted_msd` (``speed`` may be a truth variogram).
    feed : {"raw", "corrected"}, optional
        SSR's feed.
    memory : float, optional
        The model's exponential memory ``beta`` in ``[0, 1)``; 0 (default) is
        the open loop.
    placement : {"cascade", "feedback"}, optional
        SSR on the model's output, or inside its loop (Algorithm 1).

    Returns
    -------
    float or ndarray
        ``< 1`` where SSR lowers the mean squared deviation (shape of ``k``).

    Notes
    -----
    ``rho = (v^2 L_g^2 + sigma^2 s N_g) / (v^2 L_h^2 + sigma^2 s N_h)`` with
    ``g`` the total filter (:func:`total_filter`) and ``h`` the model's own
    (:func:`exponential_filter`); docs/theory.md, Propositions T3 and T5.

    Examples
    --------
    >>> round(predicted_ratio(8, 0.02, 0.0, 16, 2), 12)       # static, open loop: 1 / k
    0.125
    >>> bool(predicted_ratio(8, 0.02, 0.01, 16, 2, memory=0.9, placement="feedback") > 1)
    True
    """
    msd = predicted_msd(k, sigma, speed, n, r, feed=feed, memory=memory, placement=placement)
    # The model alone: the exponential filter's MSD (the observations' for memory 0).
    base = exponential_filter(memory).msd(check_truth(speed, "speed"), _noise_total(
        check_positive(sigma, "sigma"), *check_dims(n, r)))
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.asarray(msd) / base
    return float(out) if out.ndim == 0 else out


@renamed_keyword("loop", "placement", removed_in="0.3")
def help_threshold(
    k: int, n: int, r: int, *, feed: str = "raw", memory: float = 0.0, placement: str = "cascade",
    exponent: float = 2.0,
) -> float:
    r"""The noise-to-speed ratio above which SSR lowers the MSD.

    Parameters
    ----------
    k : int
        Window size, ``>= 2`` (``k = 1`` is no regularization).
    n, r : int
        The Grassmannian G(n, r).
    feed, memory, placement
        As in :func:`predicted_ratio`.
    exponent : float, optional
        The exponent ``alpha`` in ``(0, 2]`` of the truth's variogram
        ``a l^alpha`` (:class:`PowerVariogram`); 2 (default): a geodesic, ``a = v^2``.

    Returns
    -------
    float
        ``(sigma / sqrt(a))*``, for a geodesic ``(sigma / v)*``: SSR helps when
        ``sigma / sqrt(a)`` exceeds it and hurts below it; ``inf`` if it never
        helps (its noise gain is not below the model's own).

    Notes
    -----
    ``MSD_g < MSD_h`` iff ``sigma^2 s (N_h - N_g) > v^2 (L_g^2 - L_h^2)``, so
    the boundary is ``(sigma / v)* = sqrt((L_g^2 - L_h^2) / (s (N_h - N_g)))``
    (docs/theory.md, Propositions T3 and T5). Open loop, raw feed:
    ``sqrt(k (k - 1)^2 / (4 s (k - 1))) = sqrt(k (k - 1) / (4 s))``. For a
    truth of variogram ``a l^alpha`` the lag costs are ``a B_g`` and ``a B_h``
    with ``B`` the unit-scale :func:`lag_cost` (Proposition T15), and the
    boundary is ``sqrt((B_g - B_h) / (s (N_h - N_g)))``.

    Examples
    --------
    >>> round(help_threshold(8, 16, 2), 6)                    # sqrt(56 / 112)
    0.707107
    >>> round(help_threshold(8, 16, 2, exponent=1.0), 6)      # sqrt(2.1875 / (28 * 7 / 8))
    0.298807
    """
    k = check_window_size(k, "k")
    if k < 2:
        raise ValueError(f"k: expected a window k >= 2 (k = 1 is no regularization), got {k}")
    n, r = check_dims(n, r)
    beta = _check_memory(memory)
    unit = PowerVariogram(1.0, exponent)
    g = total_filter(k, feed=feed, memory=beta, placement=placement)
    h = exponential_filter(beta)
    gain = h.noise_gain - g.noise_gain
    if not gain > 0:
        return math.inf
    if unit.exponent == 2.0:
        extra = g.lag**2 - h.lag**2
    else:
        extra = lag_cost(g, unit) - lag_cost(h, unit)
    return math.sqrt(max(extra, 0.0) / (r * (n - r) * gain))


def memory_from_step_response(response: ArrayLike) -> float:
    r"""The exponential memory with the same lag as a measured step response.

    Parameters
    ----------
    response : array_like, shape (T,)
        The fraction of a small step of the truth (at frame 0) that the
        model's state has followed after each frame's update, ``r_0, r_1,
        ...``; it must settle at 1 within the record (last value within 5 %).

    Returns
    -------
    float
        ``beta = L / (1 + L)`` with ``L = sum_t (1 - r_t)``: for an exponential
        memory ``r_t = 1 - beta^(t + 1)`` and ``L = beta / (1 - beta)``, so a
        nonlinear model is replaced by the exponential filter of equal lag
        (docs/theory.md, Proposition T6).

    Raises
    ------
    ValueError
        An empty or non-finite response, or one that has not settled.

    Examples
    --------
    >>> t = np.arange(200)
    >>> round(memory_from_step_response(1 - 0.6 ** (t + 1)), 12)
    0.6
    """
    resp = np.asarray(response, dtype=np.float64)
    if resp.ndim != 1 or resp.size == 0 or not np.all(np.isfinite(resp)):
        raise ValueError(f"response: expected a finite 1-D array, got shape {resp.shape}")
    if abs(resp[-1] - 1.0) > 0.05:
        raise ValueError(
            f"response: expected a step response that settles at 1 within the record, got "
            f"{resp[-1]:.3g} at its end (record more frames)"
        )
    lag = float(np.sum(1.0 - resp))
    if lag < 0:
        raise ValueError(f"response: expected a lagging response (sum of 1 - r_t >= 0), got "
                         f"{lag:.3g}")
    return lag / (1.0 + lag)


# --------------------------------------------------------------------------- the diagnostic
#: Distances :func:`diagnose` can measure a stream with.
METRICS = ("auto", "projection", "frobenius")



@dataclass(frozen=True)
class Diagnosis:
    """What :func:`diagnose` read from a state stream, and what it predicts for SSR.

    Attributes
    ----------
    speed : float
        ``sqrt(gamma_u(1))``, the truth's root-mean-square step per frame (for a
        geodesic, ``truth_exponent = 2``, its speed ``v``).
    noise : float
        ``sigma^2 s``, the variance per frame of the i.i.d. error that enters
        the model (summed over the ``s`` coordinates).
    sigma : float or None
        ``sqrt(noise / s)`` per tangent coordinate, for a stream of bases of
        G(n, r) (``s = r (n - r)``); None for other states.
    memory : float
        ``beta``: the stream's errors decorrelate as ``beta^l`` over ``l`` frames.
    error_variance : float
        ``c = sigma^2 s (1 - beta) / (1 + beta)``, the stationary variance of
        the stream's error about its (lagging) mean.
    intervals : dict of str to (float, float)
        95 % moving-block bootstrap intervals of ``speed``, ``noise``,
        ``memory`` and of every prediction (``"best_window/raw"``, ...).
    best_window : dict of str to int or float
        Predicted best SSR window per feed, applied post hoc to this stream
        (``math.inf`` for a static truth).
    ratio : dict of str to float
        Predicted MSD with SSR at that window over the MSD of the stream.
    identifiable : bool
        Whether the stream determines the quantities above (see ``reason``).
    reason : str
        Why not, or ``"ok"``.
    lags, variogram, fitted : ndarray, shape (L,)
        The lags, the measured ``E d(S_t, S_(t+l))^2`` and the fitted model.
    metric : str
        ``"projection"`` (``dist_proj``) or ``"frobenius"``.
    truth_scale, truth_exponent : float
        ``a`` and ``alpha`` of the truth's variogram ``gamma_u(l) = a l^alpha``
        (:class:`PowerVariogram`; docs/theory.md, Proposition T17); their
        intervals are ``intervals["truth_scale"]`` and ``intervals["truth_exponent"]``.
    """

    speed: float
    noise: float
    sigma: float | None
    memory: float
    error_variance: float
    intervals: dict
    best_window: dict
    ratio: dict
    identifiable: bool
    reason: str
    lags: Array
    variogram: Array
    fitted: Array
    metric: str
    truth_scale: float = math.nan
    truth_exponent: float = 2.0

    @property
    def truth(self) -> PowerVariogram:
        """The truth's fitted variogram, ``truth_scale * l ** truth_exponent``."""
        return PowerVariogram(self.truth_scale, self.truth_exponent)

    @property
    def truth_part(self) -> Array:
        """The truth's share of the fitted stream variogram at :attr:`lags`: its
        variogram seen through the memory (docs/theory.md, Proposition T16)."""
        return self.truth_scale * _vg.memory_variogram(
            self.lags, self.memory, PowerVariogram(1.0, self.truth_exponent))

    @property
    def error_part(self) -> Array:
        """The errors' share, ``2 c (1 - beta^l)``, at :attr:`lags`."""
        return 2.0 * self.error_variance * (1.0 - self.memory**self.lags)

    @renamed_keyword("loop", "placement", removed_in="0.3")
    def predicted_ratio(self, k: int, feed: str = "raw", placement: str = "cascade") -> float:
        """The predicted MSD ratio of SSR with window ``k`` on a model like this stream's.

        ``placement="cascade"`` (default) is SSR applied to the recorded stream;
        ``"feedback"`` is SSR inside the model's loop, valid when the model's
        memory is the exponential recursion the fit assumes. The lag costs are
        those of the fitted truth variogram (:func:`lag_cost`); NaN when the
        stream is not identifiable (:attr:`reason` says why).
        """
        if not self.identifiable:
            return math.nan
        g = total_filter(k, feed=feed, memory=self.memory, placement=placement)
        return msd_ratio(g, exponential_filter(self.memory), self.truth, self.noise)


def _stream(states: Any, metric: str) -> tuple[Array, str]:
    """The stream as one float64 array (T, ...) and the metric it is measured with."""
    if isinstance(states, np.ndarray):
        X = states
    else:
        items = [np.asarray(s) for s in states]
        if not items:
            raise ValueError("states: expected a stream of states, got none")
        shapes = {it.shape for it in items}
        if len(shapes) > 1:
            first = items[0].shape
            t = next(i for i, it in enumerate(items) if it.shape != first)
            raise ValueError(f"states: expected states of one shape, got {first} at index 0 "
                             f"and {items[t].shape} at index {t}")
        X = np.stack(items)
    if X.dtype.kind not in "fiu":
        raise TypeError(f"states: expected real numeric states, got dtype {X.dtype}")
    X = X.astype(np.float64, copy=False)
    if X.ndim < 2 or X[0].size == 0:
        raise ValueError(f"states: expected shape (T, *state_shape) with non-empty states, got "
                         f"{X.shape}")
    if not np.all(np.isfinite(X)):
        t = int(np.flatnonzero(~np.isfinite(X.reshape(X.shape[0], -1)).all(axis=1))[0])
        raise ValueError(f"states: expected finite states, got NaN or Inf in state {t}")
    metric = choice(metric, METRICS, "metric")
    if metric == "frobenius":
        return X, metric
    bases = X.ndim == 3 and X.shape[1] >= X.shape[2]
    if bases:
        try:
            check_basis(X, "states")
        except ValueError:
            bases = False
    if metric == "projection" and not bases:
        raise ValueError(f"states: metric='projection' expects orthonormal bases (T, n, r), "
                         f"got shape {X.shape} that are not")
    return X, ("projection" if bases else "frobenius")


def _sq_distances(X: Array, max_lag: int, metric: str) -> Array:
    """``D[l - 1, t] = d(S_t, S_(t+l))^2`` for ``l = 1..max_lag``, ``t < T - max_lag``."""
    T = X.shape[0]
    m = T - max_lag
    D = np.empty((max_lag, m))
    flat = X.reshape(T, -1)
    for lag in range(1, max_lag + 1):
        if metric == "projection":
            # The bases were validated once, for the whole stream (_stream): the
            # distances skip the check, lag after lag.
            d = dist_proj(X[:m], X[lag : lag + m], check=False)
            D[lag - 1] = d * d
        else:
            diff = flat[lag : lag + m] - flat[:m]
            D[lag - 1] = np.einsum("ij,ij->i", diff, diff)
    return D


#: The largest window the diagnostic scans; a best window beyond it is not determined.
_DIAG_MAX_WINDOW = 4096
#: A truth part of the fitted variogram below this fraction of the fit at the largest lag
#: is numerically 0: the stream does not resolve the truth's motion.
_RESOLVED = 1e-9
#: The errors alone "explain the stream as well" when their fit's relative residuals are
#: within this factor of the full fit's (plus a floor of 1e-6 per lag: rounding).
_AS_WELL = 1.5
_CHECK_INPUTS = ("truth_part", "variogram_end", "rss", "errors_only_rss",
                 "errors_only_memory")


def _raw_cascade_noise_gains(beta: float, kmax: int) -> Array:
    """:func:`cascade_raw_noise_gain` for every ``k = 1..kmax`` at once (prefix sums)."""
    k = np.arange(1, kmax + 1, dtype=np.float64)
    tau = np.arange(kmax, dtype=np.float64)
    bt = beta**tau if beta > 0 else (tau == 0).astype(np.float64)
    c0 = np.concatenate([[0.0], np.cumsum(bt[1:])])              # sum_(tau<k) beta^tau
    c1 = np.concatenate([[0.0], np.cumsum(tau[1:] * bt[1:])])
    pairs = k + 2.0 * (k * c0 - c1)
    return (1.0 - beta) / (1.0 + beta) * pairs / (k * k)


@functools.lru_cache(maxsize=256)
def _corrected_taps(k: int) -> tuple[Array, Array]:
    """The corrected feed's impulse response and its autocorrelation (the same for every
    stream: kept)."""
    taps = ssr_filter(k, "corrected").taps()
    auto = _vg.autocorrelation(taps)
    taps.flags.writeable = False
    auto.flags.writeable = False
    return taps, auto


def _predict(truth: PowerVariogram, noise: float, beta: float, resolved: bool = True) -> dict:
    """Best post-hoc window and its ratio per feed for the fitted stream (T15 to T17).

    NaN where the fit does not determine them: a truth that does not move at the
    lags measured (``resolved`` False, or ``truth.scale == 0``), or a best
    window beyond :data:`_DIAG_MAX_WINDOW` (then for both feeds: the corrected
    feed's recursion would need impulse responses longer than any stream).
    """
    nan = {f"{kind}/{feed}": math.nan for feed in FEEDS for kind in ("best_window", "ratio")}
    if noise <= 0:
        # Nothing to average: any window only adds lag.
        return {f"{kind}/{feed}": 1.0 if kind == "ratio" else 1
                for feed in FEEDS for kind in ("best_window", "ratio")}
    if truth.scale <= 0 or not resolved:
        return nan
    out: dict = {}
    # Raw feed: every window at once (T15 after the memory, prefix sums).
    kmax = 256
    while True:
        msd = _vg.raw_window_bias(beta, truth, kmax) + noise * _raw_cascade_noise_gains(
            beta, kmax)
        i = int(np.argmin(msd))
        if i < kmax - 1 or kmax >= _DIAG_MAX_WINDOW:
            break
        kmax *= 4
    if i == kmax - 1:
        return nan
    else:
        out["best_window/raw"], out["ratio/raw"] = i + 1, float(msd[i] / msd[0])
    base = float(msd[0])
    # Corrected feed: a recursion; windows scanned until the lag cost alone exceeds the best.
    best_k, best = 1, base
    for k in range(2, _DIAG_MAX_WINDOW + 1):
        try:
            taps, auto = _corrected_taps(k)
        except ValueError:  # its impulse response outlasts any stream: not determined
            best_k = -1
            break
        lag_term = _vg.memory_bias(taps, beta, truth, f_autocorrelation=auto)
        if lag_term > best:
            break
        # The corrected feed after a memory beta < 1 is stable for every k (its poles are
        # beta and the corrected feed's, inside the unit circle: Proposition S14), so its
        # noise gain needs no root-finding.
        g = total_filter(k, feed="corrected", memory=beta)
        value = lag_term + noise * _stable_noise_gain(g.b, g.a)
        if value < best:
            best_k, best = k, value
    else:
        best_k = -1
    if best_k < 0:
        out["best_window/corrected"], out["ratio/corrected"] = math.nan, math.nan
    else:
        out["best_window/corrected"], out["ratio/corrected"] = best_k, best / base
    return out


def diagnose(
    states: Any,
    *,
    max_lag: int | None = None,
    metric: str = "auto",
    n_boot: int = 200,
    block: int | None = None,
    rng: Any = 0,
    exponent: float | None = None,
) -> Diagnosis:
    r"""Read speed, noise and memory from a state stream, and predict SSR's effect on it.

    For a user with a model's state stream and no ground truth: the
    projection-metric variogram of the stream, ``E d(S_t, S_(t+l))^2``, is
    fitted with the law of a truth moving at speed ``v`` seen through a model
    whose errors are i.i.d. noise filtered by an exponential memory ``beta``
    (docs/theory.md, Propositions T7 and T8); the fit then predicts the best
    SSR window per feed and its MSD ratio to no regularization, for SSR
    applied post hoc to the stream.

    Parameters
    ----------
    states : array_like, shape ``(T, *state_shape)``, or a sequence of arrays
        The stream, oldest first: orthonormal bases (T, n, r) (measured with
        ``dist_proj``) or any states (flattened, Frobenius distance), e.g.
        CUT3R's token states (T, N, D). Every state of one shape.
    max_lag : int, optional
        The largest lag of the variogram; default ``min(64, T // 4)``. At
        least 4, and at most ``T // 2``.
    metric : {"auto", "projection", "frobenius"}, optional
        "auto": ``dist_proj`` for a stream of orthonormal bases, Frobenius
        otherwise.
    n_boot : int, optional
        Bootstrap replicates for the intervals (0: none, the intervals are
        then NaN).
    block : int, optional
        Block length of the moving-block bootstrap; default
        ``max(max_lag, round(T ** (1/3)))``, so a block spans the
        correlations the variogram measures.
    rng : numpy.random.Generator, int or None, optional
        Source of the bootstrap's randomness (default 0: reproducible).
    exponent : float, optional
        Fix the exponent ``alpha`` of the truth's variogram ``a l^alpha``
        (in ``(0, 2]``); 2 is the geodesic model of Proposition T8. Default:
        fitted in ``[0.25, 2]`` (Proposition T17).

    Returns
    -------
    Diagnosis

    Raises
    ------
    ValueError
        Fewer than ``2 * max_lag`` states (too short a stream for the lags
        asked), ``max_lag < 4``, non-finite states, states of mixed shapes,
        ``metric="projection"`` on states that are not bases.
    TypeError
        Non-numeric states, or an ``rng`` that is neither a seed nor a Generator.

    Notes
    -----
    Model: ``S_t = U*(t) + e_t`` in the tangent coordinates of the truth, with
    ``U*`` on a geodesic at speed ``v`` and ``e_t`` the model's memory applied
    to i.i.d. noise of variance ``sigma^2 s`` per frame, so
    ``Cov(e_t, e_(t+l)) = c beta^l`` with ``c = sigma^2 s (1 - beta)/(1 + beta)``
    and

    .. math:: \gamma(l) = v^2 l^2 + 2 c (1 - \beta^l).

    The model's lag (``beta / (1 - beta)`` frames) is a constant offset that
    no stream shows; that the lag and the error correlation come from one and
    the same exponential memory is the assumption that lets the fit predict
    the lag. Not identifiable (``identifiable=False``, with the reason): the
    errors have not decorrelated within ``max_lag`` (``beta^max_lag > 0.05``,
    a memory too long for the stream), or the bootstrap interval of the
    predicted raw-feed ratio spans more than a factor of 2 (a stream too
    short or too noisy to tell).

    Examples
    --------
    >>> from grassmann_ssr import manifold, trajectories
    >>> tr = trajectories.make_trajectory("smooth", 16, 2, 600, rng=0, speed=0.002,
    ...                                   drift=[trajectories.IIDNoise(0.01)])
    >>> d = diagnose(tr.observed, n_boot=0)               # the open loop: no memory
    >>> round(d.speed, 4), round(d.sigma, 4), round(d.memory, 2)
    (0.002, 0.01, 0.0)
    >>> d.best_window["raw"], round(d.ratio["raw"], 2)    # optimal_window(0.01, 0.002, 16, 2)
    (12, 0.13)
    """
    X, metric, max_lag = _stream_and_lags(states, metric, max_lag)
    # The options are checked before the distances, the costly part, are computed.
    n_boot = check_int(n_boot, "n_boot", 0)
    block = None if block is None else check_int(block, "block", 1)
    g = as_generator(rng)
    if exponent is not None:
        exponent = PowerVariogram(1.0, exponent).exponent
    dist = _distances(X, metric, max_lag)
    return diagnose_distances(dist.sq_distances, metric=dist.metric,
                              coordinates=dist.coordinates, n_boot=n_boot, block=block, rng=g,
                              exponent=exponent)


class StreamDistances(NamedTuple):
    """A stream's lagged squared distances, as :func:`diagnose` measures them."""

    #: ``D[l - 1, t] = d(S_t, S_(t+l))^2``, shape ``(max_lag, T - max_lag)``.
    sq_distances: Array
    #: ``"projection"`` or ``"frobenius"``.
    metric: str
    #: ``s = r (n - r)`` for a stream of bases of G(n, r), None for other states.
    coordinates: int | None


def stream_distances(states: Any, *, max_lag: int | None = None,
                     metric: str = "auto") -> StreamDistances:
    """The lagged squared distances :func:`diagnose` fits, for several fits of one stream.

    ``diagnose(states, max_lag=..., metric=..., **options)`` is
    ``diagnose_distances(D.sq_distances, metric=D.metric, coordinates=D.coordinates,
    **options)`` with ``D = stream_distances(states, max_lag=..., metric=...)``,
    the same bits: the distances, the costly part, are measured once for fits
    that differ in their options (e.g. ``exponent``).

    Parameters
    ----------
    states, max_lag, metric
        As in :func:`diagnose`.

    Returns
    -------
    StreamDistances
        ``(sq_distances, metric, coordinates)``.

    Raises
    ------
    ValueError, TypeError
        As :func:`diagnose` for ``states``, ``max_lag`` and ``metric``.

    Examples
    --------
    >>> from grassmann_ssr import trajectories
    >>> tr = trajectories.make_trajectory("smooth", 16, 2, 600, rng=0, speed=0.002,
    ...                                   drift=[trajectories.IIDNoise(0.01)])
    >>> D = stream_distances(tr.observed)
    >>> D.sq_distances.shape, D.metric, D.coordinates
    ((64, 536), 'projection', 28)
    >>> geo = diagnose_distances(D.sq_distances, metric=D.metric, coordinates=D.coordinates,
    ...                          n_boot=0, exponent=2.0)
    >>> geo.speed == diagnose(tr.observed, n_boot=0, exponent=2.0).speed
    True
    """
    return _distances(*_stream_and_lags(states, metric, max_lag))


def _stream_and_lags(states: Any, metric: str, max_lag: int | None) -> tuple[Array, str, int]:
    """The validated stream, its metric and its largest lag (default ``min(64, T // 4)``)."""
    X, metric = _stream(states, metric)
    T = X.shape[0]
    max_lag = min(64, T // 4) if max_lag is None else check_int(max_lag, "max_lag")
    _check_lags(max_lag, T)
    return X, metric, max_lag


def _distances(X: Array, metric: str, max_lag: int) -> StreamDistances:
    """:class:`StreamDistances` of a validated stream (:func:`_stream`)."""
    s = X.shape[2] * (X.shape[1] - X.shape[2]) if metric == "projection" else None
    return StreamDistances(_sq_distances(X, max_lag, metric), metric, s)


def _check_lags(max_lag: int, T: int) -> None:
    """``max_lag`` of at least 4, and a stream of at least ``2 * max_lag`` states."""
    if max_lag < 4:
        raise ValueError(f"max_lag: expected at least 4 lags, got {max_lag} (a stream of "
                         f"{T} states gives T // 4 = {T // 4}; record at least 16)")
    if T < 2 * max_lag:
        raise ValueError(f"states: expected at least 2 * max_lag = {2 * max_lag} states for "
                         f"lags up to {max_lag}, got {T}")


def block_bootstrap_indices(m: int, block: int, n_boot: int, rng: Any = 0) -> Array:
    """Column indices of a moving-block bootstrap of a series of ``m`` times.

    Each replicate is ``ceil(m / block)`` blocks of ``block`` consecutive
    times, each starting at a uniform position in ``[0, m - block]``,
    concatenated and cut to ``m`` (Kunsch 1989 [1]_).

    Parameters
    ----------
    m : int
        Length of the series (at least 1).
    block : int
        Block length, ``1 <= block <= m``.
    n_boot : int
        Number of replicates (at least 0).
    rng : numpy.random.Generator, int or None, optional
        Source of the randomness (default 0: reproducible).

    Returns
    -------
    ndarray of int, shape (n_boot, m)

    Raises
    ------
    ValueError
        ``m < 1``, ``block`` outside ``[1, m]``, ``n_boot < 0``.

    References
    ----------
    .. [1] H. R. Kunsch, "The jackknife and the bootstrap for general
       stationary observations", Ann. Statist. 17(3), 1989,
       doi:10.1214/aos/1176347265.

    Examples
    --------
    >>> idx = block_bootstrap_indices(10, 4, 2, rng=0)
    >>> idx.shape
    (2, 10)
    >>> bool(np.all(np.diff(idx[:, :4], axis=1) == 1))   # a block is consecutive times
    True
    """
    m = check_int(m, "m", 1)
    block = check_int(block, "block", 1)
    if block > m:
        raise ValueError(f"block: expected at most m = {m}, got {block}")
    n_boot = check_int(n_boot, "n_boot", 0)
    g = as_generator(rng)
    n_blocks = -(-m // block)
    out = np.empty((n_boot, m), dtype=np.intp)
    for i in range(n_boot):
        starts = g.integers(0, m - block + 1, size=n_blocks)
        out[i] = (starts[:, None] + np.arange(block)[None, :]).reshape(-1)[:m]
    return out


def diagnose_distances(
    sq_distances: ArrayLike,
    *,
    metric: str = "frobenius",
    coordinates: int | None = None,
    n_boot: int = 200,
    block: int | None = None,
    rng: Any = 0,
    exponent: float | None = None,
) -> Diagnosis:
    r""":func:`diagnose` from the stream's lagged squared distances, computed elsewhere.

    For a stream too large to hold in memory: the caller computes
    ``D[l - 1, t] = d(S_t, S_(t+l))^2`` chunk by chunk (for example
    :mod:`grassmann_ssr.streams`), and this function fits and bootstraps it
    exactly as :func:`diagnose` does. ``diagnose(states, ...)`` is this
    function applied to the distances of ``states``.

    Parameters
    ----------
    sq_distances : array_like, shape (max_lag, m)
        Row ``l - 1`` holds the squared distances at lag ``l`` from the
        states ``t = 0, ..., m - 1`` (a stream of ``T = m + max_lag`` states).
        Finite and non-negative; ``max_lag >= 4`` and ``m >= max_lag``.
    metric : {"projection", "frobenius"}, optional
        The distance the rows hold (reported in the result).
    coordinates : int, optional
        ``s = r (n - r)`` for a stream of bases of G(n, r), which gives
        ``sigma``; None for other states.
    n_boot, block, rng, exponent
        As in :func:`diagnose`.

    Returns
    -------
    Diagnosis

    Raises
    ------
    ValueError
        A shape other than ``(max_lag, m)`` with ``max_lag >= 4`` and
        ``m >= max_lag``, a negative or non-finite distance, a bad option.

    Examples
    --------
    >>> from grassmann_ssr import trajectories
    >>> tr = trajectories.make_trajectory("smooth", 16, 2, 600, rng=0, speed=0.002,
    ...                                   drift=[trajectories.IIDNoise(0.01)])
    >>> X = tr.observed.reshape(600, -1)
    >>> D = np.stack([np.sum((X[l:l + 536] - X[:536]) ** 2, axis=1) for l in range(1, 65)])
    >>> d = diagnose_distances(D, n_boot=0)
    >>> d.best_window["raw"] == diagnose(tr.observed, metric="frobenius", n_boot=0
    ...                                  ).best_window["raw"]
    True
    """
    D = np.asarray(sq_distances)
    if D.dtype.kind not in "fiu":
        raise TypeError(f"sq_distances: expected real numbers, got dtype {D.dtype}")
    D = D.astype(np.float64, copy=False)
    if D.ndim != 2:
        raise ValueError(f"sq_distances: expected shape (max_lag, m), got {D.shape}")
    max_lag, m = D.shape
    _check_lags(max_lag, m + max_lag)
    if not np.all(np.isfinite(D)) or np.any(D < 0):
        raise ValueError("sq_distances: expected finite, non-negative squared distances")
    metric = choice(metric, METRICS[1:], "metric")
    if coordinates is not None:
        coordinates = check_int(coordinates, "coordinates", 1)
    n_boot = check_int(n_boot, "n_boot", 0)
    g = as_generator(rng)
    if exponent is not None:
        exponent = PowerVariogram(1.0, exponent).exponent
    T = m + max_lag
    lags = np.arange(1, max_lag + 1, dtype=np.float64)

    def estimate(gamma: Array) -> tuple[dict, Array]:
        fit = _vg.fit_stream(lags, gamma, exponent=exponent)
        beta, c = fit.memory, fit.error_variance
        noise = c * (1.0 + beta) / (1.0 - beta)
        est = {"speed": math.sqrt(fit.scale), "noise": noise, "memory": beta,
               "error_variance": c, "truth_scale": fit.scale,
               "truth_exponent": fit.exponent}
        # The truth's share at the largest lag, against the variogram there: a share that is
        # numerically 0 is a truth the stream does not resolve.
        est["truth_part"] = float(fit.fitted[-1] - 2.0 * c * (1.0 - beta ** lags[-1]))
        est["variogram_end"] = float(fit.fitted[-1])
        est["rss"], est["errors_only_rss"] = fit.rss, fit.errors_only_rss
        est["errors_only_memory"] = fit.errors_only_memory
        resolved = est["truth_part"] > _RESOLVED * est["variogram_end"]
        est.update(_predict(PowerVariogram(fit.scale, fit.exponent), noise, beta, resolved))
        return est, fit.fitted

    gamma = D.mean(axis=1)
    est, fitted = estimate(gamma)
    intervals: dict = {}
    if n_boot:
        b = max(max_lag, round(T ** (1 / 3))) if block is None else check_int(block, "block", 1)
        reps = [estimate(D[:, idx].mean(axis=1))[0]
                for idx in block_bootstrap_indices(m, min(b, m), n_boot, g)]
        for key in est:
            vals = np.array([rep[key] for rep in reps], dtype=np.float64)
            vals = vals[np.isfinite(vals)]
            intervals[key] = ((float(np.percentile(vals, 2.5)), float(np.percentile(vals, 97.5)))
                              if vals.size else (math.nan, math.nan))
    else:
        intervals = {key: (math.nan, math.nan) for key in est}
    reason = _unidentifiable(est, intervals, max_lag, n_boot, reps if n_boot else [])
    for aux in _CHECK_INPUTS:  # the checks' inputs, not estimates
        del est[aux]
        intervals.pop(aux, None)
    if reason != "ok":
        # Never a finite-looking prediction from a stream that cannot tell.
        for key in est:
            if key.startswith(("best_window/", "ratio/")):
                est[key] = math.nan
                intervals[key] = (math.nan, math.nan)
    return Diagnosis(
        speed=est["speed"],
        noise=est["noise"],
        sigma=math.sqrt(est["noise"] / coordinates) if coordinates else None,
        memory=est["memory"],
        error_variance=est["error_variance"],
        intervals=intervals,
        best_window={feed: est[f"best_window/{feed}"] for feed in FEEDS},
        ratio={feed: est[f"ratio/{feed}"] for feed in FEEDS},
        identifiable=reason == "ok",
        reason=reason,
        lags=lags,
        variogram=gamma,
        fitted=fitted,
        metric=metric,
        truth_scale=est["truth_scale"],
        truth_exponent=est["truth_exponent"],
    )


def _unidentifiable(est: dict, intervals: dict, max_lag: int, n_boot: int,
                    reps: list) -> str:
    """Why the stream does not determine the predictions, or ``"ok"`` (Proposition T17)."""
    beta = est["memory"]
    if est["noise"] > 0 and beta**max_lag > 0.05:
        return (f"the errors have not decorrelated within max_lag = {max_lag} frames "
                f"(memory {beta:.3f}); record a longer stream or raise max_lag")
    slow = est["errors_only_memory"]
    if est["noise"] > 0 and slow**max_lag > 0.05 and \
            est["errors_only_rss"] <= _AS_WELL * est["rss"] + 1e-6 * max_lag:
        return (f"errors alone, with a memory of {slow:.3f} that outlasts max_lag = {max_lag} "
                f"frames, explain the stream as well as a moving truth does (a truth that "
                f"wanders like a random walk and errors that decorrelate slowly look alike); "
                f"record a longer stream or raise max_lag")
    if est["noise"] > 0 and est["truth_part"] > _RESOLVED * est["variogram_end"] and \
            est["truth_exponent"] <= _vg.EXPONENT_RANGE[0]:
        return (f"the truth part of the variogram is flat (its exponent is at the lower end "
                f"of the range, {_vg.EXPONENT_RANGE[0]}): a truth that barely moves and the "
                f"errors' plateau look alike; the best window is longer than this stream can "
                f"tell")
    if est["noise"] > 0 and not est["truth_part"] > _RESOLVED * est["variogram_end"]:
        return (f"the truth's motion is not resolved: the fitted variogram has no truth part "
                f"over lags 1 to {max_lag} (a static truth, or one that moves less than the "
                f"errors show); the best window is longer than this stream can tell")
    if est["noise"] > 0 and not math.isfinite(est["best_window/raw"]):
        return (f"the predicted best window exceeds {_DIAG_MAX_WINDOW} frames (the truth "
                f"barely moves against the errors); record a longer stream")
    if n_boot and est["noise"] > 0:
        bad = sum(not math.isfinite(r["ratio/raw"]) for r in reps)
        if bad > 0.025 * len(reps):
            return (f"in {bad} of {len(reps)} bootstrap replicates the fit leaves the best "
                    f"window undetermined (no truth motion resolved); record a longer stream")
        lo, hi = intervals["ratio/raw"]
        if not (lo > 0 and hi / lo <= 2.0):
            return (f"the predicted ratio is not determined (95 % interval {lo:.3g} to "
                    f"{hi:.3g}); record a longer stream")
    return "ok"


def __getattr__(name: str) -> Any:
    # PLACEMENTS was called LOOPS until 0.2 (the sweep's "loop" is its base model);
    # the old name works, with a warning, until 0.3.
    if name == "LOOPS":
        warnings.warn(
            "grassmann_ssr.theory.LOOPS is now called PLACEMENTS; the old name is deprecated "
            "and will be removed in version 0.3",
            DeprecationWarning,
            stacklevel=2,
        )
        return PLACEMENTS
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
