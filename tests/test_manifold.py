"""Property, oracle and peer-case tests of ``grassmann_ssr.manifold``.

Written from the mathematics (docs/grassmann.md), not from the implementation.
The oracles here are independent of the code under test:

* prescribed principal angles (``strategies.pair_with_angles``);
* mpmath at 50 digits, computed from the actual float64 inputs;
* direct matrix formulas (projectors, Procrustes, determinants), which are
  accurate for generic pairs but not for tiny angles;
* ``scipy.linalg.subspace_angles``, only for angle sets it handles correctly;
* the cases of peers' test suites (scipy, Manifolds.jl, geomstats), ported as
  cases, not as code.
"""

from __future__ import annotations

import math
import re
import sys
import warnings

import mpmath
import numpy as np
import pytest
import scipy
import scipy.linalg
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from grassmann_ssr import manifold as M
from grassmann_ssr.manifold import ConvergenceWarning, NonUniqueMeanWarning
from raised import raised as _message
from strategies import (
    HALF_PI,
    batch_shapes,
    dims,
    draw_angles,
    exp_closed_form,
    grassmann_pairs,
    grassmann_points,
    haar_orthogonal,
    haar_point,
    pair_with_angles,
    seeds,
    tangent_with_norm,
    weights,
)

EPS = np.finfo(np.float64).eps
METRICS = (
    "geodesic",
    "projection",
    "projection_2",
    "chordal",
    "chordal_2",
    "fubini_study",
    "binet_cauchy",
)


# ------------------------------------------------------------------ independent helpers
def proj(U: np.ndarray) -> np.ndarray:
    """Orthogonal projector onto span(U), from a fresh QR (independent of the package)."""
    Q, _ = np.linalg.qr(U)
    return Q @ Q.T


def span_gap(A: np.ndarray, B: np.ndarray) -> float:
    """||P_A - P_B||_2: 0 iff span(A) == span(B); the sine of the largest angle."""
    return float(np.linalg.norm(proj(A) - proj(B), 2))


def is_orthonormal(U: np.ndarray, atol: float = 1e-13) -> bool:
    r = U.shape[-1]
    return bool(np.abs(np.swapaxes(U, -1, -2) @ U - np.eye(r)).max() <= atol)


def log_oracle(U1: np.ndarray, U2: np.ndarray) -> np.ndarray:
    """Grassmann logarithm by Bendokat-Zimmermann-Absil 2024, Alg. 5.3 (one pair).

    Procrustes-align U2 to U1, then H = Q arcsin(S) R^T from the thin SVD of the
    component of the aligned basis orthogonal to U1.
    """
    A, _, Bt = np.linalg.svd(U2.T @ U1)
    Y = U2 @ (A @ Bt)
    Q, s, Rt = np.linalg.svd(Y - U1 @ (U1.T @ Y), full_matrices=False)
    return (Q * np.arcsin(np.clip(s, 0.0, 1.0))) @ Rt


def f_proj(X: np.ndarray, Us: np.ndarray, w: np.ndarray) -> float:
    """sum_i w_i dist_proj(X, U_i)^2 = sum_i w_i (r - ||X^T U_i||_F^2), directly."""
    r = X.shape[1]
    return float(
        sum(wi * (r - np.linalg.norm(X.T @ Ui) ** 2) for wi, Ui in zip(w, Us, strict=True))
    )


def f_geo(X: np.ndarray, Us: np.ndarray, w: np.ndarray) -> float:
    """sum_i w_i dist_geodesic(X, U_i)^2, with the oracle log."""
    return float(
        sum(wi * np.linalg.norm(log_oracle(X, Ui)) ** 2 for wi, Ui in zip(w, Us, strict=True))
    )


# --------------------------------------------------------------------- mpmath oracle
mpmath.mp.dps = 50


def _mp_orth(A: np.ndarray) -> mpmath.matrix:
    """Orthonormal basis of span(A) at 50 digits, from the exact float64 entries."""
    Q, _ = mpmath.qr(mpmath.matrix(A.tolist()))
    return Q[:, : A.shape[1]]


def mp_angles(U1: np.ndarray, U2: np.ndarray) -> list:
    """Principal angles of span(U1), span(U2) at 50 digits, ascending.

    Cosines are the singular values of Q1^T Q2, sines those of Q2 - Q1 Q1^T Q2
    (Q2 the smaller-rank side); the k-th smallest angle pairs the k-th largest
    cosine with the k-th smallest sine. Each angle is taken from the better
    conditioned of arcsin(sine) (below pi/4) and arccos(cosine) (above): at 50
    digits either would do for double-precision targets.
    """
    Q1, Q2 = _mp_orth(U1), _mp_orth(U2)
    if Q1.cols < Q2.cols:
        Q1, Q2 = Q2, Q1
    C = Q1.T * Q2
    cos = sorted(mpmath.svd_r(C, compute_uv=False), reverse=True)
    sin = sorted(mpmath.svd_r(Q2 - Q1 * C, compute_uv=False))
    half = mpmath.sqrt(2) / 2
    return [
        mpmath.asin(min(s, 1)) if s < half else mpmath.acos(min(c, 1))
        for c, s in zip(cos, sin, strict=True)
    ]


def mp_errors(got: np.ndarray, exact: list) -> tuple[np.ndarray, np.ndarray]:
    """Absolute and relative errors of float64 ``got`` against mpmath ``exact``."""
    ab = np.array([float(abs(mpmath.mpf(float(g)) - e)) for g, e in zip(got, exact, strict=True)])
    ex = np.array([float(e) for e in exact])
    rel = np.where(ex > 0, ab / np.where(ex > 0, ex, 1.0), 0.0)
    return ab, rel


# ============================================================== principal angles
@given(grassmann_pairs())
def test_principal_angles_prescribed(pair):
    U1, U2, theta = pair
    got = M.principal_angles(U1, U2)
    assert got.shape == theta.shape
    assert got.dtype == np.float64
    assert np.all(np.diff(got) >= 0), "not ascending"
    assert np.all((got >= 0) & (got <= HALF_PI))
    # rotate=True rounds the bases: theta_exact holds to a few ulps of 1 (strategies docs)
    assert_allclose(got, theta, rtol=0, atol=1e-14)


@given(grassmann_pairs(rotate=False))
def test_principal_angles_axis_aligned_relative(pair):
    # Without rotations the spans are exactly those of theta up to one ulp per angle,
    # so paired sines and cosines must give every angle to high *relative* accuracy,
    # tiny ones included (this is the case scipy 1.17.1 mispairs).
    U1, U2, theta = pair
    got = M.principal_angles(U1, U2)
    assert_allclose(got, theta, rtol=1e-13, atol=0)


@settings(max_examples=40)
@given(grassmann_pairs())
def test_principal_angles_mpmath(pair):
    U1, U2, _ = pair
    exact = mp_angles(U1, U2)
    ab, rel = mp_errors(M.principal_angles(U1, U2), exact)
    assert ab.max(initial=0.0) <= 1e-15, f"abs errors {ab}"
    big = np.array([float(e) for e in exact]) >= 1e-4
    assert rel[big].max(initial=0.0) <= 1e-12, f"rel errors {rel}"


SWEEP = [1e-14, 1e-12, 1e-10, 1e-8, 1e-6, 1e-4, 1e-2, 0.3, 0.7, 1.0, 1.3, 1.5, 1.57, HALF_PI]
MIXED_SETS = [
    [1e-10, 1.4],
    [1e-14, HALF_PI],
    [1e-12, 1e-6, 0.78, 1.5],
    [0.0, 1e-8, HALF_PI - 1e-9],
    [1e-13, 0.785, 0.786, HALF_PI],
]


@pytest.mark.parametrize("angles", [[a] * 2 for a in SWEEP] + MIXED_SETS, ids=str)
def test_principal_angles_mpmath_sweep(angles):
    rng = np.random.default_rng(20261212)
    theta = np.array(angles)
    r = theta.size
    for n in (2 * r, 2 * r + 3):
        U1, U2 = pair_with_angles(theta, n, rng)
        exact = mp_angles(U1, U2)
        got = M.principal_angles(U1, U2)
        ab, rel = mp_errors(got, exact)
        assert ab.max() <= 1e-15, f"n={n}: abs errors {ab}"
        big = np.array([float(e) for e in exact]) >= 1e-4
        assert rel[big].max(initial=0.0) <= 1e-12, f"n={n}: rel errors {rel}"
        # dist_proj = ||sin theta||_2 of the float64 inputs, to the same standard
        dp = mpmath.sqrt(sum(mpmath.sin(e) ** 2 for e in exact))
        ab_d = float(abs(mpmath.mpf(float(M.dist_proj(U1, U2))) - dp))
        assert ab_d <= 1e-15 * np.sqrt(r) and (dp < 1e-4 or ab_d <= 1e-12 * float(dp))


@settings(max_examples=40)
@given(grassmann_pairs())
def test_dist_proj_mpmath(pair):
    U1, U2, _ = pair
    exact = mp_angles(U1, U2)
    dp = mpmath.sqrt(sum(mpmath.sin(e) ** 2 for e in exact))
    err = float(abs(mpmath.mpf(float(M.dist_proj(U1, U2))) - dp))
    assert err <= 1e-15 * np.sqrt(len(exact))
    if dp >= 1e-4:
        assert err <= 1e-12 * float(dp)


@given(grassmann_pairs(kind=("uniform", "tiny", "zero", "equal")))
def test_principal_angles_vs_scipy(pair):
    # scipy.linalg.subspace_angles is right when its mask (cos^2 >= 1/2 on the
    # *descending* cosines) selects the same angles as the descending arcsines:
    # all angles below pi/4 or all above. Mixed sets are left to mpmath.
    U1, U2, theta = pair
    ref = np.sort(scipy.linalg.subspace_angles(U1, U2))
    small = theta < np.pi / 4 - 1e-3
    assume(small.all() or (theta > np.pi / 4 + 1e-3).all())
    assert_allclose(M.principal_angles(U1, U2), ref, rtol=0, atol=1e-13)


def test_mixed_angles_not_mispaired():
    # The peer bug (docs/grassmann.md, G4): for angles [1e-10, 1.4] scipy 1.17.1 pairs
    # its masks with the wrong order and returns 0 for the small angle.
    rng = np.random.default_rng(3)
    theta = np.array([1e-10, 1.4])
    for rotate in (False, True):
        U1, U2 = pair_with_angles(theta, 5, rng, rotate=rotate)
        got = M.principal_angles(U1, U2)
        ab, _ = mp_errors(got, mp_angles(U1, U2))
        assert ab.max() <= 1e-15
        assert abs(got[0] - 1e-10) <= 1e-15


@pytest.mark.skipif(
    not scipy.__version__.startswith("1.17."), reason="documents scipy 1.17's behaviour"
)
def test_scipy_subspace_angles_mispairs_mixed():
    # Evidence for the claim in docs/grassmann.md: scipy returns 0 where the angle is 1e-10.
    U1, U2 = pair_with_angles(np.array([1e-10, 1.4]), 4, np.random.default_rng(0), rotate=False)
    ref = np.sort(scipy.linalg.subspace_angles(U1, U2))
    assert ref[0] < 1e-12 and abs(ref[1] - 1.4) < 1e-12


def test_principal_angles_unequal_ranks():
    rng = np.random.default_rng(11)
    for n, p, q in [(7, 3, 2), (6, 1, 4), (5, 5, 2)]:
        U1, U2 = haar_point(n, p, rng), haar_point(n, q, rng)
        got = M.principal_angles(U1, U2)
        assert got.shape == (min(p, q),)
        ab, _ = mp_errors(got, mp_angles(U1, U2))
        assert ab.max() <= 1e-15
        assert_allclose(M.principal_angles(U2, U1), got, atol=1e-15, rtol=0)


# ---------------------------------------------------------------- scipy's test cases
# Ported cases (values, not code) of scipy's test_subspace_angles,
# scipy/linalg/tests/test_decomp.py (scipy 1.17.1); its 4 x 4 literal comes from
# MATLAB's ``subspace``. Our bases must be orthonormal, so non-orthonormal inputs
# are orthonormalised first (subspace angles depend only on the spans).
SCIPY_X = np.array(
    [
        [0.537667139546100, 0.318765239858981, 3.578396939725760, 0.725404224946106],
        [1.833885014595086, -1.307688296305273, 2.769437029884877, -0.063054873189656],
        [-2.258846861003648, -0.433592022305684, -1.349886940156521, 0.714742903826096],
        [0.862173320368121, 0.342624466538650, 3.034923466331855, -0.204966058299775],
    ]
)


def test_scipy_cases_hadamard():
    H = scipy.linalg.hadamard(8, dtype=float) / np.sqrt(8.0)
    A, B = H[:, :3], H[:, 3:]
    assert_allclose(M.principal_angles(A, B), [HALF_PI] * 3, rtol=0, atol=1e-14)
    assert_allclose(M.principal_angles(B, A), [HALF_PI] * 3, rtol=0, atol=1e-14)
    for x in (A, B):
        assert_allclose(M.principal_angles(x, x), np.zeros(x.shape[1]), rtol=0, atol=1e-14)


@pytest.mark.parametrize(
    ("cols1", "cols2", "expected"),
    [
        ([0, 1], [2, 3], 1.481454682101605),
        ([0, 1], [2], 0.746361174247302),
        ([0, 1, 2], [3], 0.487163718534313),
    ],
)
def test_scipy_cases_literal(cols1, cols2, expected):
    Q1 = M.orthonormalize(SCIPY_X[:, cols1])
    Q2 = M.orthonormalize(SCIPY_X[:, cols2])
    # scipy checks the largest angle (MATLAB's subspace), symmetric in its arguments
    assert_allclose(M.principal_angles(Q1, Q2)[-1], expected, rtol=1e-12)
    assert_allclose(M.principal_angles(Q2, Q1)[-1], expected, rtol=1e-12)


def test_scipy_cases_overlapping_columns():
    Q1 = M.orthonormalize(SCIPY_X[:, :2])
    Q2 = M.orthonormalize(SCIPY_X[:, 1:])
    assert_allclose(M.principal_angles(Q1, Q2), [0.0, 0.328950515907756], atol=1e-12)


def test_scipy_cases_identity_columns():
    A = np.eye(5)[:, [0, 1, 2]]
    B = np.eye(5)[:, [0, 1, 4]]
    assert_allclose(M.principal_angles(A, B), [0.0, 0.0, HALF_PI], rtol=0, atol=1e-15)


# ================================================================= distances
@given(grassmann_pairs())
def test_dist_proj_equals_sine_norm(pair):
    U1, U2, theta = pair
    assert_allclose(M.dist_proj(U1, U2), np.linalg.norm(np.sin(theta)), rtol=0, atol=2e-14)
    assert_allclose(
        M.dist_geodesic(U1, U2), np.linalg.norm(theta), rtol=0, atol=2e-14 * np.sqrt(theta.size)
    )


@given(grassmann_pairs(kind="tiny", rotate=False))
def test_dist_proj_relative_accuracy_small(pair):
    # The sine form is accurate to rounding for nearly equal subspaces; the cosine
    # form sqrt(r - ||U1^T U2||_F^2) would give 0 or ~1e-8 here (docs G5).
    U1, U2, theta = pair
    assume(theta.max() > 0)
    assert_allclose(M.dist_proj(U1, U2), np.linalg.norm(np.sin(theta)), rtol=1e-13)
    assert_allclose(M.dist_geodesic(U1, U2), np.linalg.norm(theta), rtol=1e-13)


@pytest.mark.parametrize("dist_fn", [M.dist_proj, M.dist_geodesic], ids=["proj", "geodesic"])
@given(data=st.data())
def test_metric_axioms(dist_fn, data):
    n, r = data.draw(dims())
    U1, U2, U3 = (data.draw(grassmann_points(n, r)) for _ in range(3))
    rng = np.random.default_rng(data.draw(seeds()))
    d12, d21 = dist_fn(U1, U2), dist_fn(U2, U1)
    # symmetry, identity of indiscernibles (U and UQ are the same point), triangle
    assert d12 >= 0
    assert abs(d12 - d21) <= 1e-14
    assert dist_fn(U1, U1) <= 1e-15 * np.sqrt(r)
    assert dist_fn(U1, U1 @ haar_orthogonal(r, rng)) <= 1e-14
    assert d12 <= dist_fn(U1, U3) + dist_fn(U3, U2) + 1e-13
    if span_gap(U1, U2) > 1e-6:
        assert d12 > 0


@given(grassmann_pairs())
def test_dist_bounds(pair):
    # sin x <= x <= (pi/2) sin x on [0, pi/2] gives dist_proj <= dist_geo <= (pi/2) dist_proj
    U1, U2, _ = pair
    dp, dg = M.dist_proj(U1, U2), M.dist_geodesic(U1, U2)
    # computed independently, each to 1e-15 per angle, so sqrt(r) 1e-15 each (G4, G8)
    tol = 2e-15 * np.sqrt(U1.shape[1])
    assert dp <= dg * (1 + 1e-14) + tol
    assert dg <= HALF_PI * dp * (1 + 1e-14) + tol


def _invariant_quantities(U1: np.ndarray, U2: np.ndarray) -> list[np.ndarray]:
    out = [M.principal_angles(U1, U2), M.dist_proj(U1, U2), M.dist_geodesic(U1, U2)]
    out += [M.dist(U1, U2, metric=m) for m in METRICS]
    out.append(M.projection_kernel(np.stack([U1, U2])))
    return out


@given(grassmann_pairs(kind=("uniform", "mixed", "zero", "tiny")), seeds())
def test_invariance_right_orthogonal(pair, seed):
    U1, U2, _ = pair
    rng = np.random.default_rng(seed)
    r = U1.shape[1]
    before = _invariant_quantities(U1, U2)
    after = _invariant_quantities(U1 @ haar_orthogonal(r, rng), U2 @ haar_orthogonal(r, rng))
    for a, b in zip(before, after, strict=True):
        assert_allclose(b, a, rtol=1e-12, atol=1e-14)


@given(grassmann_pairs(kind=("uniform", "mixed", "zero", "tiny")), seeds())
def test_invariance_left_orthogonal(pair, seed):
    U1, U2, _ = pair
    O = haar_orthogonal(U1.shape[0], np.random.default_rng(seed))
    before = _invariant_quantities(U1, U2)
    after = _invariant_quantities(O @ U1, O @ U2)
    for a, b in zip(before, after, strict=True):
        assert_allclose(b, a, rtol=1e-12, atol=1e-14)


@given(grassmann_pairs(kind=("uniform", "zero", "right", "equal")))
def test_dist_metric_closed_forms(pair):
    # Edelman-Arias-Smith 1998, Sec. 4.3, checked against direct matrix computations
    # (generic angles: the direct forms lose accuracy for tiny angles).
    U1, U2, theta = pair
    P1, P2 = U1 @ U1.T, U2 @ U2.T
    C = U1.T @ U2
    A, _, Bt = np.linalg.svd(C)
    D = U1 @ A - U2 @ Bt.T  # U1 V - U2 W with the principal vectors (Procrustes)
    det = np.linalg.det(C)
    direct = {
        "geodesic": np.linalg.norm(theta),
        "projection": np.linalg.norm(P1 - P2) / np.sqrt(2.0),
        "projection_2": np.linalg.norm(P1 - P2, 2),
        "chordal": np.linalg.norm(D),
        "chordal_2": np.linalg.norm(D, 2),
        "fubini_study": np.arccos(min(abs(det), 1.0)),
        "binet_cauchy": np.sqrt(max(1.0 - det**2, 0.0)),
    }
    for metric, want in direct.items():
        got = M.dist(U1, U2, metric=metric)
        # arccos(|det|) and sqrt(1 - det^2) near det = 1 amplify rounding to sqrt(eps)
        # for tiny angles: the direct forms are the inaccurate side there
        atol = (
            np.sqrt(16 * theta.size * EPS) if metric in ("fubini_study", "binet_cauchy") else 1e-12
        )
        assert_allclose(got, want, rtol=1e-10, atol=atol, err_msg=metric)
    assert M.dist(U1, U2, metric="projection") == pytest.approx(M.dist_proj(U1, U2), abs=1e-15)
    assert M.dist(U1, U2, metric="geodesic") == pytest.approx(M.dist_geodesic(U1, U2), abs=1e-15)
    assert M.dist(U1, U2) == pytest.approx(M.dist_geodesic(U1, U2), abs=1e-15)


@given(grassmann_pairs(kind=("uniform", "tiny", "mixed", "right", "zero")))
def test_dist_metric_angle_forms(pair):
    # The same closed forms written in the principal angles (EAS 1998, Table 4.3).
    U1, U2, th = pair
    want = {
        "projection_2": np.sin(th).max(initial=0.0),
        "chordal": np.linalg.norm(2 * np.sin(th / 2)),
        "chordal_2": (2 * np.sin(th / 2)).max(initial=0.0),
        "fubini_study": np.arccos(np.prod(np.cos(th))) if th.max() > 1e-6 else None,
        "binet_cauchy": np.sqrt(1 - np.prod(np.cos(th)) ** 2) if th.max() > 1e-6 else None,
    }
    for metric, w in want.items():
        if w is not None:
            assert_allclose(M.dist(U1, U2, metric=metric), w, rtol=1e-9, atol=3e-14)


def test_dist_proj_unequal_ranks_is_projector_distance():
    rng = np.random.default_rng(5)
    for n, p, q in [(6, 2, 3), (5, 1, 4), (4, 4, 1)]:
        U1, U2 = haar_point(n, p, rng), haar_point(n, q, rng)
        want = np.linalg.norm(U1 @ U1.T - U2 @ U2.T) / np.sqrt(2.0)
        assert_allclose(M.dist_proj(U1, U2), want, rtol=1e-12)
        assert_allclose(M.dist_proj(U2, U1), want, rtol=1e-12)


@pytest.mark.parametrize("t", [0.0, EPS**0.25 / 8, EPS**0.25])
def test_manifolds_jl_small_distance(t):
    # Ported case of Manifolds.jl (JuliaManifolds/Manifolds.jl issue #586 / PR #588):
    # on G(5, 3), q = exp_p(t X) for a unit tangent X, right-multiplied by a random
    # orthogonal matrix; distance(p, q) must be t within sqrt(eps).
    rng = np.random.default_rng(586)
    p = haar_point(5, 3, rng)
    X = tangent_with_norm(p, rng, 1.0)
    X /= np.linalg.norm(X)
    q = exp_closed_form(p, t * X) @ haar_orthogonal(3, rng)
    assert abs(M.dist_geodesic(p, q) - t) <= np.sqrt(EPS)
    assert abs(M.dist(p, q, metric="geodesic") - t) <= np.sqrt(EPS)
    # and far better than the requirement: the sine form is accurate to rounding
    assert abs(M.dist_geodesic(p, q) - t) <= 1e-15


# ==================================================================== exp / log
@st.composite
def point_and_tangent(draw, max_spectral=1.5):
    n, r = draw(dims(min_n=2))
    assume(n > r)
    rng = np.random.default_rng(draw(seeds()))
    U = haar_point(n, r, rng)
    s = draw(st.floats(0.0, max_spectral))
    return U, tangent_with_norm(U, rng, s)


@given(point_and_tangent())
def test_log_exp_roundtrip(UH):
    U, H = UH
    X = M.exp(U, H)
    assert X.shape == U.shape and is_orthonormal(X)
    # log is Lipschitz with constant ~ 1/cos(||H||_2) <= 1/cos(1.5) ~ 14 here
    assert_allclose(M.log(U, X), H, rtol=0, atol=1e-12)
    assert_allclose(M.dist_geodesic(U, X), np.linalg.norm(H), rtol=1e-12, atol=1e-14)


@given(point_and_tangent(max_spectral=3.0))
def test_exp_closed_form(UH):
    # exp agrees with EAS Thm 2.3 as a subspace, for any tangent (beyond pi/2 too)
    U, H = UH
    X = M.exp(U, H)
    assert is_orthonormal(X)
    assert span_gap(X, exp_closed_form(U, H)) <= 1e-12


@given(grassmann_points(), seeds())
def test_log_self_is_zero(U, seed):
    r = U.shape[1]
    assert np.abs(M.log(U, U)).max() <= 1e-15
    assert np.abs(M.log(U, U @ haar_orthogonal(r, np.random.default_rng(seed)))).max() <= 1e-14


@given(grassmann_pairs())
def test_log_properties(pair):
    # log(U1, U2) is horizontal, has singular values = principal angles, and
    # exp(U1, log(U1, U2)) spans U2, also at and near the cut locus.
    U1, U2, theta = pair
    H = M.log(U1, U2)
    assert np.abs(U1.T @ H).max() <= 1e-14
    assert_allclose(np.sort(np.linalg.svd(H, compute_uv=False)), theta, rtol=0, atol=1e-14)
    assert abs(np.linalg.norm(H) - M.dist_geodesic(U1, U2)) <= 1e-14
    assert span_gap(M.exp(U1, H), U2) <= 1e-13


@given(grassmann_pairs(kind=("uniform", "tiny", "mixed", "zero")))
def test_log_matches_oracle(pair):
    # Away from the cut locus log is unique, so it equals BZA Alg. 5.3 computed here.
    U1, U2, theta = pair
    assume(theta.max(initial=0) < 1.5)
    assert_allclose(M.log(U1, U2), log_oracle(U1, U2), rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "theta",
    [
        [0.3, HALF_PI - 1e-9],
        [HALF_PI - 1e-9],
        # a cluster of distinct angles near pi/2: their sines are equal to rounding,
        # so the sine-side singular vectors cannot pair them with their cosines (G12)
        [HALF_PI - 1e-11, HALF_PI - 2e-11],
        [0.2, HALF_PI - 1.6e-7, HALF_PI - 3e-12],
    ],
    ids=str,
)
def test_log_near_cut_locus_accurate(theta):
    # arctan2(sin, cos) keeps angles near pi/2 accurate (docs G12)
    theta = np.array(theta)
    for seed in range(10):
        U1, U2 = pair_with_angles(theta, 2 * theta.size + 1, np.random.default_rng(seed))
        s = np.sort(np.linalg.svd(M.log(U1, U2), compute_uv=False))
        ab, _ = mp_errors(s, mp_angles(U1, U2))
        assert ab.max() <= 1e-14, f"seed {seed}: errors {ab}"


def test_geomstats_exp_cases():
    # Ported cases of geomstats tests/test_grassmannian.py (projector exp of pi/2
    # rotations): exp at span(e1, e2) of the tangent induced by the x-z rotation
    # generator r_y gives span(e2, e3); at span(e2, e3) with r_z it gives span(e1, e3).
    e = np.eye(3)
    r_y = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    r_z = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    U_xy, U_yz = e[:, [0, 1]], e[:, [1, 2]]
    H1 = HALF_PI * project_horizontal(U_xy, r_y @ U_xy)
    H2 = HALF_PI * project_horizontal(U_yz, r_z @ U_yz)
    p_yz, p_xz = np.diag([0.0, 1.0, 1.0]), np.diag([1.0, 0.0, 1.0])
    X1, X2 = M.exp(U_xy, H1), M.exp(U_yz, H2)
    assert_allclose(X1 @ X1.T, p_yz, atol=1e-15)
    assert_allclose(X2 @ X2.T, p_xz, atol=1e-15)
    # the batched call gives both at once (geomstats' second case)
    Xb = M.exp(np.stack([U_xy, U_yz]), np.stack([H1, H2]))
    assert_allclose(Xb @ np.swapaxes(Xb, -1, -2), np.stack([p_yz, p_xz]), atol=1e-15)


def project_horizontal(U, Z):
    return Z - U @ (U.T @ Z)


@given(grassmann_pairs(kind=("uniform", "tiny", "mixed", "zero")), st.floats(0.0, 1.0))
def test_geodesic_endpoints_and_speed(pair, s):
    U1, U2, theta = pair
    assume(theta.max(initial=0) < 1.5)
    d = M.dist_geodesic(U1, U2)
    assert span_gap(M.geodesic(U1, U2, 0.0), U1) <= 1e-14
    assert span_gap(M.geodesic(U1, U2, 1.0), U2) <= 1e-13
    G = M.geodesic(U1, U2, [0.0, s, 1.0])
    assert G.shape == (3, *U1.shape)
    # constant speed: d(g(a), g(b)) = |a - b| d(U1, U2)
    assert abs(M.dist_geodesic(U1, G[1]) - s * d) <= 1e-12
    assert abs(M.dist_geodesic(G[1], U2) - (1 - s) * d) <= 1e-12


def test_geodesic_t_array_batched():
    # documented semantics: an array t of shape T gives (*T, *batch, n, r)
    rng = np.random.default_rng(31)
    pairs = [pair_with_angles(np.array([0.2, 1.1]), 5, rng) for _ in range(3)]
    U1 = np.stack([p[0] for p in pairs])
    U2 = np.stack([p[1] for p in pairs])
    t = np.array([[0.0, 0.25], [0.5, 1.0]])
    G = M.geodesic(U1, U2, t)
    assert G.shape == (2, 2, 3, 5, 2)
    for i, j, b in np.ndindex(2, 2, 3):
        single = M.geodesic(U1[b], U2[b], t[i, j])
        assert_allclose(G[i, j, b], single, rtol=1e-12, atol=1e-13)
        d = M.dist_geodesic(U1[b], single)
        assert abs(d - t[i, j] * M.dist_geodesic(U1[b], U2[b])) <= 1e-13


@given(st.data())
def test_project_tangent_idempotent(data):
    n, r = data.draw(dims())
    U = data.draw(grassmann_points(n, r))
    rng = np.random.default_rng(data.draw(seeds()))
    Z = rng.standard_normal((n, r)) * 10.0 ** rng.uniform(-3, 3)
    H = M.project_tangent(U, Z)
    scale = max(np.abs(Z).max(), 1.0)
    assert np.abs(U.T @ H).max() <= 1e-14 * scale
    assert_allclose(M.project_tangent(U, H), H, rtol=0, atol=1e-14 * scale)
    assert_allclose(H, Z - U @ (U.T @ Z), rtol=0, atol=1e-14 * scale)


# ====================================================== constructors and helpers
def test_random_point_reproducible_and_orthonormal():
    a = M.random_point(7, 3, size=(4, 2), rng=123)
    b = M.random_point(7, 3, size=(4, 2), rng=np.random.default_rng(123))
    assert a.shape == (4, 2, 7, 3)
    assert a.tobytes() == b.tobytes()
    assert is_orthonormal(a)
    assert not np.array_equal(a, M.random_point(7, 3, size=(4, 2), rng=124))
    assert M.random_point(4, 2, rng=0).shape == (4, 2)


def test_random_point_is_haar():
    # E[U U^T] = (r/n) I for Haar points, and the law is invariant under O
    X = M.random_point(4, 2, size=4000, rng=7)
    mean_p = np.einsum("kir,kjr->ij", X, X) / X.shape[0]
    assert np.abs(mean_p - 0.5 * np.eye(4)).max() < 0.03


def test_random_tangent():
    U = M.random_point(6, 2, rng=1)
    H = M.random_tangent(U, rng=2, scale=3.0)
    assert H.shape == U.shape
    assert np.abs(U.T @ H).max() <= 1e-13
    assert M.random_tangent(U, rng=2, scale=3.0).tobytes() == H.tobytes()
    # E||H||_F^2 = scale^2 r (n - r)
    Hs = M.random_tangent(np.broadcast_to(U, (3000, 6, 2)), rng=3, scale=3.0)
    ms = np.mean(np.sum(Hs**2, axis=(-2, -1)))
    assert abs(ms / (9.0 * 2 * 4) - 1.0) < 0.05


@given(st.data())
def test_orthonormalize(data):
    n, r = data.draw(dims())
    rng = np.random.default_rng(data.draw(seeds()))
    A = rng.standard_normal((n, r))
    Q = M.orthonormalize(A)
    assert is_orthonormal(Q)
    R = Q.T @ A
    assert_allclose(np.tril(R, -1), 0.0, atol=1e-12)
    assert np.all(np.diag(R) > 0)
    assert_allclose(Q @ R, A, atol=1e-12)


def test_projector_and_check_basis():
    U = M.random_point(5, 2, size=3, rng=4)
    P = M.projector(U)
    assert P.shape == (3, 5, 5)
    assert_allclose(P, np.swapaxes(P, -1, -2), atol=0)
    assert_allclose(P @ P, P, atol=1e-15)
    assert_allclose(np.trace(P, axis1=-2, axis2=-1), 2.0, atol=1e-14)
    out = M.check_basis(U.astype(np.float32), atol=1e-5)
    assert out.dtype == np.float64
    with pytest.raises(ValueError, match=r"\bV\b"):
        M.check_basis(2.0 * U, name="V")


def test_float32_inputs_give_float64():
    U1, U2 = pair_with_angles(np.array([0.1, 0.7]), 5, np.random.default_rng(0))
    a32 = M.principal_angles(U1.astype(np.float32), U2.astype(np.float32))
    assert a32.dtype == np.float64
    assert_allclose(a32, [0.1, 0.7], atol=1e-6)
    assert M.dist_proj(U1.astype(np.float32), U2).dtype == np.float64


# ============================================================ projection kernel
@given(st.data())
def test_projection_kernel_matches_loop(data):
    n, r = data.draw(dims())
    k, l = data.draw(st.integers(1, 5)), data.draw(st.integers(1, 4))
    q = data.draw(st.integers(1, n))
    Us = data.draw(grassmann_points(n, r, batch_shape=(k,)))
    Vs = data.draw(grassmann_points(n, q, batch_shape=(l,)))
    K = M.projection_kernel(Us, Vs)
    loop = np.array([[np.linalg.norm(U.T @ V) ** 2 for V in Vs] for U in Us])
    assert K.shape == (k, l)
    assert_allclose(K, loop, rtol=1e-13, atol=1e-14)
    Kuu = M.projection_kernel(Us)
    assert_allclose(Kuu, Kuu.T, atol=1e-14)
    assert_allclose(np.diag(Kuu), r, atol=1e-13)
    # a positive semidefinite Gram matrix (Hamm and Lee 2008), and K = r - dist_proj^2
    assert np.linalg.eigvalsh(Kuu).min() >= -1e-12
    assert_allclose(Kuu, r - M.dist_proj(Us[:, None], Us[None, :]) ** 2, atol=1e-12)


def test_projection_kernel_batched():
    Us = M.random_point(6, 2, size=(2, 3, 4), rng=5)
    Vs = M.random_point(6, 3, size=(2, 1, 5), rng=6)
    K = M.projection_kernel(Us, Vs)
    assert K.shape == (2, 3, 4, 5)
    for b in np.ndindex(2, 3):
        assert_allclose(K[b], M.projection_kernel(Us[b], Vs[b[0], 0]), rtol=1e-13, atol=1e-14)


# ====================================================================== means
@st.composite
def point_sets(draw, spread=(0.05, 1.2), max_k=5, min_n=2):
    """k points around a random centre (geodesic radius up to ~spread), with weights."""
    n, r = draw(dims(max_n=8, min_n=min_n))
    assume(n > r)
    k = draw(st.integers(1, max_k))
    rng = np.random.default_rng(draw(seeds()))
    C = haar_point(n, r, rng)
    rad = rng.uniform(*spread)
    Us = np.stack(
        [
            exp_closed_form(C, tangent_with_norm(C, rng, rad * rng.uniform(0.1, 1.0)))
            @ haar_orthogonal(r, rng)
            for _ in range(k)
        ]
    )
    return Us, draw(weights(k))


@given(point_sets(spread=(0.05, 1.5)), seeds())
def test_mean_proj_minimises(sample, seed):
    Us, w = sample
    rng = np.random.default_rng(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NonUniqueMeanWarning)
        X = M.mean_proj(Us, w)
    n, r = X.shape
    assert is_orthonormal(X)
    fX = f_proj(X, Us, w)
    scale = 1e-12 * max(w.sum(), 1.0)
    # against perturbations exp_X(eps H) and random competitors
    for eps in (1e-6, 1e-3, 1e-1):
        for _ in range(3):
            Y = exp_closed_form(X, tangent_with_norm(X, rng, eps))
            assert f_proj(Y, Us, w) >= fX - scale
    for _ in range(5):
        assert f_proj(haar_point(n, r, rng), Us, w) >= fX - scale
    for U in Us:
        assert f_proj(U, Us, w) >= fX - scale


@given(point_sets(spread=(0.05, 1.5)))
def test_mean_proj_matches_eigen_oracle(sample):
    # Ky Fan: the minimiser spans the top-r eigenvectors of sum_i w_i P_i (formed here)
    Us, w = sample
    S = sum(wi * U @ U.T for wi, U in zip(w, Us, strict=True))
    lam, V = np.linalg.eigh(S)
    r = Us.shape[-1]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NonUniqueMeanWarning)
        X = M.mean_proj(Us, w)
    assert abs(f_proj(X, Us, w) - f_proj(V[:, -r:], Us, w)) <= 1e-12 * max(w.sum(), 1.0)
    gap = (lam[-r] - lam[-r - 1]) / lam[-1]
    if gap > 1e-6:
        assert span_gap(X, V[:, -r:]) <= 1e-12 / gap


@given(point_sets(), seeds())
def test_mean_proj_basis_invariant(sample, seed):
    Us, w = sample
    rng = np.random.default_rng(seed)
    n, r = Us.shape[-2:]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NonUniqueMeanWarning)
        X, info = M.mean_proj(Us, w, return_info=True)
        assume(bool(np.all(info.gap > 1e-6)))
        Qs = np.stack([haar_orthogonal(r, rng) for _ in Us])
        X_right = M.mean_proj(Us @ Qs, w)
        O = haar_orthogonal(n, rng)
        X_left = M.mean_proj(O @ Us, w)
        X_scaled = M.mean_proj(Us, 7.5 * w)
    tol = 1e-12 / float(info.gap)
    assert span_gap(X_right, X) <= tol
    assert span_gap(X_left, O @ X) <= tol
    assert span_gap(X_scaled, X) <= tol


@given(grassmann_points(), st.integers(1, 5), seeds())
def test_mean_proj_of_equal_points(U, k, seed):
    rng = np.random.default_rng(seed)
    r = U.shape[1]
    Us = np.stack([U @ haar_orthogonal(r, rng) for _ in range(k)])
    w = rng.uniform(0.1, 1.0, k)
    with warnings.catch_warnings():
        warnings.simplefilter("error", NonUniqueMeanWarning)
        X = M.mean_proj(Us, w)
        Xu = M.mean_proj(Us)
    # Rounding: the SVD of the stacked bases and the explicit projectors of span_gap
    # each carry O(n eps); the dev profile found 1.08e-14 at n = 7, r = 6.
    tol = 20 * U.shape[0] * EPS
    assert span_gap(X, U) <= tol
    assert span_gap(Xu, U) <= tol


def test_mean_proj_zero_weight_ignores_point():
    rng = np.random.default_rng(8)
    Us = np.stack([haar_point(6, 2, rng) for _ in range(4)])
    w = np.array([0.3, 0.0, 0.5, 0.2])
    X = M.mean_proj(Us, w)
    X3 = M.mean_proj(Us[[0, 2, 3]], w[[0, 2, 3]])
    assert span_gap(X, X3) <= 1e-13


@pytest.mark.parametrize("n", [2, 3, 5])
def test_mean_proj_nonunique_warns(n):
    # Two orthogonal lines with equal weights: sum_i w_i P_i has a double top
    # eigenvalue, every line in their plane is a minimiser.
    e = np.eye(n)
    Us = np.stack([e[:, [0]], e[:, [1]]])
    with pytest.warns(NonUniqueMeanWarning):
        X, info = M.mean_proj(Us, [1.0, 1.0], return_info=True)
    assert not bool(np.all(info.unique))
    assert is_orthonormal(X)
    # still a minimiser: f = 1/2 + 1/2 - ||X^T e1||^2 - ||X^T e2||^2 = 1 when X in the plane
    assert f_proj(X, Us, np.array([0.5, 0.5])) <= 0.5 + 1e-14


def test_mean_proj_unique_does_not_warn():
    e = np.eye(3)
    Us = np.stack([e[:, [0]], e[:, [1]]])
    with warnings.catch_warnings():
        warnings.simplefilter("error", NonUniqueMeanWarning)
        X = M.mean_proj(Us, [0.6, 0.4])
        Xsq = M.mean_proj(np.stack([np.eye(3), np.eye(3)[:, [2, 0, 1]]]))  # n == r
    assert span_gap(X, e[:, [0]]) <= 1e-14
    assert Xsq.shape == (3, 3) and is_orthonormal(Xsq)


@settings(max_examples=30)
@given(point_sets(spread=(0.05, 0.6)))
def test_karcher_mean_gradient_vanishes(sample):
    Us, w = sample
    X, info = M.karcher_mean(Us, w, return_info=True)
    assert is_orthonormal(X)
    assert bool(np.all(info.converged))
    wn = w / w.sum()
    grad = sum(wi * log_oracle(X, U) for wi, U in zip(wn, Us, strict=True))
    assert np.linalg.norm(grad) <= 1e-10
    # and it minimises the weighted sum of squared geodesic distances locally
    rng = np.random.default_rng(0)
    fX = f_geo(X, Us, wn)
    for _ in range(3):
        Y = exp_closed_form(X, tangent_with_norm(X, rng, 1e-3))
        assert f_geo(Y, Us, wn) >= fX - 1e-12


@given(grassmann_points(), st.integers(1, 4), seeds())
def test_karcher_mean_of_equal_points(U, k, seed):
    rng = np.random.default_rng(seed)
    r = U.shape[1]
    Us = np.stack([U @ haar_orthogonal(r, rng) for _ in range(k)])
    X = M.karcher_mean(Us)
    assert span_gap(X, U) <= 1e-13
    assert span_gap(X, M.mean_proj(Us)) <= 1e-13


def test_karcher_mean_reports_nonconvergence():
    rng = np.random.default_rng(12)
    C = haar_point(6, 2, rng)
    Us = np.stack([exp_closed_form(C, tangent_with_norm(C, rng, 1.0)) for _ in range(4)])
    init = exp_closed_form(C, tangent_with_norm(C, rng, 0.5))
    with pytest.warns(ConvergenceWarning):
        _, info = M.karcher_mean(Us, init=init, max_iter=1, return_info=True)
    assert not bool(np.all(info.converged))
    assert int(np.max(info.iterations)) == 1


# ============================================================== batching
@given(st.data())
@settings(max_examples=30)
def test_batched_equals_stack(data):
    n, r = data.draw(dims(min_n=2))
    assume(n > r)
    shape = data.draw(batch_shapes())
    rng = np.random.default_rng(data.draw(seeds()))
    size = (*shape,)
    U1 = np.empty((*size, n, r))
    U2 = np.empty((*size, n, r))
    H = np.empty((*size, n, r))
    for idx in np.ndindex(*size):
        th = draw_angles("uniform", r, n, rng) * 0.9
        U1[idx], U2[idx] = pair_with_angles(th, n, rng)
        H[idx] = tangent_with_norm(U1[idx], rng, rng.uniform(0, 1.4))
    k = 3
    Us = np.stack([U1, U2, M.exp(U1, 0.5 * H)], axis=-3) if size else np.stack([U1, U2, U2])
    w = rng.uniform(0.1, 1.0, (*size, k))
    batched = {
        "principal_angles": M.principal_angles(U1, U2),
        "dist_proj": M.dist_proj(U1, U2),
        "dist_geodesic": M.dist_geodesic(U1, U2),
        **{f"dist_{m}": M.dist(U1, U2, metric=m) for m in METRICS},
        "exp": M.exp(U1, H),
        "log": M.log(U1, U2),
        "geodesic": M.geodesic(U1, U2, 0.3),
        "project_tangent": M.project_tangent(U1, H + U1),
        "projector": M.projector(U1),
        "projection_kernel": M.projection_kernel(Us),
        "mean_proj": M.mean_proj(Us, w),
        "karcher_mean": M.karcher_mean(Us, w),
    }
    for idx in np.ndindex(*size):
        single = {
            "principal_angles": M.principal_angles(U1[idx], U2[idx]),
            "dist_proj": M.dist_proj(U1[idx], U2[idx]),
            "dist_geodesic": M.dist_geodesic(U1[idx], U2[idx]),
            **{f"dist_{m}": M.dist(U1[idx], U2[idx], metric=m) for m in METRICS},
            "exp": M.exp(U1[idx], H[idx]),
            "log": M.log(U1[idx], U2[idx]),
            "geodesic": M.geodesic(U1[idx], U2[idx], 0.3),
            "project_tangent": M.project_tangent(U1[idx], H[idx] + U1[idx]),
            "projector": M.projector(U1[idx]),
            "projection_kernel": M.projection_kernel(Us[idx]),
            "mean_proj": M.mean_proj(Us[idx], w[idx]),
            "karcher_mean": M.karcher_mean(Us[idx], w[idx]),
        }
        for name, val in single.items():
            assert_allclose(batched[name][idx], val, rtol=1e-12, atol=1e-13, err_msg=name)


def test_broadcasting_leading_axes():
    U1 = M.random_point(5, 2, size=(2, 1), rng=1)
    U2 = M.random_point(5, 2, size=(1, 3), rng=2)
    d = M.dist_proj(U1, U2)
    assert d.shape == (2, 3)
    for i, j in np.ndindex(2, 3):
        assert_allclose(d[i, j], M.dist_proj(U1[i, 0], U2[0, j]), rtol=1e-13, atol=1e-15)
    assert M.principal_angles(U1, U2[0, 0]).shape == (2, 1, 2)
    # weights broadcast against the leading axes of Us
    Us = M.random_point(5, 2, size=(4, 3), rng=3)
    w = np.array([1.0, 2.0, 3.0])
    X = M.mean_proj(Us, w)
    assert X.shape == (4, 5, 2)
    assert_allclose(X[1], M.mean_proj(Us[1], w), atol=1e-13)


# ============================================================ bad input
U52 = haar_point(5, 2, np.random.default_rng(0))
V52 = haar_point(5, 2, np.random.default_rng(1))
U62 = haar_point(6, 2, np.random.default_rng(2))
NAN52 = U52.copy()
NAN52[0, 0] = np.nan
INF52 = U52.copy()
INF52[1, 1] = np.inf
STACK2 = np.stack([U52, V52])
STACK3 = np.stack([U52, V52, U52])
BAD_CASES = [
    # (call, regex naming the argument)
    ("principal_angles 1-D", lambda: M.principal_angles(np.ones(5), V52), r"U1.*\(5,\)"),
    ("principal_angles n<r", lambda: M.principal_angles(np.ones((3, 5)), V52), r"U1.*\(3, 5\)"),
    ("dist_proj n<r U2", lambda: M.dist_proj(U52, np.ones((3, 5))), r"U2.*\(3, 5\)"),
    ("dist_proj nan", lambda: M.dist_proj(NAN52, V52), r"U1: expected finite entries"),
    ("dist_proj overflowing entries", lambda: M.dist_proj(1e200 * U52, V52),
     r"U1: expected orthonormal columns .* overflow"),
    ("dist_geodesic inf", lambda: M.dist_geodesic(U52, INF52), r"U2"),
    ("dist_proj non-orthonormal", lambda: M.dist_proj(2.0 * U52, V52), r"U1"),
    ("dist_geodesic non-orthonormal", lambda: M.dist_geodesic(U52, U52 + 0.1), r"U2"),
    ("dist_proj mismatched n", lambda: M.dist_proj(U52, U62), r"U1|U2"),
    ("dist_proj no broadcast", lambda: M.dist_proj(STACK2, STACK3), r"U1|U2"),
    ("dist metric", lambda: M.dist(U52, V52, metric="nope"), r"metric"),
    ("dist unequal ranks geodesic", lambda: M.dist_geodesic(U52, U52[:, :1]), r"U1|U2"),
    ("exp non-orthonormal", lambda: M.exp(2.0 * U52, np.zeros((5, 2))), r"\bU\b"),
    ("exp H shape", lambda: M.exp(U52, np.zeros((5, 3))), r"\bH\b"),
    ("exp H nan", lambda: M.exp(U52, np.full((5, 2), np.nan)), r"\bH\b"),
    ("exp H not tangent", lambda: M.exp(U52, U52), r"\bH\b"),
    ("log mismatched n", lambda: M.log(U52, U62), r"U1|U2"),
    ("log non-orthonormal", lambda: M.log(U52, 3.0 * V52), r"U2"),
    ("geodesic t nan", lambda: M.geodesic(U52, V52, np.nan), r"\bt\b"),
    ("project_tangent Z shape", lambda: M.project_tangent(U52, np.zeros((6, 2))), r"\bZ\b"),
    ("project_tangent U", lambda: M.project_tangent(np.ones(5), np.zeros((5, 2))), r"\bU\b"),
    ("projector nan", lambda: M.projector(NAN52), r"\bU\b"),
    ("orthonormalize rank", lambda: M.orthonormalize(np.ones((4, 2))), r"\bA\b"),
    ("orthonormalize inf", lambda: M.orthonormalize(INF52), r"\bA\b"),
    ("random_point n<r", lambda: M.random_point(2, 3), r"\bn\b|\br\b"),
    ("random_tangent U", lambda: M.random_tangent(2.0 * U52), r"\bU\b"),
    ("kernel Us ndim", lambda: M.projection_kernel(U52), r"Us"),
    ("kernel Vs n", lambda: M.projection_kernel(STACK2, U62[None]), r"Vs"),
    ("kernel non-orthonormal", lambda: M.projection_kernel(2.0 * STACK2), r"Us"),
    ("mean_proj negative weights", lambda: M.mean_proj(STACK2, [1.0, -1.0]), r"weights"),
    ("mean_proj zero weights", lambda: M.mean_proj(STACK2, [0.0, 0.0]), r"weights"),
    ("mean_proj nan weights", lambda: M.mean_proj(STACK2, [np.nan, 1.0]), r"weights"),
    ("mean_proj weights shape", lambda: M.mean_proj(STACK2, [1.0, 1.0, 1.0]), r"weights"),
    ("mean_proj Us ndim", lambda: M.mean_proj(U52), r"Us"),
    ("mean_proj non-orthonormal", lambda: M.mean_proj(2.0 * STACK2), r"Us"),
    ("karcher negative weights", lambda: M.karcher_mean(STACK2, [-1.0, 2.0]), r"weights"),
    ("karcher zero weights", lambda: M.karcher_mean(STACK2, [0.0, 0.0]), r"weights"),
    ("karcher init n", lambda: M.karcher_mean(STACK2, init=U62), r"init"),
    ("karcher max_iter", lambda: M.karcher_mean(STACK2, max_iter=0), r"max_iter"),
    ("karcher tol", lambda: M.karcher_mean(STACK2, tol=-1.0), r"\btol\b"),
    ("check_basis name", lambda: M.check_basis(NAN52, name="Y7"), r"Y7"),
]


@pytest.mark.parametrize(
    ("call", "pattern"), [c[1:] for c in BAD_CASES], ids=[c[0] for c in BAD_CASES]
)
def test_bad_input_raises_named_value_error(call, pattern):
    with pytest.raises(ValueError, match=pattern):
        call()


def test_bad_input_messages_say_expected_and_got():
    # "what was expected and what came" (CONTRACT.md): the shape that came is echoed
    with pytest.raises(ValueError, match=r"U1") as exc:
        M.dist_proj(np.ones((3, 5)), V52)
    msg = str(exc.value)
    assert re.search(r"expect", msg, re.IGNORECASE) and "(3, 5)" in msg


def _readonly(a):
    a = np.array(a, dtype=np.float64, copy=True)
    a.setflags(write=False)
    return a


def test_no_input_mutation():
    rng = np.random.default_rng(21)
    U1, U2 = pair_with_angles(np.array([0.2, 0.9]), 6, rng)
    H = tangent_with_norm(U1, rng, 0.8)
    Us = np.stack([U1, U2, exp_closed_form(U1, H)])
    w = np.array([0.2, 0.5, 0.3])
    Z = rng.standard_normal(U1.shape)
    args = {"U1": U1, "U2": U2, "H": H, "Us": Us, "w": w, "Z": Z}
    copies = {k: v.copy() for k, v in args.items()}
    ro = {k: _readonly(v) for k, v in args.items()}  # in-place writes would raise here
    for a in (args, ro):
        M.principal_angles(a["U1"], a["U2"])
        M.dist_proj(a["U1"], a["U2"])
        M.dist_geodesic(a["U1"], a["U2"])
        for m in METRICS:
            M.dist(a["U1"], a["U2"], metric=m)
        M.exp(a["U1"], a["H"])
        M.log(a["U1"], a["U2"])
        M.geodesic(a["U1"], a["U2"], 0.4)
        M.project_tangent(a["U1"], a["Z"])
        M.projector(a["U1"])
        M.check_basis(a["U1"])
        M.orthonormalize(a["Z"])
        M.random_tangent(a["U1"], rng=0)
        M.projection_kernel(a["Us"])
        M.projection_kernel(a["Us"], a["Us"])
        M.mean_proj(a["Us"], a["w"])
        M.karcher_mean(a["Us"], a["w"], init=a["U1"])
    for k in args:
        assert np.array_equal(args[k], copies[k]), k


# ------------------------------------------------------- mean_proj(check=False), check_basis
@given(point_sets(spread=(0.05, 1.5)))
@settings(max_examples=30)
def test_mean_proj_unchecked_equals_checked(sample):
    Us, w = sample
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NonUniqueMeanWarning)
        a, info_a = M.mean_proj(Us, w, return_info=True)
        b, info_b = M.mean_proj(Us, w, return_info=True, check=False)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(info_a.eigenvalues, info_b.eigenvalues)


def test_mean_proj_unchecked_still_checks_shapes_but_not_values():
    Us = np.stack([np.eye(3)[:, :1], np.eye(3)[:, 1:2]])
    with pytest.raises(ValueError, match=r"weights: expected shape \(\.\.\., 2\)"):
        M.mean_proj(Us, [1.0, 2.0, 3.0], check=False)
    with pytest.raises(ValueError, match=r"Us: expected orthonormal columns"):
        M.mean_proj(2 * Us)
    with pytest.warns(NonUniqueMeanWarning):  # two orthogonal lines, equal weights: a tie
        M.mean_proj(2 * Us, check=False)  # the caller's contract: no check, no error


@pytest.mark.parametrize("layout", ["C", "F", "stack", "float32"])
def test_check_basis_tolerance_is_the_same_for_every_layout(layout):
    # The Gram matrix of one C-contiguous float64 matrix comes from a BLAS gemm, the
    # others from matmul: the accept/reject decision must not depend on the route.
    rng = np.random.default_rng(3)
    U = M.random_point(200, 4, rng=rng)
    atol = float(np.sqrt(np.finfo(np.float32 if layout == "float32" else np.float64).eps))
    for factor, ok in ((1 + 0.4 * atol, True), (1 + 0.6 * atol, False)):
        V = U.copy()
        V[:, 0] *= factor  # |U^T U - I| = factor^2 - 1 ~ 2 (factor - 1) at (0, 0)
        if layout == "F":
            V = np.asfortranarray(V)
        elif layout == "stack":
            V = np.stack([U, V])
        elif layout == "float32":
            V = V.astype(np.float32)
        if ok:
            M.check_basis(V)
        else:
            with pytest.raises(ValueError, match="expected orthonormal columns"):
                M.check_basis(V)


def test_check_basis_suggests_orthonormalize():
    with pytest.raises(ValueError, match=r"got 3; manifold.orthonormalize gives an orthonormal "
                                         r"basis of the same span$"):
        M.check_basis(2 * np.eye(3)[:, :2])


# ---------------------------------------------------------------------------
# Diagnostics and checks that a mutation run (docs/mutation.md) found untested
# ---------------------------------------------------------------------------


# Under mutmut (docs/mutation.md) a trampoline frame sits between a test and the function
# it calls, so a warning's stack level points into mutmut there: not checked in that case.
UNDER_MUTMUT = "mutmut" in sys.modules


def _spread_set(seed: int = 12, k: int = 4, radius: float = 0.3):
    rng = np.random.default_rng(seed)
    C = haar_point(6, 2, rng)
    Us = np.stack([exp_closed_form(C, tangent_with_norm(C, rng, radius)) for _ in range(k)])
    return Us, rng.uniform(0.2, 1.0, k)


def test_karcher_info_counts_iterations_and_reports_the_gradient():
    Us, w = _spread_set()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # converged: no warning
        X, info = M.karcher_mean(Us, w, return_info=True)
        # The count is the number of steps needed: one fewer does not converge ...
        steps = int(info.iterations)
        assert steps > 1 and bool(info.converged)
        X2 = M.karcher_mean(Us, w, max_iter=steps)
    np.testing.assert_array_equal(X2, X)
    with pytest.warns(ConvergenceWarning) as rec:
        M.karcher_mean(Us, w, max_iter=steps - 1)
    # ... and the warning points at the caller.
    assert rec[0].filename == __file__ or UNDER_MUTMUT
    wn = w / w.sum()
    grad = sum(wi * log_oracle(X, U) for wi, U in zip(wn, Us, strict=True))
    assert float(info.grad_norm) <= 1e-12
    assert abs(float(info.grad_norm) - np.linalg.norm(grad)) <= 1e-13


def test_karcher_mean_refuses_a_zero_tolerance():
    with pytest.raises(ValueError, match=r"\btol\b"):
        M.karcher_mean(STACK2, tol=0.0)


def test_mean_info_eigenvalues_gap_and_default_weights():
    e = np.eye(3)
    Us = np.stack([e[:, [0]], e[:, [1]]])
    # sum_i w_i P_i = diag(0.6, 0.4, 0): eigenvalues r and r + 1 = 1 and 2.
    X, info = M.mean_proj(Us, [3.0, 2.0], return_info=True)
    assert_allclose(info.eigenvalues, [0.6, 0.4], rtol=1e-14)
    assert float(info.gap) == pytest.approx(1.0 / 3.0, rel=1e-13) and bool(info.unique)
    assert span_gap(X, e[:, [0]]) <= 1e-14
    # Default weights are uniform and normalised: diag(1/2, 1/2, 0), an exact tie,
    # which stays a tie with tie_rtol = 0 (the gap must exceed it).
    with pytest.warns(NonUniqueMeanWarning) as rec:
        _, info = M.mean_proj(Us, return_info=True, tie_rtol=0.0)
    assert rec[0].filename == __file__ or UNDER_MUTMUT
    assert_allclose(info.eigenvalues, [0.5, 0.5], rtol=1e-14)
    assert float(info.gap) == 0.0 and not bool(info.unique)
    # One point (k r = 1 < r + 1 columns): the missing eigenvalue is 0.
    _, info = M.mean_proj(Us[:1], return_info=True)
    assert_allclose(info.eigenvalues, [1.0, 0.0], rtol=1e-14)
    assert float(info.gap) == pytest.approx(1.0, rel=1e-14)
    # Four lines of R^3 (k r = 4 >= r + 2 columns): still r + 1 = 2 eigenvalues.
    lines = np.stack([e[:, [0]], e[:, [1]], e[:, [2]], e[:, [0]]])
    _, info = M.mean_proj(lines, return_info=True)
    assert_allclose(info.eigenvalues, [0.5, 0.25], rtol=1e-14)


def test_weights_with_an_all_zero_set_in_a_stack_are_refused():
    Us = np.stack([STACK2, STACK2])
    w = np.array([[1.0, 1.0], [0.0, 0.0]])
    for f in (M.mean_proj, M.karcher_mean):
        with pytest.raises(ValueError, match="at least one positive weight"):
            f(Us, w)


def test_weights_whose_leading_axes_do_not_broadcast_are_refused():
    Us = np.stack([np.stack([STACK2] * 3)] * 2)  # (2, 3, k, n, r)
    w = np.ones((4, 2))
    for f in (M.mean_proj, M.karcher_mean):
        with pytest.raises(ValueError, match="Us, weights: expected leading axes"):
            f(Us, w)


# ------------------------------------------------------- dist_proj(check=False), align
@given(n=st.integers(2, 9), p=st.integers(1, 9), q=st.integers(1, 9),
       seed=st.integers(0, 2**32 - 1))
@settings(max_examples=40)
def test_dist_proj_unchecked_equals_checked(n, p, q, seed):
    assume(p <= n and q <= n)
    rng = np.random.default_rng(seed)
    U1 = M.random_point(n, p, size=3, rng=rng)
    U2 = M.random_point(n, q, size=3, rng=rng)
    d = M.dist_proj(U1, U2)
    np.testing.assert_array_equal(M.dist_proj(U1, U2, check=False), d)
    np.testing.assert_array_equal(M.dist_proj(U1[0], U2[0], check=False), d[0])


@given(n=st.integers(2, 9), r=st.integers(1, 9), seed=st.integers(0, 2**32 - 1))
@settings(max_examples=40)
def test_exp_log_transport_unchecked_equal_checked(n, r, seed):
    # check=False skips only the validation: the same bits, stacked or not.
    assume(r < n)
    rng = np.random.default_rng(seed)
    U, X = M.random_point(n, r, size=3, rng=rng), M.random_point(n, r, size=3, rng=rng)
    H = M.log(U, X)
    D = M.project_tangent(U, rng.standard_normal((3, n, r)))
    np.testing.assert_array_equal(M.log(U, X, check=False), H)
    np.testing.assert_array_equal(M.exp(U, H, check=False), M.exp(U, H))
    np.testing.assert_array_equal(M.transport(U, H, D, 0.3, check=False),
                                  M.transport(U, H, D, 0.3))
    np.testing.assert_array_equal(M.exp(U[0], H[0], check=False), M.exp(U, H)[0])


def test_exp_log_transport_check_by_default_and_check_shapes_unchecked():
    U, H = np.eye(3)[:, :1], np.array([[0.0], [0.5], [0.0]])
    with pytest.raises(ValueError, match=r"U: expected orthonormal columns"):
        M.exp(2 * U, H)
    with pytest.raises(ValueError, match=r"H: expected a tangent vector at U"):
        M.transport(U, U, H)
    with pytest.raises(ValueError, match=r"U2: expected finite entries"):
        M.log(U, np.full((3, 1), np.nan))
    M.exp(2 * U, H, check=False)  # the caller's contract: no check, no error
    M.transport(U, U, H, check=False)
    with pytest.raises(ValueError, match=r"H: expected shape \(\.\.\., 3, 1\)"):
        M.exp(U, np.zeros((3, 2)), check=False)
    with pytest.raises(ValueError, match=r"Delta: expected shape \(\.\.\., 3, 1\)"):
        M.transport(U, H, np.zeros((4, 1)), check=False)
    with pytest.raises(ValueError, match=r"U1, U2: expected equal ranks"):
        M.log(U, np.eye(3)[:, :2], check=False)
    with pytest.raises(ValueError, match=r"t: expected finite values"):
        M.transport(U, H, H, np.nan, check=False)


def test_dist_proj_checks_by_default_and_checks_shapes_unchecked():
    U = np.eye(3)[:, :1]
    with pytest.raises(ValueError, match=r"U1: expected orthonormal columns"):
        M.dist_proj(2 * U, U)
    with pytest.raises(ValueError, match=r"U2: expected finite entries"):
        M.dist_proj(U, np.full((3, 1), np.nan))
    assert float(M.dist_proj(2 * U, U, check=False)) >= 0  # the caller's contract: no check
    with pytest.raises(ValueError, match=r"U1, U2: expected the same ambient dimension"):
        M.dist_proj(U, np.eye(4)[:, :1], check=False)
    with pytest.raises(ValueError, match=r"U1: expected shape \(\.\.\., n, r\)"):
        M.dist_proj(np.ones(3), U, check=False)


@given(n=st.integers(1, 8), r=st.integers(1, 8), seed=st.integers(0, 2**32 - 1))
@settings(max_examples=40)
def test_align_is_the_orthogonal_procrustes_solution(n, r, seed):
    assume(r <= n)
    rng = np.random.default_rng(seed)
    X, T = rng.standard_normal((2, n, r))
    Y = M.align(X, T)
    u, _, vt = np.linalg.svd(X.T @ T)
    np.testing.assert_array_equal(Y, X @ (u @ vt))  # the same operations, the same bits
    np.testing.assert_allclose(Y @ Y.T, X @ X.T, atol=1e-12 * max(1.0, np.abs(X).max() ** 2))
    # No orthogonal Q does better (here: random ones).
    best = np.linalg.norm(Y - T)
    for Q in M.random_point(r, r, size=5, rng=rng):
        assert best <= np.linalg.norm(X @ Q - T) + 1e-12
    np.testing.assert_array_equal(M.align(np.stack([X, T]), np.stack([T, X]))[0], Y)


def test_align_returns_the_target_basis_of_the_same_span():
    rng = np.random.default_rng(8)
    U = M.random_point(7, 3, rng=rng)
    Q = M.random_point(3, 3, rng=rng)
    assert_allclose(M.align(U @ Q, U), U, atol=1e-14)


def test_align_rejects_bad_input():
    X = np.eye(4)[:, :2]
    with pytest.raises(ValueError, match=r"X, target: expected the same shape, got \(4, 2\) and "
                                         r"\(4, 1\)"):
        M.align(X, X[:, :1])
    with pytest.raises(ValueError, match=r"target: expected finite entries"):
        M.align(X, np.full((4, 2), np.inf))
    with pytest.raises(TypeError, match=r"X: expected a real numeric array"):
        M.align(X.astype(complex), X)


# ------------------------------------------------------- numeric options of the means
@pytest.mark.parametrize(("kwargs", "exc", "pattern"), [
    ({"tie_rtol": -1e-3}, ValueError, r"tie_rtol: expected a finite number >= 0, got -0.001"),
    ({"tie_rtol": np.inf}, ValueError, r"tie_rtol: expected a finite number >= 0"),
    ({"tie_rtol": np.nan}, ValueError, r"tie_rtol: expected a finite number >= 0"),
    ({"tie_rtol": None}, TypeError, r"tie_rtol: expected a finite number >= 0, got NoneType"),
    ({"tie_rtol": True}, TypeError, r"tie_rtol: expected a finite number >= 0, got bool"),
])
def test_mean_proj_checks_tie_rtol(kwargs, exc, pattern):
    with pytest.raises(exc, match=pattern):
        M.mean_proj(STACK2, **kwargs)


@pytest.mark.parametrize(("kwargs", "exc", "pattern"), [
    ({"max_iter": 2.7}, TypeError, r"max_iter: expected an int, got float 2.7"),
    ({"max_iter": True}, TypeError, r"max_iter: expected an int, got bool True"),
    ({"max_iter": 0}, ValueError, r"max_iter: expected an int >= 1, got 0"),
    ({"tol": 0.0}, ValueError, r"tol: expected a finite number > 0, got 0.0"),
    ({"tol": np.inf}, ValueError, r"tol: expected a finite number > 0, got inf"),
    ({"tol": np.nan}, ValueError, r"tol: expected a finite number > 0"),
    ({"tol": [1e-9]}, TypeError, r"tol: expected a finite number > 0, got list"),
])
def test_karcher_mean_checks_max_iter_and_tol(kwargs, exc, pattern):
    with pytest.raises(exc, match=pattern):
        M.karcher_mean(STACK2, **kwargs)
    assert M.karcher_mean(STACK2, max_iter=np.int64(3), tol=1).shape == STACK2.shape[1:]


# ------------------------------------------------------- every message names its argument
# The names in the messages are the parameters' own (the contract: "name: expected ...,
# got ..."), whole, for every public function and argument: a caller reads which input
# was wrong from the first word. Short strings, compared whole.


SAME_N = "U1, U2: expected the same ambient dimension n, got 5 and 6 (shapes (5, 2) and (6, 2))"
SAME_R = "U1, U2: expected equal ranks r, got 2 and 1"
STACKS = ("U1, U2: expected leading (stack) axes that broadcast, got shapes (2, 5, 2) and "
          "(3, 5, 2)")
TWO_BASES = {
    "principal_angles": M.principal_angles,
    "dist_proj": M.dist_proj,
    "dist": M.dist,
    "dist_geodesic": M.dist_geodesic,
    "log": M.log,
    "geodesic": lambda U1, U2: M.geodesic(U1, U2, 0.5),
}


@pytest.mark.parametrize("fn", sorted(TWO_BASES))
def test_two_basis_functions_name_each_argument(fn):
    f = TWO_BASES[fn]
    for bad, name in ((lambda: f(2.0 * U52, V52), "U1"), (lambda: f(U52, 2.0 * V52), "U2")):
        exc, msg = _message(bad)
        assert exc is ValueError and msg.startswith(f"{name}: expected orthonormal columns ("), msg
    assert _message(lambda: f(U52, U62)) == (ValueError, SAME_N)
    assert _message(lambda: f(STACK2, np.stack([U52] * 3))) == (ValueError, STACKS)
    if fn not in ("principal_angles", "dist_proj"):  # these two take unequal ranks
        assert _message(lambda: f(U52, V52[:, :1])) == (ValueError, SAME_R)


def test_one_basis_functions_name_each_argument():
    stack = np.stack([U52, V52])
    for call, want in [
        (lambda: M.projector(np.ones(5)), "U: expected shape (..., n, r) with n >= r >= 1, "
                                          "got (5,)"),
        (lambda: M.align(np.ones(5), U52), "X: expected shape (..., n, r) with n >= r >= 1, "
                                           "got (5,)"),
        (lambda: M.project_tangent(U52, np.ones(5)),
         "Z: expected shape (..., n, r) with n >= r >= 1, got (5,)"),
        # A stack: the message gives the trailing (n, r) of U, not its leading axes.
        (lambda: M.project_tangent(stack, np.zeros((2, 5, 3))),
         "Z: expected shape (..., 5, 2), got (2, 5, 3)"),
        (lambda: M.project_tangent(stack, np.zeros((3, 5, 2))),
         "U, Z: expected leading (stack) axes that broadcast, got shapes (2, 5, 2) and "
         "(3, 5, 2)"),
        (lambda: M.random_tangent(np.ones(5)),
         "U: expected shape (..., n, r) with n >= r >= 1, got (5,)"),
        (lambda: M.random_tangent(U52, scale=-1.0), "scale: expected a finite number >= 0, "
                                                    "got -1.0"),
        (lambda: M.geodesic(U52, V52, [0.0, np.inf]), "t: expected finite values, got NaN or Inf"),
        (lambda: M.orthonormalize(np.ones((2, 4, 3))),
         "A: expected full column rank 3, got numerically rank-deficient columns"),
        (lambda: M.exp(U52, np.zeros((2, 5, 2, 1))),
         "H: expected shape (..., 5, 2), got (2, 5, 2, 1)"),
        (lambda: M.exp(stack, np.zeros((3, 5, 2))),
         "U, H: expected leading (stack) axes that broadcast, got shapes (2, 5, 2) and "
         "(3, 5, 2)"),
    ]:
        assert _message(call) == (ValueError, want)
    exc, msg = _message(lambda: M.exp(U52, U52))
    assert exc is ValueError and msg.startswith("H: expected a tangent vector at U (U^T H = 0), "
                                                "got max |U^T H| = ")
    assert msg.endswith("; use project_tangent first")


def test_random_tangent_default_scale_is_one():
    # scale=1: the coordinates of H in an orthonormal frame of the tangent space are
    # standard normal, E ||H||_F^2 = r (n - r).
    np.testing.assert_array_equal(M.random_tangent(U52, rng=3),
                                  M.random_tangent(U52, rng=3, scale=1.0))
    H = M.random_tangent(np.broadcast_to(U52, (4000, 5, 2)), rng=4)
    assert np.mean(np.sum(H**2, axis=(-2, -1))) == pytest.approx(6.0, rel=0.05)


def test_project_tangent_is_orthogonal_to_rounding_for_nearly_vertical_z():
    # Z = U A + 1e-8 W: one projection leaves a component along U of O(eps ||Z||), 1e-8
    # of the result; the second pass removes it (U^T H of O(eps ||H||)).
    rng = np.random.default_rng(31)
    U = haar_point(9, 3, rng)
    W = M.random_tangent(U, rng=rng)
    Z = U @ rng.standard_normal((3, 3)) + 1e-8 * W
    H = M.project_tangent(U, Z)
    assert np.linalg.norm(U.T @ H) <= 1e-14 * np.linalg.norm(H)
    assert_allclose(H, 1e-8 * W, rtol=1e-6, atol=0)


def test_orthonormalize_rank_test_is_relative_to_each_matrix():
    # The rank test compares each pivot with n eps times the largest pivot OF ITS OWN
    # matrix: a full-rank matrix passes at any scale, also in a stack beside a larger one.
    rng = np.random.default_rng(32)
    A = rng.standard_normal((2, 6, 3))
    Q = M.orthonormalize(A)
    for scale in (1e-30, 1e30):
        assert_allclose(M.orthonormalize(scale * A), Q, atol=1e-14)
    assert_allclose(M.orthonormalize(np.stack([A[0], 1e-20 * A[1]])), Q, atol=1e-14)
    # The bound itself: a pivot of exactly n eps times the largest is rank deficient; the
    # next double above it is not. (Householder QR of these columns is exact: R = A.)
    for n in (3, 5):
        t = n * EPS
        B = np.zeros((n, 2))
        B[0, 0], B[1, 1] = 1.0, t
        with pytest.raises(ValueError, match=r"^A: expected full column rank 2"):
            M.orthonormalize(B)
        B[1, 1] = np.nextafter(t, 1.0)
        assert_allclose(M.orthonormalize(B), np.eye(n)[:, :2], atol=0)


def test_karcher_mean_messages_defaults_and_stacks():
    Us, w = _spread_set(seed=13, k=3)
    for call, want in [
        (lambda: M.karcher_mean(Us[0]), "Us: expected a stack of shape (..., k, n, r), got "
                                        "(6, 2)"),
        (lambda: M.mean_proj(Us[0]), "Us: expected a stack of shape (..., k, n, r), got (6, 2)"),
    ]:
        assert _message(call) == (ValueError, want)
    for call, name in ((lambda: M.karcher_mean(2 * Us), "Us"),
                       (lambda: M.karcher_mean(Us, init=2 * Us[0]), "init")):
        exc, msg = _message(call)
        assert exc is ValueError and msg.startswith(f"{name}: expected orthonormal columns ("), msg
    # The default start is the extrinsic mean of the same weighted set: the same iterates.
    X, info = M.karcher_mean(Us, w, return_info=True)
    wn = w / w.sum(axis=-1, keepdims=True)  # the weights as karcher_mean normalises them
    X0, info0 = M.karcher_mean(Us, w, init=M.mean_proj(Us, wn), return_info=True)
    np.testing.assert_array_equal(X, X0)
    assert int(info.iterations) == int(info0.iterations) and info.iterations.dtype == np.int64
    # A stack: a set of equal points converges at its start (0 iterations) while its
    # neighbour iterates; each problem has its own count and gradient norm.
    same = np.stack([Us[0]] * 3)
    Xs, infos = M.karcher_mean(np.stack([same, Us]), np.stack([w, w]), return_info=True)
    assert infos.iterations.tolist() == [0, int(info.iterations)]
    assert float(infos.grad_norm[0]) <= 1e-15 and bool(np.all(infos.converged))
    np.testing.assert_array_equal(Xs[1], X)
    # The default cap is 200 iterations (a tolerance no iteration reaches).
    with pytest.warns(ConvergenceWarning, match=r"^karcher_mean: 1 set\(s\) did not converge "
                                                r"in 200 iterations \(gradient norm .* > tol "
                                                r"1e-300\)$"):
        _, info = M.karcher_mean(Us, w, tol=1e-300, return_info=True)
    assert int(info.iterations) == 200 and not bool(info.converged)


def test_basis_arguments_named_u_and_the_tangent_tolerance():
    stack = np.stack([U52, V52])
    for call in (lambda: M.exp(2.0 * U52, np.zeros((5, 2))), lambda: M.projector(2.0 * U52),
                 lambda: M.random_tangent(2.0 * U52), lambda: M.project_tangent(2.0 * U52, U52)):
        exc, msg = _message(call)
        assert exc is ValueError and msg.startswith("U: expected orthonormal columns ("), msg
    assert _message(lambda: M.exp(stack, np.zeros((2, 5, 3)))) == (
        ValueError, "H: expected shape (..., 5, 2), got (2, 5, 3)")
    # H is tangent when max |U^T H| <= sqrt(eps) max(1, max |H|): just inside passes, just
    # outside fails, for |H| below and above 1.
    rng = np.random.default_rng(33)
    W = M.random_tangent(U52, rng=rng)
    for size in (0.3, 1.5, 4.0):
        T = size * W / np.abs(W).max()
        for factor, ok in ((0.9, True), (1.1, False)):
            H = T.copy()
            for _ in range(3):  # the bound depends on max |H|, which the shift changes
                bound = math.sqrt(EPS) * max(1.0, np.abs(H).max())
                H = T + U52 @ np.full((2, 2), factor * bound)
            exc = None if ok else ValueError
            if ok:
                assert M.exp(U52, H).shape == (5, 2)
            else:
                with pytest.raises(exc, match=r"^H: expected a tangent vector at U"):
                    M.exp(U52, H)


def test_mean_proj_sign_convention_and_weights_with_more_leading_axes():
    # The mean's basis has the entry of largest magnitude of each column positive (the SVD
    # alone gives either sign), so equal inputs give equal outputs whatever the SVD does.
    for seed in range(12):
        Us = M.random_point(6, 2, size=3, rng=seed)
        X = M.mean_proj(Us)
        top = X[np.argmax(np.abs(X), axis=0), [0, 1]]
        assert np.all(top > 0), seed
        assert span_gap(X, M.mean_proj(-Us)) <= 1e-14
        np.testing.assert_allclose(M.mean_proj(-Us), X, atol=1e-13)
    # Weights may carry leading axes the points do not: one mean per weight set.
    Us = M.random_point(6, 2, size=3, rng=40)
    w = np.array([[1.0, 2.0, 3.0], [3.0, 1.0, 1.0]])
    X = M.mean_proj(Us, w)
    assert X.shape == (2, 6, 2)
    for i in range(2):
        np.testing.assert_allclose(X[i], M.mean_proj(Us, w[i]), atol=1e-14)


def test_more_messages_and_the_counts_in_warnings():
    stack = np.stack([U52, V52])
    for call, want in [
        (lambda: M.dist(U52, V52, metric="nope"),
         "metric: expected one of 'geodesic', 'projection', 'projection_2', 'chordal', "
         "'chordal_2', 'fubini_study', 'binet_cauchy', got 'nope'"),
        (lambda: M.dist_proj(U52, np.ones(3), check=False),
         "U2: expected shape (..., n, r) with n >= r >= 1, got (3,)"),
        (lambda: M.mean_proj(np.ones(5), check=False),
         "Us: expected shape (..., n, r) with n >= r >= 1, got (5,)"),
        (lambda: M.projection_kernel(stack, U52), "Vs: expected a stack of shape (..., l, n, r), "
                                                  "got (5, 2)"),
        (lambda: M.projection_kernel(stack, U62[None]),
         "Us, Vs: expected the same ambient dimension n, got 5 and 6 (shapes (5, 2) and (6, 2))"),
        (lambda: M.mean_proj(np.stack([stack] * 2), np.ones((3, 2))),
         "Us, weights: expected leading axes that broadcast, got (2, 2, 5, 2) and (3, 2)"),
    ]:
        assert _message(call) == (ValueError, want)
    for call, name in ((lambda: M.projection_kernel(2 * stack), "Us"),
                       (lambda: M.projection_kernel(stack, 2 * stack), "Vs")):
        exc, msg = _message(call)
        assert exc is ValueError and msg.startswith(f"{name}: expected orthonormal columns ("), msg
    # The warnings count the sets they concern: 2 tied sets of 3, 1 unconverged set of 2.
    e = np.eye(3)
    tied = np.stack([e[:, [0]], e[:, [1]]])
    clear = np.stack([e[:, [0]], e[:, [0]]])
    with pytest.warns(NonUniqueMeanWarning, match=r"^mean_proj: the mean is not unique for 2 "
                                                  r"set\(s\)"):
        M.mean_proj(np.stack([tied, clear, tied]))
    Us, _ = _spread_set(seed=14, k=3)
    pair = np.stack([np.stack([Us[0]] * 3), Us])
    with pytest.warns(ConvergenceWarning, match=r"^karcher_mean: 1 set\(s\) did not converge"):
        M.karcher_mean(pair, max_iter=1)


def test_one_point_sets_in_a_stack_and_the_karcher_tolerance_bound():
    # A stack of sets of one line: k r = 1 < r + 1 columns, the missing eigenvalue is 0.
    e = np.eye(3)
    _, info = M.mean_proj(np.stack([e[:, [0]][None], e[:, [1]][None]]), return_info=True)
    assert info.eigenvalues.shape == (2, 2)
    assert_allclose(info.eigenvalues, [[1.0, 0.0], [1.0, 0.0]], rtol=1e-14)
    # Converged means ||grad|| <= tol: a tolerance equal to the start's gradient norm stops
    # at once.
    Us, w = _spread_set(seed=15, k=3)
    X0 = M.exp(Us[0], 0.1 * M.random_tangent(Us[0], rng=1))
    _, info = M.karcher_mean(Us, w, init=X0, tol=1.0, return_info=True)
    g0 = float(info.grad_norm)
    assert int(info.iterations) == 0 and g0 > 0
    _, info = M.karcher_mean(Us, w, init=X0, tol=g0, return_info=True)
    assert int(info.iterations) == 0 and bool(info.converged)


def test_products_of_cosines_for_tiny_angles():
    # fubini_study = arccos(prod cos theta) and binet_cauchy = sqrt(1 - prod cos^2) for one
    # angle are theta and sin theta: exact for tiny angles only through log1p(-sin^2).
    for theta in (1e-12, 1e-9, 3e-5):
        U1, U2 = pair_with_angles(np.array([theta]), 4, np.random.default_rng(0), rotate=False)
        assert float(M.dist(U1, U2, "fubini_study")) == pytest.approx(theta, rel=1e-12)
        assert float(M.dist(U1, U2, "binet_cauchy")) == pytest.approx(math.sin(theta), rel=1e-12)


def test_stacks_of_unequal_ranks_defaults_and_integer_bases():
    # Stacks: the rank message names r of each, and principal angles of p < q columns are
    # those of each pair.
    A = M.random_point(5, 1, size=2, rng=50)
    B = M.random_point(5, 2, size=2, rng=51)
    assert _message(lambda: M.dist(B, A)) == (ValueError,
                                              "U1, U2: expected equal ranks r, got 2 and 1")
    for U1, U2 in ((A, B), (B, A)):
        got = M.principal_angles(U1, U2)
        assert got.shape == (2, 1)
        for i in range(2):
            assert_allclose(got[i], M.principal_angles(U1[i], U2[i]), atol=1e-15)
    exc, msg = _message(lambda: M.check_basis(2 * np.eye(3)[:, :2]))
    assert msg.startswith("U: expected orthonormal columns (")  # the default name
    np.testing.assert_array_equal(M.check_basis(np.eye(3, dtype=np.int64)[:, :2]),
                                  np.eye(3)[:, :2])  # integer bases are bases
    # Overflowing squares in a stack: the error, not a floating-point warning.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        exc, msg = _message(lambda: M.check_basis(1e200 * np.stack([U52, V52])))
    assert exc is ValueError and msg.endswith("got entries whose squares overflow")
    # tie_rtol reaches the eigen-gap test: a gap of ~4e-12 is a tie by default, not at 0.
    e = np.eye(3)
    lines = np.stack([e[:, [0]], e[:, [1]]])
    w = [0.5 + 1e-12, 0.5 - 1e-12]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _, info = M.mean_proj(lines, w, tie_rtol=0.0, return_info=True)
    assert bool(info.unique)
    with pytest.warns(NonUniqueMeanWarning):
        M.mean_proj(lines, w)


def test_check_basis_short_columns_empty_stacks_and_the_loop_tolerance():
    # Columns shorter than 1 deviate below the identity: rejected like longer ones.
    exc, msg = _message(lambda: M.check_basis(0.5 * np.eye(3)[:, :2]))
    assert exc is ValueError and msg.startswith("U: expected orthonormal columns (") and \
        "got 0.75;" in msg
    assert M.check_basis(np.empty((0, 5, 2))).shape == (0, 5, 2)  # an empty stack is valid
    # Converged inside the loop means ||grad|| <= tol too: the norm reached after two
    # iterations, taken as tol, stops there.
    Us, w = _spread_set(seed=16, k=3)
    with pytest.warns(ConvergenceWarning):
        _, info = M.karcher_mean(Us, w, tol=1e-300, max_iter=2, return_info=True)
    _, info = M.karcher_mean(Us, w, tol=float(info.grad_norm), return_info=True)
    assert int(info.iterations) == 2 and bool(info.converged)


# ============================================================ parallel transport (G19)
def _inner(A: np.ndarray, B: np.ndarray) -> float:
    """The canonical metric of G(n, r) on horizontal vectors: tr(A^T B)."""
    return float(np.sum(A * B))


@st.composite
def transport_cases(draw, max_spectral=1.5):
    """(U, H, D1, D2, t): a point, a geodesic direction, two tangents there and a parameter."""
    U, H = draw(point_and_tangent(max_spectral=max_spectral))
    rng = np.random.default_rng(draw(seeds()))
    D1 = tangent_with_norm(U, rng, draw(st.floats(0.0, 2.0)))
    D2 = tangent_with_norm(U, rng, draw(st.floats(0.0, 2.0)))
    t = draw(st.floats(-2.0, 2.0))
    return U, H, D1, D2, t


@given(transport_cases())
def test_transport_is_an_isometry(case):
    U, H, D1, D2, t = case
    T1, T2 = M.transport(U, H, D1, t), M.transport(U, H, D2, t)
    assert T1.shape == U.shape and T1.dtype == np.float64
    scale = max(1.0, np.linalg.norm(D1) * np.linalg.norm(D2))
    assert abs(_inner(T1, T2) - _inner(D1, D2)) <= 1e-13 * scale
    assert abs(np.linalg.norm(T1) - np.linalg.norm(D1)) <= 1e-13 * max(1.0, np.linalg.norm(D1))


@given(transport_cases(max_spectral=3.0))
def test_transport_is_tangent_at_the_end_point(case):
    # Horizontal at the basis exp returns, and at the textbook closed form (EAS Thm 2.3) too.
    U, H, D1, _, t = case
    T1 = M.transport(U, H, D1, t)
    bound = 1e-13 * max(1.0, np.linalg.norm(D1))
    for Y in (M.exp(U, t * H), exp_closed_form(U, t * H)):
        assert np.abs(Y.T @ T1).max() <= bound


def mp_geodesic(U: np.ndarray, H: np.ndarray):
    """``Y(t)`` and ``Y'(t)`` of the closed-form geodesic (EAS Thm 2.3) at working precision.

    The SVD of H is taken by mpmath from the exact float64 entries; the derivative is that of
    ``U V cos(S t) V^T + W sin(S t) V^T`` term by term.
    """
    Um, Hm = mpmath.matrix(U.tolist()), mpmath.matrix(H.tolist())
    W, s, Vt = mpmath.svd_r(Hm, full_matrices=False)
    UV, r = Um * Vt.T, U.shape[1]

    def diag(f):
        return lambda t: mpmath.diag([f(s[k], t) for k in range(r)])

    cos, sin = diag(lambda a, t: mpmath.cos(a * t)), diag(lambda a, t: mpmath.sin(a * t))
    dcos = diag(lambda a, t: -a * mpmath.sin(a * t))
    dsin = diag(lambda a, t: a * mpmath.cos(a * t))

    def Y(t):
        return (UV * cos(t) + W * sin(t)) * Vt

    def dY(t):
        return (UV * dcos(t) + W * dsin(t)) * Vt

    return Y, dY


def _mp_to_array(X) -> np.ndarray:
    return np.array(X.tolist(), dtype=np.float64)


@pytest.mark.parametrize("t", [0.3, 1.0, -1.7])
def test_transport_of_the_velocity_is_the_geodesics_velocity(t):
    # d/dt exp(U, t H) by a central difference at 40 digits (h = 1e-15: truncation ~1e-30)
    # and by the closed-form derivative; the transport of H itself is that velocity.
    rng = np.random.default_rng(71)
    U = haar_point(6, 2, rng)
    H = tangent_with_norm(U, rng, 1.3)
    got = M.transport(U, H, H, t)
    with mpmath.workdps(40):
        Y, dY = mp_geodesic(U, H)
        h = mpmath.mpf("1e-15")
        fd = _mp_to_array((Y(t + h) - Y(t - h)) / (2 * h))
        closed = _mp_to_array(dY(t))
    assert_allclose(got, fd, rtol=0, atol=1e-13)
    assert_allclose(got, closed, rtol=0, atol=1e-13)


def mp_transport_ode(U: np.ndarray, H: np.ndarray, D: np.ndarray, t: float) -> np.ndarray:
    """Solve the transport equation ``Delta' = -Y (Y'^T Delta)`` at 40 digits.

    ``Delta`` stays horizontal (``Y^T Delta = 0``, so ``Y^T Delta' = -Y'^T Delta``) and its
    derivative has no horizontal part (``(I - Y Y^T) Delta' = 0``, the Levi-Civita
    connection of the quotient metric), whence the equation. Classical RK4 with 64 and 128
    steps, Richardson-extrapolated (error ~1e-13 for these cases, checked against mpmath's
    Taylor integrator ``odefun`` while writing the test).
    """
    with mpmath.workdps(40):
        Y, dY = mp_geodesic(U, H)

        def f(s, X):
            return -(Y(s) * (dY(s).T * X))

        def rk4(steps):
            X, s, h = mpmath.matrix(D.tolist()), mpmath.mpf(0), mpmath.mpf(t) / steps
            for _ in range(steps):
                k1 = f(s, X)
                k2 = f(s + h / 2, X + k1 * (h / 2))
                k3 = f(s + h / 2, X + k2 * (h / 2))
                k4 = f(s + h, X + k3 * h)
                X = X + (k1 + 2 * k2 + 2 * k3 + k4) * (h / 6)
                s += h
            return X

        X1, X2 = rk4(64), rk4(128)
        return _mp_to_array((16 * X2 - X1) / 15)


@pytest.mark.parametrize(("n", "r", "spectral", "t", "seed"),
                         [(5, 2, 1.2, 1.0, 72), (4, 1, 0.4, -0.8, 73), (6, 3, 2.0, 0.7, 74)])
def test_transport_matches_the_mpmath_ode(n, r, spectral, t, seed):
    rng = np.random.default_rng(seed)
    U = haar_point(n, r, rng)
    H = tangent_with_norm(U, rng, spectral)
    D = tangent_with_norm(U, rng, 1.0)
    assert_allclose(M.transport(U, H, D, t), mp_transport_ode(U, H, D, t), rtol=0, atol=1e-12)


@given(transport_cases(), st.floats(-1.0, 1.0))
def test_transport_identity_reversal_and_composition(case, t2):
    U, H, D, _, t1 = case
    np.testing.assert_array_equal(M.transport(U, H, D, 0.0), D)  # t = 0: exactly Delta
    tol = 1e-12 * max(1.0, np.linalg.norm(D))
    # Back along the reversed geodesic: from Y(t1), direction -Y'(t1), for the same time.
    Y1 = M.exp(U, t1 * H)
    V1 = M.transport(U, H, H, t1)
    T1 = M.transport(U, H, D, t1)
    assert_allclose(M.transport(Y1, -V1, T1, t1), D, rtol=0, atol=tol)
    # Composition: t1, then t2 along the same geodesic (direction Y'(t1) at Y(t1)).
    assert_allclose(M.transport(Y1, V1, T1, t2), M.transport(U, H, D, t1 + t2),
                    rtol=0, atol=tol)


def test_transport_of_rank_deficient_and_zero_directions():
    # H of rank 1 < r: the columns of W with s = 0 are arbitrary and must add nothing.
    rng = np.random.default_rng(75)
    U = haar_point(5, 2, rng)
    h = tangent_with_norm(U, rng, 1.0)[:, :1]
    H = np.hstack([h, np.zeros((5, 1))])
    D = tangent_with_norm(U, rng, 1.0)
    assert_allclose(M.transport(U, H, D), mp_transport_ode(U, H, D, 1.0), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(M.transport(U, np.zeros_like(U), D, 0.9), D)


def test_transport_stacks_broadcast_and_float32():
    rng = np.random.default_rng(76)
    Us = np.stack([haar_point(5, 2, rng) for _ in range(3)])
    Hs = np.stack([tangent_with_norm(U, rng, 1.0) for U in Us])
    Ds = np.stack([tangent_with_norm(U, rng, 0.5) for U in Us])
    ts = np.array([0.2, -1.0, 1.5])
    got = M.transport(Us, Hs, Ds, ts)
    assert got.shape == (3, 5, 2)
    for i in range(3):
        np.testing.assert_allclose(got[i], M.transport(Us[i], Hs[i], Ds[i], ts[i]),
                                   rtol=0, atol=1e-15)
    # One point, a stack of vectors to transport: U and H broadcast against Delta.
    D2 = np.stack([tangent_with_norm(Us[0], rng, 1.0) for _ in range(4)])
    got = M.transport(Us[0], Hs[0], D2, 0.7)
    assert got.shape == (4, 5, 2)
    for i in range(4):
        np.testing.assert_allclose(got[i], M.transport(Us[0], Hs[0], D2[i], 0.7),
                                   rtol=0, atol=1e-15)
    # One geodesic, several parameters: one transport per parameter.
    got = M.transport(Us[0], Hs[0], Ds[0], ts)
    assert got.shape == (3, 5, 2)
    for i in range(3):
        np.testing.assert_allclose(got[i], M.transport(Us[0], Hs[0], Ds[0], ts[i]),
                                   rtol=0, atol=1e-15)
    # float32 input is computed in float64.
    U = np.eye(4, 2, dtype=np.float32)
    H = np.zeros((4, 2), dtype=np.float32)
    H[2, 0] = 0.5
    assert M.transport(U, H, H).dtype == np.float64


def test_transport_bad_input_names_the_argument_and_mutates_nothing():
    rng = np.random.default_rng(77)
    U = haar_point(5, 2, rng)
    H = tangent_with_norm(U, rng, 1.0)
    D = tangent_with_norm(U, rng, 1.0)
    cases = [
        (lambda: M.transport(2 * U, H, D), r"^U: expected orthonormal columns"),
        (lambda: M.transport(U, H + U, D), r"^H: expected a tangent vector at U \(U\^T H = 0\)"),
        (lambda: M.transport(U, H, D + U),
         r"^Delta: expected a tangent vector at U \(U\^T Delta = 0\)"),
        (lambda: M.transport(U, H, np.ones((5, 3))),
         r"^Delta: expected shape \(\.\.\., 5, 2\), got \(5, 3\)"),
        (lambda: M.transport(U, H, D, np.nan), r"^t: expected finite values"),
        (lambda: M.transport(np.stack([U] * 3), H, D, np.ones(4)),
         r"^t: expected a float or an array that broadcasts with the stack axes \(3,\), got "
         r"shape \(4,\)"),
        (lambda: M.transport(U, np.full((5, 2), np.inf), D), r"^H: expected finite entries"),
        (lambda: M.transport(np.stack([U, U, U]), H, np.stack([D, D])),
         r"^U, Delta: expected leading \(stack\) axes that broadcast"),
    ]
    for call, pattern in cases:
        with pytest.raises(ValueError, match=pattern):
            call()
    with pytest.raises(TypeError, match=r"^Delta: expected a real numeric array"):
        M.transport(U, H, D.astype(complex))
    ro = {k: _readonly(v) for k, v in {"U": U, "H": H, "D": D}.items()}
    copies = {k: v.copy() for k, v in ro.items()}
    M.transport(ro["U"], ro["H"], ro["D"], 0.5)  # in-place writes would raise on read-only input
    for k, v in ro.items():
        np.testing.assert_array_equal(v, copies[k])


def test_transport_return_point_is_the_exponential_from_the_same_svd():
    # return_point gives the end point from transport's own SVD of H: at t = 1 the very bits
    # of exp(U, H), at another t the point exp(U, t H) to rounding; the transport unchanged.
    rng = np.random.default_rng(79)
    Us = np.stack([haar_point(6, 2, rng) for _ in range(3)])
    Hs = np.stack([tangent_with_norm(U, rng, 1.2) for U in Us])
    Ds = np.stack([tangent_with_norm(U, rng, 0.7) for U in Us])
    Y, T = M.transport(Us, Hs, Ds, return_point=True)
    np.testing.assert_array_equal(Y, M.exp(Us, Hs))
    np.testing.assert_array_equal(T, M.transport(Us, Hs, Ds))
    Y0, T0 = M.transport(Us[0], Hs[0], Ds[0], return_point=True, check=False)
    np.testing.assert_array_equal(Y0, M.exp(Us[0], Hs[0]))
    np.testing.assert_array_equal(T0, M.transport(Us[0], Hs[0], Ds[0]))
    ts = np.array([0.2, -1.0, 1.5])
    for Y, T, U, H, D in (
        (*M.transport(Us, Hs, Ds, ts, return_point=True), Us, Hs, Ds),  # one t per problem
        (*M.transport(Us[0], Hs[0], Ds[0], ts, return_point=True),      # one t per transport
         Us[[0, 0, 0]], Hs[[0, 0, 0]], Ds[[0, 0, 0]]),
    ):
        assert Y.shape == T.shape == (3, 6, 2)
        np.testing.assert_array_equal(T, M.transport(U, H, D, ts))
        for i in range(3):
            assert_allclose(Y[i], exp_closed_form(U[i], ts[i] * H[i]), rtol=0, atol=1e-14)
            assert np.abs(Y[i].T @ T[i]).max() <= 1e-14  # horizontal at the returned basis


def test_transport_parameter_as_a_float_an_int_or_an_array_gives_the_same_bits():
    # A Python float takes a shorter route through the checks than an array: the same values.
    rng = np.random.default_rng(80)
    U = haar_point(5, 2, rng)
    H, D = tangent_with_norm(U, rng, 0.9), tangent_with_norm(U, rng, 0.4)
    got = M.transport(U, H, D, 0.3)
    for t in (np.float64(0.3), np.array(0.3), np.array([0.3])[0], np.full((), 0.3)):
        np.testing.assert_array_equal(M.transport(U, H, D, t), got)
    np.testing.assert_array_equal(M.transport(U, H, D, 1), M.transport(U, H, D))
    Us = np.stack([U, U])
    np.testing.assert_array_equal(M.transport(Us, H, D, 0.3), np.stack([got, got]))
    for bad in (math.inf, -math.inf, math.nan, np.float64(np.nan)):
        with pytest.raises(ValueError, match=r"^t: expected finite values, got NaN or Inf"):
            M.transport(U, H, D, bad, check=False)


def test_log_of_a_stack_mixing_small_and_large_angles_is_the_log_of_each():
    # With no angle above pi/4 in the stack, log takes the eigenvectors of its filler
    # matrix from a cache; otherwise it calls eigh: both routes give the same bits.
    rng = np.random.default_rng(81)
    Us = np.stack([haar_point(6, 3, rng) for _ in range(4)])
    norms = (0.1, 1.2, 1e-9, 1.5)  # the spectral norm of H: angles below or above pi/4
    Xs = np.stack([M.exp(U, tangent_with_norm(U, rng, a)) for U, a in zip(Us, norms, strict=True)])
    got = M.log(Us, Xs)
    for i in range(4):
        np.testing.assert_array_equal(got[i], M.log(Us[i], Xs[i]))
    small = [0, 2]
    np.testing.assert_array_equal(M.log(Us[small], Xs[small]), got[small])
    for i in range(4):  # and each is the logarithm
        assert_allclose(M.exp(Us[i], got[i]) @ M.exp(Us[i], got[i]).T, Xs[i] @ Xs[i].T,
                        rtol=0, atol=1e-13)


def test_transport_names_stacks_of_directions_and_vectors_that_do_not_match():
    # The mutation run of issue 18 (transport's first): the stack axes of H and of Delta
    # count as well as U's, in the check of t and in the check of each other.
    rng = np.random.default_rng(78)
    U = haar_point(5, 2, rng)
    Hs = np.stack([tangent_with_norm(U, rng, 1.0) for _ in range(3)])
    Ds = np.stack([tangent_with_norm(U, rng, 1.0) for _ in range(2)])
    H, D = Hs[0], Ds[0]
    cases = [
        (lambda: M.transport(U, Hs, D, np.ones(4)),
         "t: expected a float or an array that broadcasts with the stack axes (3,), got "
         "shape (4,)"),
        (lambda: M.transport(U, H, Ds, np.ones(4)),
         "t: expected a float or an array that broadcasts with the stack axes (2,), got "
         "shape (4,)"),
        (lambda: M.transport(U, H, D, np.inf), "t: expected finite values, got NaN or Inf"),
    ]
    for call, want in cases:
        with pytest.raises(ValueError) as e:
            call()
        assert str(e.value) == want
    with pytest.raises(ValueError) as e:
        M.transport(U, Hs, Ds)
    assert str(e.value).startswith("H, Delta: expected leading (stack) axes that broadcast")


def test_a_non_finite_stack_is_named_without_a_floating_point_warning():
    # The Gram matrix of a stack with an Inf entry forms Inf * 0 (invalid) on the way to the
    # finiteness message; that is the check's business, not a RuntimeWarning's.
    import warnings

    A = np.stack([np.eye(4)[:, :2]] * 2)
    A[1, 0, 0] = np.inf
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError) as e:
            M.check_basis(A)
    assert str(e.value) == "U: expected finite entries, got NaN or Inf"
