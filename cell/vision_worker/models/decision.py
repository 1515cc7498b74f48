"""The device-level decision "this device holds a battery", and its threshold as a run's manifest holds it.

A device holds a battery when one of its detections (centre on the device; verified scores where a verifier
ships) scores at least the *device score threshold* (:func:`holds_battery`). The threshold is chosen on
validation data by training (:mod:`cell.vision_worker.training.threshold`) and written into the run's
manifest; :func:`manifest_threshold` reads it back, and :mod:`.shipped` applies it to the shipped models.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from cell.vision_worker.models.boxes import Detection

DEFAULT_SCORE_THRESHOLD = 0.25
"""Score from which a prediction counts for precision, recall and Modified Recall (Ultralytics' default), and
the device score threshold where a run's manifest holds none."""


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file (hex): a verifier's manifest names the detector it was trained with, and the
    shipped ONNX graphs the checkpoints they were exported from."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def holds_battery(detections: Iterable[Detection | float], threshold: float) -> bool:
    """True when any of ``detections`` (detections on one device, or their scores) scores ≥ ``threshold``."""
    return any((d.score if isinstance(d, Detection) else float(d)) >= threshold for d in detections)


def manifest_threshold(manifest: Mapping[str, Any]) -> float:
    """The device score threshold a run's manifest holds: ``device_threshold.threshold`` (the full entry
    training writes), else the bare ``device_score_threshold``, else
    :data:`DEFAULT_SCORE_THRESHOLD`."""
    entry = manifest.get("device_threshold")
    if isinstance(entry, Mapping) and "threshold" in entry:
        return float(entry["threshold"])
    return float(manifest.get("device_score_threshold", DEFAULT_SCORE_THRESHOLD))
