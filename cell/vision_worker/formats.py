"""Labelled sets in a labelling tool's formats (COCO, YOLO), to and from a dataset directory.

A dataset directory is what ``cell dataset make`` writes and :mod:`cell.vision_worker.dataset` reads.
:func:`export_dataset` writes one as COCO or YOLO (decision 0020 gives the layouts); :func:`to_native`
reads a COCO or YOLO set — ours, or one a plant exported from its labelling tool — and writes it as a dataset
directory, which training and ``cell eval`` then read unchanged. :func:`data_format` tells the three apart by
their files. Malformed input raises :class:`FormatError`, whose message names the file and the entry.

Runtime-safe: json, numpy and OpenCV only (no training, no twin).
"""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from cell.io.links.jobs import BATTERY_CLASSES
from cell.vision_worker.dataset import read_split, read_window

DEVICE_CATEGORY = "device"  # the COCO category of the device masks (id len(BATTERY_CLASSES) + 1)
SPLITS = ("train", "val")
BOX_SLACK_PX = 0.5  # how far a box may reach past the image's edge (rounding of a tool's floats)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class FormatError(ValueError):
    """A labelled set that cannot be read: the message names the file and the entry."""


@dataclass
class _Device:
    device_id: int
    contains_battery: bool | None
    kind: str | None
    val_device: bool | None = None  # drawn to validation (None: not said; then: shown in a val window)


@dataclass
class _Window:
    split: str
    name: str
    image: Path
    boxes: list[tuple[int, float, float, float, float]] = field(default_factory=list)
    masks: list[tuple[int, NDArray[np.bool_]]] = field(default_factory=list)  # (device id, footprint)
    mask_file: Path | None = None  # a 16-bit device-id mask (mask value = device id + 1)


@dataclass(frozen=True)
class Imported:
    """What :func:`to_native` wrote."""

    fmt: str
    windows: int
    boxes: int
    devices: int
    has_masks: bool
    out: str


# ------------------------------------------------------------------------------------------------ detection


def data_format(path: str | Path) -> str:
    """"native" (a dataset directory: ``split.json``), "yolo" (a ``data.yaml``, or a directory holding one) or
    "coco" (an annotations JSON, or a directory with ``annotations/*.json`` or ``*.json`` beside images)."""
    p = Path(path)
    if p.is_file():
        if p.suffix in (".yaml", ".yml"):
            return "yolo"
        if p.suffix == ".json":
            return "coco"
        raise FormatError(f"{p}: neither a data.yaml nor a COCO annotations JSON")
    if not p.is_dir():
        raise FormatError(f"{p}: no such file or directory")
    if (p / "split.json").exists():
        return "native"
    if (p / "data.yaml").exists() or (p / "data.yml").exists():
        return "yolo"
    if _coco_files(p):
        return "coco"
    raise FormatError(f"{p}: not a dataset: no split.json (cell dataset make), data.yaml (YOLO) or "
                      "annotations JSON (COCO)")


def _coco_files(p: Path) -> list[Path]:
    ann = p / "annotations"
    return sorted(ann.glob("*.json")) if ann.is_dir() else sorted(
        f for f in p.glob("*.json") if f.name not in ("manifest.json", "devices.json", "split.json"))


def _split_of(stem: str, source: Path, default: str | None = None) -> str:
    s = stem.lower()
    if "train" in s:
        return "train"
    if "val" in s:
        return "val"
    if "test" in s:
        return "test"
    if default is not None:
        return default
    raise FormatError(f"{source}: which split? the name says neither train nor val (nor valid, test)")


# ---------------------------------------------------------------------------------------------------- export


def export_dataset(data: str | Path, fmt: str, out: str | Path) -> Path:
    """Write the dataset directory ``data`` as ``fmt`` ("coco" or "yolo") under ``out``; returns ``out``."""
    data, out = Path(data), Path(out)
    if data_format(data) != "native":
        raise FormatError(f"{data}: not a dataset directory (no split.json)")
    if fmt not in ("coco", "yolo"):
        raise FormatError(f"format {fmt!r}: coco or yolo")
    val_devices = set(json.loads((data / "split.json").read_text()).get("val_devices", []))
    devices = {int(d["mask_value"]): {**d, "val_device": int(d["device_id"]) in val_devices}
               for d in json.loads((data / "devices.json").read_text())} if (data / "devices.json").exists() else {}
    splits = dict(zip(SPLITS, read_split(data), strict=True))
    out.mkdir(parents=True, exist_ok=True)
    for split, names in splits.items():
        for sub in ("images", "labels", "masks", "raw") if fmt == "yolo" else ("images", "raw"):
            (out / sub / split).mkdir(parents=True, exist_ok=True)
        coco = _coco_head()
        for n, name in enumerate(names):
            shutil.copyfile(data / "images" / f"{name}.png", out / "images" / split / f"{name}.png")
            for ch in ("he", "te"):
                raw = data / "raw" / f"{name}_{ch}.png"
                if raw.exists():
                    shutil.copyfile(raw, out / "raw" / split / raw.name)
            image, boxes, mask = read_window(data, name)
            rows, cols = image.shape[:2]
            if fmt == "yolo":
                shutil.copyfile(data / "labels" / f"{name}.txt", out / "labels" / split / f"{name}.txt")
                shutil.copyfile(data / "masks" / f"{name}.png", out / "masks" / split / f"{name}.png")
                continue
            coco["images"].append({"id": n + 1, "file_name": f"{name}.png", "width": cols, "height": rows})
            for c, x0, y0, x1, y1 in boxes.tolist():
                coco["annotations"].append({
                    "id": len(coco["annotations"]) + 1, "image_id": n + 1, "category_id": int(c) + 1,
                    "bbox": [round(x0, 4), round(y0, 4), round(x1 - x0, 4), round(y1 - y0, 4)],
                    "area": round((x1 - x0) * (y1 - y0), 4), "iscrowd": 0, "segmentation": []})
            for value in (int(v) for v in np.unique(mask) if v):
                on = mask == value
                ys, xs = np.nonzero(on)
                x0, y0 = int(xs.min()), int(ys.min())
                d = devices.get(value, {})
                coco["annotations"].append({
                    "id": len(coco["annotations"]) + 1, "image_id": n + 1,
                    "category_id": len(BATTERY_CLASSES) + 1,
                    "bbox": [x0, y0, int(xs.max()) + 1 - x0, int(ys.max()) + 1 - y0], "area": int(on.sum()),
                    "iscrowd": 0, "segmentation": rle_encode(on),
                    "attributes": {"device_id": int(d.get("device_id", value - 1)), "kind": d.get("kind"),
                                   "contains_battery": d.get("contains_battery"),
                                   "val_device": d.get("val_device")}})
        if fmt == "coco":
            (out / "annotations").mkdir(exist_ok=True)
            (out / "annotations" / f"{split}.json").write_text(json.dumps(coco))
    if fmt == "yolo":
        names_yaml = "".join(f"  {k}: {c}\n" for k, c in enumerate(BATTERY_CLASSES))
        (out / "data.yaml").write_text(
            "# YOLO detection set written by `cell dataset export` (decision 0020). No `path:`: the paths are\n"
            "# relative to this file's directory. masks/ and devices.json are cell's own (device masks).\n"
            f"train: images/train\nval: images/val\nnc: {len(BATTERY_CLASSES)}\nnames:\n{names_yaml}")
        (out / "devices.json").write_text(json.dumps(list(devices.values())))
    return out


def _coco_head() -> dict[str, Any]:
    cats = [{"id": k + 1, "name": c, "supercategory": "battery"} for k, c in enumerate(BATTERY_CLASSES)]
    cats.append({"id": len(BATTERY_CLASSES) + 1, "name": DEVICE_CATEGORY, "supercategory": "device"})
    return {"info": {"description": "cell dataset export (decision 0020)"}, "images": [], "annotations": [],
            "categories": cats}


def rle_encode(mask: NDArray[np.bool_]) -> dict[str, Any]:
    """COCO's uncompressed RLE of a binary mask: column-major runs, starting with a run of zeros."""
    flat = np.asarray(mask, np.uint8).ravel(order="F")
    change = np.flatnonzero(np.diff(flat)) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    counts = np.diff(bounds).tolist()
    if flat.size and flat[0]:
        counts = [0, *counts]
    return {"size": [int(mask.shape[0]), int(mask.shape[1])], "counts": counts}


def rle_decode(rle: dict[str, Any]) -> NDArray[np.bool_]:
    """A binary mask from COCO RLE: uncompressed (a list of counts) or compressed (COCO's string)."""
    h, w = (int(v) for v in rle["size"])
    counts = rle["counts"]
    if isinstance(counts, str):
        counts = _rle_string_counts(counts)
    flat = np.zeros(h * w, np.bool_)
    pos, value = 0, False
    for c in counts:
        if value:
            flat[pos:pos + int(c)] = True
        pos += int(c)
        value = not value
    if pos != h * w:
        raise ValueError(f"RLE counts sum to {pos}, not {h} × {w}")
    return flat.reshape((h, w), order="F")


def _rle_string_counts(s: str) -> list[int]:
    """COCO's compressed RLE string (pycocotools' rleFrString): 5 bits a character, deltas after the third."""
    counts: list[int] = []
    p = 0
    while p < len(s):
        x, k, more = 0, 0, True
        while more:
            c = ord(s[p]) - 48
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p += 1
            k += 1
            if not more and (c & 0x10):
                x |= -1 << (5 * k)
        if len(counts) > 2:
            x += counts[-2]
        counts.append(x)
    return counts


# ---------------------------------------------------------------------------------------------------- import


def to_native(src: str | Path, out: str | Path) -> Imported:
    """Read the COCO or YOLO set ``src`` and write it under ``out`` as a dataset directory."""
    fmt = data_format(src)
    if fmt == "native":
        raise FormatError(f"{src}: already a dataset directory")
    windows, devices = _read_coco(Path(src)) if fmt == "coco" else _read_yolo(Path(src))
    if not windows:
        raise FormatError(f"{src}: no images")
    return _write_native(fmt, windows, devices, Path(out))


def _read_image(w: _Window, source: Path, entry: str) -> NDArray[np.uint8]:
    if not w.image.exists():
        raise FormatError(f"{source}: {entry}: image {w.image} does not exist")
    img = cv2.imread(str(w.image), cv2.IMREAD_COLOR)
    if img is None:
        raise FormatError(f"{source}: {entry}: image {w.image} cannot be read")
    return np.ascontiguousarray(img)


def _check_box(box: tuple[float, float, float, float], cols: int, rows: int, source: Path, entry: str) -> None:
    x0, y0, x1, y1 = box
    s = BOX_SLACK_PX
    if not (x1 > x0 and y1 > y0):
        raise FormatError(f"{source}: {entry}: box {x0:g}, {y0:g} .. {x1:g}, {y1:g} is empty")
    if x0 < -s or y0 < -s or x1 > cols + s or y1 > rows + s:
        raise FormatError(f"{source}: {entry}: box {x0:g}, {y0:g} .. {x1:g}, {y1:g} lies outside the image "
                          f"({cols} × {rows} px)")


def _find_image(file_name: str, ann: Path, split: str) -> Path:
    root = ann.parent.parent if ann.parent.name == "annotations" else ann.parent
    candidates = [ann.parent / file_name, root / file_name, root / "images" / split / file_name,
                  root / "images" / file_name, root / split / file_name]
    return next((c for c in candidates if c.exists()), candidates[1])


def _read_coco(src: Path) -> tuple[list[_Window], dict[int, _Device]]:
    files = [src] if src.is_file() else _coco_files(src)
    windows: list[_Window] = []
    devices: dict[int, _Device] = {}
    next_device = 0
    splits = [_split_of(f.stem, f, default="train" if src.is_file() else None) for f in files]
    for ann, split in zip(files, splits, strict=True):
        if split == "test":  # a test split is read as val where the set has none; else it stays out (blind)
            if "val" in splits:
                continue
            split = "val"
        try:
            coco = json.loads(ann.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise FormatError(f"{ann}: not a COCO JSON: {exc}") from exc
        entry = "the file"
        try:
            for key in ("images", "annotations", "categories"):
                if not isinstance(coco.get(key), list):
                    raise FormatError(f"{ann}: no {key!r} list")
            classes: dict[int, int] = {}  # category id → class index, or -1 for the device category
            for cat in coco["categories"]:
                entry = _entry("category", cat)
                name = str(cat.get("name", "")).strip().lower()
                if name == DEVICE_CATEGORY:
                    classes[int(cat["id"])] = -1
                elif name in BATTERY_CLASSES:
                    classes[int(cat["id"])] = BATTERY_CLASSES.index(name)
                else:
                    raise FormatError(f"{ann}: category {cat.get('id')} {cat.get('name')!r} is neither a battery class "
                                      f"({', '.join(BATTERY_CLASSES)}) nor {DEVICE_CATEGORY!r}")
            by_id: dict[int, tuple[_Window, int, int]] = {}
            for im in coco["images"]:
                entry = _entry("image", im)
                if "file_name" not in im or "id" not in im:
                    raise FormatError(f"{ann}: {entry}: no 'id' or 'file_name'")
                w = _Window(split, Path(str(im["file_name"])).stem, _find_image(str(im["file_name"]), ann, split))
                img = _read_image(w, ann, f"{entry} ({im['file_name']})")
                rows, cols = img.shape[:2]
                if (im.get("width", cols), im.get("height", rows)) != (cols, rows):
                    raise FormatError(f"{ann}: {entry}: says {im.get('width')} × {im.get('height')} px, the file is "
                                      f"{cols} × {rows}")
                by_id[int(im["id"])] = (w, cols, rows)
                windows.append(w)
            for a in coco["annotations"]:
                entry = _entry("annotation", a)
                cid = a.get("category_id")
                if cid not in classes:
                    raise FormatError(f"{ann}: {entry}: category_id {cid} is not in its categories "
                                      f"({', '.join(str(k) for k in sorted(classes))})")
                if a.get("image_id") not in by_id:
                    raise FormatError(f"{ann}: {entry}: image_id {a.get('image_id')} is not in its images")
                w, cols, rows = by_id[a["image_id"]]
                try:
                    bx, by, bw, bh = (float(v) for v in a["bbox"])
                except (KeyError, TypeError, ValueError) as exc:
                    raise FormatError(f"{ann}: {entry}: bbox is not [x, y, w, h]") from exc
                _check_box((bx, by, bx + bw, by + bh), cols, rows, ann, entry)
                if classes[cid] >= 0:
                    w.boxes.append((classes[cid], max(0.0, bx), max(0.0, by), min(float(cols), bx + bw),
                                    min(float(rows), by + bh)))
                    continue
                on = _coco_mask(a.get("segmentation"), rows, cols, ann, entry)
                attrs = a.get("attributes") or {}
                if attrs.get("device_id") is None:
                    next_device += 1
                    dev_id = -next_device  # one device per unlabelled annotation, numbered below
                else:
                    dev_id = int(attrs["device_id"])
                    if not 0 <= dev_id < 65535:
                        raise FormatError(f"{ann}: {entry}: device_id {dev_id} is not in 0 .. 65534 (16-bit masks)")
                has = attrs.get("contains_battery")
                if dev_id not in devices:
                    val = attrs.get("val_device")
                    devices[dev_id] = _Device(dev_id, None if has is None else bool(has), attrs.get("kind"),
                                              None if val is None else bool(val))
                w.masks.append((dev_id, on))
        except FormatError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise FormatError(f"{ann}: {entry}: cannot read it ({type(exc).__name__}: {exc})") from exc
    if next_device:
        first = max((d for d in devices if d >= 0), default=-1) + 1
        if first + next_device > 65535:
            raise FormatError(f"{src}: more than 65535 devices (16-bit masks)")
        for w in windows:
            w.masks = [(first - 1 - d if d < 0 else d, on) for d, on in w.masks]
        devices = {first - 1 - k if k < 0 else k: _Device(first - 1 - k if k < 0 else k, d.contains_battery,
                                                         d.kind, d.val_device) for k, d in devices.items()}
    return windows, devices


def _entry(what: str, obj: Any) -> str:
    """How a message names a COCO entry: by its id."""
    return f"{what} {obj.get('id')}" if isinstance(obj, dict) else f"{what} {str(obj)[:40]!r}"


def _coco_mask(seg: Any, rows: int, cols: int, ann: Path, entry: str) -> NDArray[np.bool_]:
    if isinstance(seg, dict):
        try:
            on = rle_decode(seg)
        except (KeyError, TypeError, ValueError) as exc:
            raise FormatError(f"{ann}: {entry}: segmentation is not COCO RLE: {exc}") from exc
        if on.shape != (rows, cols):
            raise FormatError(f"{ann}: {entry}: RLE size {list(on.shape)} is not the image's [{rows}, {cols}]")
        return on
    if isinstance(seg, list) and seg:
        m = np.zeros((rows, cols), np.uint8)
        try:
            polys = [np.round(np.asarray(p, np.float64).reshape(-1, 2)).astype(np.int32) for p in seg]
        except (TypeError, ValueError) as exc:
            raise FormatError(f"{ann}: {entry}: segmentation is not a list of polygons") from exc
        cv2.fillPoly(m, polys, 1)
        return m.astype(np.bool_)
    raise FormatError(f"{ann}: {entry}: a {DEVICE_CATEGORY!r} annotation without a segmentation")


def _yaml_subset(text: str, source: Path) -> dict[str, Any]:
    """The subset of YAML that YOLO's data.yaml uses: ``key: scalar``, ``key: [a, b]``, and a block of
    ``- a`` or ``0: a`` under ``names:``."""
    out: dict[str, Any] = {}
    key: str | None = None
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.split(" #")[0].rstrip() if not raw.lstrip().startswith("#") else ""
        if not line.strip():
            continue
        if line[0] in " \t-" and key is not None:
            item = line.strip()
            if item.startswith("- "):
                out.setdefault(key, []).append(_scalar(item[2:]))
            elif ":" in item:
                k, v = item.split(":", 1)
                out.setdefault(key, {})[_scalar(k)] = _scalar(v)
            else:
                raise FormatError(f"{source}: line {n}: cannot read {raw.strip()!r}")
            continue
        if ":" not in line:
            raise FormatError(f"{source}: line {n}: cannot read {raw.strip()!r}")
        k, v = line.split(":", 1)
        key, v = k.strip(), v.strip()
        if v.startswith("[") and v.endswith("]"):
            out[key] = [_scalar(x) for x in v[1:-1].split(",") if x.strip()]
        elif v:
            out[key] = _scalar(v)
    return out


def _scalar(v: str) -> Any:
    v = v.strip().strip("'\"")
    return int(v) if re.fullmatch(r"-?\d+", v) else v


def _read_yolo(src: Path) -> tuple[list[_Window], dict[int, _Device]]:
    yml = src if src.is_file() else next(p for p in (src / "data.yaml", src / "data.yml") if p.exists())
    spec = _yaml_subset(yml.read_text(), yml)
    names = spec.get("names")
    if isinstance(names, dict):
        names = [names[k] for k in sorted(names)] if sorted(names) == list(range(len(names))) else None
    if not isinstance(names, list) or not names:
        raise FormatError(f"{yml}: no 'names' list (0: name, 1: name, ...)")
    classes: list[int] = []
    for k, name in enumerate(names):
        if str(name).lower() not in BATTERY_CLASSES:
            raise FormatError(f"{yml}: names[{k}] {name!r} is not a battery class ({', '.join(BATTERY_CLASSES)})")
        classes.append(BATTERY_CLASSES.index(str(name).lower()))
    base = yml.parent / str(spec.get("path", "."))
    windows: list[_Window] = []
    for split in SPLITS:
        key = "test" if split == "val" and "val" not in spec else split  # test as val where there is no val
        if key not in spec:
            continue
        d = base / str(spec[key])
        if not d.is_dir():
            raise FormatError(f"{yml}: {split}: {d} is not a directory")
        label_dir = _labels_dir(d)
        images = {p.stem: p for p in sorted(d.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES}
        for lab in sorted(label_dir.glob("*.txt")) if label_dir.is_dir() else []:
            if lab.stem not in images:
                raise FormatError(f"{lab}: no image {lab.stem}.* in {d}")
        for stem, path in images.items():
            w = _Window(split, stem, path)
            img = _read_image(w, yml, f"{split} image {stem}")
            rows, cols = img.shape[:2]
            lab = label_dir / f"{stem}.txt"
            for n, line in enumerate(lab.read_text().splitlines() if lab.exists() else [], 1):
                if not line.strip():
                    continue
                vals = line.split()
                if len(vals) != 5:
                    raise FormatError(f"{lab}: line {n}: {len(vals)} values, not class cx cy w h"
                                      + (" (polygon labels are not read)" if len(vals) > 5 else ""))
                try:
                    c, cx, cy, bw, bh = int(vals[0]), *(float(v) for v in vals[1:])
                except ValueError as exc:
                    raise FormatError(f"{lab}: line {n}: not numbers: {line.strip()!r}") from exc
                if not 0 <= c < len(classes):
                    raise FormatError(f"{lab}: line {n}: class {c} is out of range (names has {len(classes)})")
                box = ((cx - bw / 2) * cols, (cy - bh / 2) * rows, (cx + bw / 2) * cols, (cy + bh / 2) * rows)
                _check_box(box, cols, rows, lab, f"line {n}")
                w.boxes.append((classes[c], max(0.0, box[0]), max(0.0, box[1]), min(float(cols), box[2]),
                                min(float(rows), box[3])))
            mask = base / "masks" / split / f"{stem}.png"
            w.mask_file = mask if mask.exists() else None
            windows.append(w)
    devices: dict[int, _Device] = {}
    listed = base / "devices.json"
    if listed.exists():
        try:
            for d in json.loads(listed.read_text()):
                devices[int(d["device_id"])] = _Device(int(d["device_id"]), d.get("contains_battery"),
                                                       d.get("kind"), d.get("val_device"))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError) as exc:
            raise FormatError(f"{listed}: not a list of devices ({type(exc).__name__}: {exc})") from exc
    return windows, devices


def _labels_dir(images: Path) -> Path:
    """YOLO's rule: the last ``images`` in the path becomes ``labels``."""
    parts = list(images.parts)
    for i in range(len(parts) - 1, -1, -1):
        if parts[i] == "images":
            parts[i] = "labels"
            return Path(*parts)
    return images


def _write_native(fmt: str, windows: list[_Window], devices: dict[int, _Device], out: Path) -> Imported:
    for sub in ("images", "masks", "labels"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    split: dict[str, list[str]] = {"train": [], "val": []}
    used: set[str] = set()
    on_battery: set[int] = set()
    shown: dict[str, set[int]] = {}
    n_boxes, has_masks = 0, False
    for w in windows:
        name = w.name if w.name not in used else f"{w.split}_{w.name}"
        k = 1
        while name in used:
            name, k = f"{w.split}_{w.name}_{k}", k + 1
        used.add(name)
        img = _read_image(w, w.image, "image")
        cv2.imwrite(str(out / "images" / f"{name}.png"), img)
        rows, cols = img.shape[:2]
        if w.mask_file is not None:
            read = cv2.imread(str(w.mask_file), cv2.IMREAD_UNCHANGED)
            if read is None or read.ndim != 2:
                raise FormatError(f"{w.mask_file}: not a one-channel device-id mask")
            mask = np.asarray(read, np.uint16)
            if mask.shape != (rows, cols):
                raise FormatError(f"{w.mask_file}: {mask.shape[1]} × {mask.shape[0]} px, the image is "
                                  f"{cols} × {rows}")
        else:
            mask = np.zeros((rows, cols), np.uint16)
            for dev_id, on in w.masks:
                mask[on] = dev_id + 1
        has_masks = has_masks or bool(mask.any())
        cv2.imwrite(str(out / "masks" / f"{name}.png"), mask)
        with (out / "labels" / f"{name}.txt").open("w") as fh:
            for c, x0, y0, x1, y1 in w.boxes:
                fh.write(f"{c} {(x0 + x1) / 2 / cols:.6f} {(y0 + y1) / 2 / rows:.6f} "
                         f"{(x1 - x0) / cols:.6f} {(y1 - y0) / rows:.6f}\n")
                r, col = min(rows - 1, int((y0 + y1) / 2)), min(cols - 1, int((x0 + x1) / 2))
                if mask[r, col]:
                    on_battery.add(int(mask[r, col]) - 1)
        n_boxes += len(w.boxes)
        split[w.split].append(name)
        shown[name] = {int(v) - 1 for v in np.unique(mask) if v}
    for dev_id in sorted({d for s in shown.values() for d in s} - set(devices)):
        devices[dev_id] = _Device(dev_id, None, None)
    listed = [{"device_id": d.device_id, "mask_value": d.device_id + 1, "kind": d.kind,
               "contains_battery": d.device_id in on_battery if d.contains_battery is None else d.contains_battery}
              for d in devices.values()]
    (out / "devices.json").write_text(json.dumps(listed))
    val_devices = sorted({d for name in split["val"] for d in shown[name]
                          if devices[d].val_device or devices[d].val_device is None})
    (out / "split.json").write_text(json.dumps({**split, "val_devices": val_devices}))
    (out / "manifest.json").write_text(json.dumps({"imported_from": fmt, "windows": len(windows)}))
    return Imported(fmt, len(windows), n_boxes, len(devices), has_masks, str(out))
