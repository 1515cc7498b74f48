"""The detector and the segmenter: output shapes, box decoding, targets, and short deterministic training."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from cell.vision_worker.models.checkpoint import load_detector, load_segmenter
from cell.vision_worker.models.decision import holds_battery
from cell.vision_worker.models.detector import Detector, DetectorConfig, box_iou, decode, nms
from cell.vision_worker.models.shipped import device_holds_battery, device_score_threshold
from cell.vision_worker.models.unet import UNet, UNetConfig, segment
from cell.vision_worker.training.data import heat_targets, load_windows
from cell.vision_worker.training.threshold import SCORE_CEIL, SCORE_FLOOR, choose_device_threshold
from cell.vision_worker.training.train import TrainConfig, repeat_factors, train_detector, train_segmenter


def _logit(p: float) -> float:
    return math.log(p / (1 - p))


def test_detector_gives_class_heatmaps_and_box_regression_on_a_grid_of_its_stride() -> None:
    model = Detector().eval()
    with torch.no_grad():
        heat, reg = model.forward_window(torch.rand(1, 3, 876, 2000))
    assert model.config.stride == 16
    # 876 × 2000 reduced by 4 is 219 × 500, padded to 224 × 512, the grid a quarter of that.
    assert heat.shape == (1, 4, 56, 128) and reg.shape == (1, 4, 56, 128)


def test_unet_mask_has_the_size_of_the_window() -> None:
    model = UNet().eval()
    with torch.no_grad():
        logits = model.forward_window(torch.rand(2, 3, 876, 2000))
    assert logits.shape == (2, 1, 876, 2000)
    mask = segment(model, np.zeros((876, 2000, 3), np.uint8))
    assert mask.shape == (876, 2000) and mask.dtype == np.bool_


def test_decode_turns_a_hand_made_heatmap_into_the_expected_boxes() -> None:
    heat = torch.full((1, 4, 10, 20), -10.0)
    reg = torch.zeros(1, 4, 10, 20)
    # A pouch centred at cell (3, 5) + (0.5, 0.25): 4 × 2 cells; a button at (7, 12), 1 × 1 cell.
    heat[0, 1, 3, 5] = _logit(0.9)
    heat[0, 1, 3, 6] = _logit(0.6)  # a shoulder of the same peak: it regresses to the same box
    reg[0, :, 3, 5] = torch.tensor([0.5, 0.25, math.log(4.0), math.log(2.0)])
    reg[0, :, 3, 6] = torch.tensor([-0.5, 0.25, math.log(4.0), math.log(2.0)])
    heat[0, 2, 7, 12] = _logit(0.5)
    reg[0, :, 7, 12] = torch.tensor([0.0, 0.0, 0.0, 0.0])
    heat[0, 3, 1, 1] = _logit(0.2)  # below the threshold
    for peak in (1, 3):  # every cell a candidate (the NMS removes the shoulder's duplicate), or 3 × 3 peaks
        dets = decode(heat, reg, stride=16, threshold=0.3, peak=peak)[0]
        assert [(d.cls, round(d.score, 3)) for d in dets] == [(1, 0.9), (2, 0.5)]
        assert [dets[0].x0, dets[0].y0, dets[0].x1, dets[0].y1] == pytest.approx([56.0, 36.0, 120.0, 68.0])
        assert [dets[1].x0, dets[1].y0, dets[1].x1, dets[1].y1] == pytest.approx([184.0, 104.0, 200.0, 120.0])
    clipped = decode(heat, reg, stride=16, threshold=0.3, size=(110, 190))[0]
    assert clipped[1].x1 == pytest.approx(190.0) and clipped[1].y1 == pytest.approx(110.0)
    assert len(decode(heat, reg, stride=16, threshold=0.3, k=1)[0]) == 1
    with pytest.raises(ValueError, match="odd"):
        decode(heat, reg, stride=16, peak=2)


def test_two_batteries_overlapping_in_the_projection_decode_to_two_boxes() -> None:
    # Two stacked cells, 6 × 6 cells each, centres one cell apart on the diagonal (IoU 0.53 < the NMS's 0.6):
    # a 3 × 3 peak keeps only the stronger; every cell as a candidate keeps both.
    heat = torch.full((1, 4, 16, 16), -10.0)
    reg = torch.zeros(1, 4, 16, 16)
    for (y, x), p in (((6, 6), 0.9), ((7, 7), 0.8)):
        heat[0, 3, y, x] = _logit(p)
        reg[0, :, y, x] = torch.tensor([0.5, 0.5, math.log(6.0), math.log(6.0)])
    both = decode(heat, reg, stride=16, threshold=0.3)[0]
    assert [(d.cls, round(d.score, 3), round(d.x0), round(d.y0)) for d in both] == [(3, 0.9, 56, 56),
                                                                                  (3, 0.8, 72, 72)]
    assert len(decode(heat, reg, stride=16, threshold=0.3, peak=3)[0]) == 1


def test_nms_keeps_the_best_of_overlapping_boxes_and_leaves_separate_ones() -> None:
    boxes = np.array([[0.0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30]], np.float32)
    scores = np.array([0.5, 0.9, 0.7], np.float32)
    assert nms(boxes, scores, 0.5).tolist() == [1, 2]
    assert box_iou(boxes[:1], boxes[1:2]).item() == pytest.approx(81 / 119)


def test_targets_decode_back_to_the_boxes_they_were_made_from() -> None:
    # Boxes in reduced pixels, cell = 4 reduced pixels: a cylinder pack of two touching cells and a pouch.
    boxes = np.array([[0, 10.0, 8.0, 52.0, 26.0], [0, 10.0, 20.0, 52.0, 38.0], [1, 70.0, 30.0, 110.0, 70.0]],
                     np.float32)
    heat, reg, weight = heat_targets([boxes], (24, 32), 4, 4)
    assert heat.max() == 1.0 and int((heat == 1.0).sum()) == 3
    assert weight.sum() == pytest.approx(3.0, rel=1e-5)
    logits = torch.from_numpy(np.log(np.clip(heat, 1e-6, 1 - 1e-6) / np.clip(1 - heat, 1e-6, 1)))
    dets = decode(logits, torch.from_numpy(reg), stride=4, threshold=0.5, nms_iou=0.7)[0]
    got = sorted((d.cls, round(d.x0, 3), round(d.y0, 3), round(d.x1, 3), round(d.y1, 3)) for d in dets)
    assert got == sorted((int(b[0]), *(round(float(v), 3) for v in b[1:])) for b in boxes)


def test_small_box_weighting_raises_only_the_regression_weight_of_boxes_below_the_size() -> None:
    # Reduced pixels, cell = 4: a 4 × 4 px button (1 cell) and a 40 × 16 px pouch (10 × 4 cells).
    boxes = np.array([[2, 10.0, 10.0, 14.0, 14.0], [1, 40.0, 40.0, 80.0, 56.0]], np.float32)
    heat, reg, plain = heat_targets([boxes], (24, 32), 4, 4)
    heat3, reg3, weighted = heat_targets([boxes], (24, 32), 4, 4, small_box_cells=3.0)
    np.testing.assert_array_equal(heat, heat3)
    np.testing.assert_array_equal(reg, reg3)
    button, pouch = np.zeros((24, 32), bool), np.zeros((24, 32), bool)
    button[:8, :8], pouch[8:, 8:] = True, True
    assert plain[0, 0][button].sum() == pytest.approx(1.0) and weighted[0, 0][button].sum() == pytest.approx(3.0)
    assert weighted[0, 0][pouch].sum() == pytest.approx(plain[0, 0][pouch].sum()) == pytest.approx(1.0)


def _tiny_dataset(root: Path, n: int = 4, rows: int = 192, cols: int = 384) -> Path:
    """Windows with dark devices on a bright belt, each holding one darker battery, as the twin writes them."""
    rng = np.random.default_rng(3)
    for sub in ("images", "masks", "labels"):
        (root / sub).mkdir(parents=True)
    names = []
    for k in range(n):
        name = f"{k:05d}"
        img = np.full((rows, cols, 3), (250, 250, 0), np.uint8)
        mask = np.zeros((rows, cols), np.uint16)
        y0, x0 = int(rng.integers(10, 60)), int(rng.integers(10, 200))
        img[y0:y0 + 110, x0:x0 + 160] = (170, 140, 90)
        mask[y0:y0 + 110, x0:x0 + 160] = k + 1
        by, bx, bh, bw = y0 + 25, x0 + 30, 48, 64
        img[by:by + bh, bx:bx + bw] = (60, 20, 200)
        cv2.imwrite(str(root / "images" / f"{name}.png"), img[..., ::-1])
        cv2.imwrite(str(root / "masks" / f"{name}.png"), mask)
        (root / "labels" / f"{name}.txt").write_text(
            f"{k % 2} {(bx + bw / 2) / cols:.6f} {(by + bh / 2) / rows:.6f} {bw / cols:.6f} {bh / rows:.6f}\n")
        names.append(name)
    (root / "split.json").write_text(json.dumps({"train": names[:-1], "val": names[-1:], "val_devices": [n - 1]}))
    (root / "manifest.json").write_text(json.dumps({"seed": 3, "devices": n}))
    (root / "devices.json").write_text(json.dumps([{"device_id": k, "mask_value": k + 1, "kind": "phone",
                                                    "contains_battery": True} for k in range(n)]))
    return root


def _weights(model: torch.nn.Module) -> list[np.ndarray]:
    return [v.detach().numpy().copy() for v in model.state_dict().values()]


@pytest.mark.parametrize("kind", ["detector", "segmenter"])
def test_a_short_training_is_deterministic_lowers_the_loss_and_writes_checkpoints_and_manifest(
        tmp_path: Path, kind: str) -> None:
    data = _tiny_dataset(tmp_path / "ds")
    cfg = TrainConfig(epochs=3, batch=3, patience=5, lr=5e-3, seed=7, crop=(160, 320), width=8, threads=1)
    train, load = (train_detector, load_detector) if kind == "detector" else (train_segmenter, load_segmenter)
    a = train(data, tmp_path / "a", cfg, None)
    b = train(data, tmp_path / "b", cfg, None)
    assert a.epochs_run == 3
    assert [h["train_loss"] for h in a.history] == [h["train_loss"] for h in b.history]
    wa, wb = _weights(load(tmp_path / "a" / "last.pt")), _weights(load(tmp_path / "b" / "last.pt"))
    assert all(np.array_equal(x, y) for x, y in zip(wa, wb, strict=True))
    assert a.history[-1]["train_loss"] < a.history[0]["train_loss"]
    c = train(data, tmp_path / "c", TrainConfig(**{**cfg.__dict__, "seed": 8}), None)
    assert c.history[0]["train_loss"] != a.history[0]["train_loss"]
    manifest = json.loads((tmp_path / "a" / "manifest.json").read_text())
    assert manifest["kind"] == kind and manifest["config"]["seed"] == 7 and manifest["config"]["epochs"] == 3
    assert manifest["data"] == {"dir": str(data), "train_windows": 3, "val_windows": 1, "seed": 3, "devices": 4}
    assert set(manifest["code_version"]) == {"commit", "dirty"}
    assert manifest["metrics"]["best_val_loss"] == pytest.approx(min(h["val_loss"] for h in a.history))
    assert (tmp_path / "a" / "best.pt").exists()
    if kind == "detector":  # the device threshold, chosen on the val split with the best checkpoint
        entry = manifest["device_threshold"]
        assert entry["split"] == "val" and entry["windows"] == 1 and entry["battery_devices"] == 1
        assert SCORE_FLOOR <= entry["threshold"] <= SCORE_CEIL
        assert device_score_threshold(tmp_path / "a" / "best.pt") == entry["threshold"]
        assert json.loads((tmp_path / "b" / "manifest.json").read_text())["device_threshold"] == entry


def test_reduced_windows_keep_boxes_and_masks_in_register(tmp_path: Path) -> None:
    data = _tiny_dataset(tmp_path / "ds", n=2)
    w = load_windows(data, ["00000"], 4)
    img, boxes, (mask, contact) = w.images[0], w.boxes[0], w.masks[0]
    assert img.shape == (3, 48, 96) and mask.shape == contact.shape == (48, 96)
    _, x0, y0, x1, y1 = boxes[0]
    # The battery's reduced box is where the reduced image is darkest in HE, inside the device's mask.
    assert float(img[0, int(y0) + 1:int(y1) - 1, int(x0) + 1:int(x1) - 1].max()) < 0.3
    assert float(mask[int(y0):int(y1), int(x0):int(x1)].min()) == 1.0


def test_a_width_and_scale_change_the_model_as_configured() -> None:
    model = Detector(DetectorConfig(scale=2, width=8))
    assert model.config.stride == 8
    with torch.no_grad():
        heat, _ = model.eval().forward_window(torch.rand(1, 3, 128, 256))
    assert heat.shape == (1, 4, 16, 32)
    assert UNet(UNetConfig(width=4)).e0[0][0].out_channels == 4


def test_onnx_export_gives_the_torch_outputs() -> None:
    import tempfile
    from pathlib import Path

    from cell.vision_worker.models.detector import Detector, DetectorConfig
    from cell.vision_worker.models.export import export_onnx, onnx_run, onnx_session
    from cell.vision_worker.models.unet import UNet, UNetConfig

    torch.manual_seed(3)
    x = torch.rand(1, 3, 128, 256)
    with tempfile.TemporaryDirectory() as d:
        for model in (Detector(DetectorConfig()), UNet(UNetConfig())):
            model.eval()
            path = export_onnx(model, Path(d) / "m.onnx", rows=128, cols=256)
            got = onnx_run(onnx_session(path, threads=1), x.numpy())
            with torch.no_grad():
                want = model.forward_window(x)
            want_list = list(want) if isinstance(want, tuple) else [want]
            assert len(got) == len(want_list)
            for g, w in zip(got, want_list, strict=True):
                np.testing.assert_allclose(g, w.numpy(), rtol=1e-3, atol=1e-4)


def test_a_two_channel_detector_reads_he_and_te_only_and_exports_for_the_whole_window(tmp_path: Path) -> None:
    from cell.vision_worker.models.export import export_onnx, onnx_run, onnx_session

    torch.manual_seed(4)
    model = Detector(DetectorConfig(in_channels=2)).eval()
    x = torch.rand(1, 3, 128, 256)
    other_ratio = x.clone()
    other_ratio[:, 2] = torch.rand(128, 256)
    with torch.no_grad():
        heat, reg = model.forward_window(x)
        heat2, reg2 = model.forward_window(other_ratio)
    assert torch.equal(heat, heat2) and torch.equal(reg, reg2)  # the ratio channel is not read
    assert model.stem[0][0].in_channels == 2
    got = onnx_run(onnx_session(export_onnx(model, tmp_path / "d2.onnx", rows=128, cols=256), threads=1), x.numpy())
    np.testing.assert_allclose(got[0], heat.numpy(), rtol=1e-3, atol=1e-4)
    with pytest.raises(ValueError, match="channels"):
        DetectorConfig(in_channels=4)
    with pytest.raises(ValueError, match="channels"):
        DetectorConfig(in_channels=2, stem="patch")


def test_the_device_threshold_leans_to_the_battery_free_side_by_the_cost_of_a_miss() -> None:
    # Battery devices 0.9, 0.8, 0.6; battery-free 0.1, 0.15: a threshold in (0.15, 0.6] is right on these
    # five; with a miss costing 10 false alarms the smoothed cost puts it below the gap's (logit) middle, 0.34.
    t = choose_device_threshold([0.9, 0.1, 0.8, 0.15, 0.6], [True, False, True, False, True])
    assert t.battery_devices == 3 and t.battery_free_devices == 2 and (t.missed, t.flagged_free) == (0, 0)
    assert 0.15 < t.threshold < 0.34
    even = choose_device_threshold([0.9, 0.1, 0.8, 0.15, 0.6], [True, False, True, False, True], miss_cost=1.0)
    assert t.threshold < even.threshold and (even.missed, even.flagged_free) == (0, 0)


def test_the_device_threshold_would_rather_pull_a_battery_free_device_than_let_a_battery_pass() -> None:
    # A battery device at 0.2 below a battery-free one at 0.5: a miss costs 10 false alarms, so the threshold
    # goes below 0.2 and the battery-free device is pulled.
    t = choose_device_threshold([0.2, 0.9, 0.5], [True, True, False])
    assert (t.missed, t.flagged_free) == (0, 1) and t.threshold < 0.2
    # When a miss costs less than a false alarm, the other way round.
    t = choose_device_threshold([0.2, 0.9, 0.5], [True, True, False], miss_cost=0.5)
    assert (t.missed, t.flagged_free) == (1, 0) and 0.5 < t.threshold < 0.9
    assert choose_device_threshold([0.2, 0.9, 0.5], [True, True, False]) == choose_device_threshold(
        [0.2, 0.9, 0.5], [True, True, False])  # deterministic
    with pytest.raises(ValueError):
        choose_device_threshold([0.5], [True, False])


def test_the_device_threshold_flags_no_battery_free_device_that_no_battery_device_needs() -> None:
    # Wide battery scores (0.24 … 0.95) smooth into a long low tail, and the cost rule alone goes below the
    # battery-free device at 0.2, flagging it although every battery device scores 0.24 or more: the threshold
    # moves into the gap between the two, and still keeps every battery device.
    scores = [0.95, 0.9, 0.85, 0.8, 0.7, 0.24, 0.2, 0.1, 0.05]
    truth = [True] * 6 + [False] * 3
    t = choose_device_threshold(scores, truth)
    assert (t.missed, t.flagged_free) == (0, 0) and 0.2 < t.threshold <= 0.24


def test_a_device_holds_a_battery_from_a_detection_at_or_above_the_threshold() -> None:
    assert holds_battery([0.2, 0.5], 0.5) and not holds_battery([0.2, 0.49], 0.5) and not holds_battery([], 0.1)
    t = device_score_threshold()
    assert SCORE_FLOOR <= t <= SCORE_CEIL
    assert device_holds_battery([t]) and not device_holds_battery([t - 1e-3])
    assert device_holds_battery([0.3], threshold=0.3)


def test_repeat_factors_bring_rare_kinds_of_battery_more_often() -> None:
    # Ten windows, reduced px at scale 4: nine with a large cylinder, one with a small (< 32 px) button too.
    big = np.array([[0, 0.0, 0.0, 20.0, 20.0]], np.float32)
    small = np.array([[2, 30.0, 30.0, 34.0, 34.0]], np.float32)
    boxes = [big] * 9 + [np.vstack([big, small])] + [np.zeros((0, 5), np.float32)]
    rf = repeat_factors(boxes, 4, threshold=0.5)
    # The small button is in 1 of 11 windows: r = √(0.5 / (1/11)); cylinders in 10 of 11: r = 1.
    assert rf[9] == pytest.approx(math.sqrt(0.5 * 11)) and np.all(rf[:9] == 1.0) and rf[10] == 1.0
    assert np.all(repeat_factors(boxes, 4, threshold=0.05) == 1.0)


def test_a_fine_tune_starts_from_the_checkpoint_and_repeat_sampling_is_deterministic(tmp_path: Path) -> None:
    data = _tiny_dataset(tmp_path / "ds")
    cfg = TrainConfig(epochs=2, batch=3, patience=5, lr=5e-3, seed=7, crop=(160, 320), width=8, threads=1)
    train_detector(data, tmp_path / "a", cfg, None)
    tune = TrainConfig(**{**cfg.__dict__, "init": str(tmp_path / "a" / "last.pt"), "repeat_threshold": 2.0,
                          "epochs": 1, "lr": 1e-9})
    b = train_detector(data, tmp_path / "b", tune, None)
    c = train_detector(data, tmp_path / "c", tune, None)
    assert [h["train_loss"] for h in b.history] == [h["train_loss"] for h in c.history]
    # At a vanishing learning rate the fine-tuned weights are the checkpoint's (batch-norm statistics aside).
    wa = load_detector(tmp_path / "a" / "last.pt").state_dict()
    wb = load_detector(tmp_path / "b" / "last.pt").state_dict()
    assert all(torch.allclose(wa[k], wb[k], atol=1e-6) for k in wa if "running" not in k and "num_batches" not in k)
    m = json.loads((tmp_path / "b" / "manifest.json").read_text())
    assert m["config"]["init"].endswith("last.pt") and m["data"]["repeat_factors"]["windows_per_epoch"] >= 3


def test_two_dataset_directories_train_together_on_the_union_of_their_splits(tmp_path: Path) -> None:
    a, b = _tiny_dataset(tmp_path / "a"), _tiny_dataset(tmp_path / "b", n=3)
    (b / "manifest.json").write_text(json.dumps({"seed": 5, "devices": 3, "kinds": ["watch", "cable"]}))
    cfg = TrainConfig(epochs=1, batch=3, patience=5, lr=5e-3, seed=7, crop=(160, 320), width=8, threads=1)
    r = train_detector([a, b], tmp_path / "run", cfg, None)
    assert r.val_names == ["0:00003", "1:00002"] and r.val_by_dataset == [["00003"], ["00002"]]
    m = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert m["data"]["dir"] == [str(a), str(b)] and m["data"]["seeds"] == [3, 5] and m["data"]["seed"] == 3
    assert (m["data"]["train_windows"], m["data"]["val_windows"], m["data"]["devices"]) == (5, 2, 7)
    assert m["data"]["datasets"][1] == {"dir": str(b), "train_windows": 2, "val_windows": 1, "seed": 5,
                                        "devices": 3, "kinds": ["watch", "cable"]}
    entry = m["device_threshold"]  # chosen on both val splits: one val device in each
    assert entry["windows"] == 2 and entry["battery_devices"] == 2 and entry["datasets"] == [str(a), str(b)]
    # One directory given as a one-element list trains as the directory itself does.
    one = train_detector([a], tmp_path / "one", cfg, None)
    same = train_detector(a, tmp_path / "same", cfg, None)
    assert one.history[0]["train_loss"] == same.history[0]["train_loss"]
    assert json.loads((tmp_path / "same" / "manifest.json").read_text())["data"]["dir"] == str(a)


def test_the_patch_stem_starts_as_the_area_model_and_its_windows_flip_with_their_patches(tmp_path: Path) -> None:
    from cell.vision_worker.models.detector import patch_from_area, patches
    from cell.vision_worker.training.data import Augment, batch, to_patches

    area = Detector(DetectorConfig(width=8)).eval()
    patch = patch_from_area(area).eval()
    x = torch.rand(1, 3, 96, 200)
    (ha, ra), (hp, rp) = area.forward_window(x), patch.forward_window(x)
    assert torch.allclose(ha, hp, atol=1e-5) and torch.allclose(ra, rp, atol=1e-5)
    image = np.random.default_rng(1).integers(0, 256, (10, 14, 3), dtype=np.uint8)
    assert np.array_equal(to_patches(image, 4),
                          patches(torch.from_numpy(image).permute(2, 0, 1)[None].float(), 4)[0].numpy())
    # The training windows of a patch model: full-resolution patches; a flip of the window flips them too.
    data = _tiny_dataset(tmp_path / "ds", n=1)
    w = load_windows(data, ["00000"], 4, patch=True)
    assert w.patch and w.images[0].dtype == np.uint8 and w.images[0].shape == (48, 48, 96)
    flipped = [batch(w, [0], Augment(noise=0.0, gain=0.0), np.random.default_rng(k))[0][0] for k in range(8)]
    full = w.images[0].reshape(3, 4, 4, 48, 96).transpose(0, 3, 1, 4, 2).reshape(3, 192, 384) / 255.0
    want = [full, full[:, :, ::-1], full[:, ::-1, :], full[:, ::-1, ::-1]]
    for f in flipped:
        img = f.reshape(3, 4, 4, 48, 96).transpose(0, 3, 1, 4, 2).reshape(3, 192, 384)
        assert any(np.allclose(img, v, atol=1e-6) for v in want)
    cfg = TrainConfig(epochs=1, batch=2, patience=5, lr=5e-3, seed=7, crop=(160, 320), width=8, threads=1)
    train_detector(_tiny_dataset(tmp_path / "ds2"), tmp_path / "area", cfg, None)
    tuned = train_detector(tmp_path / "ds2", tmp_path / "patch",
                           TrainConfig(**{**cfg.__dict__, "init": str(tmp_path / "area" / "best.pt"),
                                          "stem": "patch"}), None)
    assert tuned.epochs_run == 1 and load_detector(tmp_path / "patch" / "best.pt").config.stem == "patch"


def test_the_gain_augmentation_scales_every_paths_attenuation_alike_and_leaves_the_ratio() -> None:
    """Beer-Lambert: a part k times as thick has k times the log-transmission on both energies, which the
    8-bit channels hold as 1 − v; their ratio (the material channel) does not move."""
    from cell.vision_worker.training.data import Augment, Windows, batch

    rng = np.random.default_rng(3)
    he = rng.uniform(0.55, 1.0, (1, 8, 12))
    te = 1.0 - (1.0 - he) * 1.6  # a material whose TE attenuation is 1.6 times its HE attenuation
    ratio = rng.uniform(0.3, 0.7, (1, 8, 12))
    w = Windows(["w"], [np.concatenate([he, te, ratio]).astype(np.float32)], [np.zeros((0, 5), np.float32)],
                [np.zeros((2, 8, 12), np.float16)], scale=4)
    aug = Augment(crop=None, flips=False, noise=0.0, gain=0.3)
    scales = []
    for k in range(6):
        img = batch(w, [0], aug, np.random.default_rng(k))[0][0]
        k_he, k_te = (1.0 - img[0]) / (1.0 - he[0]), (1.0 - img[1]) / (1.0 - te[0])
        inside = img[1] > 0.0  # where TE is not clipped at the 8-bit floor
        assert np.allclose(k_he, k_he.flat[0], rtol=1e-5) and np.allclose(k_te[inside], k_he.flat[0], rtol=1e-5)
        assert np.array_equal(img[2], ratio[0].astype(np.float32))
        scales.append(float(k_he.flat[0]))
    assert np.std(np.log(scales)) > 0.05  # σ 0.3 draws thicknesses that differ


def test_contact_is_where_two_devices_meet_and_carving_it_splits_them() -> None:
    from scipy import ndimage  # type: ignore[import-untyped]

    from cell.vision_worker.models.unet import contact_target, device_mask

    ids = np.zeros((40, 60), dtype=np.uint16)
    ids[5:35, 5:30] = 1       # two devices touching along column 29 | 30
    ids[8:30, 30:55] = 2
    contact = contact_target(ids, reach_px=2)
    cols = np.flatnonzero(contact.any(axis=0))
    assert cols.tolist() == [28, 29, 30, 31]                    # two pixels into each device
    rows = np.flatnonzero(contact.any(axis=1))
    assert rows.min() == 6 and rows.max() == 31                 # only where both are (rows 8–29) ± 2
    assert not contact[ids == 0].any()                          # never on the belt, never at a belt edge
    logits = np.stack([np.where(ids > 0, 5.0, -5.0), np.where(contact, 3.0, -3.0)]).astype(np.float32)
    assert ndimage.label(logits[0] > 0)[1] == 1
    assert ndimage.label(device_mask(logits))[1] == 2
    assert device_mask(logits[:1]).sum() == (ids > 0).sum()     # a device-only model: the plain mask


def test_a_device_only_segmenter_gains_a_contact_output_without_changing_its_mask() -> None:
    from cell.vision_worker.models.unet import UNet, UNetConfig
    from cell.vision_worker.training.train import with_contact

    torch.manual_seed(0)
    old = UNet(UNetConfig(width=4)).eval()
    new = with_contact(old).eval()
    x = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        a, b = old(x), new(x)
    assert b.shape[1] == 2 and new.config.outputs == 2
    torch.testing.assert_close(b[:, :1], a)
    assert float(torch.sigmoid(b[:, 1]).max()) < 0.03
    assert with_contact(new) is new


def test_split_contact_gives_each_touching_device_its_own_blob_and_keeps_almost_all_of_it() -> None:
    from scipy import ndimage  # type: ignore[import-untyped]

    from cell.vision_worker.models.unet import contact_target, split_contact

    eight = np.ones((3, 3))                                      # the fusion's blobs are 8-connected
    side = np.zeros((60, 90), dtype=np.uint16)
    side[5:55, 5:45] = 1
    side[10:50, 45:85] = 2                                       # touching along columns 44 | 45
    corner = np.zeros((80, 90), dtype=np.uint16)
    corner[5:40, 5:45] = 1
    corner[40:75, 45:85] = 2                                     # touching at one corner, diagonally
    for ids in (side, corner):
        mask = ids > 0
        out = split_contact(mask, contact_target(ids, reach_px=4))
        lab, n = ndimage.label(out, structure=eight)
        assert n == 2
        assert out.sum() >= mask.sum() - 60                      # the gap only: a pixel along the contact
        for d in (1, 2):                                         # each blob is one device
            assert len(np.unique(lab[(ids == d) & out])) == 1
        assert np.array_equal(split_contact(mask, np.zeros_like(mask)), mask)
