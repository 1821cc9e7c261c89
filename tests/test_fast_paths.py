"""The one-matrix and one-row fast paths give the bits of the general (stacked) paths.

The streaming step and the toy models call these on one matrix or one row per step,
where numpy's per-call overhead dominates; each fast path must be the general
computation exactly, since stored results are reproduced byte for byte on one machine.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from grassmann_ssr import manifold, selfexpr


@st.composite
def rows(draw):
    """A weight row of 1 to 130 affinities: signed, non-negative, cancelling or zero."""
    k = draw(st.integers(1, 130))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    row = rng.standard_normal(k) * 10.0 ** draw(st.integers(-6, 6))
    kind = draw(st.sampled_from(["signed", "positive", "cancelling", "zero", "huge"]))
    if kind == "positive":
        row = np.abs(row)
    elif kind == "cancelling":
        row = np.concatenate([row, -row])[:k]
    elif kind == "zero":
        row[:] = 0.0
    elif kind == "huge":
        row[0] = row[-1] = 1e308  # the sums overflow: degenerate
    return row


@given(rows())
def test_one_row_normalisation_is_the_blocks(row):
    C1, deg1 = selfexpr._normalise_rows(row[None, :].copy())
    # The same row as the last row of a block takes the general path.
    C2, deg2 = selfexpr._normalise_rows(np.stack([np.ones_like(row), row]))
    np.testing.assert_array_equal(C1[0], C2[1])
    assert deg1.shape == (1,) and deg1.dtype == bool and deg1[0] == deg2[1]
    if deg1[0]:
        np.testing.assert_array_equal(C1[0], np.eye(row.size)[-1])


@given(st.integers(1, 30), st.integers(1, 6), st.integers(0, 2**32 - 1))
def test_orthonormalize_one_matrix_is_the_stacks(n, r, seed):
    r = min(r, n)
    A = np.random.default_rng(seed).standard_normal((n, r))
    one = manifold.orthonormalize(A)
    stacked = manifold.orthonormalize(np.stack([A, A]))
    np.testing.assert_array_equal(one, stacked[0])
    assert one.flags.c_contiguous


@given(st.integers(1, 12), st.integers(1, 4), st.integers(1, 3), st.integers(0, 2**32 - 1))
def test_mean_of_one_set_is_the_batchs(n, r, k, seed):
    r = min(r, n)
    rng = np.random.default_rng(seed)
    Us = np.stack([manifold.random_point(n, r, rng=rng) for _ in range(k)])
    w = rng.random(k) + 0.1
    one = manifold.mean_proj(Us[None], w[None])
    batch = manifold.mean_proj(np.stack([Us, Us[::-1]]), np.stack([w, w[::-1]]))
    np.testing.assert_allclose(one[0], batch[0], rtol=0, atol=1e-12)
    # The sign convention: each column's entry of largest magnitude is positive.
    cols = np.abs(one[0]).argmax(axis=0)
    assert (one[0][cols, np.arange(r)] > 0).all()
