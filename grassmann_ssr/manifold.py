"""Grassmann geometry on orthonormal bases.

A point of the Grassmann manifold :math:`G(n, r)` (the set of r-dimensional
linear subspaces of :math:`R^n`) is represented by an ``(n, r)`` array with
orthonormal columns; ``U`` and ``U @ Q`` (``Q`` orthogonal) are the same point.
Every function accepts stacks ``(..., n, r)`` and broadcasts over the leading
axes. Inputs of any real floating or integer dtype are accepted; all
computations and results are in float64 (the reference precision).

The derivations, with numbered propositions (G1, G2, ...), are in
``docs/grassmann.md``. This module imports nothing from the rest of the
package but its private argument checks.

References
----------
.. [1] A. Edelman, T. A. Arias, S. T. Smith, "The geometry of algorithms with
   orthogonality constraints", SIAM J. Matrix Anal. Appl. 20(2), 303-353,
   1998. :doi:`10.1137/S0895479895290954`
.. [2] A. V. Knyazev, M. E. Argentati, "Principal angles between subspaces in
   an A-based scalar product: algorithms and perturbation estimates",
   SIAM J. Sci. Comput. 23(6), 2008-2040, 2002.
   :doi:`10.1137/S1064827500377332`
.. [3] A. Bjorck, G. H. Golub, "Numerical methods for computing angles between
   linear subspaces", Math. Comp. 27(123), 579-594, 1973.
   :doi:`10.1090/S0025-5718-1973-0348991-3`
.. [4] T. Bendokat, R. Zimmermann, P.-A. Absil, "A Grassmann manifold
   handbook: basic geometry and computational aspects", Adv. Comput. Math.
   50, 6, 2024. :doi:`10.1007/s10444-023-10090-8`
.. [5] J. Hamm, D. D. Lee, "Grassmann discriminant analysis: a unifying view on
   subspace-based learning", ICML 2008. :doi:`10.1145/1390156.1390204`
"""

from __future__ import annotations

import functools
import math
import warnings
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg.blas import dgemm as _blas_dgemm

from ._lapack import householder_q, singular_values, svd_thin
from ._validation import as_generator, check_dims, check_int, check_positive, choice, eye

__all__ = [
    "METRICS",
    "ConvergenceWarning",
    "KarcherInfo",
    "MeanInfo",
    "NonUniqueMeanWarning",
    "align",
    "check_basis",
    "dist",
    "dist_geodesic",
    "dist_proj",
    "exp",
    "geodesic",
    "karcher_mean",
    "log",
    "mean_proj",
    "orthonormalize",
    "principal_angles",
    "project_tangent",
    "projection_kernel",
    "projector",
    "random_point",
    "random_tangent",
    "transport",
]

Array = NDArray[np.float64]

# The float64 unit roundoff times 2 (numpy's ``eps``), used by the rank tests.
_EPS = float(np.finfo(np.float64).eps)

#: Names accepted by :func:`dist` (Edelman, Arias and Smith 1998, sec. 4.3).
METRICS = (
    "geodesic",
    "projection",
    "projection_2",
    "chordal",
    "chordal_2",
    "fubini_study",
    "binet_cauchy",
)


class NonUniqueMeanWarning(RuntimeWarning):
    """The r-th and (r+1)-th eigenvalues of the weighted projector sum tie.

    The extrinsic mean is then not unique: any r-dimensional subspace of the
    tied eigenspace (plus the strictly dominant directions) is a minimiser.
    """


class ConvergenceWarning(RuntimeWarning):
    """An iterative method stopped at its iteration cap before converging."""


class MeanInfo(NamedTuple):
    """Diagnostics of :func:`mean_proj`.

    Attributes
    ----------
    eigenvalues : ndarray, shape (..., r + 1)
        The r + 1 largest eigenvalues of ``sum_i w_i U_i U_i^T`` (weights
        normalised to sum 1), descending; the (r+1)-th is 0 where the stacked
        matrix has fewer than r + 1 columns or ``n == r``.
    gap : ndarray, shape (...)
        ``(lambda_r - lambda_(r+1)) / lambda_1``; 1 where ``n == r``.
    unique : ndarray of bool, shape (...)
        ``gap > tie_rtol``.
    """

    eigenvalues: Array
    gap: Array
    unique: NDArray[np.bool_]


class KarcherInfo(NamedTuple):
    """Diagnostics of :func:`karcher_mean`.

    Attributes
    ----------
    converged : ndarray of bool, shape (...)
        Whether ``||grad||_F <= tol`` was reached.
    iterations : ndarray of int, shape (...)
        Iterations taken by each problem of the stack.
    grad_norm : ndarray, shape (...)
        Final Riemannian gradient norm ``||sum_i w_i log(X, U_i)||_F``.
    """

    converged: NDArray[np.bool_]
    iterations: NDArray[np.int64]
    grad_norm: Array


# ---------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------


def _as_matrix_stack(A: ArrayLike, name: str, check_finite: bool = True) -> Array:
    """Return ``A`` as a float64 stack ``(..., n, r)``, validated but not copied needlessly."""
    arr = np.asarray(A)
    if arr.dtype.kind not in "fiub":
        raise TypeError(f"{name}: expected a real numeric array, got dtype {arr.dtype}")
    if arr.ndim < 2:
        raise ValueError(
            f"{name}: expected shape (..., n, r) with n >= r >= 1, got {arr.shape}"
        )
    n, r = arr.shape[-2:]
    if r < 1 or n < r:
        raise ValueError(
            f"{name}: expected shape (..., n, r) with n >= r >= 1, got {arr.shape}"
        )
    arr = arr.astype(np.float64, copy=False)
    if check_finite and not np.isfinite(arr).all():
        raise ValueError(f"{name}: expected finite entries, got NaN or Inf")
    return arr


@functools.lru_cache(maxsize=8)
def _default_atol(dtype: np.dtype) -> float:
    """``sqrt(eps)`` of a float dtype: :func:`check_basis`'s default tolerance."""
    return float(np.sqrt(np.finfo(dtype).eps))


def check_basis(U: ArrayLike, name: str = "U", atol: float | None = None) -> Array:
    """Validate a stack of orthonormal bases and return it as float64.

    Parameters
    ----------
    U : array_like, shape (..., n, r)
        Candidate bases, ``n >= r >= 1``.
    name : str, optional
        Argument name used in error messages.
    atol : float, optional
        Tolerance on ``max |U^T U - I|``. Default ``sqrt(eps)`` of the input
        dtype (1.5e-8 for float64, 3.5e-4 for float32): loose enough for
        bases computed in that precision, tight enough to reject a general
        matrix.

    Returns
    -------
    ndarray, shape (..., n, r)
        ``U`` as float64 (the same object when it already is float64).

    Raises
    ------
    TypeError
        If ``U`` is not real numeric.
    ValueError
        If ``U`` has fewer than 2 dimensions, ``n < r``, non-finite entries,
        or columns that are not orthonormal within ``atol``.

    Examples
    --------
    >>> import numpy as np
    >>> check_basis(np.eye(3)[:, :2]).shape
    (3, 2)
    >>> check_basis(2 * np.eye(3)[:, :2])
    Traceback (most recent call last):
    ...
    ValueError: U: expected orthonormal columns (max |U^T U - I| <= 1.5e-08),
    got 3; manifold.orthonormalize gives an orthonormal basis of the same span
    """
    raw = np.asarray(U)
    if atol is None:
        dt = raw.dtype if raw.dtype.kind == "f" else np.dtype(np.float64)
        atol = _default_atol(dt)
    arr = _as_matrix_stack(raw, name, check_finite=False)
    # One pass over U (its Gram matrix) decides everything: a NaN or Inf entry of
    # U reaches its column's diagonal entry of U^T U, so max |U^T U - I| is then
    # not finite; only in that case is U itself scanned, to choose the message.
    dev = _gram(arr)
    dev -= eye(arr.shape[-1])
    np.abs(dev, out=dev)
    worst = float(dev.max()) if dev.size else 0.0
    if not math.isfinite(worst):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}: expected finite entries, got NaN or Inf")
        raise ValueError(
            f"{name}: expected orthonormal columns (max |U^T U - I| <= {atol:.2g}), "
            "got entries whose squares overflow"
        )
    if worst > atol:
        raise ValueError(
            f"{name}: expected orthonormal columns (max |U^T U - I| <= {atol:.2g}), "
            f"got {worst:.3g}; manifold.orthonormalize gives an orthonormal basis of "
            "the same span"
        )
    return arr


def _gram(A: Array) -> Array:
    """``A^T A`` (..., r, r) for the orthonormality check, by the fastest exact route.

    NumPy computes ``A.T @ A`` of one matrix with BLAS ``syrk``, which for a
    tall, narrow matrix (n >> r) takes about twice as long as a ``gemm`` of
    the same size (measured in benchmarks/bench_manifold.py). The check is
    the main cost of a distance between two validated bases, so a single
    C-contiguous float64 matrix goes to ``dgemm`` on its Fortran-ordered
    transpose (no copy); the result differs from ``syrk``'s only by the
    order of rounding, far below the tolerance it is compared with.
    """
    if A.ndim == 2 and A.dtype == np.float64 and A.flags.c_contiguous and A.size:
        At = A.T  # F-contiguous: passed to BLAS without a copy
        return _blas_dgemm(1.0, At, At, trans_b=True)
    with np.errstate(over="ignore", invalid="ignore"):
        return _mT(A) @ A


def _check_same_n(U1: Array, U2: Array, name1: str, name2: str) -> None:
    if U1.shape[-2] != U2.shape[-2]:
        raise ValueError(
            f"{name1}, {name2}: expected the same ambient dimension n, got "
            f"{U1.shape[-2]} and {U2.shape[-2]} (shapes {U1.shape} and {U2.shape})"
        )
    try:
        np.broadcast_shapes(U1.shape[:-2], U2.shape[:-2])
    except ValueError:
        raise ValueError(
            f"{name1}, {name2}: expected leading (stack) axes that broadcast, got "
            f"shapes {U1.shape} and {U2.shape}"
        ) from None


def _check_same_r(U1: Array, U2: Array, name1: str, name2: str) -> None:
    if U1.shape[-1] != U2.shape[-1]:
        raise ValueError(
            f"{name1}, {name2}: expected equal ranks r, got {U1.shape[-1]} and {U2.shape[-1]}"
        )


if hasattr(np.ndarray, "mT"):  # numpy >= 2: the same view as swapaxes, a cheaper call

    def _mT(A: Array) -> Array:
        return A.mT

else:  # pragma: no cover - numpy 1.x

    def _mT(A: Array) -> Array:
        return np.swapaxes(A, -1, -2)


def _thin_svd(A: Array) -> tuple[Array, Array, Array]:
    """``numpy.linalg.svd(A, full_matrices=False)``; LAPACK directly for one matrix."""
    return svd_thin(A) if A.ndim == 2 else np.linalg.svd(A, full_matrices=False)


def _singular_values(A: Array) -> Array:
    """``numpy.linalg.svd(A, compute_uv=False)``; LAPACK directly for one matrix."""
    return singular_values(A) if A.ndim == 2 else np.linalg.svd(A, compute_uv=False)


# ---------------------------------------------------------------------------
# representation
# ---------------------------------------------------------------------------


def orthonormalize(A: ArrayLike) -> Array:
    """Orthonormal basis of the column span of ``A``, with a deterministic sign.

    Parameters
    ----------
    A : array_like, shape (..., n, r)
        Full-column-rank matrices, ``n >= r >= 1``.

    Returns
    -------
    Q : ndarray, shape (..., n, r)
        The Q factor of the thin QR decomposition ``A = Q R`` normalised so
        that ``diag(R) > 0``, which makes ``Q`` a function of ``A`` (the
        Gram-Schmidt basis).

    Raises
    ------
    ValueError
        If ``A`` has the wrong shape, non-finite entries, or numerical rank
        below ``r`` (``min |R_ii| <= n * eps * max |R_ii|``).

    Examples
    --------
    >>> import numpy as np
    >>> Q = orthonormalize(np.array([[2.0, 1.0], [0.0, 1.0], [0.0, 0.0]]))
    >>> np.round(Q, 12) + 0.0
    array([[1., 0.],
           [0., 1.],
           [0., 0.]])
    """
    arr = _as_matrix_stack(A, "A")
    # Rank test relative to the largest pivot: Householder QR is backward
    # stable, so a pivot below n * eps * max|R_ii| is indistinguishable from 0.
    if arr.ndim == 2:
        # One matrix (the toy models' case, several times per step): LAPACK directly,
        # the same drivers as numpy.linalg.qr without its per-call overhead, and the
        # r pivots tested as Python floats (a NaN fails every comparison, so it fails).
        Qf, signed = householder_q(arr)
        pivots = [abs(x) for x in signed]
        floor = arr.shape[0] * _EPS * max(pivots)
        full_rank = all(p > floor for p in pivots) and max(pivots) > 0
    else:
        Q, R = np.linalg.qr(arr)
        d = np.diagonal(R, axis1=-2, axis2=-1)
        absd = np.abs(d)
        scale = absd.max(axis=-1, keepdims=True)
        full_rank = (absd > arr.shape[-2] * _EPS * scale).all() and scale.all()
    if not full_rank:
        raise ValueError(
            f"A: expected full column rank {arr.shape[-1]}, got numerically "
            "rank-deficient columns"
        )
    # The pivots are nonzero here, so copysign is the sign of each (a -0.0 pivot failed).
    if arr.ndim == 2:
        # The signs applied while LAPACK's Fortran-ordered Q is copied to C order: the
        # same products as scaling numpy's C-ordered Q.
        return np.multiply(Qf, [math.copysign(1.0, x) for x in signed], order="C")
    Q *= np.copysign(1.0, d)[..., None, :]  # the factorization's own array: in place
    return Q


def projector(U: ArrayLike) -> Array:
    """Orthogonal projector ``U U^T`` onto the span of ``U``.

    Parameters
    ----------
    U : array_like, shape (..., n, r)
        Orthonormal bases.

    Returns
    -------
    ndarray, shape (..., n, n)
        ``U @ U^T``; this forms an n x n matrix, so the rest of the module
        never calls it.

    Examples
    --------
    >>> import numpy as np
    >>> projector(np.eye(2)[:, :1])
    array([[1., 0.],
           [0., 0.]])
    """
    Ub = check_basis(U, "U")
    return Ub @ _mT(Ub)


def align(X: ArrayLike, target: ArrayLike) -> Array:
    """``X Q``, Q orthogonal, closest to ``target`` in Frobenius norm (orthogonal Procrustes).

    Parameters
    ----------
    X : array_like, shape (..., n, r)
        Matrices to rotate from the right, ``n >= r >= 1`` (any rank; an
        orthonormal basis gives the basis of ``span X`` closest to
        ``target``).
    target : array_like, shape (..., n, r)
        The matrices to approach; the same shape as ``X``.

    Returns
    -------
    ndarray, shape (..., n, r)
        ``X @ (u @ vt)`` with ``X^T target = u s vt`` (the SVD): ``X Q`` has
        the same column span and the same ``X X^T`` as ``X``. For a target
        that spans nearly the same subspace this is the representative that
        moves least. Where ``X^T target`` is singular (at the cut locus, or
        for a rank-deficient ``X``) Q on its null directions is the SVD's
        choice; the span is unaffected.

    Raises
    ------
    TypeError
        Non-real input.
    ValueError
        A wrong shape, shapes that differ, non-finite entries.

    Notes
    -----
    ``min_Q ||X Q - target||_F`` over orthogonal Q is ``max_Q tr(Q^T X^T
    target)``, attained at the polar factor ``u vt`` of ``X^T target``
    (Schonemann 1966).

    Examples
    --------
    >>> import numpy as np
    >>> X = np.array([[0.0, 1.0], [1.0, 0.0], [0.0, 0.0]])   # e2, e1: span(e1, e2)
    >>> np.round(align(X, np.eye(3)[:, :2]), 12) + 0.0
    array([[1., 0.],
           [0., 1.],
           [0., 0.]])
    """
    A = _as_matrix_stack(X, "X")
    B = _as_matrix_stack(target, "target")
    if A.shape != B.shape:
        raise ValueError(f"X, target: expected the same shape, got {A.shape} and {B.shape}")
    M = _mT(A) @ B
    # One (r, r) matrix (a streaming step's case): LAPACK directly; thin = full here.
    u, _, vt = _thin_svd(M)  # (r, r): thin is full
    return A @ (u @ vt)


def random_point(
    n: int, r: int, size: int | tuple[int, ...] = (), rng: np.random.Generator | int | None = None
) -> Array:
    """Draw points uniformly (Haar measure) from G(n, r).

    Parameters
    ----------
    n, r : int
        Ambient dimension and subspace dimension, integers with
        ``n >= r >= 1``.
    size : int or tuple of int, optional
        Leading stack shape of the output.
    rng : numpy.random.Generator, int or None, optional
        Source of randomness.

    Returns
    -------
    ndarray, shape ``(*size, n, r)``
        ``orthonormalize(Z)`` with ``Z`` i.i.d. standard normal: the
        distribution of ``span(Z)`` is invariant under every orthogonal map of
        ``R^n``, hence Haar on G(n, r) (docs, Proposition G2).

    Raises
    ------
    TypeError
        ``n`` or ``r`` not an int; ``rng`` not a seed or a Generator.
    ValueError
        ``r < 1`` or ``r > n``.

    Examples
    --------
    >>> U = random_point(5, 2, size=3, rng=0)
    >>> U.shape
    (3, 5, 2)
    """
    n, r = check_dims(n, r, allow_square=True)
    size_t = (size,) if np.isscalar(size) else tuple(size)
    Z = as_generator(rng).standard_normal((*size_t, n, r))
    return orthonormalize(Z)


def project_tangent(U: ArrayLike, Z: ArrayLike) -> Array:
    """Orthogonal projection of ``Z`` onto the horizontal space at ``U``.

    Parameters
    ----------
    U : array_like, shape (..., n, r)
        Orthonormal bases.
    Z : array_like, shape (..., n, r)
        Ambient vectors.

    Returns
    -------
    H : ndarray, shape (..., n, r)
        ``Z - U (U^T Z)``, so that ``U^T H = 0`` (the tangent space of
        G(n, r) at span(U), in the horizontal representation of [1]_).

    Examples
    --------
    >>> import numpy as np
    >>> project_tangent(np.eye(2)[:, :1], np.ones((2, 1)))
    array([[0.],
           [1.]])
    """
    Ub = check_basis(U, "U")
    Zb = _as_matrix_stack(Z, "Z")
    if Zb.shape[-2:] != Ub.shape[-2:]:
        raise ValueError(
            f"Z: expected shape (..., {Ub.shape[-2]}, {Ub.shape[-1]}), got {Zb.shape}"
        )
    _check_same_n(Ub, Zb, "U", "Z")
    return _project(Ub, Zb)


def _project(U: Array, Z: Array) -> Array:
    """``(I - U U^T) Z`` for a validated basis ``U``."""
    H = Z - U @ (_mT(U) @ Z)
    # One re-projection removes the O(eps ||Z||) component left along U by
    # the first one (classical Gram-Schmidt run twice is orthogonal to rounding).
    return H - U @ (_mT(U) @ H)


def random_tangent(
    U: ArrayLike, rng: np.random.Generator | int | None = None, scale: float = 1.0
) -> Array:
    """Draw an isotropic Gaussian tangent vector at ``U``.

    Parameters
    ----------
    U : array_like, shape (..., n, r)
        Orthonormal bases.
    rng : numpy.random.Generator, int or None, optional
        Source of randomness.
    scale : float, optional
        Standard deviation of each of the ``r (n - r)`` coordinates of the
        tangent space in an orthonormal frame, ``scale >= 0``.

    Returns
    -------
    H : ndarray, shape (..., n, r)
        ``scale * (I - U U^T) Z`` with ``Z`` i.i.d. standard normal, so
        ``U^T H = 0`` and ``E ||H||_F^2 = scale^2 r (n - r)``.

    Examples
    --------
    >>> import numpy as np
    >>> U = np.eye(4)[:, :2]
    >>> H = random_tangent(U, rng=1)
    >>> bool(np.allclose(U.T @ H, 0))
    True
    """
    Ub = check_basis(U, "U")
    scale = check_positive(scale, "scale")
    Z = as_generator(rng).standard_normal(Ub.shape)
    return scale * _project(Ub, Z)


# ---------------------------------------------------------------------------
# principal angles and distances
# ---------------------------------------------------------------------------


def _cos_sin(U1: Array, U2: Array) -> tuple[Array, Array]:
    """Cosines (descending) and sines (ascending) of the principal angles.

    Both are sorted so that index i refers to the i-th smallest angle.
    """
    # Let X have at least as many columns as Y; the angles are those of the
    # m = rank(Y) directions of Y against span(X).
    if U1.shape[-1] >= U2.shape[-1]:
        X, Y = U1, U2
    else:
        X, Y = U2, U1
    XtY = _mT(X) @ Y
    cos = _singular_values(XtY)  # descending
    # Step 2 of Knyazev-Argentati: the residual of Y after projection onto X;
    # its singular values are the sines, accurate in an absolute sense.
    R = Y - X @ XtY
    # A second projection ("twice is enough") removes the rounding error of the
    # first that lies in span(X): it brings zero angles from ~2e-15 to ~2e-16.
    R = R - X @ (_mT(X) @ R)
    sin = _singular_values(R)[..., ::-1]  # ascending
    return np.clip(cos, 0.0, 1.0), np.clip(sin, 0.0, 1.0)


def principal_angles(U1: ArrayLike, U2: ArrayLike) -> Array:
    """Principal angles between subspaces, ascending, each accurate.

    Parameters
    ----------
    U1 : array_like, shape (..., n, p)
        Orthonormal bases.
    U2 : array_like, shape (..., n, q)
        Orthonormal bases; ``q`` may differ from ``p``.

    Returns
    -------
    theta : ndarray, shape (..., min(p, q))
        Angles in ``[0, pi/2]``, ascending.

    Raises
    ------
    ValueError
        If either argument is not a stack of orthonormal bases, the ambient
        dimensions differ, or the stacks do not broadcast.

    Notes
    -----
    With ``c`` the singular values of ``X^T Y`` (descending) and ``s`` those
    of ``Y - X X^T Y`` (ascending), the i-th smallest angle is taken as
    ``arcsin(s_i)`` when ``c_i^2 >= 1/2`` (angle <= pi/4) and ``arccos(c_i)``
    otherwise [2]_, [3]_. Each formula is used where its derivative is at most
    sqrt(2), so an absolute error of order eps in ``c`` or ``s`` gives an
    absolute error of order eps in the angle, for every angle at once even
    when small and large angles are mixed (docs, Proposition G4). The pairing
    is by rank (i-th largest cosine with i-th smallest sine), which is exact
    because ``c_i^2 + s_i^2 = 1`` for the same angle.

    scipy 1.17.1's ``subspace_angles`` pairs its mask with the wrong sort
    order and returns ``[1.4, 0]`` for the angles ``[1e-10, 1.4]``.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.array([1e-10, 1.4])
    >>> U1 = np.eye(4)[:, :2]
    >>> U2 = np.vstack([np.diag(np.cos(t)), np.diag(np.sin(t))])
    >>> principal_angles(U1, U2)
    array([1.e-10, 1.4e+00])
    """
    A = check_basis(U1, "U1")
    B = check_basis(U2, "U2")
    _check_same_n(A, B, "U1", "U2")
    return _angles(A, B)


def _angles(A: Array, B: Array) -> Array:
    """Principal angles of validated bases (see :func:`principal_angles`)."""
    cos, sin = _cos_sin(A, B)
    small = cos**2 >= 0.5
    return np.where(small, np.arcsin(sin), np.arccos(cos))


def _residual_sq(X: Array, Y: Array) -> Array:
    """``||(I - X X^T) Y||_F^2`` without forming an n x n matrix."""
    # In place after the product (no temporaries of Y's size): the same operations,
    # so the same bits, as np.sum((Y - X @ (X^T Y))**2).
    R = X @ (_mT(X) @ Y)
    np.subtract(Y, R, out=R)
    np.square(R, out=R)
    return R.sum(axis=(-2, -1))


def dist_proj(U1: ArrayLike, U2: ArrayLike, *, check: bool = True) -> Array:
    """Projection-metric distance ``2^(-1/2) ||U1 U1^T - U2 U2^T||_F``.

    Parameters
    ----------
    U1 : array_like, shape (..., n, p)
        Orthonormal bases.
    U2 : array_like, shape (..., n, q)
        Orthonormal bases; ``q`` may differ from ``p``.
    check : bool, optional
        True (default): validate ``U1`` and ``U2`` (orthonormal bases,
        finite). False: skip that validation, for a caller that has already
        established it (a stream of bases validated once, then measured
        lag by lag or chunk by chunk). The contract is then the caller's:
        ``U1`` and ``U2`` are float64-accurate orthonormal bases; otherwise
        the result is unspecified (but the inputs are still never modified).
        Shapes are checked either way, and the values are the same bits as
        with ``check=True``.

    Returns
    -------
    ndarray, shape (...)
        The distance (the paper's :math:`d_{proj}`, Sec. 3.1).

    Notes
    -----
    ``||P1 - P2||_F^2 = ||(I - P1) U2||_F^2 + ||(I - P2) U1||_F^2`` (docs,
    Proposition G8); for ``p == q`` both terms equal ``||sin theta||_2^2``, so
    one residual suffices. The residual form is accurate to rounding in an
    absolute sense for tiny distances, where ``sqrt(r - ||U1^T U2||_F^2)``
    loses everything below sqrt(eps).

    Examples
    --------
    >>> import numpy as np
    >>> U1 = np.eye(3)[:, :1]
    >>> U2 = np.array([[np.cos(1e-12)], [np.sin(1e-12)], [0.0]])
    >>> float(dist_proj(U1, U2))
    1e-12
    """
    A, B = _basis_arg(U1, "U1", check), _basis_arg(U2, "U2", check)
    _check_same_n(A, B, "U1", "U2")
    return _dist_proj(A, B)


def _dist_proj(A: Array, B: Array) -> Array:
    """Projection distance of validated bases (see :func:`dist_proj`)."""
    if A.shape[-1] == B.shape[-1]:
        return np.sqrt(_residual_sq(A, B))
    return np.sqrt(0.5 * (_residual_sq(A, B) + _residual_sq(B, A)))


def dist_geodesic(U1: ArrayLike, U2: ArrayLike) -> Array:
    """Geodesic (arc-length) distance ``||theta||_2``.

    Parameters
    ----------
    U1, U2 : array_like, shape (..., n, r)
        Orthonormal bases of equal rank.

    Returns
    -------
    ndarray, shape (...)
        The Riemannian distance of the canonical metric [1]_.

    Examples
    --------
    >>> import numpy as np
    >>> float(dist_geodesic(np.eye(2)[:, :1], np.eye(2)[:, 1:]))
    1.5707963267948966
    """
    return dist(U1, U2, metric="geodesic")


def _log_cos(theta: Array) -> Array:
    """``log(cos(theta))`` accurate for small and for large angles."""
    with np.errstate(divide="ignore"):
        # log1p(-sin^2)/2 is accurate near 0, where cos(theta) rounds to 1.
        small = 0.5 * np.log1p(-np.sin(theta) ** 2)
        large = np.log(np.cos(np.minimum(theta, np.pi / 2)))
    return np.where(theta <= np.pi / 4, small, large)


def dist(
    U1: ArrayLike,
    U2: ArrayLike,
    metric: Literal[
        "geodesic",
        "projection",
        "projection_2",
        "chordal",
        "chordal_2",
        "fubini_study",
        "binet_cauchy",
    ] = "geodesic",
) -> Array:
    """Distances between subspaces of equal rank, all from the principal angles.

    Parameters
    ----------
    U1, U2 : array_like, shape (..., n, r)
        Orthonormal bases.
    metric : str, optional
        One of :data:`METRICS`:

        ``"geodesic"``     arc length ``||theta||_2``;
        ``"projection"``   ``2^(-1/2) ||P1 - P2||_F = ||sin theta||_2``;
        ``"projection_2"`` ``||P1 - P2||_2 = max sin theta``;
        ``"chordal"``      Procrustes, ``min ||U1 Q1 - U2 Q2||_F = 2 ||sin(theta/2)||_2``;
        ``"chordal_2"``    ``min ||U1 Q1 - U2 Q2||_2 = 2 max sin(theta/2)``;
        ``"fubini_study"`` ``arccos(prod cos theta)``;
        ``"binet_cauchy"`` ``sqrt(1 - prod cos^2 theta)`` (Hamm and Lee [5]_).

    Returns
    -------
    ndarray, shape (...)

    Notes
    -----
    The first six are those of Edelman, Arias and Smith [1]_, sec. 4.3. The
    products of cosines go through ``sum log cos theta`` and ``expm1`` so that
    the Fubini-Study and Binet-Cauchy distances keep full relative accuracy for
    small angles (docs, Proposition G7).

    Examples
    --------
    >>> import numpy as np
    >>> U1, U2 = np.eye(2)[:, :1], np.eye(2)[:, 1:]
    >>> [round(float(dist(U1, U2, m)), 6) for m in ("projection", "chordal")]
    [1.0, 1.414214]
    """
    choice(metric, METRICS, "metric")
    A = check_basis(U1, "U1")
    B = check_basis(U2, "U2")
    _check_same_n(A, B, "U1", "U2")
    _check_same_r(A, B, "U1", "U2")
    if metric == "projection":
        return _dist_proj(A, B)
    theta = _angles(A, B)
    if metric == "geodesic":
        return np.linalg.norm(theta, axis=-1)
    if metric == "projection_2":
        return np.sin(theta).max(axis=-1)
    if metric == "chordal":
        return 2.0 * np.linalg.norm(np.sin(theta / 2), axis=-1)
    if metric == "chordal_2":
        return 2.0 * np.sin(theta / 2).max(axis=-1)
    log_prod_cos = _log_cos(theta).sum(axis=-1)
    one_minus_prod_cos = -np.expm1(log_prod_cos)  # 1 - prod cos, accurately
    if metric == "fubini_study":
        # arccos(x) = 2 arcsin(sqrt((1 - x) / 2)), accurate as x -> 1.
        return 2.0 * np.arcsin(np.sqrt(0.5 * one_minus_prod_cos))
    # binet_cauchy: 1 - prod cos^2 = -expm1(2 sum log cos).
    return np.sqrt(-np.expm1(2.0 * log_prod_cos))


# ---------------------------------------------------------------------------
# exponential and logarithm
# ---------------------------------------------------------------------------


def _check_tangent_shape(U: Array, H: Array, name: str) -> None:
    if H.shape == U.shape:  # the common case, decided without the checks below
        return
    if H.shape[-2:] != U.shape[-2:]:
        raise ValueError(
            f"{name}: expected shape (..., {U.shape[-2]}, {U.shape[-1]}), got {H.shape}"
        )
    _check_same_n(U, H, "U", name)


def _check_tangent(U: Array, H: Array, name: str) -> None:
    _check_tangent_shape(U, H, name)
    # A tangent vector satisfies U^T H = 0; allow rounding relative to |H|.
    UtH = np.abs(_mT(U) @ H)
    bound = np.sqrt(np.finfo(np.float64).eps) * np.maximum(1.0, np.abs(H).max())
    if UtH.size and UtH.max() > bound:
        raise ValueError(
            f"{name}: expected a tangent vector at U (U^T {name} = 0), got "
            f"max |U^T {name}| = {UtH.max():.3g}; use project_tangent first"
        )


def _basis_arg(U: ArrayLike, name: str, check: bool) -> Array:
    """A basis argument: validated (``check``), or only its shape (a caller's contract)."""
    return check_basis(U, name) if check else _as_matrix_stack(U, name, check_finite=False)


def _tangent_arg(U: Array, H: ArrayLike, name: str, check: bool) -> Array:
    """A tangent argument at ``U``: validated (``check``), or only its shape."""
    Hb = _as_matrix_stack(H, name, check_finite=check)
    if check:
        _check_tangent(U, Hb, name)
    else:
        _check_tangent_shape(U, Hb, name)
    return Hb


def exp(U: ArrayLike, H: ArrayLike, *, check: bool = True) -> Array:
    """Riemannian exponential of G(n, r) in the orthonormal-basis representation.

    Parameters
    ----------
    U : array_like, shape (..., n, r)
        Orthonormal bases.
    H : array_like, shape (..., n, r)
        Tangent vectors at ``U`` (``U^T H = 0``).
    check : bool, optional
        True (default): validate the arguments (``U`` orthonormal, ``H`` finite
        and tangent at ``U``). False: skip that validation, for a caller whose
        arguments are valid by construction (a filter feeding this function its
        own outputs, step after step). The contract is then the caller's;
        otherwise the result is unspecified (the inputs are still never
        modified). Shapes are checked either way, and the values are the same
        bits as with ``check=True``.

    Returns
    -------
    ndarray, shape (..., n, r)
        ``(U V cos(S) + Q sin(S)) V^T`` with ``H = Q S V^T`` the thin SVD
        ([1]_, Thm. 2.3; [4]_, eq. (3.10)); orthonormal to rounding.

    Raises
    ------
    ValueError
        If ``U`` is not a basis or ``H`` is not tangent at ``U``.

    Examples
    --------
    >>> import numpy as np
    >>> U = np.eye(2)[:, :1]
    >>> H = np.array([[0.0], [np.pi / 2]])
    >>> np.round(exp(U, H), 12) + 0.0
    array([[0.],
           [1.]])
    """
    Ub = _basis_arg(U, "U", check)
    return _exp(Ub, _tangent_arg(Ub, H, "H", check))


def _exp(U: Array, H: Array) -> Array:
    """The exponential for a validated basis and tangent (see :func:`exp`)."""
    Q, s, Vt = _thin_svd(H)
    return _exp_svd(U @ _mT(Vt), Q, np.cos(s), np.sin(s), Vt)


def _exp_svd(UV: Array, Q: Array, cos_s: Array, sin_s: Array, Vt: Array) -> Array:
    """The exponential from the thin SVD ``H = Q diag(s) Vt`` of the tangent (see :func:`exp`).

    ``UV = U V``, ``cos_s = cos(s)``, ``sin_s = sin(s)``: :func:`transport` shares them.
    """
    Y = UV * cos_s[..., None, :] + Q * sin_s[..., None, :]
    Y = Y @ Vt
    # Re-orthonormalise by one polar step: it keeps the representative
    # (Y is orthonormal to first order) and removes rounding drift.
    W, _, Zt = _thin_svd(Y)
    return W @ Zt


def log(U1: ArrayLike, U2: ArrayLike, *, check: bool = True) -> Array:
    """Riemannian logarithm: the tangent ``H`` at ``U1`` with ``exp(U1, H) = span(U2)``.

    Parameters
    ----------
    U1, U2 : array_like, shape (..., n, r)
        Orthonormal bases of equal rank.
    check : bool, optional
        True (default): validate the arguments (``U1`` and ``U2`` orthonormal
        and finite). False: skip that validation, for a caller whose arguments
        are valid by construction (a filter feeding this function its own
        outputs, step after step). The contract is then the caller's; otherwise
        the result is unspecified (the inputs are still never modified). Shapes
        are checked either way, and the values are the same bits as with
        ``check=True``.

    Returns
    -------
    H : ndarray, shape (..., n, r)
        The minimal-norm tangent vector, ``||H||_F = dist_geodesic(U1, U2)``.
        At the cut locus (an angle equal to pi/2) the logarithm is not unique
        and one of the minimal-norm vectors is returned.

    Notes
    -----
    The algorithm of Bendokat, Zimmermann and Absil [4]_, Alg. 5.3:
    (1) ``U2^T U1 = Qt St Rt^T`` (SVD); (2) Procrustes alignment
    ``Y = U2 Qt Rt^T``, after which ``U1^T Y`` is symmetric positive
    semidefinite; (3) ``(I - U1 U1^T) Y = Qh Sh Rh^T`` (thin SVD);
    (4) ``H = Qh arcsin(Sh) Rh^T``. It never inverts ``U1^T U2``, so it stays
    valid at and near the cut locus. Step (4) is refined here so that every
    angle is accurate, like :func:`principal_angles`: the right singular
    vectors of step (3) are kept where the angle is at most pi/4 (sines
    well separated there), and replaced by the eigenvectors of
    ``Rh^T (U1^T Y) Rh`` on the block of angles above pi/4 (where sines near
    1 cluster to rounding but cosines stay separated); each angle is then
    ``arctan2(s_i, c_i)`` with ``s_i = ||M r_i||`` and
    ``c_i = r_i^T U1^T Y r_i``, and ``H = M R diag(theta / s) R^T`` with
    ``M = (I - U1 U1^T) Y`` (docs, Proposition G12).

    Examples
    --------
    >>> import numpy as np
    >>> U1, U2 = np.eye(2)[:, :1], np.array([[0.6], [0.8]])
    >>> H = log(U1, U2)
    >>> bool(np.allclose(exp(U1, H), U2))
    True
    """
    A, B = _basis_arg(U1, "U1", check), _basis_arg(U2, "U2", check)
    if A.shape != B.shape:  # equal shapes have the same n and r, and broadcast
        _check_same_n(A, B, "U1", "U2")
        _check_same_r(A, B, "U1", "U2")
    return _log(A, B)


def _log(A: Array, B: Array) -> Array:
    """The logarithm for validated bases of equal shape (see :func:`log`)."""
    r = A.shape[-1]
    # Step 1-2: Procrustes-align the representative of span(U2) to U1; then
    # U1^T Y is symmetric positive semidefinite with eigenvalues cos(theta).
    Qt, _, Rtt = _thin_svd(_mT(B) @ A)  # square: thin is full
    Y = B @ (Qt @ Rtt)
    AtY = _mT(A) @ Y
    AtY = 0.5 * (AtY + _mT(AtY))  # symmetric up to rounding; make it exactly so
    # Step 3: the component of Y orthogonal to span(U1), projected twice so
    # that rounding left along span(U1) does not pollute the small sines.
    M = Y - A @ AtY
    M = M - A @ (_mT(A) @ M)
    _, sh, Rht = _thin_svd(M)  # sh descending
    Rh = _mT(Rht)
    # Step 4a: on the leading block of angles above pi/4 (sin^2 > 1/2),
    # rotate the right vectors to the eigenvectors of the compressed cosine
    # matrix. The trailing (small-angle) block is decoupled and given the
    # distinct diagonal 2, 3, ... (above every cosine), so eigh leaves it as is.
    large = sh**2 > 0.5
    if large.any():
        Bc = _mT(Rh) @ AtY @ Rh
        both = large[..., :, None] & large[..., None, :]
        off = large[..., :, None] | large[..., None, :]
        _, V = np.linalg.eigh(np.where(both, Bc, np.where(off, 0.0, _log_filler(r))))
    else:
        # No angle above pi/4: every matrix of the stack is the filler, whose eigenvectors
        # are computed once (the same bits as eigh of each matrix here).
        V = _log_filler_eigvecs(r)
    R = Rh @ V
    # Step 4b: each angle from its own sine and cosine along r_i.
    MR = M @ R
    s = np.sqrt(np.add.reduce(MR * MR, axis=-2))  # np.linalg.norm(MR, axis=-2), same bits
    c = np.einsum("...ji,...jk,...ki->...i", R, AtY, R)
    # max(c, 0): rounding can make a cosine slightly negative at the cut locus. (np.maximum
    # rather than np.clip, which calls it with more overhead; where the two could differ, at
    # c = -0.0, s > 0 gives pi/2 either way and s = 0 takes the ratio 1 below.)
    theta = np.arctan2(s, np.maximum(c, 0.0))
    # theta / s -> 1 as s -> 0 (and then M r_i = 0, so the ratio's value is moot).
    positive = s > 0
    if positive.all():
        ratio = theta / s
    else:
        ratio = np.divide(theta, s, out=np.ones_like(theta), where=positive)
    return (MR * ratio[..., None, :]) @ _mT(R)


@functools.lru_cache(maxsize=64)
def _log_filler(r: int) -> Array:
    """The diagonal ``2, 3, ..., r + 1`` that decouples :func:`_log`'s small-angle block."""
    filler = np.eye(r) * (2.0 + np.arange(r))
    filler.flags.writeable = False
    return filler


@functools.lru_cache(maxsize=64)
def _log_filler_eigvecs(r: int) -> Array:
    """``eigh(_log_filler(r))``'s eigenvectors (read-only): :func:`_log` with no large angle."""
    V = np.linalg.eigh(_log_filler(r))[1]
    V.flags.writeable = False
    return V


def geodesic(U1: ArrayLike, U2: ArrayLike, t: ArrayLike) -> Array:
    """Point at parameter ``t`` on the minimal geodesic from ``U1`` to ``U2``.

    Parameters
    ----------
    U1, U2 : array_like, shape (..., n, r)
        Orthonormal bases of equal rank.
    t : float or array_like
        Parameter(s); ``t = 0`` gives ``U1``, ``t = 1`` gives ``span(U2)``.
        An array ``t`` of shape ``T`` gives a result of shape
        ``(*T, ..., n, r)``.

    Returns
    -------
    ndarray
        ``exp(U1, t log(U1, U2))``.

    Examples
    --------
    >>> import numpy as np
    >>> U1, U2 = np.eye(2)[:, :1], np.eye(2)[:, 1:]
    >>> g = geodesic(U1, U2, [0.0, 0.5, 1.0])
    >>> np.round(np.abs(g[:, :, 0]), 6)
    array([[1.      , 0.      ],
           [0.707107, 0.707107],
           [0.      , 1.      ]])
    """
    A = check_basis(U1, "U1")
    B = check_basis(U2, "U2")
    _check_same_n(A, B, "U1", "U2")
    _check_same_r(A, B, "U1", "U2")
    tt = np.asarray(t, dtype=np.float64)
    if not np.all(np.isfinite(tt)):
        raise ValueError("t: expected finite values, got NaN or Inf")
    H = _log(A, B)
    tH = tt.reshape(tt.shape + (1,) * H.ndim) * H
    return _exp(np.broadcast_to(A, tH.shape), tH)


def transport(
    U: ArrayLike,
    H: ArrayLike,
    Delta: ArrayLike,
    t: ArrayLike = 1.0,
    *,
    check: bool = True,
    return_point: bool = False,
) -> Array | tuple[Array, Array]:
    """Parallel transport of ``Delta`` along the geodesic ``s -> exp(U, s H)``, from 0 to ``t``.

    Parameters
    ----------
    U : array_like, shape (..., n, r)
        Orthonormal bases: the start of the geodesic.
    H : array_like, shape (..., n, r)
        Tangent vectors at ``U`` (``U^T H = 0``): the geodesic's initial
        velocity.
    Delta : array_like, shape (..., n, r)
        Tangent vectors at ``U``, the vectors to transport.
    t : float or array_like, optional
        The geodesic's parameter at the end point (default 1: the point
        ``exp(U, H)``), finite; any real number (``t < 0`` goes backwards).
        An array broadcasts with the leading (stack) axes of the other
        arguments: one parameter per problem of a stack, or, for one
        problem, one transport per parameter.
    check : bool, optional
        True (default): validate the arguments (``U`` orthonormal, ``H`` and
        ``Delta`` finite and tangent at ``U``; ``t`` is checked either way).
        False: skip that validation, for a caller whose arguments are valid by
        construction (a filter feeding this function its own outputs, step
        after step). The contract is then the caller's; otherwise the result is
        unspecified (the inputs are still never modified). Shapes are checked
        either way, and the values are the same bits as with ``check=True``.
    return_point : bool, optional
        False (default): return the transported vectors. True: return the end
        point too, ``(exp(U, t H), tau Delta)``, from the one SVD of ``H``
        that both need (for ``t = 1`` the same bits as :func:`exp` of
        ``(U, H)``; for another ``t`` it can differ from ``exp(U, t * H)``
        in the last bits, since that takes the SVD of ``t H``).

    Returns
    -------
    ndarray, shape (..., n, r)
        ``tau Delta``, the parallel transport of ``Delta`` to
        ``exp(U, t H)``: a horizontal (tangent) vector at the basis that
        :func:`exp` returns for ``exp(U, t H)`` (not at another basis of the
        same subspace: the horizontal representation depends on the basis).
        float64. With ``return_point``, the pair ``(point, tau Delta)``, both
        of that shape.

    Raises
    ------
    TypeError
        Non-real input.
    ValueError
        If ``U`` is not a stack of bases, ``H`` or ``Delta`` is not tangent
        at ``U`` (the message names which) or has another shape, the stacks
        do not broadcast, or ``t`` is not finite.

    Notes
    -----
    With the thin SVD ``H = W diag(s) V^T`` ([1]_, eq. (2.68), in the
    notation of :func:`exp`),

    .. math:: \\tau\\Delta(t) = \\Big( [U V,\\ W]
              \\begin{bmatrix} -\\sin(S t) \\\\ \\cos(S t) \\end{bmatrix} W^\\top
              + (I - W W^\\top) \\Big) \\Delta,

    evaluated as ``Delta - (U V sin(S t) + 2 W sin^2(S t / 2)) (W^T Delta)``,
    which never forms an ``n x n`` matrix and keeps full accuracy for small
    ``S t`` (``1 - cos x`` is computed as ``2 sin^2(x / 2)``). The map is an
    isometry of the tangent spaces, transports ``H`` to the geodesic's
    velocity ``d/dt exp(U, t H)``, and solves the transport equation
    ``Delta' = -Y (Y'^T Delta)`` along ``Y(t) = exp(U, t H)`` (docs,
    Proposition G19).

    Examples
    --------
    >>> import numpy as np
    >>> U = np.eye(3)[:, :1]                        # the line e1 in R^3
    >>> H = np.array([[0.0], [np.pi / 2], [0.0]])   # turning towards e2
    >>> D = np.array([[0.0], [0.0], [1.0]])         # e3: orthogonal to the motion
    >>> np.round(transport(U, H, H), 4) + 0.0       # the velocity at e2 points back to -e1
    array([[-1.5708],
           [ 0.    ],
           [ 0.    ]])
    >>> np.round(transport(U, H, D), 12) + 0.0      # e3 is carried unchanged
    array([[0.],
           [0.],
           [1.]])
    >>> Y, T = transport(U, H, D, return_point=True)  # and the point it was carried to
    >>> bool(np.array_equal(Y, exp(U, H)))
    True
    """
    Ub = _basis_arg(U, "U", check)
    Hb, Db = _tangent_arg(Ub, H, "H", check), _tangent_arg(Ub, Delta, "Delta", check)
    if Hb.shape != Db.shape:  # equal shapes have the same n and broadcast
        _check_same_n(Hb, Db, "H", "Delta")
    if isinstance(t, float) and Ub.shape == Hb.shape == Db.shape:
        # The common case (one float, stacks of one shape), decided without array checks:
        # s * t has the values of s times t broadcast over the stack.
        if not math.isfinite(t):
            raise ValueError("t: expected finite values, got NaN or Inf")
        scale: float | Array = t
    else:
        scale = _transport_parameter(t, Ub, Hb, Db)[..., None]
    W, s, Vt = _thin_svd(Hb)
    st = s * scale
    UV, sin_st = Ub @ _mT(Vt), np.sin(st)
    moved = _transport_svd(UV, W, st, sin_st, Db)
    return (_exp_svd(UV, W, np.cos(st), sin_st, Vt), moved) if return_point else moved


def _transport_parameter(t: ArrayLike, U: Array, H: Array, Delta: Array) -> Array:
    """``t`` checked finite and broadcast to the stack shape of the other arguments."""
    tt = np.asarray(t, dtype=np.float64)
    if not np.all(np.isfinite(tt)):
        raise ValueError("t: expected finite values, got NaN or Inf")
    try:
        lead = np.broadcast_shapes(U.shape[:-2], H.shape[:-2], Delta.shape[:-2], tt.shape)
    except ValueError:
        raise ValueError(
            f"t: expected a float or an array that broadcasts with the stack axes "
            f"{np.broadcast_shapes(U.shape[:-2], H.shape[:-2], Delta.shape[:-2])}, got shape "
            f"{tt.shape}"
        ) from None
    return np.broadcast_to(tt, lead)


def _transport_svd(UV: Array, W: Array, st: Array, sin_st: Array, Delta: Array) -> Array:
    """The transport from the thin SVD ``H = W diag(s) V^T`` (see :func:`transport`).

    ``UV = U V``, ``st = s t`` and ``sin_st = sin(st)``.
    """
    WtD = _mT(W) @ Delta
    # Columns of W with s = 0 (H of rank below r) are arbitrary, even not orthogonal to U;
    # their coefficients sin(0) and 2 sin^2(0) vanish exactly, so they add nothing.
    A = UV * sin_st[..., None, :] + W * (2.0 * np.sin(0.5 * st) ** 2)[..., None, :]
    return Delta - A @ WtD


# ---------------------------------------------------------------------------
# kernels and means
# ---------------------------------------------------------------------------


def projection_kernel(Us: ArrayLike, Vs: ArrayLike | None = None) -> Array:
    """Projection kernel Gram matrix ``K_ij = ||U_i^T V_j||_F^2`` (Hamm and Lee).

    Parameters
    ----------
    Us : array_like, shape (..., k, n, p)
        A stack of k orthonormal bases.
    Vs : array_like, shape (..., l, n, q), optional
        A second stack; default ``Us``.

    Returns
    -------
    K : ndarray, shape (..., k, l)
        ``K_ij = tr(P_i Q_j) = ||U_i^T V_j||_F^2``, basis-invariant and in
        ``[0, min(p, q)]`` [5]_.

    Notes
    -----
    All k l products are one matrix product of the stacked ``(n, k p)`` and
    ``(n, l q)`` matrices, followed by a sum of squares over each ``(p, q)``
    block; no Python loop over pairs (docs, Proposition G13).

    Examples
    --------
    >>> import numpy as np
    >>> Us = np.stack([np.eye(3)[:, :1], np.eye(3)[:, 1:2]])
    >>> projection_kernel(Us)
    array([[1., 0.],
           [0., 1.]])
    """
    A = check_basis(Us, "Us")
    if A.ndim < 3:
        raise ValueError(f"Us: expected a stack of shape (..., k, n, r), got {A.shape}")
    if Vs is None:
        B = A
    else:
        B = check_basis(Vs, "Vs")
        if B.ndim < 3:
            raise ValueError(f"Vs: expected a stack of shape (..., l, n, r), got {B.shape}")
        # only n must match: the stack axes k and l are independent
        _check_same_n(A[..., 0, :, :], B[..., 0, :, :], "Us", "Vs")
        try:
            np.broadcast_shapes(A.shape[:-3], B.shape[:-3])
        except ValueError:
            raise ValueError(
                f"Us, Vs: expected leading axes that broadcast, got {A.shape} and {B.shape}"
            ) from None
    *lead_a, k, n, p = A.shape
    *lead_b, l, _, q = B.shape
    # (..., n, k p) and (..., n, l q): the stacked bases side by side.
    As = np.moveaxis(A, -3, -2).reshape(*lead_a, n, k * p)
    # Vs is None: the same buffer, so NumPy calls SYRK (half the flops of a GEMM)
    Bs = As if Vs is None else np.moveaxis(B, -3, -2).reshape(*lead_b, n, l * q)
    M = _mT(As) @ Bs
    M = M.reshape(*M.shape[:-2], k, p, l, q)
    return np.einsum("...ipjq,...ipjq->...ij", M, M)


def _check_weights(
    weights: ArrayLike | None, k: int, name: str = "weights", values: bool = True
) -> Array:
    """Weights of k points normalised to sum 1 per set; ``values=False`` checks the shape only."""
    if weights is None:
        return np.full((k,), 1.0 / k)
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim < 1 or w.shape[-1] != k:
        raise ValueError(
            f"{name}: expected shape (..., {k}) matching the {k} points, got {w.shape}"
        )
    if values:
        if not np.all(np.isfinite(w)):
            raise ValueError(f"{name}: expected finite values, got NaN or Inf")
        if np.any(w < 0):
            raise ValueError(f"{name}: expected non-negative values, got min {w.min():.3g}")
        if np.any(w.sum(axis=-1) <= 0):
            raise ValueError(
                f"{name}: expected at least one positive weight per set, got all zeros"
            )
    return w / w.sum(axis=-1, keepdims=True)


def _sign_fix(U: Array) -> Array:
    """Make the entry of largest magnitude in each column positive (deterministic output)."""
    *lead, n, r = U.shape
    flat = U.reshape(-1, n, r)
    # The entry of largest magnitude of every column of every matrix, by one fancy
    # index (take_along_axis picks the same entries at several times the call cost).
    rows = np.abs(flat).argmax(axis=-2)
    picked = flat[np.arange(flat.shape[0])[:, None], rows, np.arange(r)]
    s = np.sign(picked).reshape(*lead, 1, r)
    return U * np.where(s == 0, 1.0, s)


def mean_proj(
    Us: ArrayLike,
    weights: ArrayLike | None = None,
    *,
    return_info: bool = False,
    tie_rtol: float = 1e-10,
    check: bool = True,
) -> Array | tuple[Array, MeanInfo]:
    """Weighted projection-metric (extrinsic) mean of a set of subspaces.

    Parameters
    ----------
    Us : array_like, shape (..., k, n, r)
        k orthonormal bases per set.
    weights : array_like, shape (..., k), optional
        Non-negative weights, not all zero in any set; normalised to sum 1.
        Default uniform. Leading axes broadcast with those of ``Us``.
    return_info : bool, optional
        Also return a :class:`MeanInfo`.
    tie_rtol : float, optional
        A finite number ``>= 0``: the mean is reported as not unique when
        ``(lambda_r - lambda_(r+1)) / lambda_1 <= tie_rtol``.
    check : bool, optional
        True (default): validate ``Us`` (orthonormal bases, finite) and
        ``weights`` (finite, non-negative, a positive weight in every set).
        False: skip those checks, for a caller that has already established
        them (a streaming step that validated each basis once, when it
        entered its window, and its weights with its own messages). The
        contract is then the caller's: ``Us`` are float64-accurate
        orthonormal bases and the weights are finite, non-negative, with a
        positive sum per set; otherwise the result is unspecified (but the
        inputs are still never modified). Shapes are checked either way.

    Returns
    -------
    X : ndarray, shape (..., n, r)
        An orthonormal basis of the mean, with the largest-magnitude entry of
        each column positive.
    info : MeanInfo
        Only when ``return_info`` is true.

    Warns
    -----
    NonUniqueMeanWarning
        When the mean of some set is not unique (see ``tie_rtol``); a basis
        of one minimiser is still returned.

    Notes
    -----
    The minimiser of ``sum_i w_i dist_proj(X, U_i)^2`` over G(n, r) spans the
    top-r eigenvectors of ``sum_i w_i U_i U_i^T`` (Ky Fan), i.e. the top-r
    left singular vectors of ``[sqrt(w_1) U_1, ..., sqrt(w_k) U_k]``; the
    thin SVD of this ``(n, k r)`` matrix never forms an n x n matrix (docs,
    Proposition G14). It is the basis-invariant counterpart of a linear
    combination of representatives.

    Examples
    --------
    >>> import numpy as np
    >>> Us = np.stack([np.eye(3)[:, :1], np.eye(3)[:, 1:2]])
    >>> mean_proj(Us, weights=[0.7, 0.3])
    array([[1.],
           [0.],
           [0.]])
    """
    A = _basis_arg(Us, "Us", check)
    if A.ndim < 3:
        raise ValueError(f"Us: expected a stack of shape (..., k, n, r), got {A.shape}")
    k = A.shape[-3]
    w = _check_weights(weights, k, values=check)
    try:
        np.broadcast_shapes(A.shape[:-3], w.shape[:-1])
    except ValueError:
        raise ValueError(
            f"Us, weights: expected leading axes that broadcast, got {A.shape} and {w.shape}"
        ) from None
    tie_rtol = check_positive(tie_rtol, "tie_rtol")
    X, info = _mean_proj(A, w, tie_rtol)
    if return_info:
        return X, info
    return X


def _mean_proj(A: Array, w: Array, tie_rtol: float = 1e-10) -> tuple[Array, MeanInfo]:
    """The extrinsic mean of validated bases ``A`` (..., k, n, r) with weights >= 0.

    ``w`` (..., k) need not be normalised (the mean does not depend on the scale),
    but every set must have a positive weight. Warns as :func:`mean_proj` does;
    used directly by callers whose bases are already validated (the streaming
    SSR step), so a hot path does not re-check them.
    """
    *lead, k, n, r = A.shape
    batch = np.broadcast_shapes(tuple(lead), w.shape[:-1])
    if A.shape[:-3] != batch:
        A = np.broadcast_to(A, (*batch, k, n, r))
    if w.shape[:-1] != batch:
        w = np.broadcast_to(w, (*batch, k))
    # (..., n, k r): columns of sqrt(w_i) U_i side by side (axis k moved next to r).
    M = np.swapaxes(A * np.sqrt(w)[..., :, None, None], -3, -2).reshape(*batch, n, k * r)
    if M.shape[:-2] == (1,):
        # One set (a streaming step's case): LAPACK directly, the same driver as numpy.
        W, s, _ = (f[None] for f in svd_thin(M[0]))
    else:
        W, s, _ = np.linalg.svd(M, full_matrices=False)
    X = _sign_fix(W[..., :, :r])
    lam = s**2
    m = lam.shape[-1]
    if m >= r + 1:
        lam_top = lam[..., : r + 1]
    else:
        lam_top = np.concatenate([lam, np.zeros((*batch, r + 1 - m))], axis=-1)
    if n == r:
        gap = np.ones(batch)
    else:
        gap = (lam_top[..., r - 1] - lam_top[..., r]) / lam_top[..., 0]
    unique = gap > tie_rtol
    if not unique.all():
        warnings.warn(
            f"mean_proj: the mean is not unique for {int(np.size(unique) - unique.sum())} "
            f"set(s): eigenvalues r and r+1 of the weighted projector sum tie "
            f"(relative gap <= {tie_rtol:g})",
            NonUniqueMeanWarning,
            stacklevel=3,
        )
    return X, MeanInfo(lam_top, gap, unique)


def karcher_mean(
    Us: ArrayLike,
    weights: ArrayLike | None = None,
    *,
    init: ArrayLike | None = None,
    tol: float = 1e-12,
    max_iter: int = 200,
    return_info: bool = False,
) -> Array | tuple[Array, KarcherInfo]:
    """Weighted Riemannian centre of mass (Karcher mean) by exp/log iteration.

    Parameters
    ----------
    Us : array_like, shape (..., k, n, r)
        k orthonormal bases per set.
    weights : array_like, shape (..., k), optional
        Non-negative weights, not all zero; normalised to sum 1.
    init : array_like, shape (..., n, r), optional
        Starting point; default the extrinsic mean :func:`mean_proj`.
    tol : float, optional
        Convergence criterion, a finite number ``> 0``: the Riemannian
        gradient norm ``||sum_i w_i log(X, U_i)||_F <= tol``.
    max_iter : int, optional
        Iteration cap, an int ``>= 1`` (not a float, not a bool).
    return_info : bool, optional
        Also return a :class:`KarcherInfo`.

    Returns
    -------
    X : ndarray, shape (..., n, r)
    info : KarcherInfo
        Only when ``return_info`` is true.

    Raises
    ------
    TypeError
        ``max_iter`` not an int, ``tol`` not a number.
    ValueError
        ``Us``, ``weights`` or ``init`` invalid (as in :func:`mean_proj`),
        ``max_iter < 1``, ``tol`` not finite and ``> 0``.

    Warns
    -----
    ConvergenceWarning
        When some set has not converged within ``max_iter`` iterations.

    Notes
    -----
    The fixed-point iteration ``X <- exp(X, sum_i w_i log(X, U_i))`` is
    gradient descent with unit step on ``f(X) = 1/2 sum_i w_i d(X, U_i)^2``,
    whose gradient is ``-sum_i w_i log(X, U_i)``; it converges locally
    linearly when the points lie in a geodesic ball of radius below pi/4
    (Karcher 1977; docs, Proposition G17). Problems of a stack that have
    converged are frozen while the others go on.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.array([0.2, 0.6])
    >>> Us = np.stack([[[np.cos(a)], [np.sin(a)]] for a in t])
    >>> X = karcher_mean(Us)
    >>> round(float(np.arctan2(X[1, 0], X[0, 0])), 12)
    0.4
    """
    A = check_basis(Us, "Us")
    if A.ndim < 3:
        raise ValueError(f"Us: expected a stack of shape (..., k, n, r), got {A.shape}")
    *lead, k, n, r = A.shape
    w = _check_weights(weights, k)
    max_iter = check_int(max_iter, "max_iter", 1)
    tol = check_positive(tol, "tol", allow_zero=False)
    try:
        batch = np.broadcast_shapes(tuple(lead), w.shape[:-1])
    except ValueError:
        raise ValueError(
            f"Us, weights: expected leading axes that broadcast, got {A.shape} and {w.shape}"
        ) from None
    A = np.broadcast_to(A, (*batch, k, n, r))
    w = np.broadcast_to(w, (*batch, k))
    if init is None:
        with warnings.catch_warnings():
            # A tied extrinsic mean is only a starting point here.
            warnings.simplefilter("ignore", NonUniqueMeanWarning)
            X = np.array(mean_proj(A, w))
    else:
        X0 = check_basis(init, "init")
        try:
            X = np.array(np.broadcast_to(X0, (*batch, n, r)))
        except ValueError:
            raise ValueError(
                f"init: expected shape (..., {n}, {r}) broadcasting to {(*batch, n, r)}, "
                f"got {X0.shape}"
            ) from None

    # Inside the loop the bases are known valid: the private cores skip the checks.
    def grad(Xc: Array, Ac: Array, wc: Array) -> Array:
        logs = _log(np.broadcast_to(Xc[..., None, :, :], Ac.shape), Ac)
        return np.einsum("...k,...kij->...ij", wc, logs)

    iterations = np.zeros(batch, dtype=np.int64)
    G = grad(X, A, w)
    gnorm = np.linalg.norm(G, axis=(-2, -1))
    converged = gnorm <= tol
    for _ in range(max_iter):
        active = ~converged
        if not np.any(active):
            break
        X[active] = _exp(X[active], G[active])
        iterations[active] += 1
        G[active] = grad(X[active], A[active], w[active])
        gnorm = np.linalg.norm(G, axis=(-2, -1))
        converged = gnorm <= tol
    if not np.all(converged):
        warnings.warn(
            f"karcher_mean: {int(np.size(converged) - converged.sum())} set(s) did not "
            f"converge in {max_iter} iterations (gradient norm {gnorm.max():.3g} > tol {tol:g})",
            ConvergenceWarning,
            stacklevel=2,
        )
    if return_info:
        return X, KarcherInfo(converged, iterations, gnorm)
    return X
