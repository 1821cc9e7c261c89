"""The main job: experiments/drift_sweep.py runs, reproduces, resumes and refuses bad input."""

from __future__ import annotations

import csv
import hashlib
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import drift_sweep
import sweep.cells
import sweep.schema
from studykit import cross_machine, store
from sweep.plan import SweepConfig, build_cells, quick_config
from sweep.schema import SWEEP
from sweep.vocab import DIAGNOSIS_LAYOUT

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "experiments" / "drift_sweep.py"

# A small slice of the quick run: enough cells to exercise ordering, parallelism and
# resumption, with the two studies whose cells keep arrays (loop, long); fast enough to
# run several times.
SMALL = ["--quick", "--studies", "main,window,loop,long", "--loops",
         "open,tracker,attention-gated", "--no-figures", "--quiet"]
OUTPUTS = ("results.csv", "arrays.npz")


def _run(args: list[str], out: Path, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args, "--out", str(out)],
        capture_output=True, text=True, cwd=ROOT, timeout=300, **kw,
    )


def _python(code: str, *args: str) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter that imports the experiments as the script does."""
    env = {**os.environ, "PYTHONPATH": str(ROOT / "experiments")}
    return subprocess.run([sys.executable, "-c", code, *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)


def _refused(args: list[str], out: Path, capsys) -> str:
    """Run drift_sweep.main in this process (a refusal comes before any work); its error."""
    assert drift_sweep.main([*args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("drift_sweep.py: error: ") and err.count("\n") == 1, (
        f"expected a one-line error, got {err!r}")
    return err


def _wait_for_lines(path: Path, n: int, timeout: float = 120) -> None:
    """Wait until a file a running sweep writes has ``n`` lines (or the timeout passes)."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        if path.exists() and path.read_bytes().count(b"\n") >= n:
            return
        time.sleep(0.01)


def _same_outputs(a: Path, b: Path, names=OUTPUTS) -> None:
    # Same machine, same environment: the same bytes (described, not diffed, on failure).
    for name in names:
        diff = cross_machine.byte_difference((a / name).read_bytes(), (b / name).read_bytes(),
                                             name)
        assert diff is None, diff


@pytest.fixture(scope="module")
def quick_proc(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    """The --quick run, and what it printed (stdout and stderr are pipes, not a terminal)."""
    out = tmp_path_factory.mktemp("quick")
    proc = _run(["--quick"], out)
    assert proc.returncode == 0, proc.stderr
    # Its time is not asserted (a loaded or slower machine is not a failure): CI's
    # --durations prints it, and the README states it with the machine that measured it.
    return out, proc


@pytest.fixture(scope="module")
def quick_run(quick_proc) -> Path:
    return quick_proc[0]


@pytest.fixture(scope="module")
def small_run(tmp_path_factory) -> Path:
    """The reference run of SMALL, one job (read only: tests copy it to change it)."""
    out = tmp_path_factory.mktemp("small")
    proc = _run([*SMALL, "--jobs", "1"], out)
    assert proc.returncode == 0, proc.stderr
    return out


def test_quick_run_writes_every_output(quick_run: Path) -> None:
    assert not (quick_run / ".lock").exists(), "the lock must go with the run"
    for name in ("results.csv", "config.json", "summary.md", "arrays.npz"):
        assert (quick_run / name).is_file(), name
    assert not (quick_run / store.CELL_ARRAYS).exists(), "per-cell arrays left behind"
    figs = sorted(p.name for p in (quick_run / "figures").glob("*.png"))
    assert figs == sorted([
        "deviation_over_time.png", "deviation_vs_level.png", "window_ablation.png",
        "sparse_vs_dense.png", "loop_affinity.png", "kstar.png", "memory.png",
        "phase_tracker.png", "phase_attention.png", "diagnostic.png",
        "frontier_open.png", "frontier_tracker.png", "frontier_attention_gated.png",
    ])
    summary = (quick_run / "summary.md").read_text()
    for n in range(1, 11):
        assert f"| {n} |" in summary, f"claim {n} missing from summary.md"


def test_results_have_one_whole_row_per_cell(quick_run: Path) -> None:
    cfg = quick_config()
    cells = build_cells(cfg)
    with open(quick_run / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["cell_id"] for r in rows] == [c.cell_id for c in cells]
    assert all(len(r) == len(sweep.schema.COLUMNS) and None not in r.values() for r in rows)
    # Deviations are distances on G(n, r): finite, in [0, sqrt(r)].
    for r in rows:
        d = float(r["dev_mean"])
        assert 0.0 <= d <= cfg.r**0.5 + 1e-12


def test_arrays_hold_what_each_study_keeps_in_cell_order(quick_run: Path) -> None:
    cfg = quick_config()
    cells = build_cells(cfg)
    rows = {r["cell_id"]: r for r in store.read_rows(quick_run / "results.csv", SWEEP)}
    with np.load(quick_run / "arrays.npz", allow_pickle=False) as z:
        keys = list(z.files)
        arrays = {k: z[k] for k in keys}
    assert keys == [store.array_key(c.cell_id, n) for c in cells for n in c.keep]
    assert {c.study for c in cells if c.keep} == {"loop", "long", "memory", "diagnostic",
                                                  "frontier", "main"}
    for c in cells:
        if "lag" in c.keep:
            # The measured lag behind the truth: finite on the moving smooth trajectory.
            lag = arrays[store.array_key(c.cell_id, "lag")]
            assert lag.shape == (1,) and np.isfinite(lag[0])
            assert (c.scenario, c.drift) == ("smooth", "iid")
        if "step_response" in c.keep:
            resp = arrays[store.array_key(c.cell_id, "step_response")]
            assert resp.shape == (c.T - 20,) and resp[-1] == pytest.approx(1.0, abs=0.05)
        if "diagnosis" in c.keep:
            d = arrays[store.array_key(c.cell_id, "diagnosis")]
            k = arrays[store.array_key(c.cell_id, "posthoc_windows")]
            post = arrays[store.array_key(c.cell_id, "posthoc")]
            assert d.shape == (len(DIAGNOSIS_LAYOUT),) and post.shape == (2, k.size)
            assert np.all(post > 0) and np.all(np.isfinite(post))
        if "deviations" in c.keep:
            dev = arrays[store.array_key(c.cell_id, "deviations")]
            # The curve is the one the row summarises.
            assert dev.shape == (c.T,) and dev.dtype == np.float64
            assert float(np.mean(dev)) == rows[c.cell_id]["dev_mean"]
            assert float(dev[-1]) == rows[c.cell_id]["dev_final"]
        if "weights" in c.keep:
            w = arrays[store.array_key(c.cell_id, "weights")]
            assert w.shape == (c.T, c.window) and w.dtype == np.float64
            # Right-aligned current rows: the current state always has a weight, and
            # each row of a linear-combine SSR sums to one.
            assert np.all(w[:, -1] != 0)
            if "linear" in c.reg.label:
                np.testing.assert_allclose(w.sum(axis=1), 1.0, rtol=1e-12)


def test_same_seed_gives_identical_bytes(tmp_path: Path, small_run: Path) -> None:
    out = tmp_path / "again"
    assert _run([*SMALL, "--jobs", "1"], out).returncode == 0
    _same_outputs(small_run, out)


def test_jobs_give_results_identical_to_one_job(tmp_path: Path, small_run: Path) -> None:
    out = tmp_path / "j2"
    proc = _run([*SMALL, "--jobs", "2"], out)
    assert proc.returncode == 0, proc.stderr
    _same_outputs(small_run, out)


def test_kill_midway_then_resume_matches_a_full_run(tmp_path: Path, small_run: Path) -> None:
    part = tmp_path / "part"
    n_rows = (small_run / "results.csv").read_bytes().count(b"\n") - 1
    proc = subprocess.Popen(
        [sys.executable, str(SCRIPT), *SMALL, "--out", str(part)], cwd=ROOT,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    csv_path = part / "results.csv"
    _wait_for_lines(csv_path, 4)  # kill once a few rows, but not all, are on disk
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    written = csv_path.read_bytes().count(b"\n") - 1
    assert 0 < written < n_rows, f"kill came too late or too early ({written}/{n_rows})"
    assert not (part / "arrays.npz").exists()
    # Simulate a kill in the middle of a write: a partial trailing line.
    with open(csv_path, "ab") as f:
        f.write(b"main|open|half-a-row")
    proc = _run([*SMALL, "--resume"], part)
    assert proc.returncode == 0, proc.stderr
    _same_outputs(small_run, part)
    assert not (part / store.CELL_ARRAYS).exists()


# Run the sweep, and SIGKILL it from inside when it is about to append the row of the
# second SSR cell of the loop study (whose SSR cells keep their weights): the first has
# its arrays and its row on disk, the second its arrays but not its row.
_DIE_AT_THE_SECOND_KEPT_ROW = """
import os, signal, sys
import drift_sweep
from studykit import store
append, kept_rows = store.append_row, []
def append_or_die(f, row, *schema):
    if row["study"] == "loop" and row["reg_name"] == "ssr":
        kept_rows.append(row["cell_id"])
        if len(kept_rows) == 2:
            os.kill(os.getpid(), signal.SIGKILL)
    append(f, row, *schema)
store.append_row = append_or_die
sys.exit(drift_sweep.main(sys.argv[1:]))
"""


def test_kill_between_arrays_and_row_then_resume(tmp_path: Path, small_run: Path) -> None:
    part = tmp_path / "part"
    proc = _python(_DIE_AT_THE_SECOND_KEPT_ROW, *SMALL, "--jobs", "1", "--out", str(part))
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    rows = store.read_rows(part / "results.csv", SWEEP)
    assert sum(r["study"] == "loop" and r["reg_name"] == "ssr" for r in rows) == 1
    # Two cells' arrays, one of them without its row; nothing combined yet.
    assert len(list((part / store.CELL_ARRAYS).glob("*.npz"))) == 2
    assert not (part / "arrays.npz").exists()
    proc = _run([*SMALL, "--resume"], part)
    assert proc.returncode == 0, proc.stderr
    _same_outputs(small_run, part)
    # Resuming a finished folder (the per-cell files are gone) keeps its arrays.
    proc = _run([*SMALL, "--resume"], part)
    assert proc.returncode == 0, proc.stderr
    _same_outputs(small_run, part)


def test_resume_refuses_another_configuration(tmp_path: Path, small_run: Path,
                                              capsys) -> None:
    out = tmp_path / "r"
    shutil.copytree(small_run, out)
    err = _refused([*SMALL, "--seeds", "3", "--resume"], out, capsys)
    assert "different configuration" in err and "seeds" in err
    _same_outputs(small_run, out)  # nothing lost


def _no_simulation(cell):
    raise AssertionError("the report ran a cell")


# --report-only in a process where running a cell fails: the report may read results only.
_REPORT_WITHOUT_SIMULATION = """
import sys
import drift_sweep, sweep.cells
def no_simulation(cell):
    raise AssertionError("the report ran a cell")
sweep.cells.simulate = no_simulation
sys.exit(drift_sweep.main(sys.argv[1:]))
"""


def _report_only(out: Path, *extra: str) -> subprocess.CompletedProcess:
    return _python(_REPORT_WITHOUT_SIMULATION, "--report-only", "--quiet", *extra,
                   "--out", str(out))


def _files(folder: Path) -> dict[str, str]:
    """Each file's sha256, by its path in ``folder`` (a failed comparison prints digests)."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_report_only_remakes_the_full_runs_bytes(tmp_path: Path, quick_run: Path) -> None:
    out = tmp_path / "copy"
    shutil.copytree(quick_run, out)
    (out / "summary.md").unlink()
    shutil.rmtree(out / "figures")
    proc = _report_only(out)
    assert proc.returncode == 0, proc.stderr
    assert _files(out) == _files(quick_run)


def test_the_report_modules_import_no_run_logic() -> None:
    # Importing the report, its claims, statistics and figures must not bring in the
    # cells (simulate, run_cell), the plan or the script.
    code = (
        "import sys, sweep.report, sweep.claims, studykit.stats, sweep.figures\n"
        "print(sorted(m for m in ('sweep.cells', 'sweep.plan', 'drift_sweep') "
        "if m in sys.modules))"
    )
    proc = _python(code)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


def _drop_rows(out: Path) -> None:
    lines = (out / "results.csv").read_bytes().splitlines(keepends=True)
    (out / "results.csv").write_bytes(b"".join(lines[: len(lines) // 2]) + b"main|half-a-row")


def _drop_an_array(out: Path) -> None:
    arrays = store.read_npz(out / "arrays.npz")
    store.write_npz(out / "arrays.npz", dict(list(arrays.items())[1:]))


@pytest.mark.parametrize(
    ("damage", "message", "then"),
    [
        (_drop_rows, r"results\.csv lacks \d+ of 102 runs \(e\.g\. ", "--resume"),
        (_drop_an_array, r"arrays\.npz lacks the arrays of 1 runs \(e\.g\. loop\|open",
         "--resume"),
        (lambda out: (out / "arrays.npz").unlink(), r"there is no arrays\.npz", "--resume"),
        (lambda out: (out / "config.json").unlink(), r"expected .*config\.json from a run",
         "run the sweep first"),
    ],
    ids=["rows", "one-array", "arrays", "config"],
)
def test_report_only_refuses_an_unfinished_folder(tmp_path: Path, small_run: Path, damage,
                                                  message: str, then: str, capsys,
                                                  monkeypatch) -> None:
    out = tmp_path / "unfinished"
    shutil.copytree(small_run, out)
    damage(out)
    before = _files(out)
    monkeypatch.setattr(sweep.cells, "simulate", _no_simulation)
    err = _refused(["--report-only"], out, capsys)
    assert re.search(message, err), err
    assert then in err, "the error must say how to finish the folder"
    assert _files(out) == before, "a refused --report-only must write nothing"


def test_the_command_an_unfinished_folder_names_finishes_it(tmp_path: Path, small_run: Path,
                                                            capsys) -> None:
    out = tmp_path / "unfinished"
    shutil.copytree(small_run, out)
    _drop_rows(out)
    err = _refused(["--report-only"], out, capsys)
    command = shlex.split(err.split("finish it with: ", 1)[1])
    assert command[:2] == ["python", "experiments/drift_sweep.py"] and "--resume" in command
    done = subprocess.run([sys.executable, *command[1:], "--quiet", "--no-figures"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    _same_outputs(small_run, out)


def test_resume_command_rebuilds_the_configuration() -> None:
    cfg = quick_config(seeds=3, levels=(0.01, 0.3), loops=("open", "attention-gated"),
                       kstar_sigma=0.015, studies=("main", "long"))
    words = shlex.split(drift_sweep.resume_command(cfg, Path("some dir")))
    assert words[:5] == ["python", "experiments/drift_sweep.py", "--out", "some dir",
                         "--resume"]
    assert drift_sweep.config_from_args(drift_sweep.parser().parse_args(words[2:])) == cfg
    default = SweepConfig()
    words = shlex.split(drift_sweep.resume_command(default, Path("r")))
    assert words[2:] == ["--out", "r", "--resume"]  # nothing to repeat


def test_config_json_round_trips() -> None:
    for cfg in (SweepConfig(), quick_config(levels=(1.0, 2.5), seeds=3)):
        assert SweepConfig.from_json(cfg.to_json()) == cfg
    text = json.dumps({**json.loads(SweepConfig().to_json()), "bogus": 1})
    with pytest.raises(ValueError, match=r"differs in: bogus$"):
        SweepConfig.from_json(text)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--quick"], r"--report-only: takes the configuration from --out's config\.json; "
                      r"drop --quick$"),
        (["--seeds", "3", "--resume"], r"drop --resume, --seeds$"),
    ],
)
def test_report_only_refuses_flags_that_set_a_configuration(small_run: Path, args, message,
                                                            capsys) -> None:
    err = _refused(["--report-only", *args], small_run, capsys)
    assert re.search(message, err.strip()), err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scenarios", "spiral"], r"--scenarios: expected one of 'static', 'smooth', "
                                    r"'segments', 'loop', 'sparse', got 'spiral'$"),
        (["--regularizers", "ssr,kalman"],
         r"--regularizers: expected one of 'none', 'fuse', 'ssr', got 'kalman'$"),
        (["--affinities", "l2"], r"--affinities: expected one of 'dot', 'softmax', 'cosine', "
                                 r"'projection', 'lsr', got 'l2'$"),
        (["--loops", "open,foo"], r"--loops: expected one of 'open', 'tracker', "
                                  r"'attention-overwrite', 'attention-gated', got 'foo'$"),
        (["--drifts", "dropped"], r"--drifts: expected one of 'iid', 'random_walk', 'bias', "
                                  r"'burst', 'outlier', got 'dropped'$"),
        (["--windows", ""], r"--windows: expected at least one value"),
        (["--windows", "2,,4"],
         r"--windows: expected comma-separated integers, got an empty item in '2,,4'$"),
        (["--loops", "open,"], r"--loops: expected comma-separated names, got an empty item"),
        (["--seeds", "many"], r"--seeds: invalid int value: 'many'$"),
        (["--seed", "-1"], r"--seed: expected a base seed >= 0, got -1$"),
        (["--resume", "--overwrite"], r"--resume, --overwrite: expected one of them, not both"),
        (["--windows", "0,8"], r"--windows: expected windows k >= 1, got \[0\]"),
        (["--alphas", "1.5"], r"--alphas: expected values in \[0, 1\]"),
        (["--seeds", "0"], r"--seeds: expected at least 1 seed"),
    ],
)
def test_bad_axis_fails_before_any_work(tmp_path: Path, args: list[str], message: str,
                                        capsys) -> None:
    out = tmp_path / "bad"
    err = _refused(["--quick", *args], out, capsys)
    assert re.search(message, err), err
    assert not out.exists(), "a rejected configuration must not create output"


def test_the_script_exits_2_with_the_one_line_error(tmp_path: Path) -> None:
    out = tmp_path / "bad"
    proc = _run(["--quick", "--loops", "foo"], out)
    assert proc.returncode == 2 and not out.exists()
    assert proc.stderr == (
        "drift_sweep.py: error: --loops: expected one of 'open', 'tracker', "
        "'attention-overwrite', 'attention-gated', got 'foo'\n"
    )


@pytest.mark.parametrize("flags", [["--quick"], ["--report-only"]])
def test_out_that_is_a_file_is_refused(tmp_path: Path, flags: list[str], capsys) -> None:
    target = tmp_path / "file.txt"
    target.write_text("keep me")
    assert "--out: expected a directory" in _refused(flags, target, capsys)
    assert target.read_text() == "keep me"


def test_resume_without_previous_run_is_refused(tmp_path: Path, capsys) -> None:
    err = _refused(["--quick", "--resume"], tmp_path / "none", capsys)
    assert "--resume: expected config.json" in err


def test_help_explains_every_flag() -> None:
    p = drift_sweep.parser()
    for action in p._actions:
        if action.option_strings and action.dest != "help":
            assert action.help and len(action.help) > 10, action.option_strings


def test_default_config_meets_the_sweep_requirements() -> None:
    cfg = SweepConfig()
    assert cfg.seeds >= 5
    assert set(cfg.windows) == {2, 4, 8, 16, 32, 64}
    assert set(cfg.alphas) == {0.1, 0.5, 0.9}
    cells = build_cells(cfg)
    studies = {c.study for c in cells}
    assert studies == set(cfg.studies)
    assert {c.loop for c in cells} == {"open", "tracker", "attention-overwrite",
                                       "attention-gated"}
    assert len({c.cell_id for c in cells}) == len(cells)


def test_quick_honours_explicit_axes_equal_to_the_defaults() -> None:
    args = drift_sweep.parser().parse_args(["--quick", "--seeds", "5", "--T", "200",
                                             "--feeds", "corrected,raw"])
    cfg = drift_sweep.config_from_args(args)
    assert cfg.quick and cfg.seeds == 5 and cfg.T == 200 and cfg.feeds == ("corrected", "raw")
    # ... and the quick values stay for the axes not given.
    assert cfg.windows == quick_config().windows


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--studies", "kstar", "--loops", "tracker"], r"'kstar' has no cell .*--loops"),
        (["--studies", "sparse", "--scenarios", "static"], r"'sparse' has no cell"),
        (["--studies", "kstar", "--kstar-sigma", "10"], r"--kstar-sigma, --kstar-ratios: .*pi/2"),
        (["--main-scenarios", "loop"],
         r"--main-scenarios: expected one of 'static', 'smooth', 'segments', got 'loop'"),
    ],
)
def test_axes_that_empty_a_study_fail_before_any_work(tmp_path: Path, args, message,
                                                      capsys) -> None:
    out = tmp_path / "empty"
    err = _refused(["--quick", *args], out, capsys)
    assert re.search(message, err), err
    assert not out.exists()


def test_lag_counts_the_recursion_of_the_corrected_feed() -> None:
    fuse = [np.array([1.0])] + [np.array([0.5, 0.5])] * 2000
    assert sweep.cells.weight_stats(fuse, "corrected")["lag"] == pytest.approx(1.0, rel=2e-3)
    uniform = [np.ones(min(t + 1, 8)) / min(t + 1, 8) for t in range(20000)]
    # Steady state of L = (sum_j (age_j + L_j)) / k with corrected slots: k (k - 1) / 2.
    assert sweep.cells.weight_stats(uniform, "corrected")["lag"] == pytest.approx(28, rel=3e-3)
    assert sweep.cells.weight_stats(uniform, "raw")["lag"] == pytest.approx(3.5, rel=1e-3)


def test_burst_covers_the_middle_fifth() -> None:
    spec = sweep.cells.injector("burst", 0.02, 200)
    assert (spec["start"], spec["length"]) == (80, 40)


# ------------------------------------------------------------------ what the terminal shows


def test_the_terminal_shows_one_short_line_per_claim(quick_proc) -> None:
    out, proc = quick_proc
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("claim  verdict")
    claims = lines[1:9]
    assert [int(ln.split()[0]) for ln in claims] == [1, 2, 3, 4, 5, 6, 7, 8]
    assert all(len(ln) < 100 for ln in lines), max(lines, key=len)
    assert lines[-2] == f"all tables and figures: {out / 'summary.md'}"
    assert re.fullmatch(rf"\d+ s; results in {re.escape(str(out))}/", lines[-1])
    # The same lines are summary.md's verdicts section.
    summary = (out / "summary.md").read_text()
    assert "\n".join(lines[:9]) in summary


def test_a_log_gets_a_progress_line_every_tenth(quick_proc) -> None:
    _, proc = quick_proc
    n = len(build_cells(quick_config()))
    err = proc.stderr.splitlines()
    assert err[0] == f"drift_sweep.py: {n} of {n} runs to do"
    steps = [re.fullmatch(r"drift_sweep\.py: (\d+) of (\d+) runs \((\d+) %\), (.+) elapsed, "
                          r"about (.+) left", ln) for ln in err[1:]]
    assert all(steps), err
    assert [int(m[3]) for m in steps] == list(range(10, 101, 10))
    assert int(steps[-1][1]) == n


def test_quiet_prints_only_the_final_line(tmp_path: Path, small_run: Path) -> None:
    out = tmp_path / "q"
    shutil.copytree(small_run, out)
    proc = _run([*SMALL, "--resume"], out)  # nothing left to run: fast
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert re.fullmatch(rf"\d+ s; results in {re.escape(str(out))}/\n", proc.stdout)


# --------------------------------------------------------------------------- Ctrl-C


def _lines_by_id(csv_path: Path) -> dict[str, str]:
    lines = csv_path.read_text().splitlines(keepends=True)[1:]
    return {next(csv.reader([ln]))[0]: ln for ln in lines}


@pytest.mark.parametrize("jobs", ["2", "1"])
def test_ctrl_c_keeps_whole_rows_and_resume_finishes_them(tmp_path: Path, small_run: Path,
                                                          jobs: str) -> None:
    part = tmp_path / "part"
    # In a session of its own, so that SIGINT goes to the sweep and its workers alone,
    # as a terminal's Ctrl-C goes to the whole foreground process group.
    proc = subprocess.Popen([sys.executable, str(SCRIPT), *SMALL, "--jobs", jobs, "--out",
                             str(part)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    csv_path = part / "results.csv"
    _wait_for_lines(csv_path, 6)
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and stdout == ""
    m = re.fullmatch(r"interrupted after (\d+) of (\d+) runs; continue with: (.+)\n", stderr)
    assert m, stderr
    reference = _lines_by_id(small_run / "results.csv")
    rows = _lines_by_id(csv_path)
    assert int(m[2]) == len(reference) and int(m[1]) == len(rows)
    assert 0 < len(rows) < len(reference), "the interrupt came too late or too early"
    assert csv_path.read_bytes().endswith(b"\n")
    for cell_id, line in rows.items():  # whole, and the very bytes of an uninterrupted run
        assert line == reference[cell_id]
    assert not (part / ".lock").exists()
    time.sleep(0.2)
    with pytest.raises(ProcessLookupError):  # no worker outlives the sweep
        os.killpg(proc.pid, 0)
    command = shlex.split(m[3])
    assert command[:2] == ["python", "experiments/drift_sweep.py"] and "--resume" in command
    done = subprocess.run([sys.executable, *command[1:], "--quiet", "--no-figures"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    _same_outputs(small_run, part)


# --------------------------------------------------------------------------- the output folder


def test_a_folder_of_another_configuration_is_refused_then_replaced(tmp_path: Path,
                                                                   small_run: Path,
                                                                   capsys) -> None:
    out = tmp_path / "r"
    shutil.copytree(small_run, out)
    (out / "figures").mkdir()
    (out / "figures" / "old.png").write_bytes(b"a figure of the old run")
    (out / "notes.txt").write_text("not the sweep's")
    before = _files(out)
    err = _refused([*SMALL, "--seeds", "1"], out, capsys)
    assert re.search(r"holds a run of a different configuration \(differs in: seeds\); use "
                     r"another --out, or add --overwrite to replace that run$", err.strip()), err
    assert _files(out) == before, "a refused run must write nothing"
    proc = _run([*SMALL, "--seeds", "1", "--overwrite"], out)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((out / "config.json").read_text())["seeds"] == 1
    assert {r["seed"] for r in store.read_rows(out / "results.csv", SWEEP)} == {0.0}
    assert not (out / "figures").exists(), "the old run's figures must go with it"
    assert (out / "notes.txt").read_text() == "not the sweep's"


def test_a_folder_with_other_files_is_refused(tmp_path: Path, capsys) -> None:
    (tmp_path / "thesis.tex").write_text("keep me")
    err = _refused(["--quick"], tmp_path, capsys)
    assert "is not empty and holds no run of this study (it has thesis.tex)" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thesis.tex"]


def test_the_same_configuration_runs_again_without_overwrite(tmp_path: Path,
                                                             small_run: Path) -> None:
    out = tmp_path / "again"
    shutil.copytree(small_run, out)
    proc = _run([*SMALL, "--jobs", "2"], out)
    assert proc.returncode == 0, proc.stderr
    _same_outputs(small_run, out)


def test_quick_has_its_own_default_folder(tmp_path: Path, monkeypatch, capsys) -> None:
    assert drift_sweep.default_out(False) == "results/drift_sweep"
    assert drift_sweep.default_out(True) == "results/drift_sweep_quick"
    monkeypatch.chdir(tmp_path)
    assert drift_sweep.main(["--quick", "--resume"]) == 2
    assert "earlier run in results/drift_sweep_quick," in capsys.readouterr().err
    assert not (tmp_path / "results").exists()


@pytest.mark.parametrize(
    ("out", "message"),
    [("", r"--out: expected a folder path, got ''$"),
     ("/proc/x", r"--out: cannot make a folder in /proc \(.+\)$"),
     ("/sys/foo", r"--out: cannot make a folder in /sys \(.+\)$")],
)
def test_a_bad_out_is_one_line_before_any_work(tmp_path: Path, out: str, message: str) -> None:
    if out.startswith(("/proc", "/sys")) and not Path(out).parent.is_dir():
        pytest.skip(f"no {Path(out).parent} here")
    proc = subprocess.run([sys.executable, str(SCRIPT), "--quick", "--out", out],
                          capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("drift_sweep.py: error: ")
    assert re.search(message, proc.stderr.strip()), proc.stderr
    assert list(tmp_path.iterdir()) == []


_HOLD = """
import sys, time
from studykit import output_folder
with output_folder.FolderLock(__import__("pathlib").Path(sys.argv[1])):
    print("held", flush=True)
    time.sleep(60)
"""


@pytest.mark.parametrize("flags", [["--quick"], ["--report-only"]])
def test_a_folder_in_use_is_refused(tmp_path: Path, small_run: Path, flags, capsys) -> None:
    out = tmp_path / "busy"
    shutil.copytree(small_run, out)
    env = {**os.environ, "PYTHONPATH": str(ROOT / "experiments")}
    holder = subprocess.Popen([sys.executable, "-c", _HOLD, str(out)], env=env,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        before = _files(out)
        args = flags if flags == ["--report-only"] else [*SMALL, "--resume"]
        err = _refused(args, out, capsys)
        assert f"is in use by another run (pid {holder.pid})" in err
        assert _files(out) == before
    finally:
        holder.kill()
        holder.wait()


def test_seed_draws_an_independent_replication() -> None:
    ids = [c.cell_id for c in build_cells(quick_config())]
    assert {c.seed for c in build_cells(quick_config())} == {0, 1}
    other = build_cells(quick_config(seed=7))
    assert {c.seed for c in other} == {7, 8}
    assert not set(ids) & {c.cell_id for c in other}
    cfg = quick_config(seed=7)
    words = shlex.split(drift_sweep.resume_command(cfg, Path("r")))
    assert words[-2:] == ["--seed", "7"]
    assert drift_sweep.config_from_args(drift_sweep.parser().parse_args(words[2:])) == cfg
    # A folder written before --seed existed ran with seed 0.
    old = json.loads(SweepConfig().to_json())
    del old["seed"]
    assert SweepConfig.from_json(json.dumps(old)) == SweepConfig()


def test_another_seed_keeps_every_study_and_figure(tmp_path: Path) -> None:
    out = tmp_path / "s3"
    proc = _run(["--quick", "--studies", "loop,long", "--loops", "open,attention-gated",
                 "--seed", "3", "--quiet"], out)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in (out / "figures").glob("*.png")) == [
        "deviation_over_time.png", "loop_affinity.png"]
    summary = (out / "summary.md").read_text()
    assert "2 seeds, 3 to 4)" in summary and "| 5 |" in summary
    assert "| 5 | On a loop" in summary and "invalid" not in summary


def test_a_folder_from_before_seed_still_resumes_and_reports(tmp_path: Path,
                                                             small_run: Path) -> None:
    out = tmp_path / "old"
    shutil.copytree(small_run, out)
    old = json.loads((out / "config.json").read_text())
    del old["seed"]  # as written before --seed existed
    (out / "config.json").write_text(json.dumps(old, sort_keys=True, indent=1))
    assert _report_only(out, "--no-figures").returncode == 0
    proc = _run([*SMALL, "--resume"], out)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((out / "config.json").read_text())["seed"] == 0  # today's form
    _same_outputs(small_run, out, (*OUTPUTS, "config.json"))
