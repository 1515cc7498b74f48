"""`cell eval --robustness`: one belt through five scanners, each recalibrated; the models not retrained."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cell.config import CellConfig
from cell.run.training import SCANNER_VARIANTS, EvalOptions, robustness_command


@pytest.mark.timeout(600)
def test_the_same_belt_is_seen_by_each_scanner_and_each_line_is_reported(tmp_path: Path,
                                                                         capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "robust.json"
    opts = EvalOptions(devices=3, seed=4301, json=str(out), robustness=True, variety=True, touching=0.3)
    assert robustness_command(CellConfig(), opts) == 0
    result = json.loads(out.read_text())
    assert result["material_calibration"] is False  # the configuration's, said in the record and the table
    rows = result["scanners"]
    assert [r["scanner"] for r in rows] == [name for name, _, _ in SCANNER_VARIANTS]
    kv = [r["tube_voltage_kv"] for r in rows]
    he = [r["he_threshold_kev"] for r in rows]
    assert kv == [160.0, 130.0, 190.0, 160.0, 160.0] and he == [60.0, 60.0, 60.0, 50.0, 70.0]
    for r in rows:   # the same three devices under every scanner
        c = r["device_counts"]
        assert c["tp"] + c["fn"] + c["fp"] + c["tn"] == rows[0]["device_counts"]["tp"] + rows[0]["device_counts"][
            "fn"] + rows[0]["device_counts"]["fp"] + rows[0]["device_counts"]["tn"]
    printed = capsys.readouterr().out
    assert all(name in printed for name, _, _ in SCANNER_VARIANTS)
    assert "material_calibration = false" in printed


def test_a_reserved_seed_is_refused() -> None:
    from cell.vision_worker.blind import RESERVED

    assert robustness_command(CellConfig(), EvalOptions(devices=3, seed=RESERVED[0].seed, robustness=True)) == 2
