"""`cell eval --device-scores`: one row per device, agreeing with the device-level figures."""

from __future__ import annotations

from pathlib import Path

from cell.config import CellConfig
from cell.datasets import make_dataset
from cell.vision_worker.evaluate import evaluate_models
from cell.vision_worker.models.shipped import device_score_threshold, load_shipped


def test_each_device_gets_a_row_whose_decision_matches_its_top_score_and_the_tpr(tmp_path: Path) -> None:
    make_dataset(CellConfig(), 8, 4242, tmp_path, progress=None)
    detector, segmenter = load_shipped()
    threshold = device_score_threshold()
    rows: list[dict[str, object]] = []
    result = evaluate_models(detector, segmenter, tmp_path, device_threshold=threshold, device_rows=rows)
    assert rows and len({r["mask_value"] for r in rows}) == len(rows)
    for r in rows:
        assert r["flagged"] == (float(r["top_score"]) >= threshold)  # type: ignore[arg-type]
        assert (r["top_class"] is None) == (r["top_score"] == 0.0)
    battery = [r for r in rows if r["contains_battery"]]
    assert result.device.tp == sum(1 for r in battery if r["flagged"])
    assert result.device.fp == sum(1 for r in rows if r["flagged"] and not r["contains_battery"])
