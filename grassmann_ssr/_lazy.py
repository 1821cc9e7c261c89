"""SciPy submodules imported on first use.

``scipy.signal`` and ``scipy.special`` are most of the package's import time
(about 0.6 s and 0.2 s of 1.0 s on a 2-core machine), paid by every command
line and every worker, while only a few laws call them (the filters' responses,
the variogram's convolutions, one chi-square tail).
"""

from __future__ import annotations

import functools
import importlib
from types import ModuleType

__all__ = ["scipy_signal", "scipy_special"]


@functools.cache
def scipy_signal() -> ModuleType:
    """:mod:`scipy.signal`, imported at the first call."""
    return importlib.import_module("scipy.signal")


@functools.cache
def scipy_special() -> ModuleType:
    """:mod:`scipy.special`, imported at the first call."""
    return importlib.import_module("scipy.special")
