"""The stream diagnostic against measurement on real motion (issue 20), from stored results.

Pure functions of the results folder's rows and arrays, like :mod:`realmotion.report`.
Two measurements judge the diagnostic of :func:`grassmann_ssr.theory.diagnose`, which
sees only the model's read-out stream:

- **post hoc**: the Grassmann SSR (projection affinity, projector mean, raw feed)
  applied to the stream of the model alone (seed 0, the memories of
  :data:`realmotion.cells.POSTHOC_LAMS`), windows :data:`realmotion.cells.POSTHOC_WINDOWS`:
  the best window (refined between grid points) and the MSD ratio at the predicted
  window, against the prediction;
- **fed back**: the compare phase's Grassmann SSR inside the model's loop (raw feed,
  the study's windows), its measured MSD ratio against the feedback law with the
  diagnosed truth variogram, noise and memory.

Each under the truth-variogram model (docs/theory.md, T17) and, beside it, the
constant-speed one (T8, the exponent fixed at 2). The goals (issue 20): the best
window within 20 % and the ratio within 15 % in at least 80 % of the identifiable
streams, help or no help right in at least 95 %.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from grassmann_ssr import theory
from grassmann_ssr.variogram import PowerVariogram, memory_variogram
from realmotion.cells import DIAGNOSIS_LAYOUT, POSTHOC_WINDOWS, REGULARIZERS
from studykit import figstyle
from studykit.diagnosis import diagnosis_values
from studykit.stats import refined_minimum
from studykit.store import md_table

__all__ = ["MODELS", "Goal", "PostHoc", "fed_back_rows", "fed_goal", "fit_truth", "goals",
           "posthoc_records", "predicted_vs_measured", "section", "variogram_figure"]

#: The two models, by the arrays that hold their diagnoses and how the tables name them.
MODELS = (("diagnosis", "truth variogram (T17)"), ("diagnosis_geodesic", "constant speed (T8)"))
#: The tolerances and the shares of the goals (issue 20).
K_TOL, RATIO_TOL, HELP_BELOW = 0.20, 0.15, 0.95
GOAL_SHARE, HELP_SHARE = 0.80, 0.95
#: The fed-back comparison: the regularizers that act on the diagnosed stream (the basis).
FED_BACK_REGS = ("ssr grassmann raw",)


@dataclass(frozen=True)
class PostHoc:
    """One stream: SSR post hoc on it, measured and predicted by one model."""

    sequence: str
    condition: str
    lam: float
    model: str
    identifiable: bool
    exponent: float
    k_predicted: float
    k_measured: float
    edge: bool  # the measured minimum at the grid's largest window: a lower bound only
    ratio_predicted: float
    ratio_measured: float  # at the predicted window
    best_measured: float

    @property
    def k_right(self) -> bool:
        return (not self.edge and math.isfinite(self.k_predicted)
                and abs(self.k_predicted / self.k_measured - 1) <= K_TOL)

    @property
    def ratio_right(self) -> bool:
        return (math.isfinite(self.ratio_measured)
                and abs(self.ratio_predicted / self.ratio_measured - 1) <= RATIO_TOL)

    @property
    def help_right(self) -> bool:
        return (self.ratio_predicted < HELP_BELOW) == (self.best_measured < HELP_BELOW)


def posthoc_records(rows: Sequence[dict], arrays: Mapping[str, Mapping[str, np.ndarray]]
                    ) -> list[PostHoc]:
    """Every post-hoc stream under both models, in the rows' order."""
    out = []
    for r in rows:
        a = arrays.get(r["cell_id"], {})
        if "posthoc" not in a:
            continue
        ks = np.concatenate([[1.0], np.asarray(POSTHOC_WINDOWS, dtype=float)])
        curve = np.concatenate([[1.0], a["posthoc"]])
        k_meas, i = refined_minimum(ks, curve)
        for m, (key, _) in enumerate(MODELS):
            d = diagnosis_values(a[key], DIAGNOSIS_LAYOUT)
            out.append(PostHoc(r["sequence"], r["condition"], r["lam"], key,
                               bool(d["identifiable"]), d["truth_exponent"],
                               d["best_window_raw"], float(k_meas), i == ks.size - 1,
                               d["ratio_raw"], float(a["posthoc_at_prediction"][m]),
                               float(curve.min())))
    return out


@dataclass(frozen=True)
class Goal:
    """The fractions of the identifiable streams (or rows) that meet each goal."""

    streams: int
    identifiable: int
    k_judged: int
    k_right: int
    ratio_judged: int
    ratio_right: int
    help_right: int

    def line(self) -> str:
        def frac(a: int, b: int) -> str:
            return f"{a} of {b} ({a / b:.0%})" if b else "none"
        return (f"{self.identifiable} of {self.streams} identifiable; best window within "
                f"{K_TOL:.0%}: {frac(self.k_right, self.k_judged)}; ratio within "
                f"{RATIO_TOL:.0%}: {frac(self.ratio_right, self.ratio_judged)}; help or not "
                f"right: {frac(self.help_right, self.identifiable)}")


def goals(recs: Sequence[PostHoc], model: str) -> Goal:
    """The goals over the identifiable streams of ``model``. The best window is judged
    where SSR can gain (measured best ratio below 0.95) and the measured minimum is not
    at the grid's edge."""
    mine = [p for p in recs if p.model == model]
    ident = [p for p in mine if p.identifiable]
    kk = [p for p in ident if p.best_measured < HELP_BELOW and not p.edge]
    rr = [p for p in ident if math.isfinite(p.ratio_measured)]
    return Goal(len(mine), len(ident), len(kk), sum(p.k_right for p in kk), len(rr),
                sum(p.ratio_right for p in rr), sum(p.help_right for p in ident))


def fit_truth(truth_variogram: np.ndarray) -> PowerVariogram:
    """The power law ``a l^alpha`` closest to a truth's own variogram in relative terms
    (least squares of the logs over the lags where it is positive; alpha clipped to
    (0, 2]): the truth model RM13 is calibrated with."""
    g = np.asarray(truth_variogram, dtype=float)
    lags = np.arange(1, g.size + 1, dtype=float)
    ok = g > 0
    if ok.sum() < 2:
        return PowerVariogram(float(g[ok].mean()) if ok.any() else 0.0, 2.0)
    slope, _ = np.polyfit(np.log(lags[ok]), np.log(g[ok]), 1)
    alpha = float(min(max(slope, 1e-3), 2.0))
    scale = float(np.exp(np.mean(np.log(g[ok]) - alpha * np.log(lags[ok]))))
    return PowerVariogram(scale, alpha)


def _feedback_ratio(reg: str, window: int, memory: float, truth, noise: float) -> float:
    built = REGULARIZERS[reg].spec.build(window)
    f = theory.ssr_filter(window, built.feed)
    return theory.msd_ratio(theory.feedback(f, memory), theory.exponential_filter(memory),
                            truth, noise)


def fed_back_rows(comps: Sequence, arrays: Mapping[str, Mapping[str, np.ndarray]],
                  base_ids: Mapping[tuple, list[str]]) -> list[dict]:
    """The compare phase's SSR in the loop against the feedback law from the stream,
    under each model; one record per setting (geometric mean over seeds' predictions)."""
    out = []
    for c in comps:
        if c.reg not in FED_BACK_REGS:
            continue
        ids = base_ids.get((c.sequence, c.condition, c.lam), [])
        for key, _ in MODELS:
            preds, ident = [], True
            for cid in ids:
                d = diagnosis_values(arrays[cid][key], DIAGNOSIS_LAYOUT)
                if not d["identifiable"]:
                    ident = False
                    break
                truth = PowerVariogram(d["truth_scale"], d["truth_exponent"])
                preds.append(_feedback_ratio(c.reg, c.window, d["memory"], truth, d["noise"]))
            p = float(np.exp(np.mean(np.log(preds)))) if ident and preds else math.nan
            out.append({"sequence": c.sequence, "condition": c.condition, "lam": c.lam,
                        "window": c.window, "model": key, "identifiable": ident and bool(ids),
                        "predicted": p, "measured": c.measured_msd})
    return out


def fed_goal(rows: Sequence[dict], model: str) -> tuple[int, int, int, int]:
    """Fed back, for ``model``: settings, identifiable, ratio within 15 %, help right."""
    mine = [r for r in rows if r["model"] == model]
    ident = [r for r in mine if r["identifiable"] and math.isfinite(r["measured"])]
    ratio_ok = sum(abs(r["predicted"] / r["measured"] - 1) <= RATIO_TOL for r in ident)
    help_ok = sum((r["predicted"] < HELP_BELOW) == (r["measured"] < HELP_BELOW) for r in ident)
    return len(mine), len(ident), ratio_ok, help_ok


def _f(x: float, spec: str = ".3g") -> str:
    return format(x, spec) if math.isfinite(x) else "n/a"


def section(recs: Sequence[PostHoc], fed: Sequence[dict], law: Sequence[tuple[str, str]]
            ) -> list[str]:
    """The summary's section: goals, the per-stream table, the fed-back goals, RM13."""
    parts = ["## The stream diagnostic against measurement (issue 20)", "",
             "SSR applied post hoc (the Grassmann SSR, raw feed, windows "
             f"{', '.join(map(str, POSTHOC_WINDOWS))}; seed 0) to the stream of the model "
             "alone, and fed back (the compare phase's Grassmann SSR, raw feed, in the loop), "
             "against the diagnostic of the stream alone under the truth-variogram model "
             "(docs/theory.md, T17) and the constant-speed one (T8). Goals: best window "
             f"within {K_TOL:.0%} and ratio within {RATIO_TOL:.0%} in at least "
             f"{GOAL_SHARE:.0%} of the identifiable streams, help or not (ratio below "
             f"{HELP_BELOW}) right in at least {HELP_SHARE:.0%}. The best window is judged "
             "where the measured curve gains 5 % and its minimum is not at the grid's edge.",
             "", "```"]
    for key, name in MODELS:
        parts.append(f"post hoc, {name}: {goals(recs, key).line()}")
    for key, name in MODELS:
        n, ident, r_ok, h_ok = fed_goal(fed, key)
        parts.append(f"fed back, {name}: {ident} of {n} settings identifiable; ratio within "
                     f"{RATIO_TOL:.0%}: {r_ok} of {ident}; help or not right: {h_ok} of "
                     f"{ident}")
    parts += ["```", "", *law, "",
              md_table(["sequence", "condition", "lam", "model", "identifiable", "alpha",
                        "k* predicted", "k* measured", "ratio predicted",
                        "ratio measured (at the predicted k)", "best measured ratio"],
                       [[p.sequence, p.condition, f"{p.lam:g}",
                         "variogram" if p.model == MODELS[0][0] else "speed",
                         "yes" if p.identifiable else "no", f"{p.exponent:.2f}",
                         _f(p.k_predicted, "g"),
                         _f(p.k_measured, ".3g") + (" (edge)" if p.edge else ""),
                         _f(p.ratio_predicted), _f(p.ratio_measured), _f(p.best_measured)]
                        for p in recs]), ""]
    return parts


@figstyle.styled
def variogram_figure(rows: Sequence[dict], arrays, picks: Sequence[tuple[str, str, float]]):
    """The stream's variogram, the fitted truth and error parts, for a few streams."""
    found = []
    for r in rows:
        a = arrays.get(r["cell_id"], {})
        key = (r["sequence"], r["condition"], r["lam"])
        if "posthoc" in a and key in picks:
            found.append((key, a))
    if not found:
        return None
    fig, axes = figstyle.subplots(1, len(found), figsize=(4.3 * len(found), 4.0),
                                  squeeze=False)
    for ax, ((seq, cond, lam), a) in zip(axes[0], found, strict=True):
        d = diagnosis_values(a["diagnosis"], DIAGNOSIS_LAYOUT)
        gamma = a["stream_variogram"]
        lags = np.arange(1, gamma.size + 1, dtype=float)
        beta = d["memory"]
        c = d["noise"] * (1 - beta) / (1 + beta)
        truth = d["truth_scale"] * memory_variogram(lags, beta,
                                                    PowerVariogram(1.0, d["truth_exponent"]))
        err = 2 * c * (1 - beta**lags)
        ax.plot(lags, gamma, "o", ms=3, color="0.15", label="stream variogram (measured)")
        ax.plot(lags, truth + err, "-", color="C0", lw=1.6, label="fit: truth + errors")
        ax.plot(lags, truth, "--", color="C1", lw=1.2, label="truth part a l^alpha, through "
                "the memory")
        ax.plot(lags, err, ":", color="C2", lw=1.5, label="error part 2c(1 - beta^l)")
        tv = a["truth_variogram"]
        ax.plot(np.arange(1, tv.size + 1), tv, "x", ms=3.5, color="C3",
                label="the truth's own variogram (not seen by the fit)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("lag l (frames)")
        ax.set_ylabel("E d(S_t, S_t+l)^2")
        ax.set_title(f"{seq}, {cond}, lam {lam:g}: alpha = {d['truth_exponent']:.2f}")
    figstyle.figure_legend(fig, figstyle.lines_by_label(axes))
    return fig


@figstyle.styled
def predicted_vs_measured(recs: Sequence[PostHoc]):
    """Predicted against measured best window and ratio, per model, identifiable streams."""
    if not recs:
        return None
    fig, axes = figstyle.subplots(1, 2, figsize=(10.0, 4.4), squeeze=False)
    marks = {MODELS[0][0]: ("o", "C0"), MODELS[1][0]: ("s", "C3")}
    seen: list[list[float]] = [[], []]
    for key, name in MODELS:
        mine = [p for p in recs if p.model == key and p.identifiable]
        m, col = marks[key]
        kk = [p for p in mine if not p.edge and math.isfinite(p.k_predicted)]
        axes[0, 0].plot([p.k_measured for p in kk], [p.k_predicted for p in kk], m, ms=5,
                        mfc="none", color=col, label=name)
        rr = [p for p in mine if math.isfinite(p.ratio_measured)]
        axes[0, 1].plot([p.ratio_measured for p in rr], [p.ratio_predicted for p in rr], m,
                        ms=5, mfc="none", color=col, label=name)
        seen[0] += [p.k_measured for p in kk] + [p.k_predicted for p in kk]
        seen[1] += [p.ratio_measured for p in rr] + [p.ratio_predicted for p in rr]
    for ax, what, tol, vals in ((axes[0, 0], "best post-hoc window k*", K_TOL, seen[0]),
                                (axes[0, 1], "MSD ratio at the predicted k", RATIO_TOL,
                                 seen[1])):
        # Both axes over the data's own range (the diagonal must not set it).
        lo, hi = (0.7 * min(vals), 1.4 * max(vals)) if vals else (0.5, 2.0)
        ax.set_xlim(lo, hi)
        ax.set_ylim(lo, hi)
        x = np.geomspace(lo, hi, 50)
        ax.plot(x, x, "-", color="0.4", lw=0.9, label="predicted = measured")
        ax.fill_between(x, x * (1 - tol), x * (1 + tol), color="0.85", zorder=0,
                        label=f"within {tol:.0%}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(f"measured {what}")
        ax.set_ylabel(f"predicted {what}")
    handles = {}
    for ax in axes.flat:
        for h, lb in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(lb, h)
    figstyle.figure_legend(fig, list(handles.values()))
    return fig
