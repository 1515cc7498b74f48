"""Training data: windows of a dataset from the twin, reduced for the models, with crops, augmentation, targets.

A :class:`Windows` holds the windows of one split of a dataset directory (read with
:mod:`cell.vision_worker.dataset`; ``split.json``: device-disjoint train / val lists), area-reduced by
``scale`` once at load time (float16, 0..1; boxes in reduced pixels; soft device and contact masks as the
fraction of each reduced pixel on a device, and on its contact with another) — or, for a detector with the
patch stem (``patch=True``), as its ``scale`` × ``scale`` patches at full resolution (uint8, C · scale²
channels at the reduced size). :func:`batch` draws random crops with flips and noise; :func:`heat_targets`
builds the detector's targets on its output grid.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from cell.vision_worker.dataset import read_window
from cell.vision_worker.models.unet import contact_target

F32 = NDArray[np.float32]


@dataclass
class Windows:
    """Reduced windows: images (C, h, w) float16 (patch: (C · scale², h, w) uint8, channel c · s² + dy · s + dx
    the full-resolution pixel (s · y + dy, s · x + dx) of channel c), boxes (n, 5) = class, x0, y0, x1, y1
    (reduced px), masks (2, h, w): device and contact."""

    names: list[str]
    images: list[NDArray[Any]]
    boxes: list[F32]
    masks: list[NDArray[np.float16]]
    scale: int
    patch: bool = False

    def __len__(self) -> int:
        return len(self.names)


def to_patches(image: NDArray[Any], scale: int) -> NDArray[Any]:
    """An image (H, W, C) as its ``scale`` × ``scale`` patches (C · scale², ⌈H/s⌉, ⌈W/s⌉), ordered as
    ``torch.nn.functional.pixel_unshuffle`` orders them (edge pixels repeated to a multiple of ``scale``)."""
    rows, cols, ch = image.shape
    ph, pw = (-rows) % scale, (-cols) % scale
    if ph or pw:
        image = np.pad(image, ((0, ph), (0, pw), (0, 0)), mode="edge")
    h, w = image.shape[0] // scale, image.shape[1] // scale
    return np.ascontiguousarray(image.reshape(h, scale, w, scale, ch).transpose(4, 1, 3, 0, 2)
                                .reshape(ch * scale * scale, h, w))


def load_windows(root: str | Path, names: list[str], scale: int, channels: int = 3, *, patch: bool = False,
                 ) -> Windows:
    """Read and reduce ``names`` (area average by ``scale``; ``patch``: the full-resolution patches)."""
    out = Windows([], [], [], [], scale, patch)
    for name in names:
        image, boxes, mask = read_window(root, name)
        rows, cols = image.shape[:2]
        size = (-(-cols // scale), -(-rows // scale))
        m = np.stack([(mask > 0), contact_target(mask)]).astype(np.float32)  # device, contact
        red_m = np.stack([cv2.resize(c, size, interpolation=cv2.INTER_AREA) for c in m]) if scale > 1 else m
        out.names.append(name)
        if patch:
            out.images.append(to_patches(image[..., :channels], scale))
        else:
            img = image[..., :channels].astype(np.float32) / 255.0
            red = cv2.resize(img, size, interpolation=cv2.INTER_AREA) if scale > 1 else img
            out.images.append(np.ascontiguousarray(red.reshape(size[1], size[0], channels).transpose(2, 0, 1))
                              .astype(np.float16))
        b = boxes.copy()
        b[:, 1:] /= scale
        out.boxes.append(b)
        out.masks.append(red_m.astype(np.float16))
    return out


def concat_windows(parts: list[Windows], prefixes: list[str] | None = None) -> Windows:
    """The windows of ``parts`` (one scale) in order, as one :class:`Windows`; each part's names behind its
    prefix (names of two dataset directories collide: both count from 00000)."""
    scales = {p.scale for p in parts}
    if len(scales) != 1:
        raise ValueError(f"windows of scales {sorted(scales)} do not join")
    pre = prefixes if prefixes is not None else [""] * len(parts)
    if len(pre) != len(parts):
        raise ValueError(f"{len(pre)} prefixes for {len(parts)} parts")
    kinds = {p.patch for p in parts}
    if len(kinds) != 1:
        raise ValueError("patch and reduced windows do not join")
    out = Windows([], [], [], [], scales.pop(), kinds.pop())
    for p, x in zip(parts, pre, strict=True):
        out.names += [x + n for n in p.names]
        out.images += p.images
        out.boxes += p.boxes
        out.masks += p.masks
    return out


@dataclass(frozen=True)
class Augment:
    """Random crop (reduced pixels; None: the whole window), flips, and noise on both energy channels."""

    crop: tuple[int, int] | None = None
    flips: bool = True
    noise: float = 0.02  # largest σ of the per-pixel Gaussian noise on HE and TE (0..1 units)
    gain: float = 0.03  # σ of a common log-gain on HE and TE


def _crop_boxes(boxes: F32, y0: int, x0: int, h: int, w: int) -> F32:
    """Boxes shifted into a crop, clipped, kept when at least half their area lies inside (as the labels)."""
    if not len(boxes):
        return boxes
    b = boxes.copy()
    b[:, [1, 3]] -= x0
    b[:, [2, 4]] -= y0
    area = (b[:, 3] - b[:, 1]) * (b[:, 4] - b[:, 2])
    c = b.copy()
    c[:, [1, 3]] = c[:, [1, 3]].clip(0, w)
    c[:, [2, 4]] = c[:, [2, 4]].clip(0, h)
    inside = (c[:, 3] - c[:, 1]).clip(0) * (c[:, 4] - c[:, 2]).clip(0)
    kept: F32 = c[inside >= 0.5 * np.maximum(area, 1e-9)]
    return kept


def batch(data: Windows, idx: list[int], aug: Augment | None, rng: np.random.Generator,
          ) -> tuple[F32, list[F32], F32]:
    """Images (B, C, h, w), boxes per image (reduced pixels of the crop), soft masks (B, 2, h, w): the
    device and the contact between touching devices (:func:`~cell.vision_worker.models.unet.contact_target`)."""
    imgs, boxes, masks = [], [], []
    group = data.scale * data.scale if data.patch else 1  # channels per image channel
    for i in idx:
        img = data.images[i].astype(np.float32)
        if data.images[i].dtype == np.uint8:
            img /= 255.0
        b = data.boxes[i]
        m = data.masks[i].astype(np.float32)
        _, H, W = img.shape
        if aug is not None and aug.crop is not None:
            ch, cw = min(aug.crop[0], H), min(aug.crop[1], W)
            y0, x0 = int(rng.integers(0, H - ch + 1)), int(rng.integers(0, W - cw + 1))
            img, m = img[:, y0:y0 + ch, x0:x0 + cw], m[..., y0:y0 + ch, x0:x0 + cw]
            b = _crop_boxes(b, y0, x0, ch, cw)
        b = b.copy()
        if aug is not None:
            _, h, w = img.shape
            s = data.scale if data.patch else 1
            if aug.flips and rng.random() < 0.5:
                img = img.reshape(-1, s, s, h, w)[:, :, ::-1, :, ::-1].reshape(-1, h, w)  # patches flip too
                m = m[..., ::-1]
                b[:, [1, 3]] = w - b[:, [3, 1]]
            if aug.flips and rng.random() < 0.5:
                img = img.reshape(-1, s, s, h, w)[:, ::-1, :, ::-1, :].reshape(-1, h, w)
                m = m[..., ::-1, :]
                b[:, [2, 4]] = h - b[:, [4, 2]]
            img = img.copy()
            n_e = min(2, img.shape[0] // group) * group  # HE and TE
            # 8-bit channels are log-transmission: a gain is a scale of (1 − v), noise is additive.
            g = float(np.exp(rng.normal(0.0, aug.gain)))
            img[:n_e] = 1.0 - (1.0 - img[:n_e]) * g
            sigma = float(rng.uniform(0.0, aug.noise))
            img[:n_e] += rng.normal(0.0, sigma, img[:n_e].shape).astype(np.float32)
            if img.shape[0] > n_e:
                img[n_e:] += rng.normal(0.0, sigma / 2, img[n_e:].shape).astype(np.float32)
            img = img.clip(0.0, 1.0)
        imgs.append(np.ascontiguousarray(img))
        boxes.append(b)
        masks.append(np.ascontiguousarray(m))
    return np.stack(imgs).astype(np.float32), boxes, np.stack(masks).astype(np.float32)


def heat_targets(boxes: list[F32], grid: tuple[int, int], cell: int, n_classes: int, *, region: float = 0.3,
                 small_box_cells: float = 0.0) -> tuple[F32, F32, F32]:
    """Detector targets on an output grid (rows, cols) of ``cell`` reduced pixels per cell.

    Heat (B, K, H, W): an elliptic Gaussian per box, σ = max(0.5, 0.12 × size) cells, peak 1 at the cell that
    holds the centre (max over overlapping boxes). Reg (B, 4, H, W): the centre's offset from each cell's
    corner and the log size, in cells, over the cells where the box's Gaussian ≥ ``region`` (the box with
    the largest Gaussian owns a shared cell); weight (B, 1, H, W): that Gaussian, summing to 1 per box —
    to max(1, ``small_box_cells`` / the box's shorter side in cells) for a box smaller than that (0: to 1 for
    every box), so that the few pixels an IoU of 0.5 allows a small cell count as much as a large one's.
    """
    gh, gw = grid
    B = len(boxes)
    heat = np.zeros((B, n_classes, gh, gw), np.float32)
    reg = np.zeros((B, 4, gh, gw), np.float32)
    weight = np.zeros((B, 1, gh, gw), np.float32)
    ys, xs = np.arange(gh, dtype=np.float32)[:, None], np.arange(gw, dtype=np.float32)[None, :]
    for i, bx in enumerate(boxes):
        owner = np.zeros((gh, gw), np.float32)
        for c, x0, y0, x1, y1 in bx / np.array([1, cell, cell, cell, cell], np.float32):
            cx, cy, w, h = (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0
            if w <= 0 or h <= 0:
                continue
            ix, iy = min(int(cx), gw - 1), min(int(cy), gh - 1)
            sx, sy = max(0.5, 0.12 * w), max(0.5, 0.12 * h)
            g = np.exp(-((xs - ix) ** 2) / (2 * sx * sx) - ((ys - iy) ** 2) / (2 * sy * sy)).astype(np.float32)
            heat[i, int(c)] = np.maximum(heat[i, int(c)], g)
            own = (g >= region) & (g > owner)
            owner[own] = g[own]
            reg[i, 0][own] = (cx - xs.repeat(gh, 0))[own]
            reg[i, 1][own] = (cy - ys.repeat(gw, 1))[own]
            reg[i, 2][own] = np.log(w)
            reg[i, 3][own] = np.log(h)
            weight[i, 0][own] = g[own] / g[own].sum() * max(1.0, small_box_cells / min(w, h))
    return heat, reg, weight
