"""``python -m grassmann_ssr``: the ``grassmann-ssr`` command (see :mod:`grassmann_ssr.cli`)."""

import sys

from .cli import main

sys.exit(main())
