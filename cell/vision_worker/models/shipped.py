"""The models that ship with the cell: checkpoints of `cell train`, with the manifests of their runs.

``shipped/detector.pt`` and ``shipped/segmenter.pt`` (with ``*.manifest.json`` beside them) are what the vision
worker and ``cell eval`` load when given nothing else. The manifests say how each was made (the training
config, the dataset's seed and size, the code version) and what it achieved; the detector's also holds the
device score threshold chosen on its validation split (:mod:`.threshold`).

The vision worker decides "this device holds a battery" with :func:`device_holds_battery` (detections whose
centre lies on the device, and the shipped threshold of :func:`device_score_threshold`).
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from cell.vision_worker.metrics import DEFAULT_SCORE_THRESHOLD
from cell.vision_worker.models.detector import Detection, Detector
from cell.vision_worker.models.threshold import holds_battery
from cell.vision_worker.models.train import load_detector, load_segmenter
from cell.vision_worker.models.unet import UNet

SHIPPED = Path(__file__).with_name("shipped")


def shipped_path(kind: str) -> Path:
    """The checkpoint of ``kind`` ("detector" or "segmenter"); FileNotFoundError says what is missing."""
    path = SHIPPED / f"{kind}.pt"
    if not path.exists():
        raise FileNotFoundError(f"no shipped {kind} at {path}: train one with `cell train {kind}`")
    return path


def shipped_manifest(kind: str) -> dict[str, Any]:
    """The manifest of the shipped ``kind``."""
    manifest: dict[str, Any] = json.loads((SHIPPED / f"{kind}.manifest.json").read_text())
    return manifest


def load_shipped() -> tuple[Detector, UNet]:
    """The shipped detector and segmenter, in eval mode."""
    return load_detector(shipped_path("detector")), load_segmenter(shipped_path("segmenter"))


def _manifest_of(checkpoint: str | Path) -> Path | None:
    """The manifest beside a checkpoint: ``<stem>.manifest.json`` (shipped) or the run's ``manifest.json``."""
    path = Path(checkpoint)
    for candidate in (path.with_name(f"{path.stem}.manifest.json"), path.with_name("manifest.json")):
        if candidate.exists():
            return candidate
    return None


def device_score_threshold(checkpoint: str | Path | None = None) -> float:
    """The detection score from which a device counts as holding a battery: ``device_threshold.threshold``
    in the manifest of ``checkpoint`` (None: the shipped detector), chosen on the val split by ``cell train
    detector``; :data:`~cell.vision_worker.metrics.DEFAULT_SCORE_THRESHOLD` when the manifest has none."""
    manifest = _manifest_of(shipped_path("detector") if checkpoint is None else checkpoint)
    if manifest is None:
        return DEFAULT_SCORE_THRESHOLD
    m = json.loads(manifest.read_text())
    entry = m.get("device_threshold")
    if isinstance(entry, dict) and "threshold" in entry:
        return float(entry["threshold"])
    return float(m.get("device_score_threshold", DEFAULT_SCORE_THRESHOLD))


def device_holds_battery(detections: Iterable[Detection | float], threshold: float | None = None) -> bool:
    """Whether a device holds a battery, from the detections whose centre lies on it (or their scores):
    any at or above ``threshold`` (None: :func:`device_score_threshold` of the shipped detector). Decode the
    detector at a threshold no higher than this one (``detect(..., threshold=...)``)."""
    return holds_battery(detections, device_score_threshold() if threshold is None else threshold)
