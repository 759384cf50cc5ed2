"""The Python examples of the README and of the user pages in docs/ run as written, with only their step counts
shortened. docs/TUNING.md's example is not run here: it runs a 16-trial study (its API is tests/test_tuning.py's)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = ("README.md", "docs/ENV.md", "docs/PLUGIN.md", "docs/MODEL.md")
#: Steps each ``.learn(N)`` of an example runs here: past the default warm-up (1,000), so a few updates run too.
SHORT_STEPS = 1_100


def python_blocks(page: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", (ROOT / page).read_text(), flags=re.DOTALL)


def shortened(code: str) -> str:
    """``code`` with the first argument of every ``.learn(...)`` replaced by :data:`SHORT_STEPS`."""
    return re.sub(r"\.learn\(\s*[\d_]+", f".learn({SHORT_STEPS}", code)


EXAMPLES = [(page, i) for page in PAGES for i in range(len(python_blocks(page)))]


def test_the_pages_have_the_examples_this_test_runs() -> None:
    assert {page for page, _ in EXAMPLES} == set(PAGES)
    readme = python_blocks("README.md")
    assert len(readme) >= 2 and all(".learn(" in b for b in readme)
    assert all(f".learn({SHORT_STEPS}" in shortened(b) for b in readme)


@pytest.mark.parametrize("page, index", EXAMPLES)
def test_an_example_runs(page: str, index: int, tmp_path, monkeypatch) -> None:
    code = python_blocks(page)[index]
    if "mpe2" in code:
        pytest.importorskip("mpe2", reason="mpe2 is a test extra (Python >= 3.11)")
    monkeypatch.chdir(tmp_path)  # the examples save files into the working directory
    namespace: dict = {"__name__": "__example__"}
    exec(compile(shortened(code), f"{page} block {index + 1}", "exec"), namespace)  # noqa: S102
    if ".learn(" in code:
        assert namespace["model"].num_timesteps >= SHORT_STEPS
