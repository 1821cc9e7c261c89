"""``grassmann-ssr diagnose`` on streams no one tuned it to: checks for a note, not tests.

Run: ``python tools/diagnose_checks.py real-motion [--data DIR]`` and
``python tools/diagnose_checks.py toy-loop [T ...]`` (a few minutes each).

``real-motion``
    The real-motion study's streaming factorization
    (:class:`grassmann_ssr.toy_recurrent.ToyFactorization` on
    :func:`grassmann_ssr.mocap.load_akhter`, seed 0, the burn-in left out), at
    every (sequence, condition, lam) the study compared, written with
    :class:`grassmann_ssr.recording.StateWriter` and diagnosed by the command;
    printed beside the diagnosis the study stored (``arrays.npz``), the predicted
    ratio of SSR inside the loop (raw feed) at k = 4, 8, 16, and the ratio the
    study measured (``results.csv``, seed 0, ``ssr dot raw`` and ``ssr grassmann
    raw`` over the model alone at the same lam).
``toy-loop``
    The drift sweep's closed-loop toy models (tracker, attention-overwrite,
    attention-gated; smooth truth, i.i.d. drift 0.02, speed 0.02 / {2, 8, 32}, as
    its diagnostic study), their state streams diagnosed by the command, against
    SSR applied post hoc to the same stream and measured against the truth
    (``sweep.law_cells.posthoc_ratios`` over ``POSTHOC_WINDOWS``).

Nothing here is needed by the package or its tests; the data folder is the
real-motion study's default (``mocap_study.SHARED_DATA``) unless ``--data``.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

from grassmann_ssr import cli, mocap, theory, toy_recurrent, trajectories  # noqa: E402
from grassmann_ssr.recording import StateWriter  # noqa: E402
from grassmann_ssr.selfexpr import FEEDS  # noqa: E402

STUDY = ROOT / "docs" / "results" / "mocap_study"


def diagnose_file(states: np.ndarray, path: Path) -> dict:
    """Write ``states`` with the writer, run the command with --json, return the record."""
    with StateWriter(path, overwrite=True) as w:
        for x in states:
            w.append(x)
    out = path.with_suffix(".json")
    code = cli.main(["diagnose", str(path), "--json", str(out), "--quiet"],
                    out=io.StringIO(), err=io.StringIO())
    if code != 0:
        raise SystemExit(f"diagnose failed on {path} (exit {code})")
    return json.loads(out.read_text())


def real_motion(data: Path, work: Path) -> None:
    import realmotion.cells
    rows = list(csv.DictReader(open(STUDY / "results.csv", encoding="utf-8")))
    stored = np.load(STUDY / "arrays.npz")
    burn = json.loads((STUDY / "config.json").read_text())["burn"]
    settings = sorted({(r["sequence"], r["condition"], float(r["lam"])) for r in rows
                       if r["phase"] == "compare"})

    def msd(seq, cond, lam, phase, reg, k):
        return next(float(r["msd"]) for r in rows if r["phase"] == phase and r["sequence"] == seq
                    and r["condition"] == cond and float(r["lam"]) == lam and
                    r["regularizer"] == reg and r["window"] == str(k) and r["seed"] == "0")

    print("sequence condition lam | identifiable, v, beta (stored: v, beta) | predicted "
          "feedback raw: k*, ratio; at k=4/8/16 | measured dot raw 4/8/16 | grassmann raw "
          "4/8/16")
    for seq, cond, lam in settings:
        noise, outliers = realmotion.cells.CONDITIONS[cond]
        fr = mocap.load_akhter(data / f"{seq}.mat", noise=noise, outlier_rate=outliers, rng=0)
        model = toy_recurrent.ToyFactorization(fr.truth.shape[1], mocap.RANK, lam=lam,
                                               regularize_on="state", rng=0)
        res = toy_recurrent.run(model, fr, keep_readouts=True)
        stream = res.readouts[burn:]
        rec = diagnose_file(stream, work / f"{seq}-{cond.replace(' ', '_')}-{lam}.npy")
        d = theory.diagnose(stream, n_boot=0)  # the in-memory route, for the same numbers
        assert abs(rec["speed"] - d.speed) <= 1e-9 * max(d.speed, 1e-300)
        st = stored[f"tune|{seq}|{cond}|lam={lam}|none|k=1|F=0|seed=0/diagnosis"]
        fb = next(p for p in rec["predictions"]
                  if p["feed"] == "raw" and p["placement"] == "feedback")
        pred = "/".join(f"{d.predicted_ratio(k, 'raw', 'feedback'):.3g}" for k in (4, 8, 16))
        base = msd(seq, cond, lam, "tune", "none", 1)
        meas = ["/".join(f"{msd(seq, cond, lam, 'compare', reg, k) / base:.3g}"
                         for k in (4, 8, 16)) for reg in ("ssr dot raw", "ssr grassmann raw")]
        why = "" if rec["identifiable"] else f" [{rec['reason'][:44]}...]"
        print(f"{seq} {cond} {lam} | {rec['identifiable']}, {rec['speed']:.4g}, "
              f"{rec['memory']:.3f} ({st[0]:.4g}, {st[2]:.3f}) | {fb['best_window']}, "
              f"{fb['ratio']:.3g}; {pred} | {meas[0]} | {meas[1]}{why}")


def toy_loop(lengths: list[int], work: Path) -> None:
    import sweep.cells
    import sweep.law_cells
    from sweep.vocab import POSTHOC_WINDOWS, TOKEN_NOISE, TOKENS_PER_FRAME

    level = 0.02
    print("loop T v/level | identifiable, beta | predicted post hoc raw: k*, ratio | measured "
          "best raw k, ratio | measured at k* | predicted corrected k*, ratio | measured best "
          "corrected")
    for T in lengths:
        for loop in ("tracker", "attention-overwrite", "attention-gated"):
            for ratio in (2.0, 8.0, 32.0):
                traj = trajectories.make_trajectory(
                    "smooth", 16, 2, T, rng=0, speed=level / ratio,
                    drift=[sweep.cells.injector("iid", level, T)])
                fr = trajectories.frames(traj, TOKENS_PER_FRAME, TOKEN_NOISE, rng=1_000_003,
                                         source="observed")
                model = sweep.law_cells.make_model(loop, 16, 2, traj.truth[0], 0)
                stream = toy_recurrent.run(model, fr, keep_readouts=True).readouts
                burn = T // 4
                rec = diagnose_file(stream[burn:], work / f"{loop}-{T}-{int(ratio)}.npy")
                pc = {p["feed"]: p for p in rec["predictions"] if p["placement"] == "cascade"}
                meas = sweep.law_cells.posthoc_ratios(stream, traj.truth, POSTHOC_WINDOWS, burn)
                best = {f: (POSTHOC_WINDOWS[int(np.argmin(meas[i]))], float(meas[i].min()))
                        for i, f in enumerate(FEEDS)}
                k = pc["raw"]["best_window"]
                at = (sweep.law_cells.posthoc_ratios(stream, traj.truth, [k], burn, ("raw",))[0, 0]
                      if isinstance(k, int) and k > 1 else (1.0 if k == 1 else math.nan))
                why = "" if rec["identifiable"] else f" [{rec['reason'][:44]}...]"
                print(f"{loop} {T} {1 / ratio:.3f} | {rec['identifiable']}, {rec['memory']:.3f} "
                      f"| {k}, {pc['raw']['ratio']:.3g} | {best['raw'][0]}, {best['raw'][1]:.3g} "
                      f"| {at:.3g} | {pc['corrected']['best_window']}, "
                      f"{pc['corrected']['ratio']:.3g} | {best['corrected'][0]}, "
                      f"{best['corrected'][1]:.3g}{why}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="check", required=True)
    rm = sub.add_parser("real-motion")
    rm.add_argument("--data", default=None, help="the NRSfM folder (default: the study's)")
    tl = sub.add_parser("toy-loop")
    tl.add_argument("lengths", nargs="*", type=int, default=[300])
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        if args.check == "real-motion":
            import mocap_study

            real_motion(Path(args.data) if args.data else Path(mocap_study.SHARED_DATA),
                        Path(tmp))
        else:
            toy_loop(args.lengths, Path(tmp))
    return 0


if __name__ == "__main__":
    sys.exit(main())
