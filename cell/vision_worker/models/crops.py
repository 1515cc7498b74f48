"""What the battery verifier sees, in numpy: the full-resolution crop round a detection and its size, and the
verified score (decision 0013). The network is :mod:`.verifier`'s; the worker runs it in ONNX Runtime on these
crops without torch."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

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
    r0, r1, c0, c1 = max(top, 0), min(top + n, rows), max(left, 0), min(left + n, cols)
    if r0 < r1 and c0 < c1:  # the part inside the window, its edge pixels repeated outside (a slice, not a gather)
        patch = image[r0:r1, c0:c1]
        if (r0, r1, c0, c1) != (top, top + n, left, left + n):
            patch = np.asarray(cv2.copyMakeBorder(np.ascontiguousarray(patch), r0 - top, top + n - r1, c0 - left,
                                                  left + n - c1, cv2.BORDER_REPLICATE), np.uint8)
    else:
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


def verified_score(detector_score: float, probability: float) -> float:
    """√(detector score × verifier probability): in [0, 1], rising in both, high only where both are."""
    return math.sqrt(max(0.0, detector_score) * max(0.0, probability))
