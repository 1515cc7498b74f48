"""A line of two robots in the simulated cell: the emulated cable carries both robots' slaves, each robot has
its MuJoCo twin, and the belt's devices go from the first twin to the second (decision 0029)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cell.cli import main
from cell.config import CellConfig
from cell.config.line import with_robots
from cell.ledger import open_store
from cell.ledger.store import rows_of
from cell.run.sim import run_sim
from cell.run.twin import SimOptions
from cell.sim.ethercat.netns import can_make_networks

_CAN, _WHY = can_make_networks()


@pytest.mark.skipif(not _CAN, reason=f"needs a network namespace: {_WHY}")
@pytest.mark.timeout(900)
def test_two_robots_on_a_fast_belt_remove_every_battery_device_sharing_them(
        tmp_path: Path, onnx_cache: None, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = with_robots(CellConfig(), 2)
    opts = SimOptions(devices=24, seed=3, lockstep=True, belt_speed_m_s=0.7, spacing_mm=300.0,
                      out=str(tmp_path / "run"), progress=False, hmi=False)
    report = run_sim(cfg, opts)
    assert report["run"]["transport"] == "soem+emulator"
    assert report["battery_devices"] >= 12  # about 98 a minute at 0.7 m/s: more than one robot can take
    assert report["removed"] == report["battery_devices"], report["missed_devices"]
    assert report["false_picks"] == 0
    plant = json.loads((tmp_path / "run" / "plant.json").read_text())
    assert all(n > 0 for n in plant["removed_by_robot"]), plant["removed_by_robot"]
    assert sum(plant["removed_by_robot"]) == report["removed"]
    ledger = tmp_path / "run" / "ledger.sqlite"
    store = open_store(str(ledger))
    try:
        ends = rows_of(store, "job_ends", report["run_id"])
    finally:
        store.close()
    final = [e for e in ends if e["outcome"] != "passed"]
    assert len(final) == report["controller"]["counters"]["jobs_seen"]  # one end per job
    assert len({e["job_id"] for e in final}) == len(final)
    for e in ends:
        if e["outcome"] == "passed":
            assert e["robot"] == 0 and any(f["job_id"] == e["job_id"] and f["robot"] == 1 for f in final)
    assert main(["ledger", "summary", "--ledger", str(ledger), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["removed"] == report["removed"]
    assert summary["by_robot"]["1"]["picked"] > 0 and summary["by_robot"]["2"]["picked"] > 0
