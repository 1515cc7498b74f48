"""Datasets from the twin: files, labels that match the ground truth, a device-disjoint split."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from cell.config import CellConfig
from cell.io.links.jobs import BATTERY_CLASSES
from cell.run.dataset import make_dataset


def test_a_small_dataset_has_consistent_images_labels_masks_and_a_device_disjoint_split(tmp_path: Path) -> None:
    summary = make_dataset(CellConfig(), 5, 11, tmp_path, val_fraction=0.4, progress=None)
    assert summary.windows >= 3 and summary.battery_devices >= 1
    names = sorted(p.stem for p in (tmp_path / "images").glob("*.png"))
    assert len(names) == summary.windows
    coco = json.loads((tmp_path / "coco.json").read_text())
    assert [c["name"] for c in coco["categories"]] == list(BATTERY_CLASSES)
    n_labels = 0
    for name in names:
        img = cv2.imread(str(tmp_path / "images" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
        raw = cv2.imread(str(tmp_path / "raw" / f"{name}_te.png"), cv2.IMREAD_UNCHANGED)
        assert raw.dtype == np.uint16 and raw.shape == img.shape[:2]
        mask = cv2.imread(str(tmp_path / "masks" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        assert mask.dtype == np.uint16 and mask.shape == img.shape[:2]
        for line in (tmp_path / "labels" / f"{name}.txt").read_text().splitlines():
            cls, cx, cy, w, h = line.split()
            assert int(cls) in range(4)
            vals = [float(cx), float(cy), float(w), float(h)]
            assert all(0.0 <= v <= 1.0 for v in vals) and vals[2] > 0 and vals[3] > 0
            # A battery box lies on a device in the mask.
            rows, cols = mask.shape
            assert mask[int(float(cy) * rows), int(float(cx) * cols)] > 0
            n_labels += 1
    assert n_labels == len(coco["annotations"]) == summary.batteries_labelled
    split = json.loads((tmp_path / "split.json").read_text())
    assert sorted(split["train"] + split["val"]) == names
    val_devices = set(split["val_devices"])
    for name in split["train"]:
        mask = cv2.imread(str(tmp_path / "masks" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        shown = {int(v) - 1 for v in np.unique(mask) if v}
        assert not shown & val_devices  # no training window shows a validation device
    assert (tmp_path / "contact_sheet.png").exists()
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["seed"] == 11 and manifest["acquisition"]["flagged"] == {}
    assert "variety" not in manifest  # the default belt, as before the option


def test_cell_train_runs_the_recipe_shrunk_and_writes_checkpoints_and_a_manifest(tmp_path: Path) -> None:
    from cell.cli import main

    data = tmp_path / "data"
    make_dataset(CellConfig(), 3, 21, data, progress=None)
    out = tmp_path / "det"
    assert main(["train", "detector", "--data", str(data), "--out", str(out), "--epochs", "1", "--max-images", "2",
                 "--threads", "1", "--gain", "0.2"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert (out / "best.pt").exists() and (out / "last.pt").exists()
    assert manifest["kind"] == "detector" and manifest["config"]["epochs"] == 1 and manifest["epochs_run"] == 1
    assert manifest["config"]["gain"] == 0.2  # the option reaches the recipe


def test_cell_eval_runs_models_on_a_held_out_set_and_reports_the_table_and_json(tmp_path: Path) -> None:
    from cell.vision_worker.evaluate import evaluate_models, write_json
    from cell.vision_worker.models.detector import Detector, DetectorConfig
    from cell.vision_worker.models.unet import UNet, UNetConfig

    data = tmp_path / "held"
    make_dataset(CellConfig(), 3, 31, data, progress=None)
    devices = json.loads((data / "devices.json").read_text())
    result = evaluate_models(Detector(DetectorConfig()), UNet(UNetConfig()), data, sample_png=tmp_path / "samples.png")
    out = tmp_path / "eval.json"
    write_json(result, out)
    figures = json.loads(out.read_text())
    assert set(figures) == {"modified_recall", "recall", "precision", "map50", "map50_95", "device", "mask_iou"}
    assert set(figures["map50"]) == {"all", *BATTERY_CLASSES}
    battery = sum(d["contains_battery"] for d in devices)
    d = result.device
    assert d.tp + d.fn == battery and d.fp + d.tn == len(devices) - battery
    assert "Modified Recall" in result.table() and (tmp_path / "samples.png").exists()


def test_dataset_make_kinds_restricts_the_devices_drawn_and_the_default_is_unchanged(tmp_path: Path) -> None:
    from cell.sim.xray.devices import KINDS
    from cell.sim.xray.scene import random_scene

    kinds = ["watch", "cable"]
    make_dataset(CellConfig(), 4, 12, tmp_path / "k", kinds=kinds, progress=None)
    devices = json.loads((tmp_path / "k" / "devices.json").read_text())
    assert {d["kind"] for d in devices} <= set(kinds) and len(devices) == 4
    assert json.loads((tmp_path / "k" / "manifest.json").read_text())["kinds"] == kinds
    # All kinds named draw the very belt of the default (no kinds), which is as before the option.
    assert [p.device.kind for p in random_scene(12, 8, kinds=list(KINDS)).devices] == \
        [p.device.kind for p in random_scene(12, 8).devices]


def test_dataset_make_variety_draws_the_harder_belt_and_records_it(tmp_path: Path) -> None:
    from dataclasses import asdict

    from cell.cli import build_parser
    from cell.sim.xray.devices import ALL_KINDS, Variety

    summary = make_dataset(CellConfig(), 4, 13, tmp_path, variety=Variety.harder(), progress=None)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["variety"] == asdict(Variety.harder()) and "kinds" not in manifest
    devices = json.loads((tmp_path / "devices.json").read_text())
    assert len(devices) == summary.devices == 4 and {d["kind"] for d in devices} <= set(ALL_KINDS)
    args = build_parser().parse_args(["dataset", "make", "--out", "x", "--variety", "--kinds", "vape,loose_cell"])
    assert args.variety and args.kinds == ["vape", "loose_cell"]
    assert not build_parser().parse_args(["dataset", "make", "--out", "x"]).variety


def test_a_dataset_rendered_on_two_processes_is_the_one_rendered_on_one_and_without_raw_the_same_less_raw(
        tmp_path: Path) -> None:
    import hashlib

    def digest(root: Path) -> dict[str, str]:
        return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
                for p in sorted(root.rglob("*")) if p.is_file() and p.suffix in {".png", ".txt", ".json"}
                and p.name != "manifest.json"}

    make_dataset(CellConfig(), 3, 41, tmp_path / "one", progress=None, workers=1)
    make_dataset(CellConfig(), 3, 41, tmp_path / "two", progress=None, workers=2, raw=False)
    one, two = digest(tmp_path / "one"), digest(tmp_path / "two")
    assert len(one) > 10 and {k: v for k, v in one.items() if not k.startswith("raw/")} == two
    assert any(k.startswith("raw/") for k in one) and not (tmp_path / "two" / "raw").exists()
    assert json.loads((tmp_path / "two" / "manifest.json").read_text())["raw"] is False
