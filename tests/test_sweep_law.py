"""The theory studies of the sweep: their runs (sweep.law_cells) and claims 7 and 8.

The decision rules are pinned on constructed inputs at their boundaries; the
runs are checked against what they must be (spans kept, k = 1 is no
regularization, a step response settles at 1, memories that a constructed
exponential response implies).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import sweep.law_cells
import sweep.law_claims as lc
from grassmann_ssr import manifold, theory
from studykit.stats import Ratio
from sweep.cell_id import extras_of
from sweep.table import Table
from sweep.vocab import DIAGNOSIS_LAYOUT, FEEDS, TOKEN_NOISE, TOKENS_PER_FRAME, TRACKER_GAMMA

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


# ----------------------------------------------------------------------------- helpers
def _row(cell_id: str, **cols) -> dict:
    parts = cell_id.split("|")
    base = {"cell_id": cell_id, "study": parts[0], "loop": parts[1], "scenario": parts[2],
            "drift": parts[3].split("=")[0], "level": float(parts[3].split("=")[1]),
            "regularizer": parts[4], "reg_name": parts[4].split("(")[0], "window": 1.0,
            "speed": float(parts[6][2:]), "T": float(parts[7][2:]), "n": 16.0, "r": 2.0,
            "seed": float(parts[11][5:]), "affinity": "", "combine": "", "feed": "",
            "msd_tail": 1.0, "dev_mean": 1.0}
    base.update(cols)
    return base


def _cid(study, loop, reg, k, seed, level=0.02, v=0.005, T=200, extras=""):
    return (f"{study}|{loop}|smooth|iid={level!r}|{reg}|k={k}|v={v!r}|T={T}|s=1|n=16|r=2|"
            f"seed={seed}" + extras)


def _point(measured: float, predicted: float, *, low=None, high=None, regime=True,
           why="", study="phase") -> lc.PhasePoint:
    low = measured * 0.98 if low is None else low
    high = measured * 1.02 if high is None else high
    return lc.PhasePoint(study, "tracker", 16, 2, 1.0, 0.02, 0.005, "raw", 8, 0.5,
                         Ratio(measured, low, high, 3), predicted, 0.01, regime,
                         "" if regime else (why or "nonlinear update"))


# ----------------------------------------------------------------------------- small parts
def test_extras_of_reads_the_named_parts_after_the_twelve_fields():
    assert extras_of(_cid("phase", "tracker", "none", 1, 0, extras="|gamma=0.25")) == \
        {"gamma": 0.25}
    assert extras_of(_cid("main", "tracker", "none", 1, 0)) == {}


def test_the_tracker_default_is_what_the_runs_use():
    # The memory figure names the default; the runs leave gamma to the package.
    U0 = manifold.random_point(16, 2, rng=0)
    assert sweep.law_cells.make_model("tracker", 16, 2, U0, 0).gamma == TRACKER_GAMMA


def test_the_memory_figure_names_the_configured_step():
    import matplotlib.pyplot as plt

    import sweep.law_figures
    t = np.arange(60)
    mem = {("tracker", None): {"response": 1 - 0.5 ** (t + 1), "memory": 0.5}}
    fig = sweep.law_figures.memory(mem, SimpleNamespace(memory_step=0.025))
    try:
        assert fig.axes[0].get_xlabel() == "frames after a 0.025 rad step of the truth"
        assert f"its default, {TRACKER_GAMMA:g})" in fig.get_suptitle()
    finally:
        plt.close(fig)


def test_the_law_figures_import_no_run_logic():
    code = ("import sys, sweep.law_figures, sweep.law_claims\n"
            "print(sorted(m for m in ('sweep.cells', 'sweep.plan', 'sweep.law_cells', "
            "'drift_sweep') if m in sys.modules))")
    env = {**os.environ, "PYTHONPATH": str(EXPERIMENTS)}
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


def test_measured_best_window_refines_a_parabola_in_log_k():
    windows = np.array([2.0, 3, 4, 6, 8, 12, 16, 24, 32, 48])
    k0 = 7.3
    ratios = 0.3 + 0.05 * (np.log(windows) - np.log(k0)) ** 2  # a parabola in log k
    k, edge = lc.measured_best_window(windows, ratios)
    assert k == pytest.approx(k0, rel=1e-9) and not edge
    # The minimum at the largest window: a lower bound, flagged.
    k, edge = lc.measured_best_window(windows, 1.0 - 0.01 * np.arange(windows.size))
    assert k == 48 and edge
    # SSR never helps: k = 1 (ratio 1 by definition) wins.
    k, edge = lc.measured_best_window(windows, np.full(windows.size, 1.2))
    assert k == 1 and not edge


def test_phase_regime_names_each_reason():
    assert lc.phase_regime("tracker", 0.3, 2, "raw", 0.001, 0.01, 200) == ""
    why = lc.phase_regime("attention-gated", 0.9, 8, "corrected", 0.01, 0.2, 200)
    assert why.startswith("nonlinear update") and "bias angle" in why and "lag" in why
    assert "noise angle" in lc.phase_regime("tracker", 0.3, 2, "raw", 0.001, 0.2, 200)


# ----------------------------------------------------------------------------- claim 7
def test_claim7_sign_rule_at_its_boundary():
    # 9 of 10 decisive settings with the right sign: exactly 90 % holds; 8 of 10 does not.
    good = [_point(0.5, 0.55) for _ in range(9)]
    wrong = _point(0.5, 1.2, regime=False)  # the wrong side of 1, outside the regime
    assert lc.claim7([*good, wrong]).verdict == "holds"
    assert lc.claim7([*good[:8], wrong, _point(0.5, 1.3, regime=False)]).verdict.startswith(
        "partly: the size holds")
    # A setting whose interval contains 1 is not decisive: its sign does not count.
    undecided = _point(0.9, 1.5, low=0.8, high=1.1, regime=False)
    assert lc.claim7([*good[:1], undecided]).verdict == "holds"


def test_claim7_size_rule_at_15_percent():
    at = _point(1.15 * 0.4, 0.4)  # measured / predicted - 1 = 15 % exactly
    assert lc.claim7([at]).verdict == "holds"
    over = _point(1.1501 * 0.4, 0.4)
    assert lc.claim7([over]).verdict == "partly: the sign holds, the size does not"
    # Outside the regime a large error does not count against the size.
    assert lc.claim7([at, _point(0.2, 0.5, regime=False)]).verdict == "holds"
    assert lc.claim7([]).verdict == "not measured"


def test_phase_data_uses_the_tracker_noise_and_the_feedback_law():
    # A constructed phase setting: the prediction is the feedback law with the memory of
    # the memory study and the tracker's noise (sigma^2 + eta^2 / m) s (docs/theory.md, T6).
    beta, sigma, v, k = 0.6, 0.02, 0.005, 8
    t = np.arange(200)
    resp = 1 - beta ** (t + 1)
    rows, arrays = [], {}
    for seed in range(3):
        mid = _cid("memory", "tracker", "none", 1, seed, level=0.0, v=0.01, T=220,
                   extras="|gamma=1.0")
        rows.append(_row(mid))
        arrays[mid] = {"step_response": resp}
        base = _cid("phase", "tracker", "none", 1, seed, extras="|gamma=1.0")
        ssr = _cid("phase", "tracker", "ssr(dot,linear,raw)", k, seed, extras="|gamma=1.0")
        rows.append(_row(base, msd_tail=2.0 + seed))
        rows.append(_row(ssr, msd_tail=0.5 * (2.0 + seed), reg_name="ssr", window=float(k),
                         feed="raw", affinity="dot", combine="linear"))
    tab = Table(rows)
    mem = lc.memories(tab, arrays)
    assert mem[("tracker", 1.0)]["memory"] == pytest.approx(beta, abs=1e-12)
    (p,) = lc.phase_data(tab, mem)
    noise = (sigma**2 + TOKEN_NOISE**2 / TOKENS_PER_FRAME) * 28
    expected = theory.predicted_ratio(k, math.sqrt(noise / 28), v, 16, 2, memory=beta,
                                      placement="feedback")
    assert p.predicted == pytest.approx(expected, rel=1e-12)
    assert p.measured.value == pytest.approx(0.5, rel=1e-12) and p.measured.n == 3


# ----------------------------------------------------------------------------- claim 8
def _diag(k_pred, k_meas, r_pred, r_meas, *, ident=True, edge=False, best=None):
    return {"loop": "tracker", "feed": "raw", "identifiable": ident, "k_predicted": k_pred,
            "k_measured": k_meas, "edge": edge, "ratio_predicted": r_pred,
            "ratio_measured": r_meas, "best_measured": r_meas if best is None else best}


def test_claim8_window_and_ratio_rules_at_their_boundaries():
    ok = _diag(12.0, 10.0, 0.345, 0.3)  # k* 20 % off, ratio exactly 15 % off
    assert lc.claim8([ok, ok]).verdict == "holds"
    assert lc.claim8([ok, _diag(12.1, 10.0, 0.3, 0.3)]).verdict.startswith(
        "partly: best window within 20 % in 1 of 2")
    assert "ratio within 15 % in 1 of 2" in lc.claim8([ok, _diag(10, 10, 0.3451, 0.3)]).verdict
    # A best window at the grid's edge is not a measurement; a non-identifiable stream
    # does not count; a flat curve must be predicted flat.
    assert lc.claim8([ok, _diag(90, 48, 0.3, 0.3, edge=True)]).verdict == "holds"
    assert lc.claim8([ok, _diag(3, 40, 2.0, 0.2, ident=False)]).verdict == "holds"
    flat = _diag(2, 1, 0.97, 1.0, best=0.98)
    assert lc.claim8([ok, flat]).verdict == "holds"
    assert "flat curves recognised in 0 of 1" in lc.claim8(
        [ok, _diag(2, 1, 0.9, 1.0, best=0.98)]).verdict
    assert lc.claim8([_diag(3, 4, 0.5, 0.5, ident=False)]).verdict == "not measured"


def test_diagnostic_data_reads_the_diagnosis_in_its_documented_order():
    cid = _cid("diagnostic", "open", "none", 1, 0, v=0.0025, T=300)
    values = {name: float(i) for i, name in enumerate(DIAGNOSIS_LAYOUT)}
    values["identifiable"] = 1.0
    windows = np.array([2.0, 4, 8, 16])
    arrays = {cid: {"diagnosis": np.array([values[f] for f in DIAGNOSIS_LAYOUT]),
                    "posthoc_windows": windows,
                    "posthoc": np.array([[0.8, 0.6, 0.7, 0.9], [0.5, 0.4, 0.45, 0.6]]),
                    "posthoc_at_prediction": np.array([0.61, 0.41])}}
    data = lc.diagnostic_data(Table([_row(cid)]), arrays)
    assert [d["feed"] for d in data] == list(FEEDS)
    for i, d in enumerate(data):
        assert d["k_predicted"] == values[f"best_window_{FEEDS[i]}"]
        assert d["ratio_predicted"] == values[f"ratio_{FEEDS[i]}"]
        assert d["ratio_measured"] == arrays[cid]["posthoc_at_prediction"][i]
        assert d["best_measured"] == pytest.approx(arrays[cid]["posthoc"][i].min())
        assert d["ratio_sv"] == pytest.approx(0.02 / 0.0025)


# ----------------------------------------------------------------------------- the runs
def test_aligned_stream_keeps_the_spans_and_removes_the_representatives_jumps():
    rng = np.random.default_rng(0)
    U = manifold.random_point(8, 2, rng=rng)
    steps = [manifold.exp(U, 0.01 * t * manifold.random_tangent(U, rng=1)) for t in range(6)]
    # Arbitrary rotations and sign flips inside each span, as an SVD read-out gives them.
    jumbled = np.stack([X @ manifold.random_point(2, 2, rng=t) for t, X in enumerate(steps)])
    A = sweep.law_cells.aligned_stream(jumbled)
    np.testing.assert_allclose(manifold.dist_proj(A, jumbled), 0.0, atol=1e-12)
    for t in range(1, A.shape[0]):
        # consecutive representatives as close as the spans allow (Procrustes)
        assert np.linalg.norm(A[t] - A[t - 1]) < 0.05
        assert np.linalg.norm(jumbled[t] - jumbled[t - 1]) > 0.1


def test_posthoc_window_one_is_no_regularization():
    from grassmann_ssr import trajectories

    tr = trajectories.make_trajectory("static", 6, 2, 60, rng=1,
                                      drift=[trajectories.IIDNoise(0.02)])
    r = sweep.law_cells.posthoc_ratios(tr.observed, tr.truth, [1, 4], burn=10)
    np.testing.assert_allclose(r[:, 0], 1.0, rtol=1e-12)
    # a static truth: averaging 4 noisy states lowers the MSD (about 1/4 raw)
    assert r[FEEDS.index("raw"), 1] == pytest.approx(0.25, rel=0.3)


@pytest.mark.parametrize("loop", ["tracker", "attention-overwrite", "attention-gated"])
def test_step_response_settles_at_one(loop):
    dev, resp = sweep.law_cells.step_response(loop, 10, 2, 120, 0.01, seed=0)
    assert dev.shape == (120,) and resp.shape == (100,)
    assert resp[-1] == pytest.approx(1.0, abs=0.02)
    beta = theory.memory_from_step_response(resp)
    assert 0.0 < beta < 0.97
