"""The public API: every public module resolves from the package, every name of its
``__all__`` from the module, and the API reference lists exactly those (in the spirit of
scipy's ``test_public_api.py``)."""

from __future__ import annotations

import importlib
import inspect
import re
from pathlib import Path

import pytest

import grassmann_ssr

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "grassmann_ssr"
#: Public modules that ``import grassmann_ssr`` does not import, and why.
ON_DEMAND = {
    "torch_backend": "needs torch, an optional dependency",
    "jax_backend": "needs jax, an optional dependency",
    "cli": "the command line, imported by the console script and python -m grassmann_ssr",
}
PUBLIC = sorted(p.stem for p in PACKAGE.glob("*.py") if not p.stem.startswith("_"))


def test_every_public_module_is_the_packages_or_imported_on_demand() -> None:
    eager = sorted(m for m in PUBLIC if m not in ON_DEMAND)
    assert sorted(n for n in grassmann_ssr.__all__ if n != "__version__") == eager
    for name in eager:
        assert getattr(grassmann_ssr, name) is importlib.import_module(f"grassmann_ssr.{name}")
        assert name in grassmann_ssr.__doc__, f"the package's docstring does not name {name}"
    for name in ON_DEMAND:
        assert name in PUBLIC and name in grassmann_ssr.__doc__


@pytest.mark.parametrize("name", PUBLIC)
def test_every_name_in_all_resolves_and_is_documented(name: str) -> None:
    module = importlib.import_module(f"grassmann_ssr.{name}")
    assert hasattr(module, "__all__"), f"grassmann_ssr.{name} has no __all__"
    assert len(set(module.__all__)) == len(module.__all__), "a name listed twice"
    for attr in module.__all__:
        assert hasattr(module, attr), f"grassmann_ssr.{name}.__all__ lists {attr!r}, not defined"
        obj = getattr(module, attr)
        if inspect.isfunction(obj) or inspect.isclass(obj):
            assert inspect.getdoc(obj), f"grassmann_ssr.{name}.{attr} has no docstring"
    # Every public function and class defined in the module is in __all__ (a name that is
    # not is private and should start with an underscore).
    defined = [a for a, obj in vars(module).items()
               if (inspect.isfunction(obj) or inspect.isclass(obj)) and not a.startswith("_")
               and getattr(obj, "__module__", None) == module.__name__]
    missing = sorted(set(defined) - set(module.__all__))
    assert not missing, f"grassmann_ssr.{name} defines {missing} outside its __all__"


def test_the_api_reference_is_every_public_module_by_its_all() -> None:
    listed = re.findall(r"^\s+(grassmann_ssr\.\w+)\s*$",
                        (ROOT / "docs" / "api" / "index.md").read_text(encoding="utf-8"), re.M)
    assert sorted(listed) == [f"grassmann_ssr.{m}" for m in PUBLIC]
    conf = (ROOT / "docs" / "conf.py").read_text(encoding="utf-8")
    # A module page lists what its __all__ lists, and nothing it imports.
    assert re.search(r"^autosummary_ignore_module_all = False$", conf, re.M)
    assert re.search(r"^autosummary_imported_members = False$", conf, re.M)
