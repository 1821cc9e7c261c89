"""The drift sweep's vocabularies, and the one wording of a bad choice.

Every option value the sweep accepts comes from the package where the package
defines it (the regularizer options from :mod:`grassmann_ssr.selfexpr`, the
models from :mod:`grassmann_ssr.toy_recurrent`, the scenarios and injectors from
:mod:`grassmann_ssr.trajectories`), so the sweep cannot drift from what the
package accepts. Only the names the sweep itself invents are defined here: the
open loop beside the closed ones, and the regularizer families.

:func:`bad_choice` words a rejected value the way the package does, ``"<name>:
expected one of 'a', 'b', got 'x'"``; it is written again here because the
package's own formatter is private. :func:`check_nonempty` words an empty list.
"""

from __future__ import annotations

import inspect
from collections.abc import Iterable, Iterator, Sequence

from grassmann_ssr import selfexpr, toy_recurrent, trajectories

__all__ = [
    "AFFINITIES",
    "COMBINES",
    "DIAGNOSIS_FIELDS",
    "FEEDS",
    "LOOPS",
    "POSTHOC_WINDOWS",
    "REG_NAMES",
    "SCENARIOS",
    "TOKENS_PER_FRAME",
    "TOKEN_NOISE",
    "TRACKER_GAMMA",
    "bad_choice",
    "check_choices",
    "check_nonempty",
    "drift_kinds",
]

AFFINITIES = selfexpr.AFFINITY_KINDS
COMBINES = selfexpr.COMBINES
FEEDS = selfexpr.FEEDS
SCENARIOS = trajectories.SCENARIOS
#: The regularizer families of the sweep: none, FuseAlpha, SSR.
REG_NAMES = ("none", "fuse", "ssr")
#: Token-noise level of the frames in the closed loops (relative to unit-variance
#: coefficients): what the runs use and what the report's laws plug in.
TOKEN_NOISE = 0.05
#: Tokens per frame in the closed loops.
TOKENS_PER_FRAME = 24
#: The tracker's memory parameter when a cell does not set one: ToyTracker's default,
#: which the cells leave to the package (sweep_law_cells.make_model).
TRACKER_GAMMA: float = inspect.signature(toy_recurrent.ToyTracker).parameters["gamma"].default
#: The values of a diagnostic cell's ``diagnosis`` array, in order (sweep_law_cells writes
#: it, sweep_law_claims reads it).
DIAGNOSIS_FIELDS = (
    "speed", "speed_lo", "speed_hi", "sigma", "sigma_lo", "sigma_hi",
    "memory", "memory_lo", "memory_hi",
    "best_window_raw", "best_window_corrected", "ratio_raw", "ratio_corrected",
    "identifiable",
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


def bad_choice(name: str, valid: Sequence, got: object) -> str:
    """The message for a value outside ``valid``, in the package's wording.

    Examples
    --------
    >>> bad_choice("--loops", ("open", "tracker"), "foo")
    "--loops: expected one of 'open', 'tracker', got 'foo'"
    """
    return f"{name}: expected one of {', '.join(repr(v) for v in valid)}, got {got!r}"


def check_nonempty(flag: str, values: Sequence) -> None:
    """Reject an empty list of values for ``flag``.

    Raises
    ------
    ValueError
        Naming ``flag``: ``values`` is empty.

    Examples
    --------
    >>> check_nonempty("--windows", ())
    Traceback (most recent call last):
    ...
    ValueError: --windows: expected at least one value, got an empty list
    """
    if len(values) == 0:
        raise ValueError(f"{flag}: expected at least one value, got an empty list")


def check_choices(flag: str, values: Sequence, valid: Sequence) -> None:
    """Reject an empty list, or a list with a value outside ``valid`` (its first one).

    Raises
    ------
    ValueError
        Naming ``flag``: ``values`` is empty, or holds a value not in ``valid``.
    """
    check_nonempty(flag, values)
    for v in values:
        if v not in valid:
            raise ValueError(bad_choice(flag, valid, v))
