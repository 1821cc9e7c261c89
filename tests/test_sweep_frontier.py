"""The drift sweep's frontier study: its cells, its lag measurement and claims 9 and 10.

The claims are checked on points made up to sit at their rules' boundaries;
the expected bounds and margins are computed here from the propositions
(:mod:`grassmann_ssr.frontier`, :mod:`grassmann_ssr.theory`), never by the
claim code under test.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import sweep.frontier_claims as fc
from grassmann_ssr import frontier, manifold, selfexpr, theory
from studykit.regularizers import RegularizerSpec
from sweep.cell_id import split_cell_id
from sweep.cells import along_track_lag, run_cell
from sweep.plan import SweepConfig, build_cells, frontier_cells, validate
from sweep.table import Table
from sweep.vocab import TOKEN_NOISE, TOKENS_PER_FRAME

V, SIGMA, S = 0.01, 0.02, 28


# ----------------------------------------------------------------------------- the lag
def _geodesic(T: int, speed: float, seed: int = 0):
    rng = np.random.default_rng(seed)
    U0 = manifold.random_point(8, 2, rng=rng)
    H = manifold.random_tangent(U0, rng=rng)
    H /= np.linalg.norm(H)
    t = np.arange(T, dtype=np.float64)
    return np.stack([manifold.exp(U0, x * speed * H) for x in t]), U0, H


@pytest.mark.parametrize("lag", [0.0, 1.5, 4.0, -2.0])
def test_along_track_lag_reads_a_shift_along_the_geodesic(lag: float) -> None:
    truth, U0, H = _geodesic(60, 0.01)
    shifted = np.stack([manifold.exp(U0, (t - lag) * 0.01 * H) for t in range(60)])
    assert along_track_lag(shifted, truth) == pytest.approx(lag, abs=1e-9)


def test_along_track_lag_is_nan_on_a_static_truth() -> None:
    truth = np.broadcast_to(np.eye(6)[:, :2], (20, 6, 2))
    assert math.isnan(along_track_lag(truth.copy(), truth))


def test_the_ramp_regularizer_lags_by_its_design() -> None:
    # FixedWindow with the ramp's taps, on a noiseless geodesic: the measured lag is the
    # ramp's (T11), computed from its taps here, sum_j j g_j.
    truth, _, _ = _geodesic(80, 0.005)
    spec = RegularizerSpec("ramp", lag=2.5, feed="raw")
    reg = spec.build(1)
    out = np.stack([reg.step(x) for x in truth])
    taps = frontier.ramp_filter(2.5).b
    assert along_track_lag(out, truth) == pytest.approx(float(np.arange(taps.size) @ taps),
                                                        abs=2e-3)


# ----------------------------------------------------------------------------- the plan
def test_frontier_cells_use_the_cell_id_grammar_and_pair_with_the_main_study() -> None:
    cfg = SweepConfig()
    cells = frontier_cells(cfg)
    for c in cells:
        head, tagged = split_cell_id(c.cell_id)
        assert head["study"] == "frontier" and set(tagged) >= {"k", "v", "T", "s", "n", "r",
                                                                "seed"}
    # Each loop's memory grid, the ramp, and the alpha-beta filter where states are bases.
    n_smooth = (len(cfg.frontier_alphas) + len(cfg.frontier_gammas)
                + 2 * len(cfg.frontier_temperatures) + 4 + 2)
    assert len(cells) == cfg.frontier_seeds * (n_smooth + 3)
    labels = {c.reg.label for c in cells}
    assert "alphabeta(index=0.01)" in labels
    assert {c.seed for c in cells} == set(range(cfg.frontier_seeds))
    # The main study's smooth i.i.d. cells keep their lag only with the frontier study.
    main = [c for c in build_cells(cfg) if c.study == "main"]
    assert all((c.scenario, c.drift) == ("smooth", "iid") for c in main if "lag" in c.keep)
    assert any("lag" in c.keep for c in main)
    without = SweepConfig(studies=tuple(s for s in cfg.studies if s != "frontier"))
    assert not any(c.keep for c in build_cells(without) if c.study == "main")


def test_the_ramp_is_the_open_loops_convex_optimum() -> None:
    cfg = SweepConfig()
    (ramp,) = {c.reg for c in frontier_cells(cfg) if c.reg.name == "ramp"}
    q = cfg.level**2 * cfg.r * (cfg.n - cfg.r) / cfg.speed**2
    # best_convex minimises L^2 + q N*(L): check the lag against a fine scan of that sum.
    grid = np.linspace(0.5, 6.0, 20001)
    scan = grid[np.argmin(grid**2 + q * frontier.convex_frontier(grid))]
    assert ramp.lag == pytest.approx(scan, abs=1e-3)


def test_a_config_without_the_frontier_fields_reads_back_as_today() -> None:
    old = json.loads(SweepConfig().to_json())
    for name in ("frontier_alphas", "frontier_gammas", "frontier_temperatures",
                 "frontier_index", "frontier_seeds"):
        del old[name]
    assert SweepConfig.from_json(json.dumps(old)) == SweepConfig()


@pytest.mark.parametrize(("field", "value", "flag"), [
    ("frontier_alphas", (0.5, 1.5), "--frontier-alphas"),
    ("frontier_gammas", (), "--frontier-gammas"),
    ("frontier_temperatures", (0.0,), "--frontier-temperatures"),
    ("frontier_index", -1.0, "--frontier-index"),
    ("frontier_seeds", 0, "--frontier-seeds"),
])
def test_bad_frontier_axes_are_refused_by_name(field, value, flag) -> None:
    with pytest.raises(ValueError, match=f"^{flag}: "):
        validate(SweepConfig(**{field: value}))


def test_a_frontier_cell_runs_and_keeps_its_lag() -> None:
    cfg = SweepConfig()  # T = 200: the filter's transient is over by the tail (frame 100)
    cell = next(c for c in frontier_cells(cfg) if c.reg.name == "alphabeta"
                and c.scenario == "smooth" and c.loop == "open")
    row, arrays = run_cell(cell)
    assert set(arrays) == {"lag"} and arrays["lag"].shape == (1,)
    # No lag at constant speed (Proposition AB2), and no window statistics for it.
    assert abs(arrays["lag"][0]) < 0.5
    assert math.isnan(row["eff_window"]) and math.isnan(row["lag"])


# ----------------------------------------------------------------------------- claim 9
def _pt(label, kind, lag, msds, *, affinity="", feed="raw", window=8, loop="open"):
    return fc.FrontierPoint(loop, label, kind, affinity, feed, window, lag,
                            float(np.mean(msds)), dict(enumerate(msds)))


def _memory_grid(q: float, lags=(1.0, 2.0, 2.7, 3.5, 5.0), spread=0.0):
    """Memory points on the exponential frontier (msd = v^2 (L^2 + q/(2L+1)))."""
    return [_pt(f"m{L}", "memory", L,
                [V**2 * (L * L + q / (2 * L + 1)) * (1 + spread * s) for s in (-1, 0, 1)])
            for L in lags]


def _loop(others, q=SIGMA**2 * S / V**2, loop="open", lags=(1.0, 2.0, 2.7, 3.5, 5.0)):
    mem = _memory_grid(q, lags)
    best = min(mem, key=lambda p: p.msd)
    return fc.FrontierLoop(loop, V, q * V**2, 200, mem, others, best, 0.5)


def _ratio_pt(fl_best, ratio, label="r", kind="ramp", lag=2.6, spread=0.01, **kw):
    # Per-seed ratios to the best memory with geometric mean `ratio` and a known spread.
    z = np.array([-1.0, 0.0, 1.0])
    per = ratio * np.exp(spread * z)
    return _pt(label, kind, lag, [fl_best.by_seed[s] * per[s] for s in range(3)], **kw)


def _high(ratio, spread=0.01):
    from scipy import stats
    logs = np.log(ratio) + spread * np.array([-1.0, 0.0, 1.0])
    return math.exp(stats.ttest_1samp(logs, 0.0).confidence_interval(0.95).high)


def test_grid_bound_is_b_of_q_over_the_grids_best() -> None:
    q = 112.0
    fl = _loop([], q=q)
    grid = min(L * L + q / (2 * L + 1) for L in (1.0, 2.0, 2.7, 3.5, 5.0))
    assert fc.grid_bound(fl) == pytest.approx(frontier.best_convex(q)[1] / grid, rel=1e-12)
    assert fc.grid_bound(fl) <= frontier.convex_bound(q) + 1e-12  # a grid only lowers it


def test_claim9_holds_while_the_interval_reaches_the_bound() -> None:
    q = SIGMA**2 * S / V**2
    fl = _loop([])
    bound = fc.grid_bound(fl)
    # A ratio whose upper interval end lies just above the bound, and one just below it.
    spread = 0.01
    half = _high(1.0, spread)
    at = bound / half * 1.0005
    fl.others = [_ratio_pt(fl.best, at, spread=spread)]
    c = fc.claim9([fl])
    assert c.verdict.startswith("holds") and c.numbers["held"] == 1
    fl.others = [_ratio_pt(fl.best, bound / half * 0.9995, spread=spread)]
    c = fc.claim9([fl])
    assert c.verdict.startswith("does not hold") and "significantly below" in c.evidence
    assert c.numbers["open/bound"] == pytest.approx(frontier.convex_bound(q))


def test_claim9_leaves_signed_weights_the_attention_models_and_long_lags_out() -> None:
    fl = _loop([])
    far_below = 0.5
    fl.others = [
        _ratio_pt(fl.best, far_below, "lsr", kind="ssr", affinity="lsr"),     # signed weights
        _ratio_pt(fl.best, far_below, "long", kind="ssr", affinity="dot", lag=30.0),  # > T/8
        _ratio_pt(fl.best, 1.2, "ok", kind="fuse"),
    ]
    c = fc.claim9([fl])
    assert c.numbers["judged"] == 1 and c.verdict.startswith("holds")
    assert "signed weights (lsr)" in c.evidence and "1 outside the regime" in c.evidence
    att = _loop([], loop="attention-gated")
    att.others = [_ratio_pt(att.best, far_below, "fuse", kind="fuse", loop="attention-gated")]
    c = fc.claim9([att])
    assert c.verdict == "not measured" and "not judged" in c.evidence
    assert fc.claim9([]).verdict == "not measured"


# ----------------------------------------------------------------------------- claim 10
def _ab_loop(index: float, to_mem: float, to_cov: float, loop="open", model_memory=0.5):
    """A loop whose alpha-beta point has the given ratios to its best memory and SSR."""
    q = SIGMA**2 * S / V**2
    fl = _loop([], q=q, loop=loop)
    fl.model_memory = model_memory
    ab = _ratio_pt(fl.best, to_mem, "alphabeta", kind="alphabeta", lag=0.0)
    # The covered SSR point: its msd such that ab / ssr = to_cov, per seed.
    ssr = _pt("ssr(dot,linear,raw)", "ssr", 3.5,
              [ab.by_seed[s] / to_cov for s in range(3)], affinity="dot")
    fl.others = [ab, ssr]
    return fl


def _predicted(index: float, fl, loop="open"):
    """The margins from T2, T4 and T12, computed here from the propositions."""
    a, b = frontier.kalman_gains(index)
    g = frontier.alpha_beta_filter(a, b)
    s8 = theory.ssr_filter(8, "raw")
    if loop != "open":
        g, s8 = theory.feedback(g, fl.model_memory), theory.feedback(s8, fl.model_memory)
    noise = fl.noise
    ab = V**2 * g.lag**2 + noise * g.noise_gain
    return ab / (frontier.best_memory(fl.q)[1] * V**2), ab / (V**2 * s8.lag**2
                                                              + noise * s8.noise_gain)


@pytest.mark.parametrize("loop", ["open", "tracker"])
def test_claim10_margins_within_15_percent(loop: str) -> None:
    index = 0.01
    fl = _ab_loop(index, 1.0, 1.0, loop=loop)
    p_mem, p_cov = _predicted(index, fl, loop)
    ok = fc.claim10([_ab_loop(index, p_mem * 1.14, p_cov * 0.86, loop=loop)], index)
    assert ok.verdict.startswith("holds"), ok.evidence
    assert ok.numbers[f"{loop}/to_memory_predicted"] == pytest.approx(p_mem, rel=1e-12)
    assert ok.numbers[f"{loop}/to_covered_predicted"] == pytest.approx(p_cov, rel=1e-12)
    off = fc.claim10([_ab_loop(index, p_mem * 1.16, p_cov, loop=loop)], index)
    assert off.verdict.startswith("does not hold")
    off = fc.claim10([_ab_loop(index, p_mem, p_cov * 0.84, loop=loop)], index)
    assert off.verdict.startswith("does not hold")


def test_claim10_needs_it_to_beat_both() -> None:
    index = 0.01
    # A predicted margin above 1 measured as predicted: the prediction is right, but the
    # filter does not beat the best SSR variant, so the claim does not hold.
    fl = _ab_loop(index, 1.0, 1.0)
    p_mem, _ = _predicted(index, fl)
    c = fc.claim10([_ab_loop(index, p_mem, 1.05)], index)
    assert c.verdict.startswith("does not hold")
    assert fc.claim10([], index).verdict == "not measured"


# ----------------------------------------------------------------------------- the data
def _row(study, loop, scenario, drift, reg, seed, msd, extras="", **cols):
    cid = (f"{study}|{loop}|{scenario}|{drift}=0.02|{reg}|k={cols.get('window', 1)}|v=0.01|"
           f"T=200|s=1|n=16|r=2|seed={seed}{extras}")
    name = reg.split("(")[0]
    return {"cell_id": cid, "study": study, "loop": loop, "scenario": scenario, "drift": drift,
            "level": 0.02, "regularizer": reg, "reg_name": name, "speed": 0.01, "T": 200.0,
            "stride": 1.0, "n": 16.0, "r": 2.0, "seed": float(seed), "msd_tail": msd,
            "dev_mean": math.sqrt(msd), "alpha": cols.get("alpha", math.nan),
            "affinity": cols.get("affinity", ""), "feed": cols.get("feed", ""),
            "window": float(cols.get("window", 1))}


def test_frontier_data_reads_the_grid_the_model_and_the_tracker_noise() -> None:
    rows, arrays = [], {}

    def add(r, lag):
        rows.append(r)
        arrays[r["cell_id"]] = {"lag": np.array([lag])}

    for seed in range(2):
        add(_row("main", "tracker", "smooth", "iid", "none", seed, 0.005), 1.0)
        add(_row("main", "tracker", "smooth", "iid", "ssr(dot,linear,raw)", seed, 0.007,
                 affinity="dot", feed="raw", window=8), 7.8)
        for g, msd in ((2.0, 0.0032), (3.0, 0.0030), (4.5, 0.0036)):
            add(_row("frontier", "tracker", "smooth", "iid", "none", seed, msd,
                     extras=f"|gamma={g!r}"), g + 0.1)
        # A burst cell of the frontier study is not a point of the smooth frontier.
        rows.append(_row("frontier", "tracker", "smooth", "burst", "alphabeta(index=0.01)",
                         seed, 0.001))
    (fl,) = fc.frontier_data(Table(rows), arrays)
    assert [p.label for p in fl.memory] == ["as run", "gamma = 2", "gamma = 3", "gamma = 4.5"]
    assert fl.best.label == "gamma = 3" and fl.best.msd == pytest.approx(0.0030)
    assert [p.label for p in fl.others] == ["ssr(dot,linear,raw)"]
    assert fl.noise == pytest.approx((SIGMA**2 + TOKEN_NOISE**2 / TOKENS_PER_FRAME) * S)
    assert fl.model_memory == pytest.approx(0.5)  # lag 1 frame: beta = L / (1 + L)


def test_fixed_window_is_the_same_regularizer_as_the_spec_builds() -> None:
    reg = RegularizerSpec("ramp", lag=1.0, feed="raw").build(8)
    assert isinstance(reg, selfexpr.FixedWindow)
    np.testing.assert_allclose(reg.taps, frontier.ramp_filter(1.0).b, rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"^lag: expected a finite number for 'ramp'"):
        RegularizerSpec("ramp")
    with pytest.raises(ValueError, match=r"^index: expected a finite number"):
        RegularizerSpec("none", index=1.0)
