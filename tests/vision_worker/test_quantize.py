"""The int8 graphs beside the shipped float ones (issue #20): quantized from the current float graphs, chosen
by ``[vision] precision``, their heads left float, and finding the battery devices the float models find."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cell.config import CellConfig
from cell.config.loader import check_mapping
from cell.vision_worker.models.decision import file_sha256
from cell.vision_worker.models.shipped import SHIPPED, shipped_graphs


def test_the_int8_graphs_are_quantized_from_the_current_float_graphs_and_chosen_by_the_precision_key() -> None:
    from cell.vision_worker.inference import OnnxModels, load_models

    manifest = json.loads((SHIPPED / "onnx.manifest.json").read_text())
    int8 = manifest["int8"]
    for kind in ("detector", "segmenter"):
        assert int8[kind]["from"] == manifest["graphs"][kind]["file"]
        assert int8[kind]["from_sha256"] == file_sha256(SHIPPED / int8[kind]["from"]), \
            "stale: run python -m cell.run.quantize"
    graphs, floats = shipped_graphs("int8"), shipped_graphs()
    assert graphs is not None and floats is not None
    assert graphs.detector.name == "detector.int8.onnx" and graphs.segmenter.name == "segmenter.int8.onnx"
    assert floats.detector.name == "detector.onnx" and graphs.verifier == floats.verifier  # the verifier: float
    assert isinstance(load_models("onnx", 1, precision="int8"), OnnxModels)
    with pytest.raises(ValueError, match="ONNX Runtime only"):
        load_models("torch", 1, precision="int8")
    with pytest.raises(ValueError, match="unknown precision"):
        shipped_graphs("fp16")
    assert CellConfig().vision.precision == "float"  # float unless the configuration asks
    _, problems = check_mapping({"vision": {"precision": "fp16"}})
    assert any("precision" in str(p) for p in problems)


def test_quantizing_a_graph_leaves_its_output_heads_float_and_keeps_its_outputs_close(tmp_path: Path) -> None:
    import onnx

    from cell.vision_worker.models.quantize import _head_nodes, quantize_graph
    from cell.vision_worker.models.sessions import onnx_session

    rng = np.random.default_rng(7)
    inputs = [rng.random((1, 3, 128, 192), dtype=np.float32) for _ in range(4)]
    out = tmp_path / "segmenter.int8.onnx"
    quantize_graph(SHIPPED / "segmenter.onnx", out, inputs)
    graph = onnx.load(str(out)).graph
    ops = [n.op_type for n in graph.node]
    assert ops.count("QuantizeLinear") > 10 and ops.count("DequantizeLinear") > 10
    heads = set(_head_nodes(onnx.load(str(SHIPPED / "segmenter.onnx")).graph))
    floats = {i.name for i in graph.initializer if i.data_type == onnx.TensorProto.FLOAT}
    convs = {n.name: n.input[1] in floats for n in graph.node if n.op_type == "Conv"}
    assert {name for name, is_float in convs.items() if is_float} == heads & set(convs) != set()
    assert len(convs) > 5  # every other convolution reads int8 weights through a DequantizeLinear
    (float_out,) = onnx_session(SHIPPED / "segmenter.onnx", 1).run(None, {"window": inputs[0]})
    (int8_out,) = onnx_session(out, 1).run(None, {"window": inputs[0]})
    agree = ((float_out[0, 0] > 0) == (int8_out[0, 0] > 0)).mean()
    assert agree > 0.95  # the mask, on the windows it was calibrated on


@pytest.mark.timeout(600)
def test_the_int8_models_find_the_battery_devices_the_float_models_find_on_a_twin_belt() -> None:
    from cell.run.vision import score_jobs, truth_records, twin_calibration, twin_scene
    from cell.sim.xray.stream import scene_lines
    from cell.vision_worker.acquisition import window_rows
    from cell.vision_worker.cutting import Cutting
    from cell.vision_worker.fusion import belt_position_mm
    from cell.vision_worker.inference import device_threshold, load_models
    from cell.vision_worker.models.regions import open_belt_skip
    from cell.vision_worker.pipeline import VisionPipeline

    cfg = CellConfig()
    seed = 4747  # a belt no training set, threshold, model choice or calibration used
    scene = twin_scene(12, seed)
    lines = list(scene_lines(scene, cfg, seed))
    skip = open_belt_skip(cfg.vision)
    results: list[Any] = []
    for precision in ("float", "int8"):
        pipe = VisionPipeline(cfg, twin_calibration(cfg, seed), load_models("onnx", 1, skip=skip, precision=precision),
                              score_threshold=device_threshold(), cutting=Cutting.of(window_rows(cfg), skip))
        results.append([j for line in lines for j in pipe.push(line)] + pipe.finish())
    truth = truth_records(scene)
    cpm = cfg.belt.encoder_counts_per_mm
    a, b = score_jobs(results[0], truth, cpm), score_jobs(results[1], truth, cpm)
    assert a.battery_devices >= 6 and b.found == a.found and b.false_picks == a.false_picks
    key = lambda j: belt_position_mm(j, cpm)  # noqa: E731
    for j, k in zip(sorted(results[0], key=key), sorted(results[1], key=key), strict=True):
        assert np.hypot(*np.subtract(key(j), key(k))) <= 2.0
