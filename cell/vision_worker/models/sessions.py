"""ONNX Runtime sessions as the worker runs them: on the CPU, with threads that sleep while they wait. No torch
(the graphs are exported by :mod:`.export`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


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
