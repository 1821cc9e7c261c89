"""Argument checks shared by every public module (private: no public API here).

One wording for every message, so that a user reads the same sentence shape
from every function: ``"<argument>: expected <what>, got <what came>"``, with
the valid values of a choice listed as ``'a', 'b', 'c'``. Each check returns
the value in its canonical Python type, so a caller can store what it gets.

This module imports nothing of the package: every other module may import it.
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: A frame selector: None (all frames), a slice, a sequence of int indices or a (T,) bool mask.
FrameSel = slice | Sequence[int] | NDArray[Any] | None

_SEED_HIGH = 2**63 - 1  # child seeds are drawn as int64 from the caller's generator


def format_choices(valid: Iterable[Any]) -> str:
    """The valid values of a choice as one line: ``'a', 'b', 'c'``."""
    return ", ".join(repr(v) for v in valid)


def choice(value: Any, valid: tuple, name: str) -> Any:
    """``value`` if it is one of ``valid``, else a ValueError that lists them.

    Examples
    --------
    >>> choice("raw", ("corrected", "raw"), "feed")
    'raw'
    >>> choice("rwa", ("corrected", "raw"), "feed")
    Traceback (most recent call last):
    ...
    ValueError: feed: expected one of 'corrected', 'raw', got 'rwa'
    """
    try:
        ok = value in valid
    except TypeError:  # an unhashable or incomparable value is simply not a choice
        ok = False
    if not ok:
        raise ValueError(f"{name}: expected one of {format_choices(valid)}, got {value!r}")
    return value


def check_bool(value: Any, name: str) -> bool:
    """A Python or NumPy bool, as ``bool``; anything else is a TypeError."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name}: expected a bool, got {type(value).__name__}")
    return bool(value)


def check_int(value: Any, name: str, low: int | None = None) -> int:
    """A Python or NumPy integer (not a bool, not a float), ``>= low`` when given."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name}: expected an int, got {type(value).__name__} {value!r}")
    if low is not None and value < low:
        raise ValueError(f"{name}: expected an int >= {low}, got {value}")
    return int(value)


def check_dims(n: Any, r: Any, *, allow_square: bool = False) -> tuple[int, int]:
    """Dimensions of G(n, r): integers with ``1 <= r < n`` (``r <= n`` if ``allow_square``).

    G(n, n) is a single point with no tangent space: the test-bed and the
    theory need ``r < n``; the geometry itself accepts ``r == n``.
    """
    n, r = check_int(n, "n"), check_int(r, "r")
    ok = 1 <= r <= n if allow_square else 1 <= r < n
    if not ok:
        rule = "1 <= r <= n" if allow_square else "1 <= r < n"
        raise ValueError(f"n, r: expected integers with {rule}, got n={n}, r={r}")
    return n, r


def _as_float(value: Any, name: str, expected: str) -> float:
    if isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name}: expected {expected}, got bool {value!r}")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected {expected}, got {type(value).__name__}") from None


def check_positive(value: Any, name: str, *, allow_zero: bool = True) -> float:
    """A finite real number ``>= 0`` (``> 0`` with ``allow_zero=False``), as ``float``."""
    bound = ">= 0" if allow_zero else "> 0"
    v = _as_float(value, name, f"a finite number {bound}")
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"{name}: expected a finite number {bound}, got {value!r}")
    return v


def check_range(value: Any, name: str, low: float, high: float = math.inf) -> float:
    """A finite real number in ``[low, high]``, as ``float``."""
    v = _as_float(value, name, f"a finite number in [{low:g}, {high:g}]")
    if not (math.isfinite(v) and low <= v <= high):
        raise ValueError(f"{name}: expected a finite number in [{low:g}, {high:g}], got {v!r}")
    return v


def check_open_range(value: Any, name: str, low: float, high: float) -> float:
    """A real number strictly between ``low`` and ``high``, as ``float`` (NaN fails)."""
    v = _as_float(value, name, f"a number in ({low:g}, {high:g})")
    if not low < v < high:
        raise ValueError(f"{name}: expected a number in ({low:g}, {high:g}), got {v!r}")
    return v


def check_optional_positive(value: Any, name: str) -> float | None:
    """None, or a finite number ``> 0`` (a temperature, a ridge)."""
    if value is None:
        return None
    v = _as_float(value, name, "a finite number > 0 or None")
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name}: expected a finite number > 0 or None, got {value!r}")
    return v


def as_generator(rng: Any, name: str = "rng") -> np.random.Generator:
    """``numpy.random.default_rng(rng)`` for a seed or a generator; TypeError otherwise.

    Accepted: None (fresh OS entropy), a non-negative int (Python or NumPy), a
    :class:`numpy.random.Generator` (used as is, not copied), a
    :class:`~numpy.random.SeedSequence` or a :class:`~numpy.random.BitGenerator`.
    A bool, a float, a string or an array is refused with a message that names
    the argument, instead of NumPy's own about ``SeedSequence``.
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, (np.random.SeedSequence, np.random.BitGenerator)):
        return np.random.default_rng(rng)
    if isinstance(rng, (bool, np.bool_)) or not isinstance(rng, (int, np.integer)):
        raise TypeError(
            f"{name}: expected a numpy.random.Generator, an int seed >= 0 or None, got "
            f"{type(rng).__name__} {rng!r}"
        )
    if rng < 0:
        raise ValueError(f"{name}: expected an int seed >= 0, got {rng}")
    return np.random.default_rng(int(rng))


def child_generator(rng: np.random.Generator) -> np.random.Generator:
    """An independent generator seeded from ``rng`` (one int64 draw)."""
    return np.random.default_rng(int(rng.integers(0, _SEED_HIGH)))


def frame_mask(sel: FrameSel, T: int, name: str) -> NDArray[np.bool_]:
    """Resolve a frame selector (see :data:`FrameSel`) into a new (T,) bool mask.

    Examples
    --------
    >>> frame_mask([0, -1], 4, "frames").tolist()
    [True, False, False, True]
    >>> frame_mask([4], 4, "frames")
    Traceback (most recent call last):
    ...
    ValueError: frames: expected frame indices in [-4, 3], got [4, 4]
    """
    mask = np.zeros(T, dtype=bool)
    if sel is None:
        mask[:] = True
        return mask
    if isinstance(sel, slice):
        mask[sel] = True
        return mask
    arr = np.asarray(sel)
    if arr.dtype == bool:
        if arr.shape != (T,):
            raise ValueError(f"{name}: expected a bool mask of shape ({T},), got {arr.shape}")
        return arr.copy()
    if arr.size == 0:
        return mask
    if arr.dtype.kind not in "iu" or arr.ndim != 1:
        raise ValueError(
            f"{name}: expected None, a slice, a 1-D sequence of int frame indices or a bool "
            f"mask, got an array of dtype {arr.dtype} and shape {arr.shape}"
        )
    if arr.min() < -T or arr.max() >= T:
        raise ValueError(
            f"{name}: expected frame indices in [-{T}, {T - 1}], got "
            f"[{int(arr.min())}, {int(arr.max())}]"
        )
    mask[arr] = True
    return mask


def draw_frames(
    frames: FrameSel, rate: Any, T: int, rng: np.random.Generator, names: tuple[str, str]
) -> NDArray[np.bool_]:
    """The frames of a rate-and-selection option (outliers, dropped frames), a (T,) mask.

    A frame is drawn if ``frames`` selects it and a uniform draw is below
    ``rate``; ``rate = 0`` with explicit ``frames`` takes all of those, and
    ``frames=None`` with ``rate = 0`` selects nothing. ``rng`` is drawn from
    (T uniforms) only when ``rate > 0``. ``names`` are the arguments' names
    for the messages, ``(frames, rate)``.
    """
    sel = frame_mask(frames, T, names[0])
    rate = check_range(rate, names[1], 0.0, 1.0)
    if rate > 0:
        sel &= rng.random(T) < rate
    elif frames is None:
        sel[:] = False  # neither frames nor rate: nothing selected
    return sel


def real_array(x: ArrayLike, name: str) -> NDArray[Any]:
    """``x`` as a real float array (float32 kept, other real dtypes -> float64); no copy."""
    a = np.asarray(x)
    if a.dtype.kind not in "fiub":
        raise TypeError(f"{name}: expected a real numeric array, got dtype {a.dtype}")
    if a.dtype not in (np.float32, np.float64):
        a = a.astype(np.float64)
    return a


def check_window_size(window: Any, name: str = "window") -> int:
    """An SSR window size: an int (Python or NumPy, not bool) ``>= 1``.

    :func:`check_int` with the bound in the TypeError too: every backend
    reports a window of the wrong type in this one sentence.
    """
    try:
        return check_int(window, name, 1)
    except TypeError:
        raise TypeError(f"{name}: expected an int >= 1, got {window!r}") from None


@functools.lru_cache(maxsize=64)
def eye(k: int, dtype: type = np.float64) -> NDArray[Any]:
    """A cached read-only identity of size k (hot paths would build one per call otherwise)."""
    e = np.eye(k, dtype=dtype)
    e.flags.writeable = False
    return e


def warn_if_output_frozen(exclude_self: bool, feed: str, stacklevel: int = 3) -> None:
    """Warn about ``exclude_self`` with the corrected feed (the same warning in every backend).

    Row t then excludes S_t and the window holds only corrections, which all
    descend from the first state (whose own row degenerates to the identity):
    later states reach the output only through degenerate rows (docs/ssr.md).
    """
    if exclude_self and feed == "corrected":
        warnings.warn(
            "SSR: with exclude_self=True and feed='corrected' a new state reaches the "
            "output only through a degenerate row: every correction combines earlier "
            "corrections, which start at the first state; use feed='raw'",
            UserWarning,
            stacklevel=stacklevel,
        )


# --------------------------------------------------------------------------- option tables
#: The kinds of option a :class:`Parameter` can declare, and the check each runs.
PARAMETER_KINDS = ("window", "choice", "bool", "positive", "optional_positive")


@dataclass(frozen=True)
class Parameter:
    """One option of a regularizer, declared: its name, kind, choices and default.

    A table of these (``selfexpr.SSR_PARAMETERS``) is the one statement of what
    a regularizer accepts; every backend checks its options through
    :func:`check_parameters` on that table (or a :meth:`restricted` copy), so
    that the same value is accepted or rejected with the same message
    everywhere.

    Attributes
    ----------
    name : str
        The argument's name, as messages print it.
    kind : str
        One of :data:`PARAMETER_KINDS`: ``"window"`` (:func:`check_window_size`),
        ``"choice"`` (:func:`choice` over ``choices``), ``"bool"``
        (:func:`check_bool`), ``"positive"`` (a finite number ``> 0``) or
        ``"optional_positive"`` (None or a finite number ``> 0``).
    default : object
        The default value.
    choices : tuple, optional
        The valid values of a ``"choice"``.
    """

    name: str
    kind: str
    default: Any
    choices: tuple | None = None

    def __post_init__(self) -> None:
        choice(self.kind, PARAMETER_KINDS, "kind")
        if (self.kind == "choice") != (self.choices is not None):
            raise ValueError(f"choices: a 'choice' parameter needs them and no other kind "
                             f"takes them, got kind={self.kind!r}, choices={self.choices!r}")

    def check(self, value: Any) -> Any:
        """``value`` in its canonical type, or the error that names :attr:`name`."""
        if self.kind == "window":
            return check_window_size(value, self.name)
        if self.kind == "choice":
            return choice(value, self.choices, self.name)
        if self.kind == "bool":
            return check_bool(value, self.name)
        if self.kind == "positive":
            return check_positive(value, self.name, allow_zero=False)
        return check_optional_positive(value, self.name)

    def restricted(self, choices: tuple) -> Parameter:
        """The same option with fewer valid values (a backend that implements fewer)."""
        if self.kind != "choice" or not set(choices) <= set(self.choices):
            raise ValueError(f"choices: expected a subset of {self.name}'s "
                             f"({format_choices(self.choices or ())}), got "
                             f"{format_choices(choices)}")
        return replace(self, choices=tuple(choices))


def check_parameters(table: Sequence[Parameter], values: Mapping[str, Any]) -> dict[str, Any]:
    """Check ``values`` against ``table``, in the table's order; the canonical values.

    Every name of the table is checked (a missing one takes its default); a
    name not in the table is a TypeError, as for a function's keyword.
    """
    names = [p.name for p in table]
    unknown = [n for n in values if n not in names]
    if unknown:
        raise TypeError(f"unexpected option {unknown[0]!r} (expected one of "
                        f"{format_choices(names)})")
    return {p.name: p.check(values.get(p.name, p.default)) for p in table}


# --------------------------------------------------------------------------- renamed keywords
def renamed_keyword(old: str, new: str, *, removed_in: str) -> Any:
    """Decorate a function whose keyword ``old`` is now called ``new``.

    A call with ``old=`` runs as if it had said ``new=``, with a
    DeprecationWarning that names both and the version that removes ``old``.
    A call that gives both is a TypeError, as Python's own for a keyword given
    twice. The decorated function's signature (``inspect.signature``) is the
    new one.
    """

    def decorate(func: Any) -> Any:
        @functools.wraps(func)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            if old in kwargs:
                if new in kwargs:
                    raise TypeError(
                        f"{func.__qualname__}() got both {old!r} and {new!r}; {old!r} is the "
                        f"old name of {new!r}: give {new!r} only"
                    )
                warnings.warn(
                    f"{func.__qualname__}(): the keyword {old!r} is now called {new!r}; "
                    f"{old!r} is deprecated and will be removed in version {removed_in}",
                    DeprecationWarning,
                    stacklevel=2,
                )
                kwargs[new] = kwargs.pop(old)
            return func(*args, **kwargs)

        return wrapper

    return decorate
