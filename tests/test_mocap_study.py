"""The real-motion study: experiments/mocap_study.py runs, reproduces, resumes, refuses bad input.

The runs use two small deforming sequences written here as ``.mat`` files of the
benchmark's format; the shared CMU-mocap sequences are used when present
(``GRASSMANN_SSR_NRSFM``, else ``<checkout>/../shared/data/nrsfm``) and that test
is skipped with the reason otherwise. The study's pure parts (the best and the
under-smoothed memory, the 3D error, the law's predictions) are checked against
independent computations.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import scipy.io

import mocap_study
import realmotion.cells
import realmotion.report
import realmotion.study
from grassmann_ssr import theory
from nrsfm_synthetic import deforming_sequence
from realmotion.cells import MocapCell, MocapConfig, best_lams, shape_errors, under_smoothed
from studykit import cross_machine, store
from studykit.stats import Ratio

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "experiments" / "mocap_study.py"
QUICK = ["--quick", "--quiet", "--no-figures"]
OUTPUTS = ("results.csv", "arrays.npz", "config.json")




@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    """A folder of two synthetic sequences (P and F differ; neither has ``Rs``)."""
    folder = tmp_path_factory.mktemp("nrsfm")
    scipy.io.savemat(folder / "bend.mat", deforming_sequence(10, 150, seed=1))
    scipy.io.savemat(folder / "wave.mat", deforming_sequence(14, 130, seed=2))
    return folder


def _run(args: list[str], out: Path, data: Path | None, **kw) -> subprocess.CompletedProcess:
    extra = ["--data", str(data)] if data is not None else []
    return subprocess.run([sys.executable, str(SCRIPT), *extra, *args, "--out", str(out)],
                          capture_output=True, text=True, cwd=ROOT, timeout=300, **kw)


def _same_outputs(a: Path, b: Path, names=OUTPUTS) -> None:
    # Same machine, same environment: the same bytes (described, not diffed, on failure).
    for name in names:
        diff = cross_machine.byte_difference((a / name).read_bytes(), (b / name).read_bytes(),
                                             name)
        assert diff is None, diff


def _refused(args: list[str], capsys) -> str:
    """Run mocap_study.main in this process (a refusal comes before any work); its error."""
    assert mocap_study.main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("mocap_study.py: error: ") and err.count("\n") == 1, (
        f"expected a one-line error, got {err!r}")
    return err


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory, data: Path) -> Path:
    """The --quick run on the synthetic folder, with figures (read only)."""
    out = tmp_path_factory.mktemp("quick")
    proc = _run(["--quick", "--jobs", "1"], out, data)
    assert proc.returncode == 0, proc.stderr
    return out


# --------------------------------------------------------------------------- a run
def test_quick_run_writes_every_output(quick_run: Path, data: Path) -> None:
    for name in ("results.csv", "arrays.npz", "config.json", "summary.md",
                 "figures/deviation_over_time.png", "figures/ratio_vs_lam.png"):
        assert (quick_run / name).is_file(), name
    assert not (quick_run / store.CELL_ARRAYS).exists()
    cfg = MocapConfig.from_json((quick_run / "config.json").read_text(encoding="utf-8"))
    assert cfg.sequences == ("bend", "wave")
    # The configuration names the data by their bytes: each file's sha256.
    import hashlib

    assert cfg.digests == tuple(hashlib.sha256((data / f"{s}.mat").read_bytes()).hexdigest()
                                for s in cfg.sequences)


def test_the_plan_tunes_then_compares_at_the_best_and_an_under_smoothed_lam(
        quick_run: Path) -> None:
    cfg = MocapConfig.from_json((quick_run / "config.json").read_text(encoding="utf-8"))
    rows = store.read_rows(quick_run / "results.csv", realmotion.cells.SCHEMA)
    tune = [r for r in rows if r["phase"] == "tune"]
    # Per sequence and condition: the model alone at every lam, and SSR dot raw k=8 too.
    per = len(cfg.sequences) * len(cfg.conditions) * len(cfg.lams)
    assert sum(r["regularizer"] == "none" for r in tune) == per
    assert sum(r["regularizer"] == realmotion.cells.CURVE_REG for r in tune) == per
    for seq in cfg.sequences:
        for cond in cfg.conditions:
            alone = {r["lam"]: r["dev_mean"] for r in tune if r["regularizer"] == "none"
                     and (r["sequence"], r["condition"]) == (seq, cond)}
            best = min(alone, key=alone.get)  # one seed in --quick: the mean is the value
            compared = {r["lam"] for r in rows if r["phase"] == "compare"
                        and (r["sequence"], r["condition"]) == (seq, cond)}
            assert compared == {best, under_smoothed(best, cfg.lams)}
    # The rows hold the frames after the cut and each sequence's own P.
    assert {(r["sequence"], r["P"], r["F"]) for r in rows} == {("bend", 10.0, 120.0),
                                                               ("wave", 14.0, 120.0)}
    for r in rows:
        assert 0 <= r["shape_err"] <= 1 and 0 <= r["dev_mean"] <= math.sqrt(3)
        assert all(math.isfinite(r[c]) for c in ("msd", "dev_final", "truth_speed"))
        assert r["msd"] >= r["dev_mean"] ** 2 * (1 - 1e-12)  # Jensen: E d^2 >= (E d)^2


def test_same_seed_gives_identical_bytes_and_jobs_do_not_matter(tmp_path: Path,
                                                                quick_run: Path,
                                                                data: Path) -> None:
    for jobs in ("1", "2"):
        out = tmp_path / f"j{jobs}"
        proc = _run([*QUICK, "--jobs", jobs], out, data)
        assert proc.returncode == 0, proc.stderr
        _same_outputs(quick_run, out)


def test_report_only_remakes_the_summary_and_figures(tmp_path: Path, quick_run: Path) -> None:
    out = tmp_path / "copy"
    shutil.copytree(quick_run, out)
    for name in ("summary.md", "figures/deviation_over_time.png"):
        (out / name).unlink()
    proc = _run(["--report-only"], out, None)
    assert proc.returncode == 0, proc.stderr
    for name in ("summary.md", "figures/deviation_over_time.png", "figures/ratio_vs_lam.png"):
        diff = cross_machine.byte_difference((out / name).read_bytes(),
                                             (quick_run / name).read_bytes(), name)
        assert diff is None, diff


#: The --quick configuration's regularizers before the velocity-aware regularizer joined it.
QUICK_BEFORE = ("ssr dot raw", "ssr grassmann raw")


def test_a_folder_made_before_the_velocity_aware_regularizer_resumes_and_reports(
        tmp_path: Path, quick_run: Path, data: Path, capsys) -> None:
    # Such a folder is the quick run without the velocity-aware rows, arrays and label: its
    # configuration has today's fields, so its own axes resume it.
    out = tmp_path / "before"
    shutil.copytree(quick_run, out)
    cfg = MocapConfig.from_json((out / "config.json").read_text(encoding="utf-8"))
    old = dataclasses.replace(cfg, regularizers=QUICK_BEFORE)
    (out / "config.json").write_text(old.to_json(), encoding="utf-8")
    rows = store.read_rows(out / "results.csv", realmotion.cells.SCHEMA)
    kept = [r for r in rows if r["regularizer"] not in realmotion.cells.VELOCITY]
    assert len(kept) < len(rows)
    store.write_rows(out / "results.csv", kept, realmotion.cells.SCHEMA)
    arrays = store.read_npz(out / "arrays.npz")
    store.write_npz(out / "arrays.npz", {k: v for k, v in arrays.items()
                                         if "alphabeta" not in k})
    before = (out / "results.csv").read_bytes()
    proc = _run([*QUICK, "--resume", "--regularizers", ",".join(QUICK_BEFORE)], out, data)
    assert proc.returncode == 0, proc.stderr
    # Nothing was left to run: the rows are the very bytes they were.
    diff = cross_machine.byte_difference((out / "results.csv").read_bytes(), before,
                                         "results.csv")
    assert diff is None, diff
    summary = (out / "summary.md").read_text(encoding="utf-8")
    assert "velocity-aware" not in summary and "## Verdicts" in summary
    # Today's default plan is another configuration: refused, not mixed into it.
    err = _refused(["--data", str(data), "--quick", "--resume", "--out", str(out)], capsys)
    assert "different configuration" in err and "regularizers" in err


def test_report_only_refuses_an_unfinished_folder(tmp_path: Path, quick_run: Path,
                                                  capsys) -> None:
    out = tmp_path / "cut"
    shutil.copytree(quick_run, out)
    lines = (out / "results.csv").read_text(encoding="utf-8").splitlines(keepends=True)
    (out / "results.csv").write_text("".join(lines[:-3]), encoding="utf-8")
    err = _refused(["--report-only", "--out", str(out)], capsys)
    assert "lacks" in err and "--resume" in err


def test_ctrl_c_keeps_whole_rows_and_the_printed_command_finishes_the_run(
        tmp_path: Path, quick_run: Path, data: Path) -> None:
    part = tmp_path / "part"
    proc = subprocess.Popen(
        [sys.executable, str(SCRIPT), "--data", str(data), *QUICK, "--jobs", "2", "--out",
         str(part)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)
    csv_path = part / "results.csv"
    deadline = time.time() + 120
    while time.time() < deadline and not (csv_path.exists()
                                          and csv_path.read_bytes().count(b"\n") >= 4):
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and stdout == ""
    m = re.fullmatch(r"interrupted after (\d+) of (\d+) (tune|compare) runs; "
                     r"continue with: (.+)\n", stderr)
    assert m, stderr
    reference = {line.split(",", 1)[0]: line for line in
                 (quick_run / "results.csv").read_text(encoding="utf-8").splitlines()}
    for line in csv_path.read_text(encoding="utf-8").splitlines()[1:]:
        assert line == reference[line.split(",", 1)[0]]  # whole, the very bytes
    assert not (part / ".lock").exists()
    command = shlex.split(m[4])
    assert command[:2] == ["python", "experiments/mocap_study.py"] and "--resume" in command
    done = subprocess.run([sys.executable, *command[1:], "--quiet", "--no-figures"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    _same_outputs(quick_run, part)


def test_resume_on_other_data_is_refused(tmp_path: Path, quick_run: Path, data: Path,
                                         capsys) -> None:
    other = tmp_path / "other"
    other.mkdir()
    for name in ("bend", "wave"):
        scipy.io.savemat(other / f"{name}.mat", deforming_sequence(10, 150, seed=7))
    out = tmp_path / "r"
    shutil.copytree(quick_run, out)
    err = _refused(["--data", str(other), "--quick", "--resume", "--out", str(out)], capsys)
    assert "digests" in err


def test_the_shared_sequences_run_quick(tmp_path: Path) -> None:
    folder = mocap_study.default_data()
    if folder is None or not (folder / "drink.mat").is_file():
        pytest.skip(f"the shared NRSfM sequences are not at {mocap_study.SHARED_DATA} (set "
                    f"{mocap_study.DATA_ENV} to the folder that holds drink.mat and pickup.mat)")
    out = tmp_path / "shared"
    proc = _run(["--quick", "--no-figures"], out, None)  # the default --data
    assert proc.returncode == 0, proc.stderr
    cfg = MocapConfig.from_json((out / "config.json").read_text(encoding="utf-8"))
    assert set(cfg.sequences) >= {"drink", "pickup"}
    assert "SSR beats the tuned model" in proc.stdout


# --------------------------------------------------------------------------- refusals
def test_no_data_anywhere_is_one_line(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.delenv(mocap_study.DATA_ENV, raising=False)
    # The default folder is the study declaration's (the script only re-exports it).
    monkeypatch.setattr(realmotion.study, "SHARED_DATA", tmp_path / "nowhere")
    err = _refused(["--quick", "--out", str(tmp_path / "o")], capsys)
    assert "--data" in err and mocap_study.DATA_ENV in err
    assert not (tmp_path / "o").exists()


def test_bad_data_is_refused_before_any_work(tmp_path: Path, data: Path, capsys) -> None:
    out = tmp_path / "o"
    err = _refused(["--data", str(tmp_path / "missing.mat"), "--out", str(out)], capsys)
    assert "does not exist" in err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "holds no .mat" in _refused(["--data", str(empty), "--out", str(out)], capsys)
    bad = tmp_path / "bad.mat"
    scipy.io.savemat(bad, {"S": np.ones((6, 4))})
    err = _refused(["--data", str(bad), "--out", str(out)], capsys)
    assert "bad.mat" in err and "'W'" in err
    twice = tmp_path / "twice"
    twice.mkdir()
    shutil.copy(data / "bend.mat", twice / "bend.mat")
    err = _refused(["--data", str(data / "bend.mat"), str(twice), "--out", str(out)], capsys)
    assert "same sequence name 'bend'" in err
    short = tmp_path / "short.mat"
    scipy.io.savemat(short, deforming_sequence(8, 30, seed=3))
    err = _refused(["--data", str(short), "--out", str(out)], capsys)
    assert "30 frames" in err
    assert not out.exists()


@pytest.mark.parametrize(("args", "message"), [
    (["--lams", "0.5,1"], "--lams"),
    (["--windows", "1"], "--windows"),
    (["--conditions", "fog"], "--conditions"),
    (["--regularizers", "none"], "--regularizers"),
    (["--seeds", "0"], "--seeds"),
    (["--frames", "20"], "--frames"),
    (["--jobs", "-1"], "--jobs"),
])
def test_bad_axes_are_one_line_before_any_work(tmp_path: Path, data: Path, args, message,
                                               capsys) -> None:
    out = tmp_path / "o"
    err = _refused(["--data", str(data), "--quick", *args, "--out", str(out)], capsys)
    assert message in err
    assert not out.exists()


def test_report_only_refuses_run_flags(tmp_path: Path, quick_run: Path, data: Path,
                                       capsys) -> None:
    err = _refused(["--report-only", "--data", str(data), "--out", str(quick_run)], capsys)
    assert "drop --data" in err
    err = _refused(["--report-only", "--out", str(tmp_path / "none")], capsys)
    assert "config.json" in err


# --------------------------------------------------------------------------- the pure parts
def test_best_lams_takes_the_least_mean_over_seeds() -> None:
    rows = [{"phase": "tune", "regularizer": "none", "sequence": "a", "condition": "c",
             "lam": lam, "seed": s, "dev_mean": v}
            for lam, s, v in [(0.3, 0, 1.0), (0.3, 1, 5.0), (0.5, 0, 2.0), (0.5, 1, 3.0),
                              (0.9, 0, 0.5), (0.9, 1, 9.0)]]
    rows.append({"phase": "tune", "regularizer": "ssr dot raw", "sequence": "a",
                 "condition": "c", "lam": 0.3, "seed": 0, "dev_mean": 0.0})
    # Means 3.0, 2.5, 4.75: lam 0.5, though 0.9 has the single best seed and SSR a better row.
    assert best_lams(rows) == {("a", "c"): 0.5}


@pytest.mark.parametrize(("best", "expected"), [
    (0.9, 0.5),     # memory 9: at most 2.25 frames, 0.5 (1 frame); 0.7 keeps 2.33
    (0.95, 0.8),    # memory 19: at most 4.75, 0.8 (4 frames)
    (0.5, 0.2),     # memory 1: at most 0.25, 0.2 (0.25 frames)
    (0.1, 0.1),     # none that short: the smallest lam of the grid
])
def test_under_smoothed_keeps_a_quarter_of_the_best_memory(best, expected) -> None:
    assert under_smoothed(best, MocapConfig((), ()).lams) == expected


def test_shape_error_is_the_least_squares_alignment_residual() -> None:
    g = np.random.default_rng(0)
    F, P = 5, 9
    truth = np.linalg.qr(g.standard_normal((F, P, 3)))[0]
    factors = g.standard_normal((F, 3, 3))
    est = np.linalg.qr(truth + 0.2 * g.standard_normal((F, P, 3)))[0]
    got = shape_errors(est, truth, factors)
    for t in range(F):  # the best 3 x 3 map of the estimate onto the shape, by lstsq
        X = truth[t] @ factors[t]
        A = np.linalg.lstsq(est[t], X, rcond=None)[0]
        assert got[t] == pytest.approx(np.linalg.norm(X - est[t] @ A) / np.linalg.norm(X),
                                       rel=1e-12)
    assert np.allclose(shape_errors(truth, truth, factors), 0.0, atol=1e-14)


@pytest.mark.parametrize(("lam", "k"), [(0.5, 8), (0.9, 4), (0.2, 16)])
def test_predicted_from_truth_is_the_lag_law_when_the_lag_explains_the_error(lam, k) -> None:
    # No noise left after the lag: the ratio is (L_G / L_h)^2 with the closed forms
    # L_G = ((k - 1) / 2 + lam) / (1 - lam) (raw window inside the loop) and
    # L_h = lam / (1 - lam) (the model alone).
    v = 0.01
    base = {"lam": lam, "truth_speed": v, "msd": 0.5 * (v * lam / (1 - lam)) ** 2}
    expected = (((k - 1) / 2 + lam) / lam) ** 2
    assert realmotion.report.predicted_from_truth(base, "ssr dot raw", k) == pytest.approx(
        expected, rel=1e-9)


def test_predicted_from_truth_is_the_noise_law_without_motion() -> None:
    # v = 0: the ratio is the noise gains' ratio; N_G by Monte Carlo of the loop itself.
    lam, k = 0.6, 4
    base = {"lam": lam, "truth_speed": 0.0, "msd": 1.0}
    g = np.random.default_rng(1)
    x = g.standard_normal(200_000)
    z, y = np.zeros_like(x), np.zeros_like(x)
    for t in range(1, x.size):  # z_t = lam y_(t-1) + (1 - lam) x_t, y = mean of the last k z
        z[t] = lam * y[t - 1] + (1 - lam) * x[t]
        y[t] = z[max(0, t - k + 1) : t + 1].mean()
    measured = np.var(y[1000:]) / ((1 - lam) / (1 + lam))
    got = realmotion.report.predicted_from_truth(base, "ssr dot raw", k)
    assert got == pytest.approx(measured, rel=0.03)


def test_predicted_from_stream_says_nothing_when_the_stream_cannot_tell() -> None:
    # The layout: speed, noise, memory, identifiable, truth scale and exponent, and the
    # post-hoc prediction (a geodesic here: scale v^2, exponent 2).
    nan = math.nan
    assert math.isnan(realmotion.report.predicted_from_stream(
        [0.01, 0.1, 0.5, 0.0, 1e-4, 2.0, nan, nan], "ssr dot raw", 8))
    got = realmotion.report.predicted_from_stream([0.01, 0.1, 0.5, 1.0, 1e-4, 2.0, nan, nan],
                                                  "fuse 0.5", 1)
    g = theory.feedback(theory.exponential_filter(0.5), 0.5)
    assert got == pytest.approx(g.msd(0.01, 0.1) / theory.exponential_filter(0.5).msd(0.01,
                                                                                      0.1))


# --------------------------------------------------------------------------- the stored run
STORED = ROOT / "docs" / "results" / "mocap_study"
#: The shared sequences' sha256 (the data folder's README): the stored run's data.
SHARED_DIGESTS = {
    "drink": "4cb68c475902e927a1471f4a9f7517e29b7bd30c6e403f4a64fb6c84e13d83a7",
    "pickup": "edbe644459d5f33947ec5e922abfd5209a10e493b85b14bf4d68e24986a54c56",
}


def _stored_cells(paths=None) -> list[MocapCell]:
    cfg = MocapConfig.from_json((STORED / "config.json").read_text(encoding="utf-8"))
    paths = paths or [""] * len(cfg.sequences)
    tune = realmotion.cells.tune_cells(cfg, paths)
    rows = store.read_rows(STORED / "results.csv", realmotion.cells.SCHEMA)
    return tune + realmotion.cells.compare_cells(cfg, paths, best_lams(rows))


def test_the_stored_run_is_the_default_study_of_the_shared_sequences() -> None:
    cfg = MocapConfig.from_json((STORED / "config.json").read_text(encoding="utf-8"))
    assert cfg == MocapConfig(tuple(SHARED_DIGESTS), tuple(SHARED_DIGESTS.values()))
    cells = _stored_cells()
    store.check_finished(STORED, [c.cell_id for c in cells],
                         {c.cell_id: c.keep for c in cells if c.keep}, realmotion.cells.SCHEMA)
    assert sorted(p.name for p in STORED.iterdir()) == sorted(
        ["config.json", "results.csv", "arrays.npz", "summary.md", "figures"])


def test_the_stored_summary_and_figures_are_what_the_report_makes(tmp_path: Path) -> None:
    out = tmp_path / "stored"
    shutil.copytree(STORED, out)
    proc = _run(["--report-only"], out, None)
    assert proc.returncode == 0, proc.stderr
    remake = ("remake it with python experiments/mocap_study.py --report-only --out "
              "docs/results/mocap_study")

    def moved() -> list[str]:
        texts = []
        for direction in (1, -1):
            folder = cross_machine.nudged_copy(STORED, tmp_path / f"moved{direction:+d}",
                                               realmotion.cells.SCHEMA, direction=direction)
            assert _run(["--report-only", "--no-figures"], folder, None).returncode == 0
            texts.append((folder / "summary.md").read_text(encoding="utf-8"))
        return texts

    diffs = cross_machine.printed_differences(
        (out / "summary.md").read_text(encoding="utf-8"),
        (STORED / "summary.md").read_text(encoding="utf-8"), name="summary.md",
        alternatives=moved)
    for name in ("figures/deviation_over_time.png", "figures/ratio_vs_lam.png"):
        diffs += cross_machine.image_differences(out / name, STORED / name)
    assert not diffs, f"{cross_machine.describe(diffs)}; {remake}"


def _nudged_views(fr):
    """The same frames with every view moved by one ulp: another machine's last bits."""
    from dataclasses import replace

    return replace(fr, tokens=np.nextafter(fr.tokens, np.inf))


def test_stored_rows_are_what_the_cells_compute_today() -> None:
    folder = mocap_study.default_data()
    if folder is None or not all((folder / f"{s}.mat").is_file() for s in SHARED_DIGESTS):
        pytest.skip(f"the shared NRSfM sequences are not at {mocap_study.SHARED_DATA}")
    paths = [str(folder / f"{s}.mat") for s in SHARED_DIGESTS]
    cells = _stored_cells(paths)
    stored = {r["cell_id"]: r for r in store.read_rows(STORED / "results.csv",
                                                          realmotion.cells.SCHEMA)}
    arrays = store.read_npz(STORED / "arrays.npz")
    # The shorter sequence, a noisy condition, one seed: every kind of cell, a few seconds.
    chosen = [c for c in cells if c.sequence == "pickup" and c.condition == "noise 3%"
              and c.seed == 1 and (c.phase == "compare" or c.lam in (0.3, 0.9))]
    assert len({c.reg for c in chosen}) == len(realmotion.cells.REGULARIZERS)
    fresh, kept = {}, {}
    for cell in chosen:
        row, cell_arrays = realmotion.cells.run_cell(cell)
        fresh[cell.cell_id] = row
        kept.update({store.array_key(cell.cell_id, k): v for k, v in cell_arrays.items()})
    measured = realmotion.cells.SCHEMA.measured
    strict = cross_machine.row_differences(fresh, stored, realmotion.cells.SCHEMA.numeric)
    # A cell that disagrees is allowed more only as far as it amplifies rounding by itself:
    # run again here with its views one ulp off (docs/experiments.md, the contract).
    by_id = {c.cell_id: c for c in chosen}
    cell_rtol = {}
    for cell_id in sorted({d.cell for d in strict}):
        cell = by_id[cell_id]
        frames = _nudged_views(realmotion.cells.cell_frames(cell))
        nudged, _ = realmotion.cells.run_cell(cell, frames)
        cell_rtol[cell_id] = cross_machine.sensitive_tolerance(fresh[cell_id], nudged, measured)
    diffs = (cross_machine.row_differences(fresh, stored, realmotion.cells.SCHEMA.numeric,
                                           cell_rtol=cell_rtol)
             + cross_machine.array_differences(kept, arrays))
    assert not diffs, (
        f"{cross_machine.describe(diffs)}; rerun it with python experiments/mocap_study.py "
        f"--out docs/results/mocap_study --overwrite, then python experiments/docs_numbers.py")


def _table(text: str, heading: str) -> list[dict[str, str]]:
    """The markdown table under ``## heading`` of a summary, as dicts of its cells."""
    lines = text.split(f"## {heading}\n", 1)[1].splitlines()
    body = [ln for ln in lines[: next(i for i, ln in enumerate(lines) if ln.startswith("## "))]
            if ln.startswith("|")]
    head = [c.strip() for c in body[0].strip("|").split("|")]
    return [dict(zip(head, [c.strip() for c in ln.strip("|").split("|")], strict=True))
            for ln in body[2:]]


def _ratio_text(values: list[float], baselines: list[float]) -> str:
    """A paired ratio as the summary prints it, computed here from its definition."""
    import scipy.stats

    logs = np.log(np.array(values) / np.array(baselines))
    m = float(np.mean(logs))
    if logs.size < 2:
        return f"{math.exp(m):.3f}"
    half = float(scipy.stats.t.ppf(0.975, logs.size - 1) * np.std(logs, ddof=1)
                 / math.sqrt(logs.size))
    return f"{math.exp(m):.3f} [{math.exp(m - half):.3f}, {math.exp(m + half):.3f}]"


def test_the_stored_velocity_table_is_recomputed_from_the_rows() -> None:
    # Every ratio of the velocity-aware table from results.csv alone: the tuned lam, the
    # best SSR and the pairs by seed found here again, not by the report's code.
    rows = store.read_rows(STORED / "results.csv", realmotion.cells.SCHEMA)
    table = _table((STORED / "summary.md").read_text(encoding="utf-8"),
                   "The velocity-aware regularizer against the tuned model and the best SSR")
    velocity = set(realmotion.cells.VELOCITY)
    assert {t["regularizer"] for t in table} == velocity
    alone = defaultdict(dict)  # (seq, cond, lam) -> seed -> row
    compared = defaultdict(dict)  # (seq, cond, lam, reg, k) -> seed -> row
    for r in rows:
        if r["phase"] == "tune" and r["regularizer"] == "none":
            alone[(r["sequence"], r["condition"], r["lam"])][r["seed"]] = r
        elif r["phase"] == "compare":
            compared[(r["sequence"], r["condition"], r["lam"], r["regularizer"],
                      r["window"])][r["seed"]] = r

    def tuned(seq, cond):
        lams = {lam: np.mean([r["dev_mean"] for r in by.values()])
                for (s, c, lam), by in alone.items() if (s, c) == (seq, cond)}
        return alone[(seq, cond, min(lams, key=lams.get))]

    def geo(cells, base, col="dev_mean"):
        return math.exp(np.mean([math.log(cells[k][col] / base[k][col]) for k in cells]))

    def best_ssr(seq, cond):
        ssr = {key: by for key, by in compared.items() if key[:2] == (seq, cond)
               and realmotion.cells.REGULARIZERS[key[3]].spec.name == "ssr"}
        return ssr[min(ssr, key=lambda key: geo(ssr[key], tuned(seq, cond)))]

    assert len(table) == len([k for k in compared if k[3] in velocity]) > 0
    for t in table:
        seq, cond, lam, reg = (t["sequence"], t["condition"], float(t["lam"].split()[0]),
                               t["regularizer"])
        mine = compared[(seq, cond, lam, reg, 1)]
        seeds = sorted(mine)
        for column, base, col in (("to the tuned model", tuned(seq, cond), "dev_mean"),
                                  ("to the best SSR", best_ssr(seq, cond), "dev_mean"),
                                  ("3D error, to the tuned model", tuned(seq, cond),
                                   "shape_err"),
                                  ("3D error, to the best SSR", best_ssr(seq, cond),
                                   "shape_err"),
                                  ("to none, same lam", alone[(seq, cond, lam)], "dev_mean")):
            expected = _ratio_text([mine[k][col] for k in seeds], [base[k][col] for k in seeds])
            assert t[column] == expected, (seq, cond, lam, reg, column, t[column], expected)


def test_a_cell_that_does_not_amplify_rounding_gets_no_more_tolerance() -> None:
    stable = {"dev_mean": 0.5, "msd": 0.25}
    assert cross_machine.sensitive_tolerance(stable, dict(stable), stable) == 0.0
    ulp = {k: float(np.nextafter(v, 1.0)) for k, v in stable.items()}
    assert cross_machine.sensitive_tolerance(stable, ulp, stable) < cross_machine.RTOL
    # A loop that turns one ulp into a 1 % difference may differ by up to the cap.
    chaotic = {"dev_mean": 0.505, "msd": 0.25}
    assert cross_machine.sensitive_tolerance(stable, chaotic, stable) == (
        cross_machine.SENSITIVE_CAP)
    fresh = {"c": {"dev_mean": 0.5}}
    off = {"c": {"dev_mean": 0.5 * 1.01}}
    assert cross_machine.row_differences(fresh, off, ["dev_mean"])  # 1 % off: fails...
    assert not cross_machine.row_differences(fresh, off, ["dev_mean"],  # ...unless shown
                                             cell_rtol={"c": 0.02})      # sensitive


# ------------------------------------------------------------------- the report's statistics
def _row(seed: int, value: float, **kw) -> dict:
    return {"seed": float(seed), "dev_mean": value, **kw}


def test_pairs_are_by_seed_and_the_interval_is_scipys() -> None:
    from scipy import stats

    base = {s: _row(s, b) for s, b in enumerate([0.2, 0.4, 0.3, 0.5])}
    cells = [_row(s, v) for s, v in [(2, 0.27), (0, 0.1), (3, 0.2), (1, 0.3)]]  # shuffled
    got = realmotion.report._pair(cells, base, "dev_mean")
    logs = np.log([0.1 / 0.2, 0.3 / 0.4, 0.27 / 0.3, 0.2 / 0.5])
    ci = stats.ttest_1samp(logs, 0.0).confidence_interval(0.95)
    assert got.n == 4 and got.failed == 0
    assert got.value == pytest.approx(np.exp(logs.mean()), rel=1e-12)
    assert (got.low, got.high) == pytest.approx((np.exp(ci.low), np.exp(ci.high)), rel=1e-12)


def test_a_seed_without_a_usable_pair_fails_the_ratio_and_never_beats() -> None:
    base = {0: _row(0, 0.2), 1: _row(1, 0.4)}
    for cells in ([_row(0, 0.1), _row(1, math.nan)], [_row(0, 0.1), _row(1, 0.0)],
                  [_row(0, 0.1), _row(2, 0.1)]):  # NaN, zero, no baseline for seed 2
        r = realmotion.report._pair(cells, base, "dev_mean")
        assert r.failed == 1 and r.n == 1 and r.value == pytest.approx(0.5)
        assert not realmotion.report._beats(r) and "1 of 2 seeds failed" in r.fmt()


@pytest.mark.parametrize(("ratio", "beats"), [
    (Ratio(0.5, 0.4, 0.9499, 3), True),
    (Ratio(0.5, 0.4, 0.95, 3), False),       # the upper end at the margin: not more than 5 %
    (Ratio(0.9, 0.85, 0.96, 3), False),      # below 1, significantly, but not by 5 %
    (Ratio(0.9499, math.nan, math.nan, 1), True),   # a deterministic run: its value
    (Ratio(0.95, math.nan, math.nan, 1), False),
    (Ratio(math.nan, math.nan, math.nan, 0), False),
])
def test_beats_means_below_the_margin_with_confidence(ratio, beats) -> None:
    assert realmotion.report.MARGIN == 0.95
    assert realmotion.report._beats(ratio) is beats


def _comp(cond: str, lam: float, which: str, reg: str, same: float, tuned: float, *,
          k: int = 8, high: float | None = None, msd: float = 1.0, pt: float = math.nan,
          ps: float = math.nan) -> realmotion.report.Comparison:
    def r(v: float) -> Ratio:
        return Ratio(v, v * 0.9, high if high is not None else v * 1.01, 3)

    return realmotion.report.Comparison("seq", cond, lam, which, reg, k, r(same), r(tuned),
                                   r(same), msd, pt, ps)


def test_settings_pick_the_least_ratio_and_count_only_real_under_smoothing() -> None:
    comps = [
        _comp("a", 0.9, "best", "ssr dot raw", 1.3, 1.3),
        _comp("a", 0.9, "best", "fuse 0.5", 1.1, 1.1, k=1),
        _comp("a", 0.5, "under", "ssr dot raw", 0.4, 0.93),       # beats the tuned model
        _comp("a", 0.5, "under", "ssr grassmann raw", 0.6, 0.97),
        _comp("b", 0.1, "best", "ssr dot raw", 0.8, 0.8, high=0.96),  # not by 5 %
        _comp("b", 0.1, "best", "fuse 0.5", 0.5, 0.5, k=1),       # FuseAlpha is no SSR
    ]
    a, b = realmotion.report.settings(comps)
    assert (a.lam_best, a.lam_under, b.lam_best, b.lam_under) == (0.9, 0.5, 0.1, 0.1)
    assert a.ssr_vs_tuned is comps[2] and a.ssr_vs_under is comps[2]
    assert a.fuse_vs_tuned is comps[1] and a.beats_tuned and a.helps_under
    assert b.ssr_vs_tuned is comps[4] and not b.beats_tuned and b.ssr_vs_under is None
    lines = realmotion.report.verdict_lines(comps)
    assert lines[0] == "SSR beats the tuned model by more than 5% in 1 of 2 settings (seq a)"
    assert lines[1] == "SSR helps the under-smoothed model by more than 5% in 1 of 1 settings"
    assert all(len(line) <= 100 for line in lines)


def test_agreement_counts_signs_and_the_median_factor() -> None:
    comps = [_comp("a", 0.5, "best", "ssr dot raw", 1, 1, msd=m, pt=p)
             for m, p in [(2.0, 4.0), (0.5, 0.25), (0.5, 2.0), (1.5, math.nan)]]
    got = realmotion.report.agreement(comps, "predicted_truth")
    # Three rows predicted; signs right for the first two; factors 2, 2, 4: median 2.
    assert (got.rows, got.sign_right) == (3, 2)
    assert got.factor == pytest.approx(2.0, rel=1e-12)
    assert realmotion.report.agreement(comps, "predicted_stream").rows == 0
    assert realmotion.report.agreement(comps, "predicted_truth", "other").rows == 0


def test_help_prints_every_flag(capsys) -> None:
    # The conditions hold "%" ("noise 1%"), which argparse would read as a format.
    with pytest.raises(SystemExit) as exc:
        mocap_study.parser().parse_args(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "noise 1%" in text and "--conditions" in text and "--report-only" in text


# ------------------------------------------- the stream diagnostic against measurement (issue 20)
def test_posthoc_projection_is_the_streaming_grassmann_ssr() -> None:
    # Every frame at once, against selfexpr.SSR stepped frame by frame (the operator the
    # compare phase runs), on a noisy basis stream the size of the study's (41 x 3).
    from grassmann_ssr import manifold, selfexpr

    rng = np.random.default_rng(3)
    U0 = manifold.random_point(41, 3, rng=rng)
    X = np.stack([manifold.exp(U0, manifold.random_tangent(U0, rng=rng, scale=0.08))
                  for _ in range(60)])
    got = realmotion.cells.posthoc_projection(X, [1, 2, 5, 9])
    for k in (1, 2, 5, 9):
        reg = selfexpr.SSR(window=k, affinity="projection", combine="projector", feed="raw")
        want = np.stack([reg.step(x) for x in X])
        assert np.max(manifold.dist_proj(got[k], want)) < 1e-8, k


def test_truth_variogram_is_the_mean_squared_distance_at_each_lag() -> None:
    # The truth's variogram by principal angles: dist_proj^2 is the sum of sin^2.
    from grassmann_ssr import manifold

    rng = np.random.default_rng(5)
    U0 = manifold.random_point(41, 3, rng=rng)
    truth = np.stack([manifold.exp(U0, manifold.random_tangent(U0, rng=rng, scale=0.05 * t))
                      for t in range(40)])
    got = realmotion.cells.truth_variogram(truth)
    assert got.shape == (20,)  # min(TRUTH_LAGS, T // 2)
    want = [np.mean([np.sum(np.sin(manifold.principal_angles(truth[t], truth[t + lag])) ** 2)
                     for t in range(40 - lag)]) for lag in range(1, 21)]
    np.testing.assert_allclose(got, want, rtol=1e-9)
    long = np.concatenate([truth, truth[::-1], truth])
    assert realmotion.cells.truth_variogram(long).shape == (realmotion.cells.TRUTH_LAGS,)


def test_a_tune_cell_keeps_the_same_diagnosis_from_its_kept_truth_variogram(data) -> None:
    # run_cell reads the truth's variogram from a cache shared by the memories of a sequence
    # (and measures the stream's distances once for both fits): the same bytes as a run
    # given its frames, which computes everything afresh.
    path = str(data / "bend.mat")
    for lam in (0.3, 0.7):
        cell = MocapCell("tune", "bend", path, "noise 3%", lam, "none", 1, 0, 20, 0,
                         keep=realmotion.cells.DIAGNOSIS_ARRAYS)
        row, arrays = realmotion.cells.run_cell(cell)
        row2, arrays2 = realmotion.cells.run_cell(cell, realmotion.cells.cell_frames(cell))
        assert row == row2 and arrays.keys() == arrays2.keys()
        for key in arrays:
            assert arrays[key].tobytes() == arrays2[key].tobytes(), key
        arrays["truth_variogram"][0] = -1.0  # the caller's copy, not the cache's
        assert realmotion.cells.run_cell(cell)[1]["truth_variogram"][0] >= 0


def test_fit_truth_recovers_a_power_law_and_rm13_with_a_geodesic_is_the_speed_law() -> None:
    from grassmann_ssr.variogram import PowerVariogram
    from realmotion.diagnostic import fit_truth

    lags = np.arange(1, 33)
    fit = fit_truth(3e-5 * lags**1.3)
    assert fit.exponent == pytest.approx(1.3, rel=1e-12)
    assert fit.scale == pytest.approx(3e-5, rel=1e-12)
    base = {"lam": 0.6, "truth_speed": 0.01, "msd": 4e-3}
    for reg, k in (("ssr grassmann raw", 8), ("ssr dot corrected", 4)):
        old = realmotion.report.predicted_from_truth(base, reg, k)
        new = realmotion.report.predicted_from_truth(base, reg, k, PowerVariogram.geodesic(0.01))
        assert new == pytest.approx(old, rel=1e-12)
    walk = realmotion.report.predicted_from_truth(base, "ssr grassmann raw", 8,
                                                  PowerVariogram(1e-4, 1.0))
    assert abs(walk / old - 1) > 0.05  # a random walk's lag costs differ


def test_the_diagnostic_goals_count_what_they_say() -> None:
    from realmotion.diagnostic import PostHoc, goals

    def rec(ident, kp, km, rp, rm, best, edge=False, model="diagnosis"):
        return PostHoc("s", "c", 0.5, model, ident, 1.5, kp, km, edge, rp, rm, best)

    recs = [rec(True, 10, 9, 0.3, 0.28, 0.27),          # window and ratio right, helps
            rec(True, 20, 10, 0.3, 0.5, 0.45),          # both off
            rec(True, 1, 1, 1.0, 1.0, 0.99),            # flat: not judged on k; ratio right
            rec(True, 30, 32, 0.2, 0.21, 0.2, edge=True),  # edge: k not judged
            rec(False, math.nan, 5, math.nan, math.nan, 0.5),
            rec(True, 10, 10, 0.3, 0.3, 0.3, model="diagnosis_geodesic")]
    g = goals(recs, "diagnosis")
    assert (g.streams, g.identifiable, g.k_judged, g.k_right) == (5, 4, 2, 1)
    assert (g.ratio_judged, g.ratio_right, g.help_right) == (4, 3, 4)
    assert "1 of 2 (50%)" in g.line()
