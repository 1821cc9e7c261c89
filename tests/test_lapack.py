"""The direct LAPACK factorizations against numpy.linalg, which calls the same drivers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from grassmann_ssr import _lapack

# numpy and scipy may bundle different OpenBLAS builds, so the factors are compared to
# within rounding, not as bytes (on the reference machine they are the same bytes).
TOL = 1e-12


@st.composite
def matrices(draw, tall: bool):
    """A random (m, n) float64 matrix in C order, F order or as a strided view."""
    m = draw(st.integers(1, 40))
    n = draw(st.integers(1, m if tall else 40))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    A = rng.standard_normal((m, n)) * 10.0 ** draw(st.integers(-3, 3))
    layout = draw(st.sampled_from(["C", "F", "strided"]))
    if layout == "F":
        return np.asfortranarray(A)
    if layout == "strided":
        return np.repeat(A, 2, axis=1)[:, ::2]
    return A


@given(matrices(tall=True))
def test_householder_q_is_numpys_reduced_qr(A):
    before = A.copy()
    Q, pivots = _lapack.householder_q(A)
    Qn, Rn = np.linalg.qr(A)
    np.testing.assert_allclose(Q, Qn, rtol=0, atol=TOL)
    np.testing.assert_allclose(pivots, np.diagonal(Rn), rtol=0,
                               atol=TOL * max(1.0, np.abs(A).max()))
    np.testing.assert_array_equal(A, before)  # the input is never modified
    assert Q.shape == A.shape and len(pivots) == A.shape[1]


@given(matrices(tall=False))
def test_svd_thin_and_singular_values_are_numpys(A):
    before = A.copy()
    U, s, Vt = _lapack.svd_thin(A)
    Un, sn, _ = np.linalg.svd(A, full_matrices=False)
    scale = max(1.0, float(sn[0]))
    np.testing.assert_allclose(s, sn, rtol=0, atol=TOL * scale)
    # Singular vectors are unique up to sign only for distinct values; compare them
    # through the reconstruction, and the values of the value-only driver directly.
    np.testing.assert_allclose((U * s) @ Vt, A, rtol=0, atol=TOL * scale)
    np.testing.assert_allclose(U.T @ U, np.eye(s.size), rtol=0, atol=TOL)
    gaps = np.diff(sn[::-1])
    if s.size == 1 or gaps.min() > 1e-6 * scale:
        np.testing.assert_allclose(np.abs(U.T @ Un), np.eye(s.size), rtol=0, atol=1e-8)
    np.testing.assert_allclose(_lapack.singular_values(A), np.linalg.svd(A, compute_uv=False),
                               rtol=0, atol=TOL * scale)
    np.testing.assert_array_equal(A, before)
    assert U.flags.c_contiguous and Vt.flags.c_contiguous
    assert U.shape == (A.shape[0], s.size) and Vt.shape == (s.size, A.shape[1])


def test_same_bits_as_numpy_where_both_bundle_the_same_kernels():
    """On a machine where numpy and scipy agree on a reference case, they agree on all."""
    rng = np.random.default_rng(7)
    cases = [rng.standard_normal(shape) for shape in [(16, 2), (12, 16), (40, 3), (3, 3)]]
    probe = np.linalg.qr(cases[0])[0]
    if not np.array_equal(probe, _lapack.householder_q(cases[0])[0]):
        pytest.skip("numpy and scipy bundle LAPACK builds that round differently here")
    for A in cases:
        if A.shape[0] >= A.shape[1]:
            Q, pivots = _lapack.householder_q(A)
            Qn, Rn = np.linalg.qr(A)
            np.testing.assert_array_equal(Q, Qn)
            np.testing.assert_array_equal(pivots, np.diagonal(Rn))
        for ours, theirs in zip(_lapack.svd_thin(A), np.linalg.svd(A, full_matrices=False),
                                strict=True):
            np.testing.assert_array_equal(ours, theirs)
