"""``summary.md`` and the figures of the real-motion study, from its results folder alone.

A pure function of the folder (``config.json``, ``results.csv``, ``arrays.npz``),
as the drift sweep's report is: it runs nothing. Statistics: for a regularizer
on a sequence, a condition and a memory ``lam``, the per-seed ratio of its mean
deviation to that of a baseline on the same frames (the same noise draws) is
paired over seeds, and the reported ratio is their geometric mean with a 95 %
Student-t interval (:func:`studykit.stats.paired_ratio`; a clean sequence is
deterministic and has one run, hence no interval). Two baselines matter: the
model alone at the same ``lam`` (what SSR changes in that model) and the model
alone at its best ``lam`` (the tuned baseline: whether SSR beats tuning). The
velocity-aware regularizer (:mod:`realmotion.velocity`) has a table of its own
(:func:`velocity_comparisons`), against the tuned model and against the best
SSR of each setting, paired the same way.
"""

from __future__ import annotations

import dataclasses
import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from grassmann_ssr import selfexpr, theory
from grassmann_ssr.variogram import PowerVariogram
from realmotion.cells import (
    CONDITIONS,
    CURVE_REG,
    CURVE_WINDOW,
    DIAGNOSIS_LAYOUT,
    GAINS_LAYOUT,
    REGULARIZERS,
    SCHEMA,
    VELOCITY,
    MocapConfig,
    best_lams,
    under_smoothed,
)
from realmotion.diagnostic import (
    fed_back_rows,
    fit_truth,
    posthoc_records,
    predicted_vs_measured,
    section,
    variogram_figure,
)
from studykit import figstyle, store
from studykit.diagnosis import diagnosis_values
from studykit.stats import Ratio, paired_ratio
from studykit.store import md_table

__all__ = ["Agreement", "Comparison", "Setting", "VelocityComparison", "agreement", "base_ids",
           "comparisons", "predicted_from_stream", "predicted_from_truth", "settings",
           "velocity_comparisons", "velocity_counts", "velocity_lines", "verdict_lines",
           "write_report"]

VERDICTS = "Verdicts"


def _regularizer_filter(reg: str, window: int) -> theory.Filter:
    """A regularizer as the linear filter of the law: SSR its feed's uniform window,
    FuseAlpha the filter of its own recursion (:func:`grassmann_ssr.theory.fuse_alpha_filter`)."""
    built = REGULARIZERS[reg].spec.build(window)
    if isinstance(built, selfexpr.FuseAlpha):
        return theory.fuse_alpha_filter(built.alpha, built.feed)
    return theory.ssr_filter(window, built.feed)


def _law_ratio(reg: str, window: int, memory: float, speed, noise: float) -> float:
    """The feedback law's MSD ratio: the regularizer inside the loop of a model of that
    memory, over the model alone (docs/theory.md T4, T5; ``speed`` a speed or a truth
    variogram, T15)."""
    return theory.msd_ratio(theory.feedback(_regularizer_filter(reg, window), memory),
                            theory.exponential_filter(memory), speed, noise)


def predicted_from_stream(diag: Sequence[float], reg: str, window: int) -> float:
    """The law's MSD ratio from the diagnosis of the model's own read-out stream.

    ``diag`` is a ``diagnosis`` array of the model alone at the same memory
    (:data:`realmotion.cells.DIAGNOSIS_LAYOUT`): the truth's variogram, noise and
    memory ``theory.diagnose`` reads from the stream, with no ground truth
    (``diagnosis``: the truth-variogram model, T17; ``diagnosis_geodesic``: the
    constant-speed one, T8, whose variogram is ``v^2 l^2``). NaN where the
    diagnostic could not tell.
    """
    d = diagnosis_values(np.asarray(diag), DIAGNOSIS_LAYOUT)
    if not d["identifiable"]:
        return math.nan
    truth = PowerVariogram(d["truth_scale"], d["truth_exponent"])
    return _law_ratio(reg, window, d["memory"], truth, d["noise"])


def predicted_from_truth(base: Mapping[str, float], reg: str, window: int,
                         truth: PowerVariogram | None = None) -> float:
    """The law's MSD ratio for a model of known memory ``lam``, calibrated on the truth.

    ``base`` is the model alone's row at that ``lam``: the speed ``v`` is the
    truth's (its RMS step), the memory is ``lam`` (the factorization's
    forgetting factor is an exponential memory of the second moment, hence,
    to first order, of its eigenspace), and the noise ``sigma^2 s`` is what
    makes the exponential filter's MSD equal the measured one,
    ``(msd - v^2 L_h^2) / N_h`` (0 where the lag alone accounts for it). With
    ``truth`` (the power law of the truth's own variogram,
    :func:`realmotion.diagnostic.fit_truth`) the lag costs are its (docs/theory.md,
    T15): RM13 under the truth-variogram model.
    """
    lam, msd = base["lam"], base["msd"]
    v = base["truth_speed"] if truth is None else truth
    noise = theory.noise_from_msd(msd, v, theory.exponential_filter(lam))
    return _law_ratio(reg, window, lam, v, noise)


@dataclass
class Comparison:
    """A regularizer at one memory, against the model alone at that memory and at its best."""

    sequence: str
    condition: str
    lam: float
    which: str  # "best" or "under": the memory's role
    reg: str
    window: int
    to_same: Ratio  # mean deviation over the model alone at the same lam
    to_tuned: Ratio  # ... over the model alone at its best lam
    shape_ratio: Ratio  # the 3D error over the model alone's at the same lam
    measured_msd: float  # the measured MSD ratio at the same lam (geometric mean)
    predicted_truth: float  # the feedback law's MSD ratio, calibrated on the truth's speed
    predicted_stream: float  # ... from the constant-speed diagnosis of the stream (NaN: none)
    predicted_truth_variogram: float = math.nan  # ... on the truth's variogram (T15)
    predicted_stream_variogram: float = math.nan  # ... the truth-variogram diagnosis (T17)


def _index(rows: Sequence[dict]) -> dict[tuple, dict]:
    return {(r["phase"], r["sequence"], r["condition"], r["lam"], r["regularizer"],
             int(r["window"]), int(r["seed"])): r for r in rows}


def _pair(cells: Sequence[dict], base: Mapping[int, dict], col: str) -> Ratio:
    """The paired ratio of ``col`` over the baseline of the same seed; a seed without a
    baseline row or with a value that is not finite and positive counts as failed."""
    vals, ref, failed = [], [], 0
    for r in cells:
        b = base.get(int(r["seed"]))
        if b is not None and all(math.isfinite(x) and x > 0 for x in (r[col], b[col])):
            vals.append(r[col])
            ref.append(b[col])
        else:
            failed += 1
    return dataclasses.replace(paired_ratio(vals, ref), failed=failed)


def comparisons(rows: Sequence[dict], arrays: Mapping[str, Mapping[str, np.ndarray]],
                best: Mapping[tuple[str, str], float] | None = None) -> list[Comparison]:
    """Every compare-phase setting with its two ratios, its 3D-error ratio and its prediction.

    ``best`` is :func:`realmotion.cells.best_lams` of ``rows``, computed here if not given.
    """
    best = best_lams(rows) if best is None else best
    none: dict[tuple, dict[int, dict]] = defaultdict(dict)
    for r in rows:
        if r["phase"] == "tune" and r["regularizer"] == "none":
            none[(r["sequence"], r["condition"], r["lam"])][int(r["seed"])] = r
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        # The velocity-aware regularizer has its own table (velocity_comparisons): the
        # feedback law has no filter for it.
        if r["phase"] == "compare" and r["regularizer"] not in VELOCITY:
            groups[(r["sequence"], r["condition"], r["lam"], r["regularizer"],
                    int(r["window"]))].append(r)
    out = []
    for (seq, cond, lam, reg, k), cells in groups.items():
        lam_best = best[(seq, cond)]
        same, tuned = none[(seq, cond, lam)], none[(seq, cond, lam_best)]
        bases = [same[int(r["seed"])] for r in cells if int(r["seed"]) in same]
        out.append(Comparison(
            seq, cond, lam, "best" if lam == lam_best else "under", reg, k,
            _pair(cells, same, "dev_mean"), _pair(cells, tuned, "dev_mean"),
            _pair(cells, same, "shape_err"), _pair(cells, same, "msd").value,
            _geomean([predicted_from_truth(b, reg, k) for b in bases]),
            _geomean([predicted_from_stream(arrays[b["cell_id"]]["diagnosis_geodesic"], reg, k)
                      for b in bases]),
            _geomean([predicted_from_truth(b, reg, k, fit_truth(
                arrays[b["cell_id"]]["truth_variogram"])) for b in bases]),
            _geomean([predicted_from_stream(arrays[b["cell_id"]]["diagnosis"], reg, k)
                      for b in bases])))
    return out


def _geomean(values: Sequence[float]) -> float:
    """The geometric mean over seeds; NaN if any seed has no finite positive value (a
    prediction is reported for all seeds or not at all)."""
    if not values or not all(math.isfinite(v) and v > 0 for v in values):
        return math.nan
    return float(np.exp(np.mean(np.log(values))))


#: A regularizer "beats" a baseline when its ratio is below this with 95 % confidence (the
#: interval's upper end; the value itself for a deterministic clean run): by more than
#: 5 %, more than the lam grid's resolution can be blamed for.
MARGIN = 0.95


def _beats(r: Ratio) -> bool:
    if r.failed or r.n == 0:  # a failed seed makes the ratio no evidence either way
        return False
    return (r.value if r.n < 2 else r.high) < MARGIN


def _is_ssr(c: Comparison) -> bool:
    return REGULARIZERS[c.reg].spec.name == "ssr"


@dataclass
class Setting:
    """One sequence under one condition: the tuned model and what the regularizers do to it."""

    sequence: str
    condition: str
    lam_best: float
    lam_under: float  # equal to lam_best where the grid has no shorter memory to offer
    ssr_vs_tuned: Comparison | None  # SSR's least ratio to the tuned model, at either lam
    ssr_vs_under: Comparison | None  # SSR's least ratio to the model at the under-smoothed lam
    fuse_vs_tuned: Comparison | None  # FuseAlpha(0.5) at the best lam, to the tuned model

    @property
    def beats_tuned(self) -> bool:
        return self.ssr_vs_tuned is not None and _beats(self.ssr_vs_tuned.to_tuned)

    @property
    def helps_under(self) -> bool:
        return self.ssr_vs_under is not None and _beats(self.ssr_vs_under.to_same)


def _order(r: Ratio) -> tuple[bool, float]:
    """Sort key: usable ratios first, least first (a NaN never wins a minimum)."""
    return (bool(r.failed) or not math.isfinite(r.value), r.value)


def settings(comps: Sequence[Comparison]) -> list[Setting]:
    """Per (sequence, condition), in the comparisons' order: the verdict's pieces."""
    out = []
    for key in dict.fromkeys((c.sequence, c.condition) for c in comps):
        mine = [c for c in comps if (c.sequence, c.condition) == key]
        lam_best = next(c.lam for c in mine if c.which == "best")
        under = [c for c in mine if c.which == "under"]
        lam_under = under[0].lam if under else lam_best
        ssr = [c for c in mine if _is_ssr(c)]
        fuse = [c for c in mine if REGULARIZERS[c.reg].spec.name == "fuse" and c.which == "best"]
        out.append(Setting(
            *key, lam_best, lam_under,
            min(ssr, key=lambda c: _order(c.to_tuned), default=None),
            min((c for c in ssr if c.which == "under"), key=lambda c: _order(c.to_same),
                default=None),
            fuse[0] if fuse else None))
    return out


def _where(c: Comparison) -> str:
    k = "" if REGULARIZERS[c.reg].spec.name == "fuse" else f" k={c.window}"
    return f"{c.reg}{k}, lam {c.lam:g}"


def verdict_lines(comps: Sequence[Comparison]) -> list[str]:
    """The terminal's lines: does SSR beat the tuned model, help an under-smoothed one, and
    does the feedback law get the sign right? Each at most 100 characters."""
    sets = settings(comps)
    beat = [s for s in sets if s.beats_tuned]
    under = [s for s in sets if s.lam_under != s.lam_best]
    by = f"by more than {1 - MARGIN:.0%}"
    lines = [f"SSR beats the tuned model {by} in {len(beat)} of {len(sets)} settings"
             + (f" ({', '.join(f'{s.sequence} {s.condition}' for s in beat)})"
                if 0 < len(beat) <= 2 else ""),
             f"SSR helps the under-smoothed model {by} in {sum(s.helps_under for s in under)} "
             f"of {len(under)} settings"]
    best = min((s.ssr_vs_tuned for s in sets if s.ssr_vs_tuned is not None),
               key=lambda c: _order(c.to_tuned), default=None)
    if best is not None:
        lines.append(f"SSR's best / tuned model: {best.to_tuned.fmt()} "
                     f"({best.sequence} {best.condition}, {_where(best)})")
    for attr, source in PREDICTIONS:
        a = agreement(comps, attr)
        lines.append(f"the feedback law {source} gets the sign right in {a.sign_right} of "
                     f"{a.rows} rows")
    return lines


#: The predictions of a row: (Comparison attribute, how the summary names it). The first
#: two model the truth as moving at constant speed (T2, T8), the last two by its variogram
#: (T15, T17).
PREDICTIONS = (("predicted_truth", "calibrated on the truth"),
               ("predicted_stream", "from the stream alone"),
               ("predicted_truth_variogram", "calibrated on the truth's variogram"),
               ("predicted_stream_variogram", "from the stream alone, truth variogram"))


@dataclass(frozen=True)
class Agreement:
    """How a prediction fares against the measured MSD ratios of some rows."""

    rows: int  # the rows with a finite prediction
    sign_right: int  # ... whose prediction is on the measured side of 1
    factor: float  # the median of max(p / m, m / p): how far off it typically is


def agreement(comps: Sequence[Comparison], attr: str,
              condition: str | None = None) -> Agreement:
    """The prediction ``attr`` against the measurement, over the rows (of ``condition``)."""
    pairs = [(getattr(c, attr), c.measured_msd) for c in comps
             if (condition is None or c.condition == condition)
             and math.isfinite(getattr(c, attr)) and math.isfinite(c.measured_msd)
             and c.measured_msd > 0]
    if not pairs:
        return Agreement(0, 0, math.nan)
    return Agreement(len(pairs), sum((p < 1) == (m < 1) for p, m in pairs),
                     float(np.exp(np.median([abs(math.log(p / m)) for p, m in pairs]))))


@dataclass
class VelocityComparison:
    """The velocity-aware regularizer at one memory: against the model alone at that memory,
    the tuned model and the best SSR of its setting (each paired by seed)."""

    sequence: str
    condition: str
    lam: float
    which: str  # "best" or "under": the memory's role
    reg: str  # a label of realmotion.velocity.VELOCITY
    to_same: Ratio  # mean deviation over the model alone at the same lam
    to_tuned: Ratio  # ... over the model alone at its best lam
    to_ssr: Ratio  # ... over the setting's best SSR (Setting.ssr_vs_tuned), n/a without one
    shape_tuned: Ratio  # the 3D error over the tuned model's
    shape_ssr: Ratio  # the 3D error over the best SSR's
    tracking_index: float  # the index read from the stream (geometric mean over seeds)
    alpha: float  # the filter's position gain (mean over seeds)
    n_gated: int  # steps the gate clipped, summed over seeds


def _pair_or_none(cells: Sequence[dict], base: Mapping[int, dict] | None, col: str) -> Ratio:
    """:func:`_pair`, or no ratio at all (not a failed one) without a baseline."""
    return Ratio(math.nan, math.nan, math.nan, 0) if base is None else _pair(cells, base, col)


def velocity_comparisons(rows: Sequence[dict], arrays: Mapping[str, Mapping[str, np.ndarray]],
                         best: Mapping[tuple[str, str], float] | None = None,
                         sets: Sequence[Setting] | None = None) -> list[VelocityComparison]:
    """Every compare-phase setting of a velocity-aware regularizer, in the rows' order.

    ``best`` is :func:`realmotion.cells.best_lams` of ``rows`` and ``sets``
    :func:`settings` of its :func:`comparisons` (each computed if not given);
    the best SSR of a setting is its SSR of least ratio to the tuned model.
    """
    best = best_lams(rows) if best is None else best
    sets = settings(comparisons(rows, arrays, best)) if sets is None else sets
    by_seed: dict[tuple, dict[int, dict]] = defaultdict(dict)
    for r in rows:
        by_seed[(r["phase"], r["sequence"], r["condition"], r["lam"], r["regularizer"],
                 int(r["window"]))][int(r["seed"])] = r
    ssr_of = {(st.sequence, st.condition): st.ssr_vs_tuned for st in sets}
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        if r["phase"] == "compare" and r["regularizer"] in VELOCITY:
            groups[(r["sequence"], r["condition"], r["lam"], r["regularizer"])].append(r)
    out = []
    for (seq, cond, lam, reg), cells in groups.items():
        lam_best = best[(seq, cond)]
        same = by_seed[("tune", seq, cond, lam, "none", 1)]
        tuned = by_seed[("tune", seq, cond, lam_best, "none", 1)]
        c = ssr_of.get((seq, cond))
        ssr = None if c is None else by_seed[("compare", seq, cond, c.lam, c.reg, c.window)]

        gains = [dict(zip(GAINS_LAYOUT, arrays[r["cell_id"]]["gains"], strict=True))
                 for r in cells]
        out.append(VelocityComparison(
            seq, cond, lam, "best" if lam == lam_best else "under", reg,
            _pair(cells, same, "dev_mean"), _pair(cells, tuned, "dev_mean"),
            _pair_or_none(cells, ssr, "dev_mean"), _pair(cells, tuned, "shape_err"),
            _pair_or_none(cells, ssr, "shape_err"),
            _geomean([g["tracking_index"] for g in gains]),
            float(np.mean([g["alpha"] for g in gains])),
            int(sum(g["n_gated"] for g in gains))))
    return out


def velocity_counts(vcomps: Sequence[VelocityComparison]) -> dict[str, int]:
    """``settings``: the (sequence, condition) pairs with a velocity-aware run;
    ``beats_tuned`` and ``beats_ssr``: those where one of its variants, at either lam, beats
    the tuned model or the setting's best SSR by more than the margin with confidence."""
    keys = list(dict.fromkeys((v.sequence, v.condition) for v in vcomps))

    def count(attr: str) -> int:
        return sum(any(_beats(getattr(v, attr)) for v in vcomps
                       if (v.sequence, v.condition) == key) for key in keys)

    return {"settings": len(keys), "beats_tuned": count("to_tuned"),
            "beats_ssr": count("to_ssr")}


def velocity_lines(vcomps: Sequence[VelocityComparison]) -> list[str]:
    """The terminal's lines on the velocity-aware regularizer: in how many settings a
    variant beats the tuned model and the best SSR (:func:`velocity_counts`), and its
    least ratio to the tuned model."""
    if not vcomps:
        return []
    n = velocity_counts(vcomps)
    by = f"by more than {1 - MARGIN:.0%}"
    least = min(vcomps, key=lambda v: _order(v.to_tuned))
    return [f"alpha-beta beats the tuned model {by} in {n['beats_tuned']} of {n['settings']} "
            f"settings, the best SSR in {n['beats_ssr']} of {n['settings']}",
            f"alpha-beta's best / tuned model: {least.to_tuned.fmt()} ({least.sequence} "
            f"{least.condition}, {least.reg}, lam {least.lam:g})"]


def _velocity_row(v: VelocityComparison) -> list[str]:
    return [v.sequence, v.condition, f"{v.lam:g} ({v.which})", v.reg, _f(v.tracking_index),
            _f(v.alpha, ".2f"), v.to_same.fmt(), v.to_tuned.fmt(), v.to_ssr.fmt(),
            v.shape_tuned.fmt(), v.shape_ssr.fmt(), str(v.n_gated)]


def _setting_row(s: Setting) -> list[str]:
    def cell(c: Comparison | None, attr: str) -> list[str]:
        return ["n/a", ""] if c is None else [getattr(c, attr).fmt(), _where(c)]

    under = (cell(s.ssr_vs_under, "to_same") if s.lam_under != s.lam_best
             else ["n/a (no shorter lam)", ""])
    return [s.sequence, s.condition, f"{s.lam_best:g}", *cell(s.ssr_vs_tuned, "to_tuned"),
            f"{s.lam_under:g}", *under, cell(s.fuse_vs_tuned, "to_tuned")[0]]


def _velocity_section(vcomps: Sequence[VelocityComparison]) -> list[str]:
    if not vcomps:
        return []
    return [
        "## The velocity-aware regularizer against the tuned model and the best SSR", "",
        "The geodesic alpha-beta filter (grassmann_ssr.alphabeta), without and with its "
        "innovation gate (threshold 3), fed back (in the model's loop, on its read-out basis) "
        "or post hoc (over the model alone's read-outs), at the best and the under-smoothed "
        "lam. Its gains: the constant-velocity Kalman filter's for the tracking index read "
        "from the model alone's read-out stream at that lam (no truth; docs/real_motion.md). "
        "The best SSR: the setting's SSR of least ratio to the tuned model (the table above; "
        "picked on the truth, as the tuned model is). 3D error: its ratio to the tuned "
        "model's and to the best SSR's. Gated: the steps the gate clipped, over the seeds.",
        "",
        md_table(["sequence", "condition", "lam", "regularizer", "tracking index", "alpha",
                  "to none, same lam", "to the tuned model", "to the best SSR",
                  "3D error, to the tuned model", "3D error, to the best SSR", "gated"],
                 [_velocity_row(v) for v in vcomps]), ""]


def _f(x: float, spec: str = ".3g") -> str:
    return format(x, spec) if math.isfinite(x) else "n/a"


def write_report(cfg: MocapConfig, out: Path, figures: bool = True) -> Path:
    """Write ``out/summary.md`` (and the figures) from the folder's results; its path."""
    rows = store.read_rows(out / store.RESULTS, SCHEMA)
    arrays = store.read_arrays(out)
    best = best_lams(rows)
    comps = comparisons(rows, arrays, best)
    sets = settings(comps)
    vcomps = velocity_comparisons(rows, arrays, best, sets)
    made = _figures(rows, arrays, best, cfg, out / "figures") if figures else []
    tune = defaultdict(list)
    for r in rows:
        if r["phase"] == "tune" and r["regularizer"] == "none":
            tune[(r["sequence"], r["condition"], r["lam"])].append(r)
    parts = [
        "# Real-motion study summary", "",
        f"{len(rows)} runs: {len(cfg.sequences)} sequence(s) "
        f"({', '.join(cfg.sequences)}), conditions {', '.join(cfg.conditions)}, "
        f"lam in {{{', '.join(f'{x:g}' for x in cfg.lams)}}}, {cfg.seeds} seeds per noisy "
        f"condition (a clean sequence is deterministic: one run), burn-in {cfg.burn} frames"
        + (f", the first {cfg.frames} frames only" if cfg.frames else "") + "."
        + (" Quick smoke configuration: numbers are not meaningful." if cfg.quick else ""),
        "Deviation: mean dist_proj(read-out, truth) after the burn-in; 3D error: the mean "
        "normalised error of the shape after the best linear alignment (docs/real_motion.md). "
        "Ratios: paired geometric means over seeds with 95 % Student-t intervals.", "",
        f"## {VERDICTS}", "", "```", *verdict_lines(comps), *velocity_lines(vcomps), "```", "",
        "## Per setting: SSR against the tuned and the under-smoothed model", "",
        "Each SSR variant and window at the best and the under-smoothed lam; shown is the "
        "one with the least ratio (a minimum over several ratios: read its interval as that "
        "row's, not as a test of the family).", "",
        md_table(["sequence", "condition", "best lam", "SSR's best / tuned model", "that SSR",
             "under-smoothed lam", "SSR's best / model at that lam", "that SSR",
             "FuseAlpha(0.5) / tuned model"],
            [_setting_row(s) for s in sets]), "",
        *_velocity_section(vcomps),
        "## The feedback law against the measurement, per condition", "",
        "Rows: the compared settings with a prediction (from the stream: where the "
        "diagnostic could tell). Sign right: the prediction and the measured MSD ratio on the "
        "same side of 1. Factor: the median of max(predicted / measured, measured / "
        "predicted).", "",
        md_table(["condition", *[f"{h} ({src})" for _, src in PREDICTIONS
                            for h in ("rows", "sign right", "factor")]],
            [[cond, *[x for attr, _ in PREDICTIONS
                      for a in [agreement(comps, attr, cond)]
                      for x in (str(a.rows), str(a.sign_right), _f(a.factor, ".2f"))]]
             for cond in cfg.conditions]), "",
        *_diagnostic_section(rows, arrays, comps, cfg),
        "## The model alone: mean deviation against lam", "",
        md_table(["sequence", "condition", *[f"lam {x:g}" for x in cfg.lams], "best lam",
             "under-smoothed lam"],
            [[seq, cond, *[_f(float(np.mean([r["dev_mean"] for r in tune[(seq, cond, lam)]])),
                              ".4f") for lam in cfg.lams],
              f"{best[(seq, cond)]:g}", f"{under_smoothed(best[(seq, cond)], cfg.lams):g}"]
             for seq in cfg.sequences for cond in cfg.conditions]), "",
        "## Each regularizer against the model alone", "",
        md_table(["sequence", "condition", "lam", "regularizer", "k", "to none, same lam",
             "to the tuned model (best lam)", "3D error, to none", "MSD ratio measured",
             "predicted (truth)", "predicted (stream)"],
            [[c.sequence, c.condition, f"{c.lam:g} ({c.which})", c.reg,
              "" if REGULARIZERS[c.reg].spec.name == "fuse" else str(c.window), c.to_same.fmt(),
              c.to_tuned.fmt(), c.shape_ratio.fmt(), _f(c.measured_msd), _f(c.predicted_truth),
              _f(c.predicted_stream)]
             for c in comps]), "",
    ]
    return store.write_summary(out, parts, made)


def base_ids(rows: Sequence[dict]) -> dict[tuple, list[str]]:
    """The model-alone tune runs' cell ids per (sequence, condition, lam)."""
    ids: dict[tuple, list[str]] = defaultdict(list)
    for r in rows:
        if r["phase"] == "tune" and r["regularizer"] == "none":
            ids[(r["sequence"], r["condition"], r["lam"])].append(r["cell_id"])
    return ids


def _diagnostic_section(rows, arrays, comps, cfg: MocapConfig) -> list[str]:
    """The diagnostic against measurement (issue 20), and RM13 under both truth models."""
    recs = posthoc_records(rows, arrays)
    fed = fed_back_rows(comps, arrays, base_ids(rows))
    law = ["RM13, the feedback law calibrated on the truth, over every compared row: median "
           "factor max(predicted / measured, measured / predicted), with the truth's speed "
           "(constant speed) and with the power law of its own variogram (truth variogram):",
           "", md_table(["condition", "rows", "factor, truth's speed",
                         "factor, truth's variogram", "sign right, speed",
                         "sign right, variogram"],
                        [[cond, str(a.rows), _f(a.factor, ".2f"), _f(b.factor, ".2f"),
                          str(a.sign_right), str(b.sign_right)]
                         for cond in cfg.conditions
                         for a, b in [(agreement(comps, "predicted_truth", cond),
                                       agreement(comps, "predicted_truth_variogram", cond))]])]
    return [*section(recs, fed, law)]


def _posthoc_picks(rows: Sequence[dict], arrays) -> list[tuple[str, str, float]]:
    """The streams the variogram figure shows: each sequence at 3 % noise, lam 0.5 (else
    the first post-hoc stream of the sequence)."""
    picks = []
    for seq in dict.fromkeys(r["sequence"] for r in rows):
        mine = [(r["sequence"], r["condition"], r["lam"]) for r in rows
                if r["sequence"] == seq and "posthoc" in arrays.get(r["cell_id"], {})]
        want = (seq, "noise 3%", 0.5)
        if mine:
            picks.append(want if want in mine else mine[0])
    return picks


def _figures(rows: Sequence[dict], arrays, best, cfg: MocapConfig, figdir: Path) -> list[str]:
    figdir.mkdir(exist_ok=True)
    made = []
    for name, draw in (("deviation_over_time.png", lambda: _over_time(rows, arrays, best, cfg)),
                       ("ratio_vs_lam.png", lambda: _ratio_vs_lam(rows, best, cfg)),
                       ("stream_variogram.png",
                        lambda: variogram_figure(rows, arrays, _posthoc_picks(rows, arrays))),
                       ("diagnostic_vs_measured.png",
                        lambda: predicted_vs_measured(posthoc_records(rows, arrays)))):
        fig = draw()
        if fig is not None:
            figstyle.save(fig, figdir / name)
            made.append(name)
    return made


def _drawn_conditions(cfg: MocapConfig) -> list[str]:
    """The conditions the over-time figure shows: the noisiest without outliers, and the
    first with outliers (each where the configuration has one)."""
    plain = [c for c in cfg.conditions if CONDITIONS[c][1] == 0]
    outl = [c for c in cfg.conditions if CONDITIONS[c][1] > 0]
    drawn = [max(plain, key=lambda c: CONDITIONS[c][0])] if plain else []
    return drawn + outl[:1]


#: The over-time figure's SSR curves: the paper's operator and the Grassmann one, raw feed.
OVER_TIME_REGS = ("ssr dot raw", "ssr grassmann raw")


@figstyle.styled
def _over_time(rows, arrays, best, cfg: MocapConfig):
    """Per sequence and drawn condition, at the best and at the under-smoothed lam: the
    deviation over time of the model alone and of SSR (dot and Grassmann, raw feed, k = 8)
    in its loop, seed 0; the tuned model beside the under-smoothed one for reference."""
    idx = _index(rows)
    panels = [(seq, cond) for seq in cfg.sequences for cond in _drawn_conditions(cfg)]
    fig, axes = figstyle.subplots(len(panels), 2, figsize=(11.0, 2.7 * len(panels) + 0.9),
                                  squeeze=False)

    def curve(ax, key, label, **style) -> None:
        r = idx.get(key)
        if r is not None and "deviations" in arrays.get(r["cell_id"], {}):
            dev = arrays[r["cell_id"]]["deviations"]
            ax.plot(np.arange(dev.size), dev, label=label, **style)

    colours = {"alone": "C0", OVER_TIME_REGS[0]: "C1", OVER_TIME_REGS[1]: "C2"}
    for row, (seq, cond) in zip(axes, panels, strict=True):
        lam_b = best[(seq, cond)]
        lam_u = under_smoothed(lam_b, cfg.lams)
        for ax, lam, role in ((row[0], lam_b, "best"), (row[1], lam_u, "under-smoothed")):
            curve(ax, ("tune", seq, cond, lam, "none", 1, 0), "the model alone at the "
                  "panel's lam", color=colours["alone"], lw=1.0)
            for reg in OVER_TIME_REGS:
                curve(ax, ("compare", seq, cond, lam, reg, CURVE_WINDOW, 0),
                      f"{reg}, k = {CURVE_WINDOW}, in its loop", color=colours[reg], lw=1.0)
            if role != "best":
                # Last, thin, dashed and on top: it may lie on an SSR curve (SSR on the
                # short memory can match the tuned model), and both must stay visible.
                curve(ax, ("tune", seq, cond, lam_b, "none", 1, 0),
                      "the tuned model (best lam), for reference", color="0.15", lw=0.8,
                      ls=(0, (3, 2)), zorder=3)
            ax.set_yscale("log")
            ax.set_xlabel("frame")
            ax.set_ylabel("dist_proj(read-out, truth)")
            ax.set_title(f"{seq}, {cond}: lam = {lam:g} ({role})")
    figstyle.figure_legend(fig, figstyle.lines_by_label(axes))
    return fig


@figstyle.styled
def _ratio_vs_lam(rows, best, cfg: MocapConfig):
    """Per sequence: the paper's SSR over the model alone at each lam, one line per condition."""
    if CURVE_REG not in cfg.regularizers or CURVE_WINDOW not in cfg.windows:
        return None
    idx = _index(rows)
    fig, axes = figstyle.subplots(1, len(cfg.sequences),
                                  figsize=(5.2 * len(cfg.sequences), 4.4), squeeze=False)
    for ax, seq in zip(axes[0], cfg.sequences, strict=True):
        for cond in cfg.conditions:
            xs, ys = [], []
            for lam in cfg.lams:
                pairs = [(idx.get(("tune", seq, cond, lam, CURVE_REG, CURVE_WINDOW, s)),
                          idx.get(("tune", seq, cond, lam, "none", 1, s)))
                         for s in range(cfg.seeds)]
                pairs = [(a, b) for a, b in pairs if a is not None and b is not None]
                if pairs:
                    xs.append(lam)
                    ys.append(paired_ratio([a["dev_mean"] for a, _ in pairs],
                                           [b["dev_mean"] for _, b in pairs]).value)
            (line,) = ax.plot(xs, ys, marker="o", label=cond)
            b = best[(seq, cond)]
            if b in xs:
                ax.plot([b], [ys[xs.index(b)]], marker="*", ms=13, ls="", color=line.get_color())
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_yscale("log")
        ax.set_xlabel("memory lam of the model")
        ax.set_ylabel(f"{CURVE_REG} (k = {CURVE_WINDOW}) / alone")
        ax.set_title(f"{seq} (star: the best lam)")
        figstyle.legend(ax)
    return fig
