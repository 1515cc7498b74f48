"""The detector's heat map decoded into battery boxes, in numpy: what the worker runs without torch.

:func:`decode` takes heat logits (B, K, H, W) and regressions (B, 4, H, W) — numpy arrays, or torch tensors
(taken to the CPU) — and gives per image at most ``k`` :class:`Detection` in window pixels, highest score
first, after a class-wise greedy NMS (:func:`nms`). :func:`window_input` is a window as the networks take it.
Nothing here imports torch: the vision host's install has none (README, "Installs by host role").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

F32 = NDArray[np.float32]

PRE_NMS = 1000
"""Candidates per window that :func:`decode` passes to the NMS when every cell is a candidate (``peak=1``)."""


@dataclass(frozen=True)
class Detection:
    """One battery box in window pixels."""

    cls: int
    score: float
    x0: float
    y0: float
    x1: float
    y1: float


def _array(x: Any) -> F32:
    if hasattr(x, "detach"):  # a torch tensor, on whichever device
        x = x.detach().float().cpu().numpy()
    return np.asarray(x, dtype=np.float32)


def window_input(image: NDArray[np.uint8]) -> F32:
    """An RGB window (H, W, 3) uint8 as the dataset writes it (R = HE, G = TE, B = ratio) → (1, 3, H, W)
    float32 in 0..1."""
    x: F32 = np.ascontiguousarray(image.transpose(2, 0, 1), dtype=np.float32)[None]
    x /= 255.0
    return x


def box_iou(a: F32, b: F32) -> F32:
    """IoU matrix of boxes (N, 4) and (M, 4) as x0, y0, x1, y1."""
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(rb - lt, 0, None).prod(-1)
    area_a = np.clip(a[:, 2:] - a[:, :2], 0, None).prod(-1)
    area_b = np.clip(b[:, 2:] - b[:, :2], 0, None).prod(-1)
    out: F32 = (inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-9)).astype(np.float32)
    return out


def nms(boxes: F32, scores: F32, iou: float) -> NDArray[np.int64]:
    """Greedy NMS: indices of the kept boxes, highest score first (ties in the given order)."""
    order = np.argsort(-scores, kind="stable")
    m = box_iou(boxes[order], boxes[order])
    keep: list[int] = []
    suppressed = np.zeros(len(order), dtype=np.bool_)
    for i in range(len(order)):
        if suppressed[i]:
            continue
        keep.append(i)
        suppressed |= m[i] > iou
    out: NDArray[np.int64] = order[np.asarray(keep, dtype=np.int64)]
    return out


def _max_pool_same(score: F32, peak: int) -> F32:
    """The maximum over each cell's ``peak`` × ``peak`` neighbourhood (per channel; outside counts as -inf)."""
    r = peak // 2
    padded = np.pad(score, ((0, 0), (0, 0), (r, r), (r, r)), constant_values=-np.inf)
    h, w = score.shape[-2:]
    out = np.full_like(score, -np.inf)
    for dy in range(peak):
        for dx in range(peak):
            np.maximum(out, padded[..., dy:dy + h, dx:dx + w], out=out)
    return out


def decode(heat: Any, reg: Any, stride: int, *, size: tuple[int, int] | None = None, k: int = 100,
           threshold: float = 0.3, nms_iou: float = 0.6, peak: int = 1) -> list[list[Detection]]:
    """Heat logits (B, K, H, W) and reg (B, 4, H, W) → per image, at most ``k`` detections in window pixels,
    highest score first.

    Candidates are the cells with a score ≥ ``threshold`` — with ``peak`` > 1 (odd) only those whose score is
    the maximum of their ``peak`` × ``peak`` neighbourhood (over the same class), at most ``k`` of them; with
    ``peak=1`` every cell, at most :data:`PRE_NMS`. Each becomes a box (cell + offset, exp of log size,
    × ``stride``), clipped to ``size`` (rows, cols) when given; a class-wise NMS at ``nms_iou`` (> 1
    switches it off) removes the duplicates. Every cell (``peak=1``) keeps two batteries that overlap in
    the projection (centres one cell apart), which a 3 × 3 peak would merge (decision 0008).
    """
    if peak < 1 or peak % 2 == 0:
        raise ValueError(f"peak must be an odd number of cells, not {peak}")
    h_all = _array(heat)
    r_all = _array(reg)
    score = (1.0 / (1.0 + np.exp(-h_all.astype(np.float64)))).astype(np.float32)
    if peak > 1:
        score = score * (score == _max_pool_same(score, peak))
    b, _, h, w = score.shape
    pre = k if peak > 1 else max(k, PRE_NMS)
    out: list[list[Detection]] = []
    for i in range(b):
        flat = score[i].reshape(-1)
        n = min(pre, flat.size)
        top = np.argpartition(-flat, n - 1)[:n] if n < flat.size else np.arange(flat.size)
        top = top[np.argsort(-flat[top], kind="stable")]
        s = flat[top]
        sel = s >= threshold
        s, idx = s[sel], top[sel]
        cls = idx // (h * w)
        cell = idx % (h * w)
        gy, gx = (cell // w).astype(np.float32), (cell % w).astype(np.float32)
        r = r_all[i].reshape(4, -1)[:, cell]
        cx, cy = (gx + r[0]) * stride, (gy + r[1]) * stride
        bw = np.exp(np.minimum(r[2], 10.0)) * stride
        bh = np.exp(np.minimum(r[3], 10.0)) * stride
        boxes = np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], 1).astype(np.float32)
        if size is not None:
            boxes[:, 0::2] = np.clip(boxes[:, 0::2], 0, size[1])
            boxes[:, 1::2] = np.clip(boxes[:, 1::2], 0, size[0])
        keep_all = []
        for c in np.unique(cls):
            m = np.flatnonzero(cls == c)
            keep_all.append(m[nms(boxes[m], s[m], nms_iou)] if nms_iou <= 1.0 else m)
        keep = np.concatenate(keep_all) if keep_all else np.zeros(0, dtype=np.int64)
        keep = keep[np.argsort(-s[keep], kind="stable")][:k]
        out.append([Detection(int(cls[j]), float(s[j]), *(float(v) for v in boxes[j])) for j in keep])
    return out
