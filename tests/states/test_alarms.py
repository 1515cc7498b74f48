"""Alarms: raised when their condition starts, cleared when it ends, listed until acknowledged; the
controller raises them from the bus, the drives, the vacuum, the vision worker, the queue and the watchdog,
takes `acknowledge` with the operator audit, and the ledger keeps every change."""

from __future__ import annotations

from pathlib import Path

from cell.io.ethercat.fake.drive_model import ERR_OVERCURRENT
from cell.io.links.endpoint import Command
from cell.ledger.store import SqliteStore, rows_of
from cell.run.assemble import controller_ledger
from cell.run.lockstep import LockstepCell
from cell.sim.lockstep import Device
from cell.states.alarms import AlarmCode, Alarms, Conditions


def test_an_alarm_is_listed_from_its_start_until_it_has_cleared_and_been_acknowledged() -> None:
    a = Alarms()
    a.update(Conditions(drive_fault="arm 2 0x2310"), 1)
    assert a.listed[AlarmCode.DRIVE_FAULT].active and a.unacknowledged == 1
    assert a.acknowledge("drive fault", "hmi:abcd", 2) == (True, "")
    assert a.listed[AlarmCode.DRIVE_FAULT].acked  # acknowledged while active: still listed
    a.update(Conditions(), 3)
    assert AlarmCode.DRIVE_FAULT not in a.listed  # cleared and acknowledged: gone
    assert [(e.event, e.source) for e in a.events] == [("raised", ""), ("acknowledged", "hmi:abcd"), ("cleared", "")]


def test_a_cleared_alarm_waits_for_its_acknowledgement() -> None:
    a = Alarms()
    a.update(Conditions(vision_alive=False), 1)
    a.update(Conditions(vision_alive=True), 2)
    assert not a.listed[AlarmCode.VISION_LOST].active and a.unacknowledged == 1
    assert a.acknowledge(None, "op", 3) == (True, "")
    assert a.listed == {}
    assert a.acknowledge(None, "op", 4) == (False, "no alarm waits for acknowledgement")
    assert a.acknowledge("bus fault", "op", 4) == (False, "no alarm 'bus fault' listed")


def test_overflows_and_watchdog_trips_are_momentary_and_vacuum_counts_misses_in_a_row() -> None:
    a = Alarms(vacuum_after=3)
    a.update(Conditions(overflows=2, watchdog_trips=1, watchdog_reason="5 exchanges late", vacuum_misses_in_row=2), 1)
    assert not a.listed[AlarmCode.QUEUE_OVERFLOW].active and "2 jobs not queued" in a.listed[
        AlarmCode.QUEUE_OVERFLOW].detail
    assert a.listed[AlarmCode.WATCHDOG].detail == "5 exchanges late"
    assert AlarmCode.VACUUM_NEVER_SEALED not in a.listed
    a.update(Conditions(overflows=2, watchdog_trips=1, vacuum_misses_in_row=3), 2)
    assert a.listed[AlarmCode.VACUUM_NEVER_SEALED].active
    assert sum(e.event == "raised" for e in a.events) == 3  # the same counts raise nothing again


class _Operator:
    """A command source that hands out one command when asked to."""

    name = "test operator"

    def __init__(self) -> None:
        self.next: Command | None = None
        self.replies: list[tuple[bool, str]] = []

    def take_command(self, now_ns: int, state: str, fault: str) -> Command | None:
        cmd, self.next = self.next, None
        return cmd

    def reply(self, command: Command, ok: bool, reason: str = "") -> None:
        self.replies.append((ok, reason))


def test_a_drive_fault_raises_its_alarm_and_the_ledger_keeps_it_and_the_acknowledgement(tmp_path: Path) -> None:
    op = _Operator()
    cell = LockstepCell([Device(1, x_mm=-1500.0, y_mm=400.0)], commands=[op])
    ledger = controller_ledger(cell.cfg, cell.parts, str(tmp_path / "l.sqlite"), "run-a", clock="simulated",
                               clock_origin_ns=0)
    assert cell.run_until(lambda: cell.state == "idle", 3.0)
    cell.bus.raise_drive_error(2, ERR_OVERCURRENT)
    assert cell.run_until(lambda: AlarmCode.DRIVE_FAULT in cell.controller.alarms.listed, 1.0)
    assert "0x2310" in cell.controller.alarms.listed[AlarmCode.DRIVE_FAULT].detail
    op.next = Command("acknowledge", {"alarm": "drive fault"}, 1, "hmi:1234abcd")
    cell.run(0.01)
    assert op.replies == [(True, "")]
    op.next = Command("reset", {}, 2)
    assert cell.run_until(lambda: cell.state == "idle", 3.0)
    cell.run(0.2)
    assert AlarmCode.DRIVE_FAULT not in cell.controller.alarms.listed
    assert ledger.close() == 0
    store = SqliteStore(tmp_path / "l.sqlite")
    events = [(r["alarm"], r["event"], r["source"]) for r in rows_of(store, "alarm_events", "run-a")]
    commands = [(r["source"], r["command"], r["state"], r["accepted"]) for r in rows_of(store, "commands", "run-a")]
    store.close()
    assert events == [("drive fault", "raised", ""), ("drive fault", "acknowledged", "hmi:1234abcd"),
                      ("drive fault", "cleared", "")]
    assert commands == [("hmi:1234abcd", "acknowledge", "fault", 1), ("test operator", "reset", "fault", 1)]
