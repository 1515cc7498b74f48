"""`cell eval --device-scores`: one row per device, agreeing with the device-level figures."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from cell.config import CellConfig
from cell.run.dataset import make_dataset
from cell.vision_worker.evaluate import evaluate_models
from cell.vision_worker.fusion import detection_rows
from cell.vision_worker.models.detector import Detector
from cell.vision_worker.models.shipped import device_score_threshold, load_shipped, load_shipped_verifier
from cell.vision_worker.training.threshold import device_scores


def test_each_device_gets_a_row_whose_decision_matches_its_top_score_and_the_tpr(tmp_path: Path) -> None:
    make_dataset(CellConfig(), 8, 4242, tmp_path, progress=None)
    detector, segmenter = load_shipped()
    threshold = device_score_threshold()
    rows: list[dict[str, object]] = []
    result = evaluate_models(detector, segmenter, tmp_path, device_threshold=threshold, device_rows=rows,
                             verifier=load_shipped_verifier())
    assert rows and len({r["mask_value"] for r in rows}) == len(rows)
    for r in rows:
        assert r["flagged"] == (float(r["top_score"]) >= threshold)  # type: ignore[arg-type]
        assert (r["top_class"] is None) == (r["top_score"] == 0.0)
    battery = [r for r in rows if r["contains_battery"]]
    assert result.device.tp == sum(1 for r in battery if r["flagged"])
    assert result.device.fp == sum(1 for r in rows if r["flagged"] and not r["contains_battery"])


def test_detection_rows_are_the_inner_three_quarters_but_the_stream_s_first_and_last_edges() -> None:
    assert detection_rows(876) == (109, 767)
    assert detection_rows(876, first=True) == (0, 767)
    assert detection_rows(876, last=True) == (109, 876)
    assert detection_rows(876, first=True, last=True) == (0, 876)


class _OneDetection(Detector):
    """A detector that sees one battery, centred on ``row`` of the window (in the middle column)."""

    def __init__(self, row: int) -> None:
        super().__init__()
        self.row = row

    def forward_window(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        s = self.config.stride
        h, w = -(-x.shape[2] // s), -(-x.shape[3] // s)
        heat = torch.full((x.shape[0], self.config.n_classes, h, w), -10.0)
        reg = torch.zeros(x.shape[0], 4, h, w)
        heat[:, 0, self.row // s, w // 2] = 2.0
        reg[:, :, self.row // s, w // 2] = torch.tensor([0.5, (self.row % s) / s, 0.0, 0.0])
        return heat, reg


def _one_device_stream(root: Path, windows: int = 3, rows: int = 192, cols: int = 384) -> Path:
    """``windows`` windows of one battery-free device that covers them all."""
    for sub in ("images", "masks", "labels"):
        (root / sub).mkdir(parents=True)
    for k in range(windows):
        cv2.imwrite(str(root / "images" / f"{k:05d}.png"), np.full((rows, cols, 3), 128, np.uint8))
        cv2.imwrite(str(root / "masks" / f"{k:05d}.png"), np.ones((rows, cols), np.uint16))
        (root / "labels" / f"{k:05d}.txt").write_text("")
    (root / "devices.json").write_text(json.dumps([{"mask_value": 1, "device_id": 0, "kind": "bracket",
                                                    "contains_battery": False}]))
    return root


def test_a_detection_the_fusion_would_not_take_does_not_flag_a_device(tmp_path: Path) -> None:
    # The fusion takes a detection only within a window's inner three quarters (a battery cut by the edge
    # is seen whole by the neighbouring window); the device decision of `cell eval` and of the threshold
    # choice is the fusion's.
    data = _one_device_stream(tmp_path)
    middle = ["00001"]
    edge, inner = _OneDetection(188).eval(), _OneDetection(96).eval()
    assert device_scores(edge, data, middle) == ([0.0], [False])
    (score,), _ = device_scores(inner, data, middle)
    assert score > 0.8
    assert device_scores(edge, data) == ([pytest.approx(score)], [False])  # the last window takes its bottom
