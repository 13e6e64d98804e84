"""The planner's layers (docs/architecture.md): each subpackage imports only the layers below it,
nothing in ``planner/`` imports web, viser or database code, and no planner module takes part in an
import cycle.  Function-level imports count; imports only for type checking do not."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import planner

PLANNER = Path(__file__).resolve().parents[2] / "planner"

# the rank of each part of planner/: a module may import its own part and parts of a lower rank
RANK = {
    "errors": 0, "options": 0, "result": 0,
    "model": 1,
    "native": 2, "codegen": 2,
    "formulation": 3,
    "search": 4, "solvers": 4,
    "runtime": 5,
    "studies": 6,
    "choices": 7,
    "io": 7,
    "cli": 8,
}
WEB = {"app", "fastapi", "starlette", "uvicorn", "viser", "sqlalchemy", "alembic", "httpx"}


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PLANNER.rglob("*.py")):
        parts = ("planner", *path.relative_to(PLANNER).with_suffix("").parts)
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    """The ids of the import nodes inside ``if TYPE_CHECKING:`` blocks."""
    out: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            out |= {id(n) for child in node.body for n in ast.walk(child)}
    return out


def _imports(path: Path) -> list[str]:
    """Every module ``path`` imports at run time (top level and inside functions); a name of
    ``planner/__init__`` (``from planner import plan``) counts as the module it is loaded from."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    typing_only = _type_checking_nodes(tree)
    out: list[str] = []
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module == "planner":
            out += [planner._WHERE.get(a.name, f"planner.{a.name}") for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            out += [node.module] + [f"{node.module}.{a.name}" for a in node.names]
    return out


def _part(module: str) -> str:
    """The part of planner/ a module belongs to (``planner.search._beam`` -> ``search``)."""
    return module.split(".")[1]


MODULES = _modules()


@pytest.mark.parametrize("name", sorted(m for m in MODULES if m != "planner"))
def test_a_module_imports_only_its_own_part_and_the_layers_below(name: str) -> None:
    part = _part(name)
    wrong = sorted({m for m in _imports(MODULES[name]) if m.startswith("planner.") and _part(m) != part
                    and RANK[_part(m)] >= RANK[part]})
    assert not wrong, f"{name} (rank {RANK[part]}) imports {wrong}"


def test_every_part_of_the_planner_has_a_rank() -> None:
    assert {_part(m) for m in MODULES if m != "planner"} == set(RANK)


def test_nothing_in_the_planner_imports_web_viser_or_database_code() -> None:
    wrong = {name: sorted({m for m in _imports(path) if m.split(".")[0] in WEB}) for name, path in MODULES.items()}
    assert not {k: v for k, v in wrong.items() if v}


def test_no_planner_module_is_part_of_an_import_cycle() -> None:
    graph = {name: {_resolve(m) for m in _imports(path)} - {None, name} for name, path in MODULES.items()
             if name != "planner"}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(v: str) -> None:
        state[v] = 1
        stack.append(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            assert state.get(w) != 1, "import cycle: " + " -> ".join(stack[stack.index(w):] + [w])
            if w not in state:
                visit(w)
        stack.pop()
        state[v] = 2

    for v in sorted(graph):
        if v not in state:
            visit(v)


def _resolve(imported: str) -> str | None:
    """The planner module an import names (its longest known prefix), None outside the planner."""
    parts = imported.split(".")
    while parts:
        if ".".join(parts) in MODULES and ".".join(parts) != "planner":
            return ".".join(parts)
        parts.pop()
    return None
