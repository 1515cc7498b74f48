"""Leave one family out: a detector trained without a kind, tested on belts of that kind alone; resumable."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest

from cell.config import CellConfig
from cell.run.lofo import LofoOptions, families_of, lofo_command


def test_families_are_kinds_or_all() -> None:
    from cell.sim.xray.devices import ALL_KINDS

    assert families_of("all") == tuple(ALL_KINDS)
    assert families_of("watch, hard_disk") == ("watch", "hard_disk")
    with pytest.raises(ValueError, match="unknown families"):
        families_of("watch,teapot")


@pytest.mark.timeout(600)
def test_a_family_is_held_out_of_training_tested_alone_and_not_run_twice(tmp_path: Path) -> None:
    opts = LofoOptions(("key_fob",), str(tmp_path), train_devices=6, test_devices=3, epochs=1, seed=5100,
                       threads=2, keep_sets=True)
    log = io.StringIO()
    assert lofo_command(CellConfig(), opts, log) == 0
    rows = json.loads((tmp_path / "lofo.json").read_text())
    row = rows["key_fob"]
    assert row["holds_battery"] and row["device_fpr"] is None and row["device_tpr"] is not None
    assert row["counts"]["tp"] + row["counts"]["fn"] == 3            # every test device is a key fob
    train = json.loads((tmp_path / "key_fob" / "train" / "devices.json").read_text())
    assert train and "key_fob" not in {d["kind"] for d in train}     # the family is not in its training belt
    test = json.loads((tmp_path / "key_fob" / "test" / "devices.json").read_text())
    assert {d["kind"] for d in test} == {"key_fob"}
    assert (tmp_path / "key_fob" / "det" / "best.pt").exists()
    assert lofo_command(CellConfig(), opts, log) == 0                # resumed: nothing run again
    assert "key_fob: in" in log.getvalue()
    assert row["resumed"] == []
    (tmp_path / "lofo.json").write_text("{}")  # stopped before the row was written: its stages are not redone
    trained = (tmp_path / "key_fob" / "det" / "best.pt").stat().st_mtime_ns
    assert lofo_command(CellConfig(), opts, log) == 0
    again = json.loads((tmp_path / "lofo.json").read_text())["key_fob"]
    assert again["resumed"] == ["train", "det", "test"] and again["counts"] == row["counts"]
    assert (tmp_path / "key_fob" / "det" / "best.pt").stat().st_mtime_ns == trained
