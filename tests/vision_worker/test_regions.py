"""The models see only the parts of a window that hold something (issue #20): which parts, how their outputs
go back into window-sized maps, and that the shipped models find the same devices on a twin belt either way."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from cell.config import CellConfig
from cell.config.loader import check_mapping
from cell.vision_worker.acquisition import window_rows
from cell.vision_worker.cutting import Cutting
from cell.vision_worker.models.regions import (
    BLOCK_PX,
    HEAT_FLOOR,
    OpenBeltSkip,
    by_regions,
    content_regions,
    open_belt_skip,
    whole_window,
)

SKIP = OpenBeltSkip(level=2.0, min_cells=2, margin_px=64)


def _open_belt(rows: int = 876, cols: int = 2000, seed: int = 1) -> np.ndarray:
    """Open belt as the 8-bit channels read it: 255 with photon noise that reaches 252 on single pixels."""
    rng = np.random.default_rng(seed)
    dark = np.minimum(rng.poisson(0.4, size=(rows, cols)), 3).astype(np.uint8)
    image = np.empty((rows, cols, 3), np.uint8)
    image[..., 0] = 255 - dark
    image[..., 1] = 255 - np.roll(dark, 7, axis=1)
    image[..., 2] = 0
    return image


def test_open_belt_with_photon_noise_and_a_bad_pixel_holds_nothing() -> None:
    image = _open_belt()
    image[400, 900, :2] = 0  # a dead pixel
    assert content_regions(image, SKIP) == []


def test_each_object_gets_a_part_on_the_block_grid_with_its_margin() -> None:
    image = _open_belt()
    image[100:140, 300:380, 0] = 200  # a faint object (HE only)
    image[600:700, 1500:1620, 1] = 30  # a dense one (TE only)
    parts = content_regions(image, SKIP)
    assert len(parts) == 2
    for (r0, r1, c0, c1), (o_r0, o_r1, o_c0, o_c1) in zip(parts, [(100, 140, 300, 380), (600, 700, 1500, 1620)],
                                                          strict=True):
        assert r0 % BLOCK_PX == 0 and c0 % BLOCK_PX == 0
        assert (r1 % BLOCK_PX == 0 or r1 == 876) and (c1 % BLOCK_PX == 0 or c1 == 2000)
        assert r0 <= max(0, o_r0 - 64) and c0 <= o_c0 - 64 and r1 >= min(876, o_r1 + 64) and c1 >= o_c1 + 64
        assert (r1 - r0) * (c1 - c0) < 0.1 * 876 * 2000


def test_parts_whose_margins_meet_are_one_part_and_no_two_parts_overlap() -> None:
    image = _open_belt()
    image[100:140, 300:380, 0] = 100
    image[150:170, 500:540, 0] = 100  # its grown blocks touch the first's
    image[130:800, 900:930, 0] = 100  # a long one whose box overlaps a fourth's
    image[780:800, 1000:1100, 0] = 100
    parts = content_regions(image, SKIP)
    assert len(parts) == 2
    for i, a in enumerate(parts):
        for b in parts[i + 1:]:
            assert not (a[0] < b[1] and b[0] < a[1] and a[2] < b[3] and b[2] < a[3])


def _local_raw(part: np.ndarray) -> tuple[Any, Any, np.ndarray]:
    """A stand-in network that is exactly local (its outputs at a place depend only on the pixels there), so
    that running it by parts must give the whole window's outputs wherever a part covers: heat = darkness of
    each 16-pixel cell (the grid padded to 64 pixels, as the detector's), reg = cell indices, logits = a
    device where the pixel is darker than open belt."""
    h, w = part.shape[:2]
    gh, gw = -(-h // 64) * 4, -(-w // 64) * 4
    padded = np.full((gh * 16, gw * 16), 255, np.float32)
    padded[:h, :w] = part[..., 0]
    dark = 255.0 - padded.reshape(gh, 16, gw, 16).mean(axis=(1, 3))
    heat = np.stack([dark, 2 * dark, 3 * dark, 4 * dark])[None]
    reg = np.stack([dark, -dark, dark / 2, dark / 3])[None]
    logits = np.stack([(255.0 - part[..., 0].astype(np.float32)) - 8.0, np.full((h, w), -1.0, np.float32)])
    return heat, reg, logits


def test_outputs_by_parts_are_the_whole_windows_where_a_part_covers_and_empty_elsewhere() -> None:
    image = _open_belt()
    image[20:90, 100:400, 0] = 90
    image[820:876, 1900:2000, 0] = 60  # against the window's last row and column
    heat_w, reg_w, mask_w = by_regions(image, whole_window(image), _local_raw, 16)
    parts = content_regions(image, SKIP)
    heat_p, reg_p, mask_p = by_regions(image, parts, _local_raw, 16)
    assert heat_p.shape == heat_w.shape == (1, 4, 56, 128) and reg_p.shape == reg_w.shape
    covered = np.zeros((56, 128), bool)
    for r0, r1, c0, c1 in parts:  # a part's grid, padded to 64 pixels like the detector's, past the window's end
        covered[r0 // 16:-(-r1 // 64) * 4, c0 // 16:-(-c1 // 64) * 4] = True
    assert np.array_equal(heat_p[..., covered], heat_w[..., covered])
    assert np.array_equal(reg_p[..., covered], reg_w[..., covered])
    assert (heat_p[..., ~covered] == HEAT_FLOOR).all() and (reg_p[..., ~covered] == 0).all()
    assert np.array_equal(mask_p, mask_w) and mask_w[850, 1950] and mask_w[50, 200]


def test_a_window_of_open_belt_runs_no_network() -> None:
    calls: list[tuple[int, ...]] = []

    def raw(part: np.ndarray) -> tuple[Any, Any, np.ndarray]:
        calls.append(part.shape)
        return _local_raw(part)

    image = _open_belt()
    heat, reg, mask = by_regions(image, content_regions(image, SKIP), raw, 16)
    assert (reg == 0).all()
    assert calls == [] and not mask.any() and (heat == HEAT_FLOOR).all() and heat.shape == (1, 4, 56, 128)


def test_the_settings_are_checked_and_follow_the_vision_section() -> None:
    for bad in ({"level": 0.0}, {"min_cells": 0}, {"min_cells": 257}, {"margin_px": -1}):
        with pytest.raises(ValueError):
            OpenBeltSkip(**{"level": 2.0, "min_cells": 2, "margin_px": 64, **bad})  # type: ignore[arg-type]
    assert open_belt_skip(CellConfig().vision) == OpenBeltSkip(2.0, 2, 128)
    off, problems = check_mapping({"vision": {"skip_open_belt": False}})
    assert problems == [] and open_belt_skip(off.vision) is None
    _, problems = check_mapping({"vision": {"open_belt_min_cells": 0}})
    assert [p.path for p in problems] == ["vision.open_belt_min_cells"]


@pytest.mark.timeout(600)
def test_the_shipped_models_find_the_same_devices_on_a_belt_cut_at_open_belt_as_in_whole_windows() -> None:
    configured = open_belt_skip(CellConfig().vision)
    from cell.run.vision import score_jobs, truth_records, twin_calibration, twin_scene
    from cell.sim.xray.stream import scene_lines
    from cell.vision_worker.fusion import belt_position_mm
    from cell.vision_worker.inference import device_threshold, load_models
    from cell.vision_worker.pipeline import VisionPipeline

    cfg = CellConfig()
    seed = 4747  # a belt no training set, threshold or model choice used
    scene = twin_scene(12, seed)
    lines = list(scene_lines(scene, cfg, seed))
    results = []
    for skip in (None, configured):
        seen: list[int] = []  # the pixels of each window or piece the networks saw

        def on_window(w: Any, boxes: Any, mask: Any, jobs: Any, skip: OpenBeltSkip | None = skip,
                      seen: list[int] = seen) -> None:
            parts = whole_window(w.image) if skip is None else content_regions(w.image, skip)
            seen.append(sum((r1 - r0) * (c1 - c0) for r0, r1, c0, c1 in parts))

        # skipping off: the whole belt in windows overlapping by half, each seen whole (as before #20); on:
        # the belt cut at open belt, the networks on the parts that hold something
        pipe = VisionPipeline(cfg, twin_calibration(cfg, seed), load_models("onnx", 1, skip=skip),
                              score_threshold=device_threshold(), on_window=on_window,
                              cutting=Cutting.of(window_rows(cfg), skip))
        jobs = [j for line in lines for j in pipe.push(line)] + pipe.finish()
        results.append((jobs, sum(seen)))
    (whole, seen_whole), (skipped, seen_skipped) = results
    truth = truth_records(scene)
    cpm = cfg.belt.encoder_counts_per_mm
    a, b = score_jobs(whole, truth, cpm), score_jobs(skipped, truth, cpm)
    assert a.battery_devices >= 6 and b.found == a.found and b.false_picks == a.false_picks
    assert len(skipped) == len(whole)
    key = lambda j: belt_position_mm(j, cpm)  # noqa: E731
    for j, k in zip(sorted(whole, key=key), sorted(skipped, key=key), strict=True):
        assert np.hypot(*np.subtract(key(j), key(k))) <= 2.0
    print(f"the networks saw {seen_skipped / seen_whole:.3f} of the pixels of whole windows")
    assert seen_skipped < 0.25 * seen_whole  # under a quarter: every row once, and only what holds something


@pytest.mark.timeout(600)
def test_cell_eval_with_open_belt_skipped_decides_every_device_as_on_whole_windows(tmp_path: Any) -> None:
    from cell.run.dataset import make_dataset
    from cell.vision_worker.evaluate import evaluate_models
    from cell.vision_worker.models.shipped import device_score_threshold, load_shipped, load_shipped_verifier

    make_dataset(CellConfig(), 8, 4848, tmp_path, progress=None)  # a belt no training or model choice used
    detector, segmenter = load_shipped()
    verifier, threshold = load_shipped_verifier(), device_score_threshold()
    rows: list[list[dict[str, object]]] = [[], []]
    whole, skipped = (evaluate_models(detector, segmenter, tmp_path, device_threshold=threshold, verifier=verifier,
                                      device_rows=r, skip=s)
                       for r, s in zip(rows, (None, open_belt_skip(CellConfig().vision)), strict=True))
    # the same battery devices found and no more battery-free devices flagged (issue #20); a score near the
    # threshold may move either way (decision 0032: on this belt a cable flagged on whole windows is not)
    assert len(rows[0]) == len(rows[1]) >= 8 and whole.device.tp > 0
    assert skipped.device.tp == whole.device.tp and skipped.device.fp <= whole.device.fp
    assert whole.mask_iou is not None and skipped.mask_iou is not None
    assert abs(skipped.mask_iou - whole.mask_iou) < 0.01
