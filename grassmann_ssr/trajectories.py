"""Synthetic union-of-subspace trajectories on G(n, r), with drift injected.

A :class:`Trajectory` holds a ground truth ``U*(t)`` (a path of subspaces, the
"manifold-consistent evolution" of the paper's Sec. 3.1), the observed states
(the truth with drift injected, as a recurrent state drifts off that path
under occlusion, low texture, poor parallax, long sequences or sparse views),
and metadata: segment labels and which frames each injector touched.
:func:`frames` turns a trajectory into token frames ``F_t`` of shape
``(m, n)`` whose rows lie in ``span U*(t)`` up to noise, the input of the toy
recurrent models of :mod:`grassmann_ssr.toy_recurrent`.

What each scenario and injector models in the paper's terms, and the exact
guarantees (speeds, revisits), are stated in ``docs/testbed.md``
(Propositions TB1-TB5).

References
----------
.. [1] H. Deng, Y. Mao, Y. He, Y. Dai, "Self-Expressive Sequence
   Regularization: A Training-Free Approach for Streaming 3D Reconstruction",
   2026 (Sec. 3.1-3.4, Table 3 and the sparse-view analysis).
.. [2] P.-A. Absil, R. Mahony, R. Sepulchre, "Optimization Algorithms on
   Matrix Manifolds", Princeton University Press, 2008, Sec. 8.1 (vector
   transport by projection).
.. [3] A. Edelman, T. A. Arias, S. T. Smith, "The geometry of algorithms with
   orthogonality constraints", SIAM J. Matrix Anal. Appl. 20(2), 303-353,
   1998. :doi:`10.1137/S0895479895290954`
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from . import manifold
from ._validation import (
    FrameSel,
    as_generator,
    check_dims,
    check_int,
    check_range,
    child_generator,
    choice,
    draw_frames,
    frame_mask,
)

__all__ = [
    "INJECTORS",
    "SCENARIOS",
    "BiasDrift",
    "Burst",
    "Drift",
    "DroppedFrames",
    "Event",
    "Frames",
    "IIDNoise",
    "Injector",
    "LowTexture",
    "Occlusion",
    "Outliers",
    "RandomWalk",
    "Trajectory",
    "frames",
    "make_trajectory",
]

Array = NDArray[np.float64]

#: Valid scenario names of :func:`make_trajectory`.
SCENARIOS = ("static", "smooth", "segments", "loop", "sparse")

# --------------------------------------------------------------------------- helpers
def _unit(H: Array) -> Array:
    """``H / ||H||_F``; a zero tangent stays zero."""
    nrm = float(np.linalg.norm(H))
    return H / nrm if nrm > 0 else H


def _transport(U: Array, H: Array) -> Array:
    """Vector transport by projection onto the tangent space at ``U``, norm kept ([2]_ 8.1).

    The orthonormal-basis representatives of the path change continuously, so
    projecting the previous tangent onto the new horizontal space is a first-
    order transport; rescaling keeps the drift's magnitude, which is what the
    injector specifies.
    """
    nrm = float(np.linalg.norm(H))
    if nrm == 0.0:
        return H
    P = H - U @ (U.T @ H)
    P = P - U @ (U.T @ P)  # second pass: orthogonal to U to rounding
    pn = float(np.linalg.norm(P))
    # P vanishes only if H lies in span(U), impossible for a small step; keep 0 then.
    return P * (nrm / pn) if pn > 0 else P


def _unit_tangent(U: Array, rng: np.random.Generator) -> Array:
    return _unit(manifold.random_tangent(U, rng=rng))


def _orth_unit(G: Array, d: Array) -> Array:
    """Unit tangent along the part of ``G`` orthogonal to the unit tangent ``d`` (Frobenius).

    Returns 0 when that part is rounding noise: in G(2, 1) the tangent space is one-dimensional
    and there is no second direction (normalising the noise would leave the tangent space).
    """
    nG = float(np.linalg.norm(G))
    R = G - np.sum(G * d) * d
    if nG == 0.0 or float(np.linalg.norm(R)) <= 1e-8 * nG:
        return np.zeros_like(G)
    return _unit(R)


# --------------------------------------------------------------------------- injectors
@dataclass
class Drift:
    """What the injectors of one trajectory have done so far (filled in list order).

    An injector adds to it in :meth:`Injector.apply`; :func:`make_trajectory`
    then composes the observed states from it: ``observed_t = exp(U*(t),
    tangent[t])`` on the frames in ``touched``, then the ``replaced`` frames,
    then the ``dropped`` frames repeat the previous observed state.

    Attributes
    ----------
    tangent : ndarray, shape (T, n, r)
        The accumulated tangent drift ``D_t`` at ``U*(t)``.
    touched : ndarray of bool, shape (T,)
        Frames a tangent injector touched.
    replaced : dict of int to ndarray (n, r)
        Frames replaced by another basis (an outlier).
    dropped : ndarray of bool, shape (T,)
        Frames whose update mask is False.
    """

    tangent: Array
    touched: NDArray[np.bool_]
    replaced: dict[int, Array]
    dropped: NDArray[np.bool_]

    @classmethod
    def none(cls, truth: Array) -> Drift:
        """No drift yet on the frames of ``truth`` (T, n, r)."""
        T = truth.shape[0]
        return cls(np.zeros_like(truth), np.zeros(T, dtype=bool), {}, np.zeros(T, dtype=bool))

    def compose(self, truth: Array) -> tuple[Array, NDArray[np.bool_]]:
        """The observed states and the frames any injector touched."""
        observed = truth.copy()
        idx = np.flatnonzero(self.touched & np.any(self.tangent != 0, axis=(1, 2)))
        if idx.size:
            observed[idx] = manifold.exp(truth[idx], self.tangent[idx])
        for t, P in self.replaced.items():
            observed[t] = P
        # Dropped frames hold the previous observed state, in time order (runs chain).
        for t in np.flatnonzero(self.dropped):
            observed[t] = observed[t - 1]
        corrupted = self.touched.copy()
        corrupted[list(self.replaced)] = True
        corrupted |= self.dropped
        return observed, corrupted


@runtime_checkable
class Injector(Protocol):
    """The protocol of a drift injector: one class, one :meth:`apply`.

    A new injector is a class with a ``kind`` string and this method; pass an
    instance in ``make_trajectory(drift=[...])``. The built-in ones are
    registered in :data:`INJECTORS`, so they may also be given as dicts.
    """

    kind: str

    def apply(
        self, truth: Array, drift: Drift, rng: np.random.Generator, name: str
    ) -> NDArray[np.int64]:
        """Add this injector's drift to ``drift``; return the frames it touched, ascending.

        ``rng`` is this injector's own generator (one child seed per injector,
        in list order); ``name`` (``"drift[i]"``) prefixes error messages.
        """


@dataclass(frozen=True)
class IIDNoise:
    """Fresh isotropic tangent noise on every selected frame.

    ``observed_t = exp(U*(t), D_t)``, ``D_t`` gains ``sigma * (I - U U^T) Z_t``
    (``manifold.random_tangent``, so ``sigma`` is the standard deviation of
    each of the ``r (n - r)`` tangent coordinates). Models per-frame estimation
    error that does not accumulate (a well-textured, well-conditioned view).
    """

    sigma: float
    frames: FrameSel = None
    kind: str = field(default="iid", init=False)

    def apply(
        self, truth: Array, drift: Drift, rng: np.random.Generator, name: str
    ) -> NDArray[np.int64]:
        """Add the noise to ``drift`` (see :meth:`Injector.apply`)."""
        sel = frame_mask(self.frames, truth.shape[0], f"{name}.frames")
        return _add_iid(truth, drift, rng, sel, check_range(self.sigma, f"{name}.sigma", 0.0))


def _add_iid(
    truth: Array, drift: Drift, rng: np.random.Generator, sel: NDArray[np.bool_], sigma: float
) -> NDArray[np.int64]:
    """i.i.d. tangent noise of ``sigma`` on the frames ``sel`` (IIDNoise, Burst)."""
    idx = np.flatnonzero(sel)
    if sigma == 0:
        idx = idx[:0]  # no noise: no frame is touched
    if idx.size:
        drift.tangent[idx] += manifold.random_tangent(truth[idx], rng=rng, scale=sigma)
    drift.touched[idx] = True
    return idx


@dataclass(frozen=True)
class RandomWalk:
    """Accumulating drift: ``W_t = transport(W_{t-1}) + sigma * random_tangent``.

    The walk steps on the selected frames and persists (transported along the
    truth) after them: the error accumulation of a long sequence.
    """

    sigma: float
    frames: FrameSel = None
    kind: str = field(default="random_walk", init=False)

    def apply(
        self, truth: Array, drift: Drift, rng: np.random.Generator, name: str
    ) -> NDArray[np.int64]:
        """Add the walk to ``drift`` (see :meth:`Injector.apply`)."""
        T, n, r = truth.shape
        sel = frame_mask(self.frames, T, f"{name}.frames")
        sigma = check_range(self.sigma, f"{name}.sigma", 0.0)
        idx = np.flatnonzero(sel)
        if not (idx.size and sigma > 0):
            # No step: nothing drawn either (rng is this injector's own child generator).
            return idx[:0]
        steps = manifold.random_tangent(truth[idx], rng=rng, scale=sigma)
        W = np.zeros((n, r))
        j = 0
        for t in range(int(idx[0]), T):
            W = _transport(truth[t], W)
            if j < idx.size and idx[j] == t:
                W = W + steps[j]
                j += 1
            drift.tangent[t] += W
        touched = np.arange(int(idx[0]), T, dtype=np.int64)
        drift.touched[touched] = True
        return touched


@dataclass(frozen=True)
class BiasDrift:
    """Systematic drift along one tangent direction, ``rate`` radians per selected frame.

    On the k-th selected frame (k = 1, 2, ...) ``D_t`` gains ``rate * k * h_t``,
    with ``h`` a unit tangent (``direction`` projected at the first selected
    frame, random if None) transported along the truth. Models a consistent
    bias such as the scale/pose drift of poor parallax.
    """

    rate: float
    direction: NDArray[Any] | None = None
    frames: FrameSel = None
    kind: str = field(default="bias", init=False)

    def apply(
        self, truth: Array, drift: Drift, rng: np.random.Generator, name: str
    ) -> NDArray[np.int64]:
        """Add the bias to ``drift`` (see :meth:`Injector.apply`)."""
        T = truth.shape[0]
        sel = frame_mask(self.frames, T, f"{name}.frames")
        rate = check_range(self.rate, f"{name}.rate", 0.0)
        idx = np.flatnonzero(sel)
        if not (idx.size and rate > 0):
            return idx[:0]
        t0 = int(idx[0])
        h = self._unit_direction(truth[t0], rng, name, t0)
        k = 0
        for t in range(t0, T):
            h = _transport(truth[t], h)
            if sel[t]:
                k += 1
                drift.tangent[t] += rate * k * h
        drift.touched[idx] = True
        return idx

    def _unit_direction(self, U: Array, rng: np.random.Generator, name: str, t0: int) -> Array:
        if self.direction is None:
            return _unit_tangent(U, rng)
        n, r = U.shape
        h0 = np.asarray(self.direction, dtype=np.float64)
        if h0.shape != (n, r) or not np.all(np.isfinite(h0)):
            raise ValueError(
                f"{name}.direction: expected a finite ({n}, {r}) array, got shape {h0.shape}"
            )
        h = manifold.project_tangent(U, h0)
        # A direction (numerically) inside span U*(t0) has no tangent part.
        if float(np.linalg.norm(h)) <= 1e-8 * float(np.linalg.norm(h0)):
            raise ValueError(
                f"{name}.direction: expected a component tangent at truth[{t0}], got one "
                "inside its span"
            )
        return _unit(h)


@dataclass(frozen=True)
class Burst:
    """A run of ``length`` frames from ``start`` with large i.i.d. error ``sigma``.

    Models an occlusion: a short stretch where the estimate is badly wrong,
    after which observations are good again.
    """

    start: int
    length: int
    sigma: float
    kind: str = field(default="burst", init=False)

    def apply(
        self, truth: Array, drift: Drift, rng: np.random.Generator, name: str
    ) -> NDArray[np.int64]:
        """Add the burst to ``drift`` (see :meth:`Injector.apply`)."""
        start = check_int(self.start, f"{name}.start", 0)
        length = check_int(self.length, f"{name}.length", 0)
        sel = np.zeros(truth.shape[0], dtype=bool)
        sel[start : start + length] = True
        return _add_iid(truth, drift, rng, sel, check_range(self.sigma, f"{name}.sigma", 0.0))


@dataclass(frozen=True)
class Outliers:
    """Frames replaced by gross outliers.

    A frame is an outlier if selected by ``frames`` and drawn with probability
    ``rate`` (``rate=0`` with explicit ``frames`` is read as "all of those";
    ``frames=None`` with ``rate > 0`` draws among all frames). The outlier is a
    Haar point (``sigma=None``) or ``exp(U*(t), sigma * random_tangent)``.
    Applied after the tangent injectors.
    """

    rate: float = 0.0
    frames: FrameSel = None
    sigma: float | None = None
    kind: str = field(default="outlier", init=False)

    def apply(
        self, truth: Array, drift: Drift, rng: np.random.Generator, name: str
    ) -> NDArray[np.int64]:
        """Add the outliers to ``drift`` (see :meth:`Injector.apply`)."""
        T, n, r = truth.shape
        names = (f"{name}.frames", f"{name}.rate")
        idx = np.flatnonzero(draw_frames(self.frames, self.rate, T, rng, names))
        if self.sigma is None:
            pts = manifold.random_point(n, r, size=idx.size, rng=rng)
        else:
            s = check_range(self.sigma, f"{name}.sigma", 0.0)
            pts = manifold.exp(truth[idx], manifold.random_tangent(truth[idx], rng=rng, scale=s))
        for t, P in zip(idx, pts, strict=True):
            drift.replaced[int(t)] = P
        return idx


@dataclass(frozen=True)
class DroppedFrames:
    """Dropped frames: the update mask of CUT3R is False there.

    Selection as in :class:`Outliers`. A dropped frame's observed state repeats
    the previous observed state (the state is not updated); frame 0 is never
    dropped (there is no previous state), and is ignored if selected.
    """

    rate: float = 0.0
    frames: FrameSel = None
    kind: str = field(default="dropped", init=False)

    def apply(
        self, truth: Array, drift: Drift, rng: np.random.Generator, name: str
    ) -> NDArray[np.int64]:
        """Add the dropped frames to ``drift`` (see :meth:`Injector.apply`)."""
        sel = draw_frames(
            self.frames, self.rate, truth.shape[0], rng, (f"{name}.frames", f"{name}.rate")
        )
        sel[0] = False  # no previous state to hold at frame 0
        drift.dropped |= sel
        return np.flatnonzero(sel)


#: kind string -> built-in injector class (the ``"kind"`` key of a dict spec).
INJECTORS: dict[str, type] = {
    cls.kind: cls
    for cls in (IIDNoise, RandomWalk, BiasDrift, Burst, Outliers, DroppedFrames)
}


def _as_injector(spec: Any, i: int) -> Injector:
    if isinstance(spec, Injector) and not isinstance(spec, type):
        return spec
    if isinstance(spec, Mapping):
        kw = dict(spec)
        kind = choice(kw.pop("kind", None), tuple(INJECTORS), f"drift[{i}].kind")
        cls = INJECTORS[kind]
        allowed = {f.name for f in fields(cls) if f.init}
        extra = set(kw) - allowed
        if extra:
            raise ValueError(
                f"drift[{i}]: unknown fields {sorted(extra)} for kind {kind!r}; "
                f"expected a subset of {sorted(allowed)}"
            )
        try:
            return cls(**kw)
        except TypeError as exc:
            raise ValueError(f"drift[{i}]: {exc}") from None
    raise TypeError(
        f"drift[{i}]: expected an injector ({', '.join(c.__name__ for c in INJECTORS.values())}, "
        f"or an object with a 'kind' and an 'apply' method) or a dict with a 'kind' key, got "
        f"{type(spec).__name__}"
    )


def _params(inj: Any) -> dict:
    """The parameters of an injector or a frame option, as plain values."""
    items = (
        ((f.name, getattr(inj, f.name)) for f in fields(inj))
        if is_dataclass(inj)
        else vars(inj).items()
    )
    out = {}
    for key, v in items:
        if isinstance(v, slice):
            v = (v.start, v.stop, v.step)
        elif isinstance(v, np.ndarray):
            v = v.copy()
        elif isinstance(v, (list, tuple)):
            v = tuple(v)
        out[key] = v
    if hasattr(inj, "kind"):  # a class attribute of a user's (non-dataclass) injector
        out.setdefault("kind", inj.kind)
    return out


# --------------------------------------------------------------------------- containers
@dataclass(frozen=True)
class Event:
    """What one injector did.

    Attributes
    ----------
    kind : str
        ``"iid"``, ``"random_walk"``, ``"bias"``, ``"burst"``, ``"outlier"`` or ``"dropped"``.
    frames : ndarray of int, shape (k,)
        The frames this injector touched, ascending.
    params : dict
        The injector's parameters.
    """

    kind: str
    frames: NDArray[np.int64]
    params: dict


@dataclass(frozen=True)
class Trajectory:
    """A ground-truth path on G(n, r), the observed states, and what was done to them.

    Attributes
    ----------
    scenario : str
        One of :data:`SCENARIOS`.
    truth : ndarray, shape (T, n, r)
        Orthonormal bases of ``U*(t)``.
    observed : ndarray, shape (T, n, r)
        Orthonormal bases: the truth with the drift injected; equal (byte for
        byte) to ``truth`` on frames no injector touched.
    segments : ndarray of int, shape (T,)
        Segment labels (0 for "static" and "smooth"; the segment index for
        "segments"; the lap index for "loop"; the base labels for "sparse").
    corrupted : ndarray of bool, shape (T,)
        True where any injector touched the frame.
    dropped : ndarray of bool, shape (T,)
        True where the frame is dropped (update mask False).
    events : tuple of Event
        One per injector, in the order given.
    params : dict
        The generation parameters.
    """

    scenario: str
    truth: Array
    observed: Array
    segments: NDArray[np.int64]
    corrupted: NDArray[np.bool_]
    dropped: NDArray[np.bool_]
    events: tuple[Event, ...]
    params: dict

    @property
    def T(self) -> int:
        """Number of frames."""
        return int(self.truth.shape[0])

    @property
    def n(self) -> int:
        """Ambient dimension."""
        return int(self.truth.shape[1])

    @property
    def r(self) -> int:
        """Subspace dimension."""
        return int(self.truth.shape[2])

    @property
    def valid(self) -> NDArray[np.bool_]:
        """The update mask, ``~dropped``."""
        return ~self.dropped

    def deviation(self) -> Array:
        """``dist_proj(observed[t], truth[t])`` for every frame, shape (T,)."""
        return manifold.dist_proj(self.observed, self.truth)

    def mask(self, kind: str) -> NDArray[np.bool_]:
        """Frames touched by the injectors of ``kind``, a (T,) bool mask.

        Raises
        ------
        ValueError
            If ``kind`` is not an injector kind.
        """
        kinds = (*INJECTORS, *(ev.kind for ev in self.events if ev.kind not in INJECTORS))
        choice(kind, kinds, "kind")
        out = np.zeros(self.T, dtype=bool)
        for ev in self.events:
            if ev.kind == kind:
                out[ev.frames] = True
        return out


# --------------------------------------------------------------------------- truth paths
def _geodesic_path(U0: Array, H: Array, steps: Array) -> Array:
    """``exp(U0, s H)`` for every ``s`` in ``steps`` (closed form, one batched call)."""
    tH = steps[:, None, None] * H[None]
    return manifold.exp(np.broadcast_to(U0, tH.shape), tH)


def _smooth(n, r, T, rng, speed, curvature) -> Array:
    U0 = manifold.random_point(n, r, rng=rng)
    d = _unit_tangent(U0, rng)
    if curvature == 0.0:
        # Exact geodesic: consecutive frames are exp(U0, t s d) and exp(U0, (t+1) s d), a
        # minimising arc of length s because the spectral norm of s d is <= s <= pi/2.
        return _geodesic_path(U0, d, speed * np.arange(T, dtype=np.float64))
    # Curving path: step along d_t, turn d_t by `curvature` radians per frame inside the
    # plane (d_t, g_t) transported along the path. Each step is exp(U_t, s d_t) with
    # ||d_t||_F = 1, so consecutive frames are still exactly `speed` apart.
    g = _orth_unit(manifold.random_tangent(U0, rng=rng), d)
    out = np.empty((T, n, r))
    U = U0
    c, s = np.cos(curvature), np.sin(curvature)
    for t in range(T):
        out[t] = U
        if t == T - 1:
            break
        U = manifold.exp(U, speed * d)
        d1, g1 = _transport(U, d), _transport(U, g)
        d1 = _unit(d1)
        g1 = _orth_unit(g1, d1)
        if not np.any(g1):
            d = d1  # one-dimensional tangent space (G(2, 1)): nothing to turn towards
            continue
        d, g = _unit(c * d1 + s * g1), _unit(-s * d1 + c * g1)
    return out


def _segments(n, r, T, rng, speed, segment_length, switch_angle):
    out = np.empty((T, n, r))
    labels = np.empty(T, dtype=np.int64)
    prev_end = None
    for k, start in enumerate(range(0, T, segment_length)):
        L = min(segment_length, T - start)
        if prev_end is None or switch_angle is None:
            P = manifold.random_point(n, r, rng=rng)
        else:
            P = manifold.exp(prev_end, switch_angle * _unit_tangent(prev_end, rng))
        d = _unit_tangent(P, rng)
        seg = _geodesic_path(P, d, speed * np.arange(L, dtype=np.float64))
        out[start : start + L] = seg
        labels[start : start + L] = k
        prev_end = seg[-1]
    return out, labels


def _loop(n, r, T, rng, period, radius):
    # A closed curve: U(phi) = exp(U0, radius (cos phi H1 + sin phi H2)), H1 and H2 orthonormal
    # tangents at U0. One lap is computed and tiled, so revisits are exact byte for byte.
    # In G(2, 1) (a one-dimensional tangent space) H2 = 0: the loop goes back and forth.
    U0 = manifold.random_point(n, r, rng=rng)
    H1 = _unit_tangent(U0, rng)
    H2 = _orth_unit(manifold.random_tangent(U0, rng=rng), H1)
    phi = 2.0 * np.pi * np.arange(period) / period
    Hs = radius * (np.cos(phi)[:, None, None] * H1 + np.sin(phi)[:, None, None] * H2)
    lap = manifold.exp(np.broadcast_to(U0, Hs.shape), Hs)
    idx = np.arange(T) % period
    return lap[idx].copy(), (np.arange(T) // period).astype(np.int64)


# --------------------------------------------------------------------------- drift
def _inject(truth: Array, injectors: list[Injector], rng: np.random.Generator):
    """Apply the injectors in list order, each with its own child generator."""
    drift = Drift.none(truth)
    events = []
    for i, inj in enumerate(injectors):
        g = child_generator(rng)  # one child seed per injector, drawn in list order
        idx = inj.apply(truth, drift, g, f"drift[{i}]")
        events.append(Event(inj.kind, np.asarray(idx, dtype=np.int64), _params(inj)))
    observed, corrupted = drift.compose(truth)
    return observed, corrupted, drift.dropped, tuple(events)


# --------------------------------------------------------------------------- public
def make_trajectory(
    scenario: str,
    n: int,
    r: int,
    T: int,
    rng: np.random.Generator | int | None = None,
    *,
    speed: float = 0.02,
    curvature: float = 0.0,
    segment_length: int = 25,
    switch_angle: float | None = None,
    period: int = 50,
    radius: float = 0.5,
    base: str = "smooth",
    stride: int = 20,
    drift: Sequence[Injector | Mapping[str, Any]] = (),
) -> Trajectory:
    """Make a ground-truth path on G(n, r) and inject drift into it.

    Parameters
    ----------
    scenario : {"static", "smooth", "segments", "loop", "sparse"}
        ``"static"``: one subspace for all frames. ``"smooth"``: a path at
        ``speed`` radians per frame, a geodesic (``curvature=0``) or a curve
        whose direction turns by ``curvature`` radians per frame.
        ``"segments"``: a union of subspaces, geodesic pieces of
        ``segment_length`` frames at ``speed``, with switches (a new Haar
        point, or a jump of ``switch_angle`` radians). ``"loop"``: a closed
        curve of ``period`` frames and ``radius`` radians traversed
        repeatedly (exact revisits). ``"sparse"``: the ``base`` scenario made
        with ``(T - 1) * stride + 1`` frames and subsampled with ``stride``.
    n, r : int
        Ambient and subspace dimension, ``1 <= r < n``.
    T : int
        Number of frames, ``T >= 1``.
    rng : numpy.random.Generator, int or None, optional
        Source of randomness. The truth is drawn first, then one child seed
        per injector in list order: the truth does not depend on ``drift``.
    speed : float, optional
        Geodesic distance between consecutive truth frames, in
        ``[0, pi/2]`` ("smooth", "segments"; for "sparse" with those bases
        the sparse frames are ``stride * speed`` apart on a geodesic).
    curvature : float, optional
        Turning rate of the direction, radians per frame, in ``[0, pi]``.
    segment_length : int, optional
        Frames per segment ("segments"), ``>= 1``.
    switch_angle : float or None, optional
        Jump at a switch, in ``[0, pi/2]``; None draws each segment's start
        from the Haar measure.
    period : int, optional
        Frames per lap ("loop"), ``>= 2``; ``truth[t]`` equals
        ``truth[t - period]`` byte for byte.
    radius : float, optional
        Tangent radius of the loop, in ``(0, pi/2]``; every truth frame is
        within geodesic distance ``radius`` of the loop's centre.
    base : str, optional
        Dense scenario subsampled by "sparse" (any scenario but "sparse").
    stride : int, optional
        Subsampling stride of "sparse", ``>= 1``.
    drift : sequence of injectors or dicts, optional
        :class:`IIDNoise`, :class:`RandomWalk`, :class:`BiasDrift`,
        :class:`Burst`, :class:`Outliers`, :class:`DroppedFrames`, or dicts
        ``{"kind": ..., **fields}`` (kinds in :data:`INJECTORS`), composed
        in order.

    Returns
    -------
    Trajectory
        ``truth``, ``observed`` (both ``(T, n, r)``, orthonormal), labels and
        the record of what each injector did.

    Raises
    ------
    ValueError
        On an unknown scenario (the message lists :data:`SCENARIOS`), ``T <
        1``, ``r >= n``, a parameter out of range, or a bad injector spec.
    TypeError
        On a non-integer size or an injector of unknown type.

    Notes
    -----
    Drift is composed in the tangent space of the truth:
    ``observed_t = exp(U*(t), D_t)``, ``D_t`` the sum of the tangent
    injectors' terms (i.i.d., random walk, bias, burst); outliers then replace
    frames; dropped frames then repeat the previous observed state. A frame no
    injector touches has ``observed_t = U*(t)`` exactly. Speeds and revisits:
    ``docs/testbed.md``, Propositions TB1-TB4.

    Examples
    --------
    >>> tr = make_trajectory("smooth", 6, 2, 5, rng=0, speed=0.1,
    ...                      drift=[IIDNoise(sigma=0.01, frames=[3])])
    >>> tr.truth.shape, tr.corrupted.tolist()
    ((5, 6, 2), [False, False, False, True, False])
    >>> from grassmann_ssr.manifold import dist_geodesic
    >>> np.round(dist_geodesic(tr.truth[:-1], tr.truth[1:]), 12)
    array([0.1, 0.1, 0.1, 0.1])
    """
    choice(scenario, SCENARIOS, "scenario")
    n, r = check_dims(n, r)
    T = check_int(T, "T", 1)
    speed = check_range(speed, "speed", 0.0, np.pi / 2)
    curvature = check_range(curvature, "curvature", 0.0, np.pi)
    segment_length = check_int(segment_length, "segment_length", 1)
    if switch_angle is not None:
        switch_angle = check_range(switch_angle, "switch_angle", 0.0, np.pi / 2)
    period = check_int(period, "period", 2)
    radius = check_range(radius, "radius", 0.0, np.pi / 2)
    if radius == 0.0:
        raise ValueError("radius: expected a number in (0, pi/2], got 0.0")
    stride = check_int(stride, "stride", 1)
    choice(base, tuple(sc for sc in SCENARIOS if sc != "sparse"), "base")
    if isinstance(drift, Mapping) or not isinstance(drift, Sequence):
        raise TypeError(
            f"drift: expected a sequence of injectors or dicts, got {type(drift).__name__}"
        )
    injectors = [_as_injector(s, i) for i, s in enumerate(drift)]
    g = as_generator(rng)

    kind = base if scenario == "sparse" else scenario
    T_dense = (T - 1) * stride + 1 if scenario == "sparse" else T
    labels = np.zeros(T_dense, dtype=np.int64)
    if kind == "static":
        U0 = manifold.random_point(n, r, rng=g)
        truth = np.broadcast_to(U0, (T_dense, n, r)).copy()
    elif kind == "smooth":
        truth = _smooth(n, r, T_dense, g, speed, curvature)
    elif kind == "segments":
        truth, labels = _segments(n, r, T_dense, g, speed, segment_length, switch_angle)
    else:  # "loop"
        truth, labels = _loop(n, r, T_dense, g, period, radius)
    if scenario == "sparse":
        truth = truth[::stride].copy()
        labels = labels[::stride].copy()

    observed, corrupted, dropped, events = _inject(truth, injectors, g)
    params = {
        "scenario": scenario,
        "n": n,
        "r": r,
        "T": T,
        "speed": speed,
        "curvature": curvature,
        "segment_length": segment_length,
        "switch_angle": switch_angle,
        "period": period,
        "radius": radius,
        "base": base,
        "stride": stride,
        "drift": [_params(inj) for inj in injectors],
    }
    return Trajectory(scenario, truth, observed, labels, corrupted, dropped, events, params)


# --------------------------------------------------------------------------- frames
@dataclass(frozen=True)
class Occlusion:
    """Occluded tokens on the selected frames.

    A fraction ``fraction`` of the ``m`` tokens (``floor(fraction m)``, chosen
    at random per frame) is ``"missing"`` (zeroed, ``token_mask`` False: the
    model knows they are absent) or ``"replace"``-d by tokens of an occluder,
    a fixed random r-dimensional subspace (``token_mask`` True: the model does
    not know). The second is the harder case of the paper's occlusion.
    """

    frames: FrameSel = None
    fraction: float = 0.5
    mode: str = "missing"


@dataclass(frozen=True)
class LowTexture:
    """Tokens confined to ``span(U*(t)[:, :rank])`` on the selected frames.

    A low-texture view constrains only part of the scene subspace; the other
    ``r - rank`` directions are unobserved and can only be carried by memory.
    """

    frames: FrameSel = None
    rank: int = 1


@dataclass(frozen=True)
class Frames:
    """Token frames for the toy recurrent models.

    Attributes
    ----------
    tokens : ndarray, shape (T, m, n)
        ``F_t = Z_t B_t^T + noise * E_t`` with ``Z_t`` (m, r) and ``E_t``
        (m, n) i.i.d. standard normal and ``B_t`` the source basis.
    valid : ndarray of bool, shape (T,)
        The update mask (False on the trajectory's dropped frames).
    token_mask : ndarray of bool, shape (T, m)
        False for missing (occluded, zeroed) tokens.
    truth : ndarray, shape (T, n, r)
        The ground truth ``U*(t)``.
    occluded, low_texture : ndarray of bool, shape (T,)
        Frames with occlusion / low texture.
    params : dict
        The generation parameters.
    """

    tokens: Array
    valid: NDArray[np.bool_]
    token_mask: NDArray[np.bool_]
    truth: Array
    occluded: NDArray[np.bool_]
    low_texture: NDArray[np.bool_]
    params: dict

    @property
    def T(self) -> int:
        """Number of frames."""
        return int(self.tokens.shape[0])

    @property
    def m(self) -> int:
        """Tokens per frame."""
        return int(self.tokens.shape[1])


def _as_spec(spec: Any, cls: type, name: str):
    if spec is None or isinstance(spec, cls):
        return spec
    if isinstance(spec, Mapping):
        try:
            return cls(**spec)
        except TypeError as exc:
            raise ValueError(f"{name}: {exc}") from None
    raise TypeError(f"{name}: expected {cls.__name__}, a dict or None, got {type(spec).__name__}")


def frames(
    trajectory: Trajectory,
    m: int,
    noise: float,
    rng: np.random.Generator | int | None = None,
    *,
    source: str = "truth",
    occlusion: Occlusion | Mapping[str, Any] | None = None,
    low_texture: LowTexture | Mapping[str, Any] | None = None,
) -> Frames:
    """Draw ``m`` tokens per frame in the span of the trajectory, plus noise.

    Parameters
    ----------
    trajectory : Trajectory
        The path the tokens come from.
    m : int
        Tokens per frame, ``m >= 1``. With ``m < r`` a frame spans only part
        of the r-dimensional subspace: only a model with memory can use such
        frames (``toy_recurrent.run`` rejects them for a model without).
    noise : float
        Standard deviation of the i.i.d. Gaussian noise per token entry,
        ``>= 0``. Each clean token has ``E ||z B^T||^2 = r``, the noise
        ``noise^2 n``.
    rng : numpy.random.Generator, int or None, optional
        Source of randomness. The clean coefficients and the noise are drawn
        first, so the options below do not change them.
    source : {"truth", "observed"}, optional
        Span the tokens come from: the truth (drift must then arise in the
        model), or the observed states (the injectors then reach the model).
    occlusion : Occlusion or dict or None, optional
        Occluded tokens on some frames.
    low_texture : LowTexture or dict or None, optional
        Rank-deficient tokens on some frames.

    Returns
    -------
    Frames
        ``tokens`` of shape ``(T, m, n)`` and the masks.

    Raises
    ------
    ValueError
        If ``m < 1``, ``noise < 0``, ``source`` is unknown, or an option is
        out of range.
    TypeError
        If ``trajectory`` is not a :class:`Trajectory`.

    Examples
    --------
    >>> tr = make_trajectory("static", 5, 2, 3, rng=0)
    >>> fr = frames(tr, m=4, noise=0.0, rng=1)
    >>> fr.tokens.shape
    (3, 4, 5)
    >>> from grassmann_ssr.manifold import orthonormalize, dist_proj
    >>> bool(dist_proj(orthonormalize(fr.tokens[0, :2].T), tr.truth[0]) < 1e-12)
    True
    """
    if not isinstance(trajectory, Trajectory):
        raise TypeError(
            f"trajectory: expected a Trajectory, got {type(trajectory).__name__}"
        )
    T, n, r = trajectory.truth.shape
    m = check_int(m, "m", 1)  # m < r is the model's to accept (memory) or reject
    noise = check_range(noise, "noise", 0.0)
    choice(source, ("truth", "observed"), "source")
    occ = _as_spec(occlusion, Occlusion, "occlusion")
    low = _as_spec(low_texture, LowTexture, "low_texture")
    g = as_generator(rng)
    B = trajectory.truth if source == "truth" else trajectory.observed
    Z = g.standard_normal((T, m, r))
    E = g.standard_normal((T, m, n))
    token_mask = np.ones((T, m), dtype=bool)
    low_sel = np.zeros(T, dtype=bool)
    occ_sel = np.zeros(T, dtype=bool)
    if low is not None:
        rank = check_int(low.rank, "low_texture.rank", 0)
        if rank >= r:
            raise ValueError(f"low_texture.rank: expected 0 <= rank < r={r}, got {rank}")
        low_sel = frame_mask(low.frames, T, "low_texture.frames")
        Z[low_sel, :, rank:] = 0.0
    tokens = np.einsum("tmr,tnr->tmn", Z, B) + noise * E
    if occ is not None:
        fraction = check_range(occ.fraction, "occlusion.fraction", 0.0, 1.0)
        choice(occ.mode, ("missing", "replace"), "occlusion.mode")
        occ_sel = frame_mask(occ.frames, T, "occlusion.frames")
        k = int(np.floor(fraction * m))
        go = child_generator(g)
        occluder = manifold.random_point(n, r, rng=go)
        for t in np.flatnonzero(occ_sel):
            which = go.choice(m, size=k, replace=False)
            if occ.mode == "missing":
                tokens[t, which] = 0.0
                token_mask[t, which] = False
            else:
                tokens[t, which] = go.standard_normal((k, r)) @ occluder.T + (
                    noise * go.standard_normal((k, n))
                )
        if k == 0:
            occ_sel = np.zeros(T, dtype=bool)
    params = {
        "m": m,
        "noise": noise,
        "source": source,
        "occlusion": None if occ is None else _params(occ),
        "low_texture": None if low is None else _params(low),
    }
    return Frames(
        tokens,
        trajectory.valid.copy(),
        token_mask,
        trajectory.truth.copy(),
        occ_sel,
        low_sel,
        params,
    )
