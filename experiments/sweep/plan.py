"""The plan of the drift sweep: its configuration and the cells of each study.

Each *study* tests one or more of the claims of ``docs/experiments.md``:

``main``     claims 1 and 4: every regularizer at k = 8 on continuous trajectories,
             in the open loop and the three closed loops.
``levels``   the deviation against the drift level.
``window``   claim 2: the window ablation k in {2, ..., 64} on static, moving and
             segmented trajectories.
``sparse``   claim 3: a short sequence subsampled with a large stride against the
             dense sequence it comes from.
``loop``     claim 5: a trajectory that revisits its subspaces, with a window
             longer than a lap.
``kstar``    claim 6: the deviation-minimising window against noise / speed.
``long``     the deviation over time on a long sequence of the attention model.
``memory``   the effective memory of each closed-loop model, from its step response
             (what claims 7 and 8 plug into the laws of docs/theory.md).
``phase``    claim 7: SSR inside the loops, over the tracker's memory and noise / speed
             and the attention models' noise and speed, against the feedback law.
``diagnostic`` claim 8: each loop's state stream diagnosed without truth, and SSR
             applied post hoc to it, against the diagnostic's prediction.
``frontier`` claims 9 and 10: each model's own memory swept (the open loop's is
             FuseAlpha's), the convex-frontier ramp and the geodesic alpha-beta
             filter on the main study's smooth trajectory, and the alpha-beta filter
             where it should lose (segments, sparse input, a burst).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

from grassmann_ssr.frontier import best_convex
from studykit import store
from studykit.choices import check_choices, check_nonempty
from studykit.regularizers import NONE, RegularizerSpec
from sweep.cells import DRIFTS, Cell
from sweep.vocab import AFFINITIES, COMBINES, FEEDS, LOOPS, REG_NAMES, SCENARIOS

STUDIES = ("main", "levels", "window", "sparse", "loop", "kstar", "long", "memory", "phase",
           "diagnostic", "frontier")
#: The "continuous" scenarios: those of the window study (claim 2) and the ones the
#: main study (claims 1 and 4) may run on.
CONTINUOUS = ("static", "smooth", "segments")
#: Affinities whose weights are guaranteed non-negative (usable with combine="projector").
NONNEGATIVE = ("softmax", "projection")
#: Affinities that need orthonormal bases as states.
BASIS_ONLY = ("projection",)


@dataclass(frozen=True)
class SweepConfig:
    """Every axis of the sweep. Two runs with equal configs produce equal bytes."""

    studies: tuple[str, ...] = STUDIES
    loops: tuple[str, ...] = LOOPS
    scenarios: tuple[str, ...] = ("static", "smooth", "segments", "loop", "sparse")
    drifts: tuple[str, ...] = ("iid", "random_walk", "burst")
    level: float = 0.02
    levels: tuple[float, ...] = (0.005, 0.01, 0.02, 0.04, 0.08)
    windows: tuple[int, ...] = (2, 4, 8, 16, 32, 64)
    main_window: int = 8
    regularizers: tuple[str, ...] = REG_NAMES
    alphas: tuple[float, ...] = (0.1, 0.5, 0.9)
    affinities: tuple[str, ...] = AFFINITIES
    combines: tuple[str, ...] = COMBINES
    feeds: tuple[str, ...] = FEEDS
    seeds: int = 5
    #: The first seed: the runs use seeds ``seed`` to ``seed + seeds - 1`` (another base
    #: draws an independent replication; 0 is the documented run).
    seed: int = 0
    T: int = 200
    n: int = 16
    r: int = 2
    speed: float = 0.01
    stride: int = 20
    sparse_T: int = 16
    loop_period: int = 24
    loop_window: int = 64
    kstar_sigma: float = 0.01
    kstar_ratios: tuple[float, ...] = (1.0, 2.0, 4.0, 8.0)
    kstar_windows: tuple[int, ...] = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64)
    long_T: int = 600
    main_scenarios: tuple[str, ...] = ("smooth",)
    memory_T: int = 140
    memory_step: float = 0.01
    memory_seeds: int = 6
    phase_gammas: tuple[float, ...] = (0.25, 1.0, 4.0)
    phase_ratios: tuple[float, ...] = (1.0, 4.0, 16.0)
    phase_windows: tuple[int, ...] = (2, 8)
    phase_levels: tuple[float, ...] = (0.01, 0.04)
    phase_speeds: tuple[float, ...] = (0.0025, 0.01)
    phase_seeds: int = 3
    diag_ratios: tuple[float, ...] = (2.0, 8.0, 32.0)
    diag_T: int = 300
    diag_seeds: int = 2
    frontier_alphas: tuple[float, ...] = (0.5, 0.4, 0.33, 0.3, 0.27, 0.25, 0.2, 0.15)
    frontier_gammas: tuple[float, ...] = (1.0, 2.0, 3.0, 4.5, 6.0)
    frontier_temperatures: tuple[float, ...] = (0.1, 0.25, 0.5, 0.75, 1.5)
    frontier_index: float = 0.01
    frontier_seeds: int = 3
    quick: bool = False

    def to_json(self) -> str:
        """The configuration as ``config.json`` records it (sorted keys, lists for tuples)."""
        return store.config_to_json(self)

    @classmethod
    def from_json(cls, text: str) -> SweepConfig:
        """The configuration :meth:`to_json` wrote (``from_json(c.to_json()) == c``).

        Raises
        ------
        ValueError
            ``text`` is not JSON, or its fields are not this dataclass's.
        """
        return store.config_from_json(cls, text, what="a sweep configuration",
                                          added_later=ADDED_LATER)


#: Fields added after the first results were written, with the value those results used
#: (a run without the frontier study never read its axes: their defaults).
ADDED_LATER = {"seed": 0, "frontier_alphas": (0.5, 0.4, 0.33, 0.3, 0.27, 0.25, 0.2, 0.15),
               "frontier_gammas": (1.0, 2.0, 3.0, 4.5, 6.0),
               "frontier_temperatures": (0.1, 0.25, 0.5, 0.75, 1.5), "frontier_index": 0.01,
               "frontier_seeds": 3}


def quick_config(**overrides) -> SweepConfig:
    """The ``--quick`` smoke configuration: every study, tiny sizes (a few seconds)."""
    base = {
        "loops": ("open", "tracker", "attention-gated"),
        "drifts": ("iid",),
        "levels": (0.01, 0.04),
        "windows": (2, 8),
        "alphas": (0.5,),
        "affinities": ("dot", "projection"),
        "feeds": ("corrected",),
        "seeds": 2,
        "T": 40,
        "sparse_T": 8,
        "loop_period": 8,
        "loop_window": 20,
        "kstar_ratios": (1.0, 4.0),
        "kstar_windows": (1, 2, 4, 8),
        "long_T": 60,
        "memory_T": 90,
        "memory_seeds": 1,
        "phase_gammas": (1.0,),
        "phase_ratios": (4.0,),
        "phase_windows": (4,),
        "phase_levels": (0.02,),
        "phase_speeds": (0.005,),
        "phase_seeds": 2,
        "diag_ratios": (8.0,),
        "diag_T": 120,
        "diag_seeds": 1,
        "frontier_alphas": (0.5, 0.25),
        "frontier_gammas": (2.0,),
        "frontier_temperatures": (0.5,),
        "quick": True,
    }
    base.update(overrides)
    return SweepConfig(**base)


def validate(cfg: SweepConfig) -> None:
    """Reject a bad configuration before any work starts (messages name the flag)."""

    for flag, values, valid in (
        ("--studies", cfg.studies, STUDIES),
        ("--loops", cfg.loops, LOOPS),
        ("--scenarios", cfg.scenarios, SCENARIOS),
        ("--main-scenarios", cfg.main_scenarios, CONTINUOUS),
        ("--drifts", cfg.drifts, DRIFTS),
        ("--regularizers", cfg.regularizers, REG_NAMES),
        ("--affinities", cfg.affinities, AFFINITIES),
        ("--combines", cfg.combines, COMBINES),
        ("--feeds", cfg.feeds, FEEDS),
    ):
        check_choices(flag, values, valid)
    for flag, values in (
        ("windows", cfg.windows),
        ("kstar-windows", cfg.kstar_windows),
        ("levels", cfg.levels),
        ("alphas", cfg.alphas),
        ("kstar-ratios", cfg.kstar_ratios),
    ):
        check_nonempty(f"--{flag}", values)
    for flag, values in (("windows", cfg.windows), ("kstar-windows", cfg.kstar_windows)):
        bad = [k for k in values if k < 1]
        if bad:
            raise ValueError(f"--{flag}: expected windows k >= 1, got {bad}")
    if cfg.main_window < 1 or cfg.loop_window < 1:
        raise ValueError("--main-window, --loop-window: expected k >= 1")
    bad_alpha = [a for a in cfg.alphas if not 0.0 <= a <= 1.0]
    if bad_alpha:
        raise ValueError(f"--alphas: expected values in [0, 1], got {bad_alpha}")
    if any(not (lv >= 0 and math.isfinite(lv)) for lv in (*cfg.levels, cfg.level)):
        raise ValueError("--levels, --level: expected finite drift levels >= 0")
    if any(not (x > 0 and math.isfinite(x)) for x in cfg.kstar_ratios) or not (
        cfg.kstar_sigma > 0 and math.isfinite(cfg.kstar_sigma)
    ):
        raise ValueError("--kstar-ratios, --kstar-sigma: expected finite positive values")
    too_fast = [x for x in cfg.kstar_ratios if cfg.kstar_sigma / x > math.pi / 2]
    if too_fast:
        raise ValueError(
            f"--kstar-sigma, --kstar-ratios: the speed sigma / ratio must be <= pi/2 rad per "
            f"frame, got {cfg.kstar_sigma / min(too_fast):g} for ratio {min(too_fast):g}"
        )
    if cfg.seeds < 1:
        raise ValueError(f"--seeds: expected at least 1 seed, got {cfg.seeds}")
    if cfg.seed < 0:
        raise ValueError(f"--seed: expected a base seed >= 0, got {cfg.seed}")
    if cfg.T < 2 or cfg.sparse_T < 2 or cfg.long_T < 2:
        raise ValueError("--T, --sparse-T, --long-T: expected at least 2 frames")
    if not 1 <= cfg.r < cfg.n:
        raise ValueError(f"--n, --r: expected 1 <= r < n, got n={cfg.n}, r={cfg.r}")
    if not 0 < cfg.speed <= math.pi / 2:
        raise ValueError(f"--speed: expected a value in (0, pi/2], got {cfg.speed}")
    if cfg.stride < 1:
        raise ValueError(f"--stride: expected an integer >= 1, got {cfg.stride}")
    if cfg.loop_period < 2:
        raise ValueError(f"--loop-period: expected an integer >= 2, got {cfg.loop_period}")
    _validate_theory_studies(cfg)


def _validate_theory_studies(cfg: SweepConfig) -> None:
    """The axes of the memory, phase and diagnostic studies (messages name the flag)."""
    for flag, values in (("phase-gammas", cfg.phase_gammas), ("phase-ratios", cfg.phase_ratios),
                         ("phase-windows", cfg.phase_windows), ("phase-levels", cfg.phase_levels),
                         ("phase-speeds", cfg.phase_speeds), ("diag-ratios", cfg.diag_ratios)):
        check_nonempty(f"--{flag}", values)
        if any(not (x > 0 and math.isfinite(x)) for x in values):
            raise ValueError(f"--{flag}: expected finite values > 0, got {list(values)}")
    if any(k < 1 for k in cfg.phase_windows):
        raise ValueError(
            f"--phase-windows: expected windows k >= 1, got {list(cfg.phase_windows)}")
    for flag, speeds in (("phase-ratios", [cfg.level / x for x in cfg.phase_ratios]),
                         ("phase-speeds", cfg.phase_speeds),
                         ("diag-ratios", [cfg.level / x for x in cfg.diag_ratios])):
        if max(speeds) > math.pi / 2:
            raise ValueError(f"--{flag}: the speed must be <= pi/2 rad per frame, got "
                             f"{max(speeds):g}")
    for flag, n in (("memory-seeds", cfg.memory_seeds), ("phase-seeds", cfg.phase_seeds),
                    ("diag-seeds", cfg.diag_seeds)):
        if n < 1:
            raise ValueError(f"--{flag}: expected at least 1 seed, got {n}")
    if cfg.memory_T < 60:
        raise ValueError(f"--memory-T: expected at least 60 frames (20 before the step, 40 "
                         f"after), got {cfg.memory_T}")
    if not 0 < cfg.memory_step <= 0.1:
        raise ValueError(f"--memory-step: expected a small step in (0, 0.1] rad, got "
                         f"{cfg.memory_step}")
    for flag, values in (("frontier-alphas", cfg.frontier_alphas),
                         ("frontier-gammas", cfg.frontier_gammas),
                         ("frontier-temperatures", cfg.frontier_temperatures)):
        check_nonempty(f"--{flag}", values)
        if any(not (x > 0 and math.isfinite(x)) for x in values):
            raise ValueError(f"--{flag}: expected finite values > 0, got {list(values)}")
    if any(a > 1 for a in cfg.frontier_alphas):
        raise ValueError(f"--frontier-alphas: expected values in (0, 1], got "
                         f"{list(cfg.frontier_alphas)}")
    if cfg.frontier_seeds < 1:
        raise ValueError(f"--frontier-seeds: expected at least 1 seed, got {cfg.frontier_seeds}")
    if not (cfg.frontier_index > 0 and math.isfinite(cfg.frontier_index)):
        raise ValueError(f"--frontier-index: expected a finite tracking index > 0, got "
                         f"{cfg.frontier_index}")
    if cfg.diag_T < 64:
        raise ValueError(f"--diag-T: expected at least 64 frames (a quarter is burn-in and "
                         f"the variogram needs 4 lags), got {cfg.diag_T}")


def ssr_variants(cfg: SweepConfig, basis_states: bool) -> list[RegularizerSpec]:
    """Every SSR variant of the config that is defined for the loop's states.

    ``linear`` goes with every affinity but ``projection`` (whose states must stay
    bases); ``projector`` goes with the affinities whose weights are non-negative
    and needs basis states.
    """
    out = []
    for aff in cfg.affinities:
        if aff in BASIS_ONLY and not basis_states:
            continue
        for comb in cfg.combines:
            if comb == "linear" and aff in BASIS_ONLY:
                continue
            if comb == "projector" and (aff not in NONNEGATIVE or not basis_states):
                continue
            for feed in cfg.feeds:
                out.append(RegularizerSpec("ssr", affinity=aff, combine=comb, feed=feed))
    return out


def all_regularizers(cfg: SweepConfig, basis_states: bool) -> list[RegularizerSpec]:
    regs: list[RegularizerSpec] = []
    if "none" in cfg.regularizers:
        regs.append(NONE)
    if "fuse" in cfg.regularizers:
        regs += [RegularizerSpec("fuse", alpha=a) for a in cfg.alphas]
    if "ssr" in cfg.regularizers:
        regs += ssr_variants(cfg, basis_states)
    return regs


def _pick(cfg: SweepConfig, wanted: Sequence[RegularizerSpec]) -> list[RegularizerSpec]:
    """The baseline plus the fixed variants of a study whose family the config selects.

    Only ``--regularizers`` filters these: ``--alphas``, ``--affinities``,
    ``--combines`` and ``--feeds`` shape the main study, while the other studies
    test one stated variant each (docs/experiments.md).
    """
    return [NONE] + [w for w in wanted if w.name in cfg.regularizers and w != NONE]


def _basis(loop: str) -> bool:
    return loop in ("open", "tracker")


#: The fixed regularizers the studies other than ``main`` test (docs/experiments.md).
DOT = RegularizerSpec("ssr", affinity="dot", combine="linear", feed="corrected")
DOT_RAW = RegularizerSpec("ssr", affinity="dot", combine="linear", feed="raw")
PROJ_RAW = RegularizerSpec("ssr", affinity="projection", combine="projector", feed="raw")
FUSE = RegularizerSpec("fuse", alpha=0.5)


def runs(cfg: SweepConfig, study: str, *, loop: str, T: int, reg: RegularizerSpec = NONE,
         window: int = 1, scenario: str = "smooth", drift: str = "iid",
         level: float | None = None, speed: float | None = None, stride: int = 1,
         extras: tuple[tuple[str, float], ...] = (), keep: tuple[str, ...] = (),
         seeds: int | None = None) -> list[Cell]:
    """The cells of one setting of ``study``, one per seed (``seeds``, default ``--seeds``).

    ``level`` defaults to ``--level``, ``speed`` to ``--speed``; the window is
    the regularizer's only for SSR (1 otherwise).
    """
    n_seeds = cfg.seeds if seeds is None else seeds
    return [Cell(study, loop, scenario, drift, cfg.level if level is None else level, reg,
                 window if reg.name == "ssr" else 1, s, T,
                 speed=cfg.speed if speed is None else speed, stride=stride,
                 extras=tuple(extras), keep=keep, n=cfg.n, r=cfg.r)
            for s in range(cfg.seed, cfg.seed + n_seeds)]


def _basis_loops(cfg: SweepConfig) -> list[str]:
    """The loops whose states are bases: the open loop and the tracker."""
    return [lp for lp in cfg.loops if _basis(lp)]


def main_cells(cfg: SweepConfig) -> list[Cell]:
    """Claims 1 and 4: every regularizer at --main-window on --main-scenarios (the static
    and segmented trajectories are the window study's).

    With the frontier study, the smooth i.i.d. cells also keep their measured lag (the
    frontier's figures and claims place them on its axes).
    """
    cells = []
    for loop in cfg.loops:
        regs = all_regularizers(cfg, _basis(loop))
        if NONE not in regs:
            regs = [NONE, *regs]
        for scen in cfg.main_scenarios:
            for drift in cfg.drifts:
                keep = FRONTIER_ARRAYS if _on_frontier(cfg, scen, drift) else ()
                for reg in regs:
                    cells += runs(cfg, "main", loop=loop, scenario=scen, drift=drift, reg=reg,
                                  window=cfg.main_window, T=cfg.T, keep=keep)
    return cells


#: The arrays of a cell the frontier study places on its axes (sweep.cells: the lag).
FRONTIER_ARRAYS = ("lag",)


def _on_frontier(cfg: SweepConfig, scenario: str, drift: str) -> bool:
    """A main-study setting the frontier study reads: smooth, i.i.d., frontier switched on."""
    return "frontier" in cfg.studies and scenario == "smooth" and drift == "iid"


def frontier_ramp(cfg: SweepConfig) -> RegularizerSpec:
    """The convex-frontier optimum for the open loop's ``q`` (docs/theory.md, T11, T12).

    ``q = sigma^2 r (n - r) / v^2`` with ``sigma = --level`` and ``v = --speed``;
    the ramp at the lag of :func:`grassmann_ssr.frontier.best_convex`.
    """
    q = cfg.level**2 * cfg.r * (cfg.n - cfg.r) / cfg.speed**2
    return RegularizerSpec("ramp", lag=best_convex(q)[0], feed="raw")


def frontier_alphabeta(cfg: SweepConfig) -> RegularizerSpec:
    """The geodesic alpha-beta filter with the Kalman gains of ``--frontier-index``."""
    return RegularizerSpec("alphabeta", index=cfg.frontier_index)


def frontier_cells(cfg: SweepConfig) -> list[Cell]:
    """Claims 9 and 10: each model's memory swept, the ramp and the alpha-beta filter.

    On the main study's smooth trajectory with i.i.d. drift at ``--level``: the open
    loop's exponential memory (FuseAlpha over ``--frontier-alphas``), the tracker
    over ``--frontier-gammas``, the attention models over ``--frontier-temperatures``
    (the softmax temperature sets their memory); the ramp in every loop; the
    alpha-beta filter in the loops whose states are bases. Then the alpha-beta filter
    where a constant-velocity model should lose, in the open loop: segments, the
    sparse sequence, and a burst (each beside the none and SSR cells of the window,
    sparse and main studies). ``--frontier-seeds`` seeds each (the first seeds of the
    other studies' settings, with which they are paired). Like the other studies
    but ``main``, it runs its stated variants whatever ``--regularizers`` selects; its
    claims read the main study's smooth i.i.d. cells beside its own.
    """
    seeds = min(cfg.frontier_seeds, cfg.seeds)
    smooth = dict(scenario="smooth", drift="iid", T=cfg.T, keep=FRONTIER_ARRAYS, seeds=seeds)
    ramp, ab = frontier_ramp(cfg), frontier_alphabeta(cfg)
    cells: list[Cell] = []
    for loop in cfg.loops:
        if loop == "open":
            cells += [c for a in cfg.frontier_alphas
                      for c in runs(cfg, "frontier", loop=loop,
                                    reg=RegularizerSpec("fuse", alpha=a), **smooth)]
        elif loop == "tracker":
            cells += [c for g in cfg.frontier_gammas
                      for c in runs(cfg, "frontier", loop=loop, extras=(("gamma", g),),
                                    **smooth)]
        else:
            cells += [c for tau in cfg.frontier_temperatures
                      for c in runs(cfg, "frontier", loop=loop,
                                    extras=(("temperature", tau),), **smooth)]
        cells += runs(cfg, "frontier", loop=loop, reg=ramp, **smooth)
    for loop in _basis_loops(cfg):
        cells += runs(cfg, "frontier", loop=loop, reg=ab, **smooth)
    if "open" in cfg.loops:
        # Where it should lose; the open loop only (the tracker's runs would double the
        # study's time, and its claim 10 setting already shows the loop's own lag).
        cells += runs(cfg, "frontier", loop="open", reg=ab, scenario="smooth", drift="burst",
                      T=cfg.T, seeds=seeds)
        cells += runs(cfg, "frontier", loop="open", reg=ab, scenario="segments", T=cfg.T,
                      seeds=seeds)
        cells += runs(cfg, "frontier", loop="open", reg=ab, scenario="sparse",
                      T=cfg.sparse_T, stride=cfg.stride, seeds=seeds)
    return cells


def levels_cells(cfg: SweepConfig) -> list[Cell]:
    """The deviation against the drift level."""
    return [c for loop in _basis_loops(cfg) for level in cfg.levels
            for reg in _pick(cfg, [FUSE, DOT, DOT_RAW, PROJ_RAW])
            for c in runs(cfg, "levels", loop=loop, level=level, reg=reg,
                          window=cfg.main_window, T=cfg.T)]


def window_cells(cfg: SweepConfig) -> list[Cell]:
    """Claim 2: the window ablation on the continuous scenarios."""
    cells = []
    for loop in _basis_loops(cfg):
        for scen in [s for s in cfg.scenarios if s in CONTINUOUS]:
            cells += runs(cfg, "window", loop=loop, scenario=scen, T=cfg.T)
            # The Grassmann-consistent variant in the open loop only: it is the
            # costliest per step (an SVD), and the closed loop adds no new question.
            variants = [DOT, DOT_RAW, PROJ_RAW] if loop == "open" else [DOT, DOT_RAW]
            for reg in _pick(cfg, variants)[1:]:
                for k in cfg.windows:
                    cells += runs(cfg, "window", loop=loop, scenario=scen, reg=reg, window=k,
                                  T=cfg.T)
    return cells


def sparse_cells(cfg: SweepConfig) -> list[Cell]:
    """Claim 3: a subsampled sequence against the dense one it comes from."""
    if "sparse" not in cfg.scenarios:
        return []
    dense_T = (cfg.sparse_T - 1) * cfg.stride + 1
    cells = []
    for loop in _basis_loops(cfg):
        for reg in _pick(cfg, [DOT, DOT_RAW, FUSE]):
            cells += runs(cfg, "sparse", loop=loop, reg=reg, window=cfg.main_window, T=dense_T)
            cells += runs(cfg, "sparse", loop=loop, scenario="sparse", reg=reg,
                          window=cfg.main_window, T=cfg.sparse_T, stride=cfg.stride)
    return cells


def loop_cells(cfg: SweepConfig) -> list[Cell]:
    """Claim 5: a trajectory that revisits its subspaces, a window longer than a lap."""
    if "loop" not in cfg.scenarios or "open" not in cfg.loops:
        return []
    T_loop = max(cfg.T, 4 * cfg.loop_period)
    extras = (("period", float(cfg.loop_period)),)
    cells = runs(cfg, "loop", loop="open", scenario="loop", T=T_loop, extras=extras)
    # Claim 5 and its figure read the weight matrices of the SSR cells.
    for reg in _pick(cfg, [DOT_RAW, PROJ_RAW])[1:]:
        cells += runs(cfg, "loop", loop="open", scenario="loop", reg=reg,
                      window=cfg.loop_window, T=T_loop, extras=extras, keep=("weights",))
    return cells


def kstar_cells(cfg: SweepConfig) -> list[Cell]:
    """Claim 6: the deviation-minimising window against noise / speed."""
    if "open" not in cfg.loops:
        return []
    return [c for ratio in cfg.kstar_ratios for k in cfg.kstar_windows
            for c in runs(cfg, "kstar", loop="open", level=cfg.kstar_sigma, reg=DOT_RAW,
                          window=k, T=cfg.T, speed=cfg.kstar_sigma / ratio)]


def long_cells(cfg: SweepConfig) -> list[Cell]:
    """The deviation over time on a long sequence of the attention models."""
    cells = []
    for loop in [lp for lp in cfg.loops if lp.startswith("attention")]:
        regs = [NONE] if loop == "attention-gated" else _pick(cfg, [DOT, DOT_RAW, FUSE])
        for reg in regs:  # the figure draws every cell's deviation curve
            cells += runs(cfg, "long", loop=loop, drift="random_walk", reg=reg,
                          window=cfg.main_window, T=cfg.long_T, keep=("deviations",))
    return cells


def memory_cells(cfg: SweepConfig) -> list[Cell]:
    """The effective memory of each closed loop, from its step response (claims 7, 8)."""
    cells = []
    for loop in [lp for lp in cfg.loops if lp != "open"]:
        # The default tracker (the main study's) and every tracker of the phase map.
        gammas = [None, *cfg.phase_gammas] if loop == "tracker" else [None]
        for g in gammas:
            cells += runs(cfg, "memory", loop=loop, scenario="step", level=0.0,
                          T=cfg.memory_T, speed=cfg.memory_step,
                          extras=() if g is None else (("gamma", g),),
                          keep=("step_response",), seeds=cfg.memory_seeds)
    return cells


def phase_cells(cfg: SweepConfig) -> list[Cell]:
    """Claim 7: SSR inside the loops against the feedback law."""
    closed = [lp for lp in cfg.loops if lp != "open"]
    settings = [(loop, (("gamma", g),), cfg.level, cfg.level / ratio)
                for loop in closed if loop == "tracker"
                for g in cfg.phase_gammas for ratio in cfg.phase_ratios]
    settings += [(loop, (), sigma, v) for loop in closed if loop.startswith("attention")
                 for sigma in cfg.phase_levels for v in cfg.phase_speeds]
    ssr = [RegularizerSpec("ssr", affinity="dot", combine="linear", feed=feed)
           for feed in FEEDS]
    cells = []
    for loop, extras, sigma, v in settings:
        setting = dict(loop=loop, level=sigma, T=cfg.T, speed=v, extras=extras,
                       seeds=cfg.phase_seeds)
        cells += runs(cfg, "phase", **setting)
        for reg in ssr:
            for k in cfg.phase_windows:
                cells += runs(cfg, "phase", reg=reg, window=k, **setting)
    return cells


#: The arrays of a diagnostic cell (sweep.law_cells.diagnostic_run).
DIAGNOSTIC_ARRAYS = ("diagnosis", "posthoc", "posthoc_windows", "posthoc_at_prediction")


def diagnostic_cells(cfg: SweepConfig) -> list[Cell]:
    """Claim 8: each loop's stream diagnosed without truth, SSR applied post hoc to it."""
    return [c for loop in cfg.loops for ratio in cfg.diag_ratios
            for c in runs(cfg, "diagnostic", loop=loop, T=cfg.diag_T, speed=cfg.level / ratio,
                          keep=DIAGNOSTIC_ARRAYS, seeds=cfg.diag_seeds)]


class StudyPlan(NamedTuple):
    """A study of the sweep: its cells, and what its axes must hold for it to have any."""

    cells: Callable[[SweepConfig], list[Cell]]
    needs: str


#: The studies, in the canonical order of their cells.
STUDY_PLANS: dict[str, StudyPlan] = {
    "main": StudyPlan(main_cells, "--main-scenarios and --loops"),
    "levels": StudyPlan(levels_cells, "--loops with open or tracker"),
    "window": StudyPlan(window_cells, "--scenarios with static, smooth or segments, and "
                                      "--loops with open or tracker"),
    "sparse": StudyPlan(sparse_cells, "--scenarios with sparse, and --loops with open or "
                                      "tracker"),
    "loop": StudyPlan(loop_cells, "--scenarios with loop, and --loops with open"),
    "kstar": StudyPlan(kstar_cells, "--loops with open"),
    "long": StudyPlan(long_cells, "--loops with an attention loop"),
    "memory": StudyPlan(memory_cells, "--loops with a closed loop"),
    "phase": StudyPlan(phase_cells, "--loops with a closed loop"),
    "diagnostic": StudyPlan(diagnostic_cells, "--loops"),
    "frontier": StudyPlan(frontier_cells, "--loops"),
}


def build_cells(cfg: SweepConfig) -> list[Cell]:
    """All cells of the configuration, in a canonical order (no duplicates).

    Raises
    ------
    ValueError
        A study of ``--studies`` has no cell under the axes (not a silent omission).
    """
    by_study = {study: plan.cells(cfg) for study, plan in STUDY_PLANS.items()
                if study in cfg.studies}
    for study in cfg.studies:
        if not by_study[study]:
            raise ValueError(f"--studies: the study {study!r} has no cell under these axes "
                             f"(it needs {STUDY_PLANS[study].needs})")
    # Canonical order, duplicates dropped (an axis value given twice runs once).
    unique: dict[str, Cell] = {}
    for cells in by_study.values():
        for c in cells:
            unique.setdefault(c.cell_id, c)
    return list(unique.values())
