"""Claims 9 and 10: every regularizer against the best-tuned memory and the frontier's bounds.

Pure functions of the results, like :mod:`sweep.claims`. :func:`frontier_data`
gathers, per loop, the frontier study's memory grid (with the model as the
main study runs it), the main study's regularizers on the same smooth
trajectory with i.i.d. drift, the ramp and the alpha-beta filter: each as a
:class:`FrontierPoint`, its measured lag (``sweep.cells.along_track_lag``) and
its MSD over the tail. :func:`claim9` judges the convex-weight regularizers
against ``B(q)`` (docs/theory.md, Proposition T12), :func:`claim10` the
alpha-beta filter against the best-tuned model and the best SSR variant
(Proposition T13), and :func:`losses` reports it where a constant-velocity
model should lose.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from grassmann_ssr import frontier, theory
from studykit.stats import Ratio, paired_ratio, tally
from sweep.cell_id import extras_of
from sweep.claims import Claim
from sweep.law_claims import MAX_BIAS_ANGLE, MAX_NOISE_ANGLE
from sweep.table import Table
from sweep.vocab import TOKEN_NOISE, TOKENS_PER_FRAME

__all__ = ["FrontierLoop", "FrontierPoint", "claim9", "claim10", "frontier_data", "grid_bound",
           "in_regime", "loop_filter", "losses", "paired"]

Arrays = Mapping[str, Mapping[str, np.ndarray]]

#: Claim 10's tolerance on the predicted margins.
MARGIN_TOL_10 = 0.15
#: The loops whose update is linear (the open loop, the tracker): claim 9 is judged there.
LINEAR_LOOPS = ("open", "tracker")
#: SSR affinities whose weights can be negative (not convex combinations).
SIGNED_AFFINITIES = ("lsr",)
#: SSR affinities whose weights are near uniform here, the theory's uniform window.
UNIFORM_AFFINITIES = ("dot", "softmax", "cosine", "projection")


@dataclass
class FrontierPoint:
    """One setting placed on a loop's frontier axes: measured lag and MSD, per seed."""

    loop: str
    label: str  # the regularizer's label, or the model's memory setting ("gamma = 2")
    kind: str  # "memory", "ssr", "fuse", "ramp" or "alphabeta"
    affinity: str
    feed: str
    window: int
    lag: float  # mean over seeds of the measured lag (frames)
    msd: float  # mean over seeds of msd_tail
    by_seed: dict[int, float]  # seed -> msd_tail

    @property
    def convex(self) -> bool:
        """Whether its weights are a convex combination of past states (T12 covers it)."""
        return self.kind in ("fuse", "ramp", "memory") or (
            self.kind == "ssr" and self.affinity not in SIGNED_AFFINITIES)


@dataclass
class FrontierLoop:
    """A loop's frontier: its points, the noise the laws use, and its best-tuned memory."""

    loop: str
    speed: float
    noise: float  # sigma_eff^2 s (rad^2), the law's noise
    T: int
    memory: list[FrontierPoint]  # the model's memory grid, the model as run included
    others: list[FrontierPoint]  # the regularizers
    best: FrontierPoint  # the memory point of the least MSD
    model_memory: float  # the model's own (lag-matched) memory, as the main study runs it
    notes: list[str] = field(default_factory=list)

    @property
    def q(self) -> float:
        return self.noise / self.speed**2

    def point(self, kind: str) -> FrontierPoint | None:
        return next((p for p in self.others if p.kind == kind), None)


def paired(a: FrontierPoint, b: FrontierPoint) -> Ratio:
    """``msd(a) / msd(b)`` paired over the seeds both have (geometric mean, 95 % interval)."""
    seeds = sorted(set(a.by_seed) & set(b.by_seed))
    return paired_ratio([a.by_seed[s] for s in seeds], [b.by_seed[s] for s in seeds])


def _point(tab: Table, arrays: Arrays, key: str, kind: str, label: str) -> FrontierPoint | None:
    rows = tab.groups[key]
    lags = [float(arrays[r["cell_id"]]["lag"][0]) for r in rows
            if "lag" in arrays.get(r["cell_id"], {})]
    if not lags:
        return None
    r0 = rows[0]
    return FrontierPoint(r0["loop"], label, kind, r0["affinity"], r0["feed"], int(r0["window"]),
                         float(np.mean(lags)), float(np.mean([r["msd_tail"] for r in rows])),
                         {int(r["seed"]): r["msd_tail"] for r in rows})


def _noise(loop: str, sigma: float, s: int, model: FrontierPoint, speed: float) -> float:
    """``sigma_eff^2 s``: derived for the open loop and the tracker (docs/theory.md, T6);
    calibrated for the attention models on the model's own run, from its measured lag
    and MSD on the exponential frontier: ``(MSD - v^2 L^2) (2 L + 1)``."""
    if loop == "open":
        return sigma * sigma * s
    if loop == "tracker":
        return (sigma * sigma + TOKEN_NOISE**2 / TOKENS_PER_FRAME) * s
    lag = max(model.lag, 0.0)
    return (model.msd - speed**2 * lag**2) * (2.0 * lag + 1.0)


def frontier_data(tab: Table, arrays: Arrays) -> list[FrontierLoop]:
    """Each loop's frontier from the frontier study and the main study's smooth i.i.d. cells.

    Empty without the frontier study. The open loop's memory grid is FuseAlpha's
    (an exponential memory ``1 - alpha`` of the observations) beside ``none``
    (memory 0); the closed loops' is the model itself over its memory parameter,
    beside the model as the main study runs it.
    """
    out = []
    loops = dict.fromkeys(tab.first(k)["loop"] for k in tab.select(study="frontier"))
    for loop in loops:
        smooth = dict(loop=loop, scenario="smooth", drift="iid")
        memory, others = [], []
        base = next(iter(tab.select(study="main", reg_name="none", **smooth)), None)
        model = _point(tab, arrays, base, "memory", "as run") if base else None
        if model is None:
            continue
        for key in tab.select(study="frontier", **smooth):
            r0 = tab.first(key)
            ex = extras_of(r0["cell_id"])
            if loop == "open" and r0["reg_name"] == "fuse":
                p = _point(tab, arrays, key, "memory", f"memory {1 - r0['alpha']:.3g}")
            elif r0["reg_name"] == "none":
                name, value = next(iter(ex.items()))
                p = _point(tab, arrays, key, "memory", f"{name} = {value:g}")
            else:
                p = _point(tab, arrays, key, r0["reg_name"], r0["regularizer"])
            if p is not None:
                (memory if p.kind == "memory" else others).append(p)
        for key in tab.select(study="main", **smooth):
            r0 = tab.first(key)
            if r0["reg_name"] != "none":
                p = _point(tab, arrays, key, r0["reg_name"], r0["regularizer"])
                if p is not None:
                    others.append(p)
        memory.append(model)
        memory.sort(key=lambda p: p.lag)
        r0 = tab.first(base)
        s = int(r0["r"] * (r0["n"] - r0["r"]))
        noise = _noise(loop, r0["level"], s, model, r0["speed"])
        lag = max(model.lag, 0.0)
        out.append(FrontierLoop(loop, r0["speed"], noise, int(r0["T"]), memory, others,
                                min(memory, key=lambda p: p.msd), lag / (1.0 + lag)))
    return out


def in_regime(fl: FrontierLoop, p: FrontierPoint) -> str:
    """Why a point is outside the linearised regime, or ``""`` (claim 7's angles and lag)."""
    reasons = [] if fl.loop in LINEAR_LOOPS else ["nonlinear update"]
    if fl.speed * abs(p.lag) > MAX_BIAS_ANGLE:
        reasons.append(f"bias angle {fl.speed * abs(p.lag):.2g} rad")
    if math.sqrt(fl.noise) > MAX_NOISE_ANGLE:
        reasons.append(f"noise angle {math.sqrt(fl.noise):.2g} rad")
    if abs(p.lag) > fl.T / 8:
        reasons.append(f"lag {p.lag:.3g} frames > T/8")
    return ", ".join(reasons)


def grid_bound(fl: FrontierLoop) -> float:
    """``B(q)`` for a memory tuned on the loop's grid: the best convex MSD over the grid's best.

    ``best_convex(q) / min_i (L_i^2 + q / (2 L_i + 1))`` over the memory grid's
    measured lags ``L_i``: the least ratio a convex filter can reach against the
    best memory *of the grid* (at least ``B(q)``'s MSD over a memory that is
    itself at least the best-tuned one), equal to ``B(q)`` when the grid holds
    the optimum (docs/theory.md, T12).
    """
    lags = np.maximum([p.lag for p in fl.memory], 0.0)
    grid = float(np.min(lags**2 + fl.q / (2.0 * lags + 1.0)))
    return frontier.best_convex(fl.q)[1] / grid


def claim9(data: list[FrontierLoop]) -> Claim:
    """No convex-weight regularizer beats the best-tuned memory by more than ``B(q)``.

    Per convex point (FuseAlpha, every SSR variant but the signed ``lsr``, the
    ramp) of a linear loop at small angles and a short lag (:func:`in_regime`):
    the paired MSD ratio to the loop's best-tuned memory (the least MSD of its
    grid) holds when its 95 % interval reaches the bound, :func:`grid_bound`
    (``B(q)`` for the memory tuned on that grid). The attention models (a
    nonlinear update) are reported beside it, not judged.
    """
    text = ("No regularizer whose weights are a convex combination of past states (FuseAlpha, "
            "SSR with non-negative weights, the convex-frontier ramp) beats the best-tuned "
            "model memory by more than the bound B(q) of docs/theory.md T12 in MSD (the "
            "ratio's 95 % interval reaches B(q)), where the linearisation holds.")
    if not data:
        return Claim(9, text, "not measured", "no frontier study in this run")
    verdicts, ev, numbers, keys = [], [], {}, []
    for fl in data:
        bound, tuned = frontier.convex_bound(fl.q), grid_bound(fl)
        linear = fl.loop in LINEAR_LOOPS
        small = [p for p in fl.others if p.convex
                 and not in_regime(fl, p).replace("nonlinear update", "").strip(", ")]
        judged = [(p, paired(p, fl.best)) for p in small]
        outside = sum(p.convex for p in fl.others) - len(small)
        signed = [(p, paired(p, fl.best)) for p in fl.others if not p.convex and p.kind == "ssr"]
        if linear:
            verdicts += ["holds" if rat.high >= tuned else "does not hold" for _, rat in judged]
        line = (f"{fl.loop} (q = {fl.q:.3g}, B(q) = {bound:.4f}, on its grid {tuned:.4f}; "
                f"best-tuned {fl.best.label}, lag {fl.best.lag:.2f}): ")
        best = min(judged, key=lambda x: x[1].value, default=None)
        if best is not None:
            line += f"best convex {best[0].label} {best[1].fmt()}"
            numbers[f"{fl.loop}/best_ratio"] = best[1].value
            numbers[f"{fl.loop}/best_low"] = best[1].low
            numbers[f"{fl.loop}/best_high"] = best[1].high
            numbers[f"{fl.loop}/best_label"] = best[0].label
            if linear:
                keys.append(f"{fl.loop} {best[1].value:.3f} (B {tuned:.3f})")
        below = [f"{p.label} {rat.fmt()}" for p, rat in judged if rat.high < tuned]
        line += (f"; significantly below the bound: {', '.join(below)}" if below else
                 f"; none of {len(judged)} significantly below the bound")
        if not linear:
            line += " (reported, not judged: the update is not linear)"
        if outside:
            line += f"; {outside} outside the regime (lag > T/8 or bias angle)"
        if signed:
            p, rat = min(signed, key=lambda x: x[1].value)
            line += f"; signed weights (lsr): best {p.label} {rat.fmt()}"
            numbers[f"{fl.loop}/signed_ratio"] = rat.value
        numbers[f"{fl.loop}/bound"] = bound
        numbers[f"{fl.loop}/grid_bound"] = tuned
        numbers[f"{fl.loop}/q"] = fl.q
        numbers[f"{fl.loop}/judged"] = len(judged) if linear else 0
        numbers[f"{fl.loop}/best_tuned_lag"] = fl.best.lag
        ev.append(line)
    t = tally(verdicts)
    numbers["judged"], numbers["held"] = t.total, t.held
    numbers["seeds"] = min(len(fl.best.by_seed) for fl in data)
    return Claim(9, text, str(t) if t.total else "not measured", "; ".join(ev),
                 "best gain: " + ", ".join(keys), numbers=numbers, tallies=(t,))


def loop_filter(fl: FrontierLoop, f: theory.Filter) -> theory.Filter:
    """``f`` as the loop's total filter: itself in the open loop, in the model's feedback
    loop otherwise (docs/theory.md, T4, with the model's lag-matched memory)."""
    return f if fl.loop == "open" else theory.feedback(f, fl.model_memory)


def _ssr_filter(fl: FrontierLoop, p: FrontierPoint) -> theory.Filter:
    return loop_filter(fl, theory.ssr_filter(p.window, p.feed))


def claim10(data: list[FrontierLoop], index: float, lost: list[dict] = ()) -> Claim:
    """The alpha-beta filter beats the best-tuned memory and the best SSR by the margin predicted.

    Per loop with an alpha-beta point: its paired MSD ratios to the best-tuned
    memory and to the best SSR variant (every variant) must have intervals below
    1, and the ratio to the best-tuned memory and the one to the best SSR variant
    the theory covers (uniform weights: not ``lsr``) must each be within 15 % of
    the prediction: the law of T2 for the alpha-beta filter (in the model's loop,
    T4) over the least MSD on the exponential frontier (T12) and over the law of
    that SSR variant. ``lost`` (:func:`losses`) is reported beside it: where a
    constant-velocity filter should lose.
    """
    text = ("On smooth motion the velocity-aware regularizer (the geodesic alpha-beta filter) "
            "beats both the best-tuned model memory and the best SSR variant (95 % intervals "
            "below 1), by the margins docs/theory.md T13 predicts within 15 %.")
    alpha, beta = frontier.kalman_gains(index)
    ab = frontier.alpha_beta_filter(alpha, beta)
    verdicts, ev, numbers, keys = [], [], {}, []
    for fl in data:
        p = fl.point("alphabeta")
        ssr = [q for q in fl.others if q.kind == "ssr"]
        if p is None or not ssr:
            continue
        best_ssr = min(ssr, key=lambda q: q.msd)
        covered = [q for q in ssr if q.affinity in UNIFORM_AFFINITIES]
        best_cov = min(covered, key=lambda q: q.msd)
        r_mem, r_ssr, r_cov = paired(p, fl.best), paired(p, best_ssr), paired(p, best_cov)
        g = loop_filter(fl, ab)
        pred_ab = g.msd(fl.speed, fl.noise)
        pred_mem = frontier.best_memory(fl.q)[1] * fl.speed**2
        pred_cov = _ssr_filter(fl, best_cov).msd(fl.speed, fl.noise)
        e_mem = abs(r_mem.value / (pred_ab / pred_mem) - 1)
        e_cov = abs(r_cov.value / (pred_ab / pred_cov) - 1)
        ok = (r_mem.high < 1 and r_ssr.high < 1 and e_mem <= MARGIN_TOL_10
              and e_cov <= MARGIN_TOL_10)
        verdicts.append("holds" if ok else "does not hold")
        ev.append(f"{fl.loop}: to the best-tuned memory ({fl.best.label}) {r_mem.fmt()}, "
                  f"predicted {pred_ab / pred_mem:.3f} (error {e_mem:.1%}); to the best SSR "
                  f"({best_ssr.label}) {r_ssr.fmt()}; to the best SSR the theory covers "
                  f"({best_cov.label}) {r_cov.fmt()}, predicted {pred_ab / pred_cov:.3f} "
                  f"(error {e_cov:.1%}); measured lag {p.lag:.2f} frames (predicted "
                  f"{round(g.lag, 12) + 0.0:.2f})")  # + 0.0: no "-0.00" for a zero lag
        numbers.update({f"{fl.loop}/to_memory": r_mem.value,
                        f"{fl.loop}/to_memory_predicted": pred_ab / pred_mem,
                        f"{fl.loop}/to_memory_error": e_mem,
                        f"{fl.loop}/to_ssr": r_ssr.value,
                        f"{fl.loop}/to_covered": r_cov.value,
                        f"{fl.loop}/to_covered_predicted": pred_ab / pred_cov,
                        f"{fl.loop}/to_covered_error": e_cov,
                        f"{fl.loop}/lag": p.lag, f"{fl.loop}/lag_predicted": g.lag})
        keys.append(f"{fl.loop} {r_mem.value:.3f} (pred. {pred_ab / pred_mem:.3f})")
    numbers["alpha"], numbers["beta"] = alpha, beta
    for rec in lost:
        name = f"{rec['loop']}/{rec['scenario']}/{rec['drift']}"
        ev.append(f"where it should lose, {name}: mean deviation to none "
                  f"{rec['to_none'].fmt()}, to {LOSS_SSR} {rec['to_ssr'].fmt()}")
        numbers[f"lose/{name}/to_none"] = rec["to_none"].value
        numbers[f"lose/{name}/to_ssr"] = rec["to_ssr"].value
    t = tally(verdicts)
    if not t.total:
        return Claim(10, text, "not measured", "no alpha-beta runs on the frontier",
                     numbers=numbers)
    return Claim(10, text, str(t), "; ".join(ev), "to best memory: " + ", ".join(keys),
                 numbers=numbers, tallies=(t,))


#: The settings where a constant-velocity filter should lose, and the study that has
#: their none and SSR cells: (scenario, drift, study).
LOSS_SETTINGS = (("smooth", "burst", "main"), ("segments", "iid", "window"),
                 ("sparse", "iid", "sparse"))
#: The SSR variant it is compared with there (every one of those studies runs it).
LOSS_SSR = "ssr(dot,linear,raw)"


def losses(tab: Table, window: int) -> list[dict]:
    """The alpha-beta filter where it should lose: mean-deviation ratios to none and to SSR.

    Paired by seed with the none and the raw-feed SSR cells (at ``window``) of the
    same trajectory in the study that has them (:data:`LOSS_SETTINGS`); the ratios are of
    ``dev_mean``, as claims 1 to 4's.
    """
    out = []
    for scen, drift, study in LOSS_SETTINGS:
        for key in tab.select(study="frontier", reg_name="alphabeta", scenario=scen,
                              drift=drift):
            rows = tab.groups[key]
            r0 = rows[0]
            where = dict(loop=r0["loop"], scenario=scen, drift=drift, T=r0["T"],
                         stride=r0["stride"])
            none = _by_seed(tab, study, reg_name="none", **where)
            ssr = _by_seed(tab, study, regularizer=LOSS_SSR, window=window, **where)
            mine = {int(r["seed"]): r["dev_mean"] for r in rows}
            rec = {"loop": r0["loop"], "scenario": scen, "drift": drift}
            for name, other in (("to_none", none), ("to_ssr", ssr)):
                seeds = sorted(set(mine) & set(other))
                rec[name] = paired_ratio([mine[s] for s in seeds], [other[s] for s in seeds])
            out.append(rec)
    return out


def _by_seed(tab: Table, study: str, **where) -> dict[int, float]:
    keys = tab.select(study=study, **where)
    return {int(r["seed"]): r["dev_mean"] for r in tab.groups[keys[0]]} if keys else {}
