"""The docs' numbers are the stored default run's, and the stored run is what the code makes.

``docs/results/drift_sweep/`` is the default run's results folder; the numbers
of README.md and docs/*.md that a run produces are written from it by
``experiments/docs_numbers.py``. These tests need no full sweep: they check the
docs against the folder, the folder's summary and figures against the report,
and the folder's rows against the code with one seed per setting (a fifth of
the runs). ``SWEEP_FULL_RERUN=1`` adds the full default run (about a minute on two
cores), compared byte for byte.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib import image as mpimg
from PIL import Image

import docs_numbers
import sweep.cells
import sweep.schema
from studykit import cross_machine, store
from sweep.plan import SweepConfig, build_cells
from sweep.schema import SWEEP

ROOT = Path(__file__).resolve().parents[1]
STORED = ROOT / docs_numbers.STORED
SCRIPT = ROOT / "experiments" / "drift_sweep.py"
RUN_FILES = ("config.json", "results.csv", "arrays.npz")
REMAKE_REPORT = "remake them: python experiments/drift_sweep.py --report-only --out " + str(
    docs_numbers.STORED)
RERUN = (f"rerun it: python experiments/drift_sweep.py --out {docs_numbers.STORED} --overwrite"
         f", then python experiments/docs_numbers.py")

# --report-only in a process where running a cell fails: the report may read results only.
_REPORT_ONLY = """
import sys
import drift_sweep, sweep.cells
def no_simulation(cell):
    raise AssertionError("the report ran a cell")
sweep.cells.simulate = no_simulation
sys.exit(drift_sweep.main(sys.argv[1:]))
"""


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT / "experiments")}


def test_the_stored_folder_is_a_finished_default_run() -> None:
    assert (STORED / "config.json").read_text(encoding="utf-8") == SweepConfig().to_json()
    cells = build_cells(SweepConfig())
    store.check_finished(STORED, [c.cell_id for c in cells],
                         {c.cell_id: c.keep for c in cells if c.keep}, SWEEP)
    assert sorted(p.name for p in STORED.iterdir()) == sorted(
        [*RUN_FILES, "summary.md", "figures"])


def test_every_marked_number_is_the_stored_results(capsys) -> None:
    assert docs_numbers.main(["--check"]) == 0, (
        capsys.readouterr().out + "\nwrite them: python experiments/docs_numbers.py")
    counts = {p.name: len(docs_numbers.MARKER.findall(p.read_text(encoding="utf-8")))
              for p in docs_numbers.doc_files()}
    assert counts["experiments.md"] >= 60 and counts["README.md"] >= 5, counts
    assert counts["real_motion.md"] >= 30, counts  # the real-motion study's (mocap:)


def test_a_wrong_number_is_found_and_rewritten() -> None:
    numbers = docs_numbers.Numbers(STORED)
    runs = (STORED / "results.csv").read_text().count("\n") - 1  # the header is no run
    new, changed = docs_numbers.render("x <!--=runs-->1950<!--/--> runs\n", numbers, "t.md")
    assert new == f"x <!--=runs-->{runs}<!--/--> runs\n"
    assert changed == [f"t.md:1: runs is '{runs}', the text says '1950'"]
    value = numbers.value
    assert value("ci(study=main,loop=open,drift=iid,regularizer=ssr(dot,linear,raw))") == (
        "0.497 [0.486, 0.507]")
    assert value("ratio(study=main,loop=open,drift=iid,regularizer=ssr(dot,linear,raw)):.2f"
                 ) == "0.50"
    for bad, message in [
        ("ratio(study=main)", r"selects \d+ settings, expected one"),
        ("ratio(study=main,colour=red)", r"expected column=value with a column"),
        ("mean(bogus,study=long,loop=attention-gated)", r"expected 'ratio' or a numeric"),
        ("nonsense", r"unknown name 'nonsense'"),
        ("ratio(study=main", r"unbalanced parentheses"),
    ]:
        with pytest.raises(docs_numbers.ExpressionError, match=message):
            value(bad)


def _software(png: Path) -> str:
    with Image.open(png) as im:
        return str(im.info.get("Software", ""))


def _report(folder: Path, *extra: str) -> subprocess.CompletedProcess:
    """``--report-only`` on ``folder`` in a process where running a cell fails."""
    proc = subprocess.run([sys.executable, "-c", _REPORT_ONLY, "--report-only", *extra,
                           "--out", str(folder)], cwd=ROOT, env=_env(), capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return proc


def _copy_run(src: Path, dst: Path) -> Path:
    dst.mkdir(parents=True)
    for name in RUN_FILES:
        shutil.copy(src / name, dst / name)
    return dst


def _moved_summaries(scratch: Path, src: Path = STORED) -> list[str]:
    """The summaries of the stored results moved up and down within the tolerance."""
    texts = []
    for direction in (1, -1):
        moved = cross_machine.nudged_copy(src, scratch / f"moved{direction:+d}", SWEEP,
                                          direction=direction)
        _report(moved, "--no-figures")
        texts.append((moved / "summary.md").read_text(encoding="utf-8"))
    return texts


def report_differences(made: Path, stored: Path, scratch: Path) -> list[cross_machine.Difference]:
    """How a report made from ``stored``'s results (in ``made``) disagrees with ``stored``'s
    own summary and figures, under the cross-machine contract (docs/experiments.md)."""
    diffs = cross_machine.printed_differences(
        (made / "summary.md").read_text(encoding="utf-8"),
        (stored / "summary.md").read_text(encoding="utf-8"),
        name="summary.md", alternatives=lambda: _moved_summaries(scratch, stored))
    names = sorted(p.name for p in (made / "figures").glob("*.png"))
    want = sorted(p.name for p in (stored / "figures").glob("*.png"))
    if names != want:
        diffs.append(cross_machine.Difference("figures", f"{names} against {want}"))
    for name in sorted(set(names) & set(want)):
        new, old = made / "figures" / name, stored / "figures" / name
        if _software(old) == _software(new):  # the same matplotlib: the same picture
            diffs += cross_machine.image_differences(new, old)
        else:  # another version hints and places text a little differently
            a, b = mpimg.imread(new), mpimg.imread(old)
            if a.shape != b.shape or float(np.mean(np.abs(a - b))) >= 0.02:
                diffs.append(cross_machine.Difference(
                    name, f"drawn by {_software(new)!r}, stored by {_software(old)!r}, and "
                          f"not the same picture"))
    return diffs


def _rewrite(folder: Path, change) -> None:
    """Apply ``change(rows)`` to a copy's results.csv in place."""
    rows = store.read_rows(folder / "results.csv", SWEEP)
    change(rows)
    store.write_rows(folder / "results.csv", rows, SWEEP)


def _one_ulp_up(rows: list[dict]) -> None:
    """Every measurement that is not a count one ulp up: another machine's last bits."""
    for row in rows:
        for col in sorted(sweep.schema.SWEEP.measured):
            if not row[col].is_integer():
                row[col] = float(np.nextafter(row[col], np.inf))


def _last_bit(a: np.ndarray, toward: float) -> np.ndarray:
    """Every float of ``a`` that is not a whole number (a count, a flag) one ulp moved."""
    if a.dtype.kind != "f":
        return a
    return np.where(a == np.round(a), a, np.nextafter(a, toward))


@pytest.fixture(scope="module")
def remade(tmp_path_factory) -> dict[str, Path]:
    """Reports made from the stored results: as stored, with last-bit noise, with a change.

    ``noise``: every measured float of ``results.csv`` and ``arrays.npz`` moved by
    one ulp (``np.nextafter``), as another machine's last bits would. ``changed``: one
    measurement of the main study 1 % higher, and the memory study's step
    responses (the memory figure's curves) moved by up to 0.05.
    """
    base = tmp_path_factory.mktemp("remade")
    out = {"stored": _copy_run(STORED, base / "stored")}
    noise = _copy_run(STORED, base / "noise")
    _rewrite(noise, _one_ulp_up)
    arrays = store.read_npz(STORED / "arrays.npz")
    store.write_npz(noise / "arrays.npz", {k: _last_bit(v, np.inf) for k, v in arrays.items()})
    out["noise"] = noise
    changed = _copy_run(STORED, base / "changed")

    def one_percent(rows):
        target = next(r for r in rows if r["study"] == "main" and r["loop"] == "open"
                      and r["drift"] == "iid" and r["regularizer"] == "ssr(dot,linear,raw)")
        target["dev_mean"] *= 1.01

    _rewrite(changed, one_percent)
    # A bump of up to 0.05 that keeps each response's start and its settled value of 1.
    store.write_npz(changed / "arrays.npz", {
        k: v + 0.2 * v * (1 - v) if k.endswith("/step_response") else v
        for k, v in arrays.items()})
    out["changed"] = changed
    out["stdout"] = _report(out["stored"]).stdout
    for name in ("noise", "changed"):
        _report(out[name])
    out["scratch"] = base
    return out


def test_the_stored_summary_and_figures_are_what_the_report_makes(remade) -> None:
    diffs = report_differences(remade["stored"], STORED, remade["scratch"] / "s")
    assert not diffs, f"{cross_machine.describe(diffs)}; {REMAKE_REPORT}"
    # What the terminal shows of the default run: one line per claim, each under 100.
    lines = remade["stdout"].splitlines()
    verdicts = lines[: lines.index("")]
    assert verdicts[0].startswith("claim  verdict") and len(verdicts) == 11  # 10 claims
    assert all(len(ln) < 100 for ln in verdicts), max(verdicts, key=len)


def test_last_bit_noise_in_the_stored_results_passes_the_report_check(remade) -> None:
    # Every stored float one ulp up: what another machine's arithmetic does to the inputs
    # of the report. The summary and figures made from them still pass.
    diffs = report_differences(remade["noise"], STORED, remade["scratch"] / "n")
    assert not diffs, cross_machine.describe(diffs)


def test_a_real_change_fails_the_report_check_and_says_where(remade) -> None:
    diffs = report_differences(remade["changed"], STORED, remade["scratch"] / "c")
    text = cross_machine.describe(diffs, limit=50)
    # The one deviation 1 % higher moves its setting's ratio over five seeds by 0.2 %: the
    # summary prints another number, and the line is named...
    assert re.search(r"summary\.md:\d+: prints \d\.\d+ against \d\.\d+", text), text
    # ...and the memory figure's curves move: the file, the region and the size are named.
    memory = [d for d in diffs if d.where.endswith("memory.png")]
    assert len(memory) == 1, text
    assert re.fullmatch(r"\d+ of \d+ channel values differ \(largest \d+ levels of 255; "
                        r"allowed 2, and at most 0\.5% of them\) in rows \d+ to \d+, "
                        r"columns \d+ to \d+", memory[0].what), memory[0].what


OTHER_MACHINE = ROOT.parent / "shared" / "data" / "other-machine"
#: The stored figures that the other machine's copies were remade from (their sha256).
OTHER_MACHINE_PAIRS = {
    "memory.png": "98c2e64e24715162158d70103e03279c95dff45afffd0c87d9bcc04ef8a57652",
    "phase_attention.png": "6b4ead6cd9287c520cf662c4cfa499f5194870d59d2840dfd1f0ae54502c68b3",
}


OTHER_MACHINE_SUMMARY = "52ddd84279c8f0dd4fa87fd03e41f15785673f086041e916577569950c532a0b"


def test_figures_remade_on_another_machine_pass_and_a_moved_pixel_block_fails(
        tmp_path: Path) -> None:
    # A real pair: the report remade on an AMD EPYC (OpenBLAS Haswell kernel) from the stored
    # results; its figures differ from the stored ones in their bytes, by one level of 255
    # in a few dozen channel values. Where the shared copy is absent, the same kind of
    # difference is made here: one pixel one level off.
    pairs = []
    for name, digest in OTHER_MACHINE_PAIRS.items():
        stored = STORED / "figures" / name
        theirs = OTHER_MACHINE / name
        if theirs.is_file() and hashlib.sha256(stored.read_bytes()).hexdigest() == digest:
            assert theirs.read_bytes() != stored.read_bytes()
            pairs.append((theirs, stored))
    stored = STORED / "figures" / "memory.png"
    with Image.open(stored) as im:
        px = np.asarray(im.convert("RGBA")).copy()
    one = px.copy()
    one[100, 200, 0] = one[100, 200, 0] ^ 1  # one channel of one pixel, one level
    Image.fromarray(one).save(tmp_path / "one_level.png")
    pairs.append((tmp_path / "one_level.png", stored))
    for new, old in pairs:
        assert not cross_machine.image_differences(new, old), new
    # Three levels in one pixel, or a block of the picture moved, fail, and say where.
    three = px.copy()
    three[100, 200, :3] = np.clip(three[100, 200, :3].astype(int) - 3, 0, 255)
    Image.fromarray(three).save(tmp_path / "three.png")
    diffs = cross_machine.image_differences(tmp_path / "three.png", stored)
    assert len(diffs) == 1 and "in rows 100 to 100, columns 200 to 200" in diffs[0].what, diffs
    moved = px.copy()
    moved[50:150, 300:600] = px[52:152, 300:600]  # a band of the plot two pixels up
    Image.fromarray(moved).save(tmp_path / "moved.png")
    diffs = cross_machine.image_differences(tmp_path / "moved.png", stored)
    assert len(diffs) == 1 and str(tmp_path / "moved.png") in str(diffs[0]), diffs
    Image.fromarray(px[:-1]).save(tmp_path / "smaller.png")
    diffs = cross_machine.image_differences(tmp_path / "smaller.png", stored)
    assert diffs and "size 1265 x 505 px against 1265 x 506 px" in diffs[0].what, diffs


def test_the_other_machines_summary_passes() -> None:
    theirs, ours = OTHER_MACHINE / "summary.md", STORED / "summary.md"
    if not theirs.is_file():
        pytest.skip(f"the other machine's summary is not at {OTHER_MACHINE}")
    if hashlib.sha256(ours.read_bytes()).hexdigest() != OTHER_MACHINE_SUMMARY:
        pytest.skip("the stored summary is no longer the one the other machine remade")
    diffs = cross_machine.printed_differences(
        theirs.read_text(encoding="utf-8"), (STORED / "summary.md").read_text(encoding="utf-8"),
        name="summary.md")
    assert not diffs, cross_machine.describe(diffs)


def test_the_docs_show_the_stored_figures() -> None:
    text = (ROOT / "docs" / "experiments.md").read_text(encoding="utf-8")
    shown = re.findall(r"!\[[^\]]*\]\(results/drift_sweep/figures/([\w.]+)\)", text)
    assert sorted(shown) == sorted(p.name for p in (STORED / "figures").glob("*.png"))


def run_differences(fresh: Path, stored: Path = STORED) -> list[cross_machine.Difference]:
    """How the rows and arrays of the run in ``fresh`` disagree with the stored ones of the
    same cells, within the cross-machine tolerance (docs/experiments.md)."""
    rows = {r["cell_id"]: r for r in store.read_rows(fresh / "results.csv", SWEEP)}
    want = {r["cell_id"]: r for r in store.read_rows(stored / "results.csv", SWEEP)}
    return (cross_machine.row_differences(rows, want, sweep.schema.NUMERIC)
            + cross_machine.array_differences(store.read_npz(fresh / "arrays.npz"),
                                              store.read_npz(stored / "arrays.npz")))


@pytest.fixture(scope="module")
def one_seed_run(tmp_path_factory) -> Path:
    # One seed per setting: every setting of the default run, a fifth of its runs. A row
    # is a pure function of its run, whatever the number of seeds beside it.
    out = tmp_path_factory.mktemp("seed0") / "run"
    one_seed = ["--seeds", "1", "--memory-seeds", "1", "--phase-seeds", "1", "--diag-seeds", "1"]
    proc = subprocess.run([sys.executable, str(SCRIPT), *one_seed, "--no-figures",
                           "--quiet", "--out", str(out)], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return out


def test_the_stored_rows_are_what_the_code_computes(one_seed_run: Path) -> None:
    fresh = store.read_rows(one_seed_run / "results.csv", SWEEP)
    stored = store.read_rows(STORED / "results.csv", SWEEP)
    assert len(fresh) == len({re.sub(r"\|seed=\d+", "", r["cell_id"]) for r in stored})
    diffs = run_differences(one_seed_run)
    assert not diffs, f"{cross_machine.describe(diffs)}; {RERUN}"


def test_the_row_check_passes_last_bit_noise_and_fails_a_real_change(
        one_seed_run: Path, tmp_path: Path) -> None:
    noise = shutil.copytree(one_seed_run, tmp_path / "noise")
    _rewrite(noise, _one_ulp_up)
    arrays = store.read_npz(noise / "arrays.npz")
    store.write_npz(noise / "arrays.npz", {k: _last_bit(v, -np.inf) for k, v in arrays.items()})
    assert not run_differences(noise)
    changed = shutil.copytree(one_seed_run, tmp_path / "changed")
    cell = "main|open|smooth|iid=0.02|ssr(dot,linear,raw)|k=8|v=0.01|T=200|s=1|n=16|r=2|seed=0"

    def one_percent(rows):
        row = next(r for r in rows if r["cell_id"] == cell)
        row["dev_mean"] *= 1.01

    _rewrite(changed, one_percent)
    key = next(k for k in arrays if k.endswith("/step_response"))
    arrays[key] = arrays[key] * np.where(np.arange(arrays[key].size) == 7, 1.01, 1.0)
    store.write_npz(changed / "arrays.npz", arrays)
    diffs = run_differences(changed)
    assert [d.where for d in diffs] == [f"results.csv row {cell} column dev_mean",
                                        f"arrays.npz[{key}]"], diffs
    assert re.fullmatch(r"\S+ against \S+ \(relative difference 0\.0099\)", diffs[0].what)
    assert diffs[1].what.startswith("1 of "), diffs[1].what
    assert ", the first at (7,): " in diffs[1].what, diffs[1].what


@pytest.mark.skipif(not os.environ.get("SWEEP_FULL_RERUN"),
                    reason="the full default sweep; set SWEEP_FULL_RERUN=1")
def test_a_full_rerun_agrees_with_the_stored_results(tmp_path: Path) -> None:
    out = tmp_path / "full"
    proc = subprocess.run([sys.executable, str(SCRIPT), "--quiet", "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr
    # The configuration holds no measurement: the same bytes on every machine.
    diff = cross_machine.byte_difference((out / "config.json").read_bytes(),
                                         (STORED / "config.json").read_bytes(), "config.json")
    assert diff is None, diff
    diffs = run_differences(out) + report_differences(out, STORED, tmp_path / "scratch")
    assert not diffs, f"{cross_machine.describe(diffs)}; {RERUN}"


def test_the_stored_figures_come_from_one_drawing() -> None:
    # All remade together by one matplotlib (its version is in each PNG), not a mix.
    versions = {_software(p) for p in (STORED / "figures").glob("*.png")}
    assert len(versions) == 1 and next(iter(versions)).startswith("Matplotlib"), versions


def test_no_line_starts_with_a_marker() -> None:
    # Markdown reads a line that starts with "<!--" as raw HTML: the paragraph breaks there
    # and its mathematics is not rendered.
    bad = [f"{p.name}:{i}" for p in docs_numbers.doc_files()
           for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
           if line.startswith("<!--")]
    assert not bad, f"move the line break before these markers: {bad}"
