"""The device-level decision "this device holds a battery", and its threshold as a run's manifest holds it.

A device holds a battery when one of its detections (centre on the device; verified scores where a verifier
ships) scores at least the *device score threshold* (:func:`holds_battery`). The threshold is chosen on
validation data by training (:mod:`cell.vision_worker.training.threshold`) and written into the run's
manifest; :func:`manifest_threshold` reads it back, and :mod:`.shipped` applies it to the shipped models.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from cell.vision_worker.metrics import DEFAULT_SCORE_THRESHOLD
from cell.vision_worker.models.detector import Detection


def holds_battery(detections: Iterable[Detection | float], threshold: float) -> bool:
    """True when any of ``detections`` (detections on one device, or their scores) scores ≥ ``threshold``."""
    return any((d.score if isinstance(d, Detection) else float(d)) >= threshold for d in detections)


def manifest_threshold(manifest: Mapping[str, Any]) -> float:
    """The device score threshold a run's manifest holds: ``device_threshold.threshold`` (the full entry
    training writes), else the bare ``device_score_threshold``, else
    :data:`~cell.vision_worker.metrics.DEFAULT_SCORE_THRESHOLD`."""
    entry = manifest.get("device_threshold")
    if isinstance(entry, Mapping) and "threshold" in entry:
        return float(entry["threshold"])
    return float(manifest.get("device_score_threshold", DEFAULT_SCORE_THRESHOLD))
