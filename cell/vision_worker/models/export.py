"""ONNX export of the detector, the segmenter and the verifier, and ONNX Runtime inference (their latency
benchmark: :mod:`cell.bench.vision_models`).

The detector and the segmenter are exported whole-window (``forward_window``: the reduction to the model's
scale is part of the graph) with the TorchScript-based exporter (``dynamo=False``), batch 1 and the window's
size fixed, so ONNX Runtime can plan the graph once; the verifier with a variable number of crops. The
shipped checkpoints' graphs ship beside them (``shipped/*.onnx`` and ``onnx.manifest.json``, which names the
checkpoint each was exported from by SHA-256): :func:`export_shipped` writes them, ``python -m
cell.vision_worker.models.export`` runs it after a new model ships, and a test checks they are current.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from cell.vision_worker.models.decision import file_sha256
from cell.vision_worker.models.detector import WINDOW_CHANNELS, Detector
from cell.vision_worker.models.sessions import onnx_run, onnx_session
from cell.vision_worker.models.unet import UNet
from cell.vision_worker.models.verifier import Verifier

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
    """Write ``model`` (a window in, its outputs out) to ``path`` as ONNX; returns the path. The graph takes
    a window of any size (traced at ``rows`` × ``cols``), so the worker can run it on the parts of a window
    that hold something (:mod:`.regions`)."""
    model.eval()
    example = torch.zeros(1, WINDOW_CHANNELS, rows, cols)  # the window, whatever the model reads of it
    names = ["heat", "reg"] if isinstance(model, Detector) else ["logits"]
    path = Path(path)
    head = _WindowHead(model).eval()
    with warnings.catch_warnings():
        # The TorchScript-based exporter is the one asked for (torch warns that it is the legacy one). The
        # tracer warns where a size becomes a Python bool (``pad_to``'s "is there anything to pad"): the pad
        # itself is traced from the shape, so it is right, zero or not, at any size (tested).
        warnings.filterwarnings("ignore", message="Converting a tensor to a Python")
        warnings.filterwarnings("ignore", message="You are using the legacy TorchScript-based ONNX export")
        torch.onnx.export(head, (example,), str(path), input_names=["window"], output_names=names,
                          opset_version=17, dynamo=False,
                          dynamic_axes={"window": {2: "rows", 3: "cols"},
                                        **{n: {2: f"{n}_rows", 3: f"{n}_cols"} for n in names}})
    return path


class _VerifierHead(nn.Module):
    """The verifier's logits (N,) from crops (N, C, S, S) and sizes (N, 2)."""

    def __init__(self, model: Verifier) -> None:
        super().__init__()
        self.model = model

    def forward(self, crops: Tensor, sizes: Tensor) -> Tensor:
        out: Tensor = self.model(crops, sizes)
        return out


def export_verifier_onnx(verifier: Verifier, path: str | Path) -> Path:
    """Write ``verifier`` to ``path`` as ONNX: inputs ``crops`` (N, C, S, S) float32 in 0..1 and ``sizes``
    (N, 2) (:func:`~cell.vision_worker.models.crops.size_features`), output ``logits`` (N,); N varies."""
    verifier.eval()
    c = verifier.config
    example = (torch.zeros(2, c.in_channels, c.crop_px, c.crop_px), torch.zeros(2, 2))
    path = Path(path)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="You are using the legacy TorchScript-based ONNX export")
        torch.onnx.export(_VerifierHead(verifier).eval(), example, str(path), input_names=["crops", "sizes"],
                          output_names=["logits"], opset_version=17, dynamo=False,
                          dynamic_axes={"crops": {0: "n"}, "sizes": {0: "n"}, "logits": {0: "n"}})
    return path


ONNX_MANIFEST = "onnx.manifest.json"
__all__ = ["ONNX_MANIFEST", "WINDOW_COLS", "WINDOW_ROWS", "export_onnx", "export_shipped", "export_verifier_onnx",
           "onnx_run", "onnx_session"]


def export_shipped(shipped: Path | None = None) -> dict[str, Any]:
    """Export the shipped checkpoints (``detector.pt``, ``segmenter.pt`` and, where it ships,
    ``verifier.pt`` in ``shipped``) to ``<kind>.onnx`` beside them, and write :data:`ONNX_MANIFEST`: the
    window size, the detector's stride, the verifier's crop geometry and, per graph, the SHA-256 of the
    checkpoint it came from. Returns the manifest."""
    from cell.vision_worker.models.checkpoint import load_detector, load_segmenter, load_verifier
    from cell.vision_worker.models.shipped import SHIPPED

    shipped = shipped or SHIPPED
    det = load_detector(shipped / "detector.pt")
    manifest: dict[str, Any] = {"window": [WINDOW_ROWS, WINDOW_COLS], "any_size": True, "stride": det.config.stride,
                                "graphs": {}}
    export_onnx(det, shipped / "detector.onnx")
    export_onnx(load_segmenter(shipped / "segmenter.pt"), shipped / "segmenter.onnx")
    kinds = ["detector", "segmenter"]
    if (shipped / "verifier.pt").exists():
        ver = load_verifier(shipped / "verifier.pt")
        export_verifier_onnx(ver, shipped / "verifier.onnx")
        manifest["verifier"] = asdict(ver.config)
        kinds.append("verifier")
    for kind in kinds:
        manifest["graphs"][kind] = {"file": f"{kind}.onnx", "from": f"{kind}.pt",
                                    "from_sha256": file_sha256(shipped / f"{kind}.pt")}
    (shipped / ONNX_MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


if __name__ == "__main__":  # python -m cell.vision_worker.models.export: the shipped graphs, after a new model ships
    import argparse

    argparse.ArgumentParser(prog="python -m cell.vision_worker.models.export",
                            description="Export the shipped checkpoints to the shipped ONNX graphs and their "
                                        "manifest (its int8 entry goes: run python -m cell.run.quantize after)."
                            ).parse_args()
    print(json.dumps(export_shipped(), indent=1))
