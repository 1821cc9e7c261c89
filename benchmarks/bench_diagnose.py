"""Benchmark of ``grassmann-ssr diagnose`` at CUT3R's size: wall time and peak resident memory.

Run: ``python benchmarks/bench_diagnose.py`` (a few minutes; needs about 5 GB of
free disk in the temporary folder, removed afterwards). Writes a synthetic
stream of 2000 token states of 768 x 768 float32 (4.7 GB) with
:class:`grassmann_ssr.recording.StateWriter`, then runs the command on it in a
child process, ``python -m grassmann_ssr diagnose stream.npy --json out.json
--quiet``, and reports:

1. the child's wall time and peak resident memory (``ru_maxrss`` of the
   waited-for child), against the goals of 60 s and 1.5 GB;
2. the time to read the file once (its SHA-256, the I/O floor no pass can
   avoid), measured in the same run, and the ratio of the two;
3. the child's CPU time (user + system) and the load average: on a shared
   machine the wall time is the CPU time stretched by the other jobs;
4. what the diagnostic read from the stream against the truth it was made
   with (speed, memory), as a check that the pass computed the right thing.

The synthetic truth: ``S_t = A + v t U + e_t`` with ``|U|_F = 1``, and errors
``e_t = beta e_(t-1) + (1 - beta) xi_t``, ``xi_t`` i.i.d. N(0, q^2) per entry
(the exponential memory the diagnostic's law assumes). The file is in the page
cache when the command reads it (it was just written): the figures are for a
warm cache, the usual case right after recording; a cold read adds the disk's
time to read 4.7 GB. On a shared machine the wall time varies with the other
jobs: run it twice and take the better.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from grassmann_ssr import recording, streams

GOAL_SECONDS = 60.0
GOAL_RSS_GB = 1.5


def write_stream(path: Path, frames: int, size: int, *, speed: float, memory: float,
                 q: float, seed: int = 0) -> None:
    """The synthetic stream, frame by frame (one state and one error in memory)."""
    rng = np.random.default_rng(seed)
    base = rng.standard_normal((size, size), dtype=np.float32)
    direction = rng.standard_normal((size, size), dtype=np.float32)
    direction /= np.linalg.norm(direction)
    err = np.zeros((size, size), dtype=np.float32)
    with recording.StateWriter(path) as w:
        for t in range(frames):
            err *= memory
            err += (1.0 - memory) * q * rng.standard_normal((size, size), dtype=np.float32)
            w.append(base + np.float32(speed * t) * direction + err)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=2000)
    p.add_argument("--size", type=int, default=768, help="N = D of the token state")
    p.add_argument("--dir", default=None, help="temporary folder (default: the system's)")
    args = p.parse_args(argv)
    speed, memory, q = 0.2, 0.5, 0.01
    work = Path(tempfile.mkdtemp(prefix="bench_diagnose-", dir=args.dir))
    try:
        path = work / "stream.npy"
        t0 = time.perf_counter()
        write_stream(path, args.frames, args.size, speed=speed, memory=memory, q=q)
        t_write = time.perf_counter() - t0
        gb = path.stat().st_size / 1e9
        t0 = time.perf_counter()
        streams.file_sha256(path)
        t_read = time.perf_counter() - t0
        out = work / "out.json"
        cmd = [sys.executable, "-m", "grassmann_ssr", "diagnose", str(path), "--json",
               str(out), "--quiet"]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True)
        t_diag = time.perf_counter() - t0
        # ru_maxrss of the waited-for children (kilobytes on Linux): the command alone,
        # since it is the only child this process starts.
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        rss_gb = usage.ru_maxrss * 1024 / 1e9
        cpu = usage.ru_utime + usage.ru_stime  # what the command needed of the CPUs
        load = os.getloadavg()[0]
        rec = json.loads(out.read_text())
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"stream: {args.frames} frames of {args.size}x{args.size} float32, {gb:.2f} GB "
          f"(written in {t_write:.1f} s)")
    print(f"{'measure':<34}{'value':>10}  goal")
    print(f"{'diagnose wall time (s)':<34}{t_diag:>10.1f}  <= {GOAL_SECONDS:.0f}: "
          f"{'met' if t_diag <= GOAL_SECONDS else 'missed'}")
    print(f"{'diagnose peak resident memory (GB)':<34}{rss_gb:>10.2f}  <= {GOAL_RSS_GB}: "
          f"{'met' if rss_gb <= GOAL_RSS_GB else 'missed'}")
    print(f"{'diagnose CPU time, user + sys (s)':<34}{cpu:>10.1f}  (load average "
          f"{load:.1f} on {os.cpu_count()} cores)")
    print(f"{'one read of the file, sha256 (s)':<34}{t_read:>10.1f}  (the I/O floor)")
    print(f"{'ratio diagnose / one read':<34}{t_diag / t_read:>10.1f}")
    print(f"{'Gram entries recomputed':<34}{rec['gram_entries_recomputed']:>10d}")
    print(f"read back: speed {rec['speed']:.4g} (truth {speed}), memory {rec['memory']:.3g} "
          f"(truth {memory}), noise {rec['noise']:.4g} (truth "
          f"{q * q * args.size * args.size:.4g}); identifiable: {rec['identifiable']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
