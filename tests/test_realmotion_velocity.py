"""The velocity-aware regularizer in the real-motion study (experiments/realmotion/velocity.py).

Its gain rule (the tracking index read from a stream) is checked by Monte Carlo
on streams of the model it assumes and against the Euclidean second differences
it approximates; its two placements against direct computations; its wiring
into the study's cells on small synthetic sequences (its rows differ from the
model alone's, its gate changes the rows with outlier frames and not the others).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.io

import realmotion.cells
from grassmann_ssr import manifold
from grassmann_ssr.alphabeta import GeodesicAlphaBeta
from nrsfm_synthetic import deforming_sequence
from realmotion import velocity
from realmotion.cells import MocapCell, run_cell


def _dwna_stream(index: float, T: int, seed: int, sigma: float = 2e-6):
    """A stream of G(6, 2) near a point: the tangent coordinates follow the discrete
    white-noise-acceleration model (sigma_a = index * sigma) plus white noise sigma."""
    g = np.random.default_rng(seed)
    w = index * sigma * g.standard_normal((T, 4, 2))
    u = np.cumsum(w, 0)
    path = np.cumsum(u - w / 2, 0)  # p' = p + u + w'/2, u' = u + w'
    H = np.zeros((T, 6, 2))
    H[:, 2:] = path + sigma * g.standard_normal((T, 4, 2))
    return manifold.exp(np.eye(6)[:, :2], H), H


@pytest.mark.parametrize("index", [0.5, 2.0, 10.0])
def test_the_tracking_index_is_read_back_from_a_stream_of_its_model(index) -> None:
    est = [velocity.tracking_index_from_stream(_dwna_stream(index, 3000, s)[0])
           for s in range(4)]
    # The moment estimator's spread at T = 3000 and 8 coordinates: a few per cent.
    assert math.exp(np.mean(np.log(est))) == pytest.approx(index, rel=0.15), est


def test_the_moments_are_the_tangent_coordinates_second_differences() -> None:
    # Near a point the second differences of log-coordinates are those of the chart: the
    # geodesic construction agrees with the Euclidean one to first order in the steps.
    Y, H = _dwna_stream(2.0, 400, 3, sigma=1e-5)
    D = H[2:] - 2 * H[1:-1] + H[:-2]
    euclid = [np.mean(np.sum(D[: len(D) - j] * D[j:], axis=(1, 2))) for j in range(3)]
    got = velocity.second_difference_moments(Y)
    np.testing.assert_allclose(got, euclid, rtol=2e-2)
    # Another representative of each subspace changes nothing (the stream is aligned).
    Q = np.linalg.qr(np.random.default_rng(0).standard_normal((len(Y), 2, 2)))[0]
    np.testing.assert_allclose(velocity.second_difference_moments(Y @ Q), got, rtol=1e-8)


def test_a_stream_without_noise_passes_through_and_one_without_acceleration_is_smoothed(
) -> None:
    Y, _ = _dwna_stream(2e6, 600, 1, sigma=1e-12)  # accelerating, noise 1e-12 rad only
    g = np.random.default_rng(2)
    H = np.zeros((600, 6, 2))
    H[:, 2:] = 1e-3 * np.arange(600)[:, None, None] + 1e-4 * g.standard_normal((600, 4, 2))
    still = velocity.tracking_index_from_stream(manifold.exp(np.eye(6)[:, :2], H))
    # Constant speed and noise: the acceleration fitted is zero within its error.
    assert still < 0.05
    with pytest.raises(ValueError, match=r"^stream: expected shape \(T, n, r\) with T >= 5"):
        velocity.tracking_index_from_stream(Y[:4])
    assert velocity.tracking_index_from_stream(Y) > 10


def test_post_hoc_filters_the_updated_frames_from_the_first_full_rank_one() -> None:
    Y, _ = _dwna_stream(2.0, 30, 4, sigma=1e-3)
    updated = np.ones(30, dtype=bool)
    updated[[0, 12, 13]] = False
    out = velocity.post_hoc(Y, updated, 3, GeodesicAlphaBeta(0.6, 0.3))
    np.testing.assert_array_equal(out[:3], Y[:3])
    f, last = GeodesicAlphaBeta(0.6, 0.3), None
    for t in range(3, 30):
        if updated[t]:
            last = f.step(Y[t])
        np.testing.assert_array_equal(out[t], last)
    np.testing.assert_array_equal(out[12], out[11])  # a skipped frame repeats the estimate
    states = np.zeros((5, 6, 2))
    states[2:, 0, 0] = 1.0
    states[3:, 1, 1] = 1e-3
    assert velocity.full_rank_from(states) == 3
    assert velocity.full_rank_from(np.zeros((4, 6, 2))) == 4


def test_the_spec_builds_the_kalman_gains_of_the_index() -> None:
    f = velocity.VELOCITY["alphabeta gated post hoc"].build(1.0)
    assert (f.alpha, f.beta, f.gate) == (0.75, 0.5, 3.0)
    assert velocity.VELOCITY["alphabeta"].build(1.0).gate is None
    with pytest.raises(ValueError, match="placement"):
        velocity.VelocitySpec(None, "inside")


# --------------------------------------------------------------------------- in the cells
@pytest.fixture(scope="module")
def bend(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("nrsfm") / "bend.mat"
    scipy.io.savemat(path, deforming_sequence(10, 150, seed=1))
    return str(path)


def _row(path: str, cond: str, reg: str, seed: int = 0):
    cell = MocapCell("compare", "bend", path, cond, 0.5, reg, 1, seed, 20, 0,
                     keep=("gains",) if reg in velocity.VELOCITY else ())
    return run_cell(cell)


@pytest.mark.parametrize("reg", list(velocity.VELOCITY))
def test_the_regularizer_changes_the_rows_of_a_noisy_run(bend: str, reg: str) -> None:
    alone, _ = _row(bend, "noise 3%", "none")
    row, arrays = _row(bend, "noise 3%", reg)
    assert row["dev_mean"] != alone["dev_mean"] and row["shape_err"] != alone["shape_err"]
    assert math.isfinite(row["dev_mean"]) and row["F"] == alone["F"]
    index, alpha, beta, _ = arrays["gains"]
    # The gains are the Kalman filter's for the index the cell read from the stream.
    f = GeodesicAlphaBeta.from_tracking_index(index)
    assert (alpha, beta) == (f.alpha, f.beta) and 0 < alpha < 1


def test_the_tracking_index_is_read_without_the_truth(bend: str) -> None:
    # The same views with another truth: the gains do not move.
    fr = realmotion.cells.cell_frames(MocapCell("compare", "bend", bend, "noise 3%", 0.5,
                                                "alphabeta post hoc", 1, 0, 20, 0))
    from dataclasses import replace

    other = replace(fr, truth=np.ascontiguousarray(fr.truth[::-1]))
    cell = MocapCell("compare", "bend", bend, "noise 3%", 0.5, "alphabeta post hoc", 1, 0,
                     20, 0, keep=("gains",))
    a = run_cell(cell, fr)[1]["gains"]
    b = run_cell(cell, other)[1]["gains"]
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("placement", ["", " post hoc"])
def test_the_gate_changes_the_runs_with_outlier_frames_only(bend: str, placement: str) -> None:
    for seed in (0, 1):
        plain, _ = _row(bend, "noise 3%", f"alphabeta{placement}", seed)
        gated, arrays = _row(bend, "noise 3%", f"alphabeta gated{placement}", seed)
        # Gaussian noise on 21 tangent coordinates: the gate (3 times the scale) never fires.
        assert arrays["gains"][3] == 0
        assert gated["dev_mean"] == pytest.approx(plain["dev_mean"], rel=1e-9)
    plain, _ = _row(bend, "outliers 5%", f"alphabeta{placement}")
    gated, arrays = _row(bend, "outliers 5%", f"alphabeta gated{placement}")
    assert arrays["gains"][3] > 0
    assert gated["dev_mean"] < 0.99 * plain["dev_mean"]


def test_a_velocity_cell_keeps_its_gains(tmp_path: Path) -> None:
    cfg = realmotion.cells.MocapConfig(("bend",), ("0" * 64,), conditions=("noise 1%",),
                                       lams=(0.5, 0.9), windows=(4,), seeds=2, burn=10)
    cells = realmotion.cells.compare_cells(cfg, ["x.mat"], {("bend", "noise 1%"): 0.9})
    ab = [c for c in cells if c.reg in velocity.VELOCITY]
    # Every placement and gate, at the best and the under-smoothed lam, each seed.
    assert len(ab) == len(velocity.VELOCITY) * 2 * 2
    assert all("gains" in c.keep and c.window == 1 for c in ab)


def _digest(row: dict, arrays: dict) -> str:
    import hashlib

    h = hashlib.sha256(repr(row).encode())
    for k in sorted(arrays):
        h.update(k.encode() + arrays[k].tobytes())
    return h.hexdigest()


def test_the_velocity_cells_of_a_setting_run_the_model_alone_once(bend: str,
                                                                  monkeypatch) -> None:
    # The four velocity-aware cells of one setting share the model alone's run: in one
    # process the model alone runs once for them, and every row and array is what the
    # cell computes on its own (here: on a copy of its frames, which nothing shares).
    from dataclasses import replace

    def cell(reg: str, lam: float = 0.5) -> MocapCell:
        return MocapCell("compare", "bend", bend, "outliers 5%", lam, reg, 1, 0, 20, 0,
                         keep=("deviations", "gains"))

    fr = realmotion.cells.cell_frames(cell("alphabeta"))
    alone_runs = []
    real_run = realmotion.cells.toy_recurrent.run

    def counting_run(model, frames, regularizer=None, **kwargs):
        result = real_run(model, frames, regularizer, **kwargs)
        if regularizer is None:
            alone_runs.append(result)
        return result

    monkeypatch.setattr(realmotion.cells.toy_recurrent, "run", counting_run)
    regs = list(velocity.VELOCITY)
    alone = [_digest(*run_cell(cell(reg), replace(fr))) for reg in regs]
    assert len(alone_runs) == len(regs)  # each copy of the frames: its own run
    alone_runs.clear()
    shared = [_digest(*run_cell(cell(reg), fr)) for reg in regs]
    assert shared == alone
    assert len(alone_runs) == 1
    # Another memory is another run; the first one's entry is still there afterwards.
    run_cell(cell("alphabeta", lam=0.9), fr)
    assert len(alone_runs) == 2
    assert _digest(*run_cell(cell("alphabeta post hoc"), fr)) == alone[2]
    assert len(alone_runs) == 2
    # The shared read-outs are read-only: a cell cannot change another's input.
    assert not any(r.readouts.flags.writeable or r.updated.flags.writeable for r in alone_runs)
