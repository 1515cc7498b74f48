"""int8 graphs of the shipped detector and segmenter, beside the float ones (issue #20, decision 0036).

ONNX Runtime's static quantization (QDQ format, per-channel int8 weights, uint8 activations,
:func:`quantize_graph`), calibrated on the parts of twin windows the worker's networks see
(:class:`PartRecorder`; the twin's belt and the shipped files are :mod:`cell.run.quantize`'s). The worker
runs them where ``[vision] precision = "int8"`` (:func:`~cell.vision_worker.models.shipped.shipped_graphs`);
float is the default. Making them needs ``onnx``; running them needs ONNX Runtime only. The manifest
(``onnx.manifest.json``, key ``int8``) names the float graph each came from by SHA-256, so a stale int8
graph is refused, not run.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cell.vision_worker.inference import OnnxModels
from cell.vision_worker.models.boxes import Detection, window_input
from cell.vision_worker.models.regions import ModelStats, OpenBeltSkip, content_regions

F32 = NDArray[np.float32]


@dataclass
class PartRecorder:
    """The float models, recording every part of a window the networks see as their input tensor (the
    calibration data of :func:`quantize_graph`: :func:`cell.run.quantize.calibration_inputs`)."""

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


class _Reader:
    """onnxruntime.quantization's CalibrationDataReader over recorded inputs."""

    def __init__(self, inputs: list[F32]) -> None:
        self._it: Iterator[F32] = iter(inputs)

    def get_next(self) -> dict[str, F32] | None:
        x = next(self._it, None)
        return None if x is None else {"window": x}


def quantize_graph(float_graph: Path, out: Path, inputs: list[F32]) -> None:
    """``float_graph`` (input ``window``) quantized to ``out``: QDQ, per-channel int8 weights, uint8
    activations with min–max ranges over ``inputs`` (one ``window`` tensor each); the nodes that give the
    graph's outputs (the heads' last convolutions: heatmap logits, box sizes, mask logits) stay float, so
    that the scores the device decision thresholds are not rounded to a uint8 grid."""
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
