"""The models that ship with the cell: checkpoints of `cell train`, with the manifests of their runs.

``shipped/detector.pt`` and ``shipped/segmenter.pt`` (with ``*.manifest.json`` beside them) are what the vision
worker and ``cell eval`` load when given nothing else (the worker their ONNX graphs, ``shipped/*.onnx``, when
they are current: :func:`shipped_graphs`, no torch needed); ``shipped/verifier.pt``, where it ships, gives the
device decision a second look at full resolution (:mod:`.verifier`). The manifests say how each was made (the
training config, the dataset's seed and size, the code version) and what it achieved; the detector's holds
the device score threshold chosen on its validation split (:mod:`cell.vision_worker.training.threshold`),
and the verifier's the threshold of the detector–verifier pair on *verified* scores, with the SHA-256 of the
detector it was trained with. Loading them needs nothing of training (:mod:`.checkpoint`, :mod:`.decision`).

The vision worker decides "this device holds a battery" with :func:`device_holds_battery` (detections whose
centre lies on the device, verified when a verifier ships, and the shipped threshold of
:func:`device_score_threshold`).
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cell.vision_worker.models.boxes import Detection
from cell.vision_worker.models.decision import DEFAULT_SCORE_THRESHOLD, file_sha256, holds_battery, manifest_threshold

if TYPE_CHECKING:  # the networks need torch; the threshold, the paths and the ONNX graphs do not
    from cell.vision_worker.models.detector import Detector
    from cell.vision_worker.models.unet import UNet
    from cell.vision_worker.models.verifier import Verifier

SHIPPED = Path(__file__).with_name("shipped")


@dataclass(frozen=True)
class ShippedGraphs:
    """The shipped checkpoints' ONNX graphs (``shipped/*.onnx``) and what running them needs besides."""

    detector: Path
    segmenter: Path
    verifier: Path | None
    stride: int  # the detector's output cell, window pixels
    window: tuple[int, int]  # rows, cols of the worker's window (the graphs were traced at this size)
    verifier_config: dict[str, Any] | None  # the verifier's crop geometry (VerifierConfig's fields)
    any_size: bool = False  # the detector's and segmenter's graphs take a window part of any size


PRECISIONS = ("float", "int8")
"""The precisions the detector's and segmenter's shipped graphs come in (``[vision] precision``)."""


def shipped_graphs(precision: str = "float") -> ShippedGraphs | None:
    """The shipped ONNX graphs, or None where none ship or one is stale: its checkpoint's SHA-256 is not the
    one ``onnx.manifest.json`` names (a new model shipped without ``python -m
    cell.vision_worker.models.export``). ``precision`` "int8": the detector and segmenter as their int8
    graphs (:mod:`.quantize`), None where those do not ship or were quantized from other float graphs (after
    a new export, without ``python -m cell.run.quantize``); the verifier stays float."""
    if precision not in PRECISIONS:
        raise ValueError(f"unknown precision {precision!r} ({' or '.join(PRECISIONS)})")
    path = SHIPPED / "onnx.manifest.json"
    if not path.exists():
        return None
    m = json.loads(path.read_text())
    graphs = m["graphs"]
    for kind, g in graphs.items():
        if not (SHIPPED / g["file"]).exists() or file_sha256(SHIPPED / g["from"]) != g["from_sha256"]:
            return None
        if kind == "verifier" and not verifier_ships():
            return None
    if verifier_ships() and "verifier" not in graphs:
        return None
    nets = {kind: SHIPPED / graphs[kind]["file"] for kind in ("detector", "segmenter")}
    if precision == "int8":
        int8 = m.get("int8", {})
        for kind in nets:
            g = int8.get(kind)
            if g is None or not (SHIPPED / g["file"]).exists() or g["from"] != graphs[kind]["file"] \
                    or file_sha256(SHIPPED / g["from"]) != g["from_sha256"]:
                return None
            nets[kind] = SHIPPED / g["file"]
    ver = graphs.get("verifier")
    return ShippedGraphs(nets["detector"], nets["segmenter"],
                         SHIPPED / ver["file"] if ver else None, int(m["stride"]), (int(m["window"][0]),
                                                                                   int(m["window"][1])),
                         m.get("verifier"), bool(m.get("any_size", False)))


REFERENCE_WEDGE = SHIPPED / "reference_wedge.json"
"""The reference scanner's reading of the calibration wedge (``python -m cell.run.wedge`` writes it)."""


def reference_wedge(path: str | Path = REFERENCE_WEDGE) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """ln T_HE and ln T_TE per step of the wedge (:data:`cell.io.links.wedge.WEDGE_STEPS` order) as the
    reference scanner — the one the shipped models were trained around — reads it: what ``cell calibrate
    wedge`` maps a plant's scanner onto (decision 0038); the shipped file is the nominal plate's, and
    ``python -m cell.run.wedge FILE --plate CERT`` writes one for a plate as measured. ValueError for a file
    of another wedge."""
    from cell.io.links.wedge import WEDGE_LAYOUT, WEDGE_STEPS, plate_steps

    try:
        doc = json.loads(Path(path).read_text())
        plate_steps(doc.get("steps", ()))
    except (OSError, json.JSONDecodeError, ValueError) as exc:
        raise ValueError(f"{path} is no reading of cell.io.links.wedge's wedge ({exc}): rewrite it "
                         f"(`python -m cell.run.wedge`)") from exc
    if doc.get("layout") != asdict(WEDGE_LAYOUT):
        raise ValueError(f"{path} is the reading of another wedge than cell.io.links.wedge's: rewrite it "
                         f"(`python -m cell.run.wedge`)")
    he, te = np.asarray(doc["log_he"], np.float64), np.asarray(doc["log_te"], np.float64)
    if he.shape != (len(WEDGE_STEPS),) or te.shape != he.shape or not np.all(np.isfinite(he) & np.isfinite(te)):
        raise ValueError(f"{path}: a reading is {len(WEDGE_STEPS)} finite logarithms per channel")
    return he, te


def shipped_path(kind: str) -> Path:
    """The checkpoint of ``kind`` ("detector", "segmenter" or "verifier"); FileNotFoundError says what is
    missing."""
    path = SHIPPED / f"{kind}.pt"
    if not path.exists():
        raise FileNotFoundError(f"no shipped {kind} at {path}: train one with `cell train {kind}`")
    return path


def shipped_manifest(kind: str) -> dict[str, Any]:
    """The manifest of the shipped ``kind``."""
    manifest: dict[str, Any] = json.loads((SHIPPED / f"{kind}.manifest.json").read_text())
    return manifest


def load_shipped() -> tuple[Detector, UNet]:
    """The shipped detector and segmenter, in eval mode."""
    from cell.vision_worker.models.checkpoint import load_detector, load_segmenter

    return load_detector(shipped_path("detector")), load_segmenter(shipped_path("segmenter"))


def verifier_ships() -> bool:
    """Whether a verifier ships beside the detector."""
    return (SHIPPED / "verifier.pt").exists()


def load_verifier_for(verifier: str | Path, detector: str | Path) -> Verifier:
    """The verifier checkpoint ``verifier``, after checking that its manifest names ``detector`` (by
    SHA-256): a verifier learnt one detector's candidates, and its threshold is that pair's. ValueError
    when the manifest names another detector or none."""
    manifest = manifest_of(verifier)
    named = None if manifest is None else json.loads(manifest.read_text()).get("detector", {}).get("sha256")
    if named != file_sha256(detector):
        raise ValueError(f"the verifier {verifier} was not trained with the detector {detector} "
                         f"(its manifest names {named}): train one with `cell train verifier --detector`")
    from cell.vision_worker.models.checkpoint import load_verifier

    return load_verifier(verifier)


def load_shipped_verifier() -> Verifier | None:
    """The shipped verifier in eval mode (checked against the shipped detector); None where none ships."""
    if not verifier_ships():
        return None
    return load_verifier_for(shipped_path("verifier"), shipped_path("detector"))


def manifest_of(checkpoint: str | Path) -> Path | None:
    """The manifest beside a checkpoint: ``<stem>.manifest.json`` (shipped) or the run's ``manifest.json``."""
    path = Path(checkpoint)
    for candidate in (path.with_name(f"{path.stem}.manifest.json"), path.with_name("manifest.json")):
        if candidate.exists():
            return candidate
    return None


def device_score_threshold(checkpoint: str | Path | None = None) -> float:
    """The detection score from which a device counts as holding a battery: ``device_threshold.threshold``
    in the manifest of ``checkpoint`` — a detector's, chosen on its val split by ``cell train detector``, or
    a verifier's (the pair's, on verified scores, by ``cell train verifier``); None: the shipped verifier's
    where one ships, else the shipped detector's.
    :data:`~cell.vision_worker.models.decision.DEFAULT_SCORE_THRESHOLD` when the manifest has none."""
    if checkpoint is None:
        checkpoint = shipped_path("verifier") if verifier_ships() else shipped_path("detector")
    manifest = manifest_of(checkpoint)
    if manifest is None:
        return DEFAULT_SCORE_THRESHOLD
    return manifest_threshold(json.loads(manifest.read_text()))


def device_holds_battery(detections: Iterable[Detection | float], threshold: float | None = None) -> bool:
    """Whether a device holds a battery, from the detections whose centre lies on it (or their scores):
    any at or above ``threshold`` (None: :func:`device_score_threshold` of the shipped models). Decode the
    detector at a threshold no higher than this one (``detect(..., threshold=...)``; its square where the
    scores are verified)."""
    return holds_battery(detections, device_score_threshold() if threshold is None else threshold)
