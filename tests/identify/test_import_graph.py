"""The identification's modules import one another without a cycle: every import at module
level counts, those under ``if TYPE_CHECKING:`` too (a cycle there is still one module that
cannot be read without the other)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[2] / "multical" / "identify"


def module_level_imports(path: Path) -> set[str]:
    """Modules of ``multical.identify`` that ``path`` imports outside functions."""
    found: set[str] = set()

    def visit(nodes: list[ast.stmt]) -> None:
        for node in nodes:
            if isinstance(node, ast.ImportFrom) and node.module:
                if node.module == "multical.identify":
                    found.update(f"multical.identify.{a.name}" for a in node.names)
                elif node.module.startswith("multical.identify."):
                    found.add(node.module)
            elif isinstance(node, ast.Import):
                found.update(a.name for a in node.names if a.name.startswith("multical.identify."))
            elif isinstance(node, ast.If | ast.Try):
                visit(node.body)
                visit(node.orelse)

    visit(ast.parse(path.read_text()).body)
    return found


def test_no_module_of_identify_imports_itself_through_another():
    graph = {
        f"multical.identify.{p.stem}": module_level_imports(p)
        for p in PACKAGE.glob("*.py")
        if p.stem != "__init__"
    }
    cycles = []

    def walk(module: str, path: list[str]) -> None:
        for nxt in sorted(graph.get(module, ())):
            if nxt == path[0]:
                cycles.append([*path, nxt])
            elif nxt not in path:
                walk(nxt, [*path, nxt])

    for module in graph:
        walk(module, [module])
    assert cycles == []
