"""The verifier's training: candidates mined from the detector, the fit, and the pair's device threshold.

The network and the verified score are :mod:`cell.vision_worker.models.verifier`'s. :func:`mine_candidates`
makes its training data from the detector's own candidates on a dataset (score ≥
:data:`~cell.vision_worker.training.threshold.SCORE_FLOOR`): a candidate with IoU ≥ 0.3 to a labelled battery
is one, below 0.1 is not, in between is left out. ``cell train verifier`` trains it and chooses the device
threshold of the detector–verifier pair on the val devices (:func:`train_verifier`).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 (torch's convention)
from numpy.typing import NDArray
from torch import Tensor

from cell.vision_worker.dataset import read_split, read_window
from cell.vision_worker.models.checkpoint import file_sha256, load_detector
from cell.vision_worker.models.detector import Detector, detect
from cell.vision_worker.models.verifier import F32, U8, Verifier, VerifierConfig, crops_of, crops_to_tensor
from cell.vision_worker.training.threshold import SCORE_FLOOR, choose_device_threshold, device_scores
from cell.vision_worker.training.train import code_version

POSITIVE_IOU = 0.3
"""A candidate at least this IoU with a labelled battery is a battery for the verifier's training."""

NEGATIVE_IOU = 0.1
"""A candidate below this IoU with every labelled battery is not one; those in between are left out."""

DEFAULT_CROPS = VerifierConfig()
"""The crop geometry :func:`mine_candidates` cuts by default (the verifier's default configuration)."""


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
                    config: VerifierConfig = DEFAULT_CROPS, floor: float | None = None) -> Candidates:
    """The detector's candidates (score ≥ ``floor``, default the device decision's
    :data:`~cell.vision_worker.training.threshold.SCORE_FLOOR`) on the windows ``names`` of the dataset
    ``data``, cropped and labelled by :func:`candidate_label`."""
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
        x_all, s_all = crops_to_tensor(train.crops), torch.from_numpy(train.sizes)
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
    logits = torch.cat([model(crops_to_tensor(val.crops[i:i + 256]), torch.from_numpy(val.sizes[i:i + 256]))
                        for i in range(0, len(val), 256)])
    y = torch.from_numpy(val.labels).float()
    loss = float(F.binary_cross_entropy_with_logits(logits, y))
    acc = float(((logits > 0).float() == y).float().mean())
    return {"val_loss": loss, "val_accuracy": acc}


def save_verifier(model: Verifier, path: str | Path) -> Path:
    """Write a checkpoint that :func:`cell.vision_worker.models.checkpoint.load_verifier` reads."""
    path = Path(path)
    torch.save({"config": asdict(model.config), "model": model.state_dict()}, path)
    return path


def train_verifier(datasets: Sequence[str | Path], detector_path: str | Path, out: str | Path,
                   cfg: VerifierTrainConfig = VerifierTrainConfig()) -> dict[str, Any]:
    """Mine the detector's candidates on the train splits of ``datasets`` (each written by ``cell dataset
    make``), train a verifier on them, and choose the device threshold of the detector–verifier pair on the
    val devices of the val splits (:func:`~cell.vision_worker.training.threshold.choose_device_threshold` on the
    verified device scores). Writes ``out/verifier.pt`` and ``out/manifest.json`` (recipe, data, the
    detector's SHA-256, history, the threshold entry ``device_threshold``, seconds); returns the manifest."""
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
