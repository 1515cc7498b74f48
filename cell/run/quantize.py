"""The shipped int8 graphs made (issue #20, decision 0036): the twin belt they are calibrated on, and the
files beside the shipped float graphs. ``python -m cell.run.quantize`` rewrites them after
``python -m cell.vision_worker.models.export``; the graph work is :mod:`cell.vision_worker.models.quantize`'s.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

F32 = NDArray[np.float32]

CALIBRATION_SEED = 5150
"""The twin belt the activation ranges are calibrated on (:data:`CALIBRATION_DEVICES` devices, the default
belt): no training set, threshold or evaluation uses it, and it is not reserved (decision 0019)."""

CALIBRATION_DEVICES = 40


def calibration_inputs(seed: int = CALIBRATION_SEED, devices: int = CALIBRATION_DEVICES) -> list[F32]:
    """The input tensors (1, 3, h, w) of every part the worker's networks see on a twin belt of ``devices``
    devices drawn from ``seed`` (the default configuration's twin and cut). ReservedSeedError for a seed
    reserved for the blind evaluation."""
    from cell.config import CellConfig
    from cell.run.vision import twin_calibration, twin_scene
    from cell.sim.xray.stream import scene_lines
    from cell.vision_worker.acquisition import window_rows
    from cell.vision_worker.blind import refuse_reserved
    from cell.vision_worker.cutting import Cutting
    from cell.vision_worker.inference import OnnxModels, WindowModels, device_threshold, load_models
    from cell.vision_worker.models.quantize import PartRecorder
    from cell.vision_worker.models.regions import open_belt_skip
    from cell.vision_worker.pipeline import VisionPipeline

    refuse_reserved(seed, "the int8 calibration")
    cfg = CellConfig()
    skip = open_belt_skip(cfg.vision)
    if skip is None:
        raise ValueError("the int8 calibration records the parts the networks see: [vision] skips open belt")
    float_models = load_models("onnx", cfg.vision.threads, skip=skip)
    assert isinstance(float_models, OnnxModels)
    recorder = PartRecorder(float_models, skip)
    models: WindowModels = recorder
    pipe = VisionPipeline(cfg, twin_calibration(cfg, seed), models, score_threshold=device_threshold(),
                          cutting=Cutting.of(window_rows(cfg), skip))
    for line in scene_lines(twin_scene(devices, seed), cfg, seed):
        pipe.push(line)
    pipe.finish()
    return recorder.inputs


def quantize_shipped(shipped: Path | None = None, seed: int = CALIBRATION_SEED,
                     devices: int = CALIBRATION_DEVICES) -> dict[str, Any]:
    """``detector.int8.onnx`` and ``segmenter.int8.onnx`` beside the shipped float graphs, calibrated on
    :func:`calibration_inputs`, and the manifest's ``int8`` entry (per graph its file, the float graph it
    came from with its SHA-256, and the calibration). Returns that entry."""
    from cell.vision_worker.models.decision import file_sha256
    from cell.vision_worker.models.export import ONNX_MANIFEST
    from cell.vision_worker.models.quantize import quantize_graph
    from cell.vision_worker.models.shipped import SHIPPED

    shipped = shipped or SHIPPED
    inputs = calibration_inputs(seed, devices)
    entry: dict[str, Any] = {"calibration": {"seed": seed, "devices": devices, "parts": len(inputs)}}
    for kind in ("detector", "segmenter"):
        src = shipped / f"{kind}.onnx"
        quantize_graph(src, shipped / f"{kind}.int8.onnx", inputs)
        entry[kind] = {"file": f"{kind}.int8.onnx", "from": src.name, "from_sha256": file_sha256(src)}
    path = shipped / ONNX_MANIFEST
    manifest = json.loads(path.read_text())
    manifest["int8"] = entry
    path.write_text(json.dumps(manifest, indent=1) + "\n")
    return entry


if __name__ == "__main__":  # python -m cell.run.quantize: after the shipped graphs change
    import argparse

    argparse.ArgumentParser(prog="python -m cell.run.quantize",
                            description="Quantize the shipped float graphs to the shipped int8 graphs, "
                                        "calibrated on the twin belt of CALIBRATION_SEED.").parse_args()
    print(json.dumps(quantize_shipped(), indent=1))
