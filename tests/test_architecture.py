"""The dependency rule of docs/design.md §2, read from the real import graph of every product module.

Each module belongs to the layer of its longest matching package prefix; every import (at module level
or inside a function, absolute or relative) is resolved to the project module it names, and each edge
between two layers must be listed in `ALLOWED`. A new back edge fails here, naming both modules.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pacnav_onboard", "drivers", "sim_bridge")

#: layer → the package prefix that defines it (longest prefix wins)
LAYERS = {
    "config": "pacnav_onboard.config",
    "core": "pacnav_onboard.core",
    "supervisor": "pacnav_onboard.supervisor",
    "service": "pacnav_onboard.service",
    "root": "pacnav_onboard",
    "drivers": "drivers",
    "sim": "sim_bridge",
}

#: layer → the layers it may import (besides itself); the one list of allowed edges
ALLOWED = {
    "root": set(),
    "config": set(),
    "core": {"config"},
    "supervisor": {"core", "config"},
    "drivers": {"core", "config"},
    "service": {"drivers", "supervisor", "core", "config", "root"},
    "sim": {"drivers", "core", "config", "root"},
}

#: third-party and standard modules that do I/O, read clocks or draw global randomness
IMPURE = {"asyncio", "socket", "logging", "time", "random", "threading", "subprocess", "signal", "os",
          "multiprocessing", "concurrent", "zenoh", "pymavlink", "mavsdk", "matplotlib", "tqdm", "mcap", "foxglove",
          "websockets", "queue"}
PURE_LAYERS = {"core", "supervisor", "config"}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def product_modules() -> dict[str, Path]:
    return {module_name(p): p for package in PACKAGES for p in sorted((ROOT / package).rglob("*.py"))}


def imported_names(path: Path, module: str) -> set[str]:
    """Every dotted name `module` imports; relative imports resolved against its package."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module
            names.add(prefix)
            names.update(f"{prefix}.{alias.name}" for alias in node.names)   # `from pkg import module`
    return names


def layer_of(name: str) -> str | None:
    matches = [(len(prefix), layer) for layer, prefix in LAYERS.items()
               if name == prefix or name.startswith(prefix + ".")]
    return max(matches)[1] if matches else None


def project_edges(modules: dict[str, Path]) -> set[tuple[str, str]]:
    edges = set()
    for module, path in modules.items():
        for name in imported_names(path, module):
            if layer_of(name) is not None and name in modules:
                edges.add((module, name))
    return edges


def back_edges(modules: dict[str, Path]) -> list[str]:
    return sorted(f"{src} ({layer_of(src)}) imports {dst} ({layer_of(dst)})"
                  for src, dst in project_edges(modules)
                  if layer_of(src) != layer_of(dst) and layer_of(dst) not in ALLOWED[layer_of(src)])


def test_every_product_module_has_a_layer():
    assert all(layer_of(m) for m in product_modules())


def test_imports_follow_the_layers():
    assert not back_edges(product_modules())


def test_a_back_edge_is_caught(tmp_path, monkeypatch):
    """The checker itself: a driver importing the service is reported."""
    modules = product_modules()
    rogue = tmp_path / "rogue.py"
    rogue.write_text("def f():\n    from pacnav_onboard.service import service\n")
    modules["drivers.rogue"] = rogue
    assert back_edges(modules) == ["drivers.rogue (drivers) imports pacnav_onboard.service (service)",
                                   "drivers.rogue (drivers) imports pacnav_onboard.service.service (service)"]


def test_a_relative_back_edge_is_caught(tmp_path):
    modules = product_modules()
    package = tmp_path / "core"
    package.mkdir()
    rogue = package / "rogue.py"
    rogue.write_text("from ..supervisor import supervisor\n")
    modules["pacnav_onboard.core.rogue"] = rogue
    assert back_edges(modules) == [
        "pacnav_onboard.core.rogue (core) imports pacnav_onboard.supervisor (supervisor)",
        "pacnav_onboard.core.rogue (core) imports pacnav_onboard.supervisor.supervisor (supervisor)"]


@pytest.mark.parametrize("module", sorted(m for m in product_modules() if layer_of(m) in PURE_LAYERS))
def test_pure_layers_import_nothing_impure(module):
    path = product_modules()[module]
    top = {name.split(".")[0] for name in imported_names(path, module)}
    assert not top & IMPURE, f"{module} imports {sorted(top & IMPURE)}"


@pytest.mark.parametrize("module", sorted(m for m in product_modules() if layer_of(m) in PURE_LAYERS))
def test_pure_layers_draw_no_global_randomness(module):
    text = product_modules()[module].read_text()
    assert "np.random." not in text.replace("np.random.Generator", ""), f"{module} uses global randomness"
