"""The models as the worker runs them: one window in, battery boxes and the device mask out.

Two backends behind one small protocol: ONNX Runtime (the default: the shipped graphs, ``shipped/*.onnx``,
exported from the shipped checkpoints; other checkpoints exported once with ``dynamo=False`` and cached,
keyed by their weights) and plain torch (for tests and training hosts). Both decode the detector's heat map
with the same numpy code (:func:`cell.vision_worker.models.boxes.decode`) and run the verifier, where one
ships, on the same full-resolution crops of the detections (:mod:`cell.vision_worker.models.crops`: a few
64 × 64 crops a window), ONNX Runtime in its own graph; the threshold then applies to the verified scores.
The ONNX backend with the shipped models imports no torch: a vision host installs none.
"""

from __future__ import annotations

import hashlib
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from cell.vision_worker.fusion import BatteryBox
from cell.vision_worker.models.boxes import Detection, decode, window_input
from cell.vision_worker.models.crops import VerifierConfig, crops_of, verified_score
from cell.vision_worker.models.regions import (
    ModelStats,
    OpenBeltSkip,
    Region,
    by_regions,
    content_regions,
    whole_window,
)

if TYPE_CHECKING:
    from cell.vision_worker.models.detector import Detector
    from cell.vision_worker.models.unet import UNet
    from cell.vision_worker.models.verifier import Verifier

Probabilities = Callable[[NDArray[np.uint8], Sequence[Sequence[float]]], NDArray[np.float32]]
"""A verifier as the backends run it: the window and boxes in, each box's probability of lying on a battery."""


class WindowModels(Protocol):
    """Detector and segmenter on one window; ``stats`` says how much of the windows they saw and where their
    time went."""

    stats: ModelStats

    def run(self, image: NDArray[np.uint8]) -> tuple[list[BatteryBox], NDArray[np.bool_]]:
        """Battery boxes (window pixels, score ≥ the backend's threshold) and the device mask of an
        (H, W, C) uint8 window."""
        ...


def _boxes(heat: Any, reg: Any, stride: int, image: NDArray[np.uint8], threshold: float,
           probabilities: Probabilities | None, stats: ModelStats) -> list[BatteryBox]:
    """Decoded boxes with a score ≥ ``threshold``; verified scores with a verifier's ``probabilities`` (a
    verified score √(s·p) ≥ t needs the detector's s ≥ t², so the detector is decoded down to t²)."""
    size = (int(image.shape[0]), int(image.shape[1]))
    decode_at = threshold * threshold if probabilities is not None else threshold
    t0 = time.perf_counter()
    dets: list[Detection] = decode(heat, reg, stride, size=size, threshold=decode_at)[0]
    t1 = time.perf_counter()
    stats.decode_s += t1 - t0
    if probabilities is not None and dets:
        p = probabilities(image, [(d.x0, d.y0, d.x1, d.y1) for d in dets])
        stats.verifier_s += time.perf_counter() - t1
        dets = [Detection(d.cls, verified_score(d.score, float(q)), d.x0, d.y0, d.x1, d.y1)
                for d, q in zip(dets, p, strict=True)]
    return [d for d in dets if d.score >= threshold]


def _parts(image: NDArray[np.uint8], skip: OpenBeltSkip | None, stats: ModelStats) -> list[Region]:
    """The parts of ``image`` the networks run on: those that hold something, or the whole window (timed)."""
    t0 = time.perf_counter()
    parts = whole_window(image) if skip is None else content_regions(image, skip)
    stats.parts_s += time.perf_counter() - t0
    return parts


def torch_networks(detector: Detector, segmenter: UNet, part: NDArray[np.uint8], stats: ModelStats | None = None
                   ) -> tuple[Any, Any, NDArray[np.float32]]:
    """The torch detector and segmenter on one window or part of one (:data:`~.models.regions.RawModels`):
    heat logits, reg and the segmenter's logits as numpy; timed into ``stats`` where given."""
    import torch

    with torch.no_grad():
        x = torch.from_numpy(window_input(part))
        t0 = time.perf_counter()
        heat, reg = detector.forward_window(x)
        t1 = time.perf_counter()
        logits = segmenter.forward_window(x)
        if stats is not None:
            stats.segmenter_s += time.perf_counter() - t1
            stats.detector_s += t1 - t0
    return heat.numpy(), reg.numpy(), logits[0].numpy()


class TorchModels:
    """The torch backend on ``threads`` intra-op threads; with ``skip``, the networks run only on the parts
    of a window that hold something (:mod:`cell.vision_worker.models.regions`)."""

    def __init__(self, detector: Detector, segmenter: UNet, threshold: float, threads: int = 2,
                 verifier: Verifier | None = None, skip: OpenBeltSkip | None = None) -> None:
        import torch

        torch.set_num_threads(threads)
        self.detector = detector.eval()
        self.segmenter = segmenter.eval()
        self.verifier = verifier.eval() if verifier is not None else None
        self.threshold = threshold
        self.skip = skip
        self.stats = ModelStats()

    def _raw(self, part: NDArray[np.uint8]) -> tuple[Any, Any, NDArray[np.float32]]:
        return torch_networks(self.detector, self.segmenter, part, self.stats)

    def run(self, image: NDArray[np.uint8]) -> tuple[list[BatteryBox], NDArray[np.bool_]]:
        """See :class:`WindowModels`."""
        from cell.vision_worker.models.verifier import battery_probabilities

        ver = self.verifier
        parts = _parts(image, self.skip, self.stats)
        heat, reg, mask = by_regions(image, parts, self._raw, self.detector.config.stride, self.stats)
        probabilities = None if ver is None else (lambda im, boxes: battery_probabilities(ver, im, boxes))
        return _boxes(heat, reg, self.detector.config.stride, image, self.threshold, probabilities, self.stats), mask


class OnnxModels:
    """The ONNX Runtime backend: sessions of the graphs at ``detector``, ``segmenter`` and (where given)
    ``verifier`` on ``threads`` intra-op threads; no torch (:func:`load_models` gives the shipped graphs, or
    exports other checkpoints first). With ``skip`` the detector and segmenter run only on the parts of a
    window that hold something (:mod:`cell.vision_worker.models.regions`; their graphs must take any size),
    the verifier on the whole window's crops as before."""

    def __init__(self, detector: Path, segmenter: Path, stride: int, threshold: float, threads: int = 2,
                 verifier: Path | None = None, verifier_config: VerifierConfig | None = None,
                 skip: OpenBeltSkip | None = None) -> None:
        from cell.vision_worker.models.sessions import onnx_session

        self._det = onnx_session(detector, threads)
        self._seg = onnx_session(segmenter, threads)
        self._ver = onnx_session(verifier, 1) if verifier is not None else None
        self.verifier_config = verifier_config or VerifierConfig()
        self.stride = stride
        self.threshold = threshold
        self.skip = skip
        self.stats = ModelStats()

    def probabilities(self, image: NDArray[np.uint8], boxes: Sequence[Sequence[float]]) -> NDArray[np.float32]:
        """The verifier's probability per box (:data:`Probabilities`)."""
        assert self._ver is not None
        crops, sizes = crops_of(image, boxes, self.verifier_config)
        x = np.ascontiguousarray(crops.transpose(0, 3, 1, 2), dtype=np.float32) / 255.0
        (logits,) = self._ver.run(None, {"crops": x, "sizes": sizes})
        p: NDArray[np.float32] = (1.0 / (1.0 + np.exp(-np.asarray(logits, np.float64)))).astype(np.float32)
        return p

    def _raw(self, part: NDArray[np.uint8]) -> tuple[Any, Any, NDArray[np.float32]]:
        st = self.stats
        x = window_input(part)
        t0 = time.perf_counter()
        heat, reg = self._det.run(None, {"window": x})
        t1 = time.perf_counter()
        (logits,) = self._seg.run(None, {"window": x})
        st.segmenter_s += time.perf_counter() - t1
        st.detector_s += t1 - t0
        return heat, reg, logits[0]

    def run(self, image: NDArray[np.uint8]) -> tuple[list[BatteryBox], NDArray[np.bool_]]:
        """See :class:`WindowModels`."""
        heat, reg, mask = by_regions(image, _parts(image, self.skip, self.stats), self._raw, self.stride, self.stats)
        return (_boxes(heat, reg, self.stride, image, self.threshold,
                       self.probabilities if self._ver is not None else None, self.stats), mask)


def _exported(model: Any, cache: Path, rows: int, cols: int) -> Path:
    """``model``'s ONNX graph in ``cache``, exported (with torch) unless it is there: keyed by its weights."""
    from cell.vision_worker.models.export import export_onnx, export_verifier_onnx
    from cell.vision_worker.models.verifier import Verifier

    cache.mkdir(parents=True, exist_ok=True)
    is_verifier = isinstance(model, Verifier)
    path = cache / (f"{_model_key(model)}-verifier.onnx" if is_verifier else
                    f"{_model_key(model)}-{rows}x{cols}-any.onnx")  # "-any": the graph takes any size
    if not path.exists():
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        if is_verifier:
            export_verifier_onnx(model, tmp)
        else:
            export_onnx(model, tmp, rows, cols)
        tmp.replace(path)
    return path


def onnx_cache_dir() -> Path:
    """Where exported graphs are kept: ``$CELL_CACHE`` or ``$XDG_CACHE_HOME/cell`` or ``~/.cache/cell``."""
    base = os.environ.get("CELL_CACHE") or os.path.join(os.environ.get("XDG_CACHE_HOME") or
                                                        os.path.expanduser("~/.cache"), "cell")
    return Path(base) / "onnx"


def _model_key(model: Any) -> str:
    h = hashlib.sha256()
    for name, t in model.state_dict().items():
        h.update(name.encode())
        h.update(t.detach().cpu().numpy().tobytes())
    return h.hexdigest()[:16]


def load_models(backend: str = "onnx", threads: int = 2, threshold: float | None = None,
                detector: str | Path | None = None, segmenter: str | Path | None = None,
                verifier: str | Path | None = None, use_verifier: bool = True,
                skip: OpenBeltSkip | None = None, precision: str = "float") -> WindowModels:
    """The detector and segmenter (the shipped ones unless paths are given) on ``backend``, with the
    verifier ``verifier`` (checked against the detector) or, for the shipped detector, the shipped one where
    it ships (``use_verifier=False``: none); the score threshold defaults to the shipped device threshold
    (:func:`device_threshold`). ONNX with the shipped models runs their shipped graphs and needs no torch;
    other checkpoints (or stale graphs) are exported once, with torch, into :func:`onnx_cache_dir`. ``skip``:
    run the detector and segmenter only where the window holds something (:class:`OpenBeltSkip`; ignored,
    the whole window seen, for shipped graphs exported before their graphs took any size). ``precision``
    "int8": the shipped detector's and segmenter's int8 graphs (:mod:`.models.quantize`); ValueError where
    they cannot be had (another backend or checkpoint, or none current ship)."""
    from cell.vision_worker.models.shipped import shipped_graphs

    thr = threshold if threshold else device_threshold()
    if backend not in ("onnx", "torch"):
        raise ValueError(f"unknown backend {backend!r} (onnx or torch)")
    shipped = backend == "onnx" and detector is None and segmenter is None and verifier is None
    graphs = shipped_graphs(precision) if shipped else None
    if precision != "float" and graphs is None:
        raise ValueError(f"precision {precision!r} needs the shipped models on ONNX Runtime and their current "
                         f"{precision} graphs (python -m cell.run.quantize)" if shipped else
                         f"precision {precision!r} is for the shipped models on ONNX Runtime only")
    if graphs is not None:
        ver_cfg = VerifierConfig(**graphs.verifier_config) if graphs.verifier_config else None
        return OnnxModels(graphs.detector, graphs.segmenter, graphs.stride, thr, threads,
                          graphs.verifier if use_verifier else None, ver_cfg, skip if graphs.any_size else None)
    from cell.vision_worker.models.checkpoint import load_detector, load_segmenter
    from cell.vision_worker.models.shipped import load_shipped_verifier, load_verifier_for, shipped_path

    det_path = detector or shipped_path("detector")
    det = load_detector(det_path)
    seg = load_segmenter(segmenter or shipped_path("segmenter"))
    ver: Verifier | None = None
    if use_verifier and verifier is not None:
        ver = load_verifier_for(verifier, det_path)
    elif use_verifier and detector is None:
        ver = load_shipped_verifier()
    if backend == "torch":
        return TorchModels(det, seg, thr, threads, verifier=ver, skip=skip)
    from cell.vision_worker.models.export import WINDOW_COLS, WINDOW_ROWS

    cache = onnx_cache_dir()
    return OnnxModels(_exported(det, cache, WINDOW_ROWS, WINDOW_COLS), _exported(seg, cache, WINDOW_ROWS, WINDOW_COLS),
                      det.config.stride, thr, threads, None if ver is None else _exported(ver, cache, 0, 0),
                      None if ver is None else ver.config, skip)


def device_threshold() -> float:
    """The score from which a detection makes its device a battery device: the shipped models', chosen on
    the validation split by ``cell train`` (:func:`cell.vision_worker.models.shipped.device_score_threshold`:
    on verified scores where a verifier ships)."""
    from cell.vision_worker.models.shipped import device_score_threshold

    try:
        return device_score_threshold()
    except FileNotFoundError:
        from cell.vision_worker.models.decision import DEFAULT_SCORE_THRESHOLD

        return DEFAULT_SCORE_THRESHOLD
