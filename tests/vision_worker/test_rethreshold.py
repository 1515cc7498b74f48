"""The pair's threshold chosen again on development sets: the val rule on the pair's own device scores, written
into the verifier's manifest (the worker then uses it), the val split's choice kept beside it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cell.vision_worker.models.shipped import device_score_threshold
from cell.vision_worker.training.rethreshold import main, read_device_scores, rethreshold
from cell.vision_worker.training.threshold import choose_device_threshold


def _rows(path: Path, battery: list[float], free: list[float]) -> Path:
    rows = [{"device_id": i, "contains_battery": True, "top_score": s} for i, s in enumerate(battery)]
    rows += [{"device_id": 100 + i, "contains_battery": False, "top_score": s} for i, s in enumerate(free)]
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def _verifier_run(tmp_path: Path, threshold: float = 0.124) -> Path:
    run = tmp_path / "ver"
    run.mkdir()
    (run / "verifier.pt").write_bytes(b"weights")
    (run / "manifest.json").write_text(json.dumps({
        "kind": "verifier", "device_threshold": {"threshold": threshold, "split": "val", "score": "verified"},
        "device_score_threshold": threshold}))
    return run / "verifier.pt"


def test_the_threshold_is_the_cost_rule_on_the_development_scores_and_the_worker_reads_it(tmp_path: Path) -> None:
    battery = [0.9, 0.8, 0.75, 0.6, 0.55, 0.5, 0.45, 0.42, 0.4, 0.35]
    free = [0.0, 0.01, 0.02, 0.05, 0.1, 0.12, 0.14, 0.16, 0.2, 0.3]
    a = _rows(tmp_path / "a.jsonl", battery[:5], free[:5])
    b = _rows(tmp_path / "b.jsonl", battery[5:], free[5:])
    ver = _verifier_run(tmp_path)
    chosen = rethreshold(ver, [a, b])
    assert chosen == choose_device_threshold(battery + free, [True] * 10 + [False] * 10)  # the same rule
    assert 0.3 < chosen.threshold <= 0.35 and chosen.missed == 0 and chosen.flagged_free == 0
    m = json.loads((ver.parent / "manifest.json").read_text())
    assert m["device_threshold"]["split"] == "development" and m["device_threshold"]["score"] == "verified"
    assert m["device_threshold"]["device_scores"] == [str(a), str(b)]
    assert m["val_device_threshold"]["threshold"] == 0.124 and m["val_device_threshold"]["split"] == "val"
    assert device_score_threshold(ver) == chosen.threshold  # what the worker decides at
    rethreshold(ver, [a])  # again: the val entry stays the first one
    assert json.loads((ver.parent / "manifest.json").read_text())["val_device_threshold"]["threshold"] == 0.124


def test_a_bad_device_score_file_is_refused_with_its_line_and_the_manifest_is_left_alone(tmp_path: Path,
                                                                                       capsys: pytest.CaptureFixture[str]
                                                                                       ) -> None:
    ver = _verifier_run(tmp_path)
    before = (ver.parent / "manifest.json").read_text()
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"contains_battery": true, "top_score": 0.5}\n{"contains_battery": "yes", "top_score": 0.2}\n')
    with pytest.raises(ValueError, match=r"bad.jsonl:2: contains_battery is 'yes'"):
        read_device_scores([bad])
    (tmp_path / "empty.jsonl").write_text("")
    assert main(["--verifier", str(ver), "--device-scores", str(tmp_path / "empty.jsonl")]) == 2
    assert "no device rows" in capsys.readouterr().err
    assert main(["--verifier", str(tmp_path / "none.pt"), "--device-scores", str(bad)]) == 2
    assert (ver.parent / "manifest.json").read_text() == before
