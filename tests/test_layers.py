"""The layer rule (``docs/architecture.md``, "Layers"): each layer imports only the ones its
row allows, read from every module's imports (those inside functions and under
``TYPE_CHECKING`` too) with :mod:`ast`, so an arrow that runs backwards fails here."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: The project's own top-level packages (anything else is a third-party library).
PROJECT = ("backend", "db", "frontend")
#: The root package holds only the version: any layer may import it.
EVERYONE = "backend.__init__"

#: Per layer (a module prefix), the layers of the project it may import besides itself.
#: The most specific prefix of a module is its layer.
MAY_IMPORT: dict[str, tuple[str, ...]] = {
    "backend.engine": (),
    "backend.settings": (),
    "backend.station": ("backend.engine",),
    "backend.sim": ("backend.engine", "backend.station"),
    "db": ("backend.settings",),
    "backend.services": ("backend.engine", "backend.station", "backend.settings", "db"),
    "backend.api": (
        "backend.services",
        "backend.engine",
        "backend.station",
        "backend.settings",
        "db",
    ),
    # The app factory chooses the cell's driver: the simulated one by default.
    "backend.api.main": (
        "backend.api",
        "backend.services",
        "backend.engine",
        "backend.station",
        "backend.settings",
        "backend.sim",
        "db",
    ),
    # The command line chooses the driver too (hvi run, hvi serve, hvi sim) and starts the
    # wizard (hvi wizard).
    "backend.cli": (
        "backend.services",
        "backend.engine",
        "backend.station",
        "backend.sim",
        "backend.settings",
        "db",
        "frontend",
    ),
    "backend.__main__": ("backend.cli",),
    "backend.__init__": (),
    # Frontends talk to the API over REST; only the engine's pure maths may be imported.
    "frontend": ("backend.engine",),
}


def _modules() -> list[tuple[str, Path]]:
    found = []
    for package in PROJECT:
        for path in sorted((ROOT / package).rglob("*.py")):
            found.append((".".join(path.relative_to(ROOT).with_suffix("").parts), path))
    return found


def _absolute(module: str, node: ast.ImportFrom, is_package: bool) -> str:
    """The absolute name a ``from ... import`` names (relative ones resolved)."""
    if node.level == 0:
        return node.module or ""
    parts = module.split(".")
    base = parts if is_package else parts[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, *([node.module] if node.module else [])])


def imports_of(source: str, module: str = "m", is_package: bool = False) -> set[str]:
    """Every module name ``source`` imports, wherever the import statement stands."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = _absolute(module, node, is_package)
            names.add(base)
            # ``from backend import sim`` imports the package backend.sim.
            names.update(f"{base}.{alias.name}" for alias in node.names if alias.name != "*")
    return names


def layer_of(name: str) -> str | None:
    """The layer (a key of :data:`MAY_IMPORT`) of module ``name``; None outside the project."""
    if name.split(".")[0] not in PROJECT:
        return None
    if name == "backend":
        return EVERYONE
    prefixes = [p for p in MAY_IMPORT if name == p or name.startswith(p + ".")]
    if prefixes:
        return max(prefixes, key=len)
    return ".".join(name.split(".")[:2]) if name.startswith("backend.") else name.split(".")[0]


def _is_module(name: str) -> bool:
    path = ROOT.joinpath(*name.split("."))
    return path.with_suffix(".py").exists() or (path / "__init__.py").exists()


def violations(module: str, path: Path) -> list[str]:
    """The imports of ``module`` its layer may not make."""
    own = layer_of(module)
    assert own is not None
    allowed = {own, EVERYONE, *MAY_IMPORT[own]}
    bad = []
    is_package = path.name == "__init__.py"
    for name in sorted(imports_of(path.read_text(encoding="utf-8"), module, is_package)):
        target = layer_of(name)
        if target is None or target in allowed or not _is_module(name):
            continue
        bad.append(f"{module} imports {name} ({target})")
    return bad


MODULES = _modules()


@pytest.mark.parametrize(("module", "path"), MODULES, ids=[m for m, _ in MODULES])
def test_each_module_imports_only_the_layers_below_it(module: str, path: Path) -> None:
    assert violations(module, path) == []


def test_every_layer_of_the_rule_has_modules() -> None:
    layers = {layer_of(m) for m, _ in MODULES}
    assert set(MAY_IMPORT) <= layers


def test_imports_inside_functions_and_relative_ones_are_read() -> None:
    source = (
        "import numpy\n"
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n"
        "    from backend.services.cell import CellService\n"
        "def f():\n"
        "    from backend import sim\n"
        "    from . import captures\n"
        "    from ..engine.frames import FloatArray\n"
    )
    found = imports_of(source, "backend.station.driver")
    assert {"backend.services.cell", "backend.sim", "backend.station.captures"} <= found
    assert "backend.engine.frames" in found


def test_a_backward_import_is_a_violation(tmp_path: Path) -> None:
    path = tmp_path / "bad.py"
    path.write_text("def f():\n    from backend.sim.driver import SimDriver\n", encoding="utf-8")
    assert violations("backend.station.bad", path) == [
        "backend.station.bad imports backend.sim.driver (backend.sim)"
    ]
    assert violations("backend.api.routes.bad", path) != []
    assert violations("backend.api.main", path) == []
    path.write_text("import db.models\nfrom backend.api import main\n", encoding="utf-8")
    assert violations("frontend.wizard.bad", path) == [
        "frontend.wizard.bad imports backend.api (backend.api)",
        "frontend.wizard.bad imports backend.api.main (backend.api.main)",
        "frontend.wizard.bad imports db.models (db)",
    ]
