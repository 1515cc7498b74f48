"""COCO and YOLO sets (decision 0020): a twin dataset round-trips through each; a labelling tool's set is read;
malformed sets are refused with a message that names the file and the entry (exit 2, no traceback)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from cell.config import CellConfig
from cell.io.links.jobs import BATTERY_CLASSES
from cell.run.dataset import make_dataset
from cell.vision_worker.dataset import read_split, read_window
from cell.vision_worker.formats import FormatError, data_format, export_dataset, rle_decode, rle_encode, to_native

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def twin(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("twin") / "ds"
    make_dataset(CellConfig(), 4, 11, out, val_fraction=0.4, progress=None)
    return out


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "cell.cli", *args], capture_output=True, text=True, env=env,
                          timeout=300, check=False)


def _same_windows(a: Path, b: Path, box_px: float) -> None:
    train, val = read_split(a)
    assert read_split(b) == (train, val)
    for name in train + val:
        img_a, box_a, mask_a = read_window(a, name)
        img_b, box_b, mask_b = read_window(b, name)
        assert np.array_equal(img_a, img_b) and np.array_equal(mask_a, mask_b)
        assert box_a.shape == box_b.shape
        assert np.array_equal(box_a[:, 0], box_b[:, 0])
        assert np.allclose(box_a[:, 1:], box_b[:, 1:], atol=box_px)
    assert json.loads((a / "devices.json").read_text()) == json.loads((b / "devices.json").read_text())
    assert json.loads((a / "split.json").read_text()) == json.loads((b / "split.json").read_text())


def test_a_twin_dataset_round_trips_through_coco(twin: Path, tmp_path: Path) -> None:
    r = _cli("dataset", "export", "--data", str(twin), "--format", "coco", "--out", str(tmp_path / "coco"))
    assert r.returncode == 0, r.stderr
    assert data_format(tmp_path / "coco") == "coco"
    train, val = read_split(twin)
    for split, names in (("train", train), ("val", val)):
        coco = json.loads((tmp_path / "coco" / "annotations" / f"{split}.json").read_text())
        cats = coco["categories"]
        assert [(c["id"], c["name"]) for c in cats] == [*((k + 1, c) for k, c in enumerate(BATTERY_CLASSES)),
                                                         (len(BATTERY_CLASSES) + 1, "device")]
        assert sorted(Path(im["file_name"]).stem for im in coco["images"]) == sorted(names)
        for im in coco["images"]:
            assert (tmp_path / "coco" / "images" / split / im["file_name"]).exists()
        sizes = {im["id"]: (im["width"], im["height"]) for im in coco["images"]}
        for a in coco["annotations"]:
            x, y, w, h = a["bbox"]
            cols, rows = sizes[a["image_id"]]
            assert a["iscrowd"] == 0 and w > 0 and h > 0 and x >= 0 and y >= 0 and x + w <= cols + 1e-3
            assert y + h <= rows + 1e-3
            if a["category_id"] == len(BATTERY_CLASSES) + 1:  # device: RLE that COCO's own code decodes alike
                import faster_coco_eval.core.mask as coco_mask

                seg = a["segmentation"]
                ref = coco_mask.decode(coco_mask.frPyObjects(seg, rows, cols)).astype(bool)
                assert np.array_equal(ref, rle_decode(seg)) and int(ref.sum()) == a["area"]
            else:
                assert a["area"] == pytest.approx(w * h, abs=1e-2)
    imported = to_native(tmp_path / "coco", tmp_path / "back")
    assert imported.has_masks and imported.windows == len(train) + len(val)
    _same_windows(twin, tmp_path / "back", box_px=1e-3)


def test_a_twin_dataset_round_trips_through_yolo(twin: Path, tmp_path: Path) -> None:
    r = _cli("dataset", "export", "--data", str(twin), "--format", "yolo", "--out", str(tmp_path / "yolo"))
    assert r.returncode == 0, r.stderr
    text = (tmp_path / "yolo" / "data.yaml").read_text()
    assert "train: images/train" in text and "val: images/val" in text
    assert all(f"  {k}: {c}" in text for k, c in enumerate(BATTERY_CLASSES))
    for lab in (tmp_path / "yolo" / "labels").rglob("*.txt"):
        for line in lab.read_text().splitlines():
            c, *vals = line.split()
            assert int(c) in range(len(BATTERY_CLASSES)) and all(0.0 <= float(v) <= 1.0 for v in vals)
    assert data_format(tmp_path / "yolo") == data_format(tmp_path / "yolo" / "data.yaml") == "yolo"
    to_native(tmp_path / "yolo" / "data.yaml", tmp_path / "back")
    cols = read_window(twin, read_split(twin)[1][0])[0].shape[1]
    _same_windows(twin, tmp_path / "back", box_px=1e-6 * cols + 1e-3)  # six decimals of the normalised floats


def test_rle_round_trips_and_reads_coco_compressed_strings() -> None:
    import faster_coco_eval.core.mask as coco_mask

    rng = np.random.default_rng(3)
    m = rng.random((37, 53)) < 0.3
    assert np.array_equal(rle_decode(rle_encode(m)), m)
    packed = coco_mask.encode(np.asfortranarray(m.astype(np.uint8)))
    counts = packed["counts"].decode() if isinstance(packed["counts"], bytes) else packed["counts"]
    assert np.array_equal(rle_decode({"size": packed["size"], "counts": counts}), m)


def _tool_coco(twin: Path, out: Path) -> Path:
    """The twin's set as a labelling tool might export it: its own category ids, polygons, no attributes,
    one directory with the images beside ``_annotations.coco.json`` per split directory."""
    export_dataset(twin, "coco", out / "ours")
    ids = {"device": 2, **{c: 10 + k for k, c in enumerate(reversed(BATTERY_CLASSES))}}
    for split in ("train", "val"):
        coco = json.loads((out / "ours" / "annotations" / f"{split}.json").read_text())
        old = {c["id"]: c["name"] for c in coco["categories"]}
        coco["categories"] = [{"id": i, "name": n} for n, i in ids.items()]
        for a in coco["annotations"]:
            a["category_id"] = ids[old[a["category_id"]]]
            if isinstance(a["segmentation"], dict):
                on = rle_decode(a["segmentation"]).astype(np.uint8)
                contours, _ = cv2.findContours(on, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
                a["segmentation"] = [c.reshape(-1).tolist() for c in contours if len(c) >= 3]
                a.pop("attributes")
        (out / "tool" / split).mkdir(parents=True)
        for im in coco["images"]:
            shutil.copyfile(out / "ours" / "images" / split / im["file_name"], out / "tool" / split / im["file_name"])
        (out / "tool" / split / f"_annotations_{split}.coco.json").write_text(json.dumps(coco))
    return out / "tool"


def test_a_labelling_tools_coco_is_read_by_category_name_with_polygons(twin: Path, tmp_path: Path) -> None:
    tool = _tool_coco(twin, tmp_path)
    for split in ("train", "val"):
        back = tmp_path / f"back_{split}"
        to_native(next((tool / split).glob("*.json")), back)
        names = read_split(twin)[0 if split == "train" else 1]
        assert read_split(back)[0 if split == "train" else 1] == names
        for name in names:
            img, boxes, mask = read_window(back, name)
            img0, boxes0, mask0 = read_window(twin, name)
            assert np.array_equal(img, img0) and np.allclose(boxes, boxes0, atol=1e-3)
            # Polygons through the pixel centres lose at most the outer half pixel of a footprint.
            assert np.count_nonzero((mask > 0) != (mask0 > 0)) <= 0.05 * np.count_nonzero(mask0)
        held = [d["contains_battery"] for d in json.loads((back / "devices.json").read_text())]
        assert any(held)  # no attributes: a device holds a battery when a battery box's centre lies on it


def _broken_coco(twin: Path, tmp_path: Path, edit: str) -> tuple[Path, Path]:
    export_dataset(twin, "coco", tmp_path / "coco")
    ann = tmp_path / "coco" / "annotations" / "val.json"
    coco = json.loads(ann.read_text())
    if edit == "image":
        (tmp_path / "coco" / "images" / "val" / coco["images"][0]["file_name"]).unlink()
    elif edit == "category":
        coco["annotations"][0]["category_id"] = 42
    elif edit == "box":
        coco["annotations"][0]["bbox"][0] = coco["images"][0]["width"] + 10.0
    ann.write_text(json.dumps(coco))
    return tmp_path / "coco", ann


@pytest.mark.parametrize(("edit", "says"), [("image", "does not exist"), ("category", "category_id 42 is not in"),
                                            ("box", "lies outside the image")])
def test_a_malformed_coco_set_is_refused_naming_the_file_and_the_entry(twin: Path, tmp_path: Path, edit: str,
                                                                      says: str) -> None:
    root, ann = _broken_coco(twin, tmp_path, edit)
    with pytest.raises(FormatError, match=says) as err:
        to_native(root, tmp_path / "back")
    assert str(ann) in str(err.value) and ("image 1" if edit == "image" else "annotation 1") in str(err.value)


def test_a_malformed_yolo_set_is_refused_naming_the_file_and_the_line(twin: Path, tmp_path: Path) -> None:
    export_dataset(twin, "yolo", tmp_path / "yolo")
    lab = next(p for p in sorted((tmp_path / "yolo" / "labels" / "val").glob("*.txt")) if p.read_text())
    lines = lab.read_text().splitlines()
    lab.write_text("\n".join([lines[0], "7" + lines[0][1:], *lines[1:]]) + "\n")
    with pytest.raises(FormatError, match="line 2: class 7 is out of range") as err:
        to_native(tmp_path / "yolo", tmp_path / "back")
    assert str(lab) in str(err.value)
    lab.write_text("0 1.5 0.5 0.2 0.2\n")
    with pytest.raises(FormatError, match=r"line 1: box .* lies outside the image"):
        to_native(tmp_path / "yolo", tmp_path / "back2")
    lab.write_text("")
    next((tmp_path / "yolo" / "images" / "train").glob("*.png")).unlink()
    with pytest.raises(FormatError, match="no image"):
        to_native(tmp_path / "yolo", tmp_path / "back3")


def test_cell_train_and_eval_refuse_a_malformed_set_with_exit_2_and_no_traceback(twin: Path, tmp_path: Path) -> None:
    root, ann = _broken_coco(twin, tmp_path, "category")
    for args in (("train", "detector", "--data", str(root), "--out", str(tmp_path / "det")),
                 ("eval", "--data", str(root), "--png", str(tmp_path / "s.png"))):
        r = _cli(*args)
        assert r.returncode == 2, r.stderr
        assert str(ann) in r.stderr and "annotation 1" in r.stderr and "Traceback" not in r.stderr
    r = _cli("dataset", "export", "--data", str(tmp_path / "nowhere"), "--format", "yolo", "--out", str(tmp_path / "y"))
    assert r.returncode == 2 and "Traceback" not in r.stderr and "nowhere" in r.stderr


def test_cell_train_reads_a_coco_set(twin: Path, tmp_path: Path) -> None:
    from cell.cli import main

    export_dataset(twin, "coco", tmp_path / "coco")
    out = tmp_path / "det"
    assert main(["train", "detector", "--data", str(tmp_path / "coco"), "--out", str(out), "--epochs", "1",
                 "--max-images", "2", "--threads", "1"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert (out / "best.pt").exists() and manifest["epochs_run"] == 1
    assert str(tmp_path / "coco") in json.dumps(manifest["data"]) and "cell-data-" not in json.dumps(manifest)


def test_cell_eval_reads_a_yolo_set_and_the_segmenter_refuses_one_without_masks(twin: Path, tmp_path: Path) -> None:
    from cell.cli import main

    export_dataset(twin, "yolo", tmp_path / "yolo")
    r = _cli("eval", "--data", str(tmp_path / "yolo" / "data.yaml"), "--png", str(tmp_path / "s.png"))
    assert r.returncode == 0, r.stderr
    assert "Device TPR" in r.stdout and "yolo, " in r.stderr
    shutil.rmtree(tmp_path / "yolo" / "masks")
    r = _cli("eval", "--data", str(tmp_path / "yolo"), "--png", str(tmp_path / "s.png"))
    assert r.returncode == 0, r.stderr
    assert "Device mask IoU:                           -" in r.stdout  # no masks: undefined, not 0
    assert main(["train", "segmenter", "--data", str(tmp_path / "yolo"), "--out", str(tmp_path / "seg")]) == 2
    assert not (tmp_path / "seg").exists()


def test_coco_entries_that_are_not_what_coco_says_are_refused_not_a_traceback(twin: Path, tmp_path: Path) -> None:
    root, ann = _broken_coco(twin, tmp_path, "")
    coco = json.loads(ann.read_text())
    del coco["categories"][0]["id"]
    ann.write_text(json.dumps(coco))
    with pytest.raises(FormatError, match="category None: cannot read it"):
        to_native(root, tmp_path / "back")
    ann.write_text("[]")
    with pytest.raises(FormatError, match="the file: cannot read it"):
        to_native(root, tmp_path / "back2")


def test_a_test_split_is_read_as_val_only_where_the_set_has_no_val(twin: Path, tmp_path: Path) -> None:
    train, val = read_split(twin)
    export_dataset(twin, "coco", tmp_path / "coco")
    ann = tmp_path / "coco" / "annotations"
    shutil.copyfile(ann / "val.json", ann / "test.json")
    to_native(tmp_path / "coco", tmp_path / "both")
    assert read_split(tmp_path / "both") == (train, val)  # the test file stays out
    (ann / "val.json").unlink()
    to_native(tmp_path / "coco", tmp_path / "test_only")
    assert read_split(tmp_path / "test_only") == (train, val)
    export_dataset(twin, "yolo", tmp_path / "yolo")
    yml = tmp_path / "yolo" / "data.yaml"
    yml.write_text(yml.read_text().replace("val: images/val", "test: images/val"))
    to_native(yml, tmp_path / "yolo_test")
    assert read_split(tmp_path / "yolo_test") == (train, val)
