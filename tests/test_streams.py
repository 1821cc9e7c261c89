"""Streams on disk: every format, the one-line errors, and the chunked distances against
the in-memory diagnostic (grassmann_ssr.streams)."""

from __future__ import annotations

import hashlib
import math
import zipfile
from pathlib import Path

import numpy as np
import pytest

from grassmann_ssr import streams, theory, trajectories
from grassmann_ssr.streams import StreamError, lagged_sq_distances, open_stream


def reference_table(X: np.ndarray, max_lag: int) -> np.ndarray:
    """``D[l - 1, t] = sum (S_(t+l) - S_t)^2`` by explicit float64 differences."""
    T = len(X)
    flat = np.asarray(X, dtype=np.float64).reshape(T, -1)
    m = T - max_lag
    return np.stack([np.sum((flat[lag:lag + m] - flat[:m]) ** 2, axis=1)
                     for lag in range(1, max_lag + 1)])


def token_stream(T: int = 200, shape=(12, 9), seed: int = 0, dtype=np.float32) -> np.ndarray:
    """A drifting random walk plus AR(1) errors, offset far from the origin."""
    rng = np.random.default_rng(seed)
    walk = np.cumsum(rng.normal(size=(T, *shape)) * 0.02, axis=0)
    err = np.zeros(shape)
    errs = []
    for _ in range(T):
        err = 0.5 * err + rng.normal(size=shape) * 0.05
        errs.append(err)
    return (5.0 + walk + np.array(errs)).astype(dtype)


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# --------------------------------------------------------------------------- distances


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("block", [3, 10, 11, 64, 1000])
def test_chunked_table_equals_differences(tmp_path, dtype, block):
    X = token_stream(dtype=dtype)
    np.save(tmp_path / "x.npy", X)
    with open_stream(tmp_path / "x.npy") as s:
        gram = lagged_sq_distances(s, 10, block=block)
        diff = lagged_sq_distances(s, 10, block=block, method="difference")
    ref = reference_table(X, 10)
    assert gram.metric == diff.metric == "frobenius"
    # The Gram form's guarantee is 1e-6 relative (its rigorous bound); differences are the
    # reference computation itself, in another order: to rounding.
    np.testing.assert_allclose(gram.table, ref, rtol=1e-6, atol=0)
    np.testing.assert_allclose(diff.table, ref, rtol=1e-13, atol=0)


def test_gram_guard_recomputes_where_it_would_cancel(tmp_path):
    # Two far-apart clusters visited in turn, with tiny noise: within a cluster the distance
    # is ~1e-7 while the block's reference state lies 1e3 away, so |a|^2 + |b|^2 - 2<a, b>
    # cancels; the guard must find those entries and recompute them by differences.
    rng = np.random.default_rng(3)
    T, n = 120, 40
    A, B = np.zeros(n), np.full(n, 1e3 / math.sqrt(n))
    X = np.stack([(A if (t // 3) % 2 == 0 else B) + 1e-7 * rng.normal(size=n)
                  for t in range(T)])
    np.save(tmp_path / "x.npy", X)
    ref = reference_table(X, 8)
    with open_stream(tmp_path / "x.npy") as s:
        guarded = lagged_sq_distances(s, 8, block=16)
        unguarded = lagged_sq_distances(s, 8, block=16, rtol=1e300)
    assert guarded.recomputed > 0
    np.testing.assert_allclose(guarded.table, ref, rtol=1e-6, atol=0)
    # Without the guard the same entries are wrong by far more than 1e-6 (what it prevents).
    rel = np.abs(unguarded.table - ref) / ref
    assert rel.max() > 1e-3


def test_near_identical_states_keep_their_digits(tmp_path):
    rng = np.random.default_rng(4)
    X = 1000.0 + 1e-6 * rng.normal(size=(80, 30))  # distances 1e-12 of the norms squared
    np.save(tmp_path / "x.npy", X)
    with open_stream(tmp_path / "x.npy") as s:
        D = lagged_sq_distances(s, 8)
    np.testing.assert_allclose(D.table, reference_table(X, 8), rtol=1e-6, atol=0)


@pytest.mark.parametrize("kind", ["bases", "tokens"])
def test_diagnose_stream_equals_in_memory_diagnose(tmp_path, kind):
    if kind == "bases":
        tr = trajectories.make_trajectory("smooth", 10, 2, 300, rng=1, speed=0.003,
                                          drift=[trajectories.IIDNoise(0.01)])
        X = tr.observed
    else:
        X = token_stream(T=300)
    np.save(tmp_path / "x.npy", X)
    with open_stream(tmp_path / "x.npy") as s:
        got, table = streams.diagnose_stream(s, n_boot=30, chunk=37, rng=5)
    assert table.table.shape == (min(64, 300 // 4), 300 - min(64, 300 // 4))
    want = theory.diagnose(X, n_boot=30, rng=5)
    assert got.metric == want.metric == ("projection" if kind == "bases" else "frobenius")
    assert got.best_window == want.best_window
    assert got.identifiable == want.identifiable
    # Stated tolerance: 1e-9 relative on every fitted number (the tables agree to ~1e-15;
    # the fit's grid search is continuous in them).
    for name in ("speed", "noise", "memory", "error_variance"):
        assert getattr(got, name) == pytest.approx(getattr(want, name), rel=1e-9, abs=1e-15)
    for key in want.intervals:
        np.testing.assert_allclose(got.intervals[key], want.intervals[key], rtol=1e-9,
                                   atol=1e-15)
    np.testing.assert_allclose(got.variogram, want.variogram, rtol=1e-12)


def test_span_measures_the_dominant_subspace(tmp_path):
    # Token states X_t = U_t C_t with U_t a basis of G(8, 2): the span of the columns is U_t.
    tr = trajectories.make_trajectory("smooth", 8, 2, 120, rng=2, speed=0.004,
                                      drift=[trajectories.IIDNoise(0.01)])
    rng = np.random.default_rng(0)
    C = rng.normal(size=(120, 2, 5)) + 3.0
    X = np.einsum("tnr,trd->tnd", tr.observed, C)
    np.save(tmp_path / "x.npy", X)
    with open_stream(tmp_path / "x.npy") as s:
        D = lagged_sq_distances(s, 10, span="columns", rank=2)
    with open_stream(tmp_path / "x.npy") as s:
        with pytest.raises(StreamError, match="--rank"):
            lagged_sq_distances(s, 10, span="columns", rank=None)
    np.save(tmp_path / "b.npy", tr.observed)
    with open_stream(tmp_path / "b.npy") as s:
        Db = lagged_sq_distances(s, 10)
    assert D.metric == Db.metric == "projection" and D.coordinates == 2 * 6
    np.testing.assert_allclose(D.table, Db.table, rtol=1e-8, atol=1e-14)


def test_auto_metric_falls_back_when_a_late_frame_is_not_a_basis(tmp_path):
    tr = trajectories.make_trajectory("smooth", 6, 2, 100, rng=0, speed=0.003)
    X = tr.observed.copy()
    X[90] *= 1.5  # one state of the last block is not orthonormal
    np.save(tmp_path / "x.npy", X)
    with open_stream(tmp_path / "x.npy") as s:
        D = lagged_sq_distances(s, 8, block=20)
    assert D.metric == "frobenius" == theory.diagnose(X, n_boot=0).metric
    np.testing.assert_allclose(D.table, reference_table(X, 8), rtol=1e-6)
    with open_stream(tmp_path / "x.npy") as s:
        with pytest.raises(StreamError, match=r"frame 90: not an orthonormal basis"):
            lagged_sq_distances(s, 8, block=20, metric="projection")


def test_reads_stay_within_the_block(tmp_path):
    X = token_stream(T=150)
    np.save(tmp_path / "x.npy", X)
    seen = []
    with open_stream(tmp_path / "x.npy") as s:
        original = s._read

        def spy(start, stop):
            seen.append((start, stop))
            return original(start, stop)

        s._read = spy
        lagged_sq_distances(s, 10, block=16)
    assert max(stop - start for start, stop in seen) <= 16
    assert [a for a, _ in seen] == list(range(0, 150, 16))  # each frame read once, in order


def test_nan_frame_is_named(tmp_path):
    X = token_stream(T=100)
    X[57, 3, 2] = np.nan
    np.save(tmp_path / "x.npy", X)
    with open_stream(tmp_path / "x.npy") as s:
        with pytest.raises(StreamError, match=r"x\.npy: frame 57: NaN or Inf"):
            lagged_sq_distances(s, 8)


def test_too_short_for_the_lags(tmp_path):
    np.save(tmp_path / "x.npy", token_stream(T=15))
    with open_stream(tmp_path / "x.npy") as s:
        with pytest.raises(StreamError, match="too short: 15 frames"):
            lagged_sq_distances(s, 8)


# --------------------------------------------------------------------------- formats


def test_npy_digest_and_fortran_order(tmp_path):
    X = token_stream(T=40)
    np.save(tmp_path / "c.npy", X)
    np.save(tmp_path / "f.npy", np.asfortranarray(X))
    for name in ("c.npy", "f.npy"):
        with open_stream(tmp_path / name, hash_reads=True) as s:
            np.testing.assert_array_equal(s.read(5, 17), X[5:17])
            for _ in s.blocks(7):
                pass
            assert s.sha256() == sha(tmp_path / name)
    with open_stream(tmp_path / "c.npy", hash_reads=True) as s:  # out of order: reads the file
        s.read(10, 20)
        assert s.sha256() == sha(tmp_path / "c.npy")


def test_npz_members(tmp_path):
    X = token_stream(T=30)
    np.savez_compressed(tmp_path / "two.npz", states=X, other=X[:3])
    np.savez(tmp_path / "one.npz", X)
    with open_stream(tmp_path / "two.npz", key="states") as s:
        np.testing.assert_array_equal(s.read(20, 30), X[20:])
        np.testing.assert_array_equal(s.read(0, 10), X[:10])  # backwards: reopened
    with open_stream(tmp_path / "one.npz") as s:
        assert s.key == "arr_0" and s.frames == 30
    with pytest.raises(StreamError, match=r"no array 'stats' \(--key\); it holds"):
        open_stream(tmp_path / "two.npz", key="stats")
    with pytest.raises(StreamError, match=r"holds 2 arrays .* choose one with --key"):
        open_stream(tmp_path / "two.npz")


def test_folder_in_natural_order_and_its_errors(tmp_path):
    X = token_stream(T=12)
    folder = tmp_path / "frames"
    folder.mkdir()
    for t in range(12):
        np.save(folder / f"state_{t}.npy", X[t])
    (folder / "notes.txt").write_text("not a frame")
    with open_stream(folder) as s:
        assert s.format == "folder" and s.frames == 12
        np.testing.assert_array_equal(s.read(0, 12), X)  # state_2 before state_10
        assert s.frame_name(10) == "frame 10 (state_10.npy)"
        digest = s.sha256()
    np.save(folder / "state_5.npy", X[5][:, :4])
    with pytest.raises(StreamError, match=r"frame 5 \(state_5\.npy\): shape \(12, 4\)"):
        open_stream(folder)
    np.save(folder / "state_5.npy", X[5])
    with open_stream(folder) as s:
        assert s.sha256() == digest


@pytest.mark.parametrize("array, words", [
    (np.arange(20.0), "a 1-D array of 20 numbers"),
    (np.zeros((0, 3, 3)), "got 0 frames"),
    (np.zeros((5, 0)), "non-empty states"),
    (np.array(["a", "b"]), "real numeric states"),
])
def test_not_a_sequence_of_states(tmp_path, array, words):
    np.save(tmp_path / "x.npy", array)
    with pytest.raises(StreamError, match=words):
        open_stream(tmp_path / "x.npy")


def test_bad_files(tmp_path):
    with pytest.raises(StreamError, match="no such file"):
        open_stream(tmp_path / "missing.npy")
    (tmp_path / "x.csv").write_text("1,2")
    with pytest.raises(StreamError, match=r"unknown format '\.csv'"):
        open_stream(tmp_path / "x.csv")
    (tmp_path / "junk.npy").write_bytes(b"not numpy at all")
    with pytest.raises(StreamError, match=r"junk\.npy: not a \.npy file"):
        open_stream(tmp_path / "junk.npy")
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(StreamError, match="Python objects"):
        open_stream(tmp_path / "obj.npy")
    np.save(tmp_path / "t.npy", token_stream(T=20))
    data = (tmp_path / "t.npy").read_bytes()
    (tmp_path / "t.npy").write_bytes(data[: len(data) // 2])
    with pytest.raises(StreamError, match="truncated"):
        open_stream(tmp_path / "t.npy")
    (tmp_path / "z.npz").write_bytes(b"PK not a zip")
    with pytest.raises(StreamError, match=r"z\.npz: cannot read it as npz"):
        open_stream(tmp_path / "z.npz")
    with zipfile.ZipFile(tmp_path / "e.npz", "w"):
        pass
    with pytest.raises(StreamError, match="holds 0 arrays"):
        open_stream(tmp_path / "e.npz")


def test_torch_formats(tmp_path):
    torch = pytest.importorskip("torch")
    X = token_stream(T=25)
    t = torch.from_numpy(X)
    torch.save(t, tmp_path / "stacked.pt")
    torch.save([t[i].clone() for i in range(25)], tmp_path / "list.pth")
    torch.save({"state": t, "other": t[:2]}, tmp_path / "dict.pt")
    torch.save(t.to(torch.bfloat16), tmp_path / "bf16.pt")
    for name, key in (("stacked.pt", None), ("list.pth", None), ("dict.pt", "state")):
        with open_stream(tmp_path / name, key=key) as s:
            assert s.format == "torch" and s.frames == 25
            np.testing.assert_array_equal(s.read(3, 9), X[3:9])
    with open_stream(tmp_path / "bf16.pt") as s:
        assert s.dtype == np.float32
        np.testing.assert_allclose(s.read(0, 25), X, rtol=1e-2)
    torch.save([t[0], t[1][:, :3]], tmp_path / "mixed.pt")
    with pytest.raises(StreamError, match="frame 1: shape"):
        open_stream(tmp_path / "mixed.pt")
    with pytest.raises(StreamError, match=r"holds 2 entries .*choose one with --key"):
        open_stream(tmp_path / "dict.pt")


class _Payload:
    """Pickles as a call to os.system: what a malicious checkpoint does."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        import os

        return (os.system, (f"touch {self.marker}",))


@pytest.mark.parametrize("how", ["torch.save", "raw pickle"])
def test_a_pickle_that_would_run_code_is_refused(tmp_path, how):
    torch = pytest.importorskip("torch")
    import pickle

    marker = tmp_path / "marker"
    path = tmp_path / "evil.pt"
    if how == "torch.save":
        torch.save({"state": _Payload(marker)}, path)
    else:
        path.write_bytes(pickle.dumps(_Payload(marker)))
    assert not marker.exists()  # saving did not run it either
    with pytest.raises(StreamError, match=r"evil\.pt: refused: its pickle would run code"):
        open_stream(path)
    assert not marker.exists()


def test_safetensors(tmp_path):
    pytest.importorskip("safetensors")
    from safetensors.numpy import save_file

    X = token_stream(T=20)
    save_file({"states": X, "extra": X[:2].copy()}, str(tmp_path / "x.safetensors"))
    with open_stream(tmp_path / "x.safetensors", key="states") as s:
        np.testing.assert_array_equal(s.read(4, 20), X[4:])
    with pytest.raises(StreamError, match="choose one with --key"):
        open_stream(tmp_path / "x.safetensors")


def test_hdf5(tmp_path):
    h5py = pytest.importorskip("h5py")
    X = token_stream(T=30)
    with h5py.File(tmp_path / "x.h5", "w") as f:
        f.create_dataset("run/states", data=X, chunks=(4, *X.shape[1:]))
    with open_stream(tmp_path / "x.h5") as s:  # the only dataset
        assert s.key == "run/states"
        np.testing.assert_array_equal(s.read(7, 30), X[7:])
    with pytest.raises(StreamError, match="no dataset 'states'"):
        open_stream(tmp_path / "x.h5", key="states")
    with open_stream(tmp_path / "x.h5", key="/run/states") as s:
        D = lagged_sq_distances(s, 5, block=6)
    np.testing.assert_allclose(D.table, reference_table(X, 5), rtol=1e-6)
