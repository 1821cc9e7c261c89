"""The command line of a study script: flags, output folder, lock, worker pool, progress.

A *study* is a script that runs many independent *runs* (one row of results
each) into an output folder, and writes its report from that folder alone. The
drift sweep (``experiments/drift_sweep.py``) is one; the next study reuses these
pieces and supplies its own configuration, runs, row function and report:

:class:`StudyParser`, :func:`strs`, :func:`ints`, :func:`floats`
    argparse with one-line usage errors (``prog: error: --flag: reason``, exit
    2) instead of the usage dump, and comma-separated lists in which an empty
    item is an error.
:func:`check_out`
    Validate an ``--out`` path before any work: not empty, not a file, and a
    folder can be made and written there.
:func:`check_folder`, :func:`clear_outputs`
    Refuse a non-empty folder that holds another configuration (or no
    configuration at all) unless ``--resume`` with the same configuration or an
    explicit ``--overwrite``; remove a study's own outputs before a fresh start,
    so a folder never mixes two runs.
:class:`FolderLock`
    One run per folder at a time (a POSIX record lock, released by the kernel
    when the process dies, however it dies).
:func:`run_pool`
    The rows, computed in worker processes and consumed (written) in the
    parent; Ctrl-C stops the workers and keeps every whole row.
:class:`Progress`
    A bar on a terminal, a plain line every 10 % otherwise, nothing with
    ``--quiet``.
:func:`run_main`
    The exit codes: 0 done, 2 usage error or refused folder (before any work),
    130 interrupted (the line says how to continue).

A study's ``main`` then reads (see ``drift_sweep.py`` for the whole of it; the
run in its folder, resume and ``--report-only`` included, is ``study_run``)::

    def main(argv=None) -> int:
        return study_cli.run_main("my_study.py", lambda: _main(argv))

    def _main(argv) -> int:
        args = parser().parse_args(argv)               # UsageError: exit 2
        with study_cli.usage_errors():                 # ValueError: exit 2
            out = study_cli.check_out(args.out)
            cfg, cells = my_config(args), my_cells(args)
            study_run.check_folder(out, cfg, load=MyConfig.from_json, resume=args.resume,
                                   overwrite=args.overwrite)
        with study_cli.FolderLock(out):
            done = study_run.open_run(out, cfg, ...)   # check again, start or resume
            study_run.run_cells(run_one, cells, out, done, ...)   # Ctrl-C: exit 130
            study_run.finish(out, cells, ..., report=lambda: my_report(out))
        return 0
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import multiprocessing
import os
import shutil
import signal
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TextIO, TypeVar

from threadpoolctl import threadpool_limits

from sweep_io import CONFIG

__all__ = [
    "LOCK_NAME",
    "Axis",
    "FolderLock",
    "Interrupted",
    "Progress",
    "StudyParser",
    "UsageError",
    "add_axes",
    "add_run_flags",
    "axis_words",
    "check_folder",
    "check_out",
    "clear_outputs",
    "comma_list",
    "config_from_json",
    "field_of",
    "floats",
    "given_axes",
    "ints",
    "refuse_run_flags",
    "run_forked",
    "run_main",
    "run_pool",
    "shown",
    "strs",
    "usage_errors",
]

T = TypeVar("T")
R = TypeVar("R")

#: The lock file a run holds in its output folder (removed when the run ends).
LOCK_NAME = ".lock"


#: The last sentence of a study script's description: what its exit codes mean.
EXIT_CODES = ("Exit codes: 0 done, 2 usage error or refused --out, 130 interrupted (the whole "
              "rows are kept; --resume continues).")


class UsageError(ValueError):
    """Bad input, found before any work: :func:`run_main` prints it as one line, exit 2."""


class Interrupted(Exception):
    """A run stopped by Ctrl-C, its whole rows kept; the message says how to continue."""

    def __init__(self, done: int, total: int, resume: str, unit: str = "run"):
        self.done, self.total, self.resume = done, total, resume
        super().__init__(f"interrupted after {done} of {total} {unit}s; continue with: {resume}")


@contextmanager
def usage_errors() -> Iterator[None]:
    """Turn a ``ValueError`` raised inside the block into a :class:`UsageError`.

    For a study's validation phase: a configuration's checks raise
    ``ValueError``, and nothing has been written yet when they do. Outside
    such a block a ``ValueError`` is a bug and keeps its traceback.
    """
    try:
        yield
    except UsageError:
        raise
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def run_main(prog: str, body: Callable[[], int]) -> int:
    """Run a study's ``body`` and map its ends to exit codes and one-line messages.

    0 (or what ``body`` returns); 2 for a :class:`UsageError`
    (``prog: error: message`` on stderr); 130 for :class:`Interrupted` (its
    message: how far the run got and the command that continues it) or any
    other Ctrl-C (``prog: interrupted``).
    """
    try:
        return body()
    except UsageError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except Interrupted as exc:
        print(exc, file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130


# --------------------------------------------------------------------------- flags


class StudyParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line naming the flag: a :class:`UsageError`.

    argparse prints the usage and ``prog: error: argument --flag: reason``; a
    study prints ``prog: error: --flag: reason`` alone, as for every other bad
    input (:func:`run_main`), and ``--help`` still lists the flags.
    """

    def error(self, message: str):  # type: ignore[override]
        raise UsageError(message.removeprefix("argument "))


def comma_list(kind: Callable[[str], T], word: str) -> Callable[[str], tuple[T, ...]]:
    """An argparse ``type`` for a comma-separated list of ``kind`` values.

    ``""`` gives ``()`` (the study's own check says that an axis needs a
    value); an empty item, as in ``"2,,4"`` or ``"2,4,"``, is an error rather
    than silently dropped; spaces around an item are allowed.

    Examples
    --------
    >>> ints("2, 4,8")
    (2, 4, 8)
    >>> ints("2,,4")
    Traceback (most recent call last):
    ...
    argparse.ArgumentTypeError: expected comma-separated integers, got an empty item in '2,,4'
    """

    def parse(text: str) -> tuple[T, ...]:
        if not text.strip():
            return ()
        items = [s.strip() for s in text.split(",")]
        if not all(items):
            raise argparse.ArgumentTypeError(
                f"expected comma-separated {word}, got an empty item in {text!r}")
        try:
            return tuple(kind(s) for s in items)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected comma-separated {word}, got {text!r}") from None

    parse.__name__ = f"comma-separated {word}"  # argparse's fallback message names the type
    return parse


strs = comma_list(str, "names")
ints = comma_list(int, "integers")
floats = comma_list(float, "numbers")


#: A study's axis flags: (flag, type, help), each setting the configuration field of its
#: name (``--phase-T`` sets ``phase_T``).
Axis = tuple[str, Callable[[str], Any], str]


def field_of(flag: str) -> str:
    """The configuration field an axis flag sets: ``--main-window`` -> ``main_window``."""
    return flag[2:].replace("-", "_")


def shown(value: Any) -> str:
    """An axis value as its flag takes it: tuples comma-separated."""
    return ",".join(str(v) for v in value) if isinstance(value, tuple) else str(value)


def add_run_flags(p: argparse.ArgumentParser, *, default_out: str, quick_out: str,
                  quick: str, report_only_refuses: str = "axis flag") -> None:
    """The flags every study has: ``--out``, ``--quick`` (its help: ``quick``),
    ``--resume``, ``--overwrite``, ``--jobs``, ``--report-only``, ``--quiet``,
    ``--no-figures``."""
    p.add_argument("--out", default=None,
                   help=f"output folder, created if needed; one that holds another "
                        f"configuration's run, or other files, is refused unless --overwrite "
                        f"(default: {default_out}; with --quick: {quick_out})")
    p.add_argument("--quick", action="store_true", help=quick)
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted run in --out (same configuration required)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the run of another configuration in --out (its results, "
                        "arrays, summary and figures; other files stay)")
    p.add_argument("--jobs", type=int, default=0,
                   help="parallel worker processes (0 = all cores); results are identical "
                        "(default: 0)")
    p.add_argument("--report-only", action="store_true",
                   help=f"remake summary.md and the figures of the finished run in --out from "
                        f"its config.json, results.csv and arrays.npz alone (nothing is "
                        f"simulated); takes no {report_only_refuses}, --quick, --resume or "
                        f"--overwrite")
    p.add_argument("--quiet", action="store_true",
                   help="no progress and no verdicts: only the final 'results in DIR' line")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")


def add_axes(p: argparse.ArgumentParser, axes: Sequence[Axis], default: Any,
             quick: Any) -> None:
    """One flag per axis, its help ending with the default and --quick's value.

    The flags default to None: the configuration supplies the value, so an
    explicit one is always honoured (also one equal to the default).
    """
    for flag, kind, text in axes:
        f = field_of(flag)
        words = (f"{text} (default: {shown(getattr(default, f))}; with --quick: "
                 f"{shown(getattr(quick, f))})")
        # argparse %-formats a help text: a value such as "noise 1%" must be escaped.
        p.add_argument(flag, dest=f, type=kind, default=None, help=words.replace("%", "%%"))


def given_axes(args: argparse.Namespace, axes: Sequence[Axis]) -> dict[str, Any]:
    """The axes given on the command line: field -> value."""
    return {field_of(flag): getattr(args, field_of(flag)) for flag, _, _ in axes
            if getattr(args, field_of(flag)) is not None}


def axis_words(config: Any, base: Any, axes: Sequence[Axis]) -> list[str]:
    """The axis flags that rebuild ``config`` from ``base``: those whose values differ."""
    words: list[str] = []
    for flag, _, _ in axes:
        value = getattr(config, field_of(flag))
        if value != getattr(base, field_of(flag)):
            words += [flag, shown(value)]
    return words


def refuse_run_flags(args: argparse.Namespace, axes: Sequence[Axis],
                     others: Sequence[tuple[str, bool]] = ()) -> None:
    """``--report-only`` takes the configuration of ``--out``: a flag that sets one is an
    error (``ValueError``, a usage error under :func:`usage_errors`)."""
    given = [flag for flag, on in (*others, ("--quick", args.quick), ("--resume", args.resume),
                                   ("--overwrite", args.overwrite)) if on]
    given += [flag for flag, _, _ in axes if getattr(args, field_of(flag)) is not None]
    if given:
        raise ValueError(f"--report-only: takes the configuration from --out's config.json; "
                         f"drop {', '.join(given)}")


def config_to_json(config: Any) -> str:
    """A configuration dataclass as ``config.json`` records it: sorted keys, lists for tuples.

    The bytes are stable (a resume compares them), so this is the one place
    that writes a configuration's text.
    """
    return json.dumps(dataclasses.asdict(config), sort_keys=True, indent=1)


def config_from_json(cls: type[T], text: str, *, what: str,
                     added_later: Mapping[str, Any] | None = None) -> T:
    """The configuration dataclass ``cls`` that ``config.json`` holds as ``text``.

    JSON keeps ints and floats apart, so only the lists need their tuples back.
    ``added_later`` gives the fields added after some results were written,
    with the value those results used.

    Raises
    ------
    ValueError
        ``text`` is not JSON, not an object, or its fields are not ``cls``'s
        (the message names ``what`` and the fields that differ).
    """
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"not JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ValueError(f"expected a JSON object, got {type(data).__name__}")
    data = {**(added_later or {}), **data}
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    if set(data) != names:
        raise ValueError(f"expected the fields of {what}; differs in: "
                         + ", ".join(sorted(set(data) ^ names)))
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


# --------------------------------------------------------------------------- the output folder


def check_out(text: str, *, flag: str = "--out") -> Path:
    """The output folder ``text`` names, checked before any work; creates nothing.

    Refused, each with a one-line :class:`UsageError` that names ``flag``: an
    empty path (``''`` would otherwise mean the current folder); an existing
    file; a path under a file; a dangling link; and a folder that cannot be made
    or written, found by making (and removing) a temporary folder in the
    nearest existing folder of the path (``/proc/x``, ``/sys/x``, a read-only
    disk: write permission bits alone cannot tell, e.g. for root).
    """
    if not text.strip():
        raise UsageError(f"{flag}: expected a folder path, got {text!r}")
    if "\0" in text:
        raise UsageError(f"{flag}: expected a folder path, got one with a NUL character")
    path = Path(text)
    if path.is_symlink() and not path.exists():
        raise UsageError(f"{flag}: {path} is a link to nothing")
    if path.exists() and not path.is_dir():
        raise UsageError(f"{flag}: expected a directory, got an existing file {path}")
    base = path
    while not base.exists() and base.parent != base:
        base = base.parent
    if not base.is_dir():
        raise UsageError(f"{flag}: {base} is a file, so {path} cannot be a folder")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".probe-", dir=base))
    except OSError as exc:
        raise UsageError(f"{flag}: cannot make a folder in {base} "
                         f"({exc.strerror or exc})") from None
    return path


def _differences(old: Any, new: Any) -> list[str]:
    if dataclasses.is_dataclass(old) and type(old) is type(new):
        return [f.name for f in dataclasses.fields(old)
                if getattr(old, f.name) != getattr(new, f.name)]
    if isinstance(old, Mapping) and isinstance(new, Mapping):
        return sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    return [] if old == new else ["the configuration"]


def _listing(names: Sequence[str], most: int = 6) -> str:
    shown = ", ".join(names[:most])
    return shown + (f" and {len(names) - most} more" if len(names) > most else "")


def check_folder(out: Path, config: Any, *, load: Callable[[str], Any], resume: bool,
                 overwrite: bool, outputs: Sequence[str], flag: str = "--out") -> str:
    """Whether ``out`` may take a run of ``config``; reads only.

    ``load`` reads a configuration file's text back into the type of
    ``config`` (raising ``ValueError`` or ``TypeError`` for a text it cannot
    read); ``outputs`` are the names a run of the study writes in ``out``.

    Returns
    -------
    str
        ``"new"``: ``out`` does not exist or is empty (but for a lock file);
        ``"same"``: it holds a run of ``config`` (to resume, or to remake with
        the same bytes); ``"replace"``: with ``overwrite``, it holds a run of
        another configuration, or other files none of which has an output's
        name, and the caller removes its ``outputs`` before starting
        (:func:`clear_outputs`).

    Raises
    ------
    UsageError
        ``resume`` and ``overwrite`` together; ``resume`` and no run of
        ``config`` in ``out``; without ``overwrite``, ``out`` holds a run of
        another configuration or files that are not a run of the study; with
        it, ``out`` holds no run of the study but a file named as one of its
        ``outputs`` (never removed: it may be another program's).
    """
    if resume and overwrite:
        raise UsageError("--resume, --overwrite: expected one of them, not both (--resume "
                         "continues the run in --out, --overwrite replaces it)")
    entries = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    entries = [e for e in entries if e != LOCK_NAME]
    cfg_path = out / CONFIG
    if not entries:
        if resume:
            raise UsageError(f"--resume: expected {CONFIG} from an earlier run in {out}, "
                             f"found none; run without --resume")
        return "new"
    old = None
    if cfg_path.is_file():
        try:
            old = load(cfg_path.read_text(encoding="utf-8"))
        except (ValueError, TypeError, UnicodeDecodeError):
            old = None
    if old is not None and old == config:
        return "same"
    if resume:
        if old is None:
            raise UsageError(f"--resume: expected {CONFIG} from an earlier run in {out}, "
                             f"found none; run without --resume")
        raise UsageError(
            f"--resume: {out} holds a run of a different configuration (differs in: "
            f"{_listing(_differences(old, config))}); use another {flag}, or --overwrite "
            f"without --resume to replace that run")
    if overwrite:
        clash = [name for name in outputs if name in entries]
        if old is None and clash:
            # Not a run of this study, but files of its output names: they may be someone
            # else's results, and --overwrite would remove them.
            raise UsageError(
                f"{flag}: {out} holds no run of this study but files named as its outputs "
                f"({_listing(clash, 3)}); --overwrite replaces only a run of this study: "
                f"move them, or use another {flag}")
        return "replace"
    if old is not None:
        raise UsageError(
            f"{flag}: {out} holds a run of a different configuration (differs in: "
            f"{_listing(_differences(old, config))}); use another {flag}, or add "
            f"--overwrite to replace that run")
    raise UsageError(
        f"{flag}: {out} is not empty and holds no run of this study (it has "
        f"{_listing(entries, 3)}); use a new or empty folder, or add --overwrite to write "
        f"there anyway")


def clear_outputs(out: Path, outputs: Sequence[str]) -> None:
    """Remove the study's ``outputs`` (files or folders) from ``out``, in the given order.

    Only those names: another program's files in ``out`` stay. List the
    configuration file last, so that a kill part way leaves either the old
    configuration without its results or nothing of it, never old results
    under a new configuration.
    """
    for name in outputs:
        path = out / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)


try:  # POSIX
    import fcntl

    def _try_lock(fd: int) -> None:
        # A record lock belongs to this process alone: forked workers do not inherit it,
        # and the kernel drops it when the process ends, even by SIGKILL.
        fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)

except ImportError:  # pragma: no cover - Windows
    import msvcrt

    def _try_lock(fd: int) -> None:
        msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)


class FolderLock:
    """Hold ``folder/.lock`` for the duration of a ``with`` block: one run per folder.

    Makes ``folder`` (and its parents) if needed. A second run on the same
    folder gets a :class:`UsageError` naming ``flag`` and the process that
    holds it. The file is removed on exit; a run killed by SIGKILL leaves it
    behind, unlocked, and the next run takes it over.
    """

    def __init__(self, folder: Path, *, flag: str = "--out"):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self.flag = flag
        self._fd: int | None = None

    def __enter__(self) -> FolderLock:
        self.folder.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                _try_lock(fd)
            except OSError:
                holder = os.read(fd, 200).decode("utf-8", "replace").strip()
                os.close(fd)
                raise UsageError(
                    f"{self.flag}: {self.folder} is in use by another run"
                    f"{f' ({holder})' if holder else ''}; wait until it ends, or use another "
                    f"{self.flag}") from None
            # The run before us may have removed the file between our open and our lock:
            # then this lock guards a file nobody else sees, and we take the one at the path.
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, f"pid {os.getpid()}".encode())
        self._fd = fd
        return self

    def __exit__(self, *exc: object) -> None:
        if self._fd is None:
            return
        if os.name == "posix":
            # Removed while still held, so a run that opened it meanwhile sees it go
            # (the samestat check above) instead of locking an orphan.
            self.path.unlink(missing_ok=True)
            os.close(self._fd)
        else:  # pragma: no cover - Windows cannot remove an open file
            os.close(self._fd)
            self.path.unlink(missing_ok=True)
        self._fd = None


# --------------------------------------------------------------------------- the run loop


class _HeldInterrupt:
    """A SIGINT handler that holds Ctrl-C back while a result is written, then raises it."""

    def __init__(self) -> None:
        self.holding = False
        self.pending = False

    def __call__(self, signum: int, frame: object) -> None:
        if self.holding:
            self.pending = True
        else:
            raise KeyboardInterrupt

    @contextmanager
    def hold(self) -> Iterator[None]:
        self.holding = True
        try:
            yield
        finally:
            self.holding = False
        if self.pending:
            self.pending = False
            raise KeyboardInterrupt


def _worker_start() -> None:
    _ignore_sigint()
    _one_blas_thread()


#: The worker's BLAS limit, kept referenced for the worker's life.
_BLAS_LIMIT: Any = None


def _one_blas_thread() -> None:
    global _BLAS_LIMIT
    _BLAS_LIMIT = threadpool_limits(1)


def _ignore_sigint() -> None:
    # Workers leave Ctrl-C to the parent: a terminal sends SIGINT to the whole process
    # group, and a worker that died of it would print its own traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


@contextmanager
def _sigint_blocked() -> Iterator[None]:
    """SIGINT held back (not lost) while the workers start, so none starts with a handler."""
    if not hasattr(signal, "pthread_sigmask"):  # pragma: no cover - Windows
        yield
        return
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _context() -> multiprocessing.context.BaseContext:
    # fork where there is one: workers start at once and import nothing again.
    return multiprocessing.get_context("fork" if os.name == "posix" else "spawn")


def run_pool(work: Callable[[T], R], items: Iterable[T], consume: Callable[[R], None], *,
             jobs: int = 1, progress: Progress | None = None) -> None:
    """Call ``consume(work(item))`` for every item, in the order of ``items``.

    With ``jobs > 1`` (and more than one item) ``work`` runs in that many
    worker processes (``work``, the items and the results must pickle, and
    ``work`` must be a module-level function); ``consume`` always runs in this
    process, so only this process writes. ``progress`` is advanced after each
    ``consume``.

    ``work`` runs with one BLAS thread (threadpoolctl), in a worker or here:
    the parallelism is the processes', a run's bytes do not depend on the
    machine's BLAS threading, and a BLAS that splits small matrices over
    threads on busy cores is slow (a 48 x 41 SVD took 0.30 ms on one OpenBLAS
    thread and 35 ms on two while both cores were busy, on the 2-core
    development machine).

    Ctrl-C (SIGINT): workers ignore it; this process lets the ``consume`` in
    progress finish (a row is written whole or not at all), stops the
    workers, and raises ``KeyboardInterrupt``. Everything consumed stays
    consumed: the caller reports how far it got and how to continue
    (:class:`Interrupted`).
    """
    guard = _HeldInterrupt()
    try:
        previous = signal.signal(signal.SIGINT, guard)
    except ValueError:  # not the main thread: Ctrl-C stays with the caller
        previous = None
    items = list(items)
    pool = None
    try:
        if jobs > 1 and len(items) > 1:
            with _sigint_blocked():
                pool = _context().Pool(min(jobs, len(items)), initializer=_worker_start)
            results: Iterable[R] = pool.imap(work, items, chunksize=1)
            in_process = contextlib.nullcontext()
        else:
            results = map(work, items)
            in_process = threadpool_limits(1)
        with in_process:
            for result in results:
                with guard.hold():
                    consume(result)
                    if progress is not None:
                        progress.update()
    finally:
        guard.holding = True  # a second Ctrl-C must not break the clean-up below
        if pool is not None:
            pool.terminate()
            pool.join()
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


def run_forked(tasks: Sequence[Callable[[], R]]) -> list[R]:
    """Call each zero-argument ``task``, all at once: the first here, the others in
    forked processes; their results in order.

    For a report's independent, CPU-bound parts (figure groups) whose inputs are
    already in memory: a forked child inherits them, so nothing is pickled but
    the results. Where ``fork`` is not available (Windows) the tasks run one
    after the other here. A task that raises in a child raises ``RuntimeError``
    here with its message; Ctrl-C (or any error here) terminates the children.
    """
    tasks = list(tasks)
    if len(tasks) < 2 or os.name != "posix":
        return [task() for task in tasks]
    ctx = multiprocessing.get_context("fork")
    children = []
    try:
        with _sigint_blocked():
            for task in tasks[1:]:
                receive, send = ctx.Pipe(duplex=False)
                proc = ctx.Process(target=_forked_task, args=(task, send), daemon=True)
                proc.start()
                send.close()
                children.append((proc, receive))
        results = [tasks[0]()]
        for proc, receive in children:
            try:
                ok, value = receive.recv()
            except EOFError:
                ok, value = False, f"the process ended with exit code {proc.exitcode}"
            proc.join()
            if not ok:
                raise RuntimeError(f"a forked task failed: {value}")
            results.append(value)
        return results
    finally:
        for proc, _ in children:
            if proc.is_alive():
                proc.terminate()
                proc.join()


def _forked_task(task: Callable[[], Any], send: Any) -> None:
    _ignore_sigint()  # Ctrl-C is the parent's to handle; it terminates this process
    try:
        send.send((True, task()))
    except BaseException as exc:  # reported to the parent, which raises
        send.send((False, f"{type(exc).__name__}: {exc}"))
    finally:
        send.close()


# --------------------------------------------------------------------------- progress


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    seconds = round(seconds)
    if seconds < 60:
        return f"{seconds} s"
    minutes, seconds = divmod(seconds, 60)
    if minutes < 60:
        return f"{minutes} min {seconds:02d} s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes:02d} min"


class Progress:
    """How far a study has got, shown the way its stderr can show it.

    On a terminal a tqdm bar (when tqdm is installed; counted in ``unit``\\ s);
    otherwise (a log file, a pipe) one plain line at the start and one each
    time another ``every`` of the runs is done: ``prog: 386 of 1930 runs (20
    %), 18 s elapsed, about 1 min 12 s left``, the estimate from this
    session's pace; with ``quiet``, nothing. Use it as a context manager, or
    call :meth:`close`.
    """

    def __init__(self, total: int, *, done: int = 0, quiet: bool = False, unit: str = "run",
                 prog: str = "", every: float = 0.1, stream: TextIO | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.total, self.done = total, done
        self.unit, self.prog = unit, prog
        self.stream = sys.stderr if stream is None else stream
        self.clock = clock
        self._t0, self._done0 = clock(), done
        self._every = every
        self._bar = None
        if quiet:
            self.mode = "quiet"
        elif _is_terminal(self.stream) and _tqdm() is not None:
            self.mode = "bar"
            self._bar = _tqdm()(total=total, initial=done, unit=unit, file=self.stream,
                                dynamic_ncols=True)
        else:
            self.mode = "lines"
            self._say(f"{total - done} of {total} {unit}s to do")

    def update(self, n: int = 1) -> None:
        before, self.done = self.done, self.done + n
        if self._bar is not None:
            self._bar.update(n)
        elif self.mode == "lines" and (self._tenth(self.done) > self._tenth(before)
                                       or self.done == self.total):
            self._say(self.line())

    def _tenth(self, done: int) -> int:
        """How many whole ``every`` fractions of the total ``done`` runs have passed."""
        return math.floor(done / (self.total * self._every)) if self.total else 0

    def line(self) -> str:
        """``386 of 1930 runs (20 %), 18 s elapsed, about 1 min 12 s left``."""
        elapsed = self.clock() - self._t0
        pace = elapsed / (self.done - self._done0) if self.done > self._done0 else math.nan
        left = pace * (self.total - self.done)
        pct = 100.0 * self.done / self.total if self.total else 100.0
        return (f"{self.done} of {self.total} {self.unit}s ({pct:.0f} %), "
                f"{_duration(elapsed)} elapsed, about {_duration(left)} left")

    def _say(self, text: str) -> None:
        print(f"{self.prog}: {text}" if self.prog else text, file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _is_terminal(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):  # no stream, or a closed one
        return False


def _tqdm():
    try:
        from tqdm import tqdm
    except ImportError:  # tqdm is in the experiments extra; plain lines without it
        return None
    return tqdm
