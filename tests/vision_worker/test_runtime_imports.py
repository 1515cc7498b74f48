"""The vision worker's run time imports nothing that trains (issue #16: vision runtime apart from training).

Two views. In a fresh interpreter, importing the worker's modules and loading the shipped models the way
``cell vision`` does leaves no module of :mod:`cell.vision_worker.training` in ``sys.modules``. And read from
the source, the imports the worker's modules can reach — function-level ones included, which a fresh
interpreter only runs when they are called — reach no training module, and none of the ``cell`` modules
among them optimises, back-propagates or writes a checkpoint. (``import torch`` itself loads
``torch.optim``, so its presence in ``sys.modules`` says nothing.)
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TRAINING = "cell.vision_worker.training"
WORKER = ("cell.vision_worker.worker", "cell.vision_worker.pipeline", "cell.vision_worker.inference",
          "cell.vision_worker.fusion", "cell.vision_worker.acquisition", "cell.vision_worker.models")
"""The worker's modules: the loop, the pipeline, the models on a window, fusion, acquisition, what it loads."""

TRAINS = ("torch.optim", "lr_scheduler", ".backward(", "torch.save(", "requires_grad_(")
"""Source text only training has: an optimiser or schedule, a backward pass, a checkpoint written."""


def _path(module: str) -> Path:
    base = ROOT.joinpath(*module.split("."))
    return base.with_suffix(".py") if base.with_suffix(".py").exists() else base / "__init__.py"


def _imports(module: str) -> set[str]:
    """The ``cell`` modules ``module`` imports anywhere in its source (``from pkg import name``: ``pkg.name``
    where that is a module)."""
    path = _path(module)
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
                parts = parts[: len(parts) - node.level + 1]
                base = ".".join([*parts, node.module] if node.module else parts)
            else:
                base = node.module or ""
            out |= {f"{base}.{a.name}" if _path(f"{base}.{a.name}").exists() else base for a in node.names}
    return {m for m in out if m.split(".")[0] == "cell" and _path(m).exists()}


def _reachable(roots: tuple[str, ...]) -> set[str]:
    seen: set[str] = set()
    todo = list(roots)
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        parts = m.split(".")
        todo += [".".join(parts[:k]) for k in range(1, len(parts))]  # the packages it runs on the way
        todo += sorted(_imports(m))
    return seen


def test_the_worker_loads_no_training_module_when_it_imports_and_loads_its_models() -> None:
    code = (
        "import json, sys\n"
        f"for m in {list(WORKER)!r}: __import__(m)\n"
        "import cell.run.vision\n"
        "from cell.vision_worker.inference import device_threshold, load_models\n"
        "load_models('torch', threads=1)\n"
        "device_threshold()\n"
        "print(json.dumps(sorted(m for m in sys.modules if m.startswith('cell.'))))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT,
                         timeout=120)
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    assert "cell.vision_worker.models.shipped" in loaded  # the models were loaded
    assert [m for m in loaded if m == TRAINING or m.startswith(TRAINING + ".")] == []


def test_no_import_the_worker_can_reach_leads_to_training() -> None:
    reach = _reachable(WORKER)
    assert {"cell.vision_worker.models.checkpoint", "cell.vision_worker.models.export",
            "cell.vision_worker.models.shipped"} <= reach  # function-level imports followed too
    assert sorted(m for m in reach if m == TRAINING or m.startswith(TRAINING + ".")) == []
    trains = [f"{m}: {word}" for m in sorted(reach) for word in TRAINS if word in _path(m).read_text()]
    assert trains == []


def test_training_is_found_where_it_is() -> None:
    """The checks above look at the right names: training's own modules do show what they look for."""
    reach = _reachable((TRAINING,))
    assert {f"{TRAINING}.train", f"{TRAINING}.verifier", f"{TRAINING}.threshold", f"{TRAINING}.data"} <= reach
    assert "torch.optim" in _path(f"{TRAINING}.train").read_text()


def test_the_package_face_loads_a_module_only_when_one_of_its_names_is_used() -> None:
    """``cell run --sim`` imports :mod:`cell.vision_worker.acquisition` for the twin's calibration: that loads no
    torch; each name of the face is the object its module defines."""
    code = (
        "import sys\n"
        "import cell.vision_worker as face\n"
        "from cell.vision_worker import Calibration\n"
        "assert 'torch' not in sys.modules, 'torch loaded with acquisition'\n"
        "import importlib\n"
        "for name in face.__all__:\n"
        "    home = importlib.import_module('cell.vision_worker.' + face._HOME[name])\n"
        "    assert getattr(face, name) is getattr(home, name), name\n"
        "print(len(face.__all__))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    import cell.vision_worker as face

    assert int(out.stdout) == len(face.__all__) == len(face._HOME)
