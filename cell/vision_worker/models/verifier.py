"""The battery verifier: a second look, at full resolution, at each detection the device decision rests on.

The detector sees a window area-reduced by 4 (its ``scale``): a transformer core's copper-filled windows or a
coin cell's outline under a key fob's steel blade are a pixel or two there, and a dense steel block reads
as a battery. The verifier takes a square crop of the *full-resolution* window around each detection (the
box and half as much again around it, resized to ``crop_px``), with the box's size, and says how likely the
detection lies on a battery. The device decision then uses the *verified score* √(detector score ×
verifier probability) (decision 0013): a detection counts only when both models agree.

:func:`mine_candidates` makes its training data from the detector's own candidates on a dataset (score ≥
:data:`~cell.vision_worker.models.threshold.SCORE_FLOOR`): a candidate with IoU ≥ 0.3 to a labelled battery is
one, below 0.1 is not, in between is left out. ``cell train verifier`` trains it and chooses the device
threshold of the detector–verifier pair on the val devices (:func:`train_verifier`).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 (torch's convention)
from numpy.typing import NDArray
from torch import Tensor, nn

from cell.vision_worker.models.detector import Detection, Detector, detect

U8 = NDArray[np.uint8]
F32 = NDArray[np.float32]

POSITIVE_IOU = 0.3
"""A candidate at least this IoU with a labelled battery is a battery for the verifier's training."""

NEGATIVE_IOU = 0.1
"""A candidate below this IoU with every labelled battery is not one; those in between are left out."""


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


def _to_tensor(crops: U8) -> Tensor:
    return torch.from_numpy(np.ascontiguousarray(crops)).permute(0, 3, 1, 2).float().div_(255.0)


@torch.no_grad()
def battery_probabilities(verifier: Verifier, image: U8, boxes: Sequence[Sequence[float]]) -> F32:
    """The verifier's probability, per box on ``image`` (H, W, C) uint8, that it lies on a battery."""
    if not boxes:
        return np.zeros(0, np.float32)
    verifier.eval()
    crops, sizes = crops_of(image, boxes, verifier.config)
    p: F32 = torch.sigmoid(verifier(_to_tensor(crops), torch.from_numpy(sizes))).numpy().astype(np.float32)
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


def _iou_max(box: tuple[float, float, float, float], gts: NDArray[np.float32]) -> float:
    if gts.size == 0:
        return 0.0
    ix = np.clip(np.minimum(box[2], gts[:, 2]) - np.maximum(box[0], gts[:, 0]), 0, None)
    iy = np.clip(np.minimum(box[3], gts[:, 3]) - np.maximum(box[1], gts[:, 1]), 0, None)
    inter = ix * iy
    union = (box[2] - box[0]) * (box[3] - box[1]) + (gts[:, 2] - gts[:, 0]) * (gts[:, 3] - gts[:, 1]) - inter
    return float(np.max(np.where(union > 0, inter / np.maximum(union, 1e-9), 0.0)))


def candidate_label(box: tuple[float, float, float, float], batteries: NDArray[np.float32]) -> int:
    """1: ``box`` lies on a labelled battery (IoU ≥ :data:`POSITIVE_IOU` with one of ``batteries``, (n, 4)
    x0, y0, x1, y1); 0: on none (every IoU < :data:`NEGATIVE_IOU`); -1: in between (left out)."""
    m = _iou_max(box, batteries)
    return 1 if m >= POSITIVE_IOU else (0 if m < NEGATIVE_IOU else -1)


@dataclass
class Candidates:
    """Labelled detector candidates: crops (N, S, S, C) uint8, size features (N, 2), labels (N,) 0/1."""

    crops: U8
    sizes: F32
    labels: NDArray[np.int64]
    windows: int = 0
    left_out: int = 0

    def __len__(self) -> int:
        return int(self.labels.shape[0])


@torch.no_grad()
def mine_candidates(detector: Detector, data: str | Path, names: Sequence[str],
                    config: VerifierConfig = VerifierConfig(), floor: float | None = None) -> Candidates:
    """The detector's candidates (score ≥ ``floor``, default the device decision's
    :data:`~cell.vision_worker.models.threshold.SCORE_FLOOR`) on the windows ``names`` of the dataset
    ``data``, cropped and labelled by :func:`candidate_label`."""
    from cell.vision_worker.models.data import read_window
    from cell.vision_worker.models.threshold import SCORE_FLOOR

    lo = SCORE_FLOOR if floor is None else floor
    crops: list[U8] = []
    sizes: list[F32] = []
    labels: list[int] = []
    left_out = 0
    for name in names:
        image, boxes, _mask = read_window(data, name)
        dets = detect(detector, image, threshold=lo)
        kept = []
        for d in dets:
            lab = candidate_label((d.x0, d.y0, d.x1, d.y1), boxes[:, 1:5])
            if lab < 0:
                left_out += 1
                continue
            kept.append((d.x0, d.y0, d.x1, d.y1))
            labels.append(lab)
        c, s = crops_of(image, kept, config)
        crops.append(c)
        sizes.append(s)
    s_px = config.crop_px
    return Candidates(np.concatenate(crops) if crops else np.zeros((0, s_px, s_px, 3), np.uint8),
                      np.concatenate(sizes) if sizes else np.zeros((0, 2), np.float32),
                      np.asarray(labels, np.int64), len(names), left_out)


def concat_candidates(parts: Sequence[Candidates]) -> Candidates:
    """The candidates of several datasets as one set."""
    return Candidates(np.concatenate([p.crops for p in parts]), np.concatenate([p.sizes for p in parts]),
                      np.concatenate([p.labels for p in parts]), sum(p.windows for p in parts),
                      sum(p.left_out for p in parts))


@dataclass(frozen=True)
class VerifierTrainConfig:
    """The verifier's recipe: AdamW with a one-cycle schedule, flips, transposes, gain and noise on both
    energy channels, positives and negatives weighted to equal total weight."""

    epochs: int = 15
    batch: int = 64
    lr: float = 2e-3
    weight_decay: float = 1e-4
    noise: float = 0.02
    gain: float = 0.05
    seed: int = 0
    threads: int | None = 2
    floor: float | None = None  # lowest detector score mined (None: the device decision's SCORE_FLOOR)
    model: VerifierConfig = field(default_factory=VerifierConfig)


def _augment(x: Tensor, sizes: Tensor, cfg: VerifierTrainConfig, g: torch.Generator) -> tuple[Tensor, Tensor]:
    if torch.rand(1, generator=g).item() < 0.5:
        x = x.flip(3)
    if torch.rand(1, generator=g).item() < 0.5:
        x = x.flip(2)
    if torch.rand(1, generator=g).item() < 0.5:
        x, sizes = x.transpose(2, 3), sizes.flip(1)
    x = x.clone()
    gain = 1.0 + cfg.gain * torch.randn(x.shape[0], 1, 1, 1, generator=g)
    x[:, :2] = (x[:, :2] * gain + cfg.noise * torch.randn(x[:, :2].shape, generator=g)).clamp(0.0, 1.0)
    return x, sizes


def fit_verifier(train: Candidates, cfg: VerifierTrainConfig = VerifierTrainConfig(),
                 val: Candidates | None = None) -> tuple[Verifier, list[dict[str, float]]]:
    """A verifier trained on ``train`` (deterministic for a seed and thread count), and per epoch its mean
    weighted training loss (and, given ``val``, the val loss and accuracy at probability 0.5). Raises
    ValueError when ``train`` lacks either label."""
    y = torch.from_numpy(train.labels).float()
    n_pos, n_neg = int((y > 0).sum()), int((y == 0).sum())
    if n_pos == 0 or n_neg == 0:
        raise ValueError(f"the verifier needs candidates of both kinds: {n_pos} on batteries, {n_neg} off")
    was, was_threads = torch.are_deterministic_algorithms_enabled(), torch.get_num_threads()
    torch.use_deterministic_algorithms(True)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    try:
        model = Verifier(cfg.model)
        x_all, s_all = _to_tensor(train.crops), torch.from_numpy(train.sizes)
        w = torch.where(y > 0, torch.tensor(1.0), torch.tensor(n_pos / n_neg))
        opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        steps = cfg.epochs * math.ceil(len(y) / cfg.batch)
        sched = torch.optim.lr_scheduler.OneCycleLR(opt, cfg.lr, total_steps=steps)
        g = torch.Generator().manual_seed(cfg.seed)
        history: list[dict[str, float]] = []
        for epoch in range(cfg.epochs):
            t0 = time.perf_counter()
            model.train()
            perm = torch.randperm(len(y), generator=g)
            total = 0.0
            for i in range(0, len(y), cfg.batch):
                idx = perm[i:i + cfg.batch]
                x, s = _augment(x_all[idx], s_all[idx], cfg, g)
                loss = (F.binary_cross_entropy_with_logits(model(x, s), y[idx], reduction="none") * w[idx]
                        ).sum() / w[idx].sum()
                opt.zero_grad()
                loss.backward()  # type: ignore[no-untyped-call]
                opt.step()
                sched.step()
                total += float(loss.detach()) * len(idx)
            row = {"epoch": float(epoch + 1), "train_loss": total / len(y), "seconds": time.perf_counter() - t0}
            if val is not None and len(val):
                row.update(_val_figures(model, val))
            history.append(row)
        return model.eval(), history
    finally:
        torch.use_deterministic_algorithms(was)
        torch.set_num_threads(was_threads)


@torch.no_grad()
def _val_figures(model: Verifier, val: Candidates) -> dict[str, float]:
    model.eval()
    logits = torch.cat([model(_to_tensor(val.crops[i:i + 256]), torch.from_numpy(val.sizes[i:i + 256]))
                        for i in range(0, len(val), 256)])
    y = torch.from_numpy(val.labels).float()
    loss = float(F.binary_cross_entropy_with_logits(logits, y))
    acc = float(((logits > 0).float() == y).float().mean())
    return {"val_loss": loss, "val_accuracy": acc}


def save_verifier(model: Verifier, path: str | Path) -> Path:
    """Write a checkpoint that :func:`load_verifier` reads."""
    path = Path(path)
    torch.save({"config": asdict(model.config), "model": model.state_dict()}, path)
    return path


def load_verifier(path: str | Path) -> Verifier:
    """A :class:`Verifier` from a checkpoint, in eval mode."""
    from cell.vision_worker.models.train import load_checkpoint

    return load_checkpoint(path, lambda c: Verifier(VerifierConfig(**c)))


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file (hex): the manifest names the detector a verifier was trained with."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def train_verifier(datasets: Sequence[str | Path], detector_path: str | Path, out: str | Path,
                   cfg: VerifierTrainConfig = VerifierTrainConfig()) -> dict[str, Any]:
    """Mine the detector's candidates on the train splits of ``datasets`` (each written by ``cell dataset
    make``), train a verifier on them, and choose the device threshold of the detector–verifier pair on the
    val devices of the val splits (:func:`~cell.vision_worker.models.threshold.choose_device_threshold` on the
    verified device scores). Writes ``out/verifier.pt`` and ``out/manifest.json`` (recipe, data, the
    detector's SHA-256, history, the threshold entry ``device_threshold``, seconds); returns the manifest."""
    from cell.vision_worker.models.data import read_split
    from cell.vision_worker.models.threshold import choose_device_threshold, device_scores
    from cell.vision_worker.models.train import code_version, load_detector

    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    dirs = [Path(d) for d in datasets]
    if not dirs:
        raise ValueError("no dataset directory given")
    detector = load_detector(detector_path)
    threads = torch.get_num_threads()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    try:
        trains, vals, info = [], [], []
        for d in dirs:
            tr_names, va_names = read_split(d)
            tr = mine_candidates(detector, d, tr_names, cfg.model, cfg.floor)
            va = mine_candidates(detector, d, va_names, cfg.model, cfg.floor)
            trains.append(tr)
            vals.append(va)
            info.append({"dir": str(d), "seed": json.loads((d / "manifest.json").read_text()).get("seed")
                         if (d / "manifest.json").exists() else None,
                         "train_windows": tr.windows, "val_windows": va.windows,
                         "train_candidates": len(tr), "train_on_batteries": int(tr.labels.sum()),
                         "val_candidates": len(va)})
    finally:
        torch.set_num_threads(threads)
    mined_s = time.perf_counter() - t0
    train, val = concat_candidates(trains), concat_candidates(vals)
    model, history = fit_verifier(train, cfg, val)
    save_verifier(model, out / "verifier.pt")
    scores: list[float] = []
    truth: list[bool] = []
    for d in dirs:
        devices = json.loads((d / "split.json").read_text()).get("val_devices")
        s, t = device_scores(detector, d, read_split(d)[1], devices, verifier=model)
        scores += s
        truth += t
    manifest: dict[str, Any] = {
        "kind": "verifier", "config": {**asdict(cfg), "model": asdict(cfg.model)},
        "detector": {"path": str(detector_path), "sha256": file_sha256(detector_path)},
        "data": {"datasets": info, "train_candidates": len(train), "train_on_batteries": int(train.labels.sum()),
                 "val_candidates": len(val), "left_out": train.left_out + val.left_out},
        "code_version": code_version(), "torch": torch.__version__, "history": history,
        "mining_seconds": mined_s,
    }
    if scores:
        chosen = choose_device_threshold(scores, truth)
        manifest["device_threshold"] = {**chosen.to_json(), "split": "val", "devices": "val_devices",
                                        "score": "verified", "datasets": [str(d) for d in dirs]}
        manifest["device_score_threshold"] = chosen.threshold
    manifest["seconds"] = time.perf_counter() - t0
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1))
    return manifest
