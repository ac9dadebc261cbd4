"""The package's layers (docs/layout.md): no module imports from a higher layer.

Read from the source with ``ast`` (imports inside functions count too), so a lazy import cannot
hide an upward dependency. A new top-level module or subpackage must be given a layer here.
"""

import ast
from pathlib import Path

import pytest

import trusbot

#: From the bottom; a unit (a top-level module or subpackage, or a module of one named here on
#: its own) may import units of its own layer or of lower ones.
LAYERS = (
    ("errors", "paper", "_lazy", "randomness", "progress"),
    ("params", "driver", "drivers.robot_driver", "__init__", "tolerances", "tissue_ranges"),
    ("kinematics", "io"),
    ("planning", "planning_batch", "workspace", "safety", "protocols", "viz", "imaging"),
    ("insertion", "protocol_run", "closed_loop", "tip_filter", "calibration", "uncertainty", "igtl", "drivers",
     "trackers", "st"),
    ("twin",),
    ("sim", "report"),
    ("collect", "cli", "__main__"),
)
RANK = {unit: i for i, layer in enumerate(LAYERS) for unit in layer}

#: Upward imports still being removed, with who removes them. An entry no longer needed
#: fails the test, so that it is deleted.
PENDING: dict[tuple[str, str], str] = {}

ROOT = Path(trusbot.__file__).parent


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, source: str | None = None):
    """Absolute names of the trusbot modules (or packages) ``path`` imports."""
    module = _module_name(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8") if source is None else source)):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names if a.name.split(".")[0] == "trusbot")
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "trusbot":
                continue
            if node.module is None or target == "trusbot":  # from . import x: x may be a module
                for a in node.names:
                    sub = f"{target}.{a.name}"
                    is_module = (ROOT.parent / Path(*sub.split("."))).with_suffix(".py").exists() or \
                        (ROOT.parent / Path(*sub.split("."))).is_dir()
                    yield sub if is_module else target
            else:
                yield target


def _unit(name: str) -> str:
    parts = name.split(".")
    if len(parts) > 2 and ".".join(parts[1:3]) in RANK:
        return ".".join(parts[1:3])
    return parts[1] if len(parts) > 1 else "__init__"


def _sources():
    return sorted(ROOT.rglob("*.py"))


def test_every_unit_has_a_layer():
    units = {_unit(_module_name(p)) for p in _sources()}
    assert units - set(RANK) == set(), "give these modules a layer in LAYERS (and docs/layout.md: make docs)"


def test_no_import_from_a_higher_layer():
    upward, used = [], set()
    for path in _sources():
        module = _module_name(path)
        src = _unit(module)
        for target in _imports(path):
            dst = _unit(target)
            if dst in RANK and src in RANK and RANK[dst] > RANK[src]:
                if (module, dst) in PENDING:
                    used.add((module, dst))
                else:
                    upward.append(f"{module} (layer {RANK[src]}) imports {target} (layer {RANK[dst]})")
    assert upward == []
    assert set(PENDING) - used == set(), "these PENDING entries are fixed: delete them"


def _module_graph() -> dict[str, set[str]]:
    """Each trusbot module and the trusbot modules (or packages) it imports."""
    graph = {_module_name(p): set(_imports(p)) for p in _sources()}

    def known(name: str) -> str:  # `from .stage_fk import stage_fk` names a module, not an attribute
        while name and name not in graph:
            name = name.rpartition(".")[0]
        return name

    return {m: {known(t) for t in ts} - {m, ""} for m, ts in graph.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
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
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_circle_between_modules():
    """Within a layer too: two modules importing each other (even lazily) are one idea split badly."""
    assert _cycles(_module_graph()) == []


def test_the_circle_finder_finds_a_circle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(graph) == [["a", "b", "c"]]


@pytest.mark.parametrize("source,expected", [
    ("from ..twin import robot\n", ["trusbot.twin"]),
    ("from ..twin.robot import VirtualRobot\n", ["trusbot.twin.robot"]),
    ("from .. import __version__, paper\n", ["trusbot", "trusbot.paper"]),
    ("def f():\n    import trusbot.twin\n", ["trusbot.twin"]),
    ("import numpy\nfrom . import stage_fk\n", ["trusbot.kinematics.stage_fk"]),
])
def test_the_import_reader(source, expected):
    assert list(_imports(ROOT / "kinematics" / "probe.py", source)) == expected
