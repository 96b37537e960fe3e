"""The package's shape in numbers: the import graph, function lengths, parameter counts and where
the internal imports sit. Read from the source with ``ast`` (the graph is
``tests/test_architecture.py``'s).

    .venv/bin/python scripts/house.py [--json] [--root CHECKOUT]

``--root`` measures another checkout of the repository (an older commit's worktree, say).
"""

from __future__ import annotations

import ast
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if "--root" in sys.argv:
    ROOT = Path(sys.argv[sys.argv.index("--root") + 1]).resolve()
sys.path.insert(0, str(ROOT / "tests"))

from test_architecture import find_cycle, graph, modules, wing  # noqa: E402


def _functions(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield node


def _parameters(fn: ast.FunctionDef) -> int:
    a = fn.args
    names = [*a.posonlyargs, *a.args, *a.kwonlyargs]
    names = [n for n in names if n.arg not in ("self", "cls")]
    return len(names) + (a.vararg is not None) + (a.kwarg is not None)


def _is_command(fn: ast.FunctionDef) -> bool:
    """A typer command or callback: its parameters are its options (``typer.Option`` or
    ``typer.Argument`` in a default or an annotation, or an alias of one such annotation)."""
    a = fn.args
    parts = [*a.defaults, *a.kw_defaults, *(x.annotation for x in [*a.args, *a.kwonlyargs])]
    text = " ".join(ast.unparse(p) for p in parts if p is not None)
    return "typer." in text or "Option" in text


def _internal_imports(tree: ast.Module) -> tuple[int, int]:
    """(at module level, inside a function) imports of serlfd_cli."""

    def internal(node: ast.AST) -> bool:
        if isinstance(node, ast.ImportFrom):
            return node.level > 0 or (node.module or "").startswith("serlfd_cli")
        if isinstance(node, ast.Import):
            return any(a.name.startswith("serlfd_cli") for a in node.names)
        return False

    inner = {id(n) for fn in _functions(tree) for n in ast.walk(fn) if internal(n)}
    every = [n for n in ast.walk(tree) if internal(n)]
    return len(every) - len(inner), len(inner)


def measure() -> dict:
    edges = graph()
    wing_edges = {
        (wing(a), wing(b)) for a, targets in edges.items() for b in targets if wing(a) != wing(b)
    }
    lengths, params = [], []
    top = inside = 0
    for path in modules().values():
        tree = ast.parse(path.read_text(), str(path))
        t, i = _internal_imports(tree)
        top, inside = top + t, inside + i
        rel = path.relative_to(ROOT)
        for fn in _functions(tree):
            lengths.append((fn.end_lineno - fn.lineno + 1, f"{rel}:{fn.lineno} {fn.name}"))
            if not _is_command(fn):
                params.append((_parameters(fn), f"{rel}:{fn.lineno} {fn.name}"))
    lengths.sort(reverse=True)
    params.sort(reverse=True)
    return {
        "modules": len(edges),
        "wings": len({wing(m) for m in edges}),
        "module_edges": sum(len(t) for t in edges.values()),
        "wing_edges": len(wing_edges),
        "cycles": 0 if find_cycle(edges) is None else 1,
        "functions": len(lengths),
        "over_50_lines": sum(n > 50 for n, _ in lengths),
        "over_80_lines": sum(n > 80 for n, _ in lengths),
        "over_100_lines": sum(n > 100 for n, _ in lengths),
        "longest": [f"{n} {where}" for n, where in lengths[:10]],
        "over_8_parameters": [f"{n} {where}" for n, where in params if n > 8],
        "internal_imports_top": top,
        "internal_imports_in_functions": inside,
    }


def main() -> None:
    data = measure()
    if "--json" in sys.argv:
        print(json.dumps(data, indent=1))
        return
    for key, value in data.items():
        if isinstance(value, list):
            print(f"{key} ({len(value)}):")
            for line in value:
                print(f"  {line}")
        else:
            print(f"{key}: {value}")


if __name__ == "__main__":
    main()
