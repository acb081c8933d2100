"""The package's import structure: no arrow runs up the declared layers, and no two
subpackages import each other (docs/architecture.md)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import phalanx

ROOT = Path(phalanx.__file__).parent

LAYERS: list[tuple[str, ...]] = [
    ("phalanx.types", "phalanx.errors", "phalanx.version", "phalanx._meta", "phalanx._lazy",
     "phalanx.core.config", "phalanx.core.validation", "phalanx.io.text"),
    ("phalanx.core", "phalanx.events", "phalanx.models", "phalanx.estimator_specs",
     "phalanx.io.dem"),
    ("phalanx.scenario.model", "phalanx.scenario.plan", "phalanx.scenarios",
     "phalanx.estimators.base", "phalanx.estimators.state"),
    ("phalanx.scenario", "phalanx.estimators", "phalanx.metrics", "phalanx.simulation",
     "phalanx.datasets"),
    ("phalanx.io", "phalanx.plots"),
    ("phalanx.experiments", "phalanx.studies", "phalanx.plan"),
    ("phalanx.commands", "phalanx.cli", "phalanx.web", "phalanx.__main__", "phalanx"),
]
"""Bottom to top; a module may import only modules of its own layer or below. A module
belongs to the layer of its longest listed prefix: a subpackage may straddle two layers
(``scenario``: the configs at 2, the file loader, which checks estimator options, at 3;
``estimators``: the interface and the shared state at 2, the estimators at 3). The planner
sits beside the studies: it draws its candidate placements and drives from the study
generators."""


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _layer(module: str) -> int:
    best, rank = -1, -1
    for i, names in enumerate(LAYERS):
        for name in names:
            if (module == name or module.startswith(name + ".")) and len(name) > best:
                best, rank = len(name), i
    return rank


def _imports(path: Path, module: str) -> list[tuple[int, str]]:
    """Every phalanx module ``path`` imports (top level, in functions, type-only alike)."""
    tree = ast.parse(path.read_text(), str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.append((node.lineno, target))
    return [(line, t) for line, t in found if t == "phalanx" or t.startswith("phalanx.")]


def _all_modules() -> list[tuple[Path, str]]:
    return [(p, _module_name(p)) for p in sorted(ROOT.rglob("*.py"))]


def _subpackage(module: str) -> str:
    """The cycle-test node of a module: its subpackage and layer (``scenario@2``)."""
    parts = module.split(".")
    return f"{'.'.join(parts[:2])}@{_layer(module)}"


def test_every_module_has_a_layer():
    """A new subpackage must be placed in the layer order."""
    missing = [m for _, m in _all_modules() if _layer(m) < 0]
    assert not missing, f"declare these in LAYERS (tests/test_layers.py): {missing}"


def test_no_import_runs_up_the_layers():
    """Each import goes to the module's own layer or below."""
    bad = []
    for path, module in _all_modules():
        own = _layer(module)
        for line, target in _imports(path, module):
            if _layer(target) > own:
                bad.append(f"{path.relative_to(ROOT.parent)}:{line}: {module} "
                           f"(layer {own}) imports {target} (layer {_layer(target)})")
    assert not bad, "\n".join(bad)


def test_no_cycles_between_subpackages():
    """The graph of imports between subpackages (``phalanx.x``, split by layer) has no
    cycle."""
    edges: dict[str, set[str]] = {}
    for path, module in _all_modules():
        src = _subpackage(module)
        for _, target in _imports(path, module):
            dst = _subpackage(target)
            if dst != src and not {src, dst} & {f"phalanx@{len(LAYERS) - 1}"}:
                edges.setdefault(src, set()).add(dst)
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == 1:
                cycle = stack[stack.index(nxt):] + [nxt]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(edges):
        if node not in state:
            visit(node)


def test_the_checker_sees_an_upward_import(tmp_path):
    """The parser finds imports in functions and relative imports (the test has teeth)."""
    src = tmp_path / "phalanx" / "models" / "bad.py"
    src.parent.mkdir(parents=True)
    src.write_text("def f():\n    from phalanx.simulation.run import simulate\n"
                   "from ..experiments import study\n")
    found = [t for _, t in _imports(src, "phalanx.models.bad")]
    assert found == ["phalanx.simulation.run", "phalanx.experiments"] or sorted(found) == sorted(
        ["phalanx.simulation.run", "phalanx.experiments"])
    assert max(_layer(t) for t in found) > _layer("phalanx.models.bad")
