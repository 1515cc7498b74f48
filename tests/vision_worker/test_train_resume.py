"""`cell train --resume`: a training run stopped after an epoch goes on from there and ends with the weights
of the run that never stopped; a resume that cannot go on says why."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from cell.config import CellConfig
from cell.run.dataset import make_dataset
from cell.vision_worker.training.train import TrainConfig, train_detector


class _KilledError(Exception):
    """Stands for the process being killed in the middle of an epoch."""


def test_a_stopped_training_resumed_ends_with_the_weights_of_the_run_that_never_stopped(tmp_path: Path) -> None:
    data = tmp_path / "data"
    make_dataset(CellConfig(), 3, 21, data, progress=None, raw=False)
    cfg = TrainConfig(epochs=3, max_images=2, threads=1)
    train_detector(data, tmp_path / "whole", cfg, progress=None)

    def killed_in_epoch_3(step: int, steps: int, what: str) -> None:
        if "epoch 3/" in what:
            raise _KilledError

    with pytest.raises(_KilledError):
        train_detector(data, tmp_path / "cut", cfg, progress=killed_in_epoch_3)
    assert json.loads((tmp_path / "cut" / "manifest.json").read_text())["epochs_run"] == 2
    with pytest.raises(ValueError, match="another recipe"):
        train_detector(data, tmp_path / "cut", replace(cfg, resume=True, lr=1e-3), progress=None)
    with pytest.raises(ValueError, match=r"no resume\.pt"):
        train_detector(data, tmp_path / "never", replace(cfg, resume=True), progress=None)

    resumed = train_detector(data, tmp_path / "cut", replace(cfg, resume=True, threads=1), progress=None)
    assert resumed.epochs_run == 3
    for name in ("last.pt", "best.pt"):
        a = torch.load(tmp_path / "whole" / name, weights_only=False)
        b = torch.load(tmp_path / "cut" / name, weights_only=False)
        assert a["epoch"] == b["epoch"] and a["model"].keys() == b["model"].keys()
        assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"]), name
    whole = json.loads((tmp_path / "whole" / "manifest.json").read_text())
    cut = json.loads((tmp_path / "cut" / "manifest.json").read_text())
    assert cut["resumed_after_epochs"] == [2] and "resumed_after_epochs" not in whole
    assert [h["val_loss"] for h in cut["history"]] == [h["val_loss"] for h in whole["history"]]
    assert cut.get("device_threshold") == whole.get("device_threshold")  # chosen again on the same best.pt
    again = train_detector(data, tmp_path / "cut", replace(cfg, resume=True), progress=None)  # done: nothing to do
    assert again.epochs_run == 3 and again.best_epoch == resumed.best_epoch
