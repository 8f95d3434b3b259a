"""Dependencies point one way: skidbench (the API) -> bench -> firmware_model, controllers ->
canbus -> dbc.

The project has one import name, ``skidbench``: the folders bench/, canbus/, ... are its
subpackages ``skidbench.bench``, ``skidbench.canbus``, ... (setup.py maps them), and no
module imports a folder's bare name. Every module of every project package is parsed
with ``ast``, so imports inside functions (and under ``if TYPE_CHECKING``) count as much
as those at the top.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

ALLOWED: dict[str, frozenset[str]] = {
    "dbc": frozenset(),
    "canbus": frozenset({"dbc"}),
    "controllers": frozenset({"canbus", "dbc"}),
    "firmware_model": frozenset({"canbus", "dbc"}),
    "bench": frozenset({"firmware_model", "controllers", "canbus", "dbc"}),
    "skidbench": frozenset({"bench", "controllers", "canbus", "dbc"}),
}
"""Project packages each package may import (besides itself and third-party code)."""

PACKAGES = frozenset(ALLOWED)
BARE = "bare "
"""Prefix of a package imported by its folder's name instead of through ``skidbench``."""


def _package_of(dotted: str) -> str | None:
    """The project package a dotted import name lies in: ``skidbench.bench.x`` -> bench,
    ``skidbench`` or ``skidbench.api`` -> skidbench; a bare ``bench.x`` -> 'bare bench'."""
    parts = dotted.split(".")
    if parts[0] == "skidbench":
        if len(parts) > 1 and parts[1] in PACKAGES:
            return parts[1]
        return "skidbench"
    if parts[0] in PACKAGES:
        return BARE + parts[0]
    return None


def imported_packages(source: str, package: str) -> list[tuple[int, str]]:
    """(line, project package) of every import in ``source`` (a module of ``package``)."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # a relative import stays inside the module's own package
                names = [package]
            elif node.module == "skidbench":  # from skidbench import dbc: the subpackage
                names = [f"skidbench.{alias.name}" for alias in node.names]
            else:
                names = [node.module or ""]
        else:
            continue
        for name in names:
            if name == package:
                found.append((node.lineno, package))
            elif (top := _package_of(name)) is not None:
                found.append((node.lineno, top))
    return found


def violations(path: Path, package: str) -> list[str]:
    """Forbidden imports of one module, as 'file:line imports pkg'."""
    bad = []
    for line, top in imported_packages(path.read_text(), package):
        if top.startswith(BARE) or (top != package and top not in ALLOWED[package]):
            bad.append(f"{path.relative_to(ROOT)}:{line} imports {top}")
    return bad


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_package_imports_follow_the_dependency_rules(package) -> None:
    modules = sorted((ROOT / package).rglob("*.py"))
    assert modules, f"no modules found in {package}/"
    bad = [v for path in modules for v in violations(path, package)]
    assert bad == []


def test_every_project_package_has_a_rule() -> None:
    found = {p.parent.name for p in ROOT.glob("*/__init__.py")}
    assert found == PACKAGES


def test_the_check_sees_function_level_and_relative_imports() -> None:
    source = ("import numpy\n"
              "def f():\n"
              "    from skidbench.bench.plant import Plant\n"
              "    import skidbench.firmware_model.drive\n"
              "    from . import node\n"
              "    from skidbench.canbus import Frame\n"
              "    from skidbench import dbc, run\n"
              "    import canbus.port\n")
    found = imported_packages(source, "controllers")
    assert found == [(3, "bench"), (4, "firmware_model"), (5, "controllers"), (6, "canbus"),
                     (7, "dbc"), (7, "skidbench"), (8, "bare canbus")]
    forbidden = [top for _, top in found
                 if top != "controllers" and top not in ALLOWED["controllers"]]
    assert forbidden == ["bench", "firmware_model", "skidbench", "bare canbus"]


@pytest.mark.parametrize("folder", ["tests", "benchmarks"])
def test_nothing_imports_a_folder_by_its_bare_name(folder) -> None:
    """Tests and benchmarks import the project as an installed user does: skidbench.*."""
    bare = [f"{path.relative_to(ROOT)}:{line} imports {top}"
            for path in sorted((ROOT / folder).rglob("*.py"))
            for line, top in imported_packages(path.read_text(), "")
            if top.startswith(BARE)]
    assert bare == []
