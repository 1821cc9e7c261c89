"""A stream's :class:`grassmann_ssr.theory.Diagnosis` as a stored array, and back.

One vocabulary, :data:`DIAGNOSIS_FIELDS`, names every value of a diagnosis a
study can store; a study picks its *layout*, the names it stores and their
order (the drift sweep's diagnostic cells store 15 values, the real-motion
study's tune cells 8), and :func:`diagnosis_array` and :func:`diagnosis_values`
turn one into the other.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from grassmann_ssr import theory
from studykit.choices import bad_choice

__all__ = ["DIAGNOSIS_FIELDS", "check_layout", "diagnosis_array", "diagnosis_values"]


def _sigma_bound(i: int) -> Callable[[theory.Diagnosis, int | None], float]:
    def bound(d: theory.Diagnosis, dim: int | None) -> float:
        if dim is None:
            raise ValueError("tangent_dim: a layout with sigma bounds needs r (n - r)")
        return math.sqrt(d.intervals["noise"][i] / dim)
    return bound


#: Every storable value of a diagnosis: name -> how to read it from ``(diagnosis,
#: tangent_dim)``. ``*_lo``, ``*_hi``: the bounds of its interval; ``sigma_lo`` and
#: ``sigma_hi`` the noise bounds as a sigma per tangent coordinate (``tangent_dim`` is
#: ``r (n - r)``); ``best_window_<feed>`` and ``ratio_<feed>`` the prediction per feed;
#: ``identifiable`` 1.0 or 0.0.
DIAGNOSIS_FIELDS: dict[str, Callable[[theory.Diagnosis, int | None], float]] = {
    "speed": lambda d, _: d.speed,
    "speed_lo": lambda d, _: d.intervals["speed"][0],
    "speed_hi": lambda d, _: d.intervals["speed"][1],
    "noise": lambda d, _: d.noise,
    "sigma": lambda d, _: d.sigma,
    "sigma_lo": _sigma_bound(0),
    "sigma_hi": _sigma_bound(1),
    "memory": lambda d, _: d.memory,
    "memory_lo": lambda d, _: d.intervals["memory"][0],
    "memory_hi": lambda d, _: d.intervals["memory"][1],
    "truth_scale": lambda d, _: d.truth_scale,
    "truth_exponent": lambda d, _: d.truth_exponent,
    "best_window_raw": lambda d, _: d.best_window["raw"],
    "best_window_corrected": lambda d, _: d.best_window["corrected"],
    "ratio_raw": lambda d, _: d.ratio["raw"],
    "ratio_corrected": lambda d, _: d.ratio["corrected"],
    "identifiable": lambda d, _: float(d.identifiable),
}


def check_layout(layout: Sequence[str]) -> tuple[str, ...]:
    """``layout`` as a tuple, once every name in it is one of :data:`DIAGNOSIS_FIELDS`.

    Raises
    ------
    ValueError
        A name that is not a field, or a name given twice.

    Examples
    --------
    >>> check_layout(["speed", "noisy"])
    Traceback (most recent call last):
    ...
    ValueError: layout: expected one of 'speed', 'speed_lo', 'speed_hi', 'noise', \
'sigma', 'sigma_lo', 'sigma_hi', 'memory', 'memory_lo', 'memory_hi', 'truth_scale', \
'truth_exponent', 'best_window_raw', 'best_window_corrected', 'ratio_raw', 'ratio_corrected', \
'identifiable', got 'noisy'
    """
    for name in layout:
        if name not in DIAGNOSIS_FIELDS:
            raise ValueError(bad_choice("layout", tuple(DIAGNOSIS_FIELDS), name))
    if len(set(layout)) != len(layout):
        raise ValueError(f"layout: expected distinct names, got {list(layout)}")
    return tuple(layout)


def diagnosis_array(d: theory.Diagnosis, layout: Sequence[str], *,
                    tangent_dim: int | None = None) -> np.ndarray:
    """The values of ``d`` that ``layout`` names, in its order: a float64 array.

    Parameters
    ----------
    d : grassmann_ssr.theory.Diagnosis
        What :func:`grassmann_ssr.theory.diagnose` read from a stream.
    layout : sequence of str
        Names of :data:`DIAGNOSIS_FIELDS`.
    tangent_dim : int, optional
        ``r (n - r)``; needed by ``sigma_lo`` and ``sigma_hi`` only.

    Returns
    -------
    ndarray, shape (len(layout),)

    Raises
    ------
    ValueError
        A name of ``layout`` that is not a field; a sigma bound without ``tangent_dim``.
    """
    layout = check_layout(layout)
    return np.array([DIAGNOSIS_FIELDS[name](d, tangent_dim) for name in layout],
                    dtype=np.float64)


def diagnosis_values(array: np.ndarray, layout: Sequence[str]) -> dict[str, float]:
    """A stored diagnosis array read back: name -> value, by the ``layout`` that wrote it.

    Raises
    ------
    ValueError
        ``array`` does not hold one value per name of ``layout``.

    Examples
    --------
    >>> diagnosis_values(np.array([0.01, 1.0]), ("speed", "identifiable"))
    {'speed': 0.01, 'identifiable': 1.0}
    """
    layout = check_layout(layout)
    values = np.asarray(array).tolist()
    if len(values) != len(layout):
        raise ValueError(f"array: expected {len(layout)} values ({', '.join(layout)}), got "
                         f"{len(values)}")
    return dict(zip(layout, values, strict=True))
