"""The drift sweep: where SSR cuts the projection-metric deviation, and where it hurts.

Run ``python experiments/drift_sweep.py`` (the default sweep, about a minute
on two cores) or ``--quick`` (a smoke run of a few seconds).
Results go to ``results/drift_sweep/`` (``results/drift_sweep_quick/`` with
``--quick``; ``--out``): ``results.csv`` (one row per run: a setting and a
seed), ``arrays.npz`` (the curves and weight rows the figures draw),
``config.json``, ``summary.md`` (tables and the verdict on each claim) and
``figures/*.png``. ``--report-only`` remakes ``summary.md`` and the figures
from a finished folder alone. What each study and figure shows:
``docs/experiments.md``.

The command line (flags, the output folder and its lock, the worker pool,
Ctrl-C, progress) is :mod:`study_cli`'s, shared with the other studies. The
sweep's modules: :mod:`sweep_vocab` (option values), :mod:`sweep_cells` (one
run), :mod:`sweep_plan` (the configuration and its runs), :mod:`sweep_io` (the
result files), and the report, which reads only those files:
:mod:`sweep_stats`, :mod:`sweep_claims`, :mod:`sweep_figures`,
:mod:`sweep_report`.

Exit codes: 0 done; 2 a usage error or a refused ``--out`` (one line on
stderr, nothing done); 130 interrupted (Ctrl-C: the whole rows are kept, and a
line gives the command that continues the run).
"""

from __future__ import annotations

import shlex
import time
from pathlib import Path

import study_cli
import study_run
import sweep_io
from study_cli import floats, ints, shown, strs
from sweep_cells import DRIFTS, run_cell
from sweep_plan import STUDIES, SweepConfig, build_cells, quick_config, validate
from sweep_vocab import AFFINITIES, COMBINES, FEEDS, LOOPS, REG_NAMES, SCENARIOS

PROG = "drift_sweep.py"
SCRIPT = "experiments/drift_sweep.py"
DEFAULT_OUT = "results/drift_sweep"
#: --quick's own folder, so a smoke run never replaces a full run's results.
QUICK_OUT = "results/drift_sweep_quick"


#: The axis flags: (flag, type, help). Each maps to the SweepConfig field of the same name
#: (dashes as underscores); its default comes from SweepConfig, or quick_config with --quick.
AXES: tuple[study_cli.Axis, ...] = (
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
)


def parser() -> study_cli.StudyParser:
    p = study_cli.StudyParser(
        prog=PROG,
        description=(
            "Sweep drift scenarios, drift levels, windows and regularizers (none, FuseAlpha, "
            "SSR with each affinity and combine mode) in the open loop and in the toy "
            "recurrent models' closed loops; write results.csv, summary.md and figures. "
            "Studies and claims: docs/experiments.md. " + study_cli.EXIT_CODES
        ),
    )
    study_cli.add_run_flags(p, default_out=DEFAULT_OUT, quick_out=QUICK_OUT,
                            quick="smoke run (seconds): every study at tiny sizes, 2 seeds; "
                                  "axis flags given explicitly still apply")
    study_cli.add_axes(p, AXES, SweepConfig(), quick_config())
    return p


def default_out(quick: bool) -> str:
    """The output folder when --out is not given: --quick has its own."""
    return QUICK_OUT if quick else DEFAULT_OUT


def config_from_args(args) -> SweepConfig:
    """The configuration: --quick's or the default one, with every axis given applied."""
    given = study_cli.given_axes(args, AXES)
    return quick_config(**given) if args.quick else SweepConfig(**given)


def resume_command(cfg: SweepConfig, out: Path) -> str:
    """The command line that resumes a run of ``cfg`` in ``out`` (the axes that differ)."""
    base = quick_config() if cfg.quick else SweepConfig()
    words = ["python", SCRIPT, "--out", str(out), "--resume"]
    if cfg.quick:
        words.append("--quick")
    return shlex.join(words + study_cli.axis_words(cfg, base, AXES))


def run_sweep(cfg: SweepConfig, out: Path, *, jobs: int = 1, resume: bool = False,
              overwrite: bool = False, quiet: bool = False, figures: bool = True) -> Path:
    """Run (or resume) the sweep of ``cfg`` into ``out``; returns the summary path.

    Raises
    ------
    study_cli.UsageError
        Before any work: a bad configuration or ``jobs``, or an ``out`` that is
        refused (:func:`study_cli.check_folder`) or in use by another run.
    study_cli.Interrupted
        On Ctrl-C, once the workers are stopped; every whole row is kept, and
        the message holds the command that continues the run.
    """
    folder = dict(load=SweepConfig.from_json, resume=resume, overwrite=overwrite)
    with study_cli.usage_errors():
        validate(cfg)
        n_jobs = study_run.jobs_count(jobs)
        cells = build_cells(cfg)
        if not cells:
            raise ValueError("the configuration selects no run (check --studies and the axes)")
        study_run.check_folder(out, cfg, **folder)  # early, so a refusal creates nothing
    resume_cmd = resume_command(cfg, out)
    with study_cli.FolderLock(out):
        done = study_run.open_run(out, cfg, schema=sweep_io.SWEEP, **folder)
        study_run.run_cells(run_cell, cells, out, done, schema=sweep_io.SWEEP, jobs=n_jobs,
                            quiet=quiet, prog=PROG, resume_cmd=resume_cmd)
        return study_run.finish(out, cells, schema=sweep_io.SWEEP, resume_cmd=resume_cmd,
                                report=lambda: _report(cfg, out, figures))


def report_only(out: Path, *, figures: bool = True) -> Path:
    """Remake the summary (and figures) of the finished run in ``out``; returns its path.

    Reads only ``out``: its ``config.json``, ``results.csv`` and ``arrays.npz``.

    Raises
    ------
    study_cli.UsageError
        ``out`` has no configuration, or lacks rows or arrays of it (the
        message says what, and the command that finishes the run); nothing is
        written then. Also if another run holds ``out``.
    """
    with study_run.finished_run(out, load=SweepConfig.from_json, validate=validate,
                                study="sweep", script=SCRIPT) as cfg:
        study_run.require_finished(out, lambda: build_cells(cfg), schema=sweep_io.SWEEP,
                                   finish_cmd=resume_command(cfg, out))
        return _report(cfg, out, figures)


def _report(cfg: SweepConfig, out: Path, figures: bool) -> Path:
    from sweep_report import write_report  # scipy (and matplotlib) are imported only here

    return write_report(cfg, out, figures=figures)


def main(argv: list[str] | None = None) -> int:
    """The command line; returns the exit code (0, 2 or 130: see the module's docstring)."""
    return study_cli.run_main(PROG, lambda: _main(argv))


def _main(argv: list[str] | None) -> int:
    t0 = time.perf_counter()
    args = parser().parse_args(argv)
    with study_cli.usage_errors():
        out = study_cli.check_out(args.out if args.out is not None else default_out(args.quick))
        if args.report_only:
            study_cli.refuse_run_flags(args, AXES)
        else:
            cfg = config_from_args(args)
    if args.report_only:
        summary = report_only(out, figures=not args.no_figures)
    else:
        summary = run_sweep(cfg, out, jobs=args.jobs, resume=args.resume,
                            overwrite=args.overwrite, quiet=args.quiet,
                            figures=not args.no_figures)
    if not args.quiet:
        print("\n".join(terminal_summary(summary)))
    print(f"{time.perf_counter() - t0:.0f} s; results in {out}/")
    return 0


def terminal_summary(summary: Path) -> list[str]:
    """What the terminal shows of a finished run: one line per claim and the summary's path."""
    from sweep_report import VERDICTS

    return study_run.terminal_summary(summary, VERDICTS)


if __name__ == "__main__":
    raise SystemExit(main())
