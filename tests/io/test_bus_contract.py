"""The bus contract, run against the fake bus and against real SOEM talking to the slave emulator.

The emulated backend creates a network namespace with a veth pair, starts the emulator in it and runs
the pysoem master here; it needs root (CI runs as root) and is skipped, with the reason, elsewhere.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterator

import pytest

from cell.io.cell_io import CellIo
from cell.io.ethercat.bus import Bus, BusState, ExchangeResult, LayoutError
from cell.io.ethercat.cia402 import DriveState, Goal, decode_statusword
from cell.io.ethercat.fake.chain import slave_models
from cell.io.ethercat.fake.drive_model import ERR_OVERCURRENT
from cell.io.ethercat.fake.fake_bus import FakeBus
from cell.io.ethercat.slaves import chain_specs
from cell.io.ethercat.supervisor import BusSupervisor, RecoveryState
from cell.io.links.jobs import FakeJobQueue
from cell.motion.belt import BeltTracker
from cell.sim.ethercat.netns import can_make_networks
from cell.states.controller import Controller
from cell.states.machine import PickCycle
from tests.io.bus_harness import Harness, make_harness

_CAN, _WHY = can_make_networks()
# Both backends run the slaves in lockstep with the cycles (the emulated one through the emulator's `tick`,
# see tests/io/bus_harness.py), so no outcome here depends on how this shared VM schedules the processes, and
# no test is repeated on failure, but the one that measures wall-clock cycle lengths by nature.
BACKENDS = ["fake", pytest.param("emulated", marks=pytest.mark.skipif(not _CAN, reason=_WHY))]


@pytest.fixture(params=BACKENDS)
def harness(request: pytest.FixtureRequest) -> Iterator[Harness]:
    with make_harness(request.param) as h:
        yield h


def _enable(h: Harness, io: CellIo, max_cycles: int = 100) -> None:
    for d in io.drives:
        d.command(Goal.ENABLED, None)
    for _ in range(max_cycles):
        h.cycle(io)
        if all(d.enabled for d in io.drives):
            return
    pytest.fail(f"drives did not enable: {[d.state.name for d in io.drives]}")


def test_bus_walks_its_lifecycle(harness: Harness) -> None:
    bus = harness.bus
    assert bus.state is BusState.UNCONFIGURED
    assert bus.exchange()[0] is ExchangeResult.NOT_ACTIVE
    found = bus.configure()
    assert [s.name for s in found] == ["ELP-EC400S"] * 3 + ["EL1859", "EL5101"]
    assert bus.state is BusState.INACTIVE
    assert bus.expected_wkc == 15
    bus.activate()
    assert bus.state is BusState.ACTIVE
    assert {r for r, _ in harness.cycle(None, 20)} == {ExchangeResult.OK}
    bus.deactivate()
    assert bus.state is BusState.INACTIVE
    bus.close()
    assert bus.state is BusState.UNCONFIGURED


def test_bring_up_sets_csp_mode_and_reads_the_drive_scaling(harness: Harness) -> None:
    io = harness.bring_up()
    for pos in (1, 2, 3):
        assert harness.bus.sdo_read(pos, 0x6060, 0) == b"\x08"
        assert int.from_bytes(harness.bus.sdo_read(pos, 0x608F, 1), "little") == 10000
    assert all("10000 counts per motor turn" in n for n in io.scaling_notes)
    with pytest.raises(Exception, match="0x06020000"):
        harness.bus.sdo_read(1, 0x2FFF, 0)


def test_three_drives_enable_and_follow_a_csp_ramp(harness: Harness) -> None:
    io = harness.bring_up()
    _enable(harness, io)
    start = [d.actual_rad for d in io.drives]
    rate = 0.5  # rad/s at the arm
    n = 400
    period = harness.cfg.cycle.period_s
    for k in range(1, n + 1):
        for j, d in enumerate(io.drives):
            d.command(Goal.ENABLED, start[j] + rate * k * period)
        harness.cycle(io)
    for j, d in enumerate(io.drives):
        moved = d.actual_rad - start[j]
        assert moved == pytest.approx(rate * n * period, abs=0.02)  # lags by a few ms of travel at most
        assert d.enabled and not d.faulted
    for _ in range(200):
        harness.cycle(io)
    for j, d in enumerate(io.drives):
        assert d.actual_rad == pytest.approx(start[j] + rate * n * period, abs=1e-3)


def test_suction_output_is_read_back_and_the_vacuum_needs_an_item(harness: Harness) -> None:
    io = harness.bring_up()
    harness.cycle(io, 5)
    assert not io.valve_feedback.get() and not io.vacuum.get()
    io.valve.set(True)
    harness.cycle(io, 10)
    assert io.valve_feedback.get()
    assert not io.vacuum.get()  # nothing seals the cup
    harness.seal(True)
    harness.cycle(io, 80)
    assert io.vacuum.get()
    io.valve.set(False)
    harness.cycle(io, 5)
    assert not io.valve_feedback.get() and not io.vacuum.get()


def test_encoder_counts_the_moving_belt(harness: Harness) -> None:
    io = harness.bring_up()
    harness.cycle(io, 3)
    before = io.encoder.count()
    harness.set_belt_speed(350.0)
    harness.cycle(io, 200)
    moved = io.encoder.count() - before
    expected = 350.0 * 10.0 * 200 * harness.cfg.cycle.period_s  # mm/s × counts/mm × s
    assert moved == pytest.approx(expected, rel=0.02)  # the belt runs on the slaves' clock: 200 periods
    assert moved > 0


def test_drive_fault_leaves_the_bus_up_and_a_reset_recovers_it(harness: Harness) -> None:
    io = harness.bring_up()
    _enable(harness, io)
    harness.drive_fault(2, ERR_OVERCURRENT)
    harness.cycle(io, 20)
    assert io.drives[1].faulted and io.drives[1].error_code == ERR_OVERCURRENT
    assert io.drives[0].enabled and io.drives[2].enabled
    assert harness.bus.state is BusState.ACTIVE
    io.drives[1].command(Goal.FAULT_RESET)
    for _ in range(20):
        harness.cycle(io)
        if io.drives[1].state is DriveState.SWITCH_ON_DISABLED:
            break
    assert io.drives[1].state is DriveState.SWITCH_ON_DISABLED and io.drives[1].error_code == 0
    _enable(harness, io)


def test_a_burst_of_lost_frames_up_to_the_limit_only_warns(harness: Harness) -> None:
    io = harness.bring_up()
    harness.cycle(io, 10)
    limit = harness.cfg.cycle.bad_wkc_limit
    harness.drop_frames(limit)
    results = [r for r, _ in harness.cycle(io, limit + 10)]
    assert results.count(ExchangeResult.WKC_WARNING) == limit
    assert ExchangeResult.BUS_FAULT not in results
    assert harness.bus.state is BusState.ACTIVE


def test_a_longer_burst_faults_the_bus_until_recovered(harness: Harness) -> None:
    io = harness.bring_up()
    _enable(harness, io)
    limit = harness.cfg.cycle.bad_wkc_limit
    harness.drop_frames(limit + 2)
    results = [r for r, _ in harness.cycle(io, limit + 8)]
    assert ExchangeResult.BUS_FAULT in results
    assert harness.bus.state is BusState.FAULT
    assert results[-1] is ExchangeResult.BUS_FAULT  # stays faulted after the frames come back
    assert harness.bus.recover()
    assert harness.bus.state is BusState.ACTIVE
    assert harness.cycle(io)[0][0] is ExchangeResult.OK


def test_a_removed_slave_faults_the_bus_naming_it(harness: Harness) -> None:
    io = harness.bring_up()
    harness.cycle(io, 5)
    pos = harness.remove_last_slave()
    results = [r for r, _ in harness.cycle(io, harness.cfg.cycle.bad_wkc_limit + 3)]
    assert results[-1] is ExchangeResult.BUS_FAULT
    assert harness.bus.lost_slaves() == [pos]
    assert not harness.bus.recover()
    harness.reconnect()
    assert harness.bus.recover()
    assert harness.bus.lost_slaves() == []
    assert harness.cycle(io)[0][0] is ExchangeResult.OK


def test_a_dead_encoder_trips_the_drives_following_error(harness: Harness) -> None:
    io = harness.bring_up()
    _enable(harness, io)
    harness.freeze(1)
    start = io.drives[0].actual_rad
    for k in range(1, 600):
        io.drives[0].command(Goal.ENABLED, start + 2.0 * k * harness.cfg.cycle.period_s)
        harness.cycle(io)
        if io.drives[0].faulted:
            break
    assert io.drives[0].faulted and io.drives[0].error_code == 0x8611


def test_a_stuck_vacuum_switch_reads_closed_without_suction(harness: Harness) -> None:
    io = harness.bring_up()
    harness.stick(harness.cfg.ethercat.vacuum_input_bit, True)
    harness.cycle(io, 5)
    assert io.vacuum.get() and not io.valve.commanded


def test_a_network_that_differs_from_the_chain_is_refused_listing_every_mismatch(harness: Harness) -> None:
    cfg = harness.cfg
    wrong = dataclasses.replace(cfg, ethercat=dataclasses.replace(
        cfg.ethercat, chain=("el7_drive", "dio", "el7_drive", "el7_drive", "encoder", "dio"),
        drive_product_code=0x1234))
    bus: Bus
    if harness.fake is not None:  # the real network stays as it is; only the expectation changes
        bus = FakeBus(chain_specs(wrong), slave_models(cfg, chain_specs(cfg)), cfg.cycle.period_s)
    else:
        from cell.io.ethercat.soem import SoemBus
        from cell.sim.ethercat.netns import MASTER_IF

        bus = SoemBus(MASTER_IF, chain_specs(wrong), cfg.cycle.period_ns)
    with pytest.raises(LayoutError) as err:
        bus.configure()
    by_position: dict[int, set[str]] = {}
    for m in err.value.mismatches:
        by_position.setdefault(m.position, set()).add(m.what)
    assert by_position == {1: {"product"}, 2: {"vendor", "product"}, 3: {"product"},
                           4: {"vendor", "product"}, 6: {"missing slave"}}
    assert "slave 6: missing slave" in str(err.value)
    assert bus.state is BusState.UNCONFIGURED
    bus.close()


def test_after_a_bus_fault_the_drives_take_a_quick_stop(harness: Harness) -> None:
    io = harness.bring_up()
    _enable(harness, io)
    start = [d.actual_rad for d in io.drives]
    for k in range(1, 150):  # get the arms moving
        for j, d in enumerate(io.drives):
            d.command(Goal.ENABLED, start[j] + 1.0 * k * harness.cfg.cycle.period_s)
        harness.cycle(io)
    harness.drop_frames(harness.cfg.cycle.bad_wkc_limit + 1)
    harness.cycle(io, harness.cfg.cycle.bad_wkc_limit + 1)
    assert harness.bus.state is BusState.FAULT
    # The drives held their last setpoint while the frames were lost; now the cell quick-stops them
    # (the frames flow again) and they end disabled, at rest, where they stood.
    held = [d.actual_rad for d in io.drives]
    io.quick_stop_all()
    for _ in range(100):
        harness.cycle(io)
        if all(d.state is DriveState.SWITCH_ON_DISABLED for d in io.drives):
            break
    assert all(d.state is DriveState.SWITCH_ON_DISABLED for d in io.drives)
    assert [d.actual_rad for d in io.drives] == pytest.approx(held, abs=0.01)
    assert all(abs(d.velocity_rad_s) < 1e-3 for d in io.drives)


def test_inputs_are_readable_while_inactive(harness: Harness) -> None:
    harness.bus.configure()
    results = harness.cycle(None, 5)
    assert {r for r, _ in results} == {ExchangeResult.OK}
    from cell.io.ethercat.slaves import El7Inputs

    inputs = harness.bus.slaves[0].inputs
    assert isinstance(inputs, El7Inputs)
    assert decode_statusword(inputs.statusword) is DriveState.SWITCH_ON_DISABLED
    assert harness.bus.state is BusState.INACTIVE


@pytest.mark.skipif(not _CAN, reason=_WHY)
def test_a_pdo_read_back_cut_short_on_the_wire_makes_the_bring_up_start_again() -> None:
    # SOEM reads each slave's PDO mapping back over the mailbox; a reply that is lost there shortens the
    # mapping without an error. The bring-up must notice the size and start again, not refuse the network.
    with make_harness("emulated") as h:
        h._send(cmd="fail_mapping_reads", position=1, reads=1)
        io = h.bring_up()
        master = h.bus._master  # type: ignore[attr-defined]
        assert [len(s.input) for s in master.slaves] == [spec.input_bytes for spec in chain_specs(h.cfg)]
        assert h.cycle(io)[0][0] is ExchangeResult.OK


@pytest.mark.skipif(not _CAN, reason=_WHY)
def test_a_pdo_read_back_that_stays_short_is_refused_naming_the_slave() -> None:
    with make_harness("emulated") as h:
        h._send(cmd="fail_mapping_reads", position=1, reads=3)  # one per bring-up attempt
        with pytest.raises(LayoutError, match="slave 1: process data size"):
            h.bus.configure()


@pytest.mark.skipif(not _CAN, reason=_WHY)
def test_a_network_where_no_slave_answers_is_tried_again_then_refused_listing_every_slave() -> None:
    with make_harness("emulated") as h:
        h._send(cmd="silent", on=True)
        with pytest.raises(LayoutError) as err:
            h.bus.configure()
        assert str(err.value).count("missing slave") == len(h.cfg.ethercat.chain)
        h._send(cmd="silent", on=False)  # the link came up after all: a fresh bring-up finds every slave
        h.bus.configure()
        assert h.bus.state is BusState.INACTIVE


class _Cell:
    """The controller on the harness's bus with a started bus supervisor, cycled by the test as fast as it
    goes (the slaves in lockstep with it); the length of each cycle during a recovery, and the states."""

    def __init__(self, h: Harness, io: CellIo, supervisor: BusSupervisor) -> None:
        self.h = h
        self.tracker = BeltTracker.from_config(h.cfg)
        self.machine = PickCycle(h.cfg, FakeJobQueue(8), self.tracker)
        self.controller = Controller(h.cfg, io, self.machine, self.tracker, supervisor=supervisor)
        self.period_ns = h.cfg.cycle.period_ns
        self.now_ns = time.monotonic_ns()
        self.cycle_ns: list[int] = []  # the cycles during which the supervisor was recovering
        self.results: list[ExchangeResult] = []
        self.states: list[str] = []

    def run_until(self, done: Callable[[], bool], wall_s: float, action: Callable[[], None] | None = None,
                  action_at_s: float = 0.0) -> bool:
        """Cycle until ``done()`` or ``wall_s`` seconds; ``action`` runs once, ``action_at_s`` seconds in."""
        c = self.controller
        t0 = time.monotonic()
        while not done():
            if time.monotonic() - t0 > wall_s:
                return False
            if action is not None and time.monotonic() - t0 >= action_at_s:
                action()
                action = None
            self.now_ns += self.period_ns
            recovering = c.supervisor.state is RecoveryState.RECOVERING
            a = time.perf_counter_ns()
            self.h.tick()
            c.read(self.now_ns)
            c.update(self.now_ns)
            c.write(self.now_ns)
            if recovering or c.supervisor.state is RecoveryState.RECOVERING:
                self.cycle_ns.append(time.perf_counter_ns() - a)
            self.results.append(c.last_result)
            if not self.states or self.states[-1] != self.machine.state:
                self.states.append(self.machine.state)
        return True


# Wall clock by nature: it measures how long cycles take while another thread recovers the bus, and a stall
# of this shared VM (up to 156 ms measured, decision 0005) lengthens a cycle whatever the code does.
@pytest.mark.flaky(reruns=2, reruns_delay=1)
def test_a_faulted_bus_recovers_after_an_operator_reset_without_the_cycle_ever_blocking(harness: Harness) -> None:
    # A slave drops off the line: the bus faults, the cell faults. The operator resets while it is still off;
    # it comes back 0.5 s later. The supervisor's thread brings the bus back (on the fake bus every recover()
    # call also takes 0.5 s, as a real network's reconfiguration may) while the cycle keeps its beat: it
    # exchanges nothing while the supervisor holds the bus, homing waits, and then the cell homes to idle.
    io = harness.bring_up()
    with BusSupervisor(harness.bus, retry_s=0.02) as supervisor:
        cell = _Cell(harness, io, supervisor)
        assert cell.run_until(lambda: cell.machine.state == "idle", 20.0), cell.states
        harness.remove_last_slave()
        assert cell.run_until(lambda: cell.machine.state == "fault", 2.0), cell.states
        assert "EtherCAT bus fault" in cell.machine.fault_reason
        assert harness.bus.state is BusState.FAULT
        if harness.fake is not None:
            harness.fake.slow_recovery(0.5)
        assert cell.machine.operator("reset") == (True, "")
        cell.cycle_ns.clear()
        cell.states.clear()
        t_reset = time.monotonic()
        assert cell.run_until(lambda: cell.machine.state == "idle", 20.0, action=harness.reconnect,
                              action_at_s=0.5), (cell.states, cell.machine.fault_reason, supervisor.reason)
        wall_s = time.monotonic() - t_reset
    assert cell.states == ["homing", "idle"]  # homing waited for the bus, never failed back to fault
    assert supervisor.state is RecoveryState.OK and supervisor.recoveries == 1
    assert harness.bus.state is BusState.ACTIVE and harness.bus.lost_slaves() == []
    recovery_s = supervisor.last_recovery_s
    assert 0.5 <= recovery_s < wall_s
    if harness.fake is not None:  # each slow recover() holds the bus 0.5 s: the cycle ran on meanwhile
        assert supervisor.busy_exchanges > 0 and ExchangeResult.BUS_BUSY in cell.results
    longest_s = max(cell.cycle_ns) * 1e-9
    print(f"{harness.kind}: recovery {recovery_s:.3f} s in {supervisor.attempts} attempt(s), longest of "
          f"{len(cell.cycle_ns)} cycles meanwhile {longest_s * 1e3:.2f} ms, {supervisor.busy_exchanges} found the "
          "bus held")
    assert longest_s < recovery_s / 10, (longest_s, recovery_s)
