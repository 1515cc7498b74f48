"""The shipped models: real checkpoints of the project's training command, small, with their manifests."""

from __future__ import annotations

import numpy as np

from cell.vision_worker.models.checkpoint import file_sha256
from cell.vision_worker.models.detector import detect
from cell.vision_worker.models.shipped import (
    SHIPPED,
    device_score_threshold,
    load_shipped,
    load_shipped_verifier,
    shipped_manifest,
    shipped_path,
    verifier_ships,
)
from cell.vision_worker.models.unet import segment
from cell.vision_worker.models.verifier import battery_probabilities


def test_the_shipped_models_load_are_small_and_come_with_the_manifest_of_their_training() -> None:
    size = sum(p.stat().st_size for p in SHIPPED.glob("*.pt"))
    assert 0 < size <= 20 * 1024 * 1024
    for kind in ("detector", "segmenter"):
        m = shipped_manifest(kind)
        assert m["kind"] == kind
        assert m["data"]["seed"] is not None and m["epochs_run"] >= 1
        assert "commit" in m["code_version"]
    detector, segmenter = load_shipped()
    window = np.zeros((876, 2000, 3), dtype=np.uint8)
    window[..., :2] = 255  # an open belt: full transmission in HE and TE, no dual-energy ratio

    assert all(d.score < 0.25 for d in detect(detector, window))
    assert segment(segmenter, window).mean() < 0.01


def test_the_shipped_verifier_belongs_to_the_shipped_detector_and_holds_the_pair_s_threshold() -> None:
    assert verifier_ships()
    m = shipped_manifest("verifier")
    assert m["kind"] == "verifier" and m["detector"]["sha256"] == file_sha256(shipped_path("detector"))
    assert {d["seed"] for d in m["data"]["datasets"]} and "commit" in m["code_version"]
    entry = m["device_threshold"]
    # the val rule (a miss costs ten false picks) chose it; it misses at most 1 % of the val battery devices
    assert entry["score"] == "verified" and entry["missed"] <= 0.01 * entry["battery_devices"]
    assert device_score_threshold() == entry["threshold"]  # the worker's threshold is the pair's
    verifier = load_shipped_verifier()
    assert verifier is not None
    window = np.zeros((876, 2000, 3), dtype=np.uint8)
    window[..., :2] = 255  # an open belt
    p = battery_probabilities(verifier, window, [(100.0, 100.0, 140.0, 140.0), (500.0, 300.0, 700.0, 420.0)])
    assert p.shape == (2,) and float(p.max()) < 0.5  # open belt is no battery
