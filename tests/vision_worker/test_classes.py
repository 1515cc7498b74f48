"""One battery-class list: the job format's, which the detector, the metrics and the twin's labels follow."""

from __future__ import annotations

import ast
from pathlib import Path

from cell.io.links.jobs import BATTERY_CLASSES
from cell.sim.xray.devices import BATTERY_LABELS, CELL_CLASS
from cell.vision_worker.models.detector import N_CLASSES, DetectorConfig
from cell.vision_worker.models.shipped import shipped_manifest

ROOT = Path(__file__).resolve().parents[2]


def test_the_detector_has_one_heat_map_per_class_of_the_job_format() -> None:
    assert N_CLASSES == DetectorConfig().n_classes == len(BATTERY_CLASSES) == 4
    assert shipped_manifest("detector")["model_config"]["n_classes"] == len(BATTERY_CLASSES)


def test_the_twin_labels_its_batteries_with_the_job_format_s_classes() -> None:
    assert set(CELL_CLASS.values()) == set(BATTERY_CLASSES)
    assert {cls for cls, _, most in BATTERY_LABELS.values() if most} <= set(BATTERY_CLASSES)


def test_the_class_names_are_written_out_once() -> None:
    """No module but the job format's spells the list out (a tuple or list literal of the four names)."""
    names = set(BATTERY_CLASSES)
    where = []
    for pkg in ("cell", "hmi_cli"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Tuple | ast.List) and names <= {
                        e.value for e in node.elts if isinstance(e, ast.Constant)}:
                    where.append(path.relative_to(ROOT).as_posix())
    assert where == ["cell/io/links/jobs.py"]
