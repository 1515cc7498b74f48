"""A dataset directory as ``cell dataset make`` (:mod:`cell.run.dataset`) writes it, read back.

The directory holds ``images/<name>.png`` (RGB: HE, TE, dual-energy ratio, 8 bit), ``labels/<name>.txt``
(YOLO boxes: class, centre and size as fractions of the window), ``masks/<name>.png`` (uint16 device ids:
mask value = device id + 1), ``devices.json`` (per device its mask value and whether it holds a battery) and
``split.json`` (device-disjoint train / val window lists). Training (:mod:`cell.vision_worker.training`) and
``cell eval`` (:mod:`cell.vision_worker.evaluate`) read it; the worker never does. COCO and YOLO sets (a
labelling tool's) are converted to such a directory by :mod:`cell.vision_worker.formats` (decision 0020).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

F32 = NDArray[np.float32]


def read_split(root: str | Path) -> tuple[list[str], list[str]]:
    """(train, val) window names of a dataset directory, from its ``split.json``."""
    split = json.loads((Path(root) / "split.json").read_text())
    return list(split["train"]), list(split["val"])


def read_window(root: str | Path, name: str) -> tuple[NDArray[np.uint8], F32, NDArray[np.uint16]]:
    """One window at full resolution: RGB image (H, W, 3) uint8 (HE, TE, ratio), boxes (n, 5) = class,
    x0, y0, x1, y1 in window pixels, and the uint16 device-id mask."""
    root = Path(root)
    bgr = cv2.imread(str(root / "images" / f"{name}.png"), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FileNotFoundError(root / "images" / f"{name}.png")
    image: NDArray[np.uint8] = np.ascontiguousarray(bgr[..., ::-1], dtype=np.uint8)
    mask = cv2.imread(str(root / "masks" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
    rows, cols = image.shape[:2]
    boxes = []
    for line in (root / "labels" / f"{name}.txt").read_text().splitlines():
        if line.strip():
            c, cx, cy, w, h = (float(v) for v in line.split())
            boxes.append((c, (cx - w / 2) * cols, (cy - h / 2) * rows, (cx + w / 2) * cols, (cy + h / 2) * rows))
    return image, np.asarray(boxes, np.float32).reshape(-1, 5), np.asarray(mask, np.uint16)
