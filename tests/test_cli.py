"""The ``grassmann-ssr diagnose`` command (grassmann_ssr.cli) and what it shows
(grassmann_ssr.verdict): the verdict, the JSON, the figure, the one-line errors."""

from __future__ import annotations

import hashlib
import io
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from grassmann_ssr import __version__, cli, theory, trajectories, verdict


def run(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = cli.main(list(argv), out=out, err=err)
    return code, out.getvalue(), err.getvalue()


def sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def bases(tmp_path_factory):
    tr = trajectories.make_trajectory("smooth", 12, 2, 400, rng=0, speed=0.002,
                                      drift=[trajectories.IIDNoise(0.01)])
    path = tmp_path_factory.mktemp("bases") / "bases.npy"
    np.save(path, tr.observed)
    return path, tr.observed


@pytest.fixture(scope="module")
def memory_stream(tmp_path_factory):
    """Token states seen through an exponential memory of 0.6 (a model with memory)."""
    rng = np.random.default_rng(1)
    T, shape = 500, (10, 6)
    direction = rng.normal(size=shape)
    direction /= np.linalg.norm(direction)
    e = np.zeros(shape)
    X = []
    for t in range(T):
        e = 0.6 * e + 0.4 * 0.05 * rng.normal(size=shape)
        X.append(2.0 + 0.004 * t * direction + e)
    path = tmp_path_factory.mktemp("tokens") / "tokens.npy"
    np.save(path, np.array(X, dtype=np.float32))
    return path, np.array(X, dtype=np.float32)


def test_verdict_json_and_figure(tmp_path, bases):
    path, X = bases
    before = sha(path)
    code, out, err = run("diagnose", str(path), "--json", str(tmp_path / "d.json"),
                         "--plot", str(tmp_path / "d.png"), "--n-boot", "50")
    assert code == 0, err
    lines = out.splitlines()
    assert max(len(line) for line in lines) < 100
    assert lines[1].startswith("verdict  identifiable")
    assert any(line.startswith("advice   SSR should help") for line in lines)
    assert sum("post hoc (cascade)" in line for line in lines) == 2
    assert sum("inside the loop (feedback)" in line for line in lines) == 2
    assert sha(path) == before  # the input is never modified
    rec = json.loads((tmp_path / "d.json").read_text())
    want = theory.diagnose(X, n_boot=50, rng=0)
    assert rec["version"] == __version__ and rec["input"]["sha256"] == before
    assert rec["input"]["frames"] == 400 and rec["input"]["state_shape"] == [12, 2]
    assert rec["metric"] == "projection" and rec["coordinates"] == 20
    for name in ("speed", "noise", "memory", "sigma"):
        assert rec[name] == pytest.approx(getattr(want, name), rel=1e-9)
    assert rec["intervals"]["speed"] == pytest.approx(list(want.intervals["speed"]), rel=1e-9)
    cascade = {p["feed"]: p for p in rec["predictions"] if p["placement"] == "cascade"}
    assert {f: cascade[f]["best_window"] for f in cascade} == want.best_window
    np.testing.assert_allclose(rec["variogram"]["measured"], want.variogram, rtol=1e-12)
    assert (tmp_path / "d.png").stat().st_size > 10_000
    # The lines show the JSON's numbers (three significant digits).
    assert f"v = {rec['speed']:.3g} per frame" in out


def test_figure_follows_the_studies_conventions(tmp_path, memory_stream):
    figstyle = pytest.importorskip("studykit.figstyle",
                                   reason="experiments/studykit/figstyle needs matplotlib")
    d = theory.diagnose(memory_stream[1], n_boot=0)
    fig = verdict.figure(d, title="tokens.npy")
    # figstyle.save checks fonts >= 9 pt, legends off the data, tick labels on every
    # panel, and raises ValueError naming what breaks them.
    figstyle.save(fig, tmp_path / "fig.png")
    assert (tmp_path / "fig.png").exists()


def test_feedback_window_is_the_minimum_of_the_predicted_ratio(memory_stream):
    d = theory.diagnose(memory_stream[1], n_boot=0)
    assert d.memory > 0.3  # the model's memory is seen
    for feed in ("raw", "corrected"):
        # The scan against the diagnosis's own cascade optimum (theory's scan) ...
        assert verdict.best_window(d, feed, "cascade") == pytest.approx(
            (d.best_window[feed], d.ratio[feed]), rel=1e-12)
        # ... and the feedback optimum against brute force over k = 1..80.
        k, ratio = verdict.best_window(d, feed, "feedback")
        brute = [d.predicted_ratio(j, feed, "feedback") for j in range(1, 81)]
        assert k == 1 + int(np.argmin(brute))
        assert ratio == pytest.approx(min(brute), rel=1e-12)


def test_not_identifiable_is_said_and_advised(tmp_path):
    # A static state with white noise: the truth part of the variogram is flat, which the
    # errors' plateau explains as well (docs/theory.md, T17: not identifiable).
    rng = np.random.default_rng(5)
    np.save(tmp_path / "slow.npy", 3.0 + 0.01 * rng.normal(size=(200, 5)))
    code, out, err = run("diagnose", str(tmp_path / "slow.npy"), "--n-boot", "20")
    assert code == 0, err
    assert "verdict  NOT identifiable:" in out
    assert "advice   Do not decide from this stream" in out
    assert max(len(line) for line in out.splitlines()) < 100


def test_progress_lines_off_a_terminal_and_quiet(bases):
    path, _ = bases
    code, out, err = run("diagnose", str(path), "--n-boot", "0")
    assert code == 0
    assert err.splitlines()[0] == "grassmann-ssr: reading 400 frames"
    assert err.splitlines()[-1].startswith("grassmann-ssr: 400 of 400 frames (100 %)")
    code, out, err = run("diagnose", str(path), "--n-boot", "0", "--quiet")
    assert code == 0 and out == "" and err == ""


def test_progress_bar_on_a_terminal():
    pytest.importorskip("tqdm")

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    p = cli.Progress(10, Terminal(), quiet=False)
    assert p.mode == "bar"
    p(5)
    p(10)
    p.close()
    assert cli.Progress(10, io.StringIO(), quiet=False).mode == "lines"


def test_python_dash_m(bases):
    path, _ = bases
    proc = subprocess.run([sys.executable, "-m", "grassmann_ssr", "diagnose", str(path),
                           "--n-boot", "0"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "verdict  identifiable" in proc.stdout
    proc = subprocess.run([sys.executable, "-m", "grassmann_ssr", "diagnose"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "Traceback" not in proc.stderr


def _bad_inputs(tmp):
    """(name, argv, words the one line must hold)."""
    np.save(tmp / "one_d.npy", np.arange(50.0))
    np.save(tmp / "empty.npy", np.zeros((0, 4, 4)))
    np.save(tmp / "short.npy", np.ones((10, 3)))
    X = np.random.default_rng(0).normal(size=(60, 3, 3))
    X[33, 1, 1] = np.inf
    np.save(tmp / "inf.npy", X)
    np.savez(tmp / "z.npz", states=np.ones((40, 3)))
    folder = tmp / "frames"
    folder.mkdir()
    for t in range(30):
        np.save(folder / f"f{t}.npy", np.ones((3, 3)) if t != 17 else np.ones((3, 4)))
    nan_folder = tmp / "nanframes"
    nan_folder.mkdir()
    rng = np.random.default_rng(1)
    for t in range(40):
        np.save(nan_folder / f"f{t}.npy", rng.normal(size=(3, 3)) if t != 21
                else np.full((3, 3), np.nan))
    (tmp / "x.txt").write_text("hello")
    (tmp / "garbage.npy").write_bytes(b"\x00" * 100)
    return [
        ("missing", ["missing.npy"], ["missing.npy", "no such file"]),
        ("unreadable", ["garbage.npy"], ["garbage.npy", "not a .npy file"]),
        ("unknown format", ["x.txt"], ["x.txt", "unknown format '.txt'"]),
        ("wrong key", ["z.npz", "--key", "stats"], ["z.npz", "no array 'stats'"]),
        ("mixed shapes", ["frames"], ["frames", "frame 17 (f17.npy)", "differs"]),
        ("NaN frame", ["nanframes"], ["nanframes", "frame 21 (f21.npy): NaN or Inf"]),
        ("Inf frame", ["inf.npy"], ["inf.npy", "frame 33: NaN or Inf"]),
        ("too short", ["short.npy"], ["short.npy", "too short: 10 frames"]),
        ("too short for --max-lag", ["inf.npy", "--max-lag", "40"],
         ["inf.npy", "too short: 60 frames", "lower --max-lag"]),
        ("1-D", ["one_d.npy"], ["one_d.npy", "1-D array"]),
        ("0-length", ["empty.npy"], ["empty.npy", "0 frames"]),
        ("--json on the input", ["inf.npy", "--json", "inf.npy"], ["--json", ".json file"]),
        ("--json in the input folder", ["frames", "--json", "frames/d.json"],
         ["--json", "is the input (or inside it)"]),
        ("--plot in a missing folder", ["inf.npy", "--plot", "nowhere/d.png"],
         ["--plot", "does not exist"]),
        ("--rank without --span", ["inf.npy", "--rank", "2"], ["--rank"]),
        ("bad flag", ["inf.npy", "--n-boot", "-1"], ["--n-boot"]),
        ("unknown flag", ["inf.npy", "--frobnicate"], ["unrecognized"]),
    ]


def _is_progress(line: str) -> bool:
    return line.startswith("grassmann-ssr: reading ") or " frames (" in line


def test_bad_inputs_get_one_line_and_exit_2(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for name, argv, words in _bad_inputs(tmp_path):
        code, out, err = run("diagnose", *argv)
        assert code == 2, (name, err)
        assert out == "", name
        # Progress lines may come before an error found during the pass (a NaN frame);
        # the error itself is the last line, and the only one.
        lines = [ln for ln in err.splitlines() if not _is_progress(ln)]
        assert err.endswith("\n") and len(lines) == 1, (name, err)
        assert lines[0].startswith("grassmann-ssr: error: "), (name, err)
        assert err.splitlines()[-1] == lines[0]
        assert "Traceback" not in err
        for w in words:
            assert w in err, (name, w, err)


def test_malicious_pt_is_refused_and_does_not_run(tmp_path):
    torch = pytest.importorskip("torch")

    marker = tmp_path / "marker"

    class Payload:
        def __reduce__(self):
            import os

            return (os.system, (f"touch {marker}",))

    torch.save([Payload()], tmp_path / "evil.pt")
    before = sha(tmp_path / "evil.pt")
    code, out, err = run("diagnose", str(tmp_path / "evil.pt"))
    assert code == 2 and out == "" and err.count("\n") == 1
    assert "evil.pt: refused: its pickle would run code" in err
    assert not marker.exists()
    assert sha(tmp_path / "evil.pt") == before


def test_plot_without_matplotlib_is_a_usage_error(tmp_path, bases, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib: ImportError
    code, _, err = run("diagnose", str(bases[0]), "--plot", str(tmp_path / "x.png"))
    assert code == 2 and "--plot: needs matplotlib" in err
    assert not (tmp_path / "x.png").exists()


def test_json_strict_numbers(tmp_path):
    # A static stream (no motion): the truth's motion is not resolved, so no best window
    # (null in JSON, never a finite-looking number); JSON has no Infinity and no NaN.
    rng = np.random.default_rng(5)
    np.save(tmp_path / "static.npy", 3.0 + 0.01 * rng.normal(size=(200, 5)))
    code, _, err = run("diagnose", str(tmp_path / "static.npy"), "--n-boot", "0",
                         "--json", str(tmp_path / "s.json"))
    assert code == 0, err
    text = (tmp_path / "s.json").read_text()
    rec = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON: {c}"))
    assert rec["intervals"]["speed"] == [None, None]  # NaN without a bootstrap: null
    windows = [p["best_window"] for p in rec["predictions"]]
    assert not rec["identifiable"]
    assert windows == [None] * 4 and [p["ratio"] for p in rec["predictions"]] == [None] * 4
    assert math.isfinite(rec["memory"])


def test_the_tutorial_shows_what_the_command_prints(tmp_path, monkeypatch):
    page = (Path(__file__).resolve().parents[1] / "docs" / "diagnose.md").read_text()
    m = re.search(r"## 2\. Run the diagnostic\n(.*?)```python\n(.*?)```.*?```bash\n(.*?)\n```"
                  r".*?```text\n(.*?)```", page, re.S)
    assert m, "docs/diagnose.md: the worked example's blocks were not found"
    code, command, shown = m[2], m[3], m[4]
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "docs/diagnose.md", "exec"), {})
    argv = command.split()
    assert argv[:2] == ["grassmann-ssr", "diagnose"]
    rc, out, err = run(*argv[1:])
    assert rc == 0, err
    assert out.splitlines() == shown.splitlines()
    assert (tmp_path / "diagnosis.json").exists() and (tmp_path / "diagnosis.png").exists()
