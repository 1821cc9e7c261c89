"""``python -m grassmann_ssr``: the ``grassmann-ssr`` command (see :mod:`grassmann_ssr.cli`)."""

import sys

from .cli import main

if __name__ == "__main__":  # not when a tool imports the module (pytest's doctest collection)
    sys.exit(main())
