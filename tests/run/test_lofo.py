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


def test_folds_deal_every_kind_into_one_group_with_battery_and_battery_free_kinds_spread() -> None:
    from cell.run.lofo import fold_groups
    from cell.sim.xray.devices import ALL_KINDS, holds_battery

    groups = fold_groups(5)
    assert sorted(k for g in groups for k in g) == sorted(ALL_KINDS)
    assert all(any(holds_battery(k) for k in g) and not all(holds_battery(k) for k in g) for g in groups)
    for bad in (1, len(ALL_KINDS) + 1):
        with pytest.raises(ValueError, match="--folds"):
            fold_groups(bad)


@pytest.mark.timeout(900)
def test_a_fold_trains_one_detector_without_its_kinds_and_tests_each_alone(tmp_path: Path) -> None:
    from cell.run.lofo import fold_groups

    group = fold_groups(8)[0]  # phone, key_fob, loudspeaker: two battery kinds and a battery-free one
    opts = LofoOptions(("key_fob",), str(tmp_path), train_devices=6, test_devices=2, epochs=1, seed=5100,
                       threads=2, keep_sets=True, folds=8)
    log = io.StringIO()
    assert lofo_command(CellConfig(), opts, log) == 0
    rows = json.loads((tmp_path / "lofo-folds-8.json").read_text())
    assert set(rows) == set(group)  # the fold of the family asked, every kind of it tested
    here = tmp_path / "fold-0-of-8"
    train = json.loads((here / "train" / "devices.json").read_text())
    assert train and not {d["kind"] for d in train} & set(group)  # none of the fold's kinds in training
    for family, row in rows.items():
        assert row["fold"] == {"index": 0, "of": 8, "held_out_with": [f for f in group if f != family]}
        assert row["train_seed"] == 5100 + 1000 + 800 and row["counts"]["tp"] + row["counts"]["fn"] + \
            row["counts"]["fp"] + row["counts"]["tn"] == 2
        assert (row["device_fpr"] is None) == row["holds_battery"]
        test = json.loads((here / f"test-{family}" / "devices.json").read_text())
        assert {d["kind"] for d in test} == {family}
    assert len(list(here.glob("det/best.pt"))) == 1  # one detector for the three
    again = io.StringIO()
    assert lofo_command(CellConfig(), opts, again) == 0  # the fold is in the record: nothing run again
    assert "phone, key_fob, loudspeaker: in" in again.getvalue() and "training belt" not in again.getvalue()
    assert lofo_command(CellConfig(), LofoOptions(("key_fob",), str(tmp_path), folds=1), again) == 2
    assert "--folds 1" in again.getvalue()
