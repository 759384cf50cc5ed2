"""The README's Python examples run as written, with only their step counts shortened."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
#: Steps each ``.learn(N)`` of an example runs here: past the default warm-up (1,000), so a few updates run too.
SHORT_STEPS = 1_100


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.DOTALL)


def shortened(code: str) -> str:
    """``code`` with the first argument of every ``.learn(...)`` replaced by :data:`SHORT_STEPS`."""
    return re.sub(r"\.learn\(\s*[\d_]+", f".learn({SHORT_STEPS}", code)


def test_the_readme_has_the_examples_this_test_runs() -> None:
    blocks = python_blocks()
    assert len(blocks) >= 2 and all(".learn(" in b for b in blocks)
    assert all(f".learn({SHORT_STEPS}" in shortened(b) for b in blocks)


@pytest.mark.parametrize("index", range(len(python_blocks())))
def test_a_readme_python_block_runs(index: int, tmp_path, monkeypatch) -> None:
    code = python_blocks()[index]
    if "mpe2" in code:
        pytest.importorskip("mpe2", reason="mpe2 is a test extra (Python >= 3.11)")
    monkeypatch.chdir(tmp_path)  # the examples save files into the working directory
    namespace: dict = {"__name__": "__readme__"}
    exec(compile(shortened(code), f"README.md block {index + 1}", "exec"), namespace)  # noqa: S102
    assert namespace["model"].num_timesteps >= SHORT_STEPS
