"""The import rules of DESIGN.md §2 hold: each package imports only what it may."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# package → the cell packages it may import (besides itself). The CLI layer (cli.py and the wiring modules
# beside it) may import everything.
ALLOWED = {
    "cell.config": set(),
    "cell.motion": {"cell.config"},
    "cell.io": {"cell.config"},
    "cell.states": {"cell.config", "cell.motion", "cell.io"},
    "cell.cyclic": {"cell.config", "cell.states", "cell.io"},
    "cell.vision_worker": {"cell.config", "cell.io"},
    "cell.sim": {"cell.config", "cell.motion", "cell.io"},
    "hmi_cli": {"cell.io.links.endpoint", "cell.states.names"},
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return {m for m in out if m == "cell" or m.startswith(("cell.", "hmi_cli"))}


def test_every_package_imports_only_what_design_allows() -> None:
    problems = []
    for package, allowed in ALLOWED.items():
        folder = ROOT.joinpath(*package.split("."))
        for path in folder.rglob("*.py"):
            for module in _imports(path):
                if module.startswith(package):
                    continue
                if not any(module == a or module.startswith(a + ".") for a in allowed):
                    problems.append(f"{path.relative_to(ROOT)} imports {module}")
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
