"""The packages' imports point down one stack, with no cycles (issue 11).

The stack, bottom first: ``solver`` (math and the shared basics); ``planner`` and
``tracking`` (each on ``solver`` only); ``drivers`` (on ``planner``);
``sim_backend`` (on ``drivers``); ``service`` (on everything). Read from the
source with :mod:`ast`, function-level imports included (a lazy import is still a
dependency), ``if TYPE_CHECKING:`` blocks excluded.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LAYER = {"solver": 0, "planner": 1, "tracking": 1, "drivers": 2, "sim_backend": 3, "service": 4}
ALLOWED = {
    "solver": set(),
    "planner": {"solver"},
    "tracking": {"solver"},
    "drivers": {"solver", "planner"},
    "sim_backend": {"solver", "planner", "drivers", "tracking"},
    "service": {"solver", "planner", "tracking", "drivers", "sim_backend"},
}


def _modules() -> dict[str, Path]:
    found = {}
    for package in LAYER:
        for path in (REPO / package).rglob("*.py"):
            parts = path.relative_to(REPO).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            found[name] = path
    return found


def _owner(name: str, modules: dict[str, Path]) -> str | None:
    """The project module ``name`` resolves to (a name inside a module: that module)."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def _imported(module: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """Project modules ``module`` imports (``from pkg import submodule`` counts as the
    submodule, not the package's ``__init__``)."""
    is_package = path.name == "__init__.py"
    out: set[str] = set()

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and getattr(child.test, "id", None) == "TYPE_CHECKING":
                continue
            targets: list[str] = []
            if isinstance(child, ast.Import):
                targets = [alias.name for alias in child.names]
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = module.split(".")[: (None if is_package else -1)]
                    base = base[: len(base) - child.level + 1]
                    source = ".".join([*base, *([child.module] if child.module else [])])
                else:
                    source = child.module or ""
                names = [f"{source}.{alias.name}" for alias in child.names]
                targets = [n for n in names if n in modules]
                if len(targets) < len(names):
                    targets.append(source)
            for target in targets:
                owner = _owner(target, modules)
                if owner is not None and owner != module:
                    out.add(owner)
            visit(child)

    visit(ast.parse(path.read_text()))
    return out


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imported(name, path, modules) for name, path in modules.items()}


def test_every_import_points_down_the_stack() -> None:
    wrong = sorted(
        (module, target)
        for module, targets in _graph().items()
        for target in targets
        if target.split(".")[0] != module.split(".")[0]
        and target.split(".")[0] not in ALLOWED[module.split(".")[0]]
    )
    assert wrong == []


def test_no_module_imports_round_in_a_cycle() -> None:
    graph = _graph()
    state: dict[str, int] = defaultdict(int)  # 0 new, 1 on the path, 2 done
    cycles: list[list[str]] = []

    def walk(module: str, path: list[str]) -> None:
        state[module] = 1
        for target in sorted(graph.get(module, ())):
            if state[target] == 1:
                cycles.append([*path[path.index(target) :], target])
            elif state[target] == 0:
                walk(target, [*path, target])
        state[module] = 2

    for module in sorted(graph):
        if state[module] == 0:
            walk(module, [module])
    assert cycles == []


def test_the_checker_sees_imports() -> None:
    """The graph is not empty by accident: known edges are found."""
    graph = _graph()
    assert "solver.documents.observations" in graph["tracking.build"]
    assert "service.registry" in graph["service.calibration"]
