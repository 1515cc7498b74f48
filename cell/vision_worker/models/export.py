"""ONNX export of the detector and the segmenter, and ONNX Runtime inference (their latency benchmark:
:mod:`cell.bench.vision_models`).

Both models are exported whole-window (``forward_window``: the reduction to the model's scale is part of the
graph) with the TorchScript-based exporter (``dynamo=False``), batch 1 and the window's size fixed, so
ONNX Runtime can plan the graph once. The torch path stays for tests and hosts without onnxruntime.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from cell.vision_worker.models.detector import WINDOW_CHANNELS, Detector
from cell.vision_worker.models.unet import UNet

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
    example = torch.zeros(1, WINDOW_CHANNELS, rows, cols)  # the window, whatever the model reads of it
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
