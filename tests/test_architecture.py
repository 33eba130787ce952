"""The house's shape (docs/design.md): dependencies point one way, and the measurement model is
written once.

Read from the sources with ``ast`` (every import, at module level or inside a function), so the
checks see what a reader sees: a subpackage that imports another which imports it back is a cycle
whether the import is deferred or not.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "fglocal"
#: The modules that write out the range model d = (1 + k)|R l + T - x| + b (numpy, compiled).
MEASUREMENT_MODULES = {"core/measurement.py", "core/measurement_kernel.py"}
#: "(1 + k) * ..." / "(1.0 + scale)*": the range model's scale factor applied to a distance or a row
#: (not a power: the yaw search's lifted u = 1 / (1 + k)^2 is its own unknown).
SCALE_FACTOR = re.compile(r"\(1(\.0)? \+ (scale|k|[a-z_.]*scale)\) ?\*(?!\*)")


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _imports(path: Path, modules: dict[str, Path]) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
        found.update(name for name in names if name in modules)
    return found


def _subpackage(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 2 else module  # fglocal.localize is a layer of its own


def test_no_subpackage_imports_one_that_imports_it_back():
    modules = _modules()
    edges: dict[str, set[str]] = {}
    for module, path in modules.items():
        for target in _imports(path, modules):
            a, b = _subpackage(module), _subpackage(target)
            if a != b and a != "fglocal" and b != "fglocal":
                edges.setdefault(a, set()).add(b)
    cycles = sorted({tuple(sorted((a, b))) for a in edges for b in edges[a] if a in edges.get(b, ())})
    assert not cycles, f"subpackages that import each other: {cycles}"


def test_no_module_import_cycle():
    modules = _modules()
    graph = {m: _imports(p, modules) - {m} for m, p in modules.items()}
    graph = {m: {t for t in targets if not m.startswith(t + ".")} for m, targets in graph.items()}  # a package importing its own modules
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(module: str) -> list[str] | None:
        state[module] = 1
        stack.append(module)
        for target in sorted(graph[module]):
            if state.get(target) == 1:
                return stack[stack.index(target):] + [target]
            if target not in state and (cycle := visit(target)):
                return cycle
        stack.pop()
        state[module] = 2
        return None

    for module in sorted(graph):
        if module not in state:
            assert (cycle := visit(module)) is None, " -> ".join(cycle)


def test_the_range_model_is_written_only_in_the_measurement_modules():
    """Issue 20: the residual and its Jacobian rows in one numpy and one compiled module; everything
    else calls them (the gtsam factors included)."""
    elsewhere = []
    for path in PACKAGE.rglob("*.py"):
        name = path.relative_to(PACKAGE).as_posix()
        if name in MEASUREMENT_MODULES:
            continue
        for number, line in enumerate(path.read_text().splitlines(), 1):
            code = line.split("#", 1)[0]
            if SCALE_FACTOR.search(code) and not code.strip().startswith(('"', "'")):
                elsewhere.append(f"{name}:{number}: {line.strip()}")
    assert not elsewhere, "the range model written out outside fglocal/core/measurement*.py:\n" + "\n".join(elsewhere)
    assert SCALE_FACTOR.search((PACKAGE / "core/measurement_kernel.py").read_text())  # the pattern still finds the model where it is
