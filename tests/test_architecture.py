"""The dependency rule of DESIGN.md §2, read from the imports: the core is pure, and nothing in the
product depends on the simulator."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHELL = {"service", "cli", "clock", "sd_notify"}          # the imperative shell of pacnav_onboard
IMPURE = {"asyncio", "socket", "logging", "time", "random", "threading", "subprocess", "signal",
          "zenoh", "pymavlink", "mavsdk", "drivers", "sim_bridge", "matplotlib"}


def imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def modules(package: str):
    return sorted((ROOT / package).glob("*.py"))


def test_core_modules_import_nothing_impure():
    offenders = {p.stem: sorted(imports(p) & IMPURE) for p in modules("pacnav_onboard")
                 if p.stem not in SHELL and imports(p) & IMPURE}
    assert not offenders, f"core modules with I/O, clock or outer-layer imports: {offenders}"


def test_core_draws_no_global_randomness():
    for path in modules("pacnav_onboard"):
        text = path.read_text()
        assert "np.random." not in text.replace("np.random.Generator", ""), f"{path.name} uses global randomness"


def test_product_never_depends_on_the_simulator():
    for package in ("pacnav_onboard", "drivers"):
        for path in modules(package):
            assert "sim_bridge" not in imports(path), f"{package}/{path.name} imports sim_bridge"


def test_drivers_do_not_reach_into_the_service():
    for path in modules("drivers"):
        text = path.read_text()
        assert "pacnav_onboard.service" not in text and "pacnav_onboard.pipeline" not in text, path.name
