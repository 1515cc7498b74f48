"""Datasets from the X-ray twin: windows as the models will see them, with their ground truth.

Part of the CLI layer (like ``cell/run/lockstep.py``): it joins the twin (``cell/sim``) with the vision worker's
acquisition, which runtime code must not do (DESIGN.md §2).

``cell dataset make --devices N --seed S --out DIR`` renders a random belt of N devices with the binned
line stream, calibrates the twin's detector (dark: the source off; flat: an empty belt), runs the
acquisition, and writes for every window:

* ``raw/NNNNN_he.png``, ``raw/NNNNN_te.png``: the 16-bit counts (16-bit PNG, lossless; ``--no-raw`` leaves
  them out: nothing in training or evaluation reads them, and they are most of the time spent writing and
  about three quarters of the bytes);
* ``images/NNNNN.png``: the 8-bit composite as a 3-channel PNG (R = HE, G = TE, B = dual-energy ratio),
  which every image tool and training library reads;
* ``masks/NNNNN.png``: 16-bit device-id mask (0 = belt);
* ``labels/NNNNN.txt``: YOLO labels, ``class cx cy w h`` normalised to the window, one per battery whose
  box lies at least half inside the window (clipped to it);
* ``coco.json``: the same boxes as COCO (categories cylindrical, pouch, button, other);
* ``split.json``: the device-disjoint split: devices are drawn to train or validation by seed; a window
  showing any validation device is a validation window, so no training window shows one (as the paper
  does); ``devices.json``: every device's kind and whether it holds a battery (mask value = id + 1);
  ``manifest.json`` with the figures of the run; ``contact_sheet.png`` to look at.

``--variety`` draws the harder belt (:meth:`cell.sim.xray.devices.Variety.harder`: further families, layout
variants, emptied battery devices, devices upside down, loose cells), recorded in the manifest.

``cell dataset export --data DIR --format coco|yolo --out OUT`` writes such a directory for a labelling tool
(:mod:`cell.vision_worker.formats`, decision 0020).
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from cell.config.schema import CellConfig
from cell.io.links.jobs import BATTERY_CLASSES
from cell.run.wedge import calibrate_twin
from cell.vision_worker.acquisition import Acquisition, Window, acquisition_for
from cell.vision_worker.blind import ReservedSeedError, refuse_reserved
from cell.vision_worker.progress import stderr_progress

if TYPE_CHECKING:
    from cell.sim.xray.devices import Variety


@dataclass(frozen=True)
class DatasetSummary:
    """What a run wrote."""

    windows: int
    devices: int
    battery_devices: int
    batteries_labelled: int
    train_windows: int
    val_windows: int
    out: str


SCANNER_RANGES: dict[str, tuple[float, float]] = {
    "tube_voltage_kv": (130.0, 190.0),       # the paper's 160 kV ± 30
    "he_threshold_kev": (50.0, 70.0),        # 60 keV ± 10
    "te_threshold_kev": (8.0, 14.0),
    "open_beam_counts_te": (1000.0, 3000.0),  # the flux: half to one and a half times today's
    "gain_drift_per_h": (0.0, 0.02),
    "threshold_drift_kev_per_h": (0.0, 0.5),
    "flat_field_age_h": (0.0, 4.0),
    "blur_mm": (0.0, 0.4),
    "charge_cloud_um": (0.0, 10.0),
    "dead_time_ns": (0.0, 20.0),
    "source_height_mm": (700.0, 1200.0),
    "beam_centre_mm": (300.0, 500.0),
}
"""The ranges :func:`random_scanner` draws a training scanner's detector settings from (uniform)."""

BELT_RANGES: dict[str, tuple[float, float]] = {"dirt_per_m2": (0.0, 200.0), "scratches_per_m2": (0.0, 20.0)}
"""The ranges :func:`random_scanner` draws a training belt's wear from (uniform)."""

FAN_BEAM_SHARE = 0.8
"""Share of the training scanners with a fan beam (the rest: vertical rays)."""


def random_scanner(cfg: CellConfig, rng: np.random.Generator) -> CellConfig:
    """``cfg`` with a scanner and belt drawn for training for transfer (decision 0025): every setting of
    :data:`SCANNER_RANGES` and :data:`BELT_RANGES` uniform in its range, a fan beam with probability
    :data:`FAN_BEAM_SHARE`. The source stays below the detector (``source_detector_mm`` is raised above
    the source where it has to be)."""
    from dataclasses import replace

    det: dict[str, Any] = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in SCANNER_RANGES.items()}
    belt: dict[str, Any] = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in BELT_RANGES.items()}
    fan = bool(rng.random() < FAN_BEAM_SHARE)
    detector = replace(cfg.detector, **det, fan_beam=fan,
                       source_detector_mm=max(cfg.detector.source_detector_mm, det["source_height_mm"] + 50.0))
    return replace(cfg, detector=detector, belt=replace(cfg.belt, **belt))


def window_labels(window: Window, truth: Any, pitch_mm: float, width_px: int,
                  ) -> list[tuple[int, float, float, float, float, int]]:
    """(class, x0, y0, x1, y1 in window pixels, device id) of the batteries at least half inside."""
    s0 = window.first_row * pitch_mm
    rows = window.t_he.shape[0]
    out = []
    for dev in truth:
        for b in dev.batteries:
            bs0, by0, bs1, by1 = b.image_box_mm
            x0, x1 = by0 / pitch_mm, by1 / pitch_mm
            y0, y1 = (bs0 - s0) / pitch_mm, (bs1 - s0) / pitch_mm
            area = max(0.0, x1 - x0) * max(0.0, y1 - y0)
            cx0, cx1 = max(0.0, x0), min(float(width_px), x1)
            cy0, cy1 = max(0.0, y0), min(float(rows), y1)
            inside = max(0.0, cx1 - cx0) * max(0.0, cy1 - cy0)
            if area > 0 and inside >= 0.5 * area:
                out.append((BATTERY_CLASSES.index(b.cls), cx0, cy0, cx1, cy1, dev.device_id))
    return out


def make_dataset(cfg: CellConfig, n_devices: int, seed: int, out: str | Path, *, val_fraction: float = 0.2,
                 kinds: Sequence[str] | None = None,
                 progress: Callable[[int, int, str], None] | None = stderr_progress,
                 blind: bool = False, touching: float = 0.0, overlap: float = 0.0,
                 variety: Variety | None = None,
                 workers: int | None = None, raw: bool = True) -> DatasetSummary:
    """Render, acquire and write a dataset (see the module docstring). ``kinds`` restricts the device kinds
    drawn (:func:`cell.sim.xray.devices.random_kind`: still about 70 % battery devices when ``kinds`` holds
    both sorts); None draws from the default kinds, as before, and the manifest then has no ``kinds`` entry.
    ``touching`` is the share of devices laid against the previous one, ``overlap`` the share laid partly on
    top of it (:class:`Layout`; a ValueError when they are no shares summing to at most 1). ``variety`` makes
    the belt harder (:class:`cell.sim.xray.devices.Variety`: new kinds, layout variants, emptied devices,
    devices upside down, loose cells), recorded in the manifest's ``variety``; None draws today's belt and
    writes no such entry. The manifest records the twin's detector and belt configuration (its physical
    effects). ``workers`` processes render the lines (None: one per CPU; the counts are the same however
    many render them). ``raw`` False writes no ``raw/`` counts (the manifest's ``raw`` says so).

    A seed reserved for the blind evaluation (:mod:`cell.vision_worker.blind`, decision 0019) raises
    :class:`~cell.vision_worker.blind.ReservedSeedError` before anything is written, unless ``blind`` (only
    ``cell eval --blind`` passes it)."""
    from cell.config.loader import to_mapping
    from cell.sim.xray.scene import Layout, random_scene
    from cell.sim.xray.stream import make_stream

    if not blind:
        refuse_reserved(seed, "a development dataset")
    layout = Layout(touching_probability=touching, overlap_probability=overlap)  # its ValueError before any file
    scene = random_scene(seed, n_devices, layout, kinds=kinds, variety=variety)
    out = Path(out)
    for sub in ("raw", "images", "masks", "labels") if raw else ("images", "masks", "labels"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    stream = make_stream(scene, cfg, seed, binned=True)
    pitch = stream.pitch_mm
    n_lines = int(np.ceil((scene.end_mm + 200.0) / pitch))
    cal = calibrate_twin(cfg, seed)
    acq = acquisition_for(cfg, cal, binning=1)
    truth = scene.truth(stream.fan)
    rng = np.random.default_rng([seed, 99])
    val_devices = {d.device_id for d in truth if rng.random() < val_fraction}
    coco: dict[str, Any] = {"images": [], "annotations": [],
                            "categories": [{"id": k, "name": c} for k, c in enumerate(BATTERY_CLASSES)]}
    split: dict[str, list[str]] = {"train": [], "val": []}
    block = 512
    sheet: list[Window] = []  # the first windows, for the contact sheet
    raw_rows: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    width = stream.n_pixels
    written = labelled = 0

    def write(w: Window) -> None:
        """Window number ``written``, its mask, labels and raw counts, to disk as soon as it is made: a long
        belt's windows are never all held at once (a 400-device belt's were 11 GB)."""
        nonlocal written, labelled
        n, name = written, f"{written:05d}"
        rows = range(w.first_row, w.first_row + w.t_he.shape[0])
        if raw:
            cv2.imwrite(str(out / "raw" / f"{name}_he.png"), np.stack([raw_rows[r][0] for r in rows]))
            cv2.imwrite(str(out / "raw" / f"{name}_te.png"), np.stack([raw_rows[r][1] for r in rows]))
            for r in [r for r in raw_rows if r < w.first_row]:  # windows come in order: no later one starts before
                del raw_rows[r]
        bgr = np.ascontiguousarray(w.image[..., ::-1])  # OpenCV writes BGR: R = HE, G = TE, B = ratio
        cv2.imwrite(str(out / "images" / f"{name}.png"), bgr)
        masks = scene.masks(w.first_row, w.t_he.shape[0], pitch, width, stream.fan)
        mask = np.zeros(w.t_he.shape, dtype=np.uint16)
        for dev_id, m in masks.items():
            mask[m] = dev_id + 1
        cv2.imwrite(str(out / "masks" / f"{name}.png"), mask)
        labels = window_labels(w, truth, pitch, width)
        rows_n = w.t_he.shape[0]
        with (out / "labels" / f"{name}.txt").open("w") as fh:
            for cls, x0, y0, x1, y1, _dev in labels:
                fh.write(f"{cls} {(x0 + x1) / 2 / width:.6f} {(y0 + y1) / 2 / rows_n:.6f} "
                         f"{(x1 - x0) / width:.6f} {(y1 - y0) / rows_n:.6f}\n")
        labelled += len(labels)
        coco["images"].append({"id": n, "file_name": f"images/{name}.png", "width": width, "height": rows_n})
        for cls, x0, y0, x1, y1, dev in labels:
            coco["annotations"].append({"id": len(coco["annotations"]) + 1, "image_id": n, "category_id": cls,
                                        "bbox": [x0, y0, x1 - x0, y1 - y0], "area": (x1 - x0) * (y1 - y0),
                                        "iscrowd": 0, "device_id": dev})
        shown = {int(d) - 1 for d in np.unique(mask) if d}
        split["val" if shown & val_devices else "train"].append(name)
        if len(sheet) < 12:
            sheet.append(w)
        written += 1

    n_workers = workers if workers is not None else (os.cpu_count() or 1)
    if n_workers > 1:  # every core renders its share of the blocks at once (the same counts: stream docstring)
        if progress:
            progress(0, n_lines, f"rendering on {n_workers} processes")
        stream.prerender(n_lines, n_workers)
    for first in range(0, n_lines, block):
        te, he = stream.render(first, min(block, n_lines - first))
        for k in range(len(te)):
            i = first + k
            if raw:
                raw_rows[i] = (he[k], te[k])
            for w in acq.push(he[k], te[k], i, stream.encoder_count_of(i), 0):
                write(w)
        if progress:
            progress(min(n_lines, first + block), n_lines, f"rendering and writing ({written} windows)")
    (out / "coco.json").write_text(json.dumps(coco))
    (out / "devices.json").write_text(json.dumps([{"device_id": d.device_id, "mask_value": d.device_id + 1,
                                                   "kind": d.kind, "contains_battery": d.contains_battery}
                                                  for d in truth]))
    (out / "split.json").write_text(json.dumps({**split, "val_devices": sorted(val_devices)}))
    summary = DatasetSummary(written, len(truth), sum(d.contains_battery for d in truth), labelled,
                             len(split["train"]), len(split["val"]), str(out))
    extra: dict[str, Any] = {} if kinds is None else {"kinds": list(kinds)}
    if touching:
        extra["touching"] = touching
    if overlap:
        extra["overlap"] = overlap
    if variety is not None:
        extra["variety"] = asdict(variety)
    (out / "manifest.json").write_text(json.dumps({"seed": seed, "devices": n_devices, **extra, **summary.__dict__,
                                                   "raw": raw,
                                                   "acquisition": acq.stats.__dict__,
                                                   "twin": {"detector": to_mapping(cfg.detector),
                                                            "belt": to_mapping(cfg.belt)}}))
    contact_sheet(out, sheet, truth, pitch, width)
    return summary


def _draw_boxes(img: np.ndarray, boxes: list[tuple[int, float, float, float, float, int]]) -> np.ndarray:
    colours = ((255, 80, 80), (80, 255, 80), (80, 160, 255), (255, 220, 60))
    out = img.copy()
    for cls, x0, y0, x1, y1, _ in boxes:
        cv2.rectangle(out, (round(x0), round(y0)), (round(x1), round(y1)), colours[cls], 3)
        cv2.putText(out, BATTERY_CLASSES[cls], (round(x0), max(12, round(y0) - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.8,
                    colours[cls], 2)
    return out


def contact_sheet(out: Path, windows: list[Window], truth: Any, pitch_mm: float, width: int) -> Path:
    """A PNG of the first windows' HE channel with the battery boxes drawn in."""
    tiles = []
    for w in windows:
        he = cv2.cvtColor(w.image[..., 0], cv2.COLOR_GRAY2RGB)
        tiles.append(cv2.resize(_draw_boxes(he, window_labels(w, truth, pitch_mm, width)), (500, 219)))
    if not tiles:
        tiles = [np.zeros((219, 500, 3), dtype=np.uint8)]
    while len(tiles) % 3:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i:i + 3]) for i in range(0, len(tiles), 3)]
    path = out / "contact_sheet.png"
    cv2.imwrite(str(path), np.vstack(rows)[..., ::-1])
    return path


def make_command(cfg: CellConfig, devices: int, seed: int, out: str, kinds: Sequence[str] | None = None,
                 touching: float = 0.0, overlap: float = 0.0, random_scanner_draw: bool = False,
                 variety: bool = False,
                 workers: int | None = None, empty_share: float | None = None, raw: bool = True) -> int:
    """`cell dataset make`: :func:`make_dataset` (``variety``: with everything of
    :meth:`cell.sim.xray.devices.Variety.harder` on, ``empty_share`` replacing its share of emptied battery
    devices among the battery-free draws: hard negatives), and one line of its figures; 2 for a reserved
    seed, a touching, overlap or empty share outside 0 … 1 (or touching and overlap summing to more than 1),
    or an empty share without ``variety`` (said on stderr).
    ``random_scanner_draw``: the scanner and belt drawn by :func:`random_scanner` from ``default_rng([seed,
    7])`` (the manifest's ``twin`` says which)."""
    from dataclasses import replace

    from cell.sim.xray.devices import Variety

    try:
        if empty_share is not None and not variety:
            raise ValueError("--empty-share needs --variety (it changes the harder belt's share)")
        if random_scanner_draw:
            cfg = random_scanner(cfg, np.random.default_rng([seed, 7]))
        harder = Variety.harder() if empty_share is None else replace(Variety.harder(), empty_share=empty_share)
        s = make_dataset(cfg, devices, seed, out, kinds=kinds, touching=touching, overlap=overlap,
                         variety=harder if variety else None, workers=workers, raw=raw)
    except (ReservedSeedError, ValueError) as exc:
        print(f"cell dataset make: {exc}", file=sys.stderr)
        return 2
    print(f"{s.windows} windows of {s.devices} devices ({s.battery_devices} with batteries, "
          f"{s.batteries_labelled} battery boxes); train {s.train_windows}, val {s.val_windows} -> {s.out}")
    return 0


def export_command(data: str, fmt: str, out: str) -> int:
    """`cell dataset export`: :func:`cell.vision_worker.formats.export_dataset`, and the path it wrote; 2 when
    ``data`` is not a dataset directory (said on stderr)."""
    from cell.vision_worker.formats import FormatError, export_dataset

    try:
        print(f"{fmt} -> {export_dataset(data, fmt, out)}")
    except FormatError as exc:
        print(exc, file=sys.stderr)
        return 2
    return 0


def kinds_command(cfg: CellConfig, out: str, seed: int) -> int:
    """`cell dataset kinds`: :func:`kind_sheet`, and the path it wrote."""
    print(kind_sheet(cfg, out, seed))
    return 0


def kind_sheet(cfg: CellConfig, out: str | Path, seed: int = 7) -> Path:
    """One device of every kind through the twin and the acquisition: HE and TE side by side, labelled."""
    from cell.sim.xray.devices import KINDS, generate_device
    from cell.sim.xray.scene import device_scene
    from cell.sim.xray.stream import make_stream
    from cell.vision_worker.acquisition import to_8bit

    rng = np.random.default_rng(seed)
    placements = []
    s = 250.0
    for kind in KINDS:
        dev = generate_device(kind, rng)
        placements.append((dev, (s, cfg.belt.width_mm / 2), 0.0))
        s += 450.0
    scene = device_scene(placements, cfg.belt.width_mm)
    stream = make_stream(scene, cfg, seed, binned=True)
    pitch = stream.pitch_mm
    cal = calibrate_twin(cfg, seed)
    n_lines = int(np.ceil((s + 200.0) / pitch))
    te, he = stream.render(0, n_lines)
    acq = Acquisition(cal, binning=1, window_rows=2)
    t = [acq._normalise(he[k], te[k]) for k in range(n_lines)]
    t_he = np.stack([a for a, _ in t])
    t_te = np.stack([b for _, b in t])
    tiles = []
    for (_dev, (cs, _cy), _a), kind in zip(placements, KINDS, strict=True):
        r0, r1 = int((cs - 200.0) / pitch), int((cs + 200.0) / pitch)
        c0, c1 = int((cfg.belt.width_mm / 2 - 200.0) / pitch), int((cfg.belt.width_mm / 2 + 200.0) / pitch)
        pair = []
        for ch in (t_he, t_te):
            g = cv2.cvtColor(to_8bit(ch[r0:r1, c0:c1], 0.05), cv2.COLOR_GRAY2RGB)
            pair.append(g)
        tile = np.hstack([pair[0], np.full((pair[0].shape[0], 8, 3), 255, np.uint8), pair[1]])
        tile = cv2.resize(tile, (tile.shape[1] * 2 // 5, tile.shape[0] * 2 // 5), interpolation=cv2.INTER_AREA)
        cv2.putText(tile, f"{kind}: HE | TE", (6, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (200, 30, 30), 2)
        tiles.append(tile)
    while len(tiles) % 3:
        tiles.append(np.full_like(tiles[0], 255))
    sheet = np.vstack([np.hstack(tiles[i:i + 3]) for i in range(0, len(tiles), 3)])
    path = Path(out)
    cv2.imwrite(str(path), sheet[..., ::-1])
    return path
