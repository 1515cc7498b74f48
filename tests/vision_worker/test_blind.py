"""The blind protocol (decision 0019): reserved seeds are refused wherever a development step asks for a belt,
the record refuses a second look at the same weights, and no other file of cell/ or tests/ names a reserved seed.

No test here renders a reserved set or runs a model on one: the evaluation is a fake."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import pytest

from cell.cli import main
from cell.config import CellConfig
from cell.run.dataset import make_dataset
from cell.run.training import EvalOptions, blind_command
from cell.vision_worker import blind

ROOT = Path(__file__).resolve().parents[2]
SEEDS = sorted(blind.RESERVED_SEEDS)


def test_the_reserved_sets_are_distinct_and_the_note_names_each() -> None:
    assert len(SEEDS) == len(blind.RESERVED) >= 3
    assert len({s.name for s in blind.RESERVED}) == len(blind.RESERVED)
    note = (ROOT / blind.NOTE).read_text()
    for s in blind.RESERVED:
        assert str(s.seed) in note and s.name in note
    record = json.loads(blind.RECORD.read_text())
    assert record["protocol"] == blind.NOTE and isinstance(record["evaluations"], list)


@pytest.mark.parametrize("seed", SEEDS)
def test_make_dataset_refuses_a_reserved_seed_before_writing_anything(tmp_path: Path, seed: int) -> None:
    out = tmp_path / "ds"
    with pytest.raises(blind.ReservedSeedError, match="0019-blind-protocol"):
        make_dataset(CellConfig(), 3, seed, out, progress=None)
    assert not out.exists()


@pytest.mark.parametrize("seed", SEEDS)
def test_dataset_make_and_eval_refuse_a_reserved_seed_with_exit_2(tmp_path: Path, seed: int,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["dataset", "make", "--devices", "3", "--seed", str(seed), "--out", str(tmp_path / "ds")]) == 2
    assert "0019-blind-protocol.md" in capsys.readouterr().err
    assert not (tmp_path / "ds").exists()
    assert main(["eval", "--devices", "3", "--seed", str(seed), "--png", str(tmp_path / "s.png")]) == 2
    assert "0019-blind-protocol.md" in capsys.readouterr().err


def test_train_and_eval_refuse_a_dataset_whose_manifest_names_a_reserved_seed(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ds = tmp_path / "ds"
    ds.mkdir()
    (ds / "manifest.json").write_text(json.dumps({"seed": SEEDS[0], "devices": 3}))
    assert main(["train", "detector", "--data", str(ds), "--out", str(tmp_path / "run")]) == 2
    assert "0019-blind-protocol.md" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
    assert main(["eval", "--data", str(ds), "--png", str(tmp_path / "s.png")]) == 2
    assert "0019-blind-protocol.md" in capsys.readouterr().err


def test_a_seed_of_no_reserved_set_passes() -> None:
    blind.refuse_reserved(SEEDS[0] + 1)
    blind.refuse_reserved_data({"seed": 1, "seeds": [1, 2]})
    with pytest.raises(blind.ReservedSeedError):
        blind.refuse_reserved_data({"seed": 1, "seeds": [1, SEEDS[-1]]})


def _fake(calls: list[str]) -> Any:
    def evaluate(s: blind.ReservedSet) -> dict[str, Any]:
        calls.append(s.name)
        return {"metrics": {"device": {"tpr": 1.0, "fpr": 0.0}}}
    return evaluate


def test_the_record_takes_one_blind_look_per_weights_and_a_forced_second_is_marked(tmp_path: Path) -> None:
    record = tmp_path / "blind.json"
    hashes = {"detector": "a" * 64, "segmenter": "b" * 64}
    calls: list[str] = []
    entry = blind.run_blind(_fake(calls), hashes, command="cell eval --blind", record_path=record, today="2026-12-18")
    assert calls == [s.name for s in blind.RESERVED]
    assert entry["look"] == 1 and entry["second_look"] is False and entry["models"] == hashes
    assert entry["complete"] is True
    assert set(entry["figures"]) == {s.name for s in blind.RESERVED}
    for s in blind.RESERVED:
        f = entry["figures"][s.name]
        assert (f["seed"], f["devices"]) == (s.seed, s.devices)
        assert f["metrics"]["device"]["tpr"] == 1.0
    stored = json.loads(record.read_text())
    assert stored["protocol"] == blind.NOTE and stored["evaluations"] == [entry]

    calls.clear()
    with pytest.raises(blind.AlreadyEvaluatedError, match="2026-12-18"):
        blind.run_blind(_fake(calls), dict(hashes), command="cell eval --blind", record_path=record)
    assert calls == []  # refused before anything was evaluated
    assert len(json.loads(record.read_text())["evaluations"]) == 1

    again = blind.run_blind(_fake(calls), hashes, command="cell eval --blind --force-again", record_path=record,
                            force_again=True)
    assert again["look"] == 2 and again["second_look"] is True
    other = blind.run_blind(_fake(calls), {**hashes, "detector": "c" * 64}, command="cell eval --blind",
                            record_path=record)
    assert other["look"] == 1 and other["second_look"] is False
    assert len(json.loads(record.read_text())["evaluations"]) == 3


def _fails_on_the_second(error: Exception, metrics: dict[str, Any]) -> Any:
    """An evaluation that gives ``metrics`` for the first reserved set and raises ``error`` at the second."""
    def evaluate(s: blind.ReservedSet) -> dict[str, Any]:
        if s is blind.RESERVED[1]:
            raise error
        return {"metrics": metrics}
    return evaluate


def test_a_look_that_fails_half_way_is_recorded_and_counts(tmp_path: Path) -> None:
    record = tmp_path / "blind.json"
    hashes = {"detector": "d" * 64}
    fails_on_the_second = _fails_on_the_second(RuntimeError("out of memory"), {})
    with pytest.raises(RuntimeError):
        blind.run_blind(fails_on_the_second, hashes, command="cell eval --blind", record_path=record)
    (entry,) = json.loads(record.read_text())["evaluations"]
    assert entry["complete"] is False and list(entry["figures"]) == [blind.RESERVED[0].name]
    with pytest.raises(blind.AlreadyEvaluatedError):
        blind.run_blind(_fake([]), hashes, command="cell eval --blind", record_path=record)


def test_weights_are_named_by_the_sha256_of_their_files(tmp_path: Path) -> None:
    (tmp_path / "d.pt").write_bytes(b"detector")
    (tmp_path / "s.pt").write_bytes(b"segmenter")
    h = blind.weight_hashes({"segmenter": tmp_path / "s.pt", "detector": tmp_path / "d.pt"})
    assert list(h) == ["detector", "segmenter"]
    assert h["detector"] == hashlib.sha256(b"detector").hexdigest()
    assert h["detector"] != h["segmenter"]


def test_cell_eval_blind_refuses_weights_already_recorded_without_rendering(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from cell.vision_worker.models.shipped import shipped_path, verifier_ships

    def no_render(*args: object, **kwargs: object) -> None:
        raise AssertionError("a reserved set was rendered")

    monkeypatch.setattr("cell.run.dataset.make_dataset", no_render)
    kinds = ["detector", "segmenter"] + (["verifier"] if verifier_ships() else [])
    hashes = blind.weight_hashes({k: shipped_path(k) for k in kinds})
    record = tmp_path / "blind.json"
    record.write_text(json.dumps({"protocol": blind.NOTE, "evaluations": [
        {"date": "2026-12-18", "command": "cell eval --blind", "models": hashes, "look": 1, "figures": {}}]}))
    passed = _acceptance_file(tmp_path, hashes)
    assert blind_command(CellConfig(), EvalOptions(blind=True), record=record, acceptance=passed) == 2
    assert "--force-again" in capsys.readouterr().err
    assert blind_command(CellConfig(), EvalOptions(blind=True, data=str(tmp_path)), record=record) == 2
    assert "takes no --data" in capsys.readouterr().err
    for asked in (EvalOptions(blind=True, seed=12), EvalOptions(blind=True, devices=5)):
        assert blind_command(CellConfig(), asked, record=record) == 2  # not silently ignored
        assert "--seed or --devices" in capsys.readouterr().err
    assert len(json.loads(record.read_text())["evaluations"]) == 1


def test_no_file_of_cell_or_tests_but_the_protocols_own_names_a_reserved_seed() -> None:
    own = {ROOT / "cell" / "vision_worker" / "blind.py", Path(__file__).resolve()}
    texts = []
    for top in ("cell", "tests"):
        for path in sorted((ROOT / top).rglob("*")):
            if not path.is_file() or path in own or "__pycache__" in path.parts:
                continue
            try:
                texts.append((path.relative_to(ROOT).as_posix(), path.read_text()))
            except UnicodeDecodeError:  # weights and images: no text to hold a seed
                continue
    assert blind.reserved_in(texts) == []
    assert blind.reserved_in([("x", f"--seed {SEEDS[0]} "), ("y", f"{SEEDS[0]}0")]) == ["x"]


def test_the_twin_belts_of_run_record_and_plant_refuse_a_reserved_seed(tmp_path: Path,
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    from cell.run.twin import SimOptions, make_scene
    from cell.run.vision import twin_scene

    seed = str(SEEDS[0])
    assert main(["run", "--sim", "--lockstep", "--devices", "3", "--seed", seed, "--out", str(tmp_path / "r")]) == 2
    assert main(["record", "--out", str(tmp_path / "belt.lines"), "--devices", "3", "--seed", seed]) == 2
    assert main(["plant", "twin", "--devices", "3", "--seed", seed, "--control", str(tmp_path / "c.sock")]) == 2
    err = capsys.readouterr().err
    assert err.count("0019-blind-protocol.md") == 3
    assert not list(tmp_path.iterdir())
    with pytest.raises(blind.ReservedSeedError):
        twin_scene(3, SEEDS[1])  # `cell vision --lines twin`, `cell bench vision`: said as a ValueError
    with pytest.raises(blind.ReservedSeedError):
        make_scene(SimOptions(devices=3, seed=SEEDS[2]))


def test_the_vision_bench_refuses_a_reserved_seed(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "vision", "--devices", "3", "--seed", str(SEEDS[0])]) == 2
    assert "0019-blind-protocol.md" in capsys.readouterr().err


def test_cell_eval_blind_runs_the_shipped_models_and_records_them(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """The real evaluation's plumbing, on a tiny set that is not reserved (the reserved ones are never read
    here)."""
    tiny = blind.ReservedSet("tiny", 11, 3)
    assert tiny.seed not in blind.RESERVED_SEEDS
    record = tmp_path / "blind.json"
    passed = _acceptance_file(tmp_path, _shipped_hashes())
    assert blind_command(CellConfig(), EvalOptions(blind=True), record=record, sets=[tiny], acceptance=passed) == 0
    (entry,) = json.loads(record.read_text())["evaluations"]
    assert entry["look"] == 1 and set(entry["models"]) >= {"detector", "segmenter"}
    assert entry["code_version"]["commit"]
    f = entry["figures"]["tiny"]
    counts = f["device_counts"]
    assert (f["seed"], f["devices"]) == (11, 3) and sum(counts.values()) == 3
    assert set(f["metrics"]["precision"]) == {"all", "cylindrical", "pouch", "button", "other"}
    assert "tiny (3 devices)" in capsys.readouterr().out
    assert blind_command(CellConfig(), EvalOptions(blind=True), record=record, sets=[tiny], acceptance=passed) == 2


def _shipped_hashes() -> dict[str, str]:
    from cell.vision_worker.models.shipped import shipped_path, verifier_ships

    kinds = ["detector", "segmenter"] + (["verifier"] if verifier_ships() else [])
    return blind.weight_hashes({k: shipped_path(k) for k in kinds})


def _figures(mr: float = 1.0, map50: float = 0.95, tpr: float = 1.0, fpr: float = 0.0, iou: float = 0.99,
             button_mr: float = 1.0) -> dict[str, Any]:
    per = {"all": mr, "cylindrical": 1.0, "pouch": 1.0, "button": button_mr, "other": 1.0}
    return {"modified_recall": per, "map50": {"all": map50}, "device": {"tpr": tpr, "fpr": fpr}, "mask_iou": iou}


def _acceptance_file(tmp_path: Path, hashes: dict[str, str], **figures: float) -> Path:
    path = tmp_path / "eval-seed60606-100devices.json"
    path.write_text(json.dumps({**_figures(**figures), "models": hashes, "set": blind.ACCEPTANCE_SET}))
    return path


def test_a_blind_look_waits_for_issue_6s_acceptance_figures_of_the_same_weights(tmp_path: Path) -> None:
    hashes = {"detector": "a" * 64, "segmenter": "b" * 64}
    assert blind.acceptance_refusal(hashes, tmp_path / "none.json").startswith("no figures of issue #6")
    assert blind.acceptance_refusal(hashes, _acceptance_file(tmp_path, hashes)) == ""
    other = _acceptance_file(tmp_path, {"detector": "c" * 64, "segmenter": "b" * 64})
    assert "other weights" in blind.acceptance_refusal(hashes, other)
    belt = tmp_path / "belt.json"
    belt.write_text(json.dumps({**_figures(), "models": hashes, "set": {**blind.ACCEPTANCE_SET, "seed": 4201}}))
    assert "another belt" in blind.acceptance_refusal(hashes, belt)
    short = blind.acceptance_refusal(hashes, _acceptance_file(tmp_path, hashes, map50=0.927))
    assert "mAP50 >= 0.93 = 0.927" in short and "not shippable" in short
    assert "Modified Recall (button) >= 0.90 = 0.8" in blind.acceptance_refusal(
        hashes, _acceptance_file(tmp_path, hashes, button_mr=0.8))
    assert "device FPR <= 0.05 = 0.06" in blind.acceptance_refusal(hashes, _acceptance_file(tmp_path, hashes, fpr=0.06))
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert "is not JSON" in blind.acceptance_refusal(hashes, bad)


def test_cell_eval_blind_refuses_before_rendering_when_issue_6s_figures_are_missing_or_short(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    def no_render(*args: object, **kwargs: object) -> None:
        raise AssertionError("a reserved set was rendered")

    monkeypatch.setattr("cell.run.dataset.make_dataset", no_render)
    record = tmp_path / "blind.json"
    assert blind_command(CellConfig(), EvalOptions(blind=True), record=record,
                         acceptance=tmp_path / "none.json") == 2
    assert "cell eval --devices 100 --seed 60606 --json" in capsys.readouterr().err
    short = _acceptance_file(tmp_path, _shipped_hashes(), tpr=0.985)
    assert blind_command(CellConfig(), EvalOptions(blind=True), record=record, acceptance=short) == 2
    assert "device TPR >= 0.99 = 0.985" in capsys.readouterr().err
    assert not record.exists()


def test_the_shipped_models_figures_on_issue_6s_set_are_theirs_and_meet_it() -> None:
    """Shipping new weights means running issue #6's set on them (into the shipped directory) before anything
    else; this fails until that is done."""
    assert blind.acceptance_refusal(_shipped_hashes()) == ""


def test_cell_eval_json_names_the_weights_and_the_belt_it_measured(tmp_path: Path) -> None:
    out = tmp_path / "eval.json"
    assert main(["eval", "--devices", "3", "--seed", "11", "--json", str(out), "--png", str(tmp_path / "s.png")]) == 0
    j = json.loads(out.read_text())
    assert j["models"] == _shipped_hashes()
    assert j["set"] == {**blind.ACCEPTANCE_SET, "seed": 11, "devices": 3}
    assert {"modified_recall", "map50", "device", "mask_iou"} <= set(j)


def test_a_look_that_stopped_half_way_resumes_with_only_the_sets_it_had_not_reached(tmp_path: Path) -> None:
    record = tmp_path / "blind.json"
    hashes = {"detector": "e" * 64}
    fails_on_the_second = _fails_on_the_second(ValueError("lam value too large"), {"first": True})
    with pytest.raises(ValueError):
        blind.run_blind(fails_on_the_second, hashes, command="cell eval --blind", record_path=record)
    calls: list[str] = []
    entry = blind.run_blind(_fake(calls), hashes, command="cell eval --blind --resume", record_path=record,
                            resume=True, today="2026-12-19")
    assert calls == [s.name for s in blind.RESERVED[1:]]  # the first set is not evaluated again
    assert entry["complete"] is True and entry["look"] == 1
    assert entry["figures"][blind.RESERVED[0].name]["metrics"] == {"first": True}
    assert entry["resumed"][0]["date"] == "2026-12-19"
    assert entry["resumed"][0]["sets_done_before"] == [blind.RESERVED[0].name]
    assert len(json.loads(record.read_text())["evaluations"]) == 1
    with pytest.raises(ValueError, match="no unfinished"):  # nothing left to resume
        blind.run_blind(_fake([]), hashes, command="cell eval --blind --resume", record_path=record, resume=True)
