"""`cell run --sim --lockstep` end to end: SOEM over the emulated cable, the plant twin with MuJoCo, the X-ray
twin, the vision worker process and the controller — every battery device removed, no battery-free one."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from cell.cli import main
from cell.config import CellConfig
from cell.ledger import open_store
from cell.ledger.store import rows_of
from cell.run.report import format_report
from cell.run.sim import run_sim
from cell.run.twin import SimOptions
from cell.sim.ethercat.netns import can_make_networks

_CAN, _WHY = can_make_networks()



@pytest.mark.skipif(not _CAN, reason=f"needs a network namespace: {_WHY}")
@pytest.mark.timeout(900)
def test_a_lockstep_run_through_the_emulated_network_and_mujoco_removes_every_battery_device(
        tmp_path: Path, onnx_cache: None, capsys: pytest.CaptureFixture[str]) -> None:
    opts = SimOptions(devices=12, seed=3, lockstep=True, out=str(tmp_path / "run"), progress=False, hmi=False)
    report = run_sim(CellConfig(), opts)
    assert report["run"]["transport"] == "soem+emulator"
    assert report["devices"] == 12
    assert report["battery_devices"] >= 4
    assert report["removed"] == report["battery_devices"], report["missed_devices"]
    assert report["false_picks"] == 0
    assert report["alarms"] == []  # a clean run raises none
    assert report["grip_error_rms_mm"] is not None and report["grip_error_rms_mm"] < 10.0
    assert report["tracking_error_rms_mm"] < 5.0
    on_disk = json.loads((tmp_path / "run" / "report.json").read_text())
    for key in ("devices", "battery_devices", "removed", "missed", "false_picks", "picks_per_minute",
                "grip_error_rms_mm", "tracking_error_rms_mm", "cycle"):
        assert key in on_disk
    assert {"late_p50_us", "late_p99_us", "overruns"} <= set(on_disk["cycle"])
    for plot in ("trajectory", "eef", "xray_windows"):
        assert Path(report["plots"][plot]).stat().st_size > 10_000
    # the ledger: one truth row per device that entered the scanner, one end per job the controller took,
    # and `cell ledger` gives the report's figures
    ledger = tmp_path / "run" / "ledger.sqlite"
    store = open_store(str(ledger))
    try:
        assert len(rows_of(store, "twin_devices", report["run_id"])) == report["devices"]
        assert len(rows_of(store, "job_ends", report["run_id"])) == report["controller"]["counters"]["jobs_seen"]
    finally:
        store.close()
    assert main(["ledger", "summary", "--ledger", str(ledger), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["run_id"] == report["run_id"]
    for key in ("devices", "battery_devices", "removed", "missed", "false_picks"):
        assert summary[key] == report[key], key


@pytest.mark.timeout(600)
def test_without_a_network_the_same_cell_runs_behind_the_fake_bus_says_so_and_reports_its_alarms(
        tmp_path: Path, onnx_cache: None) -> None:
    import io

    log = io.StringIO()
    opts = SimOptions(devices=4, seed=3, lockstep=True, out=str(tmp_path / "run"), progress=False, hmi=False,
                      network=False)
    base = CellConfig()  # a twin whose flat field is 30 h old (it does not drift: the images are the same)
    cfg = dataclasses.replace(base, detector=dataclasses.replace(base.detector, flat_field_age_h=30.0))
    report = run_sim(cfg, opts, log=log)
    assert report["run"]["transport"] == "fake bus"
    assert "in-process fake bus" in log.getvalue()
    assert report["devices"] == 4
    assert report["removed"] == report["battery_devices"] > 0
    assert report["false_picks"] == 0
    # the worker said how old its flat field is; the controller raised the alarm, and the report lists it
    assert [(a["alarm"], a["event"]) for a in report["alarms"]] == [("calibration stale", "raised")]
    assert 0.0 <= report["alarms"][0]["t_s"] < 30.0  # seconds into the run, not the controller clock's reading
    assert "alarm raised                 calibration stale " in format_report(report)
