"""`cell bench vision-models`: the detector + segmenter per window in torch and ONNX Runtime, and the
verifier on a window's detections.

Latency does not depend on the weights, so untrained models stand in; the window is the worker's
(876 × 2000), the threads the worker's two.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cell.bench import BenchOptions
from cell.config.schema import CellConfig
from cell.vision_worker.models.detector import Detector, DetectorConfig
from cell.vision_worker.models.export import WINDOW_COLS, WINDOW_ROWS, export_onnx, onnx_run, onnx_session
from cell.vision_worker.models.unet import UNet, UNetConfig
from cell.vision_worker.models.verifier import Verifier, VerifierConfig, battery_probabilities

VERIFIER_CANDIDATES = 16  # detections of a window the verifier is timed on
TARGET_MS = 150.0  # ONNX + verifier per window


def bench_models(repeats: int = 10, threads: int = 2, workdir: str | Path | None = None,
                 detector: Detector | None = None, segmenter: UNet | None = None,
                 candidates: int = VERIFIER_CANDIDATES) -> dict[str, float]:
    """Detector + segmenter latency per window (876 × 2000) in torch and ONNX Runtime, and the verifier's on
    ``candidates`` detections of a window (crops cut from the window and the network, torch), medians of
    ``repeats``.

    Latency does not depend on the weights, so untrained models stand in when none are given.
    """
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


def figures(cfg: CellConfig, options: BenchOptions) -> dict[str, Any]:
    """`cell bench vision-models`: :func:`bench_models` at its defaults (it takes no options); the figures
    `--json` prints, ``onnx_with_verifier_ms`` the sum the target is on."""
    vm = bench_models()
    return {"torch_ms": vm["torch_ms"], "onnx_ms": vm["onnx_ms"], "verifier_ms": vm["verifier_ms"],
            "onnx_with_verifier_ms": vm["onnx_ms"] + vm["verifier_ms"]}


def format_table(f: dict[str, Any]) -> str:
    """The table `cell bench vision-models` prints, the target beside the sum."""
    total = f["onnx_with_verifier_ms"]
    return "\n".join([
        "vision models: detector + segmenter per 876 × 2000 window, 2 threads (median of 10)\n",
        f"torch          {f['torch_ms']:7.1f} ms",
        f"ONNX Runtime   {f['onnx_ms']:7.1f} ms",
        f"verifier       {f['verifier_ms']:7.1f} ms   ({VERIFIER_CANDIDATES} detections of a window, torch)",
        f"ONNX + verifier{total:7.1f} ms   (target <= {TARGET_MS:.0f} ms: "
        f"{'met' if total <= TARGET_MS else 'NOT MET'})",
    ])
