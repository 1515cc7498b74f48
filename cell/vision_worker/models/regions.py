"""Only where something lies: the parts of a window the models run on, and their outputs put back together.

Most of a belt is empty: on the twin's default belt devices cover about 3 % of a window's pixels and one
box round all of them about 22 % (issue #20). The detector and the segmenter are fully convolutional, so
they may run on the parts of a window that hold something — each with a margin of open belt round it — and
their outputs go back into window-sized maps. Open belt reads 255 in the 8-bit channels (transmission 1);
a pixel holds something where its HE or TE channel reads ``level`` or more below that.

The window is cut on a grid of :data:`BLOCK_PX` pixels, so that every part starts where the models' own
grids start in a whole window (the detector reduces by 4 and pads to 16 reduced pixels, the segmenter by 4
and then pools three times): inside a part, away from its edges, the models compute what they compute on the
whole window. Pure numpy and OpenCV; no torch.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from cell.config.schema import VisionConfig
from cell.io.links.jobs import BATTERY_CLASSES
from cell.vision_worker.models.masks import device_mask

BLOCK_PX = 64
"""Side of the grid a window is cut on (window pixels): a multiple of the detector's 64-pixel and the
segmenter's 32-pixel grids."""

HEAT_FLOOR = -60.0
"""The heat logit of a cell no part covered: a score of 0 (open belt holds no battery)."""

Region = tuple[int, int, int, int]
"""Rows ``r0:r1`` and columns ``c0:c1`` of a window."""


CELL_PX = 4
"""The side of the cells a window's darkness is averaged over before it is judged (the models' own first
reduction): a cell's mean lies far inside the open belt's photon noise, where single pixels do not."""


@dataclass(frozen=True)
class OpenBeltSkip:
    """Where the models need not run (from ``CellConfig.vision``: :func:`open_belt_skip`; its defaults are
    the ``[vision]`` section's).

    ``level``: 8-bit levels below open belt (255) from which a 4 × 4 cell's mean holds something (1 level ≈
    2.4 % of attenuation; the twin's open belt, worn and drifting included, stays under 1.3 levels in 99.9 %
    of its cells); ``min_cells``: cells of a 64-pixel block that must hold something for the block to count (a
    bad pixel or a speck of dirt does not); ``margin_px``: open belt kept round what a part holds, rounded up
    to whole blocks.
    """

    level: float
    min_cells: int
    margin_px: int

    def __post_init__(self) -> None:
        if not 0.0 < self.level < 255.0:
            raise ValueError(f"level must lie in (0, 255) 8-bit levels, not {self.level}")
        cells = (BLOCK_PX // CELL_PX) ** 2
        if not 1 <= self.min_cells <= cells:
            raise ValueError(f"min_cells must be 1..{cells}, not {self.min_cells}")
        if self.margin_px < 0:
            raise ValueError(f"margin_px must be ≥ 0, not {self.margin_px}")


def open_belt_skip(vision: VisionConfig) -> OpenBeltSkip | None:
    """The ``[vision]`` section's skipping settings; None where ``skip_open_belt`` is off."""
    if not vision.skip_open_belt:
        return None
    return OpenBeltSkip(vision.open_belt_level, vision.open_belt_min_cells, vision.open_belt_margin_px)


def occupied_blocks(image: NDArray[np.uint8], skip: OpenBeltSkip) -> NDArray[np.bool_]:
    """The blocks (⌈H/64⌉, ⌈W/64⌉) of an (H, W, C) 8-bit window that hold something: at least ``min_cells``
    4 × 4 cells whose mean in the darker of the HE and TE channels lies ``level`` or more below open belt
    (255; the window's edge is padded with open belt)."""
    h, w = image.shape[:2]
    nr, nc = -(-h // BLOCK_PX), -(-w // BLOCK_PX)
    darkest = np.full((nr * BLOCK_PX, nc * BLOCK_PX), 255, np.uint8)
    if image.shape[2] > 1:
        np.minimum(image[..., 0], image[..., 1], out=darkest[:h, :w])
    else:
        darkest[:h, :w] = image[..., 0]
    k = BLOCK_PX // CELL_PX
    cells = cv2.resize(darkest, (nc * k, nr * k), interpolation=cv2.INTER_AREA)  # exact 4 × 4 means (rounded)
    held = (cells.astype(np.float32) <= np.float32(255.0 - skip.level)).view(np.uint8)
    counts = held.reshape(nr, k, nc, k).sum(axis=(1, 3), dtype=np.int32)
    out: NDArray[np.bool_] = counts >= skip.min_cells
    return out


def content_regions(image: NDArray[np.uint8], skip: OpenBeltSkip) -> list[Region]:
    """The parts of ``image`` the models must see: disjoint rectangles on the block grid (their ends clipped
    to the window) that together hold every occupied block (:func:`occupied_blocks`) with ``margin_px`` of
    blocks round it; no part for a window of open belt. Parts whose rectangles would overlap are one part,
    so no pixel is seen twice and no device is cut between parts."""
    h, w = image.shape[:2]
    blocks = occupied_blocks(image, skip)
    if not blocks.any():
        return []
    m = -(-skip.margin_px // BLOCK_PX)
    grown = cv2.dilate(blocks.view(np.uint8), np.ones((2 * m + 1, 2 * m + 1), np.uint8)) if m else \
        blocks.view(np.uint8)
    n, _, stats, _ = cv2.connectedComponentsWithStats(grown, connectivity=8)
    boxes = [[int(x), int(y), int(x + bw), int(y + bh)] for x, y, bw, bh, _ in stats[1:n]]
    merged = True
    while merged:  # join rectangles that overlap until none do
        merged = False
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                a, b = boxes[i], boxes[j]
                if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
                    boxes[i] = [min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])]
                    del boxes[j]
                    merged = True
                    break
            if merged:
                break
    return sorted((y0 * BLOCK_PX, min(h, y1 * BLOCK_PX), x0 * BLOCK_PX, min(w, x1 * BLOCK_PX))
                  for x0, y0, x1, y1 in boxes)


@dataclass
class ModelStats:
    """What the models did with the windows: pixels of the parts they ran on and of the windows, and the
    seconds (perf_counter) spent finding the parts, in each network, cutting the masks, decoding and in
    the verifier."""

    seen_px: int = 0
    window_px: int = 0
    parts_s: float = 0.0
    detector_s: float = 0.0
    segmenter_s: float = 0.0
    masks_s: float = 0.0
    decode_s: float = 0.0
    verifier_s: float = 0.0

    @property
    def share(self) -> float:
        """The share of the windows' pixels the networks saw (1.0 before any window)."""
        return self.seen_px / self.window_px if self.window_px else 1.0


RawModels = Callable[[NDArray[np.uint8]], tuple[Any, Any, NDArray[np.float32]]]
"""A backend's two networks on one (h, w, C) window part: heat logits (1, K, h', w') and reg (1, 4, h', w')
on the detector's grid, and the segmenter's logits (K', h, w)."""


def by_regions(image: NDArray[np.uint8], regions: list[Region], raw: RawModels, stride: int,
               stats: ModelStats | None = None) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.bool_]]:
    """The window's heat logits, reg and device mask, the networks run by ``raw`` on each of ``regions``
    only (:func:`content_regions`; each starting on the block grid): heat :data:`HEAT_FLOOR` and reg 0 on
    the detector's cells no part covers, the mask False there. The heat grid is what the detector gives for
    the whole window (⌈H/64⌉ · 64 / ``stride`` cells a side). Each part's mask is
    :func:`~cell.vision_worker.models.masks.device_mask` of its own logits. ``stats``, if given, counts the
    pixels seen and the time the masks took."""
    h, w = image.shape[:2]
    if stats is not None:
        stats.window_px += h * w
        stats.seen_px += sum((r1 - r0) * (c1 - c0) for r0, r1, c0, c1 in regions)
    gh, gw = -(-h // BLOCK_PX) * BLOCK_PX // stride, -(-w // BLOCK_PX) * BLOCK_PX // stride
    heat: NDArray[np.float32] | None = None
    reg: NDArray[np.float32] | None = None
    mask = np.zeros((h, w), bool)
    for r0, r1, c0, c1 in regions:
        hh, rr, logits = raw(np.ascontiguousarray(image[r0:r1, c0:c1]))
        hh, rr = np.asarray(hh, np.float32), np.asarray(rr, np.float32)
        if heat is None or reg is None:
            heat = np.full((1, hh.shape[1], gh, gw), HEAT_FLOOR, np.float32)
            reg = np.zeros((1, rr.shape[1], gh, gw), np.float32)
        i, j = r0 // stride, c0 // stride
        ph, pw = min(hh.shape[2], gh - i), min(hh.shape[3], gw - j)
        heat[:, :, i:i + ph, j:j + pw] = hh[:, :, :ph, :pw]
        reg[:, :, i:i + ph, j:j + pw] = rr[:, :, :ph, :pw]
        t0 = time.perf_counter()
        mask[r0:r1, c0:c1] = device_mask(np.asarray(logits, np.float32))
        if stats is not None:
            stats.masks_s += time.perf_counter() - t0
    if heat is None or reg is None:
        heat = np.full((1, len(BATTERY_CLASSES), gh, gw), HEAT_FLOOR, np.float32)
        reg = np.zeros((1, 4, gh, gw), np.float32)
    return heat, reg, mask


def whole_window(image: NDArray[np.uint8]) -> list[Region]:
    """The one part that is the whole window (skipping off)."""
    return [(0, int(image.shape[0]), 0, int(image.shape[1]))]
