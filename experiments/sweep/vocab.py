"""The drift sweep's vocabularies.

Every option value the sweep accepts comes from the package where the package
defines it (the regularizer options from :mod:`grassmann_ssr.selfexpr`, the
models from :mod:`grassmann_ssr.toy_recurrent`, the scenarios and injectors from
:mod:`grassmann_ssr.trajectories`), so the sweep cannot drift from what the
package accepts. Only the names the sweep itself invents are defined here: the
open loop beside the closed ones, and the regularizer families.

A rejected value is worded by :func:`studykit.choices.bad_choice`.
"""

from __future__ import annotations

import inspect
from collections.abc import Iterable, Iterator

from grassmann_ssr import selfexpr, toy_recurrent, trajectories
from studykit.choices import bad_choice
from studykit.regularizers import FAMILIES

__all__ = [
    "AFFINITIES",
    "COMBINES",
    "DIAGNOSIS_LAYOUT",
    "FEEDS",
    "LOOPS",
    "POSTHOC_WINDOWS",
    "REG_NAMES",
    "SCENARIOS",
    "TOKENS_PER_FRAME",
    "TOKEN_NOISE",
    "TRACKER_GAMMA",
    "drift_kinds",
]

AFFINITIES = selfexpr.AFFINITY_KINDS
COMBINES = selfexpr.COMBINES
FEEDS = selfexpr.FEEDS
SCENARIOS = trajectories.SCENARIOS
#: The regularizer families ``--regularizers`` selects: none, FuseAlpha, SSR. The frontier
#: study's own regularizers (the ramp and the alpha-beta filter of ``FAMILIES``) are that
#: study's fixed variants, not a choice of the other studies.
REG_NAMES = tuple(f for f in FAMILIES if f in ("none", "fuse", "ssr"))
#: Token-noise level of the frames in the closed loops (relative to unit-variance
#: coefficients): what the runs use and what the report's laws plug in.
TOKEN_NOISE = 0.05
#: Tokens per frame in the closed loops.
TOKENS_PER_FRAME = 24
#: The tracker's memory parameter when a cell does not set one: ToyTracker's default,
#: which the cells leave to the package (sweep.law_cells.make_model).
TRACKER_GAMMA: float = inspect.signature(toy_recurrent.ToyTracker).parameters["gamma"].default
#: The values of a diagnostic cell's ``diagnosis`` array, in order (sweep.law_cells writes
#: it, sweep.law_claims reads it): names of :data:`studykit.diagnosis.DIAGNOSIS_FIELDS`.
DIAGNOSIS_LAYOUT = (
    "speed", "speed_lo", "speed_hi", "sigma", "sigma_lo", "sigma_hi",
    "memory", "memory_lo", "memory_hi",
    "best_window_raw", "best_window_corrected", "ratio_raw", "ratio_corrected",
    "identifiable", "truth_exponent",
)
#: The windows of SSR applied post hoc to a diagnosed stream (the diagnostic study).
POSTHOC_WINDOWS = (2, 3, 4, 6, 8, 12, 16, 24, 32, 48)


#: The models of the package that the sweep runs in closed loop on its synthetic token
#: frames ("factorization", the reconstructor of orthographic views, is the real-motion
#: study's model: experiments/mocap_study.py).
SWEEP_MODES = ("tracker", "attention")


def _closed_loops() -> Iterator[str]:
    # One closed loop per model, and per update rule of the models that have one
    # ("attention-overwrite", "attention-gated"): the spelling the cells parse back.
    for mode in SWEEP_MODES:
        if mode not in toy_recurrent.MODES:  # pragma: no cover - a renamed package model
            raise ImportError(f"toy_recurrent.MODES has no {mode!r}")
        if mode == "attention":
            yield from (f"{mode}-{update}" for update in toy_recurrent.UPDATES)
        else:
            yield mode


#: The open loop (the regularizer on the observed states) and the closed loops.
LOOPS = ("open", *_closed_loops())


def drift_kinds(used: Iterable[str]) -> tuple[str, ...]:
    """The injector kinds of :data:`grassmann_ssr.trajectories.INJECTORS` in ``used``.

    In the package's order; a name in ``used`` that is not an injector is an
    error, so the sweep cannot offer a drift the package does not know.

    Raises
    ------
    ValueError
        A name of ``used`` is not a kind of ``INJECTORS``.
    """
    used = tuple(used)
    unknown = [u for u in used if u not in trajectories.INJECTORS]
    if unknown:
        raise ValueError(bad_choice("drift", tuple(trajectories.INJECTORS), unknown[0]))
    return tuple(kind for kind in trajectories.INJECTORS if kind in used)
