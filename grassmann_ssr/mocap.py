"""Real motion: the NRSfM motion-capture sequences as token frames on G(P, 3).

For P points with centred 3D coordinates ``X_t`` (P, 3) of rank 3, the column
span of ``X_t`` is a point of the Grassmannian G(P, 3): it determines the
shape up to an affine map of 3D space (its *affine shape*, Begelfor and
Werman [3]_). Every orthographic view of the points, centred, is
``W_t = R_t X_t^T`` (2, P) with ``R_t`` the camera's two rows, so its rows lie
in that span (the rank theorem of Tomasi and Kanade [1]_). A stream of views
is therefore a stream of ``m = 2`` tokens of width ``n = P`` in a moving
subspace ``U*(t) = span X_t`` whose truth the 3D markers give; a non-rigid body
makes it move. :func:`load_akhter` reads a sequence of the benchmark of Akhter
et al. [4]_ into the test-bed's :class:`~grassmann_ssr.trajectories.Frames`,
for :class:`~grassmann_ssr.toy_recurrent.ToyFactorization` (sequential
factorization, Morita and Kanade [2]_) and any other model with memory.

The package holds no data and does not look for any: the loader takes a path.
Derivations, the decisions of the loader and the data's provenance are in
``docs/real_motion.md`` (Propositions RM1-RM3).

References
----------
.. [1] C. Tomasi, T. Kanade, "Shape and Motion from Image Streams under
   Orthography: a Factorization Method", International Journal of Computer
   Vision 9(2), 137-154, 1992. :doi:`10.1007/BF00129684`
.. [2] T. Morita, T. Kanade, "A Sequential Factorization Method for
   Recovering Shape and Motion from Image Streams", IEEE TPAMI 19(8),
   858-867, 1997.
.. [3] E. Begelfor, M. Werman, "Affine Invariance Revisited", CVPR 2006,
   vol. 2, 2087-2094.
.. [4] I. Akhter, Y. Sheikh, S. Khan, T. Kanade, "Trajectory Space: A Dual
   Representation for Nonrigid Structure from Motion", IEEE TPAMI 33(7),
   1442-1456, 2011.
"""

from __future__ import annotations

import hashlib
import io
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import manifold
from ._validation import (
    FrameSel,
    as_generator,
    check_int,
    check_open_range,
    check_positive,
    check_range,
    child_generator,
    draw_frames,
)
from .trajectories import Frames

__all__ = ["MocapDataError", "frames_from_arrays", "load_akhter", "turntable"]

Array = NDArray[np.float64]

#: Rank of a 3D shape: the dimension of the affine shape's subspace.
RANK = 3


class MocapDataError(ValueError):
    """A sequence that cannot be read as the benchmark's ``S`` and ``W``.

    Attributes
    ----------
    path : str or None
        The file (None for arrays given to :func:`frames_from_arrays`).
    variable : str or None
        The variable at fault (None when the file itself cannot be read).
    message : str
        What was expected and what came, without the file and variable.
    """

    def __init__(self, path: str | None, variable: str | None, message: str) -> None:
        self.path = path
        self.variable = variable
        self.message = message
        where = ": ".join(x for x in (path, variable) if x is not None)
        super().__init__(f"{where}: {message}" if where else message)


# --------------------------------------------------------------------------- checks
def _matrix(value: Any, var: str, rows: str) -> Array:
    """A finite real 2-D matrix as a new float64 array, or MocapDataError naming ``var``."""
    a = np.asarray(value)
    if a.dtype.kind not in "fiu" or a.ndim != 2 or a.size == 0:
        got = f"dtype {a.dtype}, shape {a.shape}"
        raise MocapDataError(None, var, f"expected a non-empty real {rows} x P matrix, got {got}")
    # A C-ordered copy: MATLAB files load Fortran-ordered, and the reductions below must give
    # the same bytes whether the arrays came from a file or from memory.
    a = np.array(a, dtype=np.float64, order="C")
    bad = ~np.isfinite(a)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise MocapDataError(
            None, var, f"expected finite entries, got {int(bad.sum())} NaN or Inf (first at "
            f"row {r}, column {c})"
        )
    return a


def _check_pair(S: Array, W: Array) -> tuple[int, int]:
    """(F, P) of a consistent pair ``S`` (3F, P), ``W`` (2F, P)."""
    if S.shape[0] % 3:
        raise MocapDataError(None, "S", f"expected 3F rows (x, y, z per frame), got {S.shape}")
    if W.shape[0] % 2:
        raise MocapDataError(None, "W", f"expected 2F rows (two per view), got {W.shape}")
    F, P = S.shape[0] // 3, S.shape[1]
    if W.shape != (2 * F, P):
        raise MocapDataError(
            None, "W", f"expected shape (2F, P) = ({2 * F}, {P}) to match S of shape "
            f"{S.shape}, got {W.shape}"
        )
    if P <= RANK:
        raise MocapDataError(
            None, "S", f"expected P > {RANK} points (the shape must be a point of G(P, 3)), "
            f"got P = {P}"
        )
    return F, P


def _truth(X: Array, rank_rtol: float) -> Array:
    """Orthonormal bases (F, P, 3) of the spans of the centred shapes X (F, P, 3)."""
    s = np.linalg.svd(X, compute_uv=False)  # (F, 3), descending
    low = s[:, -1] <= rank_rtol * s[:, 0]
    if low.any():
        t = int(np.flatnonzero(low)[0])
        ratio = s[t, -1] / s[t, 0] if s[t, 0] > 0 else 0.0
        raise MocapDataError(
            None, "S", f"expected centred shapes of rank 3 (sigma_3 / sigma_1 > "
            f"{rank_rtol:g}), got {int(low.sum())} frame(s) of lower rank, the first frame "
            f"{t} with sigma_3 / sigma_1 = {ratio:.3g}"
        )
    # Gram-Schmidt of the x, y, z columns (QR with diag R > 0): a basis that moves
    # continuously with the markers, and well defined at sigma_3 / sigma_1 > rank_rtol.
    return manifold.orthonormalize(X)


def _plain(sel: FrameSel) -> Any:
    """A frame selector as a plain value for ``params`` (no shared mutable array)."""
    if isinstance(sel, slice):
        return (sel.start, sel.stop, sel.step)
    return None if sel is None else np.array(sel, copy=True)


def _random_view(P: int, rms: float, rng: np.random.Generator) -> Array:
    """An orthographic view (2, P) of a random centred Gaussian shape, of RMS ``rms``."""
    Z = rng.standard_normal((P, RANK))
    Z -= Z.mean(axis=0)
    # A Haar orthogonal matrix (a rotation up to reflection; a view does not care).
    Q = manifold.random_point(RANK, RANK, rng=rng)
    V = Q[:2] @ Z.T
    return V * (rms / np.sqrt(np.mean(V * V)))


# --------------------------------------------------------------------------- public
def frames_from_arrays(
    S: ArrayLike,
    W: ArrayLike,
    *,
    name: str = "arrays",
    scale: float | None = None,
    noise: float = 0.0,
    drop_rate: float = 0.0,
    drop_frames: FrameSel = None,
    outlier_rate: float = 0.0,
    outlier_frames: FrameSel = None,
    rng: np.random.Generator | int | None = None,
    rank_rtol: float = 1e-8,
) -> Frames:
    """Token frames of a sequence given as the benchmark's arrays ``S`` and ``W``.

    Parameters
    ----------
    S : array_like, shape (3F, P)
        3D points; rows ``3t, 3t + 1, 3t + 2`` are frame t's x, y, z.
    W : array_like, shape (2F, P)
        Orthographic views; rows ``2t, 2t + 1`` are frame t's two image rows.
    name : str, optional
        The sequence's name, recorded in ``params``.
    scale : float or None, optional
        The factor the data were divided by, ``> 0`` (recorded only).
    noise : float, optional
        Observation noise relative to the data: i.i.d. Gaussian of standard
        deviation ``sigma = noise * rms`` per view entry, ``rms`` the RMS of
        the centred ``W``; ``>= 0``.
    drop_rate, drop_frames : optional
        Dropped frames (``valid`` False): a frame selected by
        ``drop_frames`` (None: all) is dropped with probability
        ``drop_rate``; ``drop_rate = 0`` with explicit frames drops all of
        them (the rule of :class:`~grassmann_ssr.trajectories.DroppedFrames`).
        Frame 0 is never dropped.
    outlier_rate, outlier_frames : optional
        Outlier frames, selected by the same rule (frame 0 included): their
        two tokens are replaced by an orthographic view of a random centred
        Gaussian shape, scaled to ``rms``, before the noise is added. The
        truth is not changed.
    rng : numpy.random.Generator, int or None, optional
        Source of the noise (drawn first, so the other options do not change
        it), then one child generator for the dropped frames and one for the
        outliers.
    rank_rtol : float, optional
        A frame whose centred shape has ``sigma_3 <= rank_rtol * sigma_1`` is
        rank deficient (an error). In (0, 1).

    Returns
    -------
    Frames
        ``tokens`` (F, 2, P): the centred views plus noise, centred again (a
        reconstructor centres the points it measures); ``truth`` (F, P, 3):
        orthonormal bases of the centred shapes' column spans;
        ``valid`` (F,); ``token_mask`` (F, 2) all True; ``occluded`` and
        ``low_texture`` all False; ``params`` (Notes).

    Raises
    ------
    MocapDataError
        (a ValueError) naming the variable: a non-numeric, empty or
        non-finite matrix, row counts that are not 3F and 2F, ``S`` and ``W``
        that disagree in F or P, ``P <= 3``, a rank-deficient frame.
    ValueError, TypeError
        An option out of range (named as the argument).

    Notes
    -----
    ``X_t`` is ``S[3t:3t + 3].T`` (P, 3), centred over the points whether or
    not the data already are (the benchmark's are); the views are centred
    likewise. ``params`` holds ``name``, ``P``, ``F``, ``m`` (2), ``r`` (3),
    ``scale``, ``rms``, ``noise``, ``sigma``, the options as given,
    ``dropped`` and ``outliers`` (the frame indices drawn), ``centroid_max``
    (the largest centroid coordinate of S and W before centring) and
    ``view_residual``: ``max_t ||W_t - W_t U U^T||_F / ||W_t||_F`` of the
    clean centred views against the truth, which is rounding when ``W`` is an
    orthographic projection of ``S`` (docs/real_motion.md, RM2, RM3), and
    ``shape_factors`` (F, 3, 3): the centred shapes in their bases,
    ``X_t = truth[t] @ shape_factors[t]`` (what a 3D error of an estimated
    span needs beyond the span itself).

    Examples
    --------
    >>> S, W, _ = turntable(6, 4, rng=0)
    >>> fr = frames_from_arrays(S, W, name="toy")
    >>> fr.tokens.shape, fr.truth.shape, fr.params["name"]
    ((4, 2, 6), (4, 6, 3), 'toy')
    >>> bool(fr.params["view_residual"] < 1e-14)
    True
    """
    noise = check_range(noise, "noise", 0.0)
    rank_rtol = check_open_range(rank_rtol, "rank_rtol", 0.0, 1.0)
    if not isinstance(name, str):
        raise TypeError(f"name: expected a str, got {type(name).__name__}")
    if scale is not None:
        # > 0, as load_akhter requires of a file's scale: the data were divided by it.
        scale = check_positive(scale, "scale", allow_zero=False)
    g = as_generator(rng)
    # Everything about the data is checked before anything is drawn or built.
    S64 = _matrix(S, "S", "3F")
    W64 = _matrix(W, "W", "2F")
    F, P = _check_pair(S64, W64)
    X = S64.reshape(F, RANK, P).transpose(0, 2, 1)  # (F, P, 3): X_t = S[3t:3t+3].T
    V = W64.reshape(F, 2, P)
    centroid_S = float(np.abs(X.mean(axis=1)).max())
    centroid_W = float(np.abs(V.mean(axis=2)).max())
    X = X - X.mean(axis=1, keepdims=True)
    V = V - V.mean(axis=2, keepdims=True)
    truth = _truth(X, rank_rtol)

    # Residual of the clean views off the truth: ||V_t (I - U U^T)||_F / ||V_t||_F.
    res = V - np.einsum("tmp,tpr,tqr->tmq", V, truth, truth)
    nV = np.linalg.norm(V, axis=(1, 2))
    view_residual = float(
        np.max(np.where(nV > 0, np.linalg.norm(res, axis=(1, 2)) / np.where(nV > 0, nV, 1), 0))
    )
    rms = float(np.sqrt(np.mean(V * V)))
    sigma = noise * rms

    E = g.standard_normal((F, 2, P))  # first: the options below do not change the noise
    g_drop, g_out = child_generator(g), child_generator(g)
    dropped = draw_frames(drop_frames, drop_rate, F, g_drop, ("drop_frames", "drop_rate"))
    dropped[0] = False  # frame 0 starts the stream (as trajectories.DroppedFrames)
    outliers = draw_frames(
        outlier_frames, outlier_rate, F, g_out, ("outlier_frames", "outlier_rate")
    )
    tokens = V.copy()
    for t in np.flatnonzero(outliers):
        tokens[t] = _random_view(P, rms, g_out)
    tokens += sigma * E
    tokens -= tokens.mean(axis=2, keepdims=True)
    params = {
        "name": name,
        "P": P,
        "F": F,
        "m": 2,
        "r": RANK,
        "scale": scale,
        "rms": rms,
        "noise": noise,
        "sigma": sigma,
        "drop_rate": float(drop_rate),
        "drop_frames": _plain(drop_frames),
        "outlier_rate": float(outlier_rate),
        "outlier_frames": _plain(outlier_frames),
        "outlier_model": "orthographic view of a random centred Gaussian shape, RMS rms",
        "dropped": np.flatnonzero(dropped),
        "outliers": np.flatnonzero(outliers),
        "centroid_max": {"S": centroid_S, "W": centroid_W},
        "view_residual": view_residual,
        "rank_rtol": rank_rtol,
        # X_t = truth_t @ shape_factors[t]: the centred shapes themselves, kept as the
        # 3 x 3 coordinates of each in its basis (the shape error needs them).
        "shape_factors": np.einsum("tpr,tpq->trq", truth, X),
    }
    zeros = np.zeros(F, dtype=bool)
    return Frames(tokens, ~dropped, np.ones((F, 2), dtype=bool), truth, zeros, zeros.copy(),
                  params)


def _read_mat(raw: bytes, where: str) -> dict[str, Any]:
    """The variables of a MATLAB file's bytes, or MocapDataError naming the file."""
    from scipy.io import loadmat  # only the loader needs scipy.io

    try:
        return loadmat(io.BytesIO(raw))
    except NotImplementedError as exc:  # scipy's answer to a v7.3 (HDF5) file
        raise MocapDataError(
            where, None, "expected a MATLAB v4-v7 file, got one scipy.io.loadmat cannot read "
            f"({exc}); re-save it in MATLAB with save(..., '-v7')"
        ) from exc
    except Exception as exc:  # scipy raises IndexError, OSError, MatReadError... on bad bytes
        raise MocapDataError(
            where, None, f"expected a MATLAB file, got one scipy.io.loadmat cannot read "
            f"({type(exc).__name__}: {exc})"
        ) from exc


def _optional_name(value: Any) -> str | None:
    """The ``filename`` variable as a str, if it is one."""
    a = np.asarray(value)
    if a.dtype.kind == "U" and a.size == 1 and str(a.reshape(-1)[0]).strip():
        return str(a.reshape(-1)[0]).strip()
    return None


def load_akhter(
    path: str | Path,
    *,
    noise: float = 0.0,
    drop_rate: float = 0.0,
    drop_frames: FrameSel = None,
    outlier_rate: float = 0.0,
    outlier_frames: FrameSel = None,
    rng: np.random.Generator | int | None = None,
    rank_rtol: float = 1e-8,
) -> Frames:
    """Read a sequence of the NRSfM benchmark of Akhter et al. into token frames.

    Parameters
    ----------
    path : str or pathlib.Path
        A MATLAB file with ``S`` (3F, P) and ``W`` (2F, P); ``scale``,
        ``filename`` and ``Rs`` are read if present (``Rs`` is not required:
        other sequences of the benchmark have none). Any P and F.
    noise, drop_rate, drop_frames, outlier_rate, outlier_frames, rng, rank_rtol
        As in :func:`frames_from_arrays`.

    Returns
    -------
    Frames
        As :func:`frames_from_arrays`; ``params`` also holds ``path``,
        ``sha256`` (of the file's bytes) and ``has_Rs``, and ``name`` is the
        file's ``filename`` variable (else the file's stem).

    Raises
    ------
    FileNotFoundError
        If ``path`` is not a file.
    MocapDataError
        (a ValueError) naming the file and, where one is at fault, the
        variable: an unreadable file, ``S`` or ``W`` missing, a bad ``scale``,
        and every error of :func:`frames_from_arrays`. Nothing is returned in
        part.

    Notes
    -----
    docs/real_motion.md states what each option models and why (Proposition
    RM3); the shared copies of ``drink.mat`` and ``pickup.mat`` are described
    there with their checksums.

    Examples
    --------
    >>> import tempfile, scipy.io
    >>> S, W, Rs = turntable(8, 5, rng=0)
    >>> with tempfile.TemporaryDirectory() as d:
    ...     scipy.io.savemat(f"{d}/spin.mat", {"S": S, "W": W, "Rs": Rs})
    ...     fr = load_akhter(f"{d}/spin.mat", noise=0.01, rng=1)
    >>> fr.params["name"], fr.params["P"], fr.params["F"], fr.params["has_Rs"]
    ('spin', 8, 5, True)
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"path: expected an existing MATLAB file, got {str(p)!r}")
    where = str(p)
    raw = p.read_bytes()  # read once: parsed and hashed from the same bytes
    data = _read_mat(raw, where)
    for var, what in (("S", "the 3F x P ground-truth points"), ("W", "the 2F x P views")):
        if var not in data:
            found = sorted(k for k in data if not k.startswith("__"))
            raise MocapDataError(
                where, var, f"expected a variable {var!r} ({what}), got a file with {found}"
            )
    scale = None
    if "scale" in data:
        a = np.asarray(data["scale"])
        ok = a.dtype.kind in "fiu" and a.size == 1 and np.isfinite(a).all() and a.item() > 0
        if not ok:
            raise MocapDataError(
                where, "scale", f"expected one finite number > 0, got dtype {a.dtype}, "
                f"shape {a.shape}"
            )
        scale = float(a.item())
    name = _optional_name(data.get("filename", "")) or p.stem
    try:
        fr = frames_from_arrays(
            data["S"], data["W"], name=name, scale=scale, noise=noise, drop_rate=drop_rate,
            drop_frames=drop_frames, outlier_rate=outlier_rate, outlier_frames=outlier_frames,
            rng=rng, rank_rtol=rank_rtol,
        )
    except MocapDataError as exc:  # the same error, now naming the file
        raise MocapDataError(where, exc.variable, exc.message) from None
    fr.params.update(path=where, sha256=hashlib.sha256(raw).hexdigest(), has_Rs="Rs" in data)
    return fr


def turntable(
    P: int,
    F: int,
    *,
    step: float = 5 * np.pi / 180,
    tilt: float = 20 * np.pi / 180,
    rng: np.random.Generator | int | None = None,
) -> tuple[Array, Array, Array]:
    """A rigid random shape seen by an orthographic camera that turns around it.

    The rigid control of the benchmark: the same arrays ``S``, ``W``, ``Rs``,
    with ``W_t = Rs_t S_t`` exactly and a shape that does not move, so
    ``U*(t)`` is constant and only the camera turns.

    Parameters
    ----------
    P, F : int
        Points (``P > 3``) and frames (``>= 1``).
    step : float, optional
        Camera turn per frame about the vertical axis, radians (the
        benchmark's 5 degrees by default); in [0, pi].
    tilt : float, optional
        Elevation of the camera, radians, in [0, pi/2).
    rng : numpy.random.Generator, int or None, optional
        Source of the shape (i.i.d. standard normal, centred).

    Returns
    -------
    S : ndarray, shape (3F, P)
    W : ndarray, shape (2F, P)
    Rs : ndarray, shape (2F, 3)
        The camera's two rows per frame (orthonormal).

    Raises
    ------
    ValueError, TypeError
        A size or angle out of range.

    Examples
    --------
    >>> S, W, Rs = turntable(5, 3, rng=0)
    >>> S.shape, W.shape, Rs.shape
    ((9, 5), (6, 5), (6, 3))
    >>> bool(np.allclose(W[2:4], Rs[2:4] @ S[3:6]))
    True
    """
    P = check_int(P, "P", RANK + 1)
    F = check_int(F, "F", 1)
    step = check_range(step, "step", 0.0, np.pi)
    tilt = check_range(tilt, "tilt", 0.0, np.pi / 2)
    if tilt == np.pi / 2:
        raise ValueError("tilt: expected a number in [0, pi/2), got pi/2")
    X = as_generator(rng).standard_normal((P, RANK))
    X -= X.mean(axis=0)
    ct, st = np.cos(tilt), np.sin(tilt)
    Rs = np.empty((2 * F, RANK))
    for t in range(F):
        c, s = np.cos(step * t), np.sin(step * t)
        # Image x: the horizontal direction of a camera at azimuth step*t; image y: the
        # vertical direction tilted by `tilt` (both orthogonal to the viewing direction).
        Rs[2 * t] = (c, 0.0, -s)
        Rs[2 * t + 1] = (-st * s, ct, -st * c)
    S = np.tile(X.T, (F, 1))
    W = np.concatenate([Rs[2 * t : 2 * t + 2] @ X.T for t in range(F)])
    return S, W, Rs
