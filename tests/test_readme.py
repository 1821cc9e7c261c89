"""The README's tour runs as written (doctest), so the first thing a user copies works."""

from __future__ import annotations

import doctest
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_examples_run() -> None:
    result = doctest.testfile(
        str(README), module_relative=False, optionflags=doctest.NORMALIZE_WHITESPACE
    )
    assert result.attempted > 0, "README.md has no runnable examples"
    assert result.failed == 0, f"{result.failed} README example(s) failed"


def test_readme_has_the_two_commands() -> None:
    text = README.read_text(encoding="utf-8")
    assert "experiments/drift_sweep.py" in text
    assert "python -m pytest" in text


def test_the_readme_test_command_installs_what_ci_installs() -> None:
    # CI runs the README's test command after installing the same extras (and the site's).
    import re

    text = README.read_text(encoding="utf-8")
    readme = re.search(r'pip install -e "\.\[([\w,]+)\]"[^\n]*python -m pytest', text)
    ci = re.search(r'pip install --quiet -e "\.\[([\w,]+)\]"',
                   (README.parent / ".ci" / "run").read_text(encoding="utf-8"))
    assert readme and ci, "the install line of the README's test command or of .ci/run"
    assert set(readme[1].split(",")) == set(ci[1].split(",")) - {"docs"}, (readme[1], ci[1])
