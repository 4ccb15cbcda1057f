"""The import rule (docs/architecture.md): who may import whom, and no import cycles.

    gcs.core  <-  gcs.control, gcs.mavlink, motion_capture, vehicle_sim  <-  gcs.station
              <-  gcs.eval  <-  the CLIs, benchmarks

Every module under gcs/, vehicle_sim/, motion_capture/ and benchmarks/ is parsed with `ast`
(nothing is imported). Module-level imports make the graph the cycle check walks; imports
inside functions (deferred on purpose, to keep start-up light) count for the layer rule
and are checked for cycles separately.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("gcs", "vehicle_sim", "motion_capture", "benchmarks")
# Until the neutral frames module moves into gcs/core, the core may use it where it is.
CORE_MAY_ALSO_IMPORT = ("motion_capture.frames",)
# The packages of the target layout inside gcs/, and the top-level modules that stay.
GCS_LAYERS = ("gcs.core", "gcs.control", "gcs.mavlink", "gcs.station", "gcs.eval")
GCS_TOP_LEVEL = ("gcs", "gcs.cli")


@dataclass(frozen=True)
class Import:
    source: str  # the importing module
    target: str  # the imported module (the deepest that exists among ours)
    line: int
    in_function: bool
    type_checking: bool


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    out = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            out[_module_name(path)] = path
    return out


MODULES = _modules()


def _is_package(name: str) -> bool:
    return MODULES.get(name, Path()).name == "__init__.py"


def _resolve(name: str) -> str | None:
    """The deepest of our modules that `name` (a module or a module.attribute) names."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in MODULES:
            return candidate
        parts.pop()
    return None


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports_of(source: str, path: Path) -> list[Import]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = source if _is_package(source) else source.rpartition(".")[0]
    found: list[Import] = []

    def add(target: str | None, node: ast.stmt, in_function: bool, type_checking: bool) -> None:
        if target is not None and target != source:
            found.append(Import(source, target, node.lineno, in_function, type_checking))

    def visit(node: ast.AST, in_function: bool, type_checking: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import):
                for alias in child.names:
                    add(_resolve(alias.name), child, in_function, type_checking)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base_parts = package.split(".")
                    base_parts = base_parts[: len(base_parts) - (child.level - 1)]
                    base = ".".join([*base_parts, *([child.module] if child.module else [])])
                else:
                    base = child.module or ""
                for alias in child.names:
                    add(_resolve(f"{base}.{alias.name}"), child, in_function, type_checking)
            elif isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
                visit(child, True, type_checking)
            elif isinstance(child, ast.If) and _is_type_checking(child.test):
                visit(child, in_function, True)
            else:
                visit(child, in_function, type_checking)

    visit(tree, False, False)
    return found


IMPORTS = [imp for name, path in MODULES.items() for imp in _imports_of(name, path)]


def _under(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def _violations(sources: tuple[str, ...], allowed: tuple[str, ...], ours: tuple[str, ...]):
    """Imports from modules under `sources` of modules under `ours` outside `allowed`."""
    return sorted(
        f"{imp.source}:{imp.line} imports {imp.target}"
        for imp in IMPORTS
        if _under(imp.source, sources) and _under(imp.target, ours)
        if not _under(imp.target, allowed)
    )


def _misplaced_gcs_modules() -> list[str]:
    return sorted(
        name
        for name in MODULES
        if _under(name, ("gcs",)) and name not in GCS_TOP_LEVEL and not _under(name, GCS_LAYERS)
    )


MISPLACED = _misplaced_gcs_modules()
FRAMES_NOT_IN_CORE = "gcs.core.frames" not in MODULES


def test_the_parser_sees_the_imports_it_checks():
    """Guards the checks below against passing on an empty graph."""
    assert len(MODULES) > 100
    targets = {(i.source, i.target) for i in IMPORTS}
    assert ("gcs.scenarios", "gcs.core.knock") in targets
    assert ("vehicle_sim.realtime", "gcs.core.knock") in targets
    assert any(i.in_function for i in IMPORTS) and any(not i.in_function for i in IMPORTS)


def test_simulator_and_mocap_import_only_the_neutral_core_and_mavlink_from_gcs():
    bad = _violations(("vehicle_sim", "motion_capture"), ("gcs.core", "gcs.mavlink"), ("gcs",))
    assert bad == [], "\n".join(bad)


def test_mocap_does_not_import_the_simulator():
    bad = _violations(("motion_capture",), (), ("vehicle_sim",))
    assert bad == [], "\n".join(bad)


def test_core_imports_nothing_of_flypend_outside_the_core():
    bad = _violations(("gcs.core",), ("gcs.core", *CORE_MAY_ALSO_IMPORT), PACKAGES)
    assert bad == [], "\n".join(bad)


def test_control_and_mavlink_import_only_the_core():
    for layer in ("gcs.control", "gcs.mavlink"):
        bad = _violations((layer,), ("gcs.core", layer, *CORE_MAY_ALSO_IMPORT), PACKAGES)
        assert bad == [], "\n".join(bad)


@pytest.mark.xfail(
    condition=bool(MISPLACED),
    reason="gcs modules outside gcs/core, control, mavlink, station, eval "
    f"(the layout move has not happened): {', '.join(MISPLACED)}",
    strict=True,
)
def test_every_gcs_module_is_in_a_layer():
    assert _misplaced_gcs_modules() == []


@pytest.mark.xfail(
    condition=bool(MISPLACED),
    reason="the station and the evaluator are told apart by their packages only after the "
    f"layout move; still flat in gcs/: {', '.join(MISPLACED)}",
    strict=True,
)
def test_station_never_imports_the_evaluator_and_neither_imports_a_cli():
    bad = _violations(("gcs.station",), (), ("gcs.eval", "gcs.cli"))
    bad += _violations(("gcs.eval",), (), ("gcs.cli",))
    bad += _violations(("gcs.core", "gcs.control", "gcs.mavlink"), (), ("gcs.station", "gcs.eval"))
    assert MISPLACED == [] and bad == [], "\n".join(bad)


@pytest.mark.xfail(
    condition=FRAMES_NOT_IN_CORE,
    reason="motion_capture/frames.py (W, NED and body frames, used by every side) is still to "
    "move to gcs/core/frames.py",
    strict=True,
)
def test_frames_live_in_the_core():
    assert "gcs.core.frames" in MODULES and "motion_capture.frames" not in MODULES


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    counter = 0
    for root in sorted(edges):
        if root in index:
            continue
        work = [(root, iter(sorted(edges.get(root, ()))))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(edges.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    out.append(sorted(component))
    return sorted(out)


def _graph(*, with_function_imports: bool) -> dict[str, set[str]]:
    edges: dict[str, set[str]] = {name: set() for name in MODULES}
    for imp in IMPORTS:
        if imp.type_checking or (imp.in_function and not with_function_imports):
            continue
        edges[imp.source].add(imp.target)
    return edges


def test_no_import_cycles_between_modules():
    cycles = _cycles(_graph(with_function_imports=False))
    assert cycles == [], "\n".join(" <-> ".join(c) for c in cycles)


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_imports_inside_functions_close_no_cycle_either():
    """Deferred imports break no cycle at start-up, but a loop through them is still one
    program in two modules that know each other."""
    cycles = _cycles(_graph(with_function_imports=True))
    assert cycles == [], "\n".join(" <-> ".join(c) for c in cycles)
