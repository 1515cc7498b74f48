"""What the vision worker loads at run time: the networks, their checkpoints, the device decision, ONNX.

* :mod:`.detector`: :class:`Detector` (CenterNet-style class heatmaps, box size and centre offset);
  :mod:`.boxes`: :func:`decode` (cells → boxes in window pixels, class-wise NMS; numpy);
* :mod:`.unet`: :class:`UNet`, a binary device-vs-belt segmenter at a reduced resolution;
* :mod:`.verifier`: :class:`Verifier`, a second look at each detection on a full-resolution crop, and
  :func:`verify` (the verified scores); :mod:`.crops`: the crops it sees (numpy); :mod:`.masks`: the device
  mask from the segmenter's logits (numpy);
* :mod:`.checkpoint`: :func:`load_detector`, :func:`load_segmenter`, :func:`load_verifier` (checkpoints of
  ``cell train``) and :func:`file_sha256`;
* :mod:`.decision`: :func:`holds_battery` (the device decision) and :func:`manifest_threshold` (its
  threshold as a run's manifest holds it);
* :mod:`.export`: :func:`export_onnx`, :func:`onnx_session` (ONNX Runtime on the CPU, threads that sleep),
  the shipped graphs (``shipped/*.onnx``, exported from the checkpoints, so a vision host needs no torch);
* :mod:`.shipped`: the models that ship (``shipped/*.pt`` with their manifests), their threshold
  (:func:`device_score_threshold`) and decision (:func:`device_holds_battery`).

The detector and the segmenter take a window as the dataset writes it: 3 channels (HE, TE, dual-energy
ratio) in 0..1, and work on it reduced by ``scale`` (area average); :meth:`~Detector.forward_window` includes
that reduction. Nothing here trains and nothing imports :mod:`cell.vision_worker.training` (which trains
these networks and chooses the threshold; ``tests/vision_worker/test_runtime_imports.py`` holds to it).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from cell.vision_worker.models.boxes import Detection, decode, window_input
    from cell.vision_worker.models.checkpoint import load_checkpoint, load_detector, load_segmenter, load_verifier
    from cell.vision_worker.models.crops import VerifierConfig, crops_of, verified_score
    from cell.vision_worker.models.decision import file_sha256, holds_battery, manifest_threshold
    from cell.vision_worker.models.detector import N_CLASSES, Detector, DetectorConfig, detect, to_input
    from cell.vision_worker.models.export import export_onnx
    from cell.vision_worker.models.masks import device_mask
    from cell.vision_worker.models.sessions import onnx_run, onnx_session
    from cell.vision_worker.models.shipped import (
        SHIPPED,
        device_holds_battery,
        device_score_threshold,
        load_shipped,
        load_shipped_verifier,
        load_verifier_for,
        shipped_manifest,
        shipped_path,
        verifier_ships,
    )
    from cell.vision_worker.models.unet import UNet, UNetConfig, segment
    from cell.vision_worker.models.verifier import Verifier, battery_probabilities, verify

# The names below load their module on first use (PEP 562): the torch-free modules (boxes, crops, masks,
# decision, shipped) must not bring torch with the package.
_HOME = {
    "Detection": "boxes", "decode": "boxes", "window_input": "boxes",
    "load_checkpoint": "checkpoint", "load_detector": "checkpoint", "load_segmenter": "checkpoint",
    "load_verifier": "checkpoint",
    "VerifierConfig": "crops", "crops_of": "crops", "verified_score": "crops",
    "file_sha256": "decision", "holds_battery": "decision", "manifest_threshold": "decision",
    "N_CLASSES": "detector", "Detector": "detector", "DetectorConfig": "detector", "detect": "detector",
    "to_input": "detector",
    "export_onnx": "export", "onnx_run": "sessions", "onnx_session": "sessions",
    "device_mask": "masks",
    "SHIPPED": "shipped", "device_holds_battery": "shipped", "device_score_threshold": "shipped",
    "load_shipped": "shipped", "load_shipped_verifier": "shipped", "load_verifier_for": "shipped",
    "shipped_manifest": "shipped", "shipped_path": "shipped", "verifier_ships": "shipped",
    "UNet": "unet", "UNetConfig": "unet", "segment": "unet",
    "Verifier": "verifier", "battery_probabilities": "verifier", "verify": "verifier",
}

__all__ = [
    "N_CLASSES",
    "SHIPPED",
    "Detection",
    "Detector",
    "DetectorConfig",
    "UNet",
    "UNetConfig",
    "Verifier",
    "VerifierConfig",
    "battery_probabilities",
    "crops_of",
    "decode",
    "detect",
    "device_holds_battery",
    "device_mask",
    "device_score_threshold",
    "export_onnx",
    "file_sha256",
    "holds_battery",
    "load_checkpoint",
    "load_detector",
    "load_segmenter",
    "load_shipped",
    "load_shipped_verifier",
    "load_verifier",
    "load_verifier_for",
    "manifest_threshold",
    "onnx_run",
    "onnx_session",
    "segment",
    "shipped_manifest",
    "shipped_path",
    "to_input",
    "verified_score",
    "verifier_ships",
    "verify",
    "window_input",
]


def __getattr__(name: str) -> object:
    """The public name ``name`` from the module that defines it (imported on first use)."""
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{home}"), name)
