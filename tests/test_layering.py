"""The import rules of DESIGN.md §2 hold: each package imports only what it may."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Every module of cell/ and hmi_cli/ belongs to the layer with the longest name that prefixes it; a layer may
# import itself and the layers it lists. A module in no layer fails the test: a new package must be placed here.
LAYERS: dict[str, set[str]] = {
    "cell.config": set(),
    "cell.motion": {"cell.config"},
    "cell.io": {"cell.config", "cell.io.ethercat", "cell.io.links"},
    "cell.io.ethercat": {"cell.config"},  # the master side: never its fake sibling
    "cell.io.ethercat.fake": {"cell.config", "cell.io.ethercat"},
    "cell.io.links": {"cell.config"},
    "cell.states": {"cell.config", "cell.motion", "cell.io", "cell.io.ethercat", "cell.io.links"},
    "cell.cyclic": {"cell.config"},
    "cell.ledger": {"cell.config"},
    "cell.gateway": {"cell.config", "cell.io.links"},  # OPC UA: follows the status endpoint like the HMI  # the device ledger: plain rows, read from the parts by their attributes
    "cell.vision_worker": {"cell.config", "cell.io.links"},
    "cell.sim": {"cell.config", "cell.motion", "cell.io", "cell.io.ethercat", "cell.io.ethercat.fake",
                 "cell.io.links"},
    # composition roots and benchmarks: everything below them
    "cell.run": {"cell.config", "cell.motion", "cell.io", "cell.io.ethercat", "cell.io.ethercat.fake",
                 "cell.io.links", "cell.states", "cell.cyclic", "cell.vision_worker", "cell.sim", "cell.ledger"},
    "cell.bench": {"cell.config", "cell.motion", "cell.io", "cell.io.ethercat", "cell.io.ethercat.fake",
                   "cell.io.links", "cell.states", "cell.cyclic", "cell.vision_worker", "cell.sim", "cell.run",
                   "cell.ledger"},
    "cell.cli": {"*"},  # argparse and dispatch: every package
    "cell": set(),  # the package face, cell/__init__.py
    "hmi_cli": {"cell.io.links", "cell.states"},
}
# What runs in a plant never loads the twin, the fake bus or the training of the models.
RUNTIME = ("cell.config", "cell.motion", "cell.io", "cell.states", "cell.cyclic", "cell.vision_worker", "cell.ledger", "cell.gateway",
           "cell.run.assemble", "cell.run.controller", "hmi_cli")
RUNTIME_NEVER = ("cell.sim", "cell.io.ethercat.fake", "cell.vision_worker.training")


def _modules() -> dict[str, Path]:
    out = {}
    for top in ("cell", "hmi_cli"):
        for path in (ROOT / top).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _within(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def _layer(module: str) -> str | None:
    candidates = [layer for layer in LAYERS if _within(module, layer)]
    return max(candidates, key=len) if candidates else None


def _imports(path: Path) -> set[str]:
    """Every cell / hmi_cli module that ``path`` imports, at module level or inside a function."""
    here = list(path.relative_to(ROOT).with_suffix("").parts)
    package = here[:-1]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            mod = ".".join(base + ([node.module] if node.module else []))
            out.add(mod)
            out |= {f"{mod}.{a.name}" for a in node.names}  # `from package import module`
    known = _modules()
    return {m for m in out if m in known}


def test_every_module_is_in_a_layer() -> None:
    assert [m for m in _modules() if _layer(m) is None] == []


def test_the_top_level_of_cell_holds_only_the_cli_and_the_package_face() -> None:
    assert sorted(p.name for p in (ROOT / "cell").glob("*.py")) == ["__init__.py", "cli.py"]


def test_every_module_imports_only_what_its_layer_may() -> None:
    problems = []
    for module, path in _modules().items():
        layer = _layer(module)
        assert layer is not None
        allowed = LAYERS[layer]
        for imported in _imports(path):
            target = _layer(imported)
            if target == layer or target in allowed or "*" in allowed:
                continue
            problems.append(f"{module} ({layer}) imports {imported} ({target})")
    assert problems == []


def test_runtime_packages_never_import_the_twin_the_fake_bus_or_training() -> None:
    problems = []
    for module, path in _modules().items():
        if not any(_within(module, r) for r in RUNTIME) or any(_within(module, n) for n in RUNTIME_NEVER):
            continue
        problems += [f"{module} imports {m}" for m in _imports(path) if any(_within(m, n) for n in RUNTIME_NEVER)]
    assert problems == []


def test_pysoem_is_imported_only_by_the_soem_backend() -> None:
    users = [p.relative_to(ROOT).as_posix() for p in (ROOT / "cell").rglob("*.py")
             if any(isinstance(n, (ast.Import, ast.ImportFrom)) and
                    ("pysoem" in [a.name for a in getattr(n, "names", [])] or getattr(n, "module", None) == "pysoem")
                    for n in ast.walk(ast.parse(p.read_text())))]
    assert users == ["cell/io/ethercat/soem.py"]


def test_the_plant_controller_imports_nothing_of_the_simulation() -> None:
    """`cell run --iface` (cell.run.controller, reached through cell.cli) loads no module of cell.sim: every
    import it makes is at module level, so importing it in a fresh interpreter shows all it needs."""
    import subprocess
    import sys

    code = ("import sys, cell.cli, cell.run.controller, cell.run.assemble; "
            "print(sorted(m for m in sys.modules if m == 'cell.sim' or m.startswith(('cell.sim.', 'cell.sim_'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]", out.stdout
    run = ROOT / "cell" / "run"
    lazy = [m for m in _imports(run / "controller.py") | _imports(run / "assemble.py")
            if m.startswith(("cell.sim", "cell.run.lockstep"))]
    assert lazy == []


def test_only_composition_roots_build_a_controller() -> None:
    """The controller is built in one function (DESIGN.md §2): no other module calls Controller(...)."""
    callers = []
    for path in (ROOT / "cell").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "Controller":
                callers.append(path.relative_to(ROOT).as_posix())
    assert callers == ["cell/run/assemble.py"]


def test_nothing_replaces_a_task_method_at_run_time() -> None:
    """No module assigns to a ``.read``, ``.update`` or ``.write`` attribute (the seams are clocks, job and
    command sources)."""
    found = []
    for path in (ROOT / "cell").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Assign):
                for t in node.targets:
                    if isinstance(t, ast.Attribute) and t.attr in ("read", "update", "write"):
                        found.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert found == []
