"""The real-motion study: SSR on a streaming factorization of CMU-mocap NRSfM sequences.

Run ``python experiments/mocap_study.py --data PATH [PATH ...]`` (the
sequences: ``.mat`` files of the Akhter et al. benchmark, or folders of them)
or ``--quick`` (a smoke run of seconds). Without ``--data`` the study reads the
folder named by the environment variable ``GRASSMANN_SSR_NRSFM``, else a
``shared/data/nrsfm`` folder beside the repository when there is one; with
none of these it stops with a one-line message. The model, the data and what
the rows mean: ``docs/real_motion.md``.

Two phases (:mod:`mocap_cells`): ``tune`` runs the model alone over the grid of
memories ``lam`` (and the paper's SSR at each), which picks the best ``lam``
per sequence and condition; ``compare`` runs every regularizer at that best
``lam`` and at an under-smoothed one. Results go to ``results/mocap_study/``
(``results/mocap_study_quick/`` with ``--quick``; ``--out``), as the drift
sweep writes them: ``results.csv``, ``arrays.npz``, ``config.json`` (which
records each file's sha256: a resume on other data is refused),
``summary.md`` and ``figures/``; ``--report-only`` remakes the last two from
the folder alone. The command line is :mod:`study_cli`'s; exit codes 0 done,
2 usage error or refused ``--out`` (nothing done), 130 interrupted (whole rows
kept; the line says how to continue).
"""

from __future__ import annotations

import dataclasses
import os
import shlex
import time
from pathlib import Path

import mocap_cells
import study_cli
import study_run
import sweep_io
from grassmann_ssr import mocap
from mocap_cells import CONDITIONS, REGULARIZERS, SCHEMA, MocapCell, MocapConfig
from study_cli import UsageError, floats, ints, shown, strs

PROG = "mocap_study.py"
SCRIPT = "experiments/mocap_study.py"
DEFAULT_OUT = "results/mocap_study"
QUICK_OUT = "results/mocap_study_quick"
#: The environment variable that names the default data folder.
DATA_ENV = "GRASSMANN_SSR_NRSFM"
#: Where the default data lie when the variable is not set: beside the repository.
SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "nrsfm"


#: The axis flags: (flag, type, help); each maps to the MocapConfig field of its name.
AXES: tuple[study_cli.Axis, ...] = (
    ("--conditions", strs,
     f"conditions of each sequence (noise relative to the views' RMS, outlier frames), "
     f"from {shown(tuple(CONDITIONS))}"),
    ("--lams", floats, "memories lam of the model (the tune grid), in (0, 1)"),
    ("--windows", ints, "SSR windows k of the compare phase"),
    ("--regularizers", strs, "regularizers of the compare phase, from "
     + shown(tuple(r for r in REGULARIZERS if r != "none"))),
    ("--seeds", int, "seeds per noisy condition (a clean sequence has one run)"),
    ("--burn", int, "burn-in: frames left out of the averages"),
    ("--frames", int, "the first FRAMES frames of each sequence only (0: all)"),
)


def parser() -> study_cli.StudyParser:
    p = study_cli.StudyParser(
        prog=PROG,
        description=(
            "Stream real motion (NRSfM mocap sequences) through a factorization with "
            "exponential forgetting, tune its memory, and compare SSR (dot and Grassmann, "
            "both feeds) and FuseAlpha against the tuned model; write results.csv, summary.md "
            "and figures. Model and results: docs/real_motion.md. " + study_cli.EXIT_CODES
        ),
    )
    p.add_argument("--data", nargs="+", default=None, metavar="PATH",
                   help=f".mat files of the benchmark, or folders of them (default: the "
                        f"folder in ${DATA_ENV}, else {SHARED_DATA} when it exists)")
    study_cli.add_run_flags(p, default_out=DEFAULT_OUT, quick_out=QUICK_OUT,
                            quick="smoke run (seconds): the first 120 frames, two lams, one "
                                  "seed; axis flags given explicitly still apply",
                            report_only_refuses="--data, axis flag")
    study_cli.add_axes(p, AXES, MocapConfig((), ()), mocap_cells.quick_config((), ()))
    return p


def default_data() -> Path | None:
    """The data folder used without ``--data``: ``$GRASSMANN_SSR_NRSFM``, else the shared one."""
    env = os.environ.get(DATA_ENV)
    if env:
        return Path(env)
    return SHARED_DATA if SHARED_DATA.is_dir() else None


def data_files(given: list[str] | None) -> list[Path]:
    """The sequence files: each ``--data`` path, a folder giving its ``*.mat`` in name order.

    Raises
    ------
    UsageError
        No ``--data`` and no default folder; a path that does not exist; a
        folder without ``.mat`` files; two files of the same name (the
        sequence's name is its file's stem).
    """
    if given is None:
        folder = default_data()
        if folder is None:
            raise UsageError(
                f"--data: no sequences given, and no default folder (set ${DATA_ENV} or pass "
                f"--data PATH ..., .mat files of the Akhter et al. NRSfM benchmark)")
        given, flag = [str(folder)], f"${DATA_ENV}" if os.environ.get(DATA_ENV) else "--data"
    else:
        flag = "--data"
    files: list[Path] = []
    for text in given:
        path = Path(text)
        if path.is_dir():
            found = sorted(path.glob("*.mat"))
            if not found:
                raise UsageError(f"{flag}: {path} holds no .mat file")
            files += found
        elif path.is_file():
            files.append(path)
        else:
            raise UsageError(f"{flag}: {path} does not exist")
    stems = [f.stem for f in files]
    twice = sorted({s for s in stems if stems.count(s) > 1})
    if twice:
        raise UsageError(f"{flag}: two files of the same sequence name {twice[0]!r} (a "
                         f"sequence is named by its file's stem)")
    return files


def _check_data(files: list[Path]) -> list[tuple[str, int]]:
    """Load every file once (so a bad one stops the study before any work): each one's
    sha256 and frame count."""
    found = []
    for f in files:
        try:
            fr = mocap.load_akhter(f)
        except (mocap.MocapDataError, FileNotFoundError) as exc:
            raise UsageError(f"--data: {exc}") from None
        found.append((fr.params["sha256"], int(fr.params["F"])))
    return found


def config_from_args(args, files: list[Path]) -> MocapConfig:
    """The configuration: the data's names and digests, --quick's or the default axes, and
    every axis flag given.

    Raises
    ------
    ValueError
        A bad axis (the message names its flag).
    UsageError
        A file that does not load, or one too short for the burn-in.
    """
    data = _check_data(files)
    names, digests = tuple(f.stem for f in files), tuple(d for d, _ in data)
    given = study_cli.given_axes(args, AXES)
    base = mocap_cells.quick_config(names, digests) if args.quick else MocapConfig(names,
                                                                                   digests)
    cfg = dataclasses.replace(base, **given)
    mocap_cells.validate(cfg)  # the axes' own errors first: they name their flag
    least = cfg.burn + mocap_cells.MIN_TAIL
    for f, (_, F) in zip(files, data, strict=True):
        if min(F, cfg.frames or F) < least:
            raise UsageError(f"--data: {f} has {F} frames; the study needs at least "
                             f"--burn + {mocap_cells.MIN_TAIL} = {least}")
    return cfg


def resume_command(cfg: MocapConfig, out: Path, files: list[Path]) -> str:
    """The command line that resumes a run of ``cfg`` on ``files`` in ``out``."""
    base = (mocap_cells.quick_config(cfg.sequences, cfg.digests) if cfg.quick
            else MocapConfig(cfg.sequences, cfg.digests))
    words = ["python", SCRIPT, "--data", *map(str, files), "--out", str(out), "--resume"]
    if cfg.quick:
        words.append("--quick")
    return shlex.join(words + study_cli.axis_words(cfg, base, AXES))


def _tune_rows(out: Path) -> list[dict]:
    """The whole rows of the tune phase in ``out`` (a partial last line is not a row)."""
    return [r for r in sweep_io.read_rows(out / sweep_io.RESULTS, SCHEMA) if r["phase"] == "tune"]


def run_study(cfg: MocapConfig, files: list[Path], out: Path, *, jobs: int = 1,
              resume: bool = False, overwrite: bool = False, quiet: bool = False,
              figures: bool = True) -> Path:
    """Run (or resume) the study of ``cfg`` on ``files`` into ``out``; the summary's path.

    Raises
    ------
    study_cli.UsageError
        Before any work: a bad configuration or ``jobs``, or a refused ``out``.
    study_cli.Interrupted
        On Ctrl-C; every whole row is kept and the message says how to continue.
    """
    folder = dict(load=MocapConfig.from_json, resume=resume, overwrite=overwrite)
    with study_cli.usage_errors():
        mocap_cells.validate(cfg)
        n_jobs = study_run.jobs_count(jobs)
        study_run.check_folder(out, cfg, **folder)
    paths = [str(f) for f in files]
    resume_cmd = resume_command(cfg, out, files)
    with study_cli.FolderLock(out):
        done = study_run.open_run(out, cfg, schema=SCHEMA, **folder)
        phases = dict(schema=SCHEMA, jobs=n_jobs, quiet=quiet, prog=PROG, resume_cmd=resume_cmd)
        tune = mocap_cells.tune_cells(cfg, paths)
        study_run.run_cells(mocap_cells.run_cell, tune, out, done, unit="tune run", **phases)
        # The second phase's plan depends on the first one's rows: the best lam of each
        # sequence and condition.
        compare = mocap_cells.compare_cells(cfg, paths, mocap_cells.best_lams(_tune_rows(out)))
        study_run.run_cells(mocap_cells.run_cell, compare, out, done, unit="compare run",
                            **phases)
        return study_run.finish(out, tune + compare, schema=SCHEMA, resume_cmd=resume_cmd,
                                report=lambda: _report(cfg, out, figures))


def report_only(out: Path, *, figures: bool = True) -> Path:
    """Remake the summary (and figures) of the finished run in ``out`` from its files."""
    with study_run.finished_run(out, load=MocapConfig.from_json, validate=mocap_cells.validate,
                                study="study", script=SCRIPT) as cfg:
        paths = [""] * len(cfg.sequences)  # the report reads no data

        def plan() -> list[MocapCell]:
            # The tune rows first: they decide which compare runs the plan holds.
            tune = mocap_cells.tune_cells(cfg, paths)
            rows = _tune_rows(out) if (out / sweep_io.RESULTS).is_file() else []
            missing = len({c.cell_id for c in tune} - {r["cell_id"] for r in rows})
            if missing:
                raise sweep_io.IncompleteError(f"{out} lacks {missing} rows of the tune phase")
            return tune + mocap_cells.compare_cells(cfg, paths, mocap_cells.best_lams(rows))

        study_run.require_finished(
            out, plan, schema=SCHEMA,
            finish_cmd=f"python {SCRIPT} --out {shlex.quote(str(out))} --resume (with its --data)")
        return _report(cfg, out, figures)


def _report(cfg: MocapConfig, out: Path, figures: bool) -> Path:
    from mocap_report import write_report  # scipy and matplotlib only here

    return write_report(cfg, out, figures=figures)


def terminal_summary(summary: Path) -> list[str]:
    """The verdict lines of a finished run's summary, and its path."""
    from mocap_report import VERDICTS

    return study_run.terminal_summary(summary, VERDICTS)


def main(argv: list[str] | None = None) -> int:
    """The command line; returns the exit code (0, 2 or 130)."""
    return study_cli.run_main(PROG, lambda: _main(argv))


def _main(argv: list[str] | None) -> int:
    t0 = time.perf_counter()
    args = parser().parse_args(argv)
    with study_cli.usage_errors():
        out = study_cli.check_out(args.out if args.out is not None else
                                  (QUICK_OUT if args.quick else DEFAULT_OUT))
        if args.report_only:
            study_cli.refuse_run_flags(args, AXES, [("--data", args.data is not None)])
        else:
            files = data_files(args.data)
            cfg = config_from_args(args, files)
    if args.report_only:
        summary = report_only(out, figures=not args.no_figures)
    else:
        summary = run_study(cfg, files, out, jobs=args.jobs, resume=args.resume,
                            overwrite=args.overwrite, quiet=args.quiet,
                            figures=not args.no_figures)
    if not args.quiet:
        print("\n".join(terminal_summary(summary)))
    print(f"{time.perf_counter() - t0:.0f} s; results in {out}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
