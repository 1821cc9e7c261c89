"""The drift sweep declared as a study: its axes, configuration, plan, rows and report.

``experiments/drift_sweep.py`` runs :data:`DRIFT_SWEEP` through
:func:`studykit.protocol.main`; the sweep's modules: :mod:`sweep.vocab` (option
values), :mod:`sweep.cells` (one run, its row and the cell-id grammar),
:mod:`sweep.plan` (the configuration and its runs), and the report, which reads
only the result files: :mod:`sweep.table`, :mod:`sweep.claims`,
:mod:`sweep.law_claims`, :mod:`sweep.figures`, :mod:`sweep.law_figures`,
:mod:`sweep.report`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from studykit import cli
from studykit.cli import floats, ints, shown, strs
from studykit.protocol import Phase, Study
from sweep.cells import DRIFTS, run_cell
from sweep.plan import STUDIES, SweepConfig, build_cells, quick_config, validate
from sweep.schema import SWEEP
from sweep.vocab import AFFINITIES, COMBINES, FEEDS, LOOPS, REG_NAMES, SCENARIOS

__all__ = ["AXES", "DRIFT_SWEEP"]

#: The axis flags: (flag, type, help). Each maps to the SweepConfig field of the same name
#: (dashes as underscores); its default comes from SweepConfig, or quick_config with --quick.
AXES: tuple[cli.Axis, ...] = (
    ("--studies", strs, f"studies to run, from {shown(STUDIES)}"),
    ("--loops", strs, f"open loop and closed loops, from {shown(LOOPS)}"),
    ("--scenarios", strs,
     f"scenarios of the window study (static, smooth, segments); 'loop' and 'sparse' switch "
     f"on their studies; from {shown(SCENARIOS)}"),
    ("--main-scenarios", strs, "scenarios of the main study, from static, smooth, segments"),
    ("--drifts", strs, f"drift injectors of the main study, from {shown(DRIFTS)}"),
    ("--level", float,
     "drift level of the main, window, sparse, loop and long studies (the i.i.d. sigma per "
     "tangent coordinate, in radians; the other injectors are scaled from it)"),
    ("--levels", floats, "drift levels of the levels study"),
    ("--windows", ints, "SSR windows k (states, current included) of the window study"),
    ("--main-window", int, "SSR window of the main, levels, sparse and long studies"),
    ("--regularizers", strs, f"regularizer families, from {shown(REG_NAMES)}"),
    ("--alphas", floats, "FuseAlpha alphas of the main study"),
    ("--affinities", strs, f"SSR affinity kinds of the main study, from {shown(AFFINITIES)}"),
    ("--combines", strs, f"SSR combine modes of the main study, from {shown(COMBINES)}"),
    ("--feeds", strs, f"what the SSR window keeps in the main study, from {shown(FEEDS)}"),
    ("--seeds", int, "seeds per setting (a setting and a seed make one run)"),
    ("--seed", int,
     "the first seed: the runs use seeds SEED to SEED + seeds - 1, so another base (e.g. 100) "
     "draws an independent replication"),
    ("--T", int, "frames per sequence"),
    ("--n", int, "ambient dimension n of G(n, r)"),
    ("--r", int, "subspace dimension r of G(n, r)"),
    ("--speed", float, "speed of the moving trajectories, radians per frame"),
    ("--stride", int, "stride of the sparse study"),
    ("--sparse-T", int, "frames of the sparse sequence"),
    ("--loop-period", int, "frames per lap of the loop study"),
    ("--loop-window", int, "SSR window of the loop study"),
    ("--kstar-sigma", float, "noise level of the k* study"),
    ("--kstar-ratios", floats, "noise / speed ratios of the k* study"),
    ("--kstar-windows", ints, "windows scanned by the k* study"),
    ("--long-T", int, "frames of the long sequence"),
    ("--memory-T", int, "frames of a step-response run of the memory study"),
    ("--memory-step", float, "step of the truth in the memory study, radians"),
    ("--memory-seeds", int, "seeds per model of the memory study"),
    ("--phase-gammas", floats, "tracker memory parameters gamma of the phase study"),
    ("--phase-ratios", floats, "noise / speed ratios of the tracker phase map (sigma = --level)"),
    ("--phase-windows", ints, "SSR windows of the phase study (both feeds)"),
    ("--phase-levels", floats, "drift levels sigma of the attention models' phase map"),
    ("--phase-speeds", floats, "speeds of the attention models' phase map, rad per frame"),
    ("--phase-seeds", int, "seeds per setting of the phase study"),
    ("--diag-ratios", floats, "noise / speed ratios of the diagnostic study (sigma = --level)"),
    ("--diag-T", int, "frames of a diagnosed stream"),
    ("--diag-seeds", int, "seeds per setting of the diagnostic study"),
    ("--frontier-alphas", floats,
     "FuseAlpha alphas of the frontier study: the open loop's exponential memory 1 - alpha"),
    ("--frontier-gammas", floats, "tracker memory parameters gamma of the frontier study"),
    ("--frontier-temperatures", floats,
     "softmax temperatures of the attention models in the frontier study (their memory)"),
    ("--frontier-index", float,
     "tracking index of the frontier study's alpha-beta filter (its Kalman gains)"),
    ("--frontier-seeds", int, "seeds per setting of the frontier study (at most --seeds)"),
)



def _base(quick: bool, like: SweepConfig | None) -> SweepConfig:
    return quick_config() if quick else SweepConfig()


def _configure(args: argparse.Namespace, inputs: None) -> SweepConfig:
    """The configuration: --quick's or the default one, with every axis given applied."""
    given = cli.given_axes(args, AXES)
    return quick_config(**given) if args.quick else SweepConfig(**given)


def _cells(cfg: SweepConfig, inputs: None, rows: list[dict]) -> list:
    cells = build_cells(cfg)
    if not cells:
        raise ValueError("the configuration selects no run (check --studies and the axes)")
    return cells


def _report(cfg: SweepConfig, out: Path, figures: bool) -> Path:
    from sweep.report import write_report  # scipy (and matplotlib) are imported only here

    return write_report(cfg, out, figures=figures)


def _verdicts() -> str:
    from sweep.report import VERDICTS

    return VERDICTS


#: The drift sweep.
DRIFT_SWEEP = Study(
    prog="drift_sweep.py",
    script="experiments/drift_sweep.py",
    default_out="results/drift_sweep",
    # --quick's own folder, so a smoke run never replaces a full run's results.
    quick_out="results/drift_sweep_quick",
    description=(
        "Sweep drift scenarios, drift levels, windows and regularizers (none, FuseAlpha, "
        "SSR with each affinity and combine mode) in the open loop and in the toy "
        "recurrent models' closed loops; write results.csv, summary.md and figures. "
        "Studies and claims: docs/experiments.md."
    ),
    quick_help="smoke run (seconds): every study at tiny sizes, 2 seeds; axis flags given "
               "explicitly still apply",
    noun="sweep",
    axes=AXES,
    load=SweepConfig.from_json,
    base=_base,
    configure=_configure,
    validate=validate,
    phases=(Phase("run", _cells),),
    run_cell=run_cell,
    schema=SWEEP,
    report=_report,
    verdicts=_verdicts,
)
