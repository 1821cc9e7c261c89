"""Tests of grassmann_ssr.mocap: the loader, the affine-shape truth, the rank-3 theorem.

Every check recomputes its quantity another way: projectors from pseudo-inverses,
cameras by least squares, checksums with hashlib. The files are small synthetic
``.mat`` files written here; the two shared CMU-mocap sequences are used when
present (``GRASSMANN_SSR_NRSFM``, else ``<checkout>/../shared/data/nrsfm``), and
those tests are skipped with the reason otherwise.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from grassmann_ssr import manifold as M
from grassmann_ssr.mocap import MocapDataError, frames_from_arrays, load_akhter, turntable
from grassmann_ssr.toy_recurrent import ToyFactorization, run

#: The shared sequences and their checksums (from the data folder's README).
SHARED = {
    "drink": (1102, 41, "4cb68c475902e927a1471f4a9f7517e29b7bd30c6e403f4a64fb6c84e13d83a7"),
    "pickup": (357, 41, "edbe644459d5f33947ec5e922abfd5209a10e493b85b14bf4d68e24986a54c56"),
}


def _shared_dir() -> Path:
    env = os.environ.get("GRASSMANN_SSR_NRSFM")
    default = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "nrsfm"
    return Path(env) if env else default


@pytest.fixture(params=sorted(SHARED))
def shared(request) -> tuple[str, Path]:
    path = _shared_dir() / f"{request.param}.mat"
    if not path.is_file():
        pytest.skip(f"the shared NRSfM sequence {path.name} is not at {path.parent} (set "
                    "GRASSMANN_SSR_NRSFM to the folder that holds drink.mat and pickup.mat)")
    return request.param, path


def _deforming(P: int, F: int, rng: int, offset: float = 0.0):
    """S (3F, P), W (2F, P), Rs (2F, 3) of a deforming shape, written without the package.

    The shape bends (``X0 + 0.4 sin(0.1 t) D``), the camera is a random rotation per frame,
    and ``offset`` translates the points and the views (data that are not centred).
    """
    from scipy.spatial.transform import Rotation

    g = np.random.default_rng(rng)
    X0, D = g.standard_normal((P, 3)), g.standard_normal((P, 3))
    S, W, Rs = np.empty((3 * F, P)), np.empty((2 * F, P)), np.empty((2 * F, 3))
    for t in range(F):
        X = X0 + 0.4 * np.sin(0.1 * t) * D + offset * g.standard_normal(3)
        R = Rotation.random(random_state=g).as_matrix()[:2]
        S[3 * t : 3 * t + 3] = X.T
        Rs[2 * t : 2 * t + 2] = R
        W[2 * t : 2 * t + 2] = R @ X.T + offset * g.standard_normal((2, 1))
    return S, W, Rs


def _write(tmp_path: Path, name: str, **variables) -> Path:
    path = tmp_path / f"{name}.mat"
    scipy.io.savemat(path, variables)
    return path


def _projector_from_points(X: np.ndarray) -> np.ndarray:
    """Orthogonal projector onto the column span of the centred X (P, 3), by pinv."""
    Xc = X - X.mean(axis=0)
    return Xc @ np.linalg.pinv(Xc)


# --------------------------------------------------------------------------- the loader
def test_loader_reads_a_synthetic_file(tmp_path) -> None:
    # Proposition RM3: tokens are the centred views, the truth spans the centred shapes, and
    # params record the sequence; data that are not centred are centred.
    P, F = 9, 12
    S, W, Rs = _deforming(P, F, rng=0, offset=3.0)
    path = _write(tmp_path, "bend", S=S, W=W, Rs=Rs, scale=2.5, filename="bend-seq")
    fr = load_akhter(path)
    assert fr.tokens.shape == (F, 2, P) and fr.truth.shape == (F, P, 3)
    for t in range(F):
        Wt = W[2 * t : 2 * t + 2]
        np.testing.assert_allclose(fr.tokens[t], Wt - Wt.mean(axis=1, keepdims=True),
                                   atol=1e-13)
        Pt = _projector_from_points(S[3 * t : 3 * t + 3].T)
        np.testing.assert_allclose(fr.truth[t] @ fr.truth[t].T, Pt, atol=1e-12)
    assert fr.valid.all() and fr.token_mask.shape == (F, 2) and fr.token_mask.all()
    assert not fr.occluded.any() and not fr.low_texture.any()
    p = fr.params
    assert (p["name"], p["P"], p["F"], p["m"], p["r"]) == ("bend-seq", P, F, 2, 3)
    assert p["scale"] == 2.5 and p["has_Rs"] and p["path"] == str(path)
    assert p["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert p["centroid_max"]["W"] > 0.1 and p["view_residual"] < 1e-13
    assert p["dropped"].size == 0 and p["outliers"].size == 0 and p["noise"] == 0.0


def test_other_sequences_of_the_benchmark_load(tmp_path) -> None:
    # Other sequences have other P and F, and neither Rs nor scale nor filename.
    S, W, _ = _deforming(75, 7, rng=1)
    fr = load_akhter(_write(tmp_path, "walk75", S=S, W=W))
    assert fr.tokens.shape == (7, 2, 75)
    assert fr.params["name"] == "walk75" and fr.params["scale"] is None
    assert fr.params["has_Rs"] is False


def test_truth_is_the_affine_shape() -> None:
    # Proposition RM1: span(X_t) does not change when the points are moved by an affine map
    # x -> A x + b of 3D space (a different pose, scale or shear of the same affine shape).
    S, W, _ = _deforming(10, 6, rng=2)
    g = np.random.default_rng(3)
    S2 = np.concatenate([g.standard_normal((3, 3)) @ S[3 * t : 3 * t + 3]
                         + g.standard_normal((3, 1)) for t in range(6)])
    a, b = frames_from_arrays(S, W).truth, frames_from_arrays(S2, W).truth
    assert float(M.dist_proj(a, b).max()) < 1e-12
    # ... while another shape of the same points is another point of G(P, 3).
    S3 = S + 0.3 * g.standard_normal(S.shape)
    assert float(M.dist_proj(a, frames_from_arrays(S3, W).truth).min()) > 1e-2


def test_shape_factors_rebuild_the_centred_shapes() -> None:
    # params["shape_factors"]: X_t = truth_t @ R_t, the centred 3D shapes, independently
    # centred here from S.
    S, W, _ = _deforming(10, 6, rng=4)
    fr = frames_from_arrays(S, W)
    X = S.reshape(6, 3, 10).transpose(0, 2, 1)
    X = X - X.mean(axis=1, keepdims=True)
    np.testing.assert_allclose(fr.truth @ fr.params["shape_factors"], X, atol=1e-13)


def test_views_lie_in_the_truth() -> None:
    # Proposition RM2: every centred orthographic view has its rows in span X_t (the camera,
    # refitted by least squares, leaves no residual); a rigid shape makes the stacked views
    # rank 3 (Tomasi-Kanade), a deforming one does not.
    S, W, _ = _deforming(10, 20, rng=4, offset=1.0)
    fr = frames_from_arrays(S, W)
    for t in range(20):
        Xc = S[3 * t : 3 * t + 3].T - S[3 * t : 3 * t + 3].T.mean(axis=0)
        A = np.linalg.lstsq(Xc, fr.tokens[t].T, rcond=None)[0]  # (3, 2) camera
        assert np.linalg.norm(fr.tokens[t].T - Xc @ A) < 1e-12 * np.linalg.norm(fr.tokens[t])
    stacked = fr.tokens.reshape(-1, 10)
    s = np.linalg.svd(stacked, compute_uv=False)
    assert s[3] / s[0] > 1e-2  # the shape bends: more than 3 dimensions over the sequence
    Sr, Wr, _ = turntable(10, 20, rng=5)
    sr = np.linalg.svd(frames_from_arrays(Sr, Wr).tokens.reshape(-1, 10), compute_uv=False)
    assert sr[3] / sr[0] < 1e-13


def test_noise_dropped_and_outlier_frames(tmp_path) -> None:
    # Proposition RM3: sigma = noise * RMS of the centred views, drawn first (the options do
    # not change it); dropped frames set valid False (never frame 0); outlier frames carry a
    # view of a random shape at the data's RMS, outside the truth; the same seed, the same bytes.
    P, F = 30, 200
    S, W, _ = _deforming(P, F, rng=6)
    clean = frames_from_arrays(S, W)
    rms = np.sqrt(np.mean(clean.tokens**2))
    noisy = frames_from_arrays(S, W, noise=0.05, rng=7)
    assert noisy.params["rms"] == pytest.approx(rms) and noisy.params["sigma"] == 0.05 * rms
    # Re-centring removes the noise's mean over the points: variance sigma^2 (1 - 1/P).
    err = noisy.tokens - clean.tokens
    assert np.std(err) == pytest.approx(0.05 * rms * np.sqrt(1 - 1 / P), rel=0.03)
    np.testing.assert_allclose(err.mean(axis=2), 0.0, atol=1e-15)
    both = frames_from_arrays(S, W, noise=0.05, rng=7, drop_rate=0.1, outlier_rate=0.05)
    out = both.params["outliers"]
    assert out.size > 0 and both.params["dropped"].size > 0
    keep = np.setdiff1d(np.arange(F), out)
    assert both.tokens[keep].tobytes() == noisy.tokens[keep].tobytes()
    np.testing.assert_array_equal(np.flatnonzero(~both.valid), both.params["dropped"])
    assert both.valid[0]
    fixed = frames_from_arrays(S, W, drop_frames=[0, 3, 4], outlier_frames=[5])
    assert np.flatnonzero(~fixed.valid).tolist() == [3, 4]
    assert fixed.params["outliers"].tolist() == [5]
    assert np.sqrt(np.mean(fixed.tokens[5] ** 2)) == pytest.approx(rms, rel=1e-12)
    U = fixed.truth[5]
    assert np.linalg.norm(fixed.tokens[5] - fixed.tokens[5] @ U @ U.T) > 0.5 * np.linalg.norm(
        fixed.tokens[5])
    np.testing.assert_array_equal(fixed.truth, clean.truth)  # the truth is the data's
    again = frames_from_arrays(S, W, noise=0.05, rng=7, drop_rate=0.1, outlier_rate=0.05)
    assert again.tokens.tobytes() == both.tokens.tobytes()
    np.testing.assert_array_equal(again.valid, both.valid)
    path = _write(tmp_path, "n", S=S, W=W)
    from_file = load_akhter(path, noise=0.05, rng=7, drop_rate=0.1, outlier_rate=0.05)
    assert from_file.tokens.tobytes() == both.tokens.tobytes()


def test_inputs_are_not_mutated() -> None:
    S, W, _ = _deforming(8, 5, rng=8, offset=2.0)
    S0, W0 = S.copy(), W.copy()
    sel = np.array([1, 2])
    fr = frames_from_arrays(S, W, noise=0.1, rng=0, drop_frames=sel)
    np.testing.assert_array_equal(S, S0)
    np.testing.assert_array_equal(W, W0)
    fr.params["drop_frames"][0] = 4  # params hold copies
    assert sel.tolist() == [1, 2]


# --------------------------------------------------------------------------- bad files
def test_bad_files_name_the_file_and_the_variable(tmp_path, monkeypatch) -> None:
    # Proposition RM3: every bad file raises MocapDataError naming the file and the variable.
    S, W, _ = _deforming(8, 4, rng=9)
    planar = S.copy()
    planar[3 * 2 + 2] = 0.5 * planar[3 * 2] - planar[3 * 2 + 1]  # frame 2: z = x/2 - y
    S_nan = S.copy()
    S_nan[4, 3] = np.nan
    cases = {
        "no_s": ({"W": W}, "S", r"expected a variable 'S' \(the 3F x P ground-truth points\), "
                              r"got a file with \['W'\]"),
        "no_w": ({"S": S}, "W", r"expected a variable 'W'"),
        "rows": ({"S": S[:-1], "W": W}, "S", r"expected 3F rows \(x, y, z per frame\), got "
                                             r"\(11, 8\)"),
        "wrows": ({"S": S, "W": W[:-1]}, "W", r"expected 2F rows"),
        "frames": ({"S": S, "W": W[:-2]}, "W", r"expected shape \(2F, P\) = \(8, 8\) to match "
                                               r"S of shape \(12, 8\), got \(6, 8\)"),
        "points": ({"S": S, "W": W[:, :-1]}, "W", r"expected shape \(2F, P\) = \(8, 8\)"),
        "nan": ({"S": S_nan, "W": W}, "S", r"expected finite entries, got 1 NaN or Inf \(first "
                                           r"at row 4, column 3\)"),
        "text": ({"S": S, "W": "abc"}, "W", r"expected a non-empty real 2F x P matrix, got "
                                           r"dtype <U3"),
        "planar": ({"S": planar, "W": W}, "S", r"expected centred shapes of rank 3 .* got 1 "
                                               r"frame\(s\) of lower rank, the first frame 2"),
        "few": ({"S": S[:, :3], "W": W[:, :3]}, "S", r"expected P > 3 points"),
        "scale": ({"S": S, "W": W, "scale": -1.0}, "scale", r"expected one finite number > 0"),
        "scales": ({"S": S, "W": W, "scale": np.ones(2)}, "scale",
                   r"expected one finite number > 0, got dtype float64, shape \(1, 2\)"),
    }
    for name, (variables, var, msg) in cases.items():
        path = _write(tmp_path, name, **variables)
        with pytest.raises(MocapDataError, match=f"^{path}: {var}: {msg}") as info:
            load_akhter(path)
        assert info.value.path == str(path) and info.value.variable == var
        assert isinstance(info.value, ValueError)
    garbage = tmp_path / "garbage.mat"
    garbage.write_bytes(b"not a MATLAB file " * 20)
    truncated = tmp_path / "truncated.mat"
    truncated.write_bytes(_write(tmp_path, "whole", S=S, W=W).read_bytes()[:300])
    for path in (garbage, truncated):
        with pytest.raises(MocapDataError, match=f"^{path}: expected a MATLAB file, got one "
                                                 "scipy.io.loadmat cannot read") as info:
            load_akhter(path)
        assert info.value.variable is None
    with pytest.raises(FileNotFoundError, match=r"path: expected an existing MATLAB file"):
        load_akhter(tmp_path / "absent.mat")
    # scipy answers a MATLAB v7.3 (HDF5) file with NotImplementedError; the message says what
    # to do (simulated: writing HDF5 needs h5py, which the package does not depend on).
    def v73(*args, **kwargs):
        raise NotImplementedError("Please use HDF reader for matlab v7.3 files")

    monkeypatch.setattr(scipy.io, "loadmat", v73)
    path = _write(tmp_path, "v73", S=S, W=W)
    with pytest.raises(MocapDataError, match=f"^{path}: expected a MATLAB v4-v7 file, got one "
                                             r".*re-save it in MATLAB with save\(..., '-v7'\)"):
        load_akhter(path)
    # The same errors without a file name the variable only.
    with pytest.raises(MocapDataError, match=r"^S: expected centred shapes of rank 3"):
        frames_from_arrays(planar, W)


def test_bad_options_name_the_argument() -> None:
    S, W, _ = _deforming(8, 4, rng=10)
    cases = [
        (dict(noise=-0.1), ValueError, r"noise: expected a finite number in \[0, inf\]"),
        (dict(drop_rate=2.0), ValueError, r"drop_rate: expected a finite number in \[0, 1\]"),
        (dict(outlier_rate=-1), ValueError, r"outlier_rate: expected a finite number"),
        (dict(drop_frames=[9]), ValueError, r"drop_frames: expected frame indices in \[-4, 3\]"),
        (dict(outlier_frames=[0.5]), ValueError, r"outlier_frames: expected None, a slice"),
        (dict(rank_rtol=0.0), ValueError, r"rank_rtol: expected a number in \(0, 1\)"),
        (dict(name=3), TypeError, r"name: expected a str, got int"),
        (dict(scale=np.inf), ValueError, r"scale: expected a finite number"),
        (dict(rng="seed"), TypeError, r"rng: expected a numpy.random.Generator"),
    ]
    for kw, exc, msg in cases:
        with pytest.raises(exc, match=msg):
            frames_from_arrays(S, W, **kw)
    for kw, exc, msg in [(dict(P=3, F=2), ValueError, r"P: expected an int >= 4, got 3"),
                         (dict(P=5, F=0), ValueError, r"F: expected an int >= 1, got 0"),
                         (dict(P=5, F=2, tilt=np.pi / 2), ValueError, r"tilt: expected"),
                         (dict(P=5, F=2, step=-1.0), ValueError, r"step: expected")]:
        with pytest.raises(exc, match=msg):
            turntable(**kw)


# --------------------------------------------------------------------------- the rigid control
def test_turntable_is_a_rigid_shape_seen_by_a_turning_camera() -> None:
    # Proposition RM6 through the loader's path: W_t = Rs_t S_t, orthonormal camera rows, one
    # shape for all frames; the factorization is exact from the second frame.
    S, W, Rs = turntable(15, 40, rng=11)
    for t in range(40):
        R = Rs[2 * t : 2 * t + 2]
        np.testing.assert_allclose(R @ R.T, np.eye(2), atol=1e-15)
        np.testing.assert_allclose(W[2 * t : 2 * t + 2], R @ S[3 * t : 3 * t + 3], atol=1e-14)
        np.testing.assert_array_equal(S[3 * t : 3 * t + 3], S[:3])
    # The camera turns 5 degrees a frame about the vertical axis: its horizontal image row
    # (orthogonal to that axis) turns by exactly that angle.
    x0, x1 = Rs[0], Rs[2]
    assert abs(x0[1]) < 1e-15 and abs(x1[1]) < 1e-15
    assert np.degrees(np.arccos(np.clip(x0 @ x1, -1, 1))) == pytest.approx(5.0, rel=1e-9)
    fr = frames_from_arrays(S, W)
    res = run(ToyFactorization(15, 3, lam=0.9, rng=0), fr)
    assert res.deviations[0] > 1e-2 and res.deviations[1:].max() < 1e-12


# --------------------------------------------------------------------------- the shared data
def test_shared_sequences_load_and_obey_the_rank_theorem(shared) -> None:
    # Propositions RM2, RM3 on the two real CMU-mocap sequences: the files are the ones the
    # data README describes (checksum), every view lies in the truth's span to rounding
    # (W_t = Rs_t S_t, refitted here by least squares), and the body moves: U*(t) is not one
    # point (the stacked views have rank above 3).
    name, path = shared
    F, P, sha = SHARED[name]
    fr = load_akhter(path)
    assert (fr.params["name"], fr.params["F"], fr.params["P"]) == (name, F, P)
    assert fr.params["sha256"] == sha and fr.params["has_Rs"]
    assert fr.params["scale"] == pytest.approx(3.2, abs=0.1)
    assert fr.params["view_residual"] < 1e-13
    data = scipy.io.loadmat(path)
    S, W = data["S"], data["W"]
    worst = 0.0
    for t in range(F):
        Xc = S[3 * t : 3 * t + 3].T - S[3 * t : 3 * t + 3].T.mean(axis=0)
        A = np.linalg.lstsq(Xc, fr.tokens[t].T, rcond=None)[0]
        worst = max(worst, np.linalg.norm(fr.tokens[t].T - Xc @ A) / np.linalg.norm(Xc @ A))
        np.testing.assert_allclose(W[2 * t : 2 * t + 2], data["Rs"][2 * t : 2 * t + 2]
                                   @ S[3 * t : 3 * t + 3], atol=1e-14)
    assert worst < 1e-13
    s = np.linalg.svd(fr.tokens.reshape(-1, P), compute_uv=False)
    assert s[3] / s[0] > 1e-2
    speed = M.dist_proj(fr.truth[:-1], fr.truth[1:])
    assert 1e-3 < float(np.median(speed)) < 0.1


@pytest.mark.parametrize("lam", [0.3, 0.8, 0.95])
def test_the_memory_sees_the_third_direction_only_through_the_turn(lam) -> None:
    # Proposition RM11: a shape with orthonormal centred columns, a camera turning by delta
    # per frame about an axis it is orthogonal to: the memory's eigenvalues tend to c,
    # (c + |z|) / 2, (c - |z|) / 2 with c = 1 / (1 - lam), z = 1 / (1 - lam exp(2 i delta)).
    P, delta = 10, 5 * np.pi / 180
    F = int(np.ceil(np.log(1e-14) / np.log(lam)))  # lam^F below rounding
    g = np.random.default_rng(12)
    Z = g.standard_normal((P, 3))
    X = np.linalg.qr(Z - Z.mean(axis=0))[0]  # centred, orthonormal columns
    _, _, Rs = turntable(P, F, step=delta, tilt=0.0, rng=0)
    views = np.stack([Rs[2 * t : 2 * t + 2] @ X.T for t in range(F)])
    res = run(ToyFactorization(P, 3, lam=lam, rng=0), views)
    ev = np.linalg.svd(res.final_state, compute_uv=False) ** 2
    c, z = 1 / (1 - lam), abs(1 / (1 - lam * np.exp(2j * delta)))
    np.testing.assert_allclose(ev, [c, (c + z) / 2, (c - z) / 2], rtol=1e-9)


def test_scale_and_rank_rtol_are_checked_once_each() -> None:
    S, W, _ = _deforming(8, 4, rng=10)
    # A scale the data were divided by is > 0, given as an argument or in a file.
    for bad in (0.0, -1.0):
        with pytest.raises(ValueError, match=rf"^scale: expected a finite number > 0, got {bad}"):
            frames_from_arrays(S, W, scale=bad)
    assert frames_from_arrays(S, W, scale=2.5).params["scale"] == 2.5
    for bad in (1.0, 2.0, -0.5, np.nan, np.inf):
        with pytest.raises(ValueError, match=r"^rank_rtol: expected a number in \(0, 1\), got"):
            frames_from_arrays(S, W, rank_rtol=bad)
    with pytest.raises(TypeError, match=r"^rank_rtol: expected a number in \(0, 1\), got None"):
        frames_from_arrays(S, W, rank_rtol=None)
