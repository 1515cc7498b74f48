"""The device score threshold chosen on validation data (the rule: :mod:`cell.vision_worker.models.decision`).

A device holds a battery when one of its detections (centre on the device) scores at least the *device score
threshold* (:func:`cell.vision_worker.models.decision.holds_battery`). :func:`choose_device_threshold` picks
that threshold from per-device scores of a validation split (the highest detection score on each device, 0
where there is none): the threshold that minimises the expected ``miss_cost`` × missed battery devices +
flagged battery-free devices, both counted on kernel-smoothed score distributions. :func:`device_scores`
computes those scores on windows of a dataset from the twin (footprints from the dataset's device masks).
``cell train detector`` runs both on its val split with the best checkpoint and writes the result into its
manifest (``device_threshold``); :func:`cell.vision_worker.models.shipped.device_score_threshold` reads it
back.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cell.vision_worker.dataset import read_window
from cell.vision_worker.fusion import detection_rows
from cell.vision_worker.models.detector import Detector, detect
from cell.vision_worker.models.verifier import Verifier, verify

SCORE_FLOOR = 0.05
"""Lowest score the detector is decoded at for the device decision (and the lowest threshold chosen)."""

SCORE_CEIL = 0.9
"""Highest threshold chosen."""

DEFAULT_MISS_COST = 10.0
"""A battery device let through costs this many battery-free devices pulled (the shredder fire risk)."""


@dataclass(frozen=True)
class DeviceThreshold:
    """A chosen device score threshold and what it gives on the data it was chosen on."""

    threshold: float
    miss_cost: float
    battery_devices: int
    battery_free_devices: int
    missed: int  # battery devices below the threshold
    flagged_free: int  # battery-free devices at or above it
    expected_missed: float  # the same two counts from the smoothed score distributions
    expected_flagged_free: float

    def to_json(self) -> dict[str, Any]:
        """The fields as JSON values."""
        return asdict(self)


def _logit(p: np.ndarray[Any, Any]) -> np.ndarray[Any, Any]:
    q = np.clip(p, 1e-3, 1 - 1e-3)
    out: np.ndarray[Any, Any] = np.log(q / (1 - q))
    return out


def _smoothed_below(z: np.ndarray[Any, Any], grid: np.ndarray[Any, Any], min_bandwidth: float,
                    ) -> np.ndarray[Any, Any]:
    """How many of the logit scores ``z`` lie below each of ``grid``: a Gaussian kernel estimate (Silverman's
    bandwidth, at least ``min_bandwidth``); zeros when ``z`` is empty."""
    if z.size == 0:
        return np.zeros_like(grid)
    h = max(min_bandwidth, 1.06 * float(np.std(z)) * z.size ** -0.2)
    erf = np.frompyfunc(math.erf, 1, 1)
    u = (grid[:, None] - z[None, :]) / (h * math.sqrt(2.0))
    below: np.ndarray[Any, Any] = (0.5 * (1.0 + erf(u).astype(np.float64))).sum(axis=1)
    return below


def choose_device_threshold(scores: Sequence[float], contains_battery: Sequence[bool], *,
                            miss_cost: float = DEFAULT_MISS_COST, floor: float = SCORE_FLOOR,
                            ceil: float = SCORE_CEIL, min_bandwidth: float = 0.2) -> DeviceThreshold:
    """The threshold in [``floor``, ``ceil``] (steps of 0.001) with the least expected cost ``miss_cost`` ×
    missed battery devices + flagged battery-free devices, the two counted on kernel-smoothed score
    distributions (logit scores, Gaussian kernel): a validation split of a hundred devices often separates
    its two kinds with a wide gap, and the smoothing puts the threshold where the cost says — nearer the
    battery-free side the more a miss costs — rather than anywhere in the gap. The lowest of equal minima. A
    threshold so chosen that flags battery-free devices scoring below every battery device it keeps (the
    smoothed tail of widely spread battery scores can reach that low) moves up into the gap between the
    highest of them and the lowest kept battery device (its logit middle): it then keeps the same battery
    devices and flags fewer. Deterministic; raises ValueError on mismatched or empty input."""
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    y = np.asarray(contains_battery, dtype=bool).reshape(-1)
    if s.shape != y.shape or s.size == 0:
        raise ValueError(f"{s.size} scores for {y.size} devices")
    grid = np.round(np.arange(floor, ceil + 5e-4, 1e-3), 3)
    zg, z = _logit(grid), _logit(s)
    missed = _smoothed_below(z[y], zg, min_bandwidth)
    flagged = float((~y).sum()) - _smoothed_below(z[~y], zg, min_bandwidth)
    i = int(np.argmin(miss_cost * missed + flagged))
    t = float(grid[i])
    # Battery-free devices between t and the lowest battery device it keeps are flagged for nothing: no
    # battery device needs a threshold that low. Move into the gap above them (logit midpoint), as far as
    # the grid allows.
    kept, free = s[y & (s >= t)], s[~y & (s >= t)]
    if kept.size and free.size and free.min() < kept.min():
        top_free = float(free[free < kept.min()].max())
        z_free, z_kept = _logit(np.array([top_free, float(kept.min())]))
        mid = 1.0 / (1.0 + math.exp(-0.5 * float(z_free + z_kept)))
        above = grid[(grid > top_free) & (grid <= kept.min())]
        if above.size:
            i = int(np.argmin(np.abs(grid - np.clip(mid, above.min(), above.max()))))
            t = float(grid[i])
    return DeviceThreshold(threshold=t, miss_cost=miss_cost, battery_devices=int(y.sum()),
                           battery_free_devices=int((~y).sum()), missed=int(np.count_nonzero(y & (s < t))),
                           flagged_free=int(np.count_nonzero(~y & (s >= t))),
                           expected_missed=round(float(missed[i]), 4),
                           expected_flagged_free=round(float(flagged[i]), 4))


@torch.no_grad()
def device_scores(detector: Detector, data: str | Path, names: Sequence[str] | None = None,
                  devices: Iterable[int] | None = None, verifier: Verifier | None = None,
                  ) -> tuple[list[float], list[bool]]:
    """Per device seen in the windows ``names`` of the dataset ``data`` (all windows when None), or only the
    ``devices`` among them (device ids): the highest score of a detection whose centre lies on the device's
    footprint (its ground-truth mask) within the rows of its window the fusion takes detections from
    (:func:`~cell.vision_worker.fusion.detection_rows`; the dataset's windows are one stream), 0 without one,
    and whether it holds a battery (``devices.json``).
    Devices in order of their mask value. Give ``devices`` when ``names`` is a split: a window of the val
    split may show the edge of a training device, whose battery lies in a window left out. With a
    ``verifier``, the scores are the verified scores (:func:`~cell.vision_worker.models.verifier.verify`)."""
    root = Path(data)
    stream = sorted(p.stem for p in (root / "images").glob("*.png"))
    if names is None:
        names = stream
    holds = {int(d["mask_value"]): bool(d["contains_battery"])
             for d in json.loads((root / "devices.json").read_text())}
    keep = None if devices is None else {int(d) + 1 for d in devices}  # mask value = device id + 1
    best: dict[int, float] = {}
    for name in names:
        image, _boxes, mask = read_window(root, name)
        dets = verify(verifier, image, detect(detector, image, threshold=SCORE_FLOOR))
        lo, hi = detection_rows(mask.shape[0], first=name == stream[0], last=name == stream[-1])
        for dev in np.unique(mask[mask > 0]).tolist():
            best.setdefault(int(dev), 0.0)
        for d in dets:
            r, c = int((d.y0 + d.y1) / 2), int((d.x0 + d.x1) / 2)
            if lo <= r < hi and 0 <= c < mask.shape[1] and mask[r, c]:
                key = int(mask[r, c])
                best[key] = max(best[key], d.score)
    keys = [k for k in sorted(best) if keep is None or k in keep]
    return [best[k] for k in keys], [holds[k] for k in keys]


def calibrate_device_threshold(detector: Detector, data: str | Path, names: Sequence[str],
                               devices: Iterable[int] | None = None, *,
                               miss_cost: float = DEFAULT_MISS_COST, verifier: Verifier | None = None,
                               ) -> DeviceThreshold | None:
    """:func:`choose_device_threshold` on :func:`device_scores` of ``names`` and ``devices`` (a val split);
    None when those windows show none of the devices (a shrunk run's few val windows may not)."""
    scores, truth = device_scores(detector, data, names, devices, verifier)
    return choose_device_threshold(scores, truth, miss_cost=miss_cost) if scores else None
