"""The package's layers (docs/model.md, "The layers"): imports flow one way, there are no import
circles, and only the modules that simulate import Taichi."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "taichi_swarm"
# What each layer may import from the package, besides itself.
ALLOWED = {
    "data": set(),  # the study's data files
    "_startup": set(),  # the command line's signals while it imports
    "config": set(),
    "vector_width": {"config"},  # the width LLVM vectorises at (below backend: init sets it)
    "backend": {"config", "vector_width"},
    "sim": {"config", "backend", "vector_width", "data"},
    "envs": {"config", "backend", "sim", "data"},
    "study": {"config", "backend", "sim", "data"},
    "analysis": {"config", "backend", "sim", "study", "data"},
    "bench": {"config", "backend", "sim", "study", "envs", "data"},
    "cli": {"config", "backend", "sim", "study", "analysis", "bench", "envs", "data", "_startup"},
    "__init__": {"config", "backend", "sim", "envs", "_startup"},
}


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path, top_level_only: bool) -> set[str]:
    """Package modules that `path` imports (relative imports resolved)."""
    tree = ast.parse(path.read_text())
    package = (
        module_name(path) if path.name == "__init__.py" else module_name(path).rsplit(".", 1)[0]
    )
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    out = set()
    for node in nodes:
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.startswith("taichi_swarm"):
                for alias in node.names:  # `from . import x` may name a module
                    sub = f"{mod}.{alias.name}"
                    out.add(
                        sub
                        if (PACKAGE.parent / (sub.replace(".", "/") + ".py")).exists()
                        or (PACKAGE.parent / sub.replace(".", "/")).is_dir()
                        else mod
                    )
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("taichi_swarm")}
    return out


def layer(module: str) -> str:
    parts = module.split(".")
    return "__init__" if len(parts) == 1 else parts[1]


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_only_flow_downwards(module):
    own = layer(module)
    found = imports(MODULES[module], top_level_only=False) - {"taichi_swarm"}
    wrong = {m for m in found if layer(m) != own and layer(m) not in ALLOWED[own]}
    assert not wrong, f"{module} ({own}) imports {sorted(wrong)}"


def test_no_import_circles():
    graph = {m: {i for i in imports(p, top_level_only=True) if i in MODULES and i != m}
             for m, p in MODULES.items()}  # fmt: skip
    state: dict[str, int] = {}

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for n in graph[m]:
            if state.get(n) == 1:
                pytest.fail("import circle: " + " -> ".join(stack[stack.index(n) :] + [m, n]))
            if n not in state:
                visit(n, stack + [m])
        state[m] = 2

    for m in graph:
        if m not in state:
            visit(m, [])


def test_the_layers_exist():
    assert {layer(m) for m in MODULES} == set(ALLOWED)
    assert len(MODULES) > 30  # the walker saw the package


@pytest.mark.parametrize("argv", [["--help"], ["evolve", "--runs", "0"], ["crossval", "/nowhere"],
                                  ["report", "/nowhere"], ["bench", "--swarms", "0"],
                                  ["evolve", "--cluster", "local:x"]])  # fmt: skip
def test_checks_and_help_do_not_import_taichi(argv):
    code = (
        "import sys\nfrom taichi_swarm import cli\n"
        f"try:\n    rc = cli.main({argv!r})\nexcept SystemExit as e:\n    rc = e.code\n"
        "print('TAICHI' if 'taichi' in sys.modules else 'NO-TAICHI', rc)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert "NO-TAICHI" in proc.stdout, (proc.stdout, proc.stderr)
    assert "[Taichi]" not in proc.stdout + proc.stderr
