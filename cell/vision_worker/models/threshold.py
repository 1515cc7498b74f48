"""The device-level decision "this device holds a battery", and its score threshold chosen on validation data.

A device holds a battery when one of its detections (centre on the device) scores at least the *device score
threshold*. :func:`choose_device_threshold` picks that threshold from per-device scores of a validation split
(the highest detection score on each device, 0 where there is none): the threshold that minimises
``miss_cost`` × missed battery devices + flagged battery-free devices, placed in the middle of the widest
score gap among the equally good ones, so that it sits as far as the data allow from the devices on either
side. :func:`device_scores` computes those scores on windows of a dataset from the twin (footprints from the
dataset's device masks). ``cell train detector`` runs both on its val split with the best checkpoint and
writes the result into its manifest (``device_threshold``); :func:`cell.vision_worker.models.shipped.
device_score_threshold` reads it back.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cell.vision_worker.models.data import read_window
from cell.vision_worker.models.detector import Detection, Detector, detect

SCORE_FLOOR = 0.05
"""Lowest score the detector is decoded at for the device decision (and the lowest threshold chosen)."""

SCORE_CEIL = 0.9
"""Highest threshold chosen."""

DEFAULT_MISS_COST = 10.0
"""A battery device let through costs this many battery-free devices pulled (the shredder fire risk)."""


def holds_battery(detections: Iterable[Detection | float], threshold: float) -> bool:
    """True when any of ``detections`` (detections on one device, or their scores) scores ≥ ``threshold``."""
    return any((d.score if isinstance(d, Detection) else float(d)) >= threshold for d in detections)


@dataclass(frozen=True)
class DeviceThreshold:
    """A chosen device score threshold and what it gives on the data it was chosen on."""

    threshold: float
    miss_cost: float
    battery_devices: int
    battery_free_devices: int
    missed: int  # battery devices below the threshold
    flagged_free: int  # battery-free devices at or above it
    gap: tuple[float, float]  # the scores on either side of the threshold

    def to_json(self) -> dict[str, Any]:
        """The fields as JSON values."""
        return asdict(self)


def choose_device_threshold(scores: Sequence[float], contains_battery: Sequence[bool], *,
                            miss_cost: float = DEFAULT_MISS_COST, floor: float = SCORE_FLOOR,
                            ceil: float = SCORE_CEIL) -> DeviceThreshold:
    """The threshold in [``floor``, ``ceil``] with the least ``miss_cost`` × misses + false alarms on
    ``scores`` (one per device, with its truth); among equally good ones the middle of the widest gap
    between neighbouring scores. Deterministic; raises ValueError on mismatched or empty input."""
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    y = np.asarray(contains_battery, dtype=bool).reshape(-1)
    if s.shape != y.shape or s.size == 0:
        raise ValueError(f"{s.size} scores for {y.size} devices")
    edges = np.unique(np.concatenate([[floor, ceil], s.clip(floor, ceil)]))
    best: tuple[float, float, float, float, float] | None = None  # (cost, -gap, t, lo, hi)
    for lo, hi in itertools.pairwise(edges.tolist()):
        t = (lo + hi) / 2.0
        missed = int(np.count_nonzero(y & (s < t)))
        flagged = int(np.count_nonzero(~y & (s >= t)))
        key = (miss_cost * missed + flagged, -(hi - lo), t, float(lo), float(hi))
        if best is None or key < best:
            best = key
    assert best is not None
    t, lo, hi = best[2], best[3], best[4]
    return DeviceThreshold(threshold=round(float(t), 4), miss_cost=miss_cost, battery_devices=int(y.sum()),
                           battery_free_devices=int((~y).sum()), missed=int(np.count_nonzero(y & (s < t))),
                           flagged_free=int(np.count_nonzero(~y & (s >= t))), gap=(lo, hi))


@torch.no_grad()
def device_scores(detector: Detector, data: str | Path, names: Sequence[str] | None = None,
                  ) -> tuple[list[float], list[bool]]:
    """Per device seen in the windows ``names`` of the dataset ``data`` (all windows when None): the highest
    score of a detection whose centre lies on the device's footprint (its ground-truth mask), 0 without
    one, and whether it holds a battery (``devices.json``). Devices in order of their mask value."""
    root = Path(data)
    if names is None:
        names = sorted(p.stem for p in (root / "images").glob("*.png"))
    holds = {int(d["mask_value"]): bool(d["contains_battery"])
             for d in json.loads((root / "devices.json").read_text())}
    best: dict[int, float] = {}
    for name in names:
        image, _boxes, mask = read_window(root, name)
        dets = detect(detector, image, threshold=SCORE_FLOOR)
        for dev in np.unique(mask[mask > 0]).tolist():
            best.setdefault(int(dev), 0.0)
        for d in dets:
            r, c = int((d.y0 + d.y1) / 2), int((d.x0 + d.x1) / 2)
            if 0 <= r < mask.shape[0] and 0 <= c < mask.shape[1] and mask[r, c]:
                key = int(mask[r, c])
                best[key] = max(best[key], d.score)
    keys = sorted(best)
    return [best[k] for k in keys], [holds[k] for k in keys]


def calibrate_device_threshold(detector: Detector, data: str | Path, names: Sequence[str], *,
                               miss_cost: float = DEFAULT_MISS_COST) -> DeviceThreshold:
    """:func:`choose_device_threshold` on :func:`device_scores` of ``names`` (a validation split)."""
    scores, truth = device_scores(detector, data, names)
    return choose_device_threshold(scores, truth, miss_cost=miss_cost)
