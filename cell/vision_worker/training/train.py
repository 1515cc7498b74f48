"""Training of the detector and the segmenter on a dataset from the twin.

:func:`train_detector` and :func:`train_segmenter` read a dataset directory (``cell dataset make``), take the
device-disjoint train / val split of its ``split.json``, train with AdamW (cosine learning rate) on random
crops with flips and noise on both energy channels, validate on the whole val windows after every epoch,
stop early after ``patience`` epochs without a better val loss, and write to ``out``:

* ``last.pt``, ``best.pt``: checkpoints (``model``: state dict, ``config``: the model's config, ``epoch``), which
  :mod:`cell.vision_worker.models.checkpoint` loads;
* ``manifest.json``: the training config, the dataset (directory, seed, windows), the code version
  (``git rev-parse HEAD``, with ``dirty``), torch's version, the per-epoch history and the best val loss;
* ``resume.pt``: what ``resume`` needs to go on after the last finished epoch of a run that was stopped
  (the optimizer, the learning-rate schedule, both random generators, the history), written every epoch.
  A resumed run ends where the run would have ended had it never stopped: the same weights, bit for bit,
  where the thread count is the same.

The paper's recipe is the default (150 epochs, batch 10, patience 20); ``epochs``, ``crop``, ``scale`` and
``max_images`` shrink it. Two options beyond it, off by default: ``repeat_threshold`` samples windows by
LVIS's repeat-factor rule (:func:`repeat_factors`: windows holding rare kinds of battery — a class, or its
small boxes — come more often), ``init`` starts from a checkpoint's weights (a fine-tune), and ``stem="patch"``
gives the detector a learned patchify stem on the full-resolution window
(:mod:`cell.vision_worker.models.detector`). Given a seed the run is deterministic (torch and numpy seeded,
torch's deterministic algorithms, one fixed thread count).

Several dataset directories train together (``dataset`` a list): the union of their train splits trains, the
union of their val splits validates and chooses the device threshold. Each directory's split is
device-disjoint and two directories made with different seeds hold different devices, so the union's is too
(window names are then ``<index>:<name>``, the index of the directory in the list).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 (torch's convention)
from torch import Tensor, nn

from cell.vision_worker.dataset import read_split
from cell.vision_worker.models.checkpoint import load_detector, load_segmenter
from cell.vision_worker.models.detector import Detector, DetectorConfig, patch_from_area
from cell.vision_worker.models.unet import UNet, UNetConfig
from cell.vision_worker.progress import stderr_progress
from cell.vision_worker.training.data import Augment, Windows, batch, concat_windows, heat_targets, load_windows
from cell.vision_worker.training.distributed import mean_over_processes, placement, shard, unwrap, wrap
from cell.vision_worker.training.threshold import choose_device_threshold, device_scores


@dataclass(frozen=True)
class TrainConfig:
    """A training run; the defaults are the paper's recipe."""

    epochs: int = 150
    batch: int = 10
    patience: int = 20
    lr: float = 2e-3
    weight_decay: float = 1e-4
    seed: int = 0
    scale: int = 4  # window pixels per model pixel (the image size the model sees)
    crop: tuple[int, int] | None = (640, 1280)  # training crop in window pixels (rows, cols); None: whole
    max_images: int | None = None  # at most this many training windows (and as many val windows)
    noise: float = 0.02
    gain: float = 0.03
    width: int | None = None  # model width; None: the model's default
    threads: int | None = None  # torch threads; None: leave torch's setting
    device: str | None = None  # "cpu" or "cuda"; None: a GPU where there is one (distributed.placement)
    repeat_threshold: float | None = None  # repeat-factor sampling (see repeat_factors); None: each window once
    init: str | None = None  # start from this checkpoint's weights (its model config wins); None: from scratch
    small_box_cells: float = 0.0  # box-regression weight max(1, this / shorter side in output cells); 0: 1
    channels: int | None = None  # detector: the window channels it reads (2: HE, TE; 3: and the ratio); None:
    # the init's, or 3
    stem: str | None = None  # detector stem ("area", "patch"); None: the init's, or "area" (an area init with
    # "patch" becomes a patch-stem model that starts computing what the init does: detector.patch_from_area)
    resume: bool = False  # go on from ``out``'s resume.pt (the same recipe and windows), not from epoch 1


RESUME_FREE = ("resume", "threads", "device")
"""TrainConfig fields a resumed run may change (the rest, with the windows, must be the stopped run's)."""


SMALL_BOX_PX = 32.0
"""Boxes whose shorter side is below this (window pixels) are their own kind for :func:`repeat_factors`."""


def repeat_factors(boxes: list[np.ndarray[Any, Any]], scale: int, threshold: float,
                   small_px: float = SMALL_BOX_PX) -> np.ndarray[Any, Any]:
    """LVIS's repeat factors (Gupta et al. 2019) over kinds = (class, shorter side < ``small_px``): a kind in a
    fraction f of the windows gets r = max(1, √(threshold / f)); a window the largest r of its kinds (1 without
    boxes). ``boxes`` per window as :class:`~.data.Windows` holds them (class, x0, y0, x1, y1 in reduced px)."""
    kinds = []
    for b in boxes:
        side = np.minimum(b[:, 3] - b[:, 1], b[:, 4] - b[:, 2]) * scale
        kinds.append({(int(c), bool(v < small_px)) for c, v in zip(b[:, 0], side, strict=True)})
    n = max(1, len(boxes))
    freq = Counter(k for ks in kinds for k in ks)
    r = {k: max(1.0, math.sqrt(threshold / (f / n))) for k, f in freq.items()}
    return np.array([max((r[k] for k in ks), default=1.0) for ks in kinds], dtype=np.float64)


@dataclass
class TrainResult:
    """What a run did."""

    out: str
    epochs_run: int
    best_epoch: int
    best_val_loss: float
    seconds: float
    history: list[dict[str, float]] = field(default_factory=list)
    val_names: list[str] = field(default_factory=list)  # the windows validated on
    val_by_dataset: list[list[str]] = field(default_factory=list)  # the same, per dataset directory (bare names)


Progress = Callable[[int, int, str], None]
Datasets = str | Path | Sequence[str | Path]
"""One dataset directory, or several that train together."""


def dataset_dirs(dataset: Datasets) -> list[Path]:
    """The dataset directories of ``dataset`` (one path or a sequence of them), at least one."""
    dirs = [Path(dataset)] if isinstance(dataset, str | Path) else [Path(d) for d in dataset]
    if not dirs:
        raise ValueError("no dataset directory given")
    return dirs


def code_version() -> dict[str, Any]:
    """``git rev-parse HEAD`` of the source tree, and whether it has uncommitted changes (None: no git)."""
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True,
                              check=True, timeout=10).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain"], cwd=here, capture_output=True, text=True,
                                    check=True, timeout=10).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": head, "dirty": dirty}


@contextmanager
def _deterministic(seed: int, threads: int | None) -> Iterator[None]:
    was = torch.are_deterministic_algorithms_enabled()
    was_threads = torch.get_num_threads()
    if torch.cuda.is_available():  # cuBLAS is deterministic with this workspace; bilinear backward never is
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    torch.use_deterministic_algorithms(True, warn_only=torch.cuda.is_available())
    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(seed)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(was)
        torch.set_num_threads(was_threads)


def focal_loss(logits: Tensor, target: Tensor, alpha: float = 2.0, beta: float = 4.0) -> Tensor:
    """CenterNet's penalty-reduced focal loss, summed and divided by the number of peaks (at least 1)."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target >= 1.0 - 1e-6
    log_p, log_1p = F.logsigmoid(logits), F.logsigmoid(-logits)
    pos_loss = -(log_p * (1 - p) ** alpha)[pos].sum()
    neg_loss = -(log_1p * p**alpha * (1 - target) ** beta)[~pos].sum()
    return (pos_loss + neg_loss) / pos.sum().clamp(min=1)


def detector_loss(model: nn.Module, images: Tensor, boxes: list[np.ndarray[Any, Any]],
                  small_box_cells: float = 0.0) -> Tensor:
    """Focal loss on the heatmap plus L1 on offset and log size, weighted per box over its region (a box
    smaller than ``small_box_cells`` output cells the more: :func:`~.data.heat_targets`)."""
    heat, reg = model(images)
    inner = unwrap(model)
    assert isinstance(inner, Detector)
    config = inner.config
    cell = config.stride // config.scale
    t_heat, t_reg, t_w = (torch.from_numpy(a).to(heat.device)
                          for a in heat_targets(boxes, (heat.shape[2], heat.shape[3]), cell, config.n_classes,
                                                small_box_cells=small_box_cells))
    n = max(1, sum(len(b) for b in boxes))
    l_reg = (F.l1_loss(reg, t_reg, reduction="none") * t_w).sum() / n
    return focal_loss(heat, t_heat) + l_reg


def dice_bce(logits: Tensor, target: Tensor) -> Tensor:
    """Binary cross-entropy plus soft Dice, on soft targets."""
    bce = F.binary_cross_entropy_with_logits(logits, target)
    p = torch.sigmoid(logits)
    dice = 1 - (2 * (p * target).sum() + 1) / (p.sum() + target.sum() + 1)
    return bce + dice


def _load(dataset: Path, cfg: TrainConfig, rng: np.random.Generator, patch: bool = False,
          ) -> tuple[Windows, Windows]:
    train, val = read_split(dataset)
    if cfg.max_images is not None:
        train = sorted(rng.permutation(train)[: cfg.max_images].tolist())
        val = sorted(rng.permutation(val)[: cfg.max_images].tolist()) if val else []
    if not train:
        raise ValueError(f"{dataset}: no training windows")
    return (load_windows(dataset, train, cfg.scale, patch=patch),
            load_windows(dataset, val, cfg.scale, patch=patch))


def _load_all(datasets: list[Path], cfg: TrainConfig, rng: np.random.Generator, patch: bool = False,
              ) -> tuple[Windows, Windows, list[tuple[Windows, Windows]]]:
    """Train and val windows of one directory, or the unions of several (``max_images`` per directory);
    with the per-directory parts. ``patch``: the windows as a patch-stem detector takes them."""
    parts = [_load(d, cfg, rng, patch) for d in datasets]
    if len(parts) == 1:
        return parts[0][0], parts[0][1], parts
    return (concat_windows([p[0] for p in parts], prefixes=[f"{k}:" for k in range(len(parts))]),
            concat_windows([p[1] for p in parts], prefixes=[f"{k}:" for k in range(len(parts))]), parts)


def _one_dataset_info(dataset: Path, tr: Windows, va: Windows) -> dict[str, Any]:
    info: dict[str, Any] = {"dir": str(dataset), "train_windows": len(tr), "val_windows": len(va)}
    try:
        m = json.loads((dataset / "manifest.json").read_text())
        info.update({"seed": m.get("seed"), "devices": m.get("devices")})
        if m.get("kinds") is not None:
            info["kinds"] = m["kinds"]
    except (OSError, ValueError):
        info.update({"seed": None, "devices": None})
    return info


def _dataset_info(datasets: list[Path], tr: Windows, va: Windows, parts: list[tuple[Windows, Windows]],
                  ) -> dict[str, Any]:
    """The manifest's ``data``: one directory's figures; for several, the union's window counts, the first
    directory's ``seed`` (the main set), every directory's in ``seeds``, and each one's in ``datasets``."""
    if len(datasets) == 1:
        return _one_dataset_info(datasets[0], tr, va)
    each = [_one_dataset_info(d, t, v) for d, (t, v) in zip(datasets, parts, strict=True)]
    devices = [e["devices"] for e in each]
    return {"dir": [str(d) for d in datasets], "train_windows": len(tr), "val_windows": len(va),
            "seed": each[0]["seed"], "seeds": [e["seed"] for e in each],
            "devices": sum(devices) if all(isinstance(n, int) for n in devices) else None, "datasets": each}


def _fit(kind: str, model: nn.Module, step_loss: Callable[[nn.Module, Tensor, list[Any], Tensor], Tensor],
         dataset: Datasets, out: str | Path, cfg: TrainConfig, progress: Progress | None) -> TrainResult:
    datasets, out = dataset_dirs(dataset), Path(out)
    where = placement(cfg.device)
    if where.main:
        out.mkdir(parents=True, exist_ok=True)
    else:
        progress = None
    model = wrap(model, where)
    t_start = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    tr, va, parts = _load_all(datasets, cfg, rng, getattr(unwrap(model).config, "stem", "area") == "patch")
    crop = None if cfg.crop is None else (cfg.crop[0] // cfg.scale, cfg.crop[1] // cfg.scale)
    aug = Augment(crop=crop, noise=cfg.noise, gain=cfg.gain)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    rf = None if cfg.repeat_threshold is None else repeat_factors(tr.boxes, cfg.scale, cfg.repeat_threshold)
    per_epoch = len(tr) if rf is None else round(float(rf.sum()))
    steps_per_epoch = math.ceil(math.ceil(per_epoch / where.world) / cfg.batch)  # each process: its share
    total = cfg.epochs * steps_per_epoch
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min(1.0, (s + 1) / max(1, steps_per_epoch)) * 0.5 * (1 + math.cos(math.pi * s / max(1, total))))
    model_cfg = asdict(unwrap(model).config)  # type: ignore[call-overload]
    best, best_epoch, history = math.inf, 0, []
    data_info, version = _dataset_info(datasets, tr, va, parts), code_version()
    if rf is not None:
        data_info["repeat_factors"] = {"windows_repeated": int(np.count_nonzero(rf > 1.0)),
                                       "max": float(rf.max()), "windows_per_epoch": per_epoch}
    result = TrainResult(str(out), 0, 0, best, 0.0)
    key = _resume_key(cfg, tr, va)
    first, before_s, resumed = 1, 0.0, []
    if cfg.resume:
        saved = _resume_state(out, key)
        unwrap(model).load_state_dict(saved["model"])
        opt.load_state_dict(saved["optimizer"])
        sched.load_state_dict(saved["scheduler"])
        rng.bit_generator.state = saved["numpy_rng"]
        torch.set_rng_state(saved["torch_rng"])
        best, best_epoch, history = saved["best"], saved["best_epoch"], saved["history"]
        first, before_s = saved["epoch"] + 1, float(saved["seconds"])
        resumed = [*saved["resumed"], saved["epoch"]]
        if saved["epoch"] >= cfg.epochs or saved["epoch"] - best_epoch >= cfg.patience:
            val_parts = [list(v.names if len(va) else t.names) for t, v in parts]
            return TrainResult(str(out), len(history), best_epoch, best, before_s, history,
                               list(va.names if len(va) else tr.names), val_parts)
    for epoch in range(first, cfg.epochs + 1):
        t0 = time.perf_counter()
        model.train()
        if rf is None:
            order = rng.permutation(len(tr)).tolist()
        else:  # windows drawn with replacement in proportion to their repeat factor
            order = rng.choice(len(tr), size=per_epoch, replace=True, p=rf / rf.sum()).tolist()
        order = shard(order, where)  # the same permutation everywhere; each process its share
        losses = []
        for s in range(steps_per_epoch):
            idx = order[s * cfg.batch:(s + 1) * cfg.batch]
            if len(idx) < 2 and len(order) > 1:  # batch norm wants two samples: borrow one
                idx = idx + order[:1]
            imgs, boxes, masks = batch(tr, idx, aug, rng)
            loss = step_loss(model, torch.from_numpy(imgs).to(where.device), boxes,
                             torch.from_numpy(masks).to(where.device))
            opt.zero_grad(set_to_none=True)
            loss.backward()  # type: ignore[no-untyped-call]
            opt.step()
            sched.step()
            losses.append(float(loss.detach()))
            if progress:
                progress(s + 1, steps_per_epoch, f"{kind} epoch {epoch}/{cfg.epochs} loss {np.mean(losses):.4f}")
        val_loss = _validate(unwrap(model), step_loss, va if len(va) else tr, where.device)
        seconds = time.perf_counter() - t0
        history.append({"epoch": epoch, "train_loss": mean_over_processes(float(np.mean(losses)), where),
                        "val_loss": val_loss, "seconds": seconds})
        state = {k: v.detach().cpu() for k, v in unwrap(model).state_dict().items()}
        ckpt = {"kind": kind, "model": state, "config": model_cfg, "epoch": epoch}
        if where.main:
            torch.save(ckpt, out / "last.pt")
        if val_loss < best:
            best, best_epoch = val_loss, epoch
            if where.main:
                torch.save(ckpt, out / "best.pt")
        if progress:
            sys.stderr.write(f"{kind} epoch {epoch}: train {history[-1]['train_loss']:.4f} val {val_loss:.4f} "
                             f"({seconds:.1f} s)\n")
        val_parts = [list(v.names if len(va) else t.names) for t, v in parts]
        result = TrainResult(str(out), len(history), best_epoch, best, before_s + time.perf_counter() - t_start,
                             history, list(va.names if len(va) else tr.names), val_parts)
        manifest = {"kind": kind, "config": asdict(cfg), "model_config": model_cfg, "data": data_info,
                    "code_version": version, "torch": torch.__version__, "epochs_run": result.epochs_run,
                    "best_epoch": best_epoch,
                    "metrics": {"best_val_loss": best, "last_train_loss": history[-1]["train_loss"]},
                    "seconds": result.seconds, "history": history, "placement": where.describe(),
                    **({"resumed_after_epochs": resumed} if resumed else {})}
        if where.main:  # every epoch: a killed run has one, and can go on from it
            (out / "manifest.json").write_text(json.dumps(manifest, indent=1))
            torch.save({"key": key, "epoch": epoch, "model": state, "optimizer": opt.state_dict(),
                        "scheduler": sched.state_dict(), "numpy_rng": rng.bit_generator.state,
                        "torch_rng": torch.get_rng_state(), "best": best, "best_epoch": best_epoch,
                        "history": history, "seconds": result.seconds, "resumed": resumed}, out / "resume.tmp")
            os.replace(out / "resume.tmp", out / "resume.pt")  # a run killed while writing keeps the one before
        if epoch - best_epoch >= cfg.patience:
            break
    return result


def _resume_key(cfg: TrainConfig, tr: Windows, va: Windows) -> str:
    """What a resumed run must share with the stopped one: the recipe (less :data:`RESUME_FREE`) and the
    names of its training and validation windows (so a dataset converted afresh from COCO still matches)."""
    recipe = {k: v for k, v in asdict(cfg).items() if k not in RESUME_FREE}
    text = json.dumps([recipe, list(tr.names), list(va.names)], sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def _resume_state(out: Path, key: str) -> dict[str, Any]:
    """``out``'s resume.pt, or ValueError saying why a run cannot go on from it."""
    path = out / "resume.pt"
    if not path.exists():
        raise ValueError(f"{out}: no resume.pt to go on from (a run writes one after each epoch)")
    try:
        saved: dict[str, Any] = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # a file cut short or not torch's: say which, do not start over silently
        raise ValueError(f"{path}: unreadable ({exc})") from exc
    if saved.get("key") != key:
        raise ValueError(f"{path}: another recipe or other windows than this run's; a run resumes with the "
                         f"same data and options (only {', '.join(RESUME_FREE[1:])} may change)")
    return saved


@torch.no_grad()
def _validate(model: nn.Module, step_loss: Callable[[nn.Module, Tensor, list[Any], Tensor], Tensor],
              data: Windows, device: torch.device | None = None) -> float:
    model.eval()
    rng = np.random.default_rng(0)
    losses = []
    for i in range(len(data)):
        imgs, boxes, masks = batch(data, [i], None, rng)
        losses.append(float(step_loss(model, torch.from_numpy(imgs).to(device), boxes,
                                      torch.from_numpy(masks).to(device))))
    return float(np.mean(losses))


def _det_step(small_box_cells: float) -> Callable[[nn.Module, Tensor, list[Any], Tensor], Tensor]:
    def step(model: nn.Module, imgs: Tensor, boxes: list[Any], _masks: Tensor) -> Tensor:
        assert isinstance(unwrap(model), Detector)
        return detector_loss(model, imgs, boxes, small_box_cells)
    return step


CONTACT_POS_WEIGHT = 20.0
"""The contact's positive pixels weigh this much in its BCE: they are a few in ten thousand device pixels."""


def _seg_step(model: nn.Module, imgs: Tensor, _boxes: list[Any], masks: Tensor) -> Tensor:
    """Dice + BCE on the device mask; where the model has the contact output, a BCE on it with its rare
    positives weighed :data:`CONTACT_POS_WEIGHT`, plus its Dice on batches that hold contact (on the others
    Dice would only teach it to say none)."""
    logits = model(imgs)
    loss = dice_bce(logits[:, :1], masks[:, :1])
    if logits.shape[1] > 1:
        target = masks[:, 1:2]
        weight = torch.tensor(CONTACT_POS_WEIGHT, device=logits.device)
        loss = loss + F.binary_cross_entropy_with_logits(logits[:, 1:2], target, pos_weight=weight)
        if float(target.sum()) > 0.5:
            p = torch.sigmoid(logits[:, 1:2])
            loss = loss + 1 - (2 * (p * target).sum() + 1) / (p.sum() + target.sum() + 1)
    return loss


def train_detector(dataset: Datasets, out: str | Path, cfg: TrainConfig = TrainConfig(),
                   progress: Progress | None = stderr_progress) -> TrainResult:
    """Train a :class:`Detector` on ``dataset`` (one directory or several); checkpoints and manifest into
    ``out``; then choose the device score threshold on the val split with the best checkpoint
    (:func:`write_device_threshold`)."""
    with _deterministic(cfg.seed, cfg.threads):
        if cfg.init is not None:
            model = load_detector(cfg.init).train()
            if model.config.scale != cfg.scale:
                raise ValueError(f"{cfg.init}: scale {model.config.scale}, not the configured {cfg.scale}")
            if cfg.channels is not None and cfg.channels != model.config.in_channels:
                raise ValueError(f"{cfg.init}: reads {model.config.in_channels} channels, not {cfg.channels}")
            if cfg.stem is not None and cfg.stem != model.config.stem:
                if (model.config.stem, cfg.stem) != ("area", "patch"):
                    raise ValueError(f"{cfg.init}: a {model.config.stem} stem does not become {cfg.stem}")
                model = patch_from_area(model)
        else:
            kw: dict[str, Any] = {} if cfg.width is None else {"width": cfg.width}
            if cfg.stem is not None:
                kw["stem"] = cfg.stem
            if cfg.channels is not None:
                kw["in_channels"] = cfg.channels
            model = Detector(DetectorConfig(scale=cfg.scale, **kw))
        result = _fit("detector", model, _det_step(cfg.small_box_cells), dataset, out, cfg, progress)
        dirs = dataset_dirs(dataset)
        if not placement(cfg.device).main:  # the first process chooses and writes it
            return result
        write_device_threshold(Path(out), dirs if len(dirs) > 1 else dirs[0],
                               result.val_by_dataset if len(dirs) > 1 else result.val_names)
        return result


def write_device_threshold(run: str | Path, dataset: Datasets,
                           names: Sequence[str] | Sequence[Sequence[str] | None] | None = None,
                           ) -> dict[str, Any] | None:
    """Choose the device score threshold of the run's ``best.pt`` on the windows ``names`` of ``dataset``
    (None: its val split) with :func:`~.threshold.choose_device_threshold` on
    :func:`~.threshold.device_scores`, and store it in the run's ``manifest.json`` as ``device_threshold``
    (the threshold, the rule's miss cost, the counts it gives there, and the windows it was chosen on) and as
    the bare ``device_score_threshold``. Several directories (``dataset`` a list, ``names`` then one list or
    None per directory): the scores of all their val devices together. Returns that entry; None (and nothing
    written) when a directory lacks ``devices.json`` (the per-device truth) or the windows show none of the
    devices."""
    run = Path(run)
    dirs = dataset_dirs(dataset)
    per_dir: list[list[str] | None]
    if names is None:
        per_dir = [None] * len(dirs)
    elif isinstance(dataset, str | Path):  # one directory: ``names`` are its window names
        per_dir = [[str(n) for n in names]]
    else:  # several: one list of names (or None) per directory
        per_dir = [None if n is None else [str(v) for v in n] for n in names]
    if len(per_dir) != len(dirs):
        raise ValueError(f"{len(per_dir)} name lists for {len(dirs)} dataset directories")
    if not all((d / "devices.json").exists() for d in dirs):
        return None
    detector = load_detector(run / "best.pt")
    scores: list[float] = []
    truth: list[bool] = []
    n_windows, all_val_devices = 0, True
    for d, chosen_names in zip(dirs, per_dir, strict=True):
        these = read_split(d)[1] if chosen_names is None else chosen_names
        devices = json.loads((d / "split.json").read_text()).get("val_devices")  # every window of a val
        all_val_devices &= devices is not None  # device is a val window: only those count
        s, t = device_scores(detector, d, these, devices)
        scores += s
        truth += t
        n_windows += len(these)
    if not scores:
        return None
    chosen = choose_device_threshold(scores, truth)
    entry = {**chosen.to_json(), "split": "val", "windows": n_windows, "checkpoint": "best.pt",
             "devices": "val_devices" if all_val_devices else "all in the windows"}
    if len(dirs) > 1:
        entry["datasets"] = [str(d) for d in dirs]
    manifest = json.loads((run / "manifest.json").read_text())
    manifest["device_threshold"] = entry
    manifest["device_score_threshold"] = entry["threshold"]  # the bare figure, for readers of the manifest
    (run / "manifest.json").write_text(json.dumps(manifest, indent=1))
    return entry


def with_contact(model: UNet) -> UNet:
    """``model`` with the contact output beside its device output: the same device logits, a contact
    logit that starts at about −4 (probability 0.02) everywhere. A model that has it is returned as is."""
    if model.config.outputs >= 2:
        return model
    grown = UNet(replace(model.config, outputs=2))
    state = model.state_dict()
    own = grown.state_dict()
    for k, v in state.items():
        if k == "out.weight":
            own[k][:1] = v
            own[k][1:] = 0.0
        elif k == "out.bias":
            own[k][:1] = v
            own[k][1:] = -4.0
        else:
            own[k] = v
    grown.load_state_dict(own)
    return grown


def train_segmenter(dataset: Datasets, out: str | Path, cfg: TrainConfig = TrainConfig(),
                    progress: Progress | None = stderr_progress) -> TrainResult:
    """Train a :class:`UNet` with the device and contact outputs on ``dataset`` (an ``init`` with the device
    output alone gains the contact output: :func:`with_contact`); checkpoints and manifest into ``out``."""
    with _deterministic(cfg.seed, cfg.threads):
        if cfg.init is not None:
            model = with_contact(load_segmenter(cfg.init)).train()
            if model.config.scale != cfg.scale:
                raise ValueError(f"{cfg.init}: scale {model.config.scale}, not the configured {cfg.scale}")
        else:
            kw = {} if cfg.width is None else {"width": cfg.width}
            model = UNet(UNetConfig(scale=cfg.scale, outputs=2, **kw))
        return _fit("segmenter", model, _seg_step, dataset, out, cfg, progress)
