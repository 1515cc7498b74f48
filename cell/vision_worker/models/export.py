"""ONNX export of the detector and the segmenter, ONNX Runtime inference, and their latency benchmark.

Both models are exported whole-window (``forward_window``: the reduction to the model's scale is part of the
graph) with the TorchScript-based exporter (``dynamo=False``), batch 1 and the window's size fixed, so
ONNX Runtime can plan the graph once. The torch path stays for tests and hosts without onnxruntime.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from cell.vision_worker.models.detector import Detector, DetectorConfig
from cell.vision_worker.models.unet import UNet, UNetConfig
from cell.vision_worker.models.verifier import Verifier, VerifierConfig, battery_probabilities

WINDOW_ROWS = 876
WINDOW_COLS = 2000


class _WindowHead(nn.Module):
    """``forward_window`` as ``forward``, which is what the exporter traces."""

    def __init__(self, model: Detector | UNet) -> None:
        super().__init__()
        self.model = model

    def forward(self, x: Tensor) -> Any:
        return self.model.forward_window(x)


def export_onnx(model: Detector | UNet, path: str | Path, rows: int = WINDOW_ROWS, cols: int = WINDOW_COLS) -> Path:
    """Write ``model`` (whole window in, its outputs out) to ``path`` as ONNX; returns the path."""
    model.eval()
    example = torch.zeros(1, model.config.in_channels, rows, cols)
    names = ["heat", "reg"] if isinstance(model, Detector) else ["logits"]
    path = Path(path)
    head = _WindowHead(model).eval()
    with warnings.catch_warnings():
        # The window's size is fixed in the graph on purpose (the tracer warns that it is), and the
        # TorchScript-based exporter is the one asked for (torch warns that it is the legacy one).
        warnings.filterwarnings("ignore", message="Converting a tensor to a Python")
        warnings.filterwarnings("ignore", message="You are using the legacy TorchScript-based ONNX export")
        torch.onnx.export(head, (example,), str(path), input_names=["window"], output_names=names,
                          opset_version=17, dynamo=False)
    return path


def onnx_session(path: str | Path, threads: int = 2) -> Any:
    """An ONNX Runtime session on the CPU with ``threads`` intra-op threads that sleep, never spin, while they
    wait for work: the worker shares its host with a real-time controller, emulator and plant, and an idle
    spinning pool took more than half the worker's CPU here (a window: 54 ms of CPU spinning, 23 ms not, at
    the same latency, docs/decisions/0015-realtime-twin.md)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    opts.add_session_config_entry("session.inter_op.allow_spinning", "0")
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def onnx_run(session: Any, window: np.ndarray[Any, Any]) -> list[np.ndarray[Any, Any]]:
    """Outputs of ``session`` for one window (1, C, H, W) float32 in 0..1."""
    return list(session.run(None, {"window": window.astype(np.float32)}))


def bench_models(repeats: int = 10, threads: int = 2, workdir: str | Path | None = None,
                 detector: Detector | None = None, segmenter: UNet | None = None,
                 candidates: int = 16) -> dict[str, float]:
    """Detector + segmenter latency per window (876 × 2000) in torch and ONNX Runtime, and the verifier's on
    ``candidates`` detections of a window (crops cut from the window and the network, torch), medians of
    ``repeats``.

    Latency does not depend on the weights, so untrained models stand in when none are given.
    """
    import tempfile

    det = detector or Detector(DetectorConfig())
    seg = segmenter or UNet(UNetConfig())
    det.eval()
    seg.eval()
    x = torch.rand(1, det.config.in_channels, WINDOW_ROWS, WINDOW_COLS)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        with torch.no_grad():
            det.forward_window(x)
            seg.forward_window(x)
            t = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                det.forward_window(x)
                seg.forward_window(x)
                t.append(time.perf_counter() - t0)
        torch_ms = float(np.median(t)) * 1e3
    finally:
        torch.set_num_threads(before)
    with tempfile.TemporaryDirectory(dir=workdir) as d:
        s_det = onnx_session(export_onnx(det, Path(d) / "detector.onnx"), threads)
        s_seg = onnx_session(export_onnx(seg, Path(d) / "segmenter.onnx"), threads)
        xn = x.numpy()
        onnx_run(s_det, xn)
        onnx_run(s_seg, xn)
        t = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            onnx_run(s_det, xn)
            onnx_run(s_seg, xn)
            t.append(time.perf_counter() - t0)
        onnx_ms = float(np.median(t)) * 1e3
    verifier = Verifier(VerifierConfig()).eval()
    window = (np.random.default_rng(0).random((WINDOW_ROWS, WINDOW_COLS, 3)) * 255).astype(np.uint8)
    side = np.linspace(20.0, 200.0, candidates)
    boxes = [(100.0 + 110 * i, 300.0, 100.0 + 110 * i + s_px, 300.0 + 0.6 * s_px) for i, s_px in enumerate(side)]
    torch.set_num_threads(threads)
    try:
        battery_probabilities(verifier, window, boxes)
        t = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            battery_probabilities(verifier, window, boxes)
            t.append(time.perf_counter() - t0)
        verifier_ms = float(np.median(t)) * 1e3
    finally:
        torch.set_num_threads(before)
    return {"torch_ms": torch_ms, "onnx_ms": onnx_ms, "verifier_ms": verifier_ms,
            "candidates": float(candidates), "threads": float(threads)}
