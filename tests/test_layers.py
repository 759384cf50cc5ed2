"""The layers point down: env <- sb3_hcmix <- tuning <- experiments (docs/DESIGN.md, issue 11).

Checked two ways: statically, every ``import`` statement of a layer (function-level and ``TYPE_CHECKING`` ones
included, so that no lazy import hides an upward one) names its own layer or a lower one, the module graph has no
circle and no package defines a module ``__getattr__``; and at run time, importing every module of a layer in a fresh
interpreter leaves no higher layer in ``sys.modules``.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: Lowest first: a layer may import the ones before it, never the ones after.
LAYERS = ("env", "sb3_hcmix", "tuning", "experiments")


def _modules() -> dict[str, Path]:
    out: dict[str, Path] = {}
    for layer in LAYERS:
        for path in sorted((REPO / layer).rglob("*.py")):
            parts = path.relative_to(REPO).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


MODULES = _modules()


def _own_module(name: str) -> str | None:
    """The module of ours that ``name`` is or lies in (None: a third-party or standard module)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, module of ours) of every import statement in the file, wherever it stands."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, m) for a in node.names if (m := _own_module(a.name))]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            base = _own_module(node.module)
            for alias in node.names:  # ``from pkg import submodule`` depends on the submodule only
                sub = f"{node.module}.{alias.name}"
                target = sub if sub in MODULES else base
                if target:
                    out.append((node.lineno, target))
    return out


def _layer(module: str) -> int:
    return LAYERS.index(module.split(".")[0])


def test_no_import_points_up() -> None:
    upward = [f"{MODULES[m].relative_to(REPO)}:{line} imports {target}"
              for m in MODULES for line, target in _imports(MODULES[m]) if _layer(target) > _layer(m)]
    assert not upward, "imports from a lower layer into a higher one:\n" + "\n".join(upward)


def test_no_import_circles() -> None:
    graph = {m: {t for _line, t in _imports(p) if t != m} for m, p in MODULES.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    assert not circles, f"modules that import each other: {circles}"


def test_no_lazy_module_getattr() -> None:
    """A module-level ``__getattr__`` is how an upward import hides (it ran in tuning/__init__.py)."""
    found = [str(p.relative_to(REPO)) for p in MODULES.values()
             if any(isinstance(n, ast.FunctionDef) and n.name == "__getattr__" for n in ast.parse(p.read_text()).body)]
    assert not found, f"module-level __getattr__ in {found}"


#: Run in a fresh interpreter: import every given module, then list the layers in sys.modules. A module whose
#: optional package is missing (optuna, ray, ...) is reported, not counted.
_PROBE = """
import importlib, json, sys
skipped = {}
for name in sys.argv[1:]:
    try:
        importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if (exc.name or "").split(".")[0] in %r:
            raise
        skipped[name] = exc.name
print(json.dumps({"loaded": sorted({m.split(".")[0] for m in sys.modules}), "skipped": skipped}))
"""


@pytest.mark.parametrize("layer", LAYERS[:-1])
def test_importing_a_layer_loads_no_higher_layer(layer: str) -> None:
    names = [m for m in MODULES if m.split(".")[0] == layer and not m.endswith("__main__")]
    res = subprocess.run([sys.executable, "-c", _PROBE % (LAYERS,), *names], cwd=REPO, capture_output=True,
                         text=True, timeout=300, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert res.returncode == 0, res.stderr[-3000:]
    report = json.loads(res.stdout.strip().splitlines()[-1])
    higher = set(LAYERS[LAYERS.index(layer) + 1:]) & set(report["loaded"])
    assert not higher, f"importing {layer}'s modules loaded {sorted(higher)}"
    assert len(report["skipped"]) < len(names), report  # most modules really were imported


def _layer_imports(layer: str, forbidden: str) -> list[str]:
    return sorted(f"{MODULES[m].relative_to(REPO)}:{line} imports {target}"
                  for m in MODULES if m.split(".")[0] == layer
                  for line, target in _imports(MODULES[m]) if target.split(".")[0] == forbidden)


def test_the_plugin_imports_no_aebs_code() -> None:
    """``sb3_hcmix`` is the plugin: no module of it imports ``env`` (statically, lazy imports included)."""
    found = _layer_imports("sb3_hcmix", "env")
    assert not found, "plugin modules importing the AeBS package env:\n" + "\n".join(found)


def test_the_tuner_is_generic() -> None:
    """``tuning`` tunes any SB3 / sb3_hcmix model: no module of it imports ``env`` (the AeBS studies are the
    application's, ``experiments.study``)."""
    found = _layer_imports("tuning", "env")
    assert not found, "tuning modules importing the AeBS package env:\n" + "\n".join(found)
