"""The models as the worker runs them: one window in, battery boxes and the device mask out.

Two backends behind one small protocol: ONNX Runtime (the default: the shipped checkpoints exported once
to ONNX with ``dynamo=False`` and cached beside the user's other caches, keyed by the checkpoint's hash)
and plain torch (always there; the tests can run without onnxruntime). Both decode the detector's heat map
with the same torch code (:func:`cell.vision_worker.models.detector.decode`), so they give the same boxes
up to float rounding.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
from numpy.typing import NDArray

from cell.vision_worker.fusion import BatteryBox
from cell.vision_worker.models.detector import Detector, decode, to_input
from cell.vision_worker.models.train import load_detector, load_segmenter
from cell.vision_worker.models.unet import UNet


class WindowModels(Protocol):
    """Detector and segmenter on one window."""

    def run(self, image: NDArray[np.uint8]) -> tuple[list[BatteryBox], NDArray[np.bool_]]:
        """Battery boxes (window pixels, score ≥ the backend's threshold) and the device mask of an
        (H, W, C) uint8 window."""
        ...


def _boxes(heat: torch.Tensor, reg: torch.Tensor, stride: int, size: tuple[int, int],
           threshold: float) -> list[BatteryBox]:
    dets = decode(heat, reg, stride, size=size, threshold=threshold)[0]
    return [BatteryBox(d.cls, d.score, d.x0, d.y0, d.x1, d.y1) for d in dets]


class TorchModels:
    """The torch backend on ``threads`` intra-op threads."""

    def __init__(self, detector: Detector, segmenter: UNet, threshold: float, threads: int = 2) -> None:
        torch.set_num_threads(threads)
        self.detector = detector.eval()
        self.segmenter = segmenter.eval()
        self.threshold = threshold

    @torch.no_grad()
    def run(self, image: NDArray[np.uint8]) -> tuple[list[BatteryBox], NDArray[np.bool_]]:
        """See :class:`WindowModels`."""
        x = to_input(image)
        heat, reg = self.detector.forward_window(x)
        logits = self.segmenter.forward_window(x)
        size = (int(image.shape[0]), int(image.shape[1]))
        return (_boxes(heat, reg, self.detector.config.stride, size, self.threshold),
                np.asarray(logits[0, 0].numpy() > 0.0))


class OnnxModels:
    """The ONNX Runtime backend (sessions of the exported graphs, ``threads`` intra-op threads)."""

    def __init__(self, detector: Detector, segmenter: UNet, threshold: float, threads: int = 2,
                 rows: int = 876, cols: int = 2000, cache: Path | None = None,
                 keys: tuple[str, str] | None = None) -> None:
        from cell.vision_worker.models.export import export_onnx, onnx_session

        cache = cache or onnx_cache_dir()
        cache.mkdir(parents=True, exist_ok=True)
        k_det, k_seg = keys or (_model_key(detector), _model_key(segmenter))
        paths = []
        for model, key in ((detector, k_det), (segmenter, k_seg)):
            path = cache / f"{key}-{rows}x{cols}.onnx"
            if not path.exists():
                tmp = path.with_suffix(f".{os.getpid()}.tmp")
                export_onnx(model, tmp, rows, cols)
                tmp.replace(path)
            paths.append(path)
        self._det = onnx_session(paths[0], threads)
        self._seg = onnx_session(paths[1], threads)
        self.stride = detector.config.stride
        self.threshold = threshold
        self.shape = (rows, cols)

    def run(self, image: NDArray[np.uint8]) -> tuple[list[BatteryBox], NDArray[np.bool_]]:
        """See :class:`WindowModels`."""
        x = to_input(image).numpy()
        heat, reg = self._det.run(None, {"window": x})
        (logits,) = self._seg.run(None, {"window": x})
        size = (int(image.shape[0]), int(image.shape[1]))
        return (_boxes(torch.from_numpy(heat), torch.from_numpy(reg), self.stride, size, self.threshold),
                np.asarray(logits[0, 0] > 0.0))


def onnx_cache_dir() -> Path:
    """Where exported graphs are kept: ``$CELL_CACHE`` or ``$XDG_CACHE_HOME/cell`` or ``~/.cache/cell``."""
    base = os.environ.get("CELL_CACHE") or os.path.join(os.environ.get("XDG_CACHE_HOME") or
                                                        os.path.expanduser("~/.cache"), "cell")
    return Path(base) / "onnx"


def _model_key(model: torch.nn.Module) -> str:
    h = hashlib.sha256()
    for name, t in model.state_dict().items():
        h.update(name.encode())
        h.update(t.detach().cpu().numpy().tobytes())
    return h.hexdigest()[:16]


def load_models(backend: str = "onnx", threads: int = 2, threshold: float | None = None,
                detector: str | Path | None = None, segmenter: str | Path | None = None) -> WindowModels:
    """The detector and segmenter (the shipped ones unless paths are given) on ``backend``; the score
    threshold defaults to the shipped detector's device threshold."""
    from cell.vision_worker.models.shipped import shipped_path

    det = load_detector(detector or shipped_path("detector"))
    seg = load_segmenter(segmenter or shipped_path("segmenter"))
    thr = threshold if threshold else device_threshold()
    if backend == "torch":
        return TorchModels(det, seg, thr, threads)
    if backend == "onnx":
        return OnnxModels(det, seg, thr, threads)
    raise ValueError(f"unknown backend {backend!r} (onnx or torch)")


def device_threshold() -> float:
    """The score from which a detection makes its device a battery device: the shipped detector's, chosen on
    its validation split by ``cell train`` (:func:`cell.vision_worker.models.shipped.device_score_threshold`)."""
    from cell.vision_worker.models.shipped import device_score_threshold

    try:
        return device_score_threshold()
    except FileNotFoundError:
        from cell.vision_worker.metrics import DEFAULT_SCORE_THRESHOLD

        return DEFAULT_SCORE_THRESHOLD
