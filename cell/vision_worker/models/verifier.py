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
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from cell.vision_worker.models.detector import Detection

U8 = NDArray[np.uint8]
F32 = NDArray[np.float32]


@dataclass(frozen=True)
class VerifierConfig:
    """Crop geometry and width of the verifier (stored in its checkpoint)."""

    crop_px: int = 64  # side of the square crop the network sees
    context: float = 1.5  # crop side = context × the box's longer side + 2 × margin_px (window pixels)
    margin_px: float = 6.0
    min_side_px: float = 32.0
    width: int = 16  # channels of the first stage; 2×, 4×, 4× in the next three
    in_channels: int = 3


class Verifier(nn.Module):
    """Crops (N, C, S, S) in 0..1 and box sizes (N, 2) (:func:`size_features`) → logits (N,) of "on a
    battery"."""

    def __init__(self, config: VerifierConfig = VerifierConfig()) -> None:
        super().__init__()
        self.config = config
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


def size_features(wh_px: F32) -> F32:
    """Box widths and heights (N, 2) in window pixels → the verifier's size input: log(side / 64 px)."""
    out: F32 = np.log(np.maximum(np.asarray(wh_px, np.float32).reshape(-1, 2), 1.0) / 64.0).astype(np.float32)
    return out


def crop_box(image: U8, box: Sequence[float], config: VerifierConfig = VerifierConfig()) -> U8:
    """The square crop of ``image`` (H, W, C) around ``box`` (x0, y0, x1, y1, window pixels) that the verifier
    sees: centred on the box, side context × its longer side + 2 × margin (at least ``min_side_px``), the
    window's edge pixels repeated where the square leaves it, resized to ``crop_px`` (area interpolation)."""
    x0, y0, x1, y1 = (float(v) for v in box[:4])
    side = max(config.min_side_px, config.context * max(x1 - x0, y1 - y0, 1.0) + 2 * config.margin_px)
    n = max(2, round(side))
    left, top = round((x0 + x1) / 2 - n / 2), round((y0 + y1) / 2 - n / 2)
    rows, cols = image.shape[:2]
    ys = np.clip(np.arange(top, top + n), 0, rows - 1)
    xs = np.clip(np.arange(left, left + n), 0, cols - 1)
    patch = image[ys[:, None], xs[None, :]]
    out = np.asarray(cv2.resize(patch, (config.crop_px, config.crop_px), interpolation=cv2.INTER_AREA), np.uint8)
    return out.reshape(config.crop_px, config.crop_px, -1)


def crops_of(image: U8, boxes: Sequence[Sequence[float]], config: VerifierConfig = VerifierConfig()
             ) -> tuple[U8, F32]:
    """Crops (N, S, S, C) uint8 and size features (N, 2) of ``boxes`` on ``image``."""
    c = image.shape[2] if image.ndim == 3 else 1
    if not boxes:
        return (np.zeros((0, config.crop_px, config.crop_px, c), np.uint8), np.zeros((0, 2), np.float32))
    crops = np.stack([crop_box(image, b, config) for b in boxes])
    wh = np.array([[b[2] - b[0], b[3] - b[1]] for b in boxes], np.float32)
    return crops, size_features(wh)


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


def verified_score(detector_score: float, probability: float) -> float:
    """√(detector score × verifier probability): in [0, 1], rising in both, high only where both are."""
    return math.sqrt(max(0.0, detector_score) * max(0.0, probability))


def verify(verifier: Verifier | None, image: U8, detections: Sequence[Detection]) -> list[Detection]:
    """``detections`` on ``image`` with their scores replaced by the verified scores (same boxes, same
    order); unchanged when ``verifier`` is None."""
    if verifier is None or not detections:
        return list(detections)
    p = battery_probabilities(verifier, image, [(d.x0, d.y0, d.x1, d.y1) for d in detections])
    return [Detection(d.cls, verified_score(d.score, float(q)), d.x0, d.y0, d.x1, d.y1)
            for d, q in zip(detections, p, strict=True)]
