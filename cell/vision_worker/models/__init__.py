"""What the vision worker loads at run time: the networks, their checkpoints, the device decision, ONNX.

* :mod:`.detector`: :class:`Detector` (CenterNet-style class heatmaps, box size and centre offset) and
  :func:`decode` (peaks → boxes in window pixels, class-wise NMS in plain torch);
* :mod:`.unet`: :class:`UNet`, a binary device-vs-belt segmenter at a reduced resolution;
* :mod:`.verifier`: :class:`Verifier`, a second look at each detection on a full-resolution crop, and
  :func:`verify` (the verified scores);
* :mod:`.checkpoint`: :func:`load_detector`, :func:`load_segmenter`, :func:`load_verifier` (checkpoints of
  ``cell train``) and :func:`file_sha256`;
* :mod:`.decision`: :func:`holds_battery` (the device decision) and :func:`manifest_threshold` (its
  threshold as a run's manifest holds it);
* :mod:`.export`: :func:`export_onnx`, :func:`onnx_session` (ONNX Runtime on the CPU, threads that sleep);
* :mod:`.shipped`: the models that ship (``shipped/*.pt`` with their manifests), their threshold
  (:func:`device_score_threshold`) and decision (:func:`device_holds_battery`).

The detector and the segmenter take a window as the dataset writes it: 3 channels (HE, TE, dual-energy
ratio) in 0..1, and work on it reduced by ``scale`` (area average); :meth:`~Detector.forward_window` includes
that reduction. Nothing here trains and nothing imports :mod:`cell.vision_worker.training` (which trains
these networks and chooses the threshold; ``tests/vision_worker/test_runtime_imports.py`` holds to it).
"""

from cell.vision_worker.models.checkpoint import (
    file_sha256,
    load_checkpoint,
    load_detector,
    load_segmenter,
    load_verifier,
)
from cell.vision_worker.models.decision import holds_battery, manifest_threshold
from cell.vision_worker.models.detector import (
    N_CLASSES,
    Detection,
    Detector,
    DetectorConfig,
    decode,
    detect,
    to_input,
)
from cell.vision_worker.models.export import export_onnx, onnx_run, onnx_session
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
from cell.vision_worker.models.verifier import (
    Verifier,
    VerifierConfig,
    battery_probabilities,
    crops_of,
    verified_score,
    verify,
)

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
]
