"""The models as the worker runs them: one window in, battery boxes and the device mask out.

Two backends behind one small protocol: ONNX Runtime (the default: the shipped checkpoints exported once
to ONNX with ``dynamo=False`` and cached beside the user's other caches, keyed by the checkpoint's hash)
and plain torch (always there; the tests can run without onnxruntime). Both decode the detector's heat map
with the same torch code (:func:`cell.vision_worker.models.detector.decode`), so they give the same boxes
up to float rounding. Where a verifier ships, both run it in torch on the full-resolution crops of the
detections (a few 64 × 64 crops a window) and give the verified scores
(:func:`cell.vision_worker.models.verifier.verify`); the threshold then applies to those.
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
from cell.vision_worker.models.checkpoint import load_detector, load_segmenter
from cell.vision_worker.models.detector import Detector, decode, to_input
from cell.vision_worker.models.unet import UNet, device_mask
from cell.vision_worker.models.verifier import Verifier, verify


class WindowModels(Protocol):
    """Detector and segmenter on one window."""

    def run(self, image: NDArray[np.uint8]) -> tuple[list[BatteryBox], NDArray[np.bool_]]:
        """Battery boxes (window pixels, score ≥ the backend's threshold) and the device mask of an
        (H, W, C) uint8 window."""
        ...


def _boxes(heat: torch.Tensor, reg: torch.Tensor, stride: int, image: NDArray[np.uint8], threshold: float,
           verifier: Verifier | None) -> list[BatteryBox]:
    """Decoded boxes with a score ≥ ``threshold``; verified scores with a ``verifier`` (a verified score
    √(s·p) ≥ t needs the detector's s ≥ t², so the detector is decoded down to t²)."""
    size = (int(image.shape[0]), int(image.shape[1]))
    decode_at = threshold * threshold if verifier is not None else threshold
    dets = verify(verifier, image, decode(heat, reg, stride, size=size, threshold=decode_at)[0])
    return [BatteryBox(d.cls, d.score, d.x0, d.y0, d.x1, d.y1) for d in dets if d.score >= threshold]


class TorchModels:
    """The torch backend on ``threads`` intra-op threads."""

    def __init__(self, detector: Detector, segmenter: UNet, threshold: float, threads: int = 2,
                 verifier: Verifier | None = None) -> None:
        torch.set_num_threads(threads)
        self.detector = detector.eval()
        self.segmenter = segmenter.eval()
        self.verifier = verifier.eval() if verifier is not None else None
        self.threshold = threshold

    @torch.no_grad()
    def run(self, image: NDArray[np.uint8]) -> tuple[list[BatteryBox], NDArray[np.bool_]]:
        """See :class:`WindowModels`."""
        x = to_input(image)
        heat, reg = self.detector.forward_window(x)
        logits = self.segmenter.forward_window(x)
        return (_boxes(heat, reg, self.detector.config.stride, image, self.threshold, self.verifier),
                device_mask(logits[0].numpy()))


class OnnxModels:
    """The ONNX Runtime backend (sessions of the exported graphs, ``threads`` intra-op threads)."""

    def __init__(self, detector: Detector, segmenter: UNet, threshold: float, threads: int = 2,
                 rows: int = 876, cols: int = 2000, cache: Path | None = None,
                 keys: tuple[str, str] | None = None, verifier: Verifier | None = None) -> None:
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
        self.verifier = verifier.eval() if verifier is not None else None
        self.shape = (rows, cols)

    def run(self, image: NDArray[np.uint8]) -> tuple[list[BatteryBox], NDArray[np.bool_]]:
        """See :class:`WindowModels`."""
        x = to_input(image).numpy()
        heat, reg = self._det.run(None, {"window": x})
        (logits,) = self._seg.run(None, {"window": x})
        return (_boxes(torch.from_numpy(heat), torch.from_numpy(reg), self.stride, image, self.threshold,
                       self.verifier), device_mask(logits[0]))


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
                detector: str | Path | None = None, segmenter: str | Path | None = None,
                verifier: str | Path | None = None, use_verifier: bool = True) -> WindowModels:
    """The detector and segmenter (the shipped ones unless paths are given) on ``backend``, with the
    verifier ``verifier`` (checked against the detector) or, for the shipped detector, the shipped one where
    it ships (``use_verifier=False``: none); the score threshold defaults to the shipped device threshold
    (:func:`device_threshold`)."""
    from cell.vision_worker.models.shipped import load_shipped_verifier, load_verifier_for, shipped_path

    det_path = detector or shipped_path("detector")
    det = load_detector(det_path)
    seg = load_segmenter(segmenter or shipped_path("segmenter"))
    ver: Verifier | None = None
    if use_verifier and verifier is not None:
        ver = load_verifier_for(verifier, det_path)
    elif use_verifier and detector is None:
        ver = load_shipped_verifier()
    thr = threshold if threshold else device_threshold()
    if backend == "torch":
        return TorchModels(det, seg, thr, threads, verifier=ver)
    if backend == "onnx":
        return OnnxModels(det, seg, thr, threads, verifier=ver)
    raise ValueError(f"unknown backend {backend!r} (onnx or torch)")


def device_threshold() -> float:
    """The score from which a detection makes its device a battery device: the shipped models', chosen on
    the validation split by ``cell train`` (:func:`cell.vision_worker.models.shipped.device_score_threshold`:
    on verified scores where a verifier ships)."""
    from cell.vision_worker.models.shipped import device_score_threshold

    try:
        return device_score_threshold()
    except FileNotFoundError:
        from cell.vision_worker.metrics import DEFAULT_SCORE_THRESHOLD

        return DEFAULT_SCORE_THRESHOLD
