"""The ``grassmann-ssr`` command, ``grassmann-ssr diagnose PATH`` (or ``python -m grassmann_ssr``).

Will SSR help my model, and with which window? ``diagnose`` reads a recorded
state stream (see :func:`grassmann_ssr.streams.open_stream` for the formats)
in bounded memory, fits the law of docs/theory.md (Propositions T7 and T8) to
its variogram, and prints the verdict: whether the stream identifies the law,
speed, noise and memory with 95 % intervals, the predicted best window and
MSD ratio per feed and placement, and one sentence of advice. ``--json``
writes every number (with the package version and the input's SHA-256),
``--plot`` the figure.

Exit codes: 0 done; 2 a usage error or an input that cannot be diagnosed
(one line naming the file, and the frame where one is at fault; nothing
written); 1 an output file could not be written; 130 interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
import textwrap
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TextIO

import numpy as np

from . import __version__, streams, verdict

__all__ = ["Progress", "UsageError", "main", "parser"]

PROG = "grassmann-ssr"


class UsageError(ValueError):
    """Bad input found before (or instead of) the work: one line, exit 2."""


class _Parser(argparse.ArgumentParser):
    """argparse whose errors are one line (``grassmann-ssr: error: ...``), exit 2."""

    def error(self, message: str):  # type: ignore[override]
        raise UsageError(message.removeprefix("argument "))


def parser() -> argparse.ArgumentParser:
    """The command line of ``grassmann-ssr``."""
    p = _Parser(prog=PROG, description="Will SSR help my model? Answers from a recorded state "
                "stream. Exit codes: 0 done, 2 usage error or bad input, 1 an output could not "
                "be written, 130 interrupted.")
    p.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    d = sub.add_parser("diagnose", help="speed, noise and memory of a recorded state stream, "
                       "and the predicted effect of SSR on it",
                       description="Read a recorded state stream in bounded memory and predict "
                       "SSR's best window and its effect (docs: tutorial).")
    d.add_argument("path", help="a stacked .npy (T, ...), an .npz (with --key), a folder of "
                   "per-frame .npy files (natural order), a .pt/.pth tensor or list of tensors, "
                   "a .safetensors file, or an HDF5 file (.h5, .hdf5)")
    d.add_argument("--key", help="the .npz member, .pt dict entry, safetensors tensor or HDF5 "
                   "dataset to read (default: the only one)")
    d.add_argument("--metric", choices=("auto", "projection", "frobenius"), default="auto",
                   help="distance between states: projection for orthonormal bases (T, n, r), "
                   "frobenius (flattened) for any states; auto picks projection when every "
                   "state is a basis (default: auto)")
    d.add_argument("--span", choices=streams.SPANS, default=None,
                   help="measure each (N, D) state as the span of its top --rank rows or "
                   "columns (singular vectors), a point of a Grassmannian")
    d.add_argument("--rank", type=int, default=None, help="subspace dimension for --span")
    d.add_argument("--max-lag", type=int, default=None,
                   help="largest lag of the variogram (default: min(64, T // 4))")
    d.add_argument("--n-boot", type=int, default=200,
                   help="bootstrap replicates for the intervals (0: none; default: 200)")
    d.add_argument("--block", type=int, default=None,
                   help="block length of the moving-block bootstrap (default: max(max_lag, "
                   "T^(1/3)))")
    d.add_argument("--seed", type=int, default=0, help="seed of the bootstrap (default: 0)")
    d.add_argument("--chunk", type=int, default=None,
                   help="frames read per block (default: 256 MiB in float64, at least max_lag)")
    d.add_argument("--threads", type=int, default=1,
                   help="BLAS threads (0: BLAS's own default; default: 1, the fastest on a "
                   "shared machine for this pass's thin matrix products; needs threadpoolctl)")
    d.add_argument("--json", dest="json_path", default=None,
                   help="write every number (with the version and the input's sha256) to FILE")
    d.add_argument("--plot", dest="plot_path", default=None,
                   help="draw the variogram and the predicted MSD against k to FILE (.png; "
                   "needs matplotlib)")
    d.add_argument("--quiet", action="store_true", help="no progress lines, no verdict")
    return p


# --------------------------------------------------------------------------- checks


def _check_output(text: str | None, flag: str, source: Path, suffixes: tuple[str, ...]
                  ) -> Path | None:
    """An output file path, checked before any work; the input is never a target."""
    if text is None:
        return None
    if not text.strip():
        raise UsageError(f"{flag}: expected a file path, got {text!r}")
    path = Path(text)
    if suffixes and path.suffix.lower() not in suffixes:
        raise UsageError(f"{flag}: expected a {' or '.join(suffixes)} file, got {path}")
    if path.is_dir():
        raise UsageError(f"{flag}: {path} is a folder, expected a file")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise UsageError(f"{flag}: the folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise UsageError(f"{flag}: cannot write in {parent}")
    resolved, src = path.resolve(), source.resolve()
    if resolved == src or (src.is_dir() and src in resolved.parents):
        raise UsageError(f"{flag}: {path} is the input (or inside it); the input is never "
                         f"written")
    return path


def _check_int(value: int | None, flag: str, low: int) -> None:
    if value is not None and value < low:
        raise UsageError(f"{flag}: expected an integer >= {low}, got {value}")


def _limit_threads(threads: int, quiet: bool, err: TextIO) -> contextlib.AbstractContextManager:
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        if threads and not quiet:
            print(f"{PROG}: note: threadpoolctl is not installed, so BLAS keeps its own thread "
                  f"count (pip install 'grassmann_ssr[cli]')", file=err)
        return contextlib.nullcontext()
    return threadpool_limits(threads, user_api="blas") if threads else contextlib.nullcontext()


# --------------------------------------------------------------------------- progress


class Progress:
    """Frames done: a tqdm bar on a terminal (when tqdm is installed), else a plain line at
    each further 10 %, nothing with ``quiet``."""

    def __init__(self, total: int, stream: TextIO, quiet: bool):
        self.total, self.stream, self.done = total, stream, 0
        self.t0 = time.monotonic()
        self.bar = None
        self.mode = "quiet" if quiet else "lines"
        if not quiet and getattr(stream, "isatty", lambda: False)():
            try:
                from tqdm import tqdm
            except ImportError:
                print(f"{PROG}: note: tqdm is not installed: plain progress lines "
                      f"(pip install 'grassmann_ssr[cli]' for a bar)", file=stream)
            else:
                self.bar = tqdm(total=total, unit="frame", file=stream, dynamic_ncols=True,
                                desc="distances")
                self.mode = "bar"
        if self.mode == "lines":
            self._say(f"reading {total} frames")

    def __call__(self, done: int) -> None:
        before, self.done = self.done, done
        if self.bar is not None:
            self.bar.update(done - before)
        elif self.mode == "lines" and (done * 10 // self.total > before * 10 // self.total):
            elapsed = time.monotonic() - self.t0
            left = elapsed / done * (self.total - done)
            self._say(f"{done} of {self.total} frames ({100 * done // self.total} %), "
                      f"{elapsed:.0f} s elapsed, about {left:.0f} s left")

    def _say(self, text: str) -> None:
        print(f"{PROG}: {text}", file=self.stream, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


# --------------------------------------------------------------------------- writing


@contextlib.contextmanager
def _atomic(path: Path) -> Iterator[Path]:
    """A temporary file beside ``path``, renamed onto it when the block succeeds."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix or ".tmp",
                               dir=path.parent if str(path.parent) else ".")
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _describe(s: streams.Stream) -> str:
    shape = "x".join(str(n) for n in s.state_shape)
    what = f"{s.frames} frames of {shape} {s.dtype}, {s.format}"
    return what + (f" [{s.key}]" if s.key else "")


# --------------------------------------------------------------------------- diagnose


def _diagnose(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    source = Path(args.path)
    json_path = _check_output(args.json_path, "--json", source, (".json",))
    plot_path = _check_output(args.plot_path, "--plot", source, (".png",))
    _check_int(args.max_lag, "--max-lag", 4)
    _check_int(args.n_boot, "--n-boot", 0)
    _check_int(args.block, "--block", 1)
    _check_int(args.chunk, "--chunk", 1)
    _check_int(args.threads, "--threads", 0)
    _check_int(args.seed, "--seed", 0)
    if args.rank is not None and args.span is None:
        raise UsageError("--rank: applies with --span only")
    if plot_path is not None:
        try:
            import matplotlib  # noqa: F401 - only to know it is there before any work
        except ImportError:
            raise UsageError("--plot: needs matplotlib (pip install 'grassmann_ssr[cli]')"
                             ) from None
    t0 = time.monotonic()
    try:
        stream = streams.open_stream(source, args.key, hash_reads=json_path is not None)
    except streams.StreamError as exc:
        raise UsageError(str(exc)) from None
    with stream:
        T = stream.frames
        max_lag = min(64, T // 4) if args.max_lag is None else args.max_lag
        if max_lag < 4 or T < 2 * max_lag:
            need = 16 if args.max_lag is None else 2 * max_lag
            raise UsageError(f"{source}: too short: {T} frames, and lags up to {max(max_lag, 4)} "
                             f"need at least {need}; record more frames"
                             + (" or lower --max-lag" if args.max_lag else ""))
        progress = Progress(T, err, args.quiet)
        try:
            with _limit_threads(args.threads, args.quiet, err):
                d, D = streams.diagnose_stream(
                    stream, max_lag=max_lag, metric=args.metric, span=args.span,
                    rank=args.rank, n_boot=args.n_boot, block=args.block, rng=args.seed,
                    chunk=args.chunk, progress=progress)
        except streams.StreamError as exc:
            raise UsageError(str(exc)) from None
        finally:
            progress.close()
        digest = stream.sha256() if json_path is not None else None
        desc = _describe(stream)
        info = {"path": str(source), "format": stream.format, "key": stream.key,
                "frames": T, "state_shape": list(stream.state_shape),
                "dtype": str(stream.dtype), "sha256": digest}
    preds = verdict.predictions(d)
    if not args.quiet:
        for line in verdict.verdict_lines(d, stream=desc, preds=preds,
                                          coordinates=D.coordinates):
            print(line, file=out)
    seconds = time.monotonic() - t0
    try:
        if json_path is not None:
            rec = verdict.record(
                d, preds, tool=f"{PROG} diagnose", version=__version__,
                numpy_version=np.__version__, input=info,
                options={"max_lag": max_lag, "metric": args.metric, "span": args.span,
                         "rank": args.rank, "n_boot": args.n_boot, "block": args.block,
                         "seed": args.seed, "chunk": args.chunk, "threads": args.threads},
                coordinates=D.coordinates, gram_entries_recomputed=D.recomputed,
                seconds=round(seconds, 3))
            with _atomic(json_path) as tmp:
                tmp.write_text(json.dumps(rec, indent=1, allow_nan=False) + "\n")
        if plot_path is not None:
            fig = verdict.figure(d, preds, title=f"{source.name}: {desc}")
            with _atomic(plot_path) as tmp:
                fig.savefig(tmp, dpi=110, format="png")
            import matplotlib.pyplot as plt

            plt.close(fig)
    except OSError as exc:
        print(f"{PROG}: error: cannot write the output ({exc.strerror or exc}: "
              f"{exc.filename or ''})", file=err)
        return 1
    if not args.quiet:
        written = [str(p) for p in (json_path, plot_path) if p is not None]
        if written:
            for line in textwrap.wrap(f"wrote    {', '.join(written)}", 98,
                                      subsequent_indent=" " * 9):
                print(line, file=out)
    return 0


def main(argv: Sequence[str] | None = None, *, out: TextIO | None = None,
         err: TextIO | None = None) -> int:
    """Run ``grassmann-ssr`` with ``argv`` (default: the process's); returns the exit code."""
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    try:
        args = parser().parse_args(argv)
        if args.command == "diagnose":
            return _diagnose(args, out, err)
        raise UsageError(f"unknown command {args.command!r}")  # pragma: no cover - argparse
    except UsageError as exc:
        print(f"{PROG}: error: {exc}", file=err)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=err)
        return 130


def _entry() -> None:
    """The console script: exit with :func:`main`'s code."""
    sys.exit(main())
