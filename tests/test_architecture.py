"""The package's import graph, read from its source: no cycle, and each wing imports only what
docs/ARCHITECTURE.md ("What each wing may import") says it may.

The graph is built with ``ast`` from every ``serlfd_cli/**/*.py``: module-level and
function-level imports alike (``import a.b``, ``from a import b``, relative imports), and the
``"serlfd_cli.module:attribute"`` strings the registries resolve on use (a domain's env, an agent's
class, a lazy re-export), which tie one module to another as surely as an import does.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "serlfd_cli"
ARCHITECTURE = ROOT / "docs" / "ARCHITECTURE.md"
# a module named in a string: "serlfd_cli.envs.robot_env:RobotEnv", "serlfd_cli.agents.td3"
SPEC = re.compile(r"serlfd_cli(?:\.\w+)+(?::\w+)?")
ROOT_MODULES_MAX = 6  # at the package root, besides __init__.py
ANY = "anything"

# wing -> what it may import besides itself: a wing, a root module, or one module (its name below
# serlfd_cli). A wing is a package of serlfd_cli (demos.views counts as one of its own); each root
# module is its own, and "serlfd_cli" is the package's __init__.
ALLOWED: dict[str, set[str] | str] = {
    # the package's __init__: its version, the numerics mode (first), the envs' registration
    "serlfd_cli": {"envs", "system"},
    "errors": set(),
    "system": {"errors"},
    "seeding": {"errors"},
    "envs": {"errors", "system"},
    "agents": {"envs", "errors"},
    "variants": {"agents", "errors"},
    "explain": {"variants", "errors"},
    "completion": {"agents", "envs", "variants"},
    # the recipe is every part's config: the replay's is the one module of the algorithm it reads
    "recipes": {"agents", "envs", "errors", "explain", "algorithm.replay"},
    "tracking": {"serlfd_cli", "envs", "errors", "system"},
    "demos": {"serlfd_cli", "demos.views", "envs", "errors", "tracking.rerun"},
    "demos.views": {"demos", "envs", "errors", "tracking.rerun"},
    "algorithm": {
        "agents",
        "demos",
        "envs",
        "errors",
        "explain",
        "recipes",
        "seeding",
        "system",
        "variants",
    },
    "grid": {
        "agents",
        "algorithm",
        "demos",
        "envs",
        "errors",
        "explain",
        "recipes",
        "seeding",
        "system",
        "tracking",
        "variants",
    },
    # the results table's IQM and interval are the studies' per-arm statistics
    "plots": {"agents", "envs", "errors", "tracking", "variants", "studies.stats"},
    "studies": {
        "agents",
        "envs",
        "errors",
        "grid",
        "plots",
        "recipes",
        "system",
        "tracking",
        "variants",
    },
    "bench": ANY,
    "cli": ANY,
}
# The ties issue 25 named, spelled out (ALLOWED grants none of them).
FORBIDDEN = {
    "algorithm": {"tracking", "plots", "grid", "demos.views"},
    "envs": {"demos", "demos.views", "tracking", "plots"},
}


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@cache
def modules() -> dict[str, Path]:
    return {module_name(path): path for path in sorted(PACKAGE.rglob("*.py"))}


def _resolve(name: str) -> str | None:
    """The module a dotted name lives in (``serlfd_cli.envs.DOMAINS`` -> ``serlfd_cli.envs``)."""
    while name and name not in modules():
        name = name.rpartition(".")[0]
    return name or None


def imports_of(name: str) -> dict[str, int]:
    """The modules of serlfd_cli that ``name`` imports or names, each with its first line."""
    path = modules()[name]
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: dict[str, int] = {}

    def add(target: str, line: int) -> None:
        resolved = _resolve(target)
        if resolved is not None and resolved != name:
            found.setdefault(resolved, line)

    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "serlfd_cli":
                    add(alias.name, node.lineno)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            if source.split(".")[0] != "serlfd_cli":
                continue
            for alias in node.names:  # `from a import b`: b may be a module of a
                full = f"{source}.{alias.name}"
                add(full if full in modules() else source, node.lineno)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            if SPEC.fullmatch(node.value):
                add(node.value.partition(":")[0], node.lineno)
    return found


@cache
def graph() -> dict[str, dict[str, int]]:
    return {name: imports_of(name) for name in modules()}


def find_cycle(edges: dict[str, dict[str, int]]) -> list[str] | None:
    """One cycle of the graph (``[a, b, ..., a]``), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for target in sorted(edges.get(node, {})):
            if state.get(target) == 1:
                return path[path.index(target) :] + [target]
            if target not in state:
                cycle = visit(target)
                if cycle:
                    return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(edges):
        if node not in state:
            cycle = visit(node)
            if cycle:
                return cycle
    return None


def wing(module: str) -> str:
    parts = module.split(".")[1:]
    if not parts:
        return "serlfd_cli"
    if parts[:2] == ["demos", "views"]:
        return "demos.views"
    return parts[0]


def granted_wing(name: str) -> str:
    """The wing of a name in ALLOWED (a wing, a root module or a module below serlfd_cli)."""
    return name if name == "serlfd_cli" else wing(f"serlfd_cli.{name}")


def may_import(a: str, b: str) -> bool:
    allowed = ALLOWED[wing(a)]
    if allowed == ANY or wing(b) == wing(a):
        return True
    return wing(b) in allowed or b.removeprefix("serlfd_cli.") in allowed


def _where(a: str, b: str) -> str:
    path = modules()[a].relative_to(ROOT)
    return f"{path}:{graph()[a][b]} ({a} -> {b})"


def test_the_graph_sees_module_level_function_level_and_string_imports():
    edges = graph()
    assert "serlfd_cli.envs.registry" in edges["serlfd_cli.envs"]  # module level
    assert "serlfd_cli.tracking.rerun" in edges["serlfd_cli.tracking.observers"]  # in a method
    assert "serlfd_cli.envs.robot_env" in edges["serlfd_cli.envs.robot_domains"]  # "module:Class"
    assert "serlfd_cli.bench.arms" in edges["serlfd_cli.bench.throughput"]  # relative
    assert find_cycle({"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b": 1}, "b": {}}) is None


def test_the_module_graph_has_no_cycle():
    cycle = find_cycle(graph())
    assert cycle is None, "an import cycle:\n  " + "\n  ".join(
        _where(a, b) for a, b in zip(cycle, cycle[1:], strict=False)
    )


def test_each_wing_imports_only_what_it_may():
    wings = {wing(name) for name in modules()}
    assert wings <= set(ALLOWED), f"wings not in ALLOWED: {sorted(wings - set(ALLOWED))}"
    ties = [_where(a, b) for a, targets in graph().items() for b in targets if not may_import(a, b)]
    assert not ties, "imports no wing may make:\n  " + "\n  ".join(sorted(ties))


def test_the_algorithm_and_the_envs_have_no_upward_ties():
    for low, above in FORBIDDEN.items():
        granted = ALLOWED[low]
        assert granted != ANY
        assert not {name for name in granted if granted_wing(name) in above}, low
        ties = [
            _where(a, b)
            for a, targets in graph().items()
            if wing(a) == low
            for b in targets
            if wing(b) in above
        ]
        assert not ties, "\n".join(ties)


def test_nothing_imports_the_cli_or_the_bench():
    for a, targets in graph().items():
        for b in targets:
            if wing(b) in ("cli", "bench"):
                assert wing(a) == wing(b), _where(a, b)


def test_the_root_holds_at_most_six_modules():
    root = sorted(p.name for p in PACKAGE.glob("*.py") if p.name != "__init__.py")
    assert len(root) <= ROOT_MODULES_MAX, root
    for package in (p for p in PACKAGE.iterdir() if (p / "__init__.py").is_file()):
        doc = ast.get_docstring(ast.parse((package / "__init__.py").read_text()))
        assert doc, f"{package.name}/__init__.py says what the wing holds and may import"


def test_architecture_md_lists_what_each_wing_may_import():
    """Its section "What each wing may import" is ALLOWED, one line a wing:
    ``- `wing`: a, b, c`` (``nothing``, ``anything``)."""
    text = ARCHITECTURE.read_text()
    section = text.split("## What each wing may import", 1)[1].split("\n## ", 1)[0]
    listed: dict[str, set[str] | str] = {}
    for match in re.finditer(r"^- `([\w.]+)`: (.+)$", section, re.MULTILINE):
        names = {n.strip(" `") for n in re.sub(r"\(.*?\)", "", match.group(2)).split(",")}
        names.discard("")
        listed[match.group(1)] = ANY if names == {ANY} else set() if names == {"nothing"} else names
    assert listed == ALLOWED


def test_every_module_imports():
    """Each module of the package imports (in one interpreter, in name order)."""
    code = (
        "import importlib, pkgutil, serlfd_cli\n"
        "bad = []\n"
        "for m in sorted(pkgutil.walk_packages(serlfd_cli.__path__, 'serlfd_cli.'),"
        " key=lambda m: m.name):\n"
        "    try:\n"
        "        importlib.import_module(m.name)\n"
        "    except Exception as exc:\n"
        "        bad.append(f'{m.name}: {exc!r}')\n"
        "print('\\n'.join(bad))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=600, cwd=ROOT
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == "", proc.stdout


def test_the_package_and_the_recipes_cite_the_paper_never_the_spec():
    """What the project prints or ships cites the paper (a section, figure or table), or the
    authors' code; the developers' notes are not part of it."""
    cite = re.compile(r"\bSPEC\b(?! ?=)")  # (SPEC as a name of its own: the module pattern)
    found = [
        f"{path.relative_to(ROOT)}:{n}"
        for path in [*PACKAGE.rglob("*.py"), *(ROOT / "recipes").glob("*.yaml")]
        for n, line in enumerate(path.read_text().splitlines(), 1)
        if cite.search(line) and "SPEC.fullmatch" not in line
    ]
    assert not found, found


# The paper's building: Algorithm 1 and what it is made of (its envs, agents, explainers, variants,
# recipe and seeding, on the errors and system floor), with the demonstration format it reads.
# The lab around it runs, tracks, reports, plots and times it, and collects demonstrations.
PAPER_WINGS = {
    "serlfd_cli",
    "errors",
    "system",
    "seeding",
    "envs",
    "agents",
    "variants",
    "explain",
    "recipes",
    "algorithm",
}
PAPER_DEMOS = {"serlfd_cli.demos", "serlfd_cli.demos.format", "serlfd_cli.demos.transitions"}
LAB_WINGS = {"grid", "tracking", "studies", "plots", "bench", "cli", "completion", "demos.views"}


def in_paper_building(module: str) -> bool:
    return wing(module) in PAPER_WINGS or module in PAPER_DEMOS


def test_the_papers_building_imports_nothing_of_the_lab():
    """Everything the paper's modules import, at any depth, is the paper's: the lab can be
    replaced (another tracker, another grid) without touching a line of Algorithm 1."""
    assert PAPER_WINGS.isdisjoint(LAB_WINGS)
    every = {wing(m) for m in modules()}
    assert every <= PAPER_WINGS | LAB_WINGS | {"demos"}, every - PAPER_WINGS - LAB_WINGS
    ties = [
        _where(a, b)
        for a, targets in graph().items()
        if in_paper_building(a)
        for b in targets
        if not in_paper_building(b)
    ]
    assert not ties, "the paper's building imports the lab:\n  " + "\n  ".join(sorted(ties))


def test_algorithm_1s_module_holds_the_episode_loop():
    """``Trainer.run`` in ``algorithm/loop.py`` is step 4's loop; the lab's single-run training
    calls it and holds no loop over episodes of its own."""
    loop = ast.parse((PACKAGE / "algorithm" / "loop.py").read_text())
    trainer = next(n for n in loop.body if isinstance(n, ast.ClassDef) and n.name == "Trainer")
    run = next(n for n in trainer.body if isinstance(n, ast.FunctionDef) and n.name == "run")
    assert any(isinstance(n, ast.While) for n in ast.walk(run))
    assert "train_episode" in ast.unparse(run)
    for path in PACKAGE.rglob("*.py"):
        if path.parent.name == "algorithm" or path.parent.name == "bench":
            continue
        calls = [
            n
            for n in ast.walk(ast.parse(path.read_text()))
            if isinstance(n, ast.While) and "train_episode" in ast.unparse(n)
        ]
        assert not calls, f"{path.relative_to(ROOT)}:{calls[0].lineno} loops over episodes itself"
