"""The timing loop shared by the benchmarks: interleaved best-of-N, in one process."""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Iterator, Sequence


def best_times(
    fns: Sequence[Callable[[], object]],
    repeats: int,
    inner: int = 1,
    *,
    per_call: bool = False,
    before: Callable[[], object] | None = None,
) -> list[float]:
    """Best seconds per call of each function, over ``repeats`` interleaved rounds.

    Each round runs every function ``inner`` times in turn, so a burst of load
    from other jobs on a shared machine hits all cases alike; the minimum is
    the usual estimate of the cost itself under such noise. ``per_call=False``
    times the ``inner`` calls as one block (for calls near the clock's
    resolution); ``per_call=True`` times each call alone (so the cache state
    a previous case left is not averaged in). ``before``, when given, runs
    untimed before each timed call or block: e.g. a pass over a buffer larger
    than the last-level cache, so that every case starts cold whatever ran
    before it (in ``bench_ssr`` the case that runs right after another one
    reading the same state was measured up to 0.15 of a ratio faster).
    """
    best = [float("inf")] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            if per_call:
                for _ in range(inner):
                    if before is not None:
                        before()
                    t0 = time.perf_counter()
                    fn()
                    best[i] = min(best[i], time.perf_counter() - t0)
            else:
                if before is not None:
                    before()
                t0 = time.perf_counter()
                for _ in range(inner):
                    fn()
                best[i] = min(best[i], (time.perf_counter() - t0) / inner)
    return best


@contextlib.contextmanager
def one_blas_thread() -> Iterator[str]:
    """Run the body with BLAS limited to one thread; yields how the limit was set.

    threadpoolctl (the ``bench`` extra) limits the BLAS that NumPy and SciPy
    actually loaded, whatever environment they started in. Without it, the
    ``*_NUM_THREADS`` variables that each script sets before importing NumPy
    are the only limit, and the yielded text says so.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        yield f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')} (no threadpoolctl)"
        return
    with threadpool_limits(limits=1, user_api="blas"):
        yield "1 (threadpoolctl)"
