"""The truth's variogram: what any linear filter's lag costs on a truth that is not a geodesic.

Proposition T7 of docs/theory.md models the truth as a geodesic at constant
speed, so a filter's lag costs ``v^2 L_g^2``. Real motion accelerates, turns and
stops. For a truth with stationary increments the lag cost of *any* causal
linear filter ``g`` is a linear functional of the truth's own variogram
``gamma_u(l) = E d(U(t), U(t + l))^2`` (docs/theory.md, Proposition T15)::

    E || sum_i g_i (u_(t-i) - u_t) ||^2 = sum_i g_i gamma_u(i)
                                          - (1/2) sum_(i,j) g_i g_j gamma_u(|i - j|),

which needs no speed at all. This module holds that functional, the power-law
family ``gamma_u(l) = a l^alpha`` (``alpha = 2``: a geodesic at speed
``sqrt(a)``; ``alpha = 1``: a random walk of step variance ``a``), the variogram
of such a truth seen through an exponential memory (Proposition T16), and the
fit of a stream's variogram by that model (Proposition T17), which
:func:`grassmann_ssr.theory.diagnose` uses.

Public API
----------
PowerVariogram
    ``gamma_u(l) = a l^alpha``, the truth model of the diagnostic.
check_truth
    A truth as this module takes it: a speed (a geodesic) or a variogram.
taps_bias, autocorrelation
    The lag cost of a filter given by its taps, for any truth variogram, and
    the taps' autocorrelation it is computed with.
memory_sums, memory_bias, memory_variogram
    The same after an exponential memory, in closed recursions (no
    truncated double sums), and the stream variogram that memory makes.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ._lazy import scipy_signal
from ._validation import check_positive, check_range

__all__ = [
    "EXPONENT_RANGE",
    "PowerVariogram",
    "StreamFit",
    "autocorrelation",
    "check_truth",
    "fit_stream",
    "memory_bias",
    "memory_sums",
    "memory_variogram",
    "raw_window_bias",
    "taps_bias",
]

Array = np.ndarray

#: The exponents the diagnostic fits: from a truth that barely wanders (0.25) to a
#: geodesic (2, the largest a process with stationary increments can have).
EXPONENT_RANGE = (0.25, 2.0)

# A memory's weights beta^d are summed until they fall below this fraction of the first
# (the growth of gamma by at most d^2 is covered by the margin of the cut-off below).
_TAIL = 1e-15


@dataclass(frozen=True)
class PowerVariogram:
    r"""The variogram ``gamma_u(l) = a l^alpha`` of a truth with stationary increments.

    Parameters
    ----------
    scale : float
        ``a = gamma_u(1)``, the truth's mean squared step per frame, ``>= 0``.
    exponent : float, optional
        ``alpha`` in ``(0, 2]`` (default 2: a geodesic at constant speed
        ``sqrt(a)``; 1: a random walk; below 1: a truth that turns back on
        itself more than a random walk does).

    Notes
    -----
    ``(0, 2]`` is the range of a power-law variogram of a process with
    stationary increments (fractional Brownian motion has ``alpha = 2H``,
    ``0 < H <= 1``); ``alpha = 2`` is the deterministic straight line
    (docs/theory.md, Proposition T15).

    Examples
    --------
    >>> g = PowerVariogram(1e-4, 1.0)
    >>> g(np.array([1, 4]))
    array([0.0001, 0.0004])
    >>> PowerVariogram.geodesic(0.01) == PowerVariogram(0.0001, 2.0)
    True
    """

    scale: float
    exponent: float = 2.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "scale", check_positive(self.scale, "scale"))
        alpha = check_range(self.exponent, "exponent", 0.0, 2.0)
        if alpha <= 0.0:
            raise ValueError(f"exponent: expected a number in (0, 2], got {self.exponent!r}")
        object.__setattr__(self, "exponent", alpha)

    @classmethod
    def geodesic(cls, speed: float) -> PowerVariogram:
        """A geodesic at constant ``speed`` per frame: ``speed^2 l^2``."""
        v = check_positive(speed, "speed")
        return cls(v * v, 2.0)

    @property
    def speed(self) -> float:
        """``sqrt(gamma_u(1))``: the truth's root-mean-square step per frame."""
        return math.sqrt(self.scale)

    def __call__(self, lags: ArrayLike) -> Array:
        lg = np.abs(np.asarray(lags, dtype=np.float64))
        with np.errstate(divide="ignore"):
            return self.scale * np.where(lg > 0, lg, 0.0) ** self.exponent


Truth = Callable[[Array], Array]


def check_truth(truth: Any, name: str = "speed") -> float | Truth:
    """A truth as the laws take it: a speed (float, a geodesic) or a variogram callable.

    Returns the speed as a float (the constant-speed laws keep their closed
    forms), or the callable itself (a :class:`PowerVariogram` or any function
    mapping an array of lags ``l >= 0`` to ``gamma_u(l)``, with
    ``gamma_u(0) = 0``).

    Raises
    ------
    ValueError
        A negative or non-finite speed; a callable whose values at lags 0 to 8
        are not finite and non-negative, or not 0 at lag 0.
    TypeError
        Neither a number nor a callable.
    """
    if callable(truth):
        probe = np.asarray(truth(np.arange(9, dtype=np.float64)), dtype=np.float64)
        if probe.shape != (9,) or not np.all(np.isfinite(probe)) or np.any(probe < 0) \
                or probe[0] != 0:
            raise ValueError(f"{name}: expected a variogram gamma(l), finite, >= 0 and 0 at "
                             f"l = 0, got {probe.tolist()} at l = 0..8")
        return truth
    return check_positive(truth, name)


def taps_bias(taps: ArrayLike, truth: Truth) -> float:
    r"""The lag cost ``E||sum_i g_i (u_(t-i) - u_t)||^2`` of a filter's taps (T15).

    Parameters
    ----------
    taps : array_like, shape (N,)
        ``g_0, ..., g_(N-1)``, summing to 1 (a filter of unit DC gain,
        truncated where its impulse response has decayed).
    truth : callable
        The truth's variogram ``gamma_u``.

    Returns
    -------
    float
        ``sum_j g_j gamma(j) - sum_(d >= 1) R_g(d) gamma(d)``, ``R_g`` the taps'
        autocorrelation (computed by FFT): Proposition T15's
        ``sum_i g_i gamma(i) - (1/2) sum_(i,j) g_i g_j gamma(|i - j|)``.

    Examples
    --------
    >>> k, v = 8, 0.01                                      # a geodesic: v^2 L^2
    >>> round(taps_bias(np.full(k, 1 / k), PowerVariogram.geodesic(v)) / (v * 3.5) ** 2, 12)
    1.0
    """
    g = np.asarray(taps, dtype=np.float64).reshape(-1)
    lags = np.arange(g.size, dtype=np.float64)
    gam = np.asarray(truth(lags), dtype=np.float64)
    auto = autocorrelation(g)
    return float(g[1:] @ gam[1:] - auto[1:] @ gam[1:])


def autocorrelation(taps: ArrayLike) -> Array:
    r"""The taps' autocorrelation ``R_g(d) = sum_j g_j g_(j+d)``, ``0 <= d < N``.

    By FFT for more than 64 taps, directly otherwise (:func:`taps_bias` and
    :func:`memory_bias` use it).

    Parameters
    ----------
    taps : array_like, shape (N,)

    Returns
    -------
    ndarray, shape (N,)

    Examples
    --------
    >>> autocorrelation([0.5, 0.25, 0.25])
    array([0.375 , 0.1875, 0.125 ])
    """
    g = np.asarray(taps, dtype=np.float64).reshape(-1)
    n = g.size
    if n > 64:
        return scipy_signal().fftconvolve(g, g[::-1])[n - 1:]
    return np.correlate(g, g, "full")[n - 1:]


def _depth(beta: float) -> int:
    """Terms of ``sum_d beta^d (...)`` kept: until ``beta^d`` (times a margin for a
    variogram growing like ``d^2``) falls below :data:`_TAIL`."""
    if beta <= 0.0:
        return 1
    d = math.log(_TAIL) / math.log(beta)
    return int(d + 2.0 * math.log(max(d, 2.0)) / -math.log(beta)) + 2


def memory_sums(gamma_grid: Array, beta: float, n: int) -> tuple[Array, Array]:
    r"""``S1(j) = sum_(d >= 0) beta^d gamma(j + d)`` and ``S2(j) = sum_(d >= 1) beta^d
    gamma(|j - d|)`` for ``j = 0..n-1``, by two first-order recursions.

    ``gamma_grid`` holds ``gamma`` at ``0, 1, ..., n - 1 + depth`` along its last
    axis (rows: several variograms at once). ``S1`` runs the recursion
    ``y_j = gamma(j) + beta y_(j+1)`` backwards from the far end (the omitted
    tail is below :data:`_TAIL` of the sum); ``S2(j) = C(j) + beta^j S1(0)``
    with ``C(j) = sum_(d=1..j) beta^d gamma(j - d)``, the forward recursion.
    """
    gam = np.asarray(gamma_grid, dtype=np.float64)
    if beta == 0.0:
        s1 = gam[..., :n]
        return s1, np.zeros_like(s1)
    back = scipy_signal().lfilter([1.0], [1.0, -beta], gam[..., ::-1], axis=-1)[..., ::-1]
    s1 = back[..., :n]
    fwd = scipy_signal().lfilter([1.0], [1.0, -beta], gam[..., :n], axis=-1)
    s2 = fwd - gam[..., :n] + (beta ** np.arange(n)) * s1[..., :1]
    return s1, s2


def _grid(truth: Truth | Array, n: int, beta: float) -> Array:
    """``gamma`` on ``0 .. n - 1 + depth(beta)``."""
    m = n + _depth(beta)
    if callable(truth):
        return np.asarray(truth(np.arange(m, dtype=np.float64)), dtype=np.float64)
    return truth[..., :m]


def memory_bias(f_taps: ArrayLike, beta: float, truth: Truth, *,
                f_autocorrelation: Array | None = None) -> float:
    r"""The lag cost of a filter ``f`` applied after an exponential memory ``beta``.

    ``g = f * h`` with ``h_m = (1 - beta) beta^m``; by Proposition T15, with
    ``Gamma1(j) = sum_m h_m gamma(j + m) = (1 - beta) S1(j)`` and
    ``Gamma2(a) = sum_b R_h(b) gamma(|a + b|) = N_h (S1(a) + S2(a))``
    (``R_h(b) = N_h beta^|b|``, ``N_h = (1 - beta) / (1 + beta)``),

    .. math:: B = \sum_j f_j \Gamma_1(j) - \tfrac12 \sum_{a \in \mathbb Z} R_f(a)\,
              \Gamma_2(|a|),

    with no truncated impulse response of the memory (:func:`memory_sums`).
    ``f_autocorrelation``, when given, is ``R_f`` as :func:`autocorrelation`
    returns it (a caller that applies one filter again and again keeps it).

    Examples
    --------
    >>> v, beta = 0.01, 0.6                      # a geodesic: v^2 (beta / (1 - beta) + 3.5)^2
    >>> b = memory_bias(np.full(8, 1 / 8), beta, PowerVariogram.geodesic(v))
    >>> round(b / (v * (1.5 + 3.5)) ** 2, 9)
    1.0
    """
    f = np.asarray(f_taps, dtype=np.float64).reshape(-1)
    n = f.size
    s1, s2 = memory_sums(_grid(truth, n, beta), beta, n)
    g1 = (1.0 - beta) * s1
    g2 = (1.0 - beta) / (1.0 + beta) * (s1 + s2)
    auto = autocorrelation(f) if f_autocorrelation is None else f_autocorrelation
    return float(f @ g1 - 0.5 * auto[0] * g2[0] - auto[1:] @ g2[1:])


def raw_window_bias(beta: float, truth: Truth, kmax: int) -> Array:
    """:func:`memory_bias` of the raw window ``f_j = 1/k`` for every ``k = 1..kmax`` at once.

    Prefix sums: ``sum_j f_j Gamma1(j) = P1(k) / k`` and ``sum_a R_f(a) Gamma2(|a|) =
    (k Gamma2(0) + 2 sum_(a=1..k-1) (k - a) Gamma2(a)) / k^2``.
    """
    s1, s2 = memory_sums(_grid(truth, kmax, beta), beta, kmax)
    g1 = (1.0 - beta) * s1
    g2 = (1.0 - beta) / (1.0 + beta) * (s1 + s2)
    k = np.arange(1, kmax + 1, dtype=np.float64)
    p1 = np.cumsum(g1)
    a = np.arange(kmax, dtype=np.float64)
    c0 = np.concatenate([[0.0], np.cumsum(g2[1:])])      # sum_(a=1..k-1) Gamma2(a)
    c1 = np.concatenate([[0.0], np.cumsum(a[1:] * g2[1:])])
    pairs = k * g2[0] + 2.0 * (k * c0 - c1)
    return p1 / k - 0.5 * pairs / (k * k)


def memory_variogram(lags: ArrayLike, beta: float, truth: Truth | Array) -> Array:
    r"""The variogram of the truth seen through an exponential memory (Proposition T16).

    .. math:: \gamma_{h*u}(l) = N_h \sum_{d \in \mathbb Z} \beta^{|d|}
              \big(\gamma_u(|l + d|) - \gamma_u(|d|)\big)
              = \Gamma_2(l) - \Gamma_2(0),

    equal to ``gamma_u`` for a geodesic (``a l^2``) and for ``beta = 0``, and
    to ``gamma_u(l)`` minus ``2 a beta (1 - beta^l) / (1 - beta^2)`` for a
    random walk (``a l``).

    Parameters
    ----------
    lags : array_like of int, shape (L,)
        Lags ``l >= 0``.
    beta : float
        The memory in ``[0, 1)``.
    truth : callable, or ndarray of gamma on 0, 1, 2, ...
        The truth's variogram (an array: rows of several at once, long enough).

    Examples
    --------
    >>> a, beta, l = 1e-4, 0.7, np.array([1.0, 5.0, 20.0])
    >>> got = memory_variogram(l, beta, PowerVariogram(a, 1.0))
    >>> bool(np.allclose(got, a * l - 2 * a * beta * (1 - beta ** l) / (1 - beta ** 2)))
    True
    """
    lg = np.asarray(lags, dtype=np.intp).reshape(-1)
    n = int(lg.max()) + 1 if lg.size else 1
    s1, s2 = memory_sums(_grid(truth, n, beta), beta, n)
    g2 = (1.0 - beta) / (1.0 + beta) * (s1 + s2) if beta > 0 else s1
    return g2[..., lg] - g2[..., :1]


# --------------------------------------------------------------------------- the fit
@functools.lru_cache(maxsize=8)
def _basis(max_lag: int, alphas: tuple[float, ...], betas: tuple[float, ...]) -> Array:
    """``V[alpha, beta, l - 1]``: the unit-scale power truth seen through each memory."""
    lags = np.arange(1, max_lag + 1)
    out = np.empty((len(alphas), len(betas), max_lag))
    a = np.asarray(alphas)[:, None]
    for j, beta in enumerate(betas):
        m = max_lag + 1 + _depth(beta)
        grid = np.arange(m, dtype=np.float64)[None, :] ** a
        grid[:, 0] = 0.0
        out[:, j, :] = memory_variogram(lags, beta, grid)
    out.flags.writeable = False
    return out


def _nnls2(a1: Array, a2: Array, y: Array) -> tuple[Array, Array, Array]:
    """Least squares of ``y`` on two non-negative columns, batched over the leading axes.

    Returns the residual sum of squares and the two coefficients. The closed form
    of the unconstrained 2 x 2 normal equations where both coefficients come out
    non-negative; otherwise the better of the two one-column fits.
    """
    s11, s22 = np.sum(a1 * a1, axis=-1), np.sum(a2 * a2, axis=-1)
    s12 = np.sum(a1 * a2, axis=-1)
    t1, t2 = np.sum(a1 * y, axis=-1), np.sum(a2 * y, axis=-1)
    yy = float(y @ y)
    det = s11 * s22 - s12 * s12
    with np.errstate(divide="ignore", invalid="ignore"):
        x1 = np.where(det > 0, (s22 * t1 - s12 * t2) / det, -1.0)
        x2 = np.where(det > 0, (s11 * t2 - s12 * t1) / det, -1.0)
        only1 = np.where(s11 > 0, np.maximum(t1, 0.0) / s11, 0.0)
        only2 = np.where(s22 > 0, np.maximum(t2, 0.0) / s22, 0.0)
    both = (x1 >= 0) & (x2 >= 0)
    # The residual of coefficients (p, q): yy - 2(p t1 + q t2) + p^2 s11 + 2pq s12 + q^2 s22.
    def rss(p: Array, q: Array) -> Array:
        return yy - 2 * (p * t1 + q * t2) + p * p * s11 + 2 * p * q * s12 + q * q * s22

    r_both = np.where(both, rss(np.where(both, x1, 0), np.where(both, x2, 0)), np.inf)
    r1, r2 = rss(only1, 0.0), rss(0.0, only2)
    best = np.minimum(np.minimum(r_both, r1), r2)
    p = np.where(best == r_both, x1, np.where(best == r1, only1, 0.0))
    q = np.where(best == r_both, x2, np.where(best == r1, 0.0, only2))
    return best, p, q


#: The memory grid of the fit (the same as the geodesic fit of Proposition T8).
BETA_MAX = 0.995
_BETAS = tuple(np.concatenate([np.linspace(0.0, 0.9, 91),
                               1.0 - np.geomspace(0.1, 1 - BETA_MAX, 60)]).tolist())
_ALPHAS = tuple(np.linspace(EXPONENT_RANGE[0], EXPONENT_RANGE[1], 36).tolist())


# The refinement: rounds, and points per axis spanning the best point's two neighbours.
_ROUNDS, _POINTS = 3, 13


@dataclass(frozen=True)
class StreamFit:
    """The fitted stream variogram ``a V_(alpha, beta)(l) + 2 c (1 - beta^l)`` (T17)."""

    scale: float
    exponent: float
    memory: float
    error_variance: float
    fitted: Array
    #: The fit's sum of squared relative residuals.
    rss: float = math.nan
    #: The best fit by the errors alone (a static truth): its residuals and its memory.
    errors_only_rss: float = math.nan
    errors_only_memory: float = math.nan


def fit_stream(lags: Array, gamma: Array, *, exponent: float | None = None) -> StreamFit:
    """Fit the stream model of Proposition T17 to a measured variogram.

    Weighted least squares on relative residuals (weights ``1 / gamma``). For
    fixed ``(alpha, beta)`` the model is linear in ``(a, c) >= 0``
    (:func:`_nnls2`); ``(alpha, beta)`` is profiled over a grid (36 exponents
    in :data:`EXPONENT_RANGE`, 151 memories in ``[0, 0.995]``), then refined
    three times on a 13 x 13 grid spanning the best point's neighbours (each
    round shrinks the step sixfold: to about 5e-5 in ``beta`` and 2e-4 in
    ``alpha``). ``exponent`` fixes ``alpha``
    (2: the geodesic model of Proposition T8).
    """
    lags = np.asarray(lags, dtype=np.float64)
    L = lags.size
    w = 1.0 / np.maximum(gamma, np.finfo(np.float64).tiny)
    y = gamma * w
    alphas = (float(exponent),) if exponent is not None else _ALPHAS
    betas = np.asarray(_BETAS)
    V = _basis(L, alphas, _BETAS)                           # (A, B, L)
    E = _error_basis(lags.tobytes())                         # (B, L)
    res, a, c = _nnls2(V * w, (E * w)[None, :, :], y)
    # The errors alone (truth part 0): the one-column fits of every memory.
    ew = E * w
    ee, ey = np.sum(ew * ew, axis=1), ew @ y
    only = np.where(ee > 0, np.maximum(ey, 0.0) / np.where(ee > 0, ee, 1.0), 0.0)
    e_rss = float(y @ y) - 2 * only * ey + only * only * ee
    je = int(np.argmin(e_rss))
    i, j = np.unravel_index(int(np.argmin(res)), res.shape)
    al, be = alphas[i], float(betas[j])
    a_lo, a_hi = alphas[max(i - 1, 0)], alphas[min(i + 1, len(alphas) - 1)]
    b_lo, b_hi = float(betas[max(j - 1, 0)]), float(betas[min(j + 1, betas.size - 1)])
    sa, sc, best = float(a[i, j]), float(c[i, j]), float(res[i, j])
    for _ in range(_ROUNDS if exponent is None else _ROUNDS + 1):
        ag = np.linspace(a_lo, a_hi, _POINTS) if exponent is None else np.array([al])
        bg = np.linspace(b_lo, b_hi, _POINTS)
        Vg = _refined_basis(lags, ag, bg)                    # (A, B, L)
        Eg = 2.0 * (1.0 - bg[:, None] ** lags[None, :])
        r2, a2, c2 = _nnls2(Vg * w, (Eg * w)[None, :, :], y)
        ii, jj = np.unravel_index(int(np.argmin(r2)), r2.shape)
        if r2[ii, jj] <= best:
            al, be, sa, sc = float(ag[ii]), float(bg[jj]), float(a2[ii, jj]), float(c2[ii, jj])
            best = float(r2[ii, jj])
        da, db = (a_hi - a_lo) / (_POINTS - 1), (b_hi - b_lo) / (_POINTS - 1)
        a_lo, a_hi = max(al - da, EXPONENT_RANGE[0]), min(al + da, EXPONENT_RANGE[1])
        b_lo, b_hi = max(be - db, 0.0), min(be + db, BETA_MAX)
    truth = _power_grid(np.array([al]), L + 1 + _depth(be))[0]
    fitted = sa * memory_variogram(lags.astype(np.intp), be, truth) \
        + 2.0 * sc * (1.0 - be**lags)
    return StreamFit(sa, al, be, sc, fitted, best, float(e_rss[je]), float(betas[je]))


def _power_grid(alphas: Array, m: int) -> Array:
    """``l^alpha`` on ``l = 0 .. m - 1`` (0 at ``l = 0``), one row per exponent."""
    grid = np.arange(m, dtype=np.float64)[None, :] ** np.asarray(alphas)[:, None]
    grid[:, 0] = 0.0
    return grid


@functools.lru_cache(maxsize=8)
def _error_basis(lags_bytes: bytes) -> Array:
    """``2 (1 - beta^l)`` for the memories of the coarse grid, ``(len(_BETAS), L)``, at the
    float64 lags whose bytes are given (the same for every fit of a diagnosis: kept)."""
    lags = np.frombuffer(lags_bytes, dtype=np.float64)
    out = 2.0 * (1.0 - np.asarray(_BETAS)[:, None] ** lags[None, :])
    out.flags.writeable = False
    return out


# The refinement's columns, kept across fits: a bootstrap's replicates often land on the
# same grid points (keys: the lags' bytes, the memory, the exponents; values: read-only
# (A, L) arrays). Cleared when full: at most about 30 MB.
_COLUMNS: dict[tuple[bytes, float, tuple[float, ...]], Array] = {}
_COLUMNS_MAX = 4096


def _refined_basis(lags: Array, alphas: Array, betas: Array) -> Array:
    """``V[alpha, beta, l - 1]`` at ``lags`` for a refinement grid of exponents and memories.

    Each column is :func:`memory_variogram` of the unit-scale power truths of
    ``alphas`` (:func:`_power_grid`) through one memory, computed once per
    ``(lags, beta, alphas)`` and kept. The powers are taken once, for the
    longest memory missing: a shorter one reads the first columns of the same
    powers, the same numbers as powers taken to its own length.
    """
    akey = tuple(float(a) for a in alphas)
    lkey = lags.tobytes()
    keys = [(lkey, float(b), akey) for b in betas]
    # Read once into a local table, so that another thread clearing the cache cannot take
    # a column from under this call.
    cols = {k: _COLUMNS.get(k) for k in keys}
    missing = [k for k, col in cols.items() if col is None]
    if missing:
        lg = lags.astype(np.intp)
        grid = _power_grid(np.asarray(akey), lags.size + 1 + max(_depth(k[1]) for k in missing))
        for k in missing:
            col = memory_variogram(lg, k[1], grid)
            col.flags.writeable = False
            cols[k] = col
        if len(_COLUMNS) + len(missing) > _COLUMNS_MAX:
            _COLUMNS.clear()
        _COLUMNS.update((k, cols[k]) for k in missing)
    return np.stack([cols[k] for k in keys], axis=1)
