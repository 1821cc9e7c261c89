"""Mutation testing of the sweep statistics and the package cores with mutmut 3.

Run from the repository root, with the ``dev`` extra installed::

    HYPOTHESIS_PROFILE=ci python tools/mutation.py stats
    HYPOTHESIS_PROFILE=ci python tools/mutation.py manifold selfexpr theory

Each target is run in a scratch copy of the working tree (``--work``, default
``/tmp/grassmann-mutation/TARGET``), never in the repository: mutmut writes a
``mutants/`` folder beside the ``pyproject.toml`` it reads. In the copy,
``experiments/`` is laid out as ``src/``, one of the source folders mutmut puts
on ``sys.path`` itself, so that the module name mutmut derives from a file's
path (``sweep_stats``) is the one the tests import (``import sweep_stats``,
through pytest's ``pythonpath``). The ``[tool.mutmut]`` table of
``pyproject.toml`` holds the settings common to every target; this script adds
each target's ``source_paths`` and test files. mutmut then runs, for each
mutant, only the tests of that selection that called the mutated function.

The script prints, and writes to ``WORK/summary.json``, the count per status
(killed, survived, no tests, timeout, ...) per mutated file and, for each
survivor, its ``file:line`` and diff (``WORK/survivors.md``). CI does not run it.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: target -> (files to mutate, in the scratch layout; test files that may kill them)
TARGETS: dict[str, tuple[list[str], list[str]]] = {
    "stats": (
        ["src/sweep_stats.py", "src/sweep_claims.py"],
        ["tests/test_sweep_stats.py", "tests/test_sweep_claims.py"],
    ),
    "manifold": (["grassmann_ssr/manifold.py"], ["tests/test_manifold.py"]),
    "selfexpr": (["grassmann_ssr/selfexpr.py"], ["tests/test_selfexpr.py"]),
    "theory": (["grassmann_ssr/theory.py"], ["tests/test_theory.py"]),
}


def _scratch(target: str, work: Path, deselect: list[str] = ()) -> None:
    """A copy of the working tree (tracked and untracked, not ignored) laid out for mutmut.

    ``deselect``: pytest node-id prefixes left out of the target's tests (``--deselect``).
    A mutant that a left-out test alone would kill then counts as a survivor, so a score
    measured that way is a lower bound of the score with every test.
    """
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    files = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT, check=True, capture_output=True).stdout.decode().split("\0")
    for name in filter(None, files):
        src = ROOT / name
        if not src.is_file():
            continue
        dst = work / ("src" + name[len("experiments"):] if name.startswith("experiments/")
                      else name)
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dst)
    sources, tests = TARGETS[target]
    pyproject = work / "pyproject.toml"
    text = pyproject.read_text(encoding="utf-8")
    head = "[tool.mutmut]\n"
    assert text.count(head) == 1, "pyproject.toml needs one [tool.mutmut] table"
    tests = [*tests, *(f"--deselect={d}" for d in deselect)]
    table = (f"source_paths = {json.dumps(sources)}\n"
             f"pytest_add_cli_args_test_selection = {json.dumps(tests)}\n")
    pyproject.write_text(text.replace(head, head + table), encoding="utf-8")


def _summarise(work: Path) -> dict:
    """Counts per status and the survivors (file, line, diff) from mutmut's ``.meta`` files.

    Runs inside ``work`` (mutmut reads its configuration from the current folder), in a
    process of its own: ``python tools/mutation.py --summarise WORK``.
    """
    os.chdir(work)
    from mutmut.__main__ import get_diff_for_mutant
    from mutmut.stats import status_by_exit_code as status

    out: dict = {"files": {}, "survivors": [], "status_by_key": {}}
    for meta in sorted(Path("mutants").rglob("*.py.meta")):
        data = json.loads(meta.read_text(encoding="utf-8"))
        rel = str(meta.relative_to("mutants"))[: -len(".meta")]
        counts = Counter(status[c] for c in data["exit_code_by_key"].values())
        out["files"][rel] = dict(sorted(counts.items()))
        out["status_by_key"][rel] = {k: status[c] for k, c in data["exit_code_by_key"].items()}
        for key, code in data["exit_code_by_key"].items():
            if status[code] in ("survived", "no tests", "suspicious"):
                span = data["source_span_by_key"].get(key) or [0]
                out["survivors"].append({"file": rel, "line": span[0], "key": key,
                                         "status": status[code],
                                         "diff": get_diff_for_mutant(key, path=rel)})
    return out


def _source_digests(target: str) -> dict[str, str]:
    """SHA-256 of each mutated file of ``target`` (in the scratch layout's names)."""
    out = {}
    for rel in TARGETS[target][0]:
        name = "experiments" + rel[len("src"):] if rel.startswith("src/") else rel
        out[rel] = hashlib.sha256((ROOT / name).read_bytes()).hexdigest()
    return out


#: Verdicts that a rerun of survivors runs again (a partial run also leaves "not checked").
RERUN = ("survived", "no tests", "suspicious", "not checked")


def _rerun_keys(previous: dict) -> list[str]:
    """The mutants of ``previous`` to run again: its survivors and those it did not check."""
    return [k for by_key in previous["status_by_key"].values()
            for k, st in by_key.items() if st in RERUN]


def _merge_rerun(previous: dict, rerun: dict) -> dict:
    """The counts after running again only the survivors (and unchecked mutants) of ``previous``.

    Every other mutant keeps its verdict: the source is the same and the tests were only
    added to, so a mutant a test killed is still killed. Each rerun mutant takes the verdict
    of the rerun (still "not checked" if the rerun did not reach it).
    """
    files, by_key = {}, {}
    for f, old in previous["status_by_key"].items():
        new = rerun["status_by_key"].get(f, {})
        by_key[f] = {k: (new.get(k, "not checked") if st in RERUN else st)
                     for k, st in old.items()}
        files[f] = dict(sorted(Counter(by_key[f].values()).items()))
    out = dict(rerun)
    out["files"], out["status_by_key"] = files, by_key
    return out


def run(target: str, work: Path, max_children: int | None,
        previous: dict | None = None, deselect: list[str] = ()) -> dict:
    """Mutate one target in a scratch copy at ``work``; the summary.

    With ``previous`` (the ``summary.json`` of an earlier full run of the same source),
    only that run's survivors are run again, and the counts are merged.
    """
    digests = _source_digests(target)
    if previous is not None and previous.get("source_sha256") != digests:
        raise SystemExit(f"{target}: the mutated source changed since the previous run; "
                         "a rerun of its survivors would not be a score (run it in full)")
    names = _rerun_keys(previous) if previous is not None else []
    if previous is not None and not names:
        raise SystemExit(f"{target}: the previous run left no survivors to rerun")
    _scratch(target, work, deselect)
    env = {**os.environ, "HYPOTHESIS_PROFILE": os.environ.get("HYPOTHESIS_PROFILE", "ci")}
    cmd = [sys.executable, "-m", "mutmut", "run"]
    if max_children:
        cmd += ["--max-children", str(max_children)]
    cmd += names
    t0 = time.perf_counter()
    with open(work / "mutmut.log", "w", encoding="utf-8") as log:
        proc = subprocess.run(cmd, cwd=work, env=env, stdout=log, stderr=subprocess.STDOUT)
    wall = time.perf_counter() - t0
    res = subprocess.run([sys.executable, __file__, "--summarise", str(work)], check=True,
                         capture_output=True, text=True)
    summary = {"target": target, "wall_s": round(wall, 1), "returncode": proc.returncode,
               "source_sha256": digests, "deselected": list(deselect),
               **json.loads(res.stdout)}
    if previous is not None:
        summary = _merge_rerun(previous, summary)
        summary["rerun_of_survivors"] = {"previous_wall_s": previous.get("wall_s"),
                                         "rerun": len(_rerun_keys(previous))}
    (work / "summary.json").write_text(json.dumps(summary, indent=1), encoding="utf-8")
    lines = [f"# {target}: surviving mutants", ""]
    for s in summary["survivors"]:
        lines += [f"## {s['file']}:{s['line']} {s['key']} ({s['status']})", "", "```diff",
                  s["diff"].rstrip(), "```", ""]
    (work / "survivors.md").write_text("\n".join(lines), encoding="utf-8")
    return summary


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--summarise"]:
        print(json.dumps(_summarise(Path(argv[1]))))
        return 0
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("targets", nargs="+", choices=sorted(TARGETS))
    p.add_argument("--work", type=Path, default=Path("/tmp/grassmann-mutation"),
                   help="scratch folder; each target runs in WORK/TARGET")
    p.add_argument("--max-children", type=int, default=None,
                   help="parallel mutant workers (mutmut's default: the CPU count)")
    p.add_argument("--rerun-survivors", type=Path, default=None, metavar="SUMMARY",
                   help="run only the survivors (and unchecked mutants) of SUMMARY (the "
                        "summary.json of an earlier run of the same, unchanged source; tests "
                        "only added since) and merge the counts; one target")
    p.add_argument("--deselect", action="append", default=[], metavar="NODEID",
                   help="leave out the tests with this pytest node-id prefix (repeatable): "
                        "the score is then a lower bound of the score with every test")
    args = p.parse_args(argv)
    previous = None
    if args.rerun_survivors is not None:
        if len(args.targets) != 1:
            p.error("--rerun-survivors takes one target")
        previous = json.loads(args.rerun_survivors.read_text(encoding="utf-8"))
        if previous.get("target") != args.targets[0]:
            p.error(f"--rerun-survivors: {args.rerun_survivors} is not a summary of "
                    f"{args.targets[0]}")
    for target in args.targets:
        s = run(target, args.work / target, args.max_children, previous, args.deselect)
        print(f"{target}: {s['wall_s']} s (mutmut exit {s['returncode']})")
        for f, counts in s["files"].items():
            killed = counts.get("killed", 0) + counts.get("timeout", 0)
            total = sum(counts.values())
            print(f"  {f}: {killed} / {total} killed  {counts}")
        print(f"  survivors: {args.work / target / 'survivors.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
