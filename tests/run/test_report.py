"""The run report's accounting of the twin's truth (`cell.run.report.record_truth`): every device that entered
the scanner gets the job that named it and, for a battery device not in the bin, the reason."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cell.ledger.store import open_store, rows_of
from cell.run.report import record_truth

RUN = "cell-1-test"


def _device(device_id: int, kind: str, battery: bool, s: float, y: float, size: tuple[float, float],
            outcome: str, gripped: bool) -> dict[str, Any]:
    return {"device_id": device_id, "kind": kind, "has_battery": battery, "scanned": True, "outcome": outcome,
            "gripped_at_s": 12.0 if gripped else None, "scene_s_mm": s, "y_mm": y, "length_mm": size[0],
            "width_mm": size[1]}


def test_a_job_on_a_key_fob_under_a_cable_names_the_fob_and_says_the_cable_was_lifted(tmp_path: Path) -> None:
    """Seed 11 with touching devices: the job lay on the fob's centre, inside the box of a cable lying over
    it (listed first), and the suction took the cable. The job is the fob's; the fob was not detected-missed
    but missed because another device was lifted."""
    store = open_store(str(tmp_path / "ledger.sqlite"))
    cable = _device(102, "cable", False, 25441.0, 621.0, (300.0, 10.0), "in bin", True)
    fob = _device(101, "key_fob", True, 25502.5, 620.5, (58.0, 40.0), "passed", False)
    phone = _device(7, "phone", True, 3000.0, 300.0, (150.0, 70.0), "in bin", True)
    dropped = _device(8, "power_bank_18650", True, 5000.0, 300.0, (100.0, 50.0), "on belt", True)
    store.insert("devices", [(RUN, "w", 1, 1, 70, 1, 1, 25503.0, 620.0, 58.0, 40.0, 0.0, 1, 0.9, "button", None),
                             (RUN, "w", 2, 1, 5, 1, 1, 3001.0, 300.0, 150.0, 70.0, 0.0, 1, 0.9, "pouch", None),
                             (RUN, "w", 3, 1, 6, 1, 1, 5000.0, 301.0, 100.0, 50.0, 0.0, 1, 0.9, "cylindrical", None)])
    store.insert("job_ends", [(RUN, 70, 70, 0, "picked", None, 1, 0.8), (RUN, 5, 5, 0, "picked", None, 1, 0.5),
                              (RUN, 6, 6, 0, "picked", None, 1, 0.6)])
    missed = record_truth(store, RUN, [cable, fob, phone, dropped])
    rows = {r["device_id"]: r for r in rows_of(store, "twin_devices", RUN)}
    store.close()
    assert rows[101]["job_id"] == 70 and rows[102]["job_id"] is None and rows[7]["job_id"] == 5
    assert {m["device_id"]: m["reason"] for m in missed} == {101: "another device lifted", 8: "dropped"}


def test_the_report_gives_alarm_times_from_the_controller_s_start_not_its_clock_s_reading(tmp_path: Path) -> None:
    from cell.ledger.rows import process_row
    from cell.run.report import run_alarms

    store = open_store(str(tmp_path / "ledger.sqlite"))
    origin = 18_224_345_564_069  # a wall-clock controller's monotonic clock at its start (5 h after boot)
    store.insert("processes", [process_row(RUN, "controller", "cell-1", "wall", origin)])
    store.insert("alarm_events", [(RUN, 1, origin + 1_030_000_000, "watchdog", "raised", "a stall", "controller"),
                                  (RUN, 2, origin + 1_031_000_000, "watchdog", "cleared", "a stall", "controller")])
    store.commit()
    alarms = run_alarms(store, RUN)
    store.close()
    assert [(a["t_s"], a["event"]) for a in alarms] == [(1.03, "raised"), (1.031, "cleared")]
