"""Thin QR and SVD of one float64 matrix by direct LAPACK calls (the toy models' hot path).

``numpy.linalg.qr`` and ``numpy.linalg.svd`` reach LAPACK through a Python layer
(type promotion, an error-state context, stacking) that costs about 20 us per
call: nine tenths of a small QR's time and a fifth of a small SVD's, paid several
times per step of every toy model and regularizer on the Grassmann manifold.
These functions call the same LAPACK drivers (``dgeqrf`` and ``dorgqr``, as numpy
does for ``mode="reduced"``; ``dgesdd``, numpy's SVD driver) through
:mod:`scipy.linalg.lapack`, with the workspace sizes from the drivers' own
workspace queries, as numpy uses; the SVD's factors come back C-ordered, as
numpy's do (memory order steers the summation order of later operations), and
the QR's Q in LAPACK's Fortran order for its caller to copy once. They accept
one 2-D float64 matrix; callers keep numpy for stacks, whose loop numpy runs in C.

Same driver and workspace means the same algorithm, and on this project's
reference machine the same bits as numpy (tests/test_lapack.py compares them
to within rounding, since numpy and scipy may bundle different OpenBLAS builds).
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack

__all__ = ["householder_q", "singular_values", "svd_thin"]

Array = NDArray[np.float64]


@functools.lru_cache(maxsize=256)
def _qr_workspace(m: int, n: int) -> tuple[int, int]:
    """The optimal workspace of ``dgeqrf`` and ``dorgqr`` for an (m, n) matrix, m >= n."""
    work, info = lapack.dgeqrf_lwork(m, n)
    _check(info, "dgeqrf workspace query")
    geqrf = max(int(work), 1)
    # dorgqr has no _lwork helper in scipy: the query is the call with lwork = -1.
    _, work, info = lapack.dorgqr(np.zeros((m, n), order="F"), np.zeros(n), lwork=-1)
    _check(info, "dorgqr workspace query")
    return geqrf, max(int(work[0]), 1)


@functools.lru_cache(maxsize=256)
def _svd_workspace(m: int, n: int, compute_uv: bool) -> int:
    """The optimal workspace of ``dgesdd`` for an (m, n) matrix (thin factors)."""
    work, info = lapack.dgesdd_lwork(m, n, compute_uv=int(compute_uv), full_matrices=0)
    _check(info, "dgesdd workspace query")
    return max(int(work), 1)


def _check(info: int, what: str) -> None:
    if info < 0:  # an illegal argument: a bug here, not bad data
        raise ValueError(f"LAPACK {what}: argument {-info} had an illegal value")


def householder_q(A: Array) -> tuple[Array, list[float]]:
    """The thin Q factor of one (m, n) float64 matrix, m >= n, and the diagonal of its R.

    ``numpy.linalg.qr(A)``'s Q and ``diag(R)`` by the same two drivers (``dgeqrf``
    then ``dorgqr``), without building R: for a caller that needs only its pivots
    (:func:`grassmann_ssr.manifold.orthonormalize`).

    Parameters
    ----------
    A : ndarray, shape (m, n), float64
        ``m >= n >= 1``, finite (not checked: LAPACK propagates NaN).

    Returns
    -------
    Q : ndarray, shape (m, n)
        Orthonormal columns, in Fortran order (LAPACK's):
        ``np.ascontiguousarray(Q)`` is numpy's Q.
    pivots : list of float
        ``diag(R)``, the signed pivots (either sign, as numpy's).
    """
    m, n = A.shape
    lw_qr, lw_q = _qr_workspace(m, n)
    qr, tau, _, info = lapack.dgeqrf(A, lwork=lw_qr)
    _check(info, "dgeqrf")
    pivots = qr.diagonal().tolist()  # read before dorgqr overwrites qr
    Q, _, info = lapack.dorgqr(qr, tau, lwork=lw_q, overwrite_a=1)
    _check(info, "dorgqr")
    return Q, pivots


def svd_thin(A: Array) -> tuple[Array, Array, Array]:
    """The thin SVD of one (m, n) float64 matrix: ``numpy.linalg.svd(A, full_matrices=False)``.

    Parameters
    ----------
    A : ndarray, shape (m, n), float64
        Finite (not checked).

    Returns
    -------
    U : ndarray, shape (m, k)
    s : ndarray, shape (k,)
        Descending, ``k = min(m, n)``.
    Vt : ndarray, shape (k, n)

    Raises
    ------
    numpy.linalg.LinAlgError
        If ``dgesdd`` does not converge (numpy's error and message).
    """
    m, n = A.shape
    U, s, Vt, info = lapack.dgesdd(A, compute_uv=1, full_matrices=0,
                                   lwork=_svd_workspace(m, n, True))
    _converged(info)
    return np.ascontiguousarray(U), s, np.ascontiguousarray(Vt)


def singular_values(A: Array) -> Array:
    """The singular values of one (m, n) float64 matrix, descending: ``svd(A, compute_uv=False)``.

    Raises
    ------
    numpy.linalg.LinAlgError
        If ``dgesdd`` does not converge.
    """
    m, n = A.shape
    _, s, _, info = lapack.dgesdd(A, compute_uv=0, full_matrices=0,
                                  lwork=_svd_workspace(m, n, False))
    _converged(info)
    return s


def _converged(info: int) -> None:
    _check(info, "dgesdd")
    if info > 0:
        raise np.linalg.LinAlgError("SVD did not converge")
