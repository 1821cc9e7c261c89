"""Claims 7 and 8: the laws of docs/theory.md against the sweep's measurements.

Pure functions of the results (:class:`sweep.table.Table` and the arrays of
``arrays.npz``), like :mod:`sweep.claims`:

- :func:`memories` turns the memory study's step responses into each model's
  effective exponential memory (lag-matched, ``theory.memory_from_step_response``).
- :func:`phase_data` and :func:`claim7`: SSR inside the closed loops (the phase
  study, and the main study's i.i.d. cells) against the feedback law with
  that memory.
- :func:`diagnostic_data` and :func:`claim8`: the stream diagnostic's
  predicted best window and ratio against SSR applied post hoc to the same
  stream.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from grassmann_ssr import theory
from studykit.diagnosis import diagnosis_values
from studykit.stats import Ratio, refined_minimum
from sweep.cell_id import baseline_id, extras_of
from sweep.claims import Claim
from sweep.table import Table
from sweep.vocab import DIAGNOSIS_LAYOUT, FEEDS, TOKEN_NOISE, TOKENS_PER_FRAME

__all__ = [
    "PhasePoint",
    "claim7",
    "claim8",
    "diagnostic_data",
    "measured_best_window",
    "memories",
    "phase_data",
    "phase_regime",
]

Arrays = Mapping[str, Mapping[str, np.ndarray]]

#: The tolerances of claims 7 and 8 (docs/experiments.md).
SIGN_FRACTION = 0.9
RATIO_TOL_7 = 0.15
KSTAR_TOL_8 = 0.20
RATIO_TOL_8 = 0.15
#: Claim 8 judges the best window where SSR can gain at least 5 % (best ratio below this).
MIN_GAIN_RATIO = 0.95
#: Where the linearisation is taken to hold (claim 7): the bias angle v L of the model and
#: of the loop with SSR at most this many radians ...
MAX_BIAS_ANGLE = 0.15
#: ... the noise angle sigma_eff sqrt(s) at most this ...
MAX_NOISE_ANGLE = 0.3
#: ... and a lag short against the measured tail (the second half of T frames): L <= T / 8,
#: so the tail starts after at least four lags of the start at the truth.
LAG_FRACTION_OF_T = 1 / 8


def memories(tab: Table, arrays: Arrays) -> dict[tuple[str, float | None], dict]:
    """Each model's effective memory from the memory study.

    Keyed by ``(loop, gamma)`` (``gamma`` None for a model the study runs with
    its default): the mean step response over seeds and the exponential memory
    with the same lag.
    """
    out: dict[tuple[str, float | None], dict] = {}
    for key in tab.select(study="memory"):
        rows = tab.groups[key]
        resp = np.mean([arrays[r["cell_id"]]["step_response"] for r in rows], axis=0)
        gamma = extras_of(rows[0]["cell_id"]).get("gamma")
        out[(rows[0]["loop"], gamma)] = {
            "response": resp,
            "memory": theory.memory_from_step_response(resp),
        }
    return out


@dataclass
class PhasePoint:
    """One setting of SSR inside a closed loop, measured and predicted."""

    study: str
    loop: str
    n: int
    r: int
    gamma: float | None
    sigma: float
    speed: float
    feed: str
    window: int
    memory: float
    measured: Ratio  # MSD over the tail, paired over seeds, to none
    predicted: float
    noise: float  # sigma_eff^2 s, the noise the law uses
    regime: bool
    why_not: str  # "" when in the regime


def phase_regime(loop: str, memory: float, k: int, feed: str, speed: float, noise: float,
                 T: int) -> str:
    """Why a setting is outside the linearised regime, or ``""`` (claim 7's criterion).

    The regime of docs/theory.md: a linear base recursion (the tracker; the
    attention models' update is not linear, and their exponential memory is an
    effective, lag-matched one), small angles (bias and noise), and a loop
    whose lag is short against the measured tail.
    """
    g = theory.total_filter(k, feed=feed, memory=memory, placement="feedback")
    lag = max(g.lag, theory.exponential_filter(memory).lag)
    reasons = [] if loop == "tracker" else ["nonlinear update"]
    if speed * lag > MAX_BIAS_ANGLE:
        reasons.append(f"bias angle {speed * lag:.2g} rad")
    if math.sqrt(noise) > MAX_NOISE_ANGLE:
        reasons.append(f"noise angle {math.sqrt(noise):.2g} rad")
    if lag > LAG_FRACTION_OF_T * T:
        reasons.append(f"lag {lag:.3g} frames > T/8")
    return ", ".join(reasons)


#: The kinds of reason :func:`phase_regime` gives, by the words each starts with.
REGIME_REASONS = ("nonlinear update", "bias angle", "noise angle", "lag")


def _noise(tab: Table, key_none: str, loop: str, sigma: float, speed: float, s: int,
           memory: float) -> float:
    """The noise ``sigma_eff^2 s`` the law uses for a loop (docs/theory.md, T6).

    The tracker's is derived: the drift plus the frame's token noise,
    ``(sigma^2 + eta^2 / m) s``. The attention models' is calibrated on the
    setting's own unregularized run (its MSD is the exponential memory's law),
    which uses none of the SSR runs it then predicts.
    """
    if loop == "tracker":
        return (sigma * sigma + TOKEN_NOISE**2 / TOKENS_PER_FRAME) * s
    return theory.noise_from_msd(tab.mean(key_none, "msd_tail"), speed,
                                 theory.exponential_filter(memory))


def phase_data(tab: Table, mem: Mapping[tuple[str, float | None], dict]) -> list[PhasePoint]:
    """Every SSR setting of the phase study and the main study's i.i.d. closed-loop cells."""
    points = []
    keys = [k for k in tab.select(study="phase", reg_name="ssr")]
    keys += [k for k in tab.select(study="main", reg_name="ssr", drift="iid", affinity="dot",
                                   combine="linear") if tab.first(k)["loop"] != "open"]
    for key in keys:
        r0 = tab.first(key)
        gamma = extras_of(r0["cell_id"]).get("gamma")
        m = mem.get((r0["loop"], gamma))
        if m is None:
            continue  # the memory study did not run this model
        beta = m["memory"]
        s = int(r0["r"] * (r0["n"] - r0["r"]))
        sigma, speed, k, feed = r0["level"], r0["speed"], int(r0["window"]), r0["feed"]
        noise = _noise(tab, baseline_id(key), r0["loop"], sigma, speed, s, beta)
        g = theory.total_filter(k, feed=feed, memory=beta, placement="feedback")
        predicted = theory.msd_ratio(g, theory.exponential_filter(beta), speed, noise)
        why = phase_regime(r0["loop"], beta, k, feed, speed, noise, int(r0["T"]))
        points.append(PhasePoint(r0["study"], r0["loop"], int(r0["n"]), int(r0["r"]), gamma,
                                 sigma, speed, feed, k, beta,
                                 tab.ratio(key, "msd_tail"), predicted, noise, not why, why))
    return points


def _small_angles(p: PhasePoint) -> bool:
    """In the regime but for the update's nonlinearity (the attention models' cells)."""
    return p.why_not == "nonlinear update"


def claim7(points: list[PhasePoint]) -> Claim:
    """The feedback law predicts the sign of SSR's effect, and its size in the regime.

    Holds when the predicted and measured ratios lie on the same side of 1 in at
    least 90 % of the settings whose interval excludes 1, and every setting in
    the linearised regime (:func:`phase_regime`: the tracker's linear recursion,
    small angles, a short lag) is predicted within 15 %. The attention models
    (an effective memory plugged into the law) are reported beside it.
    """
    text = ("The feedback law of docs/theory.md, with each model's measured memory, "
            "predicts the sign of SSR's effect in closed loops (>= 90 % of the settings "
            "whose interval excludes 1) and its size within 15 % where the linearisation "
            "holds (a linear model, small angles, a short lag).")
    if not points:
        return Claim(7, text, "not measured", "no phase or main-study closed-loop settings")
    decisive = [p for p in points if p.measured.excludes_one()]
    agree = [p for p in decisive if (p.measured.value < 1.0) == (p.predicted < 1.0)]
    regime = [p for p in points if p.regime]
    errors = [_error(p) for p in regime]
    frac = len(agree) / len(decisive) if decisive else math.nan
    within = sum(e <= RATIO_TOL_7 for e in errors)
    sign_ok = bool(decisive) and frac >= SIGN_FRACTION
    size_ok = bool(regime) and within == len(regime)
    if sign_ok and size_ok:
        verdict = "holds"
    elif not (sign_ok or size_ok):
        verdict = "does not hold"
    else:
        verdict = "partly: " + ("the sign holds, the size does not" if sign_ok
                                else "the size holds, the sign does not")
    effective = [_error(p) for p in points if _small_angles(p)]
    outside = defaultdict(int)
    for p in points:
        for kind in REGIME_REASONS:
            if kind in p.why_not:
                outside[kind] += 1
    ev = [f"sign right in {len(agree)} of {len(decisive)} settings whose interval excludes 1 "
          f"({frac:.0%})" if decisive else "no setting's interval excludes 1",
          f"tracker in the regime: {within} of {len(regime)} within 15 % (worst error "
          f"{max(errors, default=math.nan):.1%})",
          f"attention models at small angles (effective memory): "
          f"{sum(e <= RATIO_TOL_7 for e in effective)} of {len(effective)} within 15 % "
          f"(worst error {max(effective, default=math.nan):.1%})",
          "settings outside the regime, by reason (one may have several): "
          + (", ".join(f"{why} {outside[why]}" for why in REGIME_REASONS if outside[why])
             or "none")]
    numbers = {"decisive": len(decisive), "sign_right": len(agree),
               "regime": len(regime), "regime_within": within,
               "regime_worst": max(errors, default=math.nan),
               "effective": len(effective),
               "effective_within": sum(e <= RATIO_TOL_7 for e in effective),
               "effective_worst": max(effective, default=math.nan)}
    for p in points:
        if p.study == "main":
            ev.append(f"main study {p.loop} {p.feed} k={p.window}: MSD ratio "
                      f"{p.measured.fmt()}, predicted {p.predicted:.3g}")
            numbers[f"main/{p.loop}/{p.feed}/measured"] = p.measured.value
            numbers[f"main/{p.loop}/{p.feed}/predicted"] = p.predicted
    key = (f"sign {len(agree)}/{len(decisive)}; tracker {within}/{len(regime)} within 15 %"
           if decisive and regime else "")
    return Claim(7, text, verdict, "; ".join(ev), key=key, numbers=numbers)


def _error(p: PhasePoint) -> float:
    """Relative error of the predicted ratio, ``|measured / predicted - 1|``."""
    return abs(p.measured.value / p.predicted - 1.0)


def measured_best_window(windows: np.ndarray, ratios: np.ndarray) -> tuple[float, bool]:
    """The window of the least post-hoc MSD, refined by a parabola in log k; at the edge?

    ``k = 1`` (no regularization, ratio 1 by definition) is part of the grid.
    Returns the refined window and whether the minimum is at the grid's largest
    window (then the best window is at least that, not measured).
    """
    ks = np.concatenate([[1.0], windows])
    k, i = refined_minimum(ks, np.concatenate([[1.0], ratios]))
    return k, i == ks.size - 1


def diagnostic_data(tab: Table, arrays: Arrays) -> list[dict]:
    """One record per diagnosed stream and feed: prediction, measurement, identifiability."""
    out = []
    for key in tab.select(study="diagnostic"):
        for r in tab.groups[key]:
            a = arrays[r["cell_id"]]
            d = diagnosis_values(a["diagnosis"], DIAGNOSIS_LAYOUT)
            for i, feed in enumerate(FEEDS):
                k_meas, edge = measured_best_window(a["posthoc_windows"], a["posthoc"][i])
                best = float(min(1.0, np.min(a["posthoc"][i])))
                out.append({
                    "loop": r["loop"], "ratio_sv": r["level"] / r["speed"], "seed": r["seed"],
                    "feed": feed, "identifiable": bool(d["identifiable"]),
                    "speed": d["speed"], "sigma": d["sigma"], "memory": d["memory"],
                    "exponent": d["truth_exponent"],
                    "true_speed": r["speed"], "true_sigma": r["level"],
                    "k_predicted": d[f"best_window_{feed}"], "k_measured": k_meas,
                    "edge": edge, "best_measured": best,
                    "ratio_predicted": d[f"ratio_{feed}"],
                    "ratio_measured": float(a["posthoc_at_prediction"][i]),
                })
    return out


def claim8(data: list[dict]) -> Claim:
    """The diagnostic predicts the best post-hoc window within 20 % and its ratio within 15 %.

    Judged on the identifiable streams, per feed. The best window is judged
    where SSR can gain at least 5 % (the measured best ratio below 0.95): there
    the predicted window must be within 20 % of the measured one (a best window
    measured at the grid's edge is not a measurement and is left out); where
    the measured curve is flat (SSR gains less than 5 % at any window) the best
    window is not determined by the measurement either, and the prediction must
    say so: a predicted ratio of at least 0.95. The ratio at the predicted window
    must be within 15 % of the measured one.
    """
    text = ("From a state stream alone, the diagnostic predicts the best window of SSR "
            "applied post hoc within 20 % (where SSR can gain >= 5 %) and its MSD ratio "
            "within 15 % (identifiable streams).")
    ident = [d for d in data if d["identifiable"]]
    if not ident:
        return Claim(8, text, "not measured", f"no identifiable stream of {len(data) // 2}")
    gains = [d for d in ident if d["best_measured"] < MIN_GAIN_RATIO]
    flat = [d for d in ident if d["best_measured"] >= MIN_GAIN_RATIO]
    kk = [d for d in gains if not d["edge"] and math.isfinite(d["k_predicted"])]
    k_err = [abs(d["k_predicted"] / d["k_measured"] - 1) for d in kk]
    k_ok = sum(e <= KSTAR_TOL_8 for e in k_err)
    flat_ok = sum(d["ratio_predicted"] >= MIN_GAIN_RATIO for d in flat)
    rr = [d for d in ident if math.isfinite(d["ratio_measured"])]
    r_err = [abs(d["ratio_predicted"] / d["ratio_measured"] - 1) for d in rr]
    r_ok = sum(e <= RATIO_TOL_8 for e in r_err)
    all_ok = k_ok == len(kk) and flat_ok == len(flat) and r_ok == len(rr) and rr
    verdict = "holds" if all_ok else (
        f"partly: best window within 20 % in {k_ok} of {len(kk)}, flat curves recognised "
        f"in {flat_ok} of {len(flat)}, ratio within 15 % in {r_ok} of {len(rr)}")
    # What a user loses by taking the predicted window instead of the measured best one.
    loss = [d["ratio_measured"] / d["best_measured"] - 1 for d in rr]
    ev = [f"{len(ident) // len(FEEDS)} of {len(data) // len(FEEDS)} streams identifiable",
          f"best window: worst error {max(k_err, default=math.nan):.0%}",
          f"ratio: worst error {max(r_err, default=math.nan):.0%}",
          f"MSD at the predicted window over the best measured MSD: at most "
          f"{1 + max(loss, default=math.nan):.3f}"]
    numbers = {"streams": len(data) // len(FEEDS), "identifiable": len(ident) // len(FEEDS),
               "k_judged": len(kk), "k_within": k_ok, "k_worst": max(k_err, default=math.nan),
               "flat": len(flat), "flat_right": flat_ok, "r_judged": len(rr), "r_within": r_ok,
               "r_worst": max(r_err, default=math.nan),
               "loss_worst": 1 + max(loss, default=math.nan)}
    for loop in dict.fromkeys(d["loop"] for d in data):
        sub = [e for d, e in zip(rr, r_err, strict=True) if d["loop"] == loop]
        if sub:
            ev.append(f"{loop}: ratio within 15 % in {sum(e <= RATIO_TOL_8 for e in sub)} of "
                      f"{len(sub)} (worst {max(sub):.0%})")
        lost = [d for d in data if d["loop"] == loop and not d["identifiable"]]
        if lost:
            ev.append(f"{loop}: {len(lost) // len(FEEDS)} stream(s) flagged not identifiable")
    key = f"k* {k_ok}/{len(kk)} within 20 %, ratio {r_ok}/{len(rr)} within 15 %"
    return Claim(8, text, verdict, "; ".join(ev), key=key, numbers=numbers)
