"""The battery verifier: a second look, at full resolution, at each detection the device decision rests on.

The detector sees a window area-reduced by 4 (its ``scale``): a transformer core's copper-filled windows or a
coin cell's outline under a key fob's steel blade are a pixel or two there, and a dense steel block reads
as a battery. The verifier takes a square crop of the *full-resolution* window around each detection (the
box and half as much again around it, resized to ``crop_px``), with the box's size, and says how likely the
detection lies on a battery. The device decision then uses the *verified score* √(detector score ×
verifier probability) (decision 0013): a detection counts only when both models agree.

Here are the network, the crops it sees and the verified scores; its training (candidates mined from the
detector on a dataset, the fit, the pair's threshold) is :mod:`cell.vision_worker.training.verifier`'s.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor, nn

from cell.vision_worker.models.boxes import Detection
from cell.vision_worker.models.crops import F32, U8, VerifierConfig, crop_box, crops_of, size_features, verified_score

__all__ = ["F32", "U8", "Verifier", "VerifierConfig", "battery_probabilities", "crop_box", "crops_of",
           "crops_to_tensor", "size_features", "verified_score", "verify"]

class Verifier(nn.Module):
    """Crops (N, C, S, S) in 0..1 and box sizes (N, 2) (:func:`size_features`) → logits (N,) of "on a
    battery"."""

    def __init__(self, config: VerifierConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or VerifierConfig()
        w = config.width
        chans = [config.in_channels, w, 2 * w, 4 * w, 4 * w]
        stages = []
        for i, (a, b) in enumerate(itertools.pairwise(chans)):
            stages.append(nn.Sequential(
                nn.Conv2d(a, b, 3, 1 if i == 0 else 2, 1, bias=False), nn.BatchNorm2d(b), nn.ReLU(inplace=True),
                nn.Conv2d(b, b, 3, 2 if i == 0 else 1, 1, bias=False), nn.BatchNorm2d(b), nn.ReLU(inplace=True)))
        self.features = nn.Sequential(*stages)
        self.head = nn.Sequential(nn.Linear(4 * w + 2, 32), nn.ReLU(inplace=True), nn.Linear(32, 1))

    def forward(self, crops: Tensor, sizes: Tensor) -> Tensor:
        h = self.features(crops).mean(dim=(2, 3))
        out: Tensor = self.head(torch.cat([h, sizes], dim=1))[:, 0]
        return out


def crops_to_tensor(crops: U8) -> Tensor:
    """Crops (N, S, S, C) uint8 as the network takes them: (N, C, S, S) float32 in 0..1."""
    return torch.from_numpy(np.ascontiguousarray(crops)).permute(0, 3, 1, 2).float().div_(255.0)


@torch.no_grad()
def battery_probabilities(verifier: Verifier, image: U8, boxes: Sequence[Sequence[float]]) -> F32:
    """The verifier's probability, per box on ``image`` (H, W, C) uint8, that it lies on a battery."""
    if not boxes:
        return np.zeros(0, np.float32)
    verifier.eval()
    crops, sizes = crops_of(image, boxes, verifier.config)
    p: F32 = torch.sigmoid(verifier(crops_to_tensor(crops), torch.from_numpy(sizes))).numpy().astype(np.float32)
    return p


def verify(verifier: Verifier | None, image: U8, detections: Sequence[Detection]) -> list[Detection]:
    """``detections`` on ``image`` with their scores replaced by the verified scores (same boxes, same
    order); unchanged when ``verifier`` is None."""
    if verifier is None or not detections:
        return list(detections)
    p = battery_probabilities(verifier, image, [(d.x0, d.y0, d.x1, d.y1) for d in detections])
    return [Detection(d.cls, verified_score(d.score, float(q)), d.x0, d.y0, d.x1, d.y1)
            for d, q in zip(detections, p, strict=True)]
