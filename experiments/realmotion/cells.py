"""The real-motion study's plan and runs: streaming factorization of mocap sequences.

A *cell* is one run of :class:`grassmann_ssr.toy_recurrent.ToyFactorization` over
one sequence of the NRSfM benchmark under one condition (noise relative to
the views' RMS, outlier frames), with one memory ``lam`` and one regularizer.
:func:`run_cell` is a pure function of its cell: it returns one row and the
arrays the cell keeps.

The plan has two phases, both pure functions of the configuration (the second
also of the first's rows):

1. ``tune``: the model without regularizer over the grid of ``lam`` (the base
   model tuned: its best ``lam`` per sequence and condition is the baseline
   that matters), and the paper's SSR (dot, raw feed, k = 8) at every ``lam``
   for the ratio-against-lam figure.
2. ``compare``: at the best ``lam`` and at an under-smoothed one, every
   regularizer of the study (SSR dot on the state, both feeds; the
   Grassmann-consistent SSR on the basis, both feeds; FuseAlpha; the
   velocity-aware geodesic alpha-beta filter, with and without its gate, fed
   back on the basis and post hoc, :mod:`realmotion.velocity`), windows of
   the configuration (SSR's only).

docs/real_motion.md says what each regularizer acts on and what the rows mean.
"""

from __future__ import annotations

import functools
import math
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from grassmann_ssr import manifold, mocap, selfexpr, theory, toy_recurrent
from realmotion import velocity
from realmotion.velocity import VELOCITY, VelocitySpec
from studykit import store
from studykit.choices import check_choices
from studykit.diagnosis import diagnosis_array
from studykit.regularizers import NONE, RegularizerSpec

__all__ = [
    "CONDITIONS",
    "CURVE_REG",
    "CURVE_WINDOW",
    "DIAGNOSIS_LAYOUT",
    "GAINS_LAYOUT",
    "POSTHOC_LAMS",
    "POSTHOC_WINDOWS",
    "REGULARIZERS",
    "SCHEMA",
    "VELOCITY",
    "MocapCell",
    "MocapConfig",
    "best_lams",
    "compare_cells",
    "posthoc_projection",
    "quick_config",
    "run_cell",
    "shape_errors",
    "truth_variogram",
    "tune_cells",
    "under_smoothed",
    "validate",
]

#: The conditions of a sequence: (noise relative to the views' RMS, outlier rate).
CONDITIONS = {
    "clean": (0.0, 0.0),
    "noise 1%": (0.01, 0.0),
    "noise 3%": (0.03, 0.0),
    "outliers 5%": (0.01, 0.05),
}
class StudyRegularizer(NamedTuple):
    """A regularizer of the study: what it is, and what of the model's state it acts on
    (``"state"``, the factorization's state; ``"basis"``, its orthonormal basis)."""

    spec: RegularizerSpec | VelocitySpec
    acts_on: str


#: The regularizers of the compare phase, by the label the rows and cell ids carry.
REGULARIZERS = {
    "none": StudyRegularizer(NONE, "state"),
    "ssr dot raw": StudyRegularizer(
        RegularizerSpec("ssr", affinity="dot", combine="linear", feed="raw"), "state"),
    "ssr dot corrected": StudyRegularizer(
        RegularizerSpec("ssr", affinity="dot", combine="linear", feed="corrected"), "state"),
    "ssr grassmann raw": StudyRegularizer(
        RegularizerSpec("ssr", affinity="projection", combine="projector", feed="raw"), "basis"),
    "ssr grassmann corrected": StudyRegularizer(
        RegularizerSpec("ssr", affinity="projection", combine="projector", feed="corrected"),
        "basis"),
    "fuse 0.5": StudyRegularizer(RegularizerSpec("fuse", alpha=0.5), "state"),
    # The velocity-aware filter needs orthonormal bases: it acts on the read-out basis
    # (post hoc, on the model alone's read-outs).
    **{label: StudyRegularizer(spec, "basis") for label, spec in VELOCITY.items()},
}
#: The columns of the study's results.csv, and which hold numbers.
COLUMNS = ("cell_id", "phase", "sequence", "condition", "lam", "regularizer", "window",
           "seed", "F", "P", "dev_mean", "dev_final", "msd", "shape_err", "truth_speed",
           "n_degenerate")
SCHEMA = store.Schema(COLUMNS, frozenset(COLUMNS) - {"cell_id", "phase", "sequence",
                                                         "condition", "regularizer"},
                         frozenset(COLUMNS[COLUMNS.index("dev_mean"):]))
#: The regularizer of the tune phase's ratio-against-lam curve (the paper's operator with
#: the better feed of the drift sweep).
CURVE_REG, CURVE_WINDOW = "ssr dot raw", 8


#: The arrays of a model-alone run's diagnosis, and of SSR post hoc on its stream.
DIAGNOSIS_ARRAYS = ("diagnosis", "diagnosis_geodesic", "stream_variogram", "truth_variogram")
POSTHOC_ARRAYS = ("posthoc", "posthoc_at_prediction")

#: The fewest frames after the burn-in that a run averages over (and diagnoses: the
#: variogram needs 4 lags and twice as many states, theory.diagnose).
MIN_TAIL = 16


@dataclass(frozen=True)
class MocapConfig:
    """Every axis of the study. Two runs with equal configs produce equal bytes.

    ``sequences`` are the data files' names and ``digests`` their sha256: the
    configuration says which data, not where they lie (the paths are given to
    each run).
    """

    sequences: tuple[str, ...]
    digests: tuple[str, ...]
    conditions: tuple[str, ...] = tuple(CONDITIONS)
    lams: tuple[float, ...] = (0.1, 0.2, 0.3, 0.5, 0.7, 0.8, 0.9, 0.95)
    windows: tuple[int, ...] = (4, 8, 16)
    regularizers: tuple[str, ...] = tuple(r for r in REGULARIZERS if r != "none")
    seeds: int = 3
    burn: int = 50
    frames: int = 0  # 0: every frame; > 0: the first `frames` frames (a smoke run)
    quick: bool = False

    def to_json(self) -> str:
        """The configuration as ``config.json`` records it."""
        return store.config_to_json(self)

    @classmethod
    def from_json(cls, text: str) -> MocapConfig:
        """The configuration :meth:`to_json` wrote.

        Raises
        ------
        ValueError
            ``text`` is not JSON, or its fields are not this dataclass's.
        """
        return store.config_from_json(cls, text, what="a mocap-study configuration")


def quick_config(sequences: tuple[str, ...], digests: tuple[str, ...]) -> MocapConfig:
    """The ``--quick`` smoke configuration: the first 120 frames, two lams, one seed."""
    return MocapConfig(sequences, digests, conditions=("clean", "noise 3%"), lams=(0.3, 0.9),
                       windows=(8,),
                       regularizers=("ssr dot raw", "ssr grassmann raw", "alphabeta gated"),
                       seeds=1, burn=20, frames=120, quick=True)


def validate(cfg: MocapConfig) -> None:
    """Reject a bad configuration before any work (messages name the flag)."""
    check_choices("--conditions", cfg.conditions, tuple(CONDITIONS))
    check_choices("--regularizers", cfg.regularizers,
                  tuple(r for r in REGULARIZERS if r != "none"))
    if not cfg.lams or any(not 0.0 < lam < 1.0 for lam in cfg.lams):
        raise ValueError(f"--lams: expected values in (0, 1), got {list(cfg.lams)}")
    if not cfg.windows or any(k < 2 for k in cfg.windows):
        raise ValueError(f"--windows: expected windows k >= 2, got {list(cfg.windows)}")
    if cfg.seeds < 1:
        raise ValueError(f"--seeds: expected at least 1 seed, got {cfg.seeds}")
    if cfg.burn < 0:
        raise ValueError(f"--burn: expected a number of frames >= 0, got {cfg.burn}")
    if cfg.frames < 0 or 0 < cfg.frames < cfg.burn + MIN_TAIL:
        raise ValueError(f"--frames: expected 0 (all) or at least --burn + {MIN_TAIL} = "
                         f"{cfg.burn + MIN_TAIL} frames, got {cfg.frames}")
    if not cfg.sequences or len(cfg.digests) != len(cfg.sequences):
        raise ValueError("--data: expected at least one sequence, each with its digest")
    if len(set(cfg.sequences)) != len(cfg.sequences):
        raise ValueError(f"--data: expected sequences of distinct names, got "
                         f"{list(cfg.sequences)}")


@dataclass(frozen=True)
class MocapCell:
    """One run: a sequence, a condition, a memory, a regularizer, a window, a seed.

    ``path`` says where the sequence's file lies; it is not part of the run's
    identity (the configuration's digest is).
    """

    phase: str
    sequence: str  # the file's name, its stem
    path: str = field(compare=False)
    condition: str = ""
    lam: float = 0.0
    reg: str = "none"
    window: int = 1
    seed: int = 0
    burn: int = 0
    frames: int = 0
    keep: tuple[str, ...] = field(default=(), compare=False)

    @property
    def cell_id(self) -> str:
        """Readable and unique: every field, floats in round-trip ``repr`` form."""
        return "|".join([self.phase, self.sequence, self.condition, f"lam={self.lam!r}",
                         self.reg, f"k={self.window}", f"F={self.frames}", f"seed={self.seed}"])


def _seeds(cfg: MocapConfig, condition: str) -> range:
    # A clean sequence is deterministic (the seed moves only the completion basis of the
    # first frames, inside the burn-in): one seed says all.
    return range(1) if CONDITIONS[condition] == (0.0, 0.0) else range(cfg.seeds)


def tune_cells(cfg: MocapConfig, paths: Sequence[str]) -> list[MocapCell]:
    """Phase 1: the model alone over the lam grid, and the curve regularizer at each lam."""
    cells = []
    for name, path in zip(cfg.sequences, paths, strict=True):
        for cond in cfg.conditions:
            for seed in _seeds(cfg, cond):
                # Every model-alone run keeps its stream's diagnosis (the predictions
                # need it per seed); the curves of seed 0 alone are drawn.
                keep = ("deviations", *DIAGNOSIS_ARRAYS) if seed == 0 else DIAGNOSIS_ARRAYS
                for lam in cfg.lams:
                    # SSR post hoc on the stream (the diagnostic's measurement): seed 0 at
                    # the memories of POSTHOC_LAMS (run time: docs/real_motion.md, 7.3).
                    extra = POSTHOC_ARRAYS if seed == 0 and lam in POSTHOC_LAMS else ()
                    cells.append(MocapCell("tune", name, path, cond, lam, "none", 1, seed,
                                           cfg.burn, cfg.frames, keep=keep + extra))
                    if CURVE_REG in cfg.regularizers and CURVE_WINDOW in cfg.windows:
                        cells.append(MocapCell("tune", name, path, cond, lam, CURVE_REG,
                                               CURVE_WINDOW, seed, cfg.burn, cfg.frames))
    return cells


def best_lams(rows: Sequence[dict]) -> dict[tuple[str, str], float]:
    """The best lam per (sequence, condition): the least mean deviation over seeds (none)."""
    means: dict[tuple[str, str, float], list[float]] = {}
    for r in rows:
        if r["phase"] == "tune" and r["regularizer"] == "none":
            means.setdefault((r["sequence"], r["condition"], r["lam"]), []).append(r["dev_mean"])
    best: dict[tuple[str, str], tuple[float, float]] = {}
    for (seq, cond, lam), vals in sorted(means.items()):
        m = float(np.mean(vals))
        if (seq, cond) not in best or m < best[(seq, cond)][0]:
            best[(seq, cond)] = (m, lam)
    return {key: lam for key, (_, lam) in best.items()}


def under_smoothed(best: float, lams: Sequence[float]) -> float:
    """A deliberately short memory: the largest lam whose memory is a quarter of the best's.

    The memory of the exponential forgetting is ``lam / (1 - lam)`` frames; the
    under-smoothed model keeps at most a quarter of the best one's (the
    smallest lam of the grid when none does, which may be the best itself).
    """
    target = best / (1.0 - best) / 4.0
    short = [lam for lam in lams if lam / (1.0 - lam) <= target]
    return max(short) if short else min(lams)


def compare_cells(cfg: MocapConfig, paths: Sequence[str],
                  best: dict[tuple[str, str], float]) -> list[MocapCell]:
    """Phase 2: every regularizer at the best and the under-smoothed lam."""
    cells = []
    for name, path in zip(cfg.sequences, paths, strict=True):
        for cond in cfg.conditions:
            lam_best = best[(name, cond)]
            lam_under = under_smoothed(lam_best, cfg.lams)
            for lam in dict.fromkeys((lam_best, lam_under)):
                for seed in _seeds(cfg, cond):
                    for reg in cfg.regularizers:
                        family = REGULARIZERS[reg].spec.name
                        windows = cfg.windows if family == "ssr" else [1]
                        for k in windows:
                            drawn = seed == 0 and k in (CURVE_WINDOW, 1)
                            keep = ("deviations",) if drawn else ()
                            if family == "alphabeta":
                                keep = (*keep, "gains")  # the tracking index and gains used
                            cells.append(MocapCell("compare", name, path, cond, lam, reg, k,
                                                   seed, cfg.burn, cfg.frames, keep=keep))
    return cells


@functools.lru_cache(maxsize=16)
def _frames(path: str, condition: str, seed: int, frames: int) -> mocap.Frames:
    """The sequence under a condition (cached: a worker reads each file once per seed)."""
    noise, outlier_rate = CONDITIONS[condition]
    fr = mocap.load_akhter(path, noise=noise, outlier_rate=outlier_rate, rng=seed)
    return _first(fr, frames) if frames else fr


def _first(fr, F: int):
    """The first F frames of a sequence (a smoke run's cut; params follow the frames)."""
    from dataclasses import replace

    params = dict(fr.params)
    params["shape_factors"] = fr.params["shape_factors"][:F]
    return replace(fr, tokens=fr.tokens[:F], valid=fr.valid[:F], token_mask=fr.token_mask[:F],
                   truth=fr.truth[:F], occluded=fr.occluded[:F], low_texture=fr.low_texture[:F],
                   params=params)


def shape_errors(readouts: np.ndarray, truth: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """The normalised 3D error of each frame after the best linear alignment, ``(F,)``.

    ``||X_t - B_t B_t^T X_t||_F / ||X_t||_F`` with ``X_t = truth_t R_t`` the
    centred shape and ``B_t`` the estimated basis: the least-squares 3 x 3 map
    of the estimate onto the shape is ``B_t^T X_t``, so this is both the
    relative residual of the true shape outside the estimated span and the
    NRSfM error after the best affine alignment of centred shapes
    (docs/real_motion.md).
    """
    X = truth @ factors
    R = X - readouts @ (np.swapaxes(readouts, -1, -2) @ X)
    return np.linalg.norm(R, axis=(-2, -1)) / np.linalg.norm(X, axis=(-2, -1))


def _regularizer(reg: str, window: int) -> selfexpr.StreamingRegularizer | None:
    spec = REGULARIZERS[reg].spec
    return None if spec.name == "none" else spec.build(window)


#: The values of a velocity-aware cell's ``gains`` array, in order: the tracking index read
#: from the model alone's stream, the filter's gains alpha and beta, and the steps its gate
#: clipped (0 without a gate).
GAINS_LAYOUT = ("tracking_index", "alpha", "beta", "n_gated")


class _Alone(NamedTuple):
    """What a velocity cell takes from the model alone's run (arrays read-only)."""

    frames: mocap.Frames  # held, so that its id is not reused while the entry is cached
    readouts: np.ndarray  # (T, n, r)
    updated: np.ndarray  # (T,) bool
    start: int  # the first full-rank frame (velocity.full_rank_from)
    index: float  # the tracking index read from the read-outs after the burn-in


#: The model alone's runs of the last velocity cells in this process, by
#: ``(id(frames), lam, seed, burn)``: the four velocity-aware regularizers of a setting run
#: the same model alone first, and the plan lists them one after the other, so a worker
#: that gets two of them runs it once. A hit is the same object that a miss would compute
#: (the frames object itself is held in the entry and compared), so no row changes.
_ALONE: OrderedDict[tuple[int, float, int, int], _Alone] = OrderedDict()
#: Entries kept (least recently used dropped): one setting's run, with room to spare for
#: cells that arrive out of order.
_ALONE_ENTRIES = 4


def _model_alone(cell: MocapCell, fr: mocap.Frames) -> _Alone:
    """The model alone at the cell's memory over ``fr``: its read-outs and what they give."""
    key = (id(fr), cell.lam, cell.seed, cell.burn)
    hit = _ALONE.get(key)
    if hit is not None and hit.frames is fr:
        _ALONE.move_to_end(key)
        return hit
    # The views and masks without the truth: nothing here reads it (the tracking index is
    # the stream's), and the run then skips the deviations no velocity cell uses.
    alone = toy_recurrent.run(
        toy_recurrent.ToyFactorization(fr.truth.shape[1], mocap.RANK, lam=cell.lam,
                                       rng=cell.seed), fr.tokens,
        valid=fr.valid, token_mask=fr.token_mask,
        keep_readouts=True, keep_states=True, keep_weights=False)
    burn = max(min(cell.burn, len(alone.readouts) - velocity.MIN_FRAMES), 0)
    index = velocity.tracking_index_from_stream(alone.readouts[burn:])
    for a in (alone.readouts, alone.updated):
        a.flags.writeable = False  # shared by the cells that hit this entry
    entry = _Alone(fr, alone.readouts, alone.updated, velocity.full_rank_from(alone.states),
                   index)
    _ALONE[key] = entry
    while len(_ALONE) > _ALONE_ENTRIES:
        _ALONE.popitem(last=False)
    return entry


def _velocity_run(cell: MocapCell, fr: mocap.Frames, spec: VelocitySpec
                  ) -> tuple[toy_recurrent.RunResult | None, np.ndarray, np.ndarray, np.ndarray]:
    """The velocity-aware filter's run: ``(result of the fed-back run or None, read-outs,
    deviations, gains)``.

    The model alone runs first at the cell's memory (:func:`_model_alone`, shared by the
    velocity cells of a setting): its read-outs after the burn-in give the tracking index
    (no truth), and post hoc they are what the filter smooths.
    """
    alone = _model_alone(cell, fr)
    filt = spec.build(alone.index)
    if spec.placement == "post hoc":
        readouts = velocity.post_hoc(alone.readouts, alone.updated, alone.start, filt)
        dev = manifold.dist_proj(readouts, fr.truth)
        res = None
    else:
        model = toy_recurrent.ToyFactorization(fr.truth.shape[1], mocap.RANK, lam=cell.lam,
                                              regularize_on="basis", rng=cell.seed)
        res = toy_recurrent.run(model, fr, regularizer=filt, keep_readouts=True,
                                keep_weights=False)
        readouts, dev = res.readouts, np.asarray(res.deviations)
    gains = np.array([alone.index, filt.alpha, filt.beta, filt.n_gated], dtype=np.float64)
    return res, readouts, dev, gains


def cell_frames(cell: MocapCell) -> mocap.Frames:
    """The frames a cell streams: its sequence under its condition and seed."""
    return _frames(cell.path, cell.condition, cell.seed, cell.frames)


def run_cell(cell: MocapCell, frames: mocap.Frames | None = None
             ) -> tuple[dict, dict[str, np.ndarray]]:
    """Run one cell: its row and the arrays it keeps (``deviations``, ``diagnosis``).

    ``frames`` (default :func:`cell_frames`) lets a check stream other frames
    through the same cell, e.g. with their views moved by one ulp.
    """
    fr = cell_frames(cell) if frames is None else frames
    P = fr.truth.shape[1]
    spec = REGULARIZERS[cell.reg].spec
    gains = None
    if isinstance(spec, VelocitySpec):
        res, readouts, dev, gains = _velocity_run(cell, fr, spec)
        n_degenerate = 0 if res is None else int(res.n_degenerate)
    else:
        model = toy_recurrent.ToyFactorization(P, mocap.RANK, lam=cell.lam,
                                              regularize_on=REGULARIZERS[cell.reg].acts_on,
                                              rng=cell.seed)
        res = toy_recurrent.run(model, fr, regularizer=_regularizer(cell.reg, cell.window),
                                keep_readouts=True, keep_raw_deviations=False)
        readouts, dev, n_degenerate = res.readouts, np.asarray(res.deviations), res.n_degenerate
    shape = shape_errors(readouts, fr.truth, fr.params["shape_factors"])
    tail = slice(min(cell.burn, dev.size - 1), None)
    steps = manifold.dist_proj(fr.truth[1:], fr.truth[:-1])[tail]
    row = {
        "cell_id": cell.cell_id, "phase": cell.phase, "sequence": cell.sequence,
        "condition": cell.condition, "lam": cell.lam, "regularizer": cell.reg,
        "window": cell.window, "seed": cell.seed, "F": int(dev.size), "P": int(P),
        "dev_mean": float(np.mean(dev[tail])), "dev_final": float(dev[-1]),
        "msd": float(np.mean(np.square(dev[tail]))),
        "shape_err": float(np.mean(shape[tail])),
        # The truth's own speed, RMS over the frames after the burn-in (the law's v).
        "truth_speed": float(np.sqrt(np.mean(np.square(steps)))) if steps.size else 0.0,
        "n_degenerate": int(n_degenerate),
    }
    arrays: dict[str, np.ndarray] = {}
    if "deviations" in cell.keep:
        arrays["deviations"] = dev
    if "diagnosis" in cell.keep:
        # The stream's distances once for both fits (the same bits as two diagnose calls).
        dist = theory.stream_distances(readouts[tail])
        d, geo = (theory.diagnose_distances(dist.sq_distances, metric=dist.metric,
                                            coordinates=dist.coordinates, n_boot=0,
                                            exponent=exponent) for exponent in (None, 2.0))
        arrays["diagnosis"] = diagnosis_array(d, DIAGNOSIS_LAYOUT)
        arrays["diagnosis_geodesic"] = diagnosis_array(geo, DIAGNOSIS_LAYOUT)
        arrays["stream_variogram"] = d.variogram
        arrays["truth_variogram"] = (
            truth_variogram(fr.truth[tail]) if frames is not None else
            _kept_truth_variogram(cell.path, cell.condition, cell.seed, cell.frames,
                                  tail.start).copy())
        if "posthoc" in cell.keep:
            arrays.update(_posthoc(readouts, fr.truth, tail, (d, geo)))
    if "gains" in cell.keep and gains is not None:
        arrays["gains"] = gains
    return row, arrays


def truth_variogram(truth: np.ndarray) -> np.ndarray:
    """The truth's own variogram, ``mean_t dist_proj(U_t, U_(t+l))^2`` for ``l = 1 ..
    min(TRUTH_LAGS, T // 2)``."""
    lags = np.arange(1, min(TRUTH_LAGS, truth.shape[0] // 2) + 1)
    return np.array([np.mean(manifold.dist_proj(truth[lag:], truth[:-lag]) ** 2)
                     for lag in lags])


@functools.lru_cache(maxsize=16)
def _kept_truth_variogram(path: str, condition: str, seed: int, frames: int,
                          start: int) -> np.ndarray:
    """:func:`truth_variogram` of a cell's frames from ``start`` on (cached as :func:`_frames`
    is: the tune cells of every memory of a sequence share it)."""
    out = truth_variogram(_frames(path, condition, seed, frames).truth[start:])
    out.flags.writeable = False
    return out


#: The values of a tune cell's ``diagnosis`` array, in order (names of
#: :data:`studykit.diagnosis.DIAGNOSIS_FIELDS`): the stream's speed, noise (sigma^2 s per
#: frame) and memory as :func:`grassmann_ssr.theory.diagnose` reads them, whether it
#: could tell, the truth's variogram (scale, exponent) and the predicted best post-hoc raw
#: window and ratio. ``diagnosis`` holds the truth-variogram model (T17),
#: ``diagnosis_geodesic`` the constant-speed one (exponent 2, T8).
DIAGNOSIS_LAYOUT = ("speed", "noise", "memory", "identifiable", "truth_scale", "truth_exponent",
                    "best_window_raw", "ratio_raw")


#: The memories at which SSR is applied post hoc to the model's stream (seed 0): the
#: three of the issue that asked for the measurement (issue 20), within the default grid.
POSTHOC_LAMS = (0.3, 0.5, 0.7)
#: The post-hoc windows (k = 1, no SSR, is the reference); the measured best window is
#: refined between grid points (studykit.stats.refined_minimum).
POSTHOC_WINDOWS = (2, 3, 4, 6, 8, 12, 16, 24, 32)
#: The lags of the truth's own variogram a tune cell keeps (RM13 under the new model).
TRUTH_LAGS = 32


def _orth_columns(A: np.ndarray) -> np.ndarray:
    """Orthonormal bases of a stack of (n, r) matrices (Householder QR per matrix)."""
    return np.linalg.qr(A)[0]


def _top_subspace(C: np.ndarray, start: np.ndarray) -> np.ndarray:
    """The top-r eigenspaces of a stack of symmetric C, by subspace iteration from ``start``.

    Converged when the span moves by less than 1e-9 (sine of the largest angle,
    bounded by the Frobenius norm) over one step of ``C^2``: far below what a mean squared
    deviation of 1e-4 or more can show. ``start`` is the previous window's answer. The
    frames still moving after 40 steps (a small eigenvalue gap) get ``numpy.linalg.eigh``.
    """
    V = start.copy()
    # The frames still moving, their matrices (copied only when a frame settles) and bases.
    moving, Cm, Vm = np.arange(C.shape[0]), C, V
    for _ in range(40):
        W = _orth_columns(Cm @ (Cm @ Vm))
        R = W - Vm @ (np.swapaxes(Vm, 1, 2) @ W)
        V[moving] = W
        still = np.linalg.norm(R, axis=(1, 2)) >= 1e-9
        if not still.all():
            moving, Cm = moving[still], Cm[still]
            if not moving.size:
                return V
        Vm = V[moving]
    r = V.shape[2]
    V[moving] = np.linalg.eigh(Cm)[1][..., -r:]
    return V


def posthoc_projection(X: np.ndarray, windows: Sequence[int]) -> dict[int, np.ndarray]:
    """Raw-feed SSR (projection affinity, projector mean) on a basis stream, every window.

    The same outputs as ``selfexpr.SSR(window=k, affinity="projection",
    combine="projector", feed="raw")`` stepped over ``X`` (tests compare them), all
    frames at once: the weight of state ``t - j`` in frame ``t``'s window is
    ``||X_t^T X_(t-j)||_F^2`` over its row sum, and the projector mean is the top-r
    eigenspace of ``sum_j w_j X_(t-j) X_(t-j)^T``, whose row normalisation does not move
    it: the sums grow window by window.
    """
    r = X.shape[2]
    P = X @ np.swapaxes(X, 1, 2)
    C = r * P
    out, V = {}, X
    for k in range(1, max(windows) + 1):
        if k > 1:
            j = k - 1
            phi = np.sum((np.swapaxes(X[j:], 1, 2) @ X[:-j]) ** 2, axis=(1, 2))
            C[j:] += phi[:, None, None] * P[:-j]
        if k in windows:
            out[k] = V = _top_subspace(C, V)
    return out


def _posthoc(readouts: np.ndarray, truth: np.ndarray, tail: slice,
             diagnoses: Sequence[theory.Diagnosis]) -> dict[str, np.ndarray]:
    """SSR post hoc on the read-outs: the MSD ratio to the stream's at each window, and at
    each diagnosis's predicted best raw window (NaN where it predicts none)."""
    predicted = [d.best_window["raw"] for d in diagnoses]
    extra = {int(k) for k in predicted if np.isfinite(k) and 1 < k <= 64}
    outs = posthoc_projection(readouts, sorted(set(POSTHOC_WINDOWS) | extra))
    base = float(np.mean(manifold.dist_proj(readouts[tail], truth[tail]) ** 2))

    def ratio(k: int) -> float:
        if k == 1:
            return 1.0
        d = manifold.dist_proj(outs[k][tail], truth[tail])
        return float(np.mean(d * d)) / base

    def at(k: float) -> float:  # beyond 64 (or none): not measured
        return ratio(int(k)) if math.isfinite(k) and (k == 1 or int(k) in outs) else math.nan

    return {"posthoc": np.array([ratio(k) for k in POSTHOC_WINDOWS]),
            "posthoc_at_prediction": np.array([at(k) for k in predicted])}
