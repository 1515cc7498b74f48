"""Training on several processes under torchrun (Gloo between CPU processes here; NCCL between GPUs)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from cell.vision_worker.training.distributed import Placement, shard
from tests.vision_worker.test_models import _tiny_dataset


def test_each_process_gets_an_equal_disjoint_share_of_every_epoch() -> None:
    order = list(range(11))
    shares = [shard(order, Placement(torch.device("cpu"), r, 3)) for r in range(3)]
    assert [len(s) for s in shares] == [4, 4, 4]                       # padded from the start: 11 → 12
    assert sorted(x for s in shares for x in s) == sorted(order + order[:1])
    assert shard(order, Placement(torch.device("cpu"))) == order


@pytest.mark.parametrize("kind", ["segmenter", "detector"])
def test_torchrun_trains_on_two_processes_and_the_first_writes_the_run(tmp_path: Path, kind: str) -> None:
    data = _tiny_dataset(tmp_path / "ds", n=5)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    torchrun = [sys.executable, "-m", "torch.distributed.run"]  # torchrun, from this interpreter
    proc = subprocess.run([*torchrun, "--standalone", "--nproc_per_node", "2", "-m", "cell.cli", "train", kind,
                           "--data", str(data), "--out", str(tmp_path / "run"), "--epochs", "3", "--batch", "2",
                           "--lr", "1e-2", "--device", "cpu", "--threads", "1"],
                          capture_output=True, text=True, timeout=300, env=env, check=False)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert manifest["placement"] == {"device": "cpu", "world": 2, "backend": "gloo", "cuda": None}
    assert manifest["epochs_run"] == 3 and (tmp_path / "run" / "best.pt").exists()
    assert proc.stdout.count(f"{kind}: 3 epochs") == 1                   # one process reports
    history = manifest["history"]
    assert all(math.isfinite(h["train_loss"]) for h in history)
    if kind == "segmenter":   # (3 epochs of the detector on 4 windows are still in its warm-up)
        assert history[-1]["train_loss"] < history[0]["train_loss"]
    else:                     # the first process chose the device threshold
        assert "device_threshold" in manifest
