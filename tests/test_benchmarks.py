"""The benchmark scripts import cleanly and their timing loop measures what it says.

The benchmarks themselves are not run here (timings are not assertions); this
catches a script that would fail before printing its table.
"""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import pytest

from _timing import best_times

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _import(path: Path):
    spec = importlib.util.spec_from_file_location(f"_bench_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # the scripts run only under __main__
    return module


@pytest.mark.parametrize("name", ["bench_manifold", "bench_ssr", "bench_torch", "bench_diagnose",
                                  "bench_jax"])
def test_benchmark_script_imports(name: str) -> None:
    if name == "bench_torch":
        pytest.importorskip("torch", reason="bench_torch needs the optional torch")
    module = _import(BENCH / f"{name}.py")
    assert callable(module.main)


def test_bench_jax_quick_run_prints_its_table(capsys) -> None:
    # The whole script on a small state (--quick): every row is timed and its ratio
    # to the floor printed. Timings are not asserted; that they exist is.
    pytest.importorskip("jax", reason="bench_jax needs the optional jax")
    _import(BENCH / "bench_jax.py").main(["--quick"])
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("  ") and "ms" not in line]
    assert rows[0].split()[0] == "floor:" and len(rows) >= 5
    assert all(float(r.split()[-2]) > 0 for r in rows)  # the "/ floor" column


@pytest.mark.parametrize("per_call", [False, True])
def test_best_times_orders_a_slow_and_a_fast_call(per_call: bool) -> None:
    fast = lambda: None  # noqa: E731
    slow = lambda: time.sleep(2e-3)  # noqa: E731
    t_fast, t_slow = best_times([fast, slow], repeats=3, inner=2, per_call=per_call)
    assert 0 <= t_fast < 1e-3 <= 2e-3 <= t_slow < 0.5



@pytest.mark.parametrize("per_call", [False, True])
def test_best_times_runs_its_before_hook_untimed_before_each_timed_call(per_call) -> None:
    calls: list[str] = []
    fns = [lambda: calls.append("a"), lambda: calls.append("b")]
    times = best_times(fns, repeats=2, inner=2, per_call=per_call,
                       before=lambda: (calls.append("-"), time.sleep(0.05)))
    block = "-aa-bb" if not per_call else "-a-a-b-b"
    assert "".join(calls) == block * 2
    assert max(times) < 0.05  # the hook's sleep is not timed
