"""The shipped ONNX graphs: exports of the shipped checkpoints (their SHA-256 in the manifest, their outputs
the networks'), the ONNX backend on them imports no torch, and it finds what the torch backend finds."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cell.vision_worker.models.shipped import SHIPPED, shipped_graphs

ROOT = Path(__file__).resolve().parents[2]


def _window(seed: int = 3) -> np.ndarray:
    """A window of the twin with devices on it (the first window of a short belt that holds a job)."""
    from cell.config import CellConfig
    from cell.run.vision import twin_calibration, twin_scene
    from cell.sim.xray.stream import scene_lines
    from cell.vision_worker.acquisition import acquisition_for

    cfg = CellConfig()
    acq = acquisition_for(cfg, twin_calibration(cfg, seed), binning=1)
    for line in scene_lines(twin_scene(4, seed), cfg, seed):
        for w in acq.push(line.he, line.te, line.line_index, line.encoder_count, line.t_ns):
            if w.image[..., 0].min() < 150:  # something dense on it
                return w.image
    raise AssertionError("no window with a device")


def test_the_shipped_graphs_are_current_exports_of_the_shipped_checkpoints() -> None:
    import torch

    from cell.vision_worker.models.checkpoint import load_detector, load_segmenter, load_verifier
    from cell.vision_worker.models.decision import file_sha256
    from cell.vision_worker.models.export import onnx_session

    graphs = shipped_graphs()
    assert graphs is not None, "stale or missing: run python -m cell.vision_worker.models.export"
    manifest = json.loads((SHIPPED / "onnx.manifest.json").read_text())
    for kind, g in manifest["graphs"].items():
        assert g["from_sha256"] == file_sha256(SHIPPED / f"{kind}.pt")
    x = np.random.default_rng(1).random((1, 3, *graphs.window), dtype=np.float32)
    det, seg = load_detector(SHIPPED / "detector.pt"), load_segmenter(SHIPPED / "segmenter.pt")
    with torch.no_grad():
        heat, reg = det.forward_window(torch.from_numpy(x))
        logits = seg.forward_window(torch.from_numpy(x))
    o_heat, o_reg = onnx_session(graphs.detector, 1).run(None, {"window": x})
    (o_logits,) = onnx_session(graphs.segmenter, 1).run(None, {"window": x})
    assert np.abs(o_heat - heat.numpy()).max() < 1e-3 and np.abs(o_reg - reg.numpy()).max() < 1e-3
    assert np.abs(o_logits - logits.numpy()).max() < 1e-3
    assert graphs.any_size  # and a part of a window, as the worker runs them where the belt holds something
    part = np.ascontiguousarray(x[:, :, 128:448, 640:1300])
    with torch.no_grad():
        heat, reg = det.forward_window(torch.from_numpy(part))
        logits = seg.forward_window(torch.from_numpy(part))
    o_heat, o_reg = onnx_session(graphs.detector, 1).run(None, {"window": part})
    (o_logits,) = onnx_session(graphs.segmenter, 1).run(None, {"window": part})
    assert o_heat.shape == heat.shape and o_logits.shape == (1, 2, 320, 660)
    assert np.abs(o_heat - heat.numpy()).max() < 1e-3 and np.abs(o_logits - logits.numpy()).max() < 1e-3
    assert graphs.verifier is not None
    ver = load_verifier(SHIPPED / "verifier.pt")
    crops = np.random.default_rng(2).random((5, 3, 64, 64), dtype=np.float32)
    sizes = np.random.default_rng(3).normal(size=(5, 2)).astype(np.float32)
    with torch.no_grad():
        ref = ver(torch.from_numpy(crops), torch.from_numpy(sizes)).numpy()
    (got,) = onnx_session(graphs.verifier, 1).run(None, {"crops": crops, "sizes": sizes})
    assert got.shape == (5,) and np.abs(got - ref).max() < 1e-3


@pytest.mark.timeout(300)
def test_the_onnx_backend_on_the_shipped_graphs_finds_what_torch_finds_without_importing_torch(
        tmp_path: Path) -> None:
    image = _window()
    np.save(tmp_path / "window.npy", image)
    code = (
        "import json, sys\nimport numpy as np\n"
        "from cell.vision_worker.inference import load_models\n"
        f"image = np.load({str(tmp_path / 'window.npy')!r})\n"
        "boxes, mask = load_models('onnx', threads=1).run(image)\n"
        "print(json.dumps({'torch': 'torch' in sys.modules, 'mask': int(mask.sum()),"
        " 'boxes': [[b.cls, b.score, b.x0, b.y0, b.x1, b.y1] for b in boxes]}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=240)
    assert out.returncode == 0, out.stderr[-3000:]
    onnx = json.loads(out.stdout.strip().splitlines()[-1])
    assert onnx["torch"] is False

    from cell.vision_worker.inference import load_models

    boxes, mask = load_models("torch", threads=1).run(image)
    assert onnx["mask"] > 0 and abs(onnx["mask"] - int(mask.sum())) <= 0.001 * int(mask.sum()) + 5
    assert len(onnx["boxes"]) == len(boxes) > 0
    for got, b in zip(onnx["boxes"], boxes, strict=True):
        assert got[0] == b.cls and abs(got[1] - b.score) < 2e-3
        assert np.allclose(got[2:], [b.x0, b.y0, b.x1, b.y1], atol=0.05)
