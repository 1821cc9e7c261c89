"""``summary.md`` and the figures of the drift sweep, from a results folder alone.

:func:`write_report` reads ``results.csv`` and ``arrays.npz`` of a folder and
writes ``summary.md`` (the claims of :mod:`sweep.claims`, the main study's
table, the k* table) and, through :mod:`sweep.figures`, the figures. It runs
no cell: the report is a pure function of the folder and its configuration,
so ``drift_sweep.py --report-only`` remakes the same bytes as the full run.
The statistics are those of :mod:`studykit.stats` and :mod:`sweep.table`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

from grassmann_ssr.frontier import kalman_gains
from studykit import executor, store
from studykit.store import md_table
from sweep.cell_id import group_key
from sweep.claims import Claim, claim1, claim2, claim3, claim4, claim5, claim6, kstar_data
from sweep.frontier_claims import claim9, claim10, frontier_data, losses
from sweep.law_claims import claim7, claim8, diagnostic_data, memories, phase_data
from sweep.schema import SWEEP
from sweep.table import Table

if TYPE_CHECKING:
    from sweep.plan import SweepConfig

__all__ = ["VERDICTS", "compact_verdict", "main_table", "verdict_lines", "write_report"]

#: The heading of summary.md's one-line-per-claim section (what the terminal prints).
VERDICTS = "Verdicts"
#: The most characters a line of that section may have.
LINE_MAX = 99


def _f(x: float, digits: int = 4) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.{digits}g}"


def main_table(tab: Table) -> str:
    """The main study as a Markdown table: one line per setting, means over seeds."""
    body = []
    for key in tab.select(study="main"):
        r0 = tab.first(key)
        ratio = tab.ratio(key) if r0["reg_name"] != "none" else None
        body.append([
            r0["loop"], r0["scenario"], r0["drift"], r0["regularizer"],
            _f(tab.mean(key, "dev_mean")), _f(tab.mean(key, "dev_median")),
            _f(tab.mean(key, "dev_final")), "1 (baseline)" if ratio is None else ratio.fmt(),
            _f(tab.mean(key, "recon_mean")), _f(tab.mean(key, "eff_window"), 3),
            _f(tab.mean(key, "dist_uniform"), 3), _f(tab.mean(key, "dist_identity"), 3),
            _f(tab.mean(key, "lag"), 3),
        ])
    header = ["loop", "scenario", "drift", "regularizer", "mean dev", "median dev",
              "final dev", "ratio to none [95% CI]", "recon err", "eff. window",
              "dist. uniform", "dist. identity", "lag (frames)"]
    return md_table(header, body)


def compact_verdict(claim: Claim) -> str:
    """A claim's verdict in a few words: ``holds (6/6)``, ``partly (13/15)``, ``invalid (1/24)``.

    Sums the settings of every tally of the claim (``claim.tallies``: a claim
    judged per variant has one per variant); a claim with no tally of any
    setting keeps the first words of its verdict (``holds``, ``does not
    hold``, ``not measured``).

    Examples
    --------
    >>> from studykit.stats import tally
    >>> a, b = tally(["holds"] * 4 + ["does not hold"] * 2), tally(["holds"] * 6)
    >>> compact_verdict(Claim(1, "text", f"a: {a}; b: {b}", "", tallies=(a, b)))
    'partly (10/12)'
    >>> compact_verdict(Claim(6, "text", "holds (exponent within 0.1, every k* within 15 %)",
    ...                       ""))
    'holds'
    """
    held = sum(t.held for t in claim.tallies)
    total = sum(t.total for t in claim.tallies)
    bad = sum(t.invalid for t in claim.tallies)
    if not total:
        return claim.verdict.split(" (")[0].split(";")[0]
    if bad:
        return f"invalid ({bad}/{total})"
    word = "holds" if held == total else "does not hold" if held == 0 else "partly"
    return f"{word} ({held}/{total})"


def verdict_lines(claims: list[Claim]) -> list[str]:
    """One line per claim, under 100 characters: number, compact verdict, key numbers."""
    lines = [f"{'claim':5}  {'verdict':20}  key: ratio to none [95% CI], unless said"]
    for c in claims:
        line = f"{c.number:5d}  {compact_verdict(c):20}  {c.key}".rstrip()
        # A long key is cut, not wrapped: the whole evidence is in the claims table.
        lines.append(line if len(line) <= LINE_MAX else line[: LINE_MAX - 3] + "...")
    return lines


def write_report(cfg: SweepConfig, out: Path, figures: bool = True) -> Path:
    """Write ``out/summary.md`` (and the figures) from the folder's results; its path.

    ``out`` must hold a finished run of ``cfg`` (``store.check_finished``):
    ``results.csv`` in the canonical cell order and ``arrays.npz``.
    """
    rows = store.read_rows(out / store.RESULTS, SWEEP)
    arrays = store.read_arrays(out)
    tab = Table(rows)
    c5, mats = claim5(tab, arrays, cfg.loop_period)
    kdata = kstar_data(tab, cfg)
    mem = memories(tab, arrays)
    points = phase_data(tab, mem)
    ddata = diagnostic_data(tab, arrays)
    fdata = frontier_data(tab, arrays)
    claims = [claim1(tab), claim2(tab), claim3(tab), claim4(tab), c5, claim6(kdata),
              claim7(points), claim8(ddata), claim9(fdata),
              claim10(fdata, cfg.frontier_index, losses(tab, cfg.main_window))]
    made: list[str] = []
    if figures:
        from sweep.figures import write_figures  # matplotlib is imported only here
        from sweep.law_figures import write_law_figures

        figdir = out / "figures"  # made by figstyle.write_all, in either process
        # Independent groups of figures, drawn at once (matplotlib is the report's
        # largest cost): the same files as one after the other.
        from sweep.frontier_figures import write_frontier_figures

        gains = kalman_gains(cfg.frontier_index)
        first, second, third = executor.run_forked([
            lambda: write_figures(tab, cfg, arrays, mats, kdata, figdir),
            lambda: write_law_figures(cfg, mem, points, ddata, figdir),
            lambda: write_frontier_figures(fdata, gains, figdir)])
        made = first + second + third

    parts = [
        "# Drift sweep summary",
        "",
        f"{len(rows)} runs ({len({group_key(r['cell_id']) for r in rows})} settings x "
        f"{cfg.seeds} seeds, {cfg.seed} to {cfg.seed + cfg.seeds - 1}), G({cfg.n}, {cfg.r}), "
        f"T = {cfg.T}."
        + (" Quick smoke configuration: numbers are not meaningful." if cfg.quick else ""),
        "Ratios are paired geometric means over seeds of dev_mean / dev_mean(none), with 95% "
        "Student-t intervals; see docs/experiments.md.",
        "",
        f"## {VERDICTS}",
        "",
        "```",
        *verdict_lines(claims),
        "```",
        "",
        "## Claims",
        "",
        md_table(["#", "claim", "verdict in this run", "evidence"],
                  [[str(c.number), c.text, c.verdict, c.evidence] for c in claims]),
        "",
        f"## Main study (k = {cfg.main_window})",
        "",
        main_table(tab),
        "",
    ]
    if kdata:
        parts += ["## Optimal window (claim 6)", "",
                  md_table(["sigma / v", "speed v", "measured k*", "predicted k*",
                             "minimum at grid edge"],
                            [[f"{d['ratio']:g}", f"{d['speed']:.4g}", f"{d['k_measured']:.3g}",
                              f"{d['k_predicted']:.3g}", str(d["edge"])] for d in kdata]), ""]
    parts += law_tables(mem, points, ddata)
    parts += frontier_tables(fdata)
    return store.write_summary(out, parts, made)


def frontier_tables(fdata: list) -> list[str]:
    """The section of summary.md behind claims 9 and 10 (empty when not run)."""
    from sweep.frontier_claims import paired

    if not fdata:
        return []
    parts = ["## The frontier: every regularizer against the best-tuned memory (claims 9, 10)",
             ""]
    body = []
    for fl in fdata:
        for p in [*fl.memory, *fl.others]:
            ratio = paired(p, fl.best)
            body.append([fl.loop, p.kind, p.label, f"{p.lag:.3g}", f"{p.msd:.4g}",
                         f"{p.msd / fl.speed**2:.4g}", ratio.fmt(),
                         "yes" if p.convex else "no"])
    parts += [md_table(["loop", "kind", "setting", "lag (frames)", "MSD (tail)", "MSD / v^2",
                        "MSD ratio to the best-tuned memory [95% CI]", "convex weights"],
                       body), ""]
    return parts


def law_tables(mem: dict, points: list, ddata: list[dict]) -> list[str]:
    """The sections of summary.md behind claims 7 and 8 (empty when not run)."""
    parts: list[str] = []
    if mem:
        parts += ["## Memory of the closed-loop models (claims 7 and 8)", "",
                  md_table(["model", "gamma", "memory beta (lag-matched)", "lag (frames)"],
                            [[loop, "default" if g is None else f"{g:g}",
                              f"{m['memory']:.4f}", f"{m['memory'] / (1 - m['memory']):.3g}"]
                             for (loop, g), m in mem.items()]), ""]
    if points:
        parts += ["## SSR inside the loops against the feedback law (claim 7)", "",
                  md_table(["study", "loop", "gamma", "sigma", "v", "feed", "k", "beta",
                             "measured MSD ratio [95% CI]", "predicted", "error",
                             "in regime"],
                            [[p.study, p.loop, "" if p.gamma is None else f"{p.gamma:g}",
                              f"{p.sigma:g}", f"{p.speed:g}", p.feed, str(p.window),
                              f"{p.memory:.3f}", p.measured.fmt(), f"{p.predicted:.3g}",
                              f"{p.measured.value / p.predicted - 1:+.1%}",
                              "yes" if p.regime else f"no ({p.why_not})"] for p in points]),
                  ""]
    if ddata:
        parts += ["## The stream diagnostic against SSR post hoc (claim 8)", "",
                  md_table(["loop", "sigma / v", "seed", "feed", "identifiable",
                             "v (true)", "sigma (true)", "beta", "alpha", "k* predicted",
                             "k* measured", "ratio predicted", "ratio measured"],
                            [[d["loop"], f"{d['ratio_sv']:g}", str(int(d["seed"])), d["feed"],
                              "yes" if d["identifiable"] else "no",
                              f"{d['speed']:.3g} ({d['true_speed']:.3g})",
                              f"{d['sigma']:.3g} ({d['true_sigma']:.3g})",
                              f"{d['memory']:.3f}", f"{d['exponent']:.2f}",
                              _f(d["k_predicted"], 3),
                              _f(d["k_measured"], 3) + (" (edge)" if d["edge"] else ""),
                              _f(d["ratio_predicted"], 3), _f(d["ratio_measured"], 3)]
                             for d in ddata]), ""]
    return parts
