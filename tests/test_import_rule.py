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

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("gcs", "vehicle_sim", "motion_capture", "benchmarks")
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


def test_the_parser_sees_the_imports_it_checks():
    """Guards the checks below against passing on an empty graph."""
    assert len(MODULES) > 100
    targets = {(i.source, i.target) for i in IMPORTS}
    assert ("gcs.core.scenarios", "gcs.core.knock") in targets
    assert ("vehicle_sim.realtime", "gcs.core.knock") in targets
    assert any(i.in_function for i in IMPORTS) and any(not i.in_function for i in IMPORTS)


def test_simulator_and_mocap_import_only_the_neutral_core_and_mavlink_from_gcs():
    bad = _violations(("vehicle_sim", "motion_capture"), ("gcs.core", "gcs.mavlink"), ("gcs",))
    assert bad == [], "\n".join(bad)


def test_mocap_does_not_import_the_simulator():
    bad = _violations(("motion_capture",), (), ("vehicle_sim",))
    assert bad == [], "\n".join(bad)


def test_core_imports_nothing_of_flypend_outside_the_core():
    bad = _violations(("gcs.core",), ("gcs.core",), PACKAGES)
    assert bad == [], "\n".join(bad)


def test_control_and_mavlink_import_only_the_core():
    for layer in ("gcs.control", "gcs.mavlink"):
        bad = _violations((layer,), ("gcs.core", layer), PACKAGES)
        assert bad == [], "\n".join(bad)


def test_every_gcs_module_is_in_a_layer():
    assert _misplaced_gcs_modules() == []


def test_station_never_imports_the_evaluator_and_neither_imports_a_cli():
    bad = _violations(("gcs.station",), (), ("gcs.eval", "gcs.cli"))
    bad += _violations(("gcs.eval",), (), ("gcs.cli",))
    bad += _violations(("gcs.core", "gcs.control", "gcs.mavlink"), (), ("gcs.station", "gcs.eval"))
    assert bad == [], "\n".join(bad)


def test_frames_live_in_the_core():
    assert "gcs.core.frames" in MODULES and "motion_capture.frames" not in MODULES
