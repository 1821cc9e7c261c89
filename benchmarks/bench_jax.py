"""Benchmark of the jitted JAX SSR step, as ratios measured in one run.

Run: ``python benchmarks/bench_jax.py`` (about a minute on the CPU; ``--quick``
for a smoke run on a small state, as the tests do). Prints one table.

The state is CUT3R's, ``[1, 768, 768]`` float32, window 8, state granularity,
the window full (steady state). The jitted step of
:mod:`grassmann_ssr.jax_backend` (``jax.jit(jax.vmap(step), donate_argnums=0)``:
the user's idiom, the state donated so that the window's one slot write is in
place) is measured against

- its floor, written directly in JAX and jitted the same way: the two
  matrix-vector products over the window (the inner products ``W x`` and the
  combination ``c W``, here with the dot weights ``g / sum g``) and the write
  of the result into one slot of the donated window;
- the same step with a mask (all True), as CUT3R passes one, without
  donation (every call then copies the window), and with token granularity;
- ``TorchSSR.step`` and the NumPy reference ``selfexpr.SSR.step`` on the same
  states (when torch is installed).

Threads: every library runs single-threaded, so that the ratios compare the
code and not the thread pools: ``OMP_NUM_THREADS``, ``OPENBLAS_NUM_THREADS``,
``MKL_NUM_THREADS`` (NumPy, torch) and XLA's CPU flags
``--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1`` are set
before NumPy, torch and jax are imported (unless already set), and
``torch.set_num_threads(1)``. Timings are the best single call over
interleaved rounds (``benchmarks/_timing.py``); every JAX call ends with
``block_until_ready()``, so the time covers the computation and not only its
dispatch. On a GPU the same script runs unchanged (jax places the arrays on
its default device); the torch and NumPy rows stay on the CPU.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)

import argparse  # noqa: E402
import platform  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402

from _timing import best_times  # noqa: E402
from grassmann_ssr.selfexpr import SSR  # noqa: E402

K = 8


def _states(steps: int, n: int, d: int) -> list[np.ndarray]:
    # LayerNorm-like states near a common state (what CUT3R's states look like).
    rng = np.random.default_rng(0)
    base = rng.standard_normal((1, n, d), dtype=np.float32)
    return [base + np.float32(0.1) * rng.standard_normal((1, n, d), dtype=np.float32)
            for _ in range(steps)]


def _cycle(fn: Callable[[int], object]) -> Callable[[], object]:
    i = [0]

    def call() -> object:
        i[0] += 1
        return fn(i[0])

    return call


def cases(n: int, d: int) -> list[tuple[str, Callable[[], object]]]:
    """The timed calls, each on the same states, the window full before timing."""
    import jax
    import jax.numpy as jnp
    from jax import lax

    from grassmann_ssr import jax_backend as jb

    host = _states(12, n, d)
    xs = [jnp.asarray(s) for s in host]

    # The jitted step, donated (in place) and not.
    donated = jax.jit(jax.vmap(jb.step), donate_argnums=0)
    plain = jax.jit(jax.vmap(jb.step))
    mask = jnp.ones((1,), bool)
    box = {key: jb.init((1, n, d), "float32", window=K) for key in ("donated", "plain", "mask")}
    box["token"] = jb.init((1, n, d), "float32", window=K, granularity="token")
    for x in xs[:K]:
        box["donated"], _ = donated(box["donated"], x)
        box["plain"], _ = plain(box["plain"], x)
        box["mask"], _ = donated(box["mask"], x, mask)
        box["token"], _ = donated(box["token"], x)

    def jax_step(i: int, key: str, fn: Callable) -> object:
        box[key], y = fn(box[key], xs[i % len(xs)], mask if key == "mask" else None)
        return y.block_until_ready()

    # The floor: two matrix-vector products over the window and one slot write.
    def floor_step(window, pos, x):
        flat = window.reshape(K, -1)
        g = jnp.dot(flat, x.reshape(-1), precision=lax.Precision.HIGHEST)
        c = g / g.sum()
        y = jnp.dot(c, flat, precision=lax.Precision.HIGHEST).reshape(x.shape)
        zero = jnp.zeros((), jnp.int32)
        return lax.dynamic_update_slice(window, y[None], (pos, zero, zero)), (pos + 1) % K, y

    floor = jax.jit(floor_step, donate_argnums=0)
    x1 = [x[0] for x in xs]  # sliced once here, not in the timed call
    fbox = {"w": jnp.stack(x1[:K]), "p": jnp.zeros((), jnp.int32)}

    def floor_call(i: int) -> object:
        fbox["w"], fbox["p"], y = floor(fbox["w"], fbox["p"], x1[i % len(x1)])
        return y.block_until_ready()

    reg = SSR(window=K)
    for s in host[:K]:
        reg.step(s[0])
    out: list[tuple[str, Callable[[], object]]] = [
        (f"floor: 2 jnp.dot over the window ({K}, {n * d}) + slot write", _cycle(floor_call)),
        ("jax_backend.step dot/state/corrected, jit, donated",
         _cycle(lambda i: jax_step(i, "donated", donated))),
        ("jax_backend.step ... with a mask (CUT3R passes one)",
         _cycle(lambda i: jax_step(i, "mask", donated))),
        ("jax_backend.step ... jit, not donated (copies the window)",
         _cycle(lambda i: jax_step(i, "plain", plain))),
        ("jax_backend.step dot/token/corrected, jit, donated",
         _cycle(lambda i: jax_step(i, "token", donated))),
        ("NumPy selfexpr.SSR.step dot/state/corrected",
         _cycle(lambda i: reg.step(host[i % len(host)][0]))),
    ]
    try:
        import torch
    except ImportError:
        return out
    from grassmann_ssr.torch_backend import TorchSSR

    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))
    ts = [torch.from_numpy(s.copy()) for s in host]
    tssr = TorchSSR(K)
    for s in ts[:K]:
        tssr.step(s)
    out.append(("TorchSSR.step dot/state/corrected", _cycle(lambda i: tssr.step(ts[i % len(ts)]))))
    ttok = TorchSSR(K, granularity="token")
    for s in ts[:K]:
        ttok.step(s)
    out.append(("TorchSSR.step dot/token/corrected", _cycle(lambda i: ttok.step(ts[i % len(ts)]))))
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--quick", action="store_true",
                    help="a smoke run: a [1, 32, 32] state, 2 repeats (the tests run this)")
    args = ap.parse_args(argv)
    import jax

    n = d = 32 if args.quick else 768
    repeats = 2 if args.quick else args.repeats
    try:
        import torch
        tv = torch.__version__
    except ImportError:
        tv = "not installed"
    print(f"# bench_jax: jax {jax.__version__} on {jax.devices()[0].platform}, torch {tv}, "
          f"numpy {np.__version__}, {platform.machine()}, Python {platform.python_version()}, "
          f"XLA_FLAGS={os.environ.get('XLA_FLAGS')!r}, state [1, {n}, {d}] float32, window {K}")
    rows = cases(n, d)
    times = best_times([fn for _, fn in rows], repeats, 3, per_call=True)
    t_floor, t_numpy = times[0], times[5]
    print(f"\n  {'case':58s} {'ms':>8s} {'/ floor':>8s} {'/ NumPy':>8s}")
    for (name, _), t in zip(rows, times, strict=True):
        print(f"  {name:58s} {t * 1e3:8.3f} {t / t_floor:8.2f} {t / t_numpy:8.2f}")


if __name__ == "__main__":
    main()
