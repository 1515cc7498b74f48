"""The battery verifier: its crops, its labels, its training, the verified score, and where the cell uses it."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from cell.config import CellConfig
from cell.run.dataset import make_dataset
from cell.vision_worker.evaluate import evaluate_models
from cell.vision_worker.inference import TorchModels
from cell.vision_worker.models.checkpoint import file_sha256, load_verifier
from cell.vision_worker.models.detector import Detection
from cell.vision_worker.models.shipped import (
    device_score_threshold,
    load_shipped,
    load_verifier_for,
    shipped_path,
)
from cell.vision_worker.models.verifier import (
    Verifier,
    VerifierConfig,
    battery_probabilities,
    crop_box,
    verified_score,
    verify,
)
from cell.vision_worker.training.verifier import (
    Candidates,
    VerifierTrainConfig,
    candidate_label,
    fit_verifier,
    save_verifier,
    train_verifier,
)


def _constant_verifier(p: float) -> Verifier:
    """A verifier whose output is ``p`` for every crop (its last layer zeroed, its bias logit(p))."""
    v = Verifier(VerifierConfig(width=4))
    last = v.head[-1]
    assert isinstance(last, torch.nn.Linear)
    with torch.no_grad():
        last.weight.zero_()
        last.bias.fill_(math.log(p / (1 - p)))
    return v.eval()


def test_a_crop_is_centred_on_its_box_with_context_and_repeats_the_window_edge_where_it_leaves_it() -> None:
    image = np.zeros((200, 300, 3), np.uint8)
    image[90:110, 140:160] = 255  # a 20 px bright square
    cfg = VerifierConfig(crop_px=64, context=1.5, margin_px=6.0, min_side_px=32.0)
    c = crop_box(image, (140, 90, 160, 110), cfg)
    assert c.shape == (64, 64, 3) and c.dtype == np.uint8
    assert c[32, 32, 0] == 255 and c[0, 0, 0] == 0 and c[63, 63, 0] == 0
    bright = np.argwhere(c[..., 0] > 127)  # the square fills 20 / 42 of the crop's side, centred
    assert bright.min(axis=0).tolist() == pytest.approx([17, 17], abs=1.5)
    assert bright.max(axis=0).tolist() == pytest.approx([46, 46], abs=1.5)
    image[:, :3] = 200  # the window's left edge
    edge = crop_box(image, (0, 0, 10, 10), cfg)  # a box in the corner: the square reaches past the window
    assert edge.shape == (64, 64, 3)
    assert edge[32, :20, 0].min() == 200  # left of the window: its edge column repeated


def test_a_crop_is_the_resized_square_of_clipped_indices_inside_across_and_outside_the_window_edges() -> None:
    import cv2

    rng = np.random.default_rng(4)
    image = rng.integers(0, 256, (300, 500, 3), dtype=np.uint8)
    cfg = VerifierConfig()
    for _ in range(300):
        x0, y0 = rng.uniform(-80, 580), rng.uniform(-80, 380)
        box = (x0, y0, x0 + rng.uniform(0, 200), y0 + rng.uniform(0, 200))
        side = max(cfg.min_side_px, cfg.context * max(box[2] - box[0], box[3] - box[1], 1.0) + 2 * cfg.margin_px)
        n = max(2, round(side))
        left, top = round((box[0] + box[2]) / 2 - n / 2), round((box[1] + box[3]) / 2 - n / 2)
        ys = np.clip(np.arange(top, top + n), 0, 299)
        xs = np.clip(np.arange(left, left + n), 0, 499)
        want = cv2.resize(image[ys[:, None], xs[None, :]], (64, 64), interpolation=cv2.INTER_AREA)
        assert np.array_equal(crop_box(image, box, cfg), want), box


def test_the_crop_grows_with_the_box_but_never_below_its_least_side() -> None:
    image = (np.arange(400 * 400) % 251).astype(np.uint8).reshape(400, 400, 1).repeat(3, axis=2)
    cfg = VerifierConfig()
    small = crop_box(image, (200, 200, 202, 202), cfg)  # 2 px box: the 32 px least side
    assert np.array_equal(small, crop_box(image, (199, 199, 203, 203), cfg))  # same centre, 4 px
    assert not np.array_equal(crop_box(image, (150, 150, 250, 250), cfg), small)


def test_a_candidate_is_a_battery_from_iou_0_3_not_one_below_0_1_and_left_out_between() -> None:
    battery = np.array([[0.0, 0.0, 10.0, 10.0]], np.float32)
    assert candidate_label((0.0, 0.0, 10.0, 10.0), battery) == 1
    assert candidate_label((0.0, 0.0, 10.0, 30.0), battery) == 1  # IoU 1/3
    assert candidate_label((0.0, 0.0, 10.0, 50.0), battery) == -1  # IoU 0.2
    assert candidate_label((0.0, 0.0, 10.0, 120.0), battery) == 0  # IoU 1/12
    assert candidate_label((50.0, 50.0, 60.0, 60.0), battery) == 0
    assert candidate_label((0.0, 0.0, 10.0, 10.0), np.zeros((0, 4), np.float32)) == 0


def test_the_verified_score_is_high_only_where_detector_and_verifier_agree() -> None:
    assert verified_score(0.81, 1.0) == pytest.approx(0.9)
    assert verified_score(0.81, 0.01) == pytest.approx(0.09)
    assert verified_score(0.04, 1.0) == pytest.approx(0.2)
    assert verified_score(0.5, 0.3) < verified_score(0.5, 0.4) < verified_score(0.6, 0.4) <= 1.0
    image = np.zeros((100, 100, 3), np.uint8)
    dets = [Detection(1, 0.64, 10, 10, 30, 30), Detection(3, 0.25, 50, 50, 70, 80)]
    assert verify(None, image, dets) == dets
    out = verify(_constant_verifier(0.25), image, dets)
    assert [(d.cls, d.x0, d.y0, d.x1, d.y1) for d in out] == [(d.cls, d.x0, d.y0, d.x1, d.y1) for d in dets]
    assert [d.score for d in out] == pytest.approx([0.4, 0.25])


def _disc_or_ring(rng: np.random.Generator, battery: bool) -> np.ndarray:
    """A 64 × 64 crop: a dark filled disc (a cell) or a dark ring of the same size (a part with a hole)."""
    yy, xx = np.mgrid[:64, :64]
    r = np.hypot(yy - 32 + rng.normal(0, 2), xx - 32 + rng.normal(0, 2))
    radius = rng.uniform(12, 20)
    inside = r < radius if battery else (r < radius) & (r > radius - 5)
    img = np.full((64, 64, 3), 40, np.uint8)
    img[inside] = (200, 190, 120)
    return np.clip(img + rng.normal(0, 8, img.shape), 0, 255).astype(np.uint8)


def _shapes(n: int, seed: int) -> Candidates:
    rng = np.random.default_rng(seed)
    labels = (np.arange(n) % 2).astype(np.int64)
    crops = np.stack([_disc_or_ring(rng, bool(k)) for k in labels])
    return Candidates(crops, np.zeros((n, 2), np.float32), labels)


def test_the_verifier_learns_to_tell_filled_discs_from_rings_and_training_is_deterministic() -> None:
    cfg = VerifierTrainConfig(epochs=10, batch=32, lr=5e-3, threads=1, model=VerifierConfig(width=8))
    train, val = _shapes(256, 1), _shapes(64, 2)
    model, history = fit_verifier(train, cfg, val)
    again, history2 = fit_verifier(train, cfg, val)
    assert [h["train_loss"] for h in history] == [h["train_loss"] for h in history2]
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), again.state_dict().values(),
                                                 strict=True))
    assert history[-1]["train_loss"] < history[0]["train_loss"]
    assert history[-1]["val_accuracy"] >= 0.95
    p = battery_probabilities(model, np.zeros((64, 64, 3), np.uint8), [(0, 0, 1, 1)])
    assert p.shape == (1,) and 0.0 <= float(p[0]) <= 1.0
    with pytest.raises(ValueError, match="both kinds"):
        fit_verifier(Candidates(train.crops[:4], train.sizes[:4], np.ones(4, np.int64)), cfg)


def test_a_saved_verifier_loads_to_the_same_outputs(tmp_path: Path) -> None:
    v = Verifier(VerifierConfig(width=4)).eval()
    loaded = load_verifier(save_verifier(v, tmp_path / "v.pt"))
    image = (np.random.default_rng(0).random((120, 200, 3)) * 255).astype(np.uint8)
    boxes = [(10.0, 10.0, 40.0, 30.0), (100.0, 20.0, 180.0, 110.0)]
    assert np.array_equal(battery_probabilities(v, image, boxes), battery_probabilities(loaded, image, boxes))
    assert loaded.config == v.config


def test_a_verifier_is_refused_beside_a_detector_it_was_not_trained_with(tmp_path: Path) -> None:
    v = save_verifier(Verifier(VerifierConfig(width=4)), tmp_path / "verifier.pt")
    detector = shipped_path("detector")
    other = tmp_path / "other.pt"
    other.write_bytes(detector.read_bytes() + b"\0")
    (tmp_path / "manifest.json").write_text(json.dumps({"detector": {"sha256": file_sha256(other)},
                                                        "device_threshold": {"threshold": 0.4}}))
    with pytest.raises(ValueError, match="not trained with the detector"):
        load_verifier_for(v, detector)
    assert load_verifier_for(v, other).config.width == 4
    assert device_score_threshold(v) == 0.4  # the pair's threshold, from the verifier's manifest


def test_the_worker_s_models_keep_a_detection_only_where_its_verified_score_reaches_the_threshold() -> None:
    detector, segmenter = load_shipped()
    image = np.zeros((876, 2000, 3), np.uint8)
    image[400:460, 900:1000] = (150, 140, 60)  # something box-like the detector may score
    raw = TorchModels(detector, segmenter, 0.01, threads=1).run(image)[0]
    for p in (0.9, 0.01):
        boxes, mask = TorchModels(detector, segmenter, 0.3, threads=1, verifier=_constant_verifier(p)).run(image)
        expected = sorted(round(math.sqrt(b.score * p), 5) for b in raw if math.sqrt(b.score * p) >= 0.3)
        assert sorted(round(b.score, 5) for b in boxes) == pytest.approx(expected, abs=1e-4)
        assert mask.shape == (876, 2000)


def test_training_a_verifier_on_a_twin_dataset_writes_it_and_the_pair_s_device_threshold(tmp_path: Path) -> None:
    data = tmp_path / "ds"
    make_dataset(CellConfig(), 8, 5757, data, val_fraction=0.4, progress=None)
    cfg = VerifierTrainConfig(epochs=2, batch=16, threads=1, floor=0.005, model=VerifierConfig(width=4))
    m = train_verifier([data], shipped_path("detector"), tmp_path / "run", cfg)
    assert (tmp_path / "run" / "verifier.pt").exists()
    written = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert written["kind"] == "verifier" and written["detector"]["sha256"] == file_sha256(shipped_path("detector"))
    assert written["data"]["train_candidates"] > written["data"]["train_on_batteries"] > 0
    assert len(written["history"]) == 2 and written["config"]["floor"] == 0.005
    entry = m["device_threshold"]
    assert entry["score"] == "verified" and entry["battery_devices"] + entry["battery_free_devices"] > 0
    run = tmp_path / "run" / "verifier.pt"
    verifier = load_verifier_for(run, shipped_path("detector"))
    assert device_score_threshold(run) == entry["threshold"]
    detector, segmenter = load_shipped()
    rows: list[dict[str, object]] = []
    evaluate_models(detector, segmenter, data, device_threshold=entry["threshold"], device_rows=rows,
                    verifier=verifier)
    assert rows and all(r["flagged"] == (float(r["top_score"]) >= entry["threshold"])  # type: ignore[arg-type]
                        for r in rows)


def test_cell_train_verifier_takes_the_network_width_and_keeps_the_recipe_s_defaults_otherwise() -> None:
    from cell.cli import _options, build_parser
    from cell.run.training import TrainOptions, verifier_train_config

    args = build_parser().parse_args(["train", "verifier", "--data", "d", "--out", "o", "--width", "24"])
    cfg = verifier_train_config(_options(TrainOptions, args))  # as `cell train` maps its options
    assert cfg.model.width == 24 and cfg.model.crop_px == VerifierConfig().crop_px
    assert cfg.epochs == VerifierTrainConfig().epochs and cfg.lr == VerifierTrainConfig().lr
    assert verifier_train_config(TrainOptions(model="verifier", data=["d"], out="o")).model == VerifierConfig()
