"""int8 graphs of the shipped detector and segmenter, beside the float ones (issue #20, decision 0036).

ONNX Runtime's static quantization (QDQ format, per-channel int8 weights, uint8 activations): the ranges of
the activations are calibrated on the parts of twin windows the worker's networks see (the pipeline's own
cut, :mod:`cell.vision_worker.cutting`, and open-belt skip, :mod:`.regions`), on a belt of
:data:`CALIBRATION_SEED`, which no training set, threshold or evaluation uses and which is not reserved
(decision 0019). The worker runs them where ``[vision] precision = "int8"`` (:func:`int8_graphs`); float is
the default. Making them needs ``onnx`` and the twin (the ``train`` extra); running them needs ONNX Runtime
only. ``python -m cell.vision_worker.models.quantize`` rewrites them after a new model ships; the manifest
(``onnx.manifest.json``, key ``int8``) names the float graph each came from by SHA-256, so a stale int8
graph is refused, not run.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cell.vision_worker.inference import OnnxModels, WindowModels
from cell.vision_worker.models.boxes import Detection, window_input
from cell.vision_worker.models.decision import file_sha256
from cell.vision_worker.models.regions import ModelStats, OpenBeltSkip, content_regions

CALIBRATION_SEED = 5150
"""The twin belt the activation ranges are calibrated on (:data:`CALIBRATION_DEVICES` devices, the default belt)."""

CALIBRATION_DEVICES = 40

F32 = NDArray[np.float32]


@dataclass
class _Recorder:
    """The float models, recording every part of a window the networks see as their input tensor."""

    models: OnnxModels
    skip: OpenBeltSkip
    inputs: list[F32] = field(default_factory=list)
    stats: ModelStats = field(init=False)

    def __post_init__(self) -> None:
        self.stats = self.models.stats

    def run(self, image: NDArray[np.uint8]) -> tuple[list[Detection], NDArray[np.bool_]]:
        for r0, r1, c0, c1 in content_regions(image, self.skip):
            self.inputs.append(window_input(image[r0:r1, c0:c1]))
        return self.models.run(image)


def calibration_inputs(seed: int = CALIBRATION_SEED, devices: int = CALIBRATION_DEVICES) -> list[F32]:
    """The input tensors (1, 3, h, w) of every part the worker's networks see on a twin belt of ``devices``
    devices drawn from ``seed`` (the default configuration's twin and cut). ReservedSeedError for a seed
    reserved for the blind evaluation."""
    from cell.config import CellConfig
    from cell.run.vision import scene_lines, twin_calibration, twin_scene
    from cell.vision_worker.acquisition import window_rows
    from cell.vision_worker.blind import refuse_reserved
    from cell.vision_worker.cutting import Cutting
    from cell.vision_worker.inference import device_threshold, load_models
    from cell.vision_worker.models.regions import open_belt_skip
    from cell.vision_worker.pipeline import VisionPipeline

    refuse_reserved(seed, "the int8 calibration")
    cfg = CellConfig()
    skip = open_belt_skip(cfg.vision)
    if skip is None:
        raise ValueError("the int8 calibration records the parts the networks see: [vision] skips open belt")
    float_models = load_models("onnx", cfg.vision.threads, skip=skip)
    assert isinstance(float_models, OnnxModels)
    recorder = _Recorder(float_models, skip)
    models: WindowModels = recorder
    pipe = VisionPipeline(cfg, twin_calibration(cfg, seed), models, score_threshold=device_threshold(),
                          cutting=Cutting.of(window_rows(cfg), skip))
    for line in scene_lines(twin_scene(devices, seed), cfg, seed):
        pipe.push(line)
    pipe.finish()
    return recorder.inputs


class _Reader:
    """onnxruntime.quantization's CalibrationDataReader over recorded inputs."""

    def __init__(self, inputs: list[F32]) -> None:
        self._it: Iterator[F32] = iter(inputs)

    def get_next(self) -> dict[str, F32] | None:
        x = next(self._it, None)
        return None if x is None else {"window": x}


def quantize_graph(float_graph: Path, out: Path, inputs: list[F32]) -> None:
    """``float_graph`` (input ``window``) quantized to ``out``: QDQ, per-channel int8 weights, uint8
    activations with min–max ranges over ``inputs``; the nodes that give the graph's outputs (the heads'
    last convolutions: heatmap logits, box sizes, mask logits) stay float, so that the scores the device
    decision thresholds are not rounded to a uint8 grid."""
    import onnx
    from onnxruntime.quantization import QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    with tempfile.TemporaryDirectory() as tmp:
        prepared = Path(tmp) / "prepared.onnx"
        quant_pre_process(str(float_graph), str(prepared), skip_symbolic_shape=True)
        heads = _head_nodes(onnx.load(str(prepared)).graph)
        quantize_static(str(prepared), str(out), _Reader(inputs), quant_format=QuantFormat.QDQ,
                        per_channel=True, activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                        nodes_to_exclude=heads)


def _head_nodes(graph: Any) -> list[str]:
    """The nodes from each graph output back, through each node's data input (its first), to the convolution
    that makes it (a segmenter's crop and resize of its logits, and that convolution), by name."""
    producer = {out: node for node in graph.node for out in node.output}
    heads: list[str] = []
    for output in graph.output:
        node = producer.get(output.name)
        while node is not None and node.name not in heads:
            heads.append(node.name)
            if node.op_type == "Conv":
                break
            node = producer.get(node.input[0]) if node.input else None  # the data: an op's first input
    return heads


def quantize_shipped(shipped: Path | None = None, seed: int = CALIBRATION_SEED,
                     devices: int = CALIBRATION_DEVICES) -> dict[str, Any]:
    """``detector.int8.onnx`` and ``segmenter.int8.onnx`` beside the shipped float graphs, calibrated on
    :func:`calibration_inputs`, and the manifest's ``int8`` entry (per graph its file, the float graph it
    came from with its SHA-256, and the calibration). Returns that entry."""
    from cell.vision_worker.models.export import ONNX_MANIFEST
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


if __name__ == "__main__":  # python -m cell.vision_worker.models.quantize: after the shipped graphs change
    print(json.dumps(quantize_shipped(), indent=1))
