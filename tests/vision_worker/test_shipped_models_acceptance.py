"""Issue #6's acceptance: the shipped models on a freshly generated held-out set from the twin.

The set is rendered here, from a seed that no training set of the shipped models used, so its devices were
never seen in training. 100 devices (about 30 battery-free) give the false-positive rate a resolution of
about 0.03. The device decision is the worker's: the shipped detector's detections verified by the shipped
verifier, at the threshold stored in the verifier's manifest (decision 0013).

Measured on this set (2026-12-12, `cell eval --data DIR` on the same render): Modified Recall 1.000 (every
class 1.000), mAP50 0.981 (button 0.924), device TPR 1.000 (67/67) at FPR 0.000 (0/33), mask IoU 0.995.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from cell.config import CellConfig
from cell.run.dataset import make_dataset
from cell.vision_worker.blind import issue6_failures
from cell.vision_worker.evaluate import evaluate_models
from cell.vision_worker.metrics import VisionMetrics
from cell.vision_worker.models.detector import Detector
from cell.vision_worker.models.shipped import (
    device_score_threshold,
    load_shipped,
    load_shipped_verifier,
    shipped_manifest,
    verifier_ships,
)

HELDOUT_SEED = 60606
HELDOUT_DEVICES = 100
# Rendering and evaluating 100 devices takes about 2 minutes on 2 free cores; a loaded machine takes longer.
pytestmark = pytest.mark.timeout(900)

def acceptance_failures(result: VisionMetrics) -> list[str]:
    """What misses issue #6's targets (empty: all met): the blind protocol's own check, which a blind look
    waits for."""
    return issue6_failures(result.to_json())


def _seeds_of_training() -> set[int]:
    """Every dataset seed the shipped models trained on (``seeds``: a run on several directories)."""
    seeds = set()
    for k in ("detector", "segmenter"):
        data = shipped_manifest(k)["data"]
        seeds |= {int(s) for s in data.get("seeds", [data["seed"]])}
    if verifier_ships():
        seeds |= {int(d["seed"]) for d in shipped_manifest("verifier")["data"]["datasets"]}
    return seeds


@pytest.fixture(scope="module")
def heldout(tmp_path_factory: pytest.TempPathFactory) -> Path:
    assert HELDOUT_SEED not in _seeds_of_training()
    out = tmp_path_factory.mktemp("heldout")
    make_dataset(CellConfig(), HELDOUT_DEVICES, HELDOUT_SEED, out, progress=None)
    return out


@pytest.fixture(scope="module")
def shipped_result(heldout: Path) -> VisionMetrics:
    detector, segmenter = load_shipped()
    return evaluate_models(detector, segmenter, heldout, device_threshold=device_score_threshold(),
                           verifier=load_shipped_verifier())


@pytest.mark.slow
def test_the_shipped_models_meet_issue_6_on_a_fresh_held_out_set(shipped_result: VisionMetrics) -> None:
    assert acceptance_failures(shipped_result) == [], shipped_result.table()


def test_the_acceptance_check_fails_an_untrained_detector(tmp_path: Path) -> None:
    make_dataset(CellConfig(), 8, HELDOUT_SEED + 1, tmp_path, progress=None)
    _detector, segmenter = load_shipped()
    result = evaluate_models(Detector().eval(), segmenter, tmp_path, device_threshold=device_score_threshold())
    fails = acceptance_failures(result)
    assert any(f.startswith("Modified Recall (all)") for f in fails) and any(f.startswith("mAP50") for f in fails)
