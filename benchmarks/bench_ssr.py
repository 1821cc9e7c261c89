"""Benchmark of the streaming SSR step, as ratios measured in one run.

Run: ``python benchmarks/bench_ssr.py`` (about a minute and a half). Prints one table:

1. ``SSR.step`` at CUT3R's size (state 768 x 768 float32, window 8, the
   paper's "dot" affinity, combine "linear") against the floor measured in
   the same run. The floor is the work no step can avoid: one matrix-vector
   product of the ring buffer with the new state (the inner products), one of
   the weights with the buffer (the combination), and writing the new state
   into one slot -- on a ring buffer of the same layout as the step's
   ((window, N, D) for state granularity, (N, window, D) per token), with a
   fresh state each call taken in turn from 16 states (more than a cache
   holds), never a cache-hot fixed vector. Target for the paper's
   configuration (dot, state, feed "corrected"): ratio <= 1.3. Reported for
   dot/state and dot/token, both feeds, and softmax.
   Then what each ratio is made of (section 1b): the passes over a state
   (one read or one write of N x D values) that the configuration makes
   beyond the floor's 2k + 4, counted in docs/ssr.md ("Cost"), and the
   fixed cost of its small-array arithmetic (weights, Gram row, checks),
   measured as the step's time minus the floor's on a state of the same
   number of rows but D = 4, where the passes cost next to nothing.
   Predicted ratio = (2k + 4 + extra passes) / (2k + 4) + fixed cost / floor.
   Every timed call starts with cold caches (a pass over 64 MiB before it).
2. The incremental step (kept Gram matrix, one new row) against recomputing
   the full k x k affinity of the window at each step (``ssr`` on the window).
3. Peak traced memory (tracemalloc) of a stream of 10^4 steps against 10^2
   steps. The 10^4-step run uses a small state (64 x 64 float32) to keep the
   run short; memory must not grow with the sequence length (ratio ~ 1).

BLAS runs single-threaded (threadpoolctl when installed, and
``OPENBLAS_NUM_THREADS=1`` and friends, set before NumPy is imported unless
already set): on a small shared machine a multi-threaded ``gemv`` whose
worker threads spin between calls varies by a factor of 10 from one call to
the next, which hides the ratio being measured. Timings are the best of
interleaved repeats, on whatever machine runs the script; only the ratios are
meant to be compared across machines.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import platform  # noqa: E402
import tracemalloc  # noqa: E402

import numpy as np  # noqa: E402

from _timing import best_times, one_blas_thread  # noqa: E402
from grassmann_ssr.selfexpr import SSR, ssr  # noqa: E402

N_TOK, D = 768, 768
K = 8


def _stream(rng: np.random.Generator, steps: int, shape: tuple[int, ...]) -> list[np.ndarray]:
    # LayerNorm-like states near a common state (what CUT3R's states look like).
    base = rng.standard_normal(shape).astype(np.float32)
    return [
        (base + 0.1 * rng.standard_normal(shape)).astype(np.float32) for _ in range(steps)
    ]


class _Floor:
    """The unavoidable work of one step on a ring buffer laid out like the step's.

    ``g = <ring slots, x>``, ``out = sum_j c_j ring_j`` and ``ring[p] = x``, with
    ``x`` the next of the 16 states (never a cache-hot fixed vector): 2k + 4
    passes over a state (k + 1 reads, k reads and a write, a read and a write).
    """

    def __init__(self, states: list[np.ndarray], token: bool) -> None:
        self.token = token
        window = np.stack(states[:K])  # (K, N, D)
        self.ring = np.ascontiguousarray(window.swapaxes(0, 1)) if token else window.copy()
        n_tok = states[0].shape[0]
        self.c = np.full((n_tok, 1, K) if token else K, 1.0 / K, dtype=np.float32)
        self.xs = iter(states * 100_000)
        self.p = 0

    def __call__(self) -> np.ndarray:
        x = next(self.xs)
        if self.token:
            np.matmul(self.ring, x[:, :, None])
            out = np.matmul(self.c, self.ring)[:, 0, :]
            self.ring[:, self.p] = x
        else:
            flat = self.ring.reshape(K, -1)
            flat @ x.reshape(-1)
            out = self.c @ flat
            self.ring[self.p] = x
        self.p = (self.p + 1) % K
        return out


FLOOR_PASSES = 2 * K + 4

#: Bytes written before each timed step to evict the caches (twice a 32 MiB L3).
EVICT_BYTES = 64 * 2**20

# (name, granularity, SSR options, passes beyond the floor's; docs/ssr.md "Cost").
# State granularity: <x, x> is its own pass (the slot of x keeps its old state
# until the step is accepted), and x is read once more when the window lies
# around the slot of x in two pieces ((k - 2) / k of the steps); the floor's
# read of the leaving state is not made. Token granularity: one batched
# product over all k slots, so only <x, x> is extra. feed="corrected" writes
# the slot twice (x for the combination, then S_hat).
CONFIGS = [
    ("dot/state/corrected (the paper's)", "state", dict(affinity="dot", feed="corrected"),
     2 + (K - 2) / K),
    ("dot/state/raw", "state", dict(affinity="dot", feed="raw"), (K - 2) / K),
    ("softmax/state/corrected", "state", dict(affinity="softmax", feed="corrected"),
     2 + (K - 2) / K),
    ("dot/token/corrected", "token", dict(affinity="dot", feed="corrected"), 3.0),
    ("dot/token/raw", "token", dict(affinity="dot", feed="raw"), 1.0),
]


def _step_times(
    rng: np.random.Generator, repeats: int, shape: tuple[int, int]
) -> tuple[dict[str, float], list[float]]:
    """Best seconds per call of the two floors and of each configuration's step."""
    states = _stream(rng, 16, shape)
    fns = [_Floor(states, token=False), _Floor(states, token=True)]
    for _, gran, kw, _ in CONFIGS:
        reg = SSR(window=K, granularity=gran, **kw)
        for s in states[:K]:  # fill the window: steady state
            reg.step(s)
        it = iter(states * 100_000)
        fns.append(lambda reg=reg, it=it: reg.step(next(it)))
    # Every timed call starts with cold caches, as a step does after the rest of a
    # model's forward pass, and whatever case ran before it (without this, a case
    # that runs right after another one reading the same state finds it in cache).
    scratch = np.zeros(EVICT_BYTES // 8)
    times = best_times(fns, repeats, before=lambda: scratch.__iadd__(1.0))
    return {"state": times[0], "token": times[1]}, times[2:]


def bench_step(
    rng: np.random.Generator, repeats: int
) -> tuple[list[tuple[str, float, float]], list[tuple[str, float, float]]]:
    """Section 1 (each step against its floor) and section 1b (what the ratio is made of)."""
    floor_t, times = _step_times(rng, repeats, (N_TOK, D))
    # The same steps where a pass costs next to nothing: what is left is the
    # fixed cost of the small-array work (the (N, k) weights for tokens).
    small_floor, small_times = _step_times(rng, repeats, (N_TOK, 4))
    rows = [
        ("floor, state layout (8, 768, 768): 2 gemv + 1 slot", floor_t["state"], 1.0),
        ("floor, token layout (768, 8, 768): 2 gemv + 1 slot", floor_t["token"], 1.0),
    ]
    parts = []
    for (name, gran, _, extra), t, t_small in zip(CONFIGS, times, small_times, strict=True):
        rows.append((f"SSR.step {name}", t, t / floor_t[gran]))
        fixed = max(t_small - small_floor[gran], 0.0)
        predicted = (FLOOR_PASSES + extra) / FLOOR_PASSES + fixed / floor_t[gran]
        parts.append((f"{name.split(' ')[0]}: +{extra:.2f} passes, fixed {fixed * 1e6:.0f} us",
                      predicted, t / floor_t[gran]))
    return rows, parts


def bench_incremental(rng: np.random.Generator, repeats: int) -> list[tuple[str, float, float]]:
    states = _stream(rng, 16, (N_TOK, D))
    reg = SSR(window=K)
    for s in states[:K]:
        reg.step(s)
    it = iter(states * 10_000)
    window = np.stack(states[:K])

    def full() -> None:
        ssr(window, "dot")  # full k x k affinity and all k corrections, float64

    def full_last_row() -> None:
        # Recompute the whole Gram matrix (float32 GEMM) and correct the current state only.
        Wf = window.reshape(K, -1)
        G = (Wf @ Wf.T).astype(np.float64)
        c = G[-1] / G[-1].sum()
        c.astype(np.float32) @ Wf

    t_inc, t_row, t_full = best_times(
        [lambda: reg.step(next(it)), full_last_row, full], repeats, inner=1
    )
    return [
        ("SSR.step (incremental Gram row)", t_inc, 1.0),
        ("recompute k x k Gram, last row only (float32)", t_row, t_row / t_inc),
        ("ssr() on the window (k x k affinity, float64)", t_full, t_full / t_inc),
    ]


def bench_memory(rng: np.random.Generator) -> list[tuple[str, float, float]]:
    shape = (64, 64)
    states = _stream(rng, 64, shape)
    peaks = {}
    for steps in (100, 10_000):
        reg = SSR(window=K)
        tracemalloc.start()
        for t in range(steps):
            reg.step(states[t % len(states)])
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        peaks[steps] = peak
    return [
        ("peak memory, 10^2 steps (64 x 64 float32)", peaks[100], 1.0),
        ("peak memory, 10^4 steps (64 x 64 float32)", peaks[10_000], peaks[10_000] / peaks[100]),
    ]


def main() -> None:
    rng = np.random.default_rng(0)
    repeats = 60
    with one_blas_thread() as threads:
        print(f"# bench_ssr: numpy {np.__version__}, {platform.machine()}, "
              f"{platform.python_implementation()} {platform.python_version()}, "
              f"BLAS threads {threads}")
        print(f"{'case':58s} {'value':>12s} {'ratio':>7s}")
        print("-" * 79)
        step_rows, parts = bench_step(rng, repeats)
        print("1. step vs floor (target for the paper's configuration <= 1.3)")
        for name, value, ratio in step_rows:
            print(f"  {name:56s} {value * 1e3:9.3f}  ms {ratio:6.2f}")
        print(f"1b. what each ratio is made of ({FLOOR_PASSES} passes in the floor)"
              f"{'predicted':>14s} {'ratio':>7s}")
        for name, predicted, ratio in parts:
            print(f"  {name:56s} {predicted:13.2f} {ratio:6.2f}")
        for title, rows, unit in (
            ("2. incremental vs full recomputation", bench_incremental(rng, repeats), "ms"),
            ("3. memory vs sequence length (target ratio ~ 1)", bench_memory(rng), "KiB"),
        ):
            print(title)
            for name, value, ratio in rows:
                v = value * 1e3 if unit == "ms" else value / 1024
                print(f"  {name:56s} {v:9.3f} {unit:>3s} {ratio:6.2f}")


if __name__ == "__main__":
    main()
