"""The weight soup: checkpoints of one network averaged, refused where they are not one network."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import pytest
import torch

from cell.vision_worker.models.checkpoint import file_sha256, load_detector
from cell.vision_worker.models.detector import Detector, DetectorConfig
from cell.vision_worker.training.soup import SoupError, average_checkpoints, main, write_soup


def _checkpoint(path: Path, seed: int, width: int = 8, seeds: tuple[int, ...] = (4101,)) -> Path:
    torch.manual_seed(seed)
    net = Detector(DetectorConfig(width=width))
    for m in net.modules():  # BatchNorm statistics and counters that differ between the two
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-1.0, 1.0)
            m.num_batches_tracked.fill_(seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"kind": "detector", "model": net.state_dict(), "config": asdict(net.config), "epoch": 3}, path)
    data = {"seed": seeds[0], "seeds": list(seeds), "datasets": [{"dir": f"ds_{s}", "seed": s} for s in seeds]}
    (path.parent / "manifest.json").write_text(json.dumps({"kind": "detector", "data": data, "epochs_run": 3,
                                                           "config": {"lr": 5e-4}, "history": [1, 2, 3]}))
    return path


def test_a_soup_is_the_weighted_mean_of_every_float_tensor_and_keeps_the_last_counters(tmp_path: Path) -> None:
    a, b = _checkpoint(tmp_path / "a" / "best.pt", 1), _checkpoint(tmp_path / "b" / "best.pt", 2)
    ca, cb = (torch.load(p, weights_only=True) for p in (a, b))
    soup = average_checkpoints([ca, cb], [0.25, 0.75])
    for k, v in soup["model"].items():
        if v.is_floating_point():
            assert torch.allclose(v, 0.25 * ca["model"][k] + 0.75 * cb["model"][k], atol=1e-6)
        else:
            assert torch.equal(v, cb["model"][k])
    assert any(not torch.equal(ca["model"][k], cb["model"][k]) for k in ca["model"])  # the two differ
    only_a = average_checkpoints([ca, ca], [0.5, 0.5])  # a soup of one model twice is that model
    assert all(torch.allclose(only_a["model"][k].float(), ca["model"][k].float()) for k in ca["model"])


def test_a_soup_of_other_networks_or_of_weights_that_do_not_sum_to_one_is_refused(tmp_path: Path) -> None:
    a = torch.load(_checkpoint(tmp_path / "a" / "best.pt", 1), weights_only=True)
    wide = torch.load(_checkpoint(tmp_path / "w" / "best.pt", 1, width=16), weights_only=True)
    with pytest.raises(SoupError, match="configs differ"):
        average_checkpoints([a, wide], [0.5, 0.5])
    for weights in ([0.5, 0.6], [1.2, -0.2], [1.0]):
        with pytest.raises(SoupError):
            average_checkpoints([a, a], weights)


def test_the_soup_command_writes_a_loadable_detector_and_names_its_ingredients(tmp_path: Path) -> None:
    a = _checkpoint(tmp_path / "a" / "best.pt", 1, seeds=(4101, 4106))
    b = _checkpoint(tmp_path / "b" / "best.pt", 2, seeds=(4106, 4123))
    assert main([str(a), str(b), "--out", str(tmp_path / "soup")]) == 0
    manifest = json.loads((tmp_path / "soup" / "manifest.json").read_text())
    assert [i["sha256"] for i in manifest["soup"]] == [file_sha256(a), file_sha256(b)]
    assert [i["weight"] for i in manifest["soup"]] == [0.5, 0.5]
    assert manifest["data"]["seeds"] == [4101, 4106, 4123] and len(manifest["data"]["datasets"]) == 3
    assert "history" not in manifest["soup"][0]["manifest"] and "device_threshold" not in manifest
    net = load_detector(tmp_path / "soup" / "best.pt")
    heat, _ = net.forward_window(torch.zeros(1, 3, 64, 128))
    assert torch.isfinite(heat).all()
    wide = _checkpoint(tmp_path / "w" / "best.pt", 1, width=16)
    assert main([str(a), str(wide), "--out", str(tmp_path / "bad")]) == 2
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a checkpoint")
    assert main([str(a), str(corrupt), "--out", str(tmp_path / "bad2")]) == 2  # said, not a traceback
    assert write_soup([a, b], [0.9, 0.1], tmp_path / "s2")["soup"][0]["weight"] == 0.9
    shipped = tmp_path / "shipped"  # the shipped layout: NAME.pt beside NAME.manifest.json
    shipped.mkdir()
    (shipped / "detector.pt").write_bytes(a.read_bytes())
    (shipped / "detector.manifest.json").write_text((a.parent / "manifest.json").read_text())
    m = write_soup([shipped / "detector.pt", b], [0.5, 0.5], tmp_path / "s3")
    assert m["data"]["seeds"] == [4101, 4106, 4123]
