"""The numbers the docs quote from the stored runs (the drift sweep, the real-motion study).

The default run's results folder is part of the repository:
``docs/results/drift_sweep/`` holds ``config.json``, ``results.csv``,
``arrays.npz``, ``summary.md`` and ``figures/`` as the run wrote them, and the
docs show those figures. A number of ``README.md`` or ``docs/*.md`` that the
run produces stands between two markers, for example::

    The default sweep has <!--=runs-->1930<!--/--> runs; gated attention alone
    deviates by <!--=mean(dev_mean,study=long,loop=attention-gated)-->0.188<!--/-->.

Markdown shows only the text between them; the opening marker holds the
expression that makes it. ``python experiments/docs_numbers.py`` rewrites every
marked text from the stored folder; ``--check`` writes nothing and exits 1,
naming each marker whose text differs (``tests/test_docs_numbers.py`` runs it
in CI, beside the checks that the stored folder is what the code computes).

After a change that changes the results, remake the folder and then the docs::

    python experiments/drift_sweep.py --out docs/results/drift_sweep --overwrite
    python experiments/docs_numbers.py

Expressions. ``where`` is ``column=value,...`` over the columns of
``results.csv`` (a value may hold commas inside parentheses, and is read as a
number in a numeric column); ``ratio``, ``ci`` and ``mean`` need it to select
exactly one setting (a setting: a row's fields but the seed).

``runs``, ``settings``, ``seeds``
    The rows, the settings, the seeds per setting.
``quick_runs``
    The runs of ``--quick`` (counted from its plan, not run).
``ratio(where)``, ``ci(where)``
    The paired ratio to none (geometric mean over seeds); with its 95 %
    interval, ``0.497 [0.486, 0.507]``.
``mean(column,where)``
    A column's mean over the setting's seeds.
``min(metric,where)``, ``max(metric,where)``
    The least or greatest ``metric`` (a column's mean, or ``ratio``) over the
    settings ``where`` selects, any number of them.
``best_window(where)``
    The window ``k`` of the smallest ratio among the settings selected.
``recall(label)``, ``recall_ci(label)``
    Claim 5: the weight one lap back over the weight half a lap back.
``lap_weight(label)``
    The loop figure's profile one lap back: the first seed's mean weight at
    that lag, times k (1 = a uniform window).
``kstar(ratio)``, ``kstar_derived(ratio)``, ``exponent``, ``exponent_derived``
    Claim 6: measured and derived k* at ``sigma / v = ratio``; the fitted and
    the derived exponent.
``verdict(n)``
    Claim ``n``'s verdict, worded as in ``summary.md``.
``law(n,name)``
    A count, a ratio or an error behind claims 7 to 10 (``sweep.law_claims``,
    ``sweep.frontier_claims``: e.g. ``law(7,sign_right)``, ``law(8,r_worst)``,
    ``law(9,open/best_ratio)``, ``law(10,tracker/to_memory)``; errors as fractions).
``memory(loop)``, ``memory(loop,gamma)``
    A closed-loop model's lag-matched memory from the memory study.

The real-motion study's stored run, ``docs/results/mocap_study/``, answers the
expressions that start with ``mocap:`` (arguments are plain values, in order):

``mocap:runs``
    Its rows.
``mocap:best_lam(sequence,condition)``, ``mocap:under_lam(sequence,condition)``
    The tuned model's memory and the under-smoothed one.
``mocap:dev(sequence,condition,lam)``
    The model alone's mean deviation (over seeds).
``mocap:ci(sequence,condition,lam,regularizer,k,baseline)``, ``mocap:ratio(...)``
    A regularizer's paired ratio with its interval (``ratio``: the value
    alone); ``baseline`` is ``same`` (the model alone at that lam), ``tuned``
    (at its best lam) or ``shape`` (the 3D error, to the model at that lam).
``mocap:msd(...)``, ``mocap:predicted_truth(...)``, ``mocap:predicted_stream(...)``
    The measured MSD ratio and the feedback law's two predictions
    (arguments: sequence, condition, lam, regularizer, k).
``mocap:count(name)``
    A count of the verdicts: ``settings``, ``beats_tuned``, ``under_settings``,
    ``helps_under``; and of the velocity-aware regularizer's settings where one of
    its variants beats the tuned model (``ab_beats_tuned``) or the best SSR
    (``ab_beats_ssr``) by more than the margin.
``mocap:ab(sequence,condition,lam,regularizer,baseline)``, ``mocap:ab_ratio(...)``
    The velocity-aware regularizer's paired ratio with its interval (``ab_ratio``:
    the value alone); ``baseline`` is ``same``, ``tuned``, ``ssr`` (the setting's
    best SSR), ``shape_tuned`` or ``shape_ssr`` (the 3D error, to the tuned
    model's or the best SSR's).
``mocap:ab_index(sequence,condition,lam,regularizer)``
    The tracking index its gains came from (geometric mean over seeds).
``mocap:law_rows(source[,condition])``, ``mocap:law_sign(...)``, ``mocap:law_factor(...)``
    The feedback law's prediction (``source``: ``truth`` or ``stream``, the
    constant-speed model; ``truth_variogram`` or ``stream_variogram``, the
    truth-variogram one) against the measurement: the rows predicted, those on
    the right side of 1, the median factor off (over one condition's rows, or all).
``mocap:diag(where,model,field)``
    The stream diagnostic against measurement (``realmotion.diagnostic``): ``where``
    posthoc or fedback, ``model`` variogram or speed, ``field`` a count of
    ``realmotion.diagnostic.Goal`` (posthoc) or settings, identifiable,
    ratio_right, help_right (fedback)
``mocap:shape_factor(median)``, ``mocap:shape_factor(max)``
    How far a row's 3D-error ratio is from its deviation ratio (the larger of
    their two quotients), over the compared rows.

A ``:spec`` after the expression formats its numbers (a Python format spec;
default ``#.3g``, and ``d`` for counts): ``<!--=ratio(...):.2f-->``.
"""

from __future__ import annotations

import math
import re
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

import sweep.cells
import sweep.schema
from realmotion.cells import SCHEMA, MocapConfig, best_lams, under_smoothed
from realmotion.report import (
    agreement,
    comparisons,
    settings,
    velocity_comparisons,
    velocity_counts,
)
from studykit import cli, cross_machine, store
from studykit.stats import Ratio, paired_ratio
from sweep.claims import kstar_data, kstar_exponents, loop_recalls
from sweep.frontier_claims import claim9, claim10, frontier_data, losses
from sweep.law_claims import claim7, claim8, diagnostic_data, memories, phase_data
from sweep.plan import SweepConfig, build_cells, quick_config
from sweep.schema import SWEEP
from sweep.table import Table

__all__ = ["MARKER", "MOCAP_STORED", "STORED", "MocapNumbers", "Numbers", "doc_files", "main",
           "printed", "render"]

ROOT = Path(__file__).resolve().parents[1]
#: The stored results folder of the default run, relative to the repository.
STORED = Path("docs/results/drift_sweep")
#: The stored results folder of the real-motion study's default run.
MOCAP_STORED = Path("docs/results/mocap_study")
#: The prefix of the expressions that the real-motion study answers.
MOCAP_PREFIX = "mocap:"
#: ``<!--=expression-->text<!--/-->``: the text is what the expression makes (one line).
MARKER = re.compile(r"<!--=(?P<expr>[^\n]*?)-->(?P<text>[^\n]*?)<!--/-->")


class ExpressionError(ValueError):
    """A marker's expression that cannot be evaluated (the message says why)."""


#: The factor every measured value is multiplied by before it is printed: 1, except while
#: :func:`render` makes the texts of values moved within the cross-machine tolerance.
_scale = 1.0


@contextmanager
def _moved(rel: float) -> Iterator[None]:
    """Print every measured value times ``1 + rel`` inside the block."""
    global _scale
    old, _scale = _scale, 1.0 + rel
    try:
        yield
    finally:
        _scale = old


def printed(x: float, spec: str) -> str:
    """A measured value as the docs print it: ``format(x, spec)``, or ``x`` moved first
    while :func:`render` tries the texts within the tolerance (counts and windows are
    printed with their own specs and never moved).

    >>> printed(0.4968, ".2f")
    '0.50'
    """
    if isinstance(x, (int, np.integer)):  # a count: exact on every machine
        return format(x, spec)
    return format(x * _scale, spec)


def _split(args: str) -> list[str]:
    """Split at the commas outside parentheses: ``a=1,b=ssr(x,y)`` -> ``['a=1', 'b=ssr(x,y)']``."""
    parts, depth, cur = [], 0, ""
    for ch in args:
        depth += {"(": 1, ")": -1}.get(ch, 0)
        if ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
        else:
            cur += ch
    if depth:
        raise ExpressionError(f"unbalanced parentheses in {args!r}")
    return [*parts, cur] if cur or parts else []


def _parse(expr: str) -> tuple[str, list[str], str | None]:
    """``name(args):spec`` -> name, the arguments, the spec (None if none)."""
    m = re.match(r"(\w+)", expr)
    if not m:
        raise ExpressionError(f"expected a name, got {expr!r}")
    name, rest = m[1], expr[m.end():]
    args: list[str] = []
    if rest.startswith("("):
        depth = 0
        for i, ch in enumerate(rest):
            depth += {"(": 1, ")": -1}.get(ch, 0)
            if depth == 0:
                args, rest = _split(rest[1:i]), rest[i + 1:]
                break
        else:
            raise ExpressionError(f"unbalanced parentheses in {expr!r}")
    if rest and not rest.startswith(":"):
        raise ExpressionError(f"expected ':spec' after {name}(...), got {rest!r}")
    return name, args, rest[1:] if rest else None


@dataclass
class Numbers:
    """The numbers of one stored results folder, as the markers' expressions ask for them."""

    folder: Path
    mocap_folder: Path | None = None

    @cached_property
    def mocap(self) -> MocapNumbers:
        if self.mocap_folder is None or not (self.mocap_folder / store.CONFIG).is_file():
            raise ExpressionError(f"no stored real-motion run (expected "
                                  f"{self.mocap_folder or MOCAP_STORED}/{store.CONFIG})")
        return MocapNumbers(self.mocap_folder)

    @cached_property
    def cfg(self) -> SweepConfig:
        return SweepConfig.from_json((self.folder / store.CONFIG).read_text(encoding="utf-8"))

    @cached_property
    def table(self) -> Table:
        return Table(store.read_rows(self.folder / store.RESULTS, SWEEP))

    @cached_property
    def arrays(self) -> dict:
        return store.read_arrays(self.folder)

    @cached_property
    def kdata(self) -> list[dict]:
        return kstar_data(self.table, self.cfg)

    @cached_property
    def verdicts(self) -> dict[int, str]:
        """Claim number -> verdict, from the claims table of the folder's summary.md."""
        text = (self.folder / "summary.md").read_text(encoding="utf-8")
        block = text.split("\n## Claims\n", 1)[1].split("\n## ", 1)[0]
        out = {}
        for line in block.splitlines():
            cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
            if len(cells) >= 3 and cells[0].isdigit():
                out[int(cells[0])] = cells[2]
        return out

    @cached_property
    def memories(self) -> dict:
        return memories(self.table, self.arrays)

    @cached_property
    def law(self) -> dict[int, dict]:
        """The numbers behind claims 7 to 10 (recomputed from the folder, as the report does)."""
        fdata = frontier_data(self.table, self.arrays)
        return {7: claim7(phase_data(self.table, self.memories)).numbers,
                8: claim8(diagnostic_data(self.table, self.arrays)).numbers,
                9: claim9(fdata).numbers,
                10: claim10(fdata, self.cfg.frontier_index,
                            losses(self.table, self.cfg.main_window)).numbers}

    def _where(self, args: Sequence[str]) -> dict[str, Any]:
        where = {}
        for arg in args:
            key, eq, value = arg.partition("=")
            if not eq or key not in sweep.schema.COLUMNS:
                raise ExpressionError(f"expected column=value with a column of "
                                      f"{store.RESULTS}, got {arg!r}")
            where[key] = float(value) if key in sweep.schema.NUMERIC else value
        return where

    def _settings(self, args: Sequence[str], one: bool) -> list[str]:
        keys = self.table.select(**self._where(args))
        if not keys or (one and len(keys) > 1):
            raise ExpressionError(f"{','.join(args)} selects {len(keys)} settings, expected "
                                  f"{'one' if one else 'at least one'}")
        return keys

    def _metric(self, metric: str, key: str) -> float:
        if metric == "ratio":
            return self.table.ratio(key).value
        if metric not in sweep.schema.NUMERIC:
            raise ExpressionError(f"expected 'ratio' or a numeric column, got {metric!r}")
        return self.table.mean(key, metric)

    def _kstar(self, ratio: str) -> dict:
        for d in self.kdata:
            if d["ratio"] == float(ratio):
                return d
        raise ExpressionError(f"no k* study at sigma/v = {ratio}")

    def _recall(self, label: str) -> Ratio:
        per, _ = loop_recalls(self.table, self.arrays, self.cfg.loop_period)
        if label not in per:
            raise ExpressionError(f"no loop-study variant {label!r} (have {sorted(per)})")
        return paired_ratio(*per[label])

    def _lap_weight(self, label: str) -> float:
        _, mats = loop_recalls(self.table, self.arrays, self.cfg.loop_period)
        if label not in mats:
            raise ExpressionError(f"no loop-study variant {label!r} (have {sorted(mats)})")
        W, k, lag = mats[label], self.cfg.loop_window, self.cfg.loop_period
        return k * float(np.mean([W[t, t - lag] for t in range(k - 1, W.shape[0])]))

    def value(self, expr: str) -> str:
        """The text of one expression (see the module's docstring)."""
        if expr.startswith(MOCAP_PREFIX):
            return self.mocap.value(expr[len(MOCAP_PREFIX):])
        name, args, spec = _parse(expr)
        count = {"runs": lambda: len(self.table.rows),
                 "settings": lambda: len(self.table.groups),
                 "seeds": lambda: self.cfg.seeds,
                 "quick_runs": lambda: len(build_cells(quick_config()))}
        if name in count:
            return format(count[name](), spec or "d")
        number: dict[str, Callable[[], Any]] = {
            "ratio": lambda: self.table.ratio(self._settings(args, True)[0]),
            "ci": lambda: self.table.ratio(self._settings(args, True)[0]),
            "mean": lambda: self._metric(args[0], self._settings(args[1:], True)[0]),
            "min": lambda: min(self._metric(args[0], k) for k in self._settings(args[1:], False)),
            "max": lambda: max(self._metric(args[0], k) for k in self._settings(args[1:], False)),
            "best_window": lambda: min(
                (self.table.ratio(k).value, self.table.first(k)["window"])
                for k in self._settings(args, False))[1],
            "recall": lambda: self._recall(",".join(args)),
            "recall_ci": lambda: self._recall(",".join(args)),
            "lap_weight": lambda: self._lap_weight(",".join(args)),
            "kstar": lambda: self._kstar(args[0])["k_measured"],
            "kstar_derived": lambda: self._kstar(args[0])["k_predicted"],
            "exponent": lambda: kstar_exponents(self.kdata)[0],
            "exponent_derived": lambda: kstar_exponents(self.kdata)[1],
            "verdict": lambda: self.verdicts[int(args[0])],
            "law": lambda: self.law[int(args[0])][",".join(args[1:])],
            "memory": lambda: self.memories[
                (args[0], float(args[1]) if len(args) > 1 else None)]["memory"],
        }
        if name not in number:
            raise ExpressionError(f"unknown name {name!r}; expected one of "
                                  f"{', '.join([*count, *number])}")
        try:
            got = number[name]()
        except (KeyError, IndexError, ValueError) as exc:
            if isinstance(exc, ExpressionError):
                raise
            raise ExpressionError(f"{expr}: {type(exc).__name__} {exc}") from None
        spec = spec or "#.3g"
        if isinstance(got, str):
            return got
        if isinstance(got, Ratio):
            if name in ("ci", "recall_ci"):
                return _interval(got, spec)
            got = got.value
        if name == "best_window":
            return f"{got:.0f}"
        if not math.isfinite(got):
            raise ExpressionError(f"{expr} is not a finite number ({got})")
        return printed(got, spec)


def _interval(r: Ratio, spec: str) -> str:
    """``value [low, high]``."""
    return f"{printed(r.value, spec)} [{printed(r.low, spec)}, {printed(r.high, spec)}]"


def _formatted(got: Any, spec: str | None, expr: str, interval: bool = False) -> str:
    if isinstance(got, str):
        return got
    if isinstance(got, int) and not isinstance(got, bool):
        return format(got, spec or "d")
    spec = spec or "#.3g"
    if isinstance(got, Ratio):
        if interval:
            if got.n < 2:  # a deterministic run: no interval to give
                return printed(got.value, spec)
            return _interval(got, spec)
        got = got.value
    if not math.isfinite(got):
        raise ExpressionError(f"{expr} is not a finite number ({got})")
    return printed(got, spec)


@dataclass
class MocapNumbers:
    """The numbers of the real-motion study's stored run (``mocap:`` expressions)."""

    folder: Path

    @cached_property
    def rows(self) -> list[dict]:
        return store.read_rows(self.folder / store.RESULTS, SCHEMA)

    @cached_property
    def comps(self) -> list:
        return comparisons(self.rows, store.read_arrays(self.folder))

    @cached_property
    def vcomps(self) -> list:
        return velocity_comparisons(self.rows, store.read_arrays(self.folder))

    @cached_property
    def counts(self) -> dict[str, int]:
        sets = settings(self.comps)
        under = [s for s in sets if s.lam_under != s.lam_best]
        ab = velocity_counts(self.vcomps)
        return {"settings": len(sets), "beats_tuned": sum(s.beats_tuned for s in sets),
                "under_settings": len(under),
                "helps_under": sum(s.helps_under for s in under),
                "ab_beats_tuned": ab["beats_tuned"], "ab_beats_ssr": ab["beats_ssr"]}

    def _velocity(self, args: Sequence[str]):
        if len(args) != 4:
            raise ExpressionError(f"expected sequence,condition,lam,regularizer, got {args}")
        seq, cond, lam, reg = args
        for v in self.vcomps:
            if (v.sequence, v.condition, v.lam, v.reg) == (seq, cond, float(lam), reg):
                return v
        raise ExpressionError(f"no velocity-aware run {','.join(args)}")

    def _law(self, field: str, source: str, condition: str | None = None) -> float | int:
        attrs = {"truth": "predicted_truth", "stream": "predicted_stream",
                 "truth_variogram": "predicted_truth_variogram",
                 "stream_variogram": "predicted_stream_variogram"}
        if source not in attrs:
            raise ExpressionError(f"expected one of {', '.join(attrs)}, got {source!r}")
        return getattr(agreement(self.comps, attrs[source], condition), field)

    def _shape_factor(self, which: str) -> float:
        """How far the 3D error's ratio is from the deviation's: max(a / b, b / a) over the
        compared rows, its median or its max."""
        f = [max(c.shape_ratio.value / c.to_same.value, c.to_same.value / c.shape_ratio.value)
             for c in self.comps]
        if which not in ("median", "max"):
            raise ExpressionError(f"expected median or max, got {which!r}")
        return float(np.median(f) if which == "median" else np.max(f))

    def _comparison(self, args: Sequence[str]):
        if len(args) != 5:
            raise ExpressionError(f"expected sequence,condition,lam,regularizer,k, got {args}")
        seq, cond, lam, reg, k = args
        for c in self.comps:
            if (c.sequence, c.condition, c.lam, c.reg, c.window) == (seq, cond, float(lam), reg,
                                                                     int(k)):
                return c
        raise ExpressionError(f"no compared run {','.join(args)}")

    def _best(self, seq: str, cond: str) -> float:
        return best_lams(self.rows)[(seq, cond)]

    @cached_property
    def diag(self) -> tuple[list, list]:
        """The diagnostic against measurement: post-hoc records, fed-back rows."""
        from realmotion.diagnostic import fed_back_rows, posthoc_records
        from realmotion.report import base_ids

        arrays = store.read_arrays(self.folder)
        return (posthoc_records(self.rows, arrays),
                fed_back_rows(self.comps, arrays, base_ids(self.rows)))

    def _diag(self, where: str, model: str, field: str) -> int:
        """A count of the diagnostic-against-measurement goals (issue 20)."""
        from realmotion.diagnostic import fed_goal, goals

        models = {"variogram": "diagnosis", "speed": "diagnosis_geodesic"}
        if model not in models:
            raise ExpressionError(f"expected variogram or speed, got {model!r}")
        recs, fed = self.diag
        if where == "posthoc":
            return getattr(goals(recs, models[model]), field)
        if where == "fedback":
            names = ("settings", "identifiable", "ratio_right", "help_right")
            if field not in names:
                raise ExpressionError(f"expected one of {', '.join(names)}, got {field!r}")
            return fed_goal(fed, models[model])[names.index(field)]
        raise ExpressionError(f"expected posthoc or fedback, got {where!r}")

    def value(self, expr: str) -> str:
        """The text of one ``mocap:`` expression (without the prefix)."""
        name, args, spec = _parse(expr)
        baselines = {"same": "to_same", "tuned": "to_tuned", "shape": "shape_ratio"}
        ab_baselines = {"same": "to_same", "tuned": "to_tuned", "ssr": "to_ssr",
                        "shape_tuned": "shape_tuned", "shape_ssr": "shape_ssr"}
        number: dict[str, Callable[[], Any]] = {
            "runs": lambda: len(self.rows),
            "count": lambda: self.counts[args[0]],
            "law_rows": lambda: self._law("rows", *args),
            "law_sign": lambda: self._law("sign_right", *args),
            "law_factor": lambda: self._law("factor", *args),
            "shape_factor": lambda: self._shape_factor(args[0]),
            "best_lam": lambda: self._best(*args),
            "under_lam": lambda: under_smoothed(self._best(*args), MocapConfig.from_json(
                (self.folder / store.CONFIG).read_text(encoding="utf-8")).lams),
            "dev": lambda: float(np.mean([
                r["dev_mean"] for r in self.rows if r["phase"] == "tune"
                and r["regularizer"] == "none" and (r["sequence"], r["condition"], r["lam"])
                == (args[0], args[1], float(args[2]))] or [math.nan])),
            "ci": lambda: getattr(self._comparison(args[:5]), baselines[args[5]]),
            "ratio": lambda: getattr(self._comparison(args[:5]), baselines[args[5]]),
            "ab": lambda: getattr(self._velocity(args[:4]), ab_baselines[args[4]]),
            "ab_ratio": lambda: getattr(self._velocity(args[:4]), ab_baselines[args[4]]),
            "ab_index": lambda: self._velocity(args).tracking_index,
            "msd": lambda: self._comparison(args).measured_msd,
            "predicted_truth": lambda: self._comparison(args).predicted_truth,
            "predicted_stream": lambda: self._comparison(args).predicted_stream,
            "diag": lambda: self._diag(*args),
        }
        if name not in number:
            raise ExpressionError(f"unknown name mocap:{name}; expected one of "
                                  f"{', '.join(number)}")
        try:
            got = number[name]()
        except ExpressionError:
            raise
        except (KeyError, IndexError, ValueError, TypeError) as exc:
            raise ExpressionError(f"mocap:{expr}: {type(exc).__name__} {exc}") from None
        if name in ("best_lam", "under_lam"):
            return format(got, spec or "g")
        return _formatted(got, spec, f"mocap:{expr}", interval=name in ("ci", "ab"))


def render(text: str, numbers: Numbers, where: str = "") -> tuple[str, list[str]]:
    """``text`` with every marked text rewritten; and the markers whose text changed.

    A marked text that another machine wrote is kept when it is what these
    results print after a move within the cross-machine tolerance
    (``cross_machine.RTOL``): a last digit flipped at a rounding boundary is not
    a change.

    Raises
    ------
    ExpressionError
        A marker's expression cannot be evaluated (``where``:line named).
    """
    changed = []

    def one(m: re.Match) -> str:
        line = text.count("\n", 0, m.start()) + 1
        try:
            new = numbers.value(m["expr"])
        except ExpressionError as exc:
            raise ExpressionError(f"{where}:{line}: {exc}") from None

        def moved() -> list[str]:
            texts = []
            for rel in (-cross_machine.RTOL, cross_machine.RTOL):
                with _moved(rel):
                    texts.append(numbers.value(m["expr"]))
            return texts

        if new != m["text"]:
            if not cross_machine.printed_differences(new, m["text"], name=where,
                                                     alternatives=moved):
                return m[0]
            changed.append(f"{where}:{line}: {m['expr']} is {new!r}, the text says "
                           f"{m['text']!r}")
        return f"<!--={m['expr']}-->{new}<!--/-->"

    return MARKER.sub(one, text), changed


def doc_files(root: Path = ROOT) -> list[Path]:
    """The files whose markers are kept: README.md and docs/*.md."""
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def parser() -> cli.StudyParser:
    p = cli.StudyParser(
        prog="docs_numbers.py",
        description="Write the numbers the docs quote from the stored results of the "
                    "default sweep and of the real-motion study (the markers of README.md "
                    "and docs/*.md).")
    p.add_argument("--results", default=str(STORED),
                   help=f"the stored results folder (default: {STORED})")
    p.add_argument("--mocap-results", default=str(MOCAP_STORED),
                   help=f"the stored results folder of the real-motion study (default: "
                        f"{MOCAP_STORED}); its numbers are the 'mocap:' markers")
    p.add_argument("--check", action="store_true",
                   help="write nothing; exit 1 if a marked number differs from the results")
    return p


def main(argv: list[str] | None = None) -> int:
    """Rewrite (or ``--check``) the docs' marked numbers; 0, 1 (differences) or 2."""

    def body() -> int:
        args = parser().parse_args(argv)
        folder = Path(args.results)
        if not folder.is_absolute():
            folder = ROOT / folder
        if not (folder / store.CONFIG).is_file():
            raise cli.UsageError(f"--results: expected a results folder, {folder} has "
                                       f"no {store.CONFIG}")
        mocap_folder = Path(args.mocap_results)
        if not mocap_folder.is_absolute():
            mocap_folder = ROOT / mocap_folder
        numbers = Numbers(folder, mocap_folder)
        changed = []
        for path in doc_files():
            text = path.read_text(encoding="utf-8")
            with cli.usage_errors():
                new, diff = render(text, numbers, str(path.relative_to(ROOT)))
            changed += diff
            if diff and not args.check:
                path.write_text(new, encoding="utf-8")
        for line in changed:
            print(line)
        if args.check:
            return 1 if changed else 0
        print(f"{len(changed)} numbers rewritten from {folder}")
        return 0

    return cli.run_main("docs_numbers.py", body)


if __name__ == "__main__":
    sys.exit(main())
