"""`cell eval`: the models on a held-out dataset, in the layout of the paper's Table I.

The CLI writes a fresh dataset from the twin (``--devices N --seed S``: a seed not used for training gives
devices never seen in training) unless given one; every window goes through the detector and the
segmenter, and :func:`cell.vision_worker.metrics.evaluate` gives the figures. The device-level decision "contains a
battery" is taken per ground-truth device: yes when a detection at or above the *device* score threshold
(the one the detector's manifest holds, chosen on its val split: :mod:`cell.vision_worker.training.threshold`)
has its centre on the device's *predicted* mask, inside the device's ground-truth footprint, within the rows
of its window the fusion takes detections from (:func:`~cell.vision_worker.fusion.detection_rows`: the inner
three quarters; a dataset's windows are one stream) — the segmenter finds the device, the detector the
battery, as the fusion does (issue #7 joins them into jobs).

The detector is decoded down to :data:`DECODE_THRESHOLD`, so that COCO's AP sees the low-score end of the
precision-recall curve (as Ultralytics' ``val`` decodes at 0.001); precision, recall and Modified Recall
count only detections at or above ``score_threshold``.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from cell.io.links.jobs import BATTERY_CLASSES
from cell.vision_worker.dataset import read_window
from cell.vision_worker.fusion import detection_rows
from cell.vision_worker.inference import torch_networks
from cell.vision_worker.metrics import Boxes, VisionMetrics, evaluate
from cell.vision_worker.models.boxes import decode
from cell.vision_worker.models.decision import DEFAULT_SCORE_THRESHOLD
from cell.vision_worker.models.detector import Detector, detect
from cell.vision_worker.models.regions import OpenBeltSkip, by_regions, content_regions
from cell.vision_worker.models.unet import UNet, segment
from cell.vision_worker.models.verifier import Verifier, verify

DECODE_THRESHOLD = 0.05
"""Lowest detection score ``cell eval`` decodes (for mAP); below every operating threshold."""


def evaluate_models(detector: Detector, segmenter: UNet, data: str | Path, *,
                    score_threshold: float = DEFAULT_SCORE_THRESHOLD, device_threshold: float | None = None,
                    sample_png: str | Path | None = None, device_rows: list[dict[str, Any]] | None = None,
                    verifier: Verifier | None = None, skip: OpenBeltSkip | None = None) -> VisionMetrics:
    """Figures of the models on the dataset directory ``data`` (written by ``cell dataset make``); the
    device decision at ``device_threshold`` (None: ``score_threshold``), on the verified scores when a
    ``verifier`` is given (the box figures stay the detector's own). With ``skip`` the networks see only the
    parts of each window that hold something, as the worker runs them (``[vision] skip_open_belt``,
    :mod:`cell.vision_worker.models.regions`); without, every window whole.

    ``device_rows``, if given, receives one row per device: its id, kind, whether it holds a battery, the
    top score of a detection on its footprint and that detection's class, and the decision.
    """
    dev_threshold = score_threshold if device_threshold is None else device_threshold
    # A verified score √(s·p) reaches the device threshold t only where the detector's s ≥ t².
    decode_at = min(DECODE_THRESHOLD, score_threshold, dev_threshold ** 2 if verifier else dev_threshold)
    root = Path(data)
    names = sorted(p.stem for p in (root / "images").glob("*.png"))
    listed = {int(d["mask_value"]): d for d in json.loads((root / "devices.json").read_text())}
    holds = {k: bool(d["contains_battery"]) for k, d in listed.items()}
    top: dict[int, tuple[float, int]] = {}
    gts, preds, gt_masks, pred_masks = [], [], [], []
    found: dict[int, bool] = {}
    samples: list[np.ndarray[Any, Any]] = []
    for n, name in enumerate(names):
        image, boxes, mask = read_window(root, name)
        lo, hi = detection_rows(mask.shape[0], first=n == 0, last=n == len(names) - 1)
        gts.append(Boxes(boxes[:, 1:5], boxes[:, 0].astype(np.int64)))
        if skip is None:
            dets = detect(detector, image, threshold=decode_at)
            pm = segment(segmenter, image)
        else:
            heat, reg, pm = by_regions(image, content_regions(image, skip),
                                       lambda part: torch_networks(detector, segmenter, part), detector.config.stride)
            dets = decode(heat, reg, detector.config.stride, size=(image.shape[0], image.shape[1]),
                          threshold=decode_at)[0]
        preds.append(Boxes([[d.x0, d.y0, d.x1, d.y1] for d in dets], [d.cls for d in dets],
                           [d.score for d in dets]) if dets else Boxes.empty(prediction=True))
        on_device = verify(verifier, image, dets)
        gt_masks.append(mask > 0)
        pred_masks.append(pm)
        # Which devices the models say hold a battery (the truth is the dataset's devices.json).
        for dev_id in np.unique(mask[mask > 0]):
            key = int(dev_id)
            inside = mask == dev_id
            hit = False
            for d in on_device:
                r, c = int((d.y0 + d.y1) / 2), int((d.x0 + d.x1) / 2)
                if not (lo <= r < hi and 0 <= c < mask.shape[1] and inside[r, c] and pm[r, c]):
                    continue
                if d.score > top.get(key, (-1.0, -1))[0]:
                    top[key] = (float(d.score), int(d.cls))
                hit = hit or d.score >= dev_threshold
            found[key] = found.get(key, False) or hit
        if len(samples) < 6:
            samples.append(_annotate(image, dets, pm, score_threshold))
    keys = sorted(found)
    if device_rows is not None:
        for k in keys:
            score, cls = top.get(k, (0.0, -1))
            device_rows.append({"mask_value": k, "device_id": listed[k].get("device_id"),
                                "kind": listed[k].get("kind"), "contains_battery": holds[k],
                                "top_score": round(score, 4), "top_class": BATTERY_CLASSES[cls] if cls >= 0 else None,
                                "flagged": found[k]})
    result = evaluate(gts, preds, [holds[k] for k in keys], [found[k] for k in keys], gt_masks, pred_masks,
                      score_threshold=score_threshold)
    if not any(m.any() for m in gt_masks):  # a set without device masks (a labelling tool's boxes only)
        result = replace(result, mask_iou=None)
    if sample_png is not None and samples:
        rows = [np.hstack(samples[i:i + 2]) for i in range(0, len(samples) - len(samples) % 2 or 1, 2)]
        cv2.imwrite(str(sample_png), np.vstack(rows)[..., ::-1])
    return result


def _annotate(image: np.ndarray[Any, Any], dets: list[Any], mask: np.ndarray[Any, Any], threshold: float
              ) -> np.ndarray[Any, Any]:
    he = cv2.cvtColor(image[..., 0], cv2.COLOR_GRAY2RGB)
    overlay = he.copy()
    overlay[mask] = (0.6 * overlay[mask] + 0.4 * np.array([60, 160, 255])).astype(np.uint8)
    colours = ((255, 60, 60), (60, 200, 60), (60, 120, 255), (230, 180, 0))
    for d in dets:
        if d.score >= threshold:
            cv2.rectangle(overlay, (int(d.x0), int(d.y0)), (int(d.x1), int(d.y1)), colours[d.cls], 3)
    return cv2.resize(overlay, (overlay.shape[1] // 3, overlay.shape[0] // 3))


def write_json(result: VisionMetrics, path: str | Path, about: dict[str, Any] | None = None) -> None:
    """The figures as the issue names them, and what ``about`` says of them (which models, which belt)."""
    Path(path).write_text(json.dumps({**result.to_json(), **(about or {})}, indent=1))
