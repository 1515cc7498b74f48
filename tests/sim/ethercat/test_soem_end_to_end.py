"""The acceptance run: real pysoem against the emulated chain in a network namespace, end to end."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from cell.config import CellConfig
from cell.cyclic.realtime import reset_realtime, setup_realtime
from cell.io.cell_io import attach_cell_io
from cell.io.ethercat.bus import BusState, ExchangeResult
from cell.io.ethercat.cia402 import Goal
from cell.io.ethercat.slaves import chain_specs
from cell.sim.ethercat.netns import MASTER_IF, NAMESPACE, EmulatedNetwork, can_make_networks, exists
from tests.io.bus_harness import LOCKSTEP_RECEIVE_TIMEOUT_US

_CAN, _WHY = can_make_networks()
pytestmark = pytest.mark.skipif(not _CAN, reason=_WHY)


def _lockstep_cycle(net, bus, io, n: int) -> list[ExchangeResult]:  # type: ignore[no-untyped-def]
    """``n`` cycles with the slaves in lockstep: each first runs them one period, then exchanges."""
    out = []
    for _ in range(n):
        io.write()
        net.send(cmd="tick", n=1)
        out.append(bus.exchange()[0])
        io.read()
    return out


def _cycle(bus, io, n: int, period_s: float) -> list[ExchangeResult]:  # type: ignore[no-untyped-def]
    out = []
    t0 = time.perf_counter()
    for k in range(n):
        io.write()
        out.append(bus.exchange()[0])
        io.read()
        delay = t0 + (k + 1) * period_s - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    return out


# Wall clock by nature: the master and the emulator at 1 kHz in real time, every frame due within SOEM's 2 ms.
# A stall of this shared VM (up to 156 ms measured, decision 0005) loses more frames than the run allows,
# whatever the code does; such a run is repeated, up to twice (a real regression fails every run).
@pytest.mark.flaky(reruns=2, reruns_delay=1)
def test_soem_master_brings_the_whole_emulated_chain_up_and_runs_it() -> None:
    from cell.io.ethercat.soem import SoemBus

    cfg = CellConfig()
    period = cfg.cycle.period_s
    with EmulatedNetwork() as net:
        assert exists(NAMESPACE)
        bus = SoemBus(MASTER_IF, chain_specs(cfg), cfg.cycle.period_ns)
        try:
            found = bus.configure()
            assert [(s.vendor, s.product) for s in found] == [(0x4321, 0x10B2)] * 3 + [
                (0x2, 0x07433052), (0x2, 0x13ED3052)]
            bus.activate()
            status = net.send(cmd="status")["slaves"]
            assert [s["al_state"] for s in status] == [8] * 5  # all five in OP, seen from the slaves' side
            # the master at real-time priority, as the cell's cycle runs: a busy neighbour on this shared
            # machine does not preempt it between a frame and its reply (a hypervisor stall still can)
            setup_realtime(priority=45, lock_memory=False)
            io = attach_cell_io(cfg, bus)
            for d in io.drives:
                d.command(Goal.ENABLED)
            _cycle(bus, io, 50, period)
            assert all(d.enabled for d in io.drives)
            start = [d.actual_rad for d in io.drives]
            results = []
            for k in range(1, 301):  # a CSP ramp on each drive, each in its own direction
                for j, d in enumerate(io.drives):
                    d.command(Goal.ENABLED, start[j] + (j - 1 or 1) * 0.8 * k * period)
                results += _cycle(bus, io, 1, period)
            # a shared VM can stall the emulator past one frame's timeout now and then (a WKC warning the
            # supervision rides out); a fault, or more than a few warnings, is a failure
            assert ExchangeResult.BUS_FAULT not in results
            assert results.count(ExchangeResult.OK) >= 297, results
            _cycle(bus, io, 100, period)
            for j, d in enumerate(io.drives):
                assert d.actual_rad == pytest.approx(start[j] + (j - 1 or 1) * 0.24, abs=2e-3)
            counts = [s["position_counts"] for s in net.send(cmd="status")["slaves"][:3]]
            assert counts == [d.actual_counts for d in io.drives]
            io.valve.set(True)
            _cycle(bus, io, 10, period)
            assert io.valve_feedback.get()
            assert net.send(cmd="status")["slaves"][3]["outputs"] & 1
            net.send(cmd="belt", speed_mm_s=350.0)
            before = io.encoder.count()
            _cycle(bus, io, 100, period)
            assert io.encoder.count() > before
            assert bus.state is BusState.ACTIVE
        finally:
            reset_realtime()
            bus.close()
    assert not exists(NAMESPACE)


def test_the_namespace_is_removed_even_when_the_test_body_fails() -> None:
    with pytest.raises(RuntimeError, match="the body failed"), EmulatedNetwork():
        assert exists(NAMESPACE)
        raise RuntimeError("the body failed")
    assert not exists(NAMESPACE)


def test_bus_scan_lists_the_slaves_of_a_network_as_json() -> None:
    with EmulatedNetwork():
        res = subprocess.run([sys.executable, "-m", "cell.cli", "bus", "scan", "--iface", MASTER_IF, "--json"],
                             capture_output=True, text=True, timeout=60, check=False)
    assert res.returncode == 0, res.stderr
    rows = json.loads(res.stdout)
    assert [r["position"] for r in rows] == [1, 2, 3, 4, 5]
    assert rows[0] == {"position": 1, "name": "ELP-EC400S", "vendor": 0x4321, "product": 0x10B2,
                       "revision": 1, "state": rows[0]["state"]}
    assert rows[3]["name"] == "EL1859" and rows[4]["product"] == 0x13ED3052
    assert all(r["state"] in ("INIT", "PRE-OP") for r in rows)


def test_corrupted_replies_count_as_bad_working_counters() -> None:
    from cell.io.ethercat.soem import SoemBus

    cfg = CellConfig()
    with EmulatedNetwork() as net:
        bus = SoemBus(MASTER_IF, chain_specs(cfg), cfg.cycle.period_ns)
        try:
            bus.configure()
            bus.activate()
            io = attach_cell_io(cfg, bus)
            # the slaves in lockstep and a long wait for each frame: only the two corrupted replies are bad,
            # however this shared VM schedules the two processes (tests/io/bus_harness.py)
            net.send(cmd="lockstep", on=True)
            bus.receive_timeout_us = LOCKSTEP_RECEIVE_TIMEOUT_US
            _lockstep_cycle(net, bus, io, 10)
            net.send(cmd="corrupt", frames=2)
            results = _lockstep_cycle(net, bus, io, 10)
            assert results.count(ExchangeResult.WKC_WARNING) == 2
            assert bus.state is BusState.ACTIVE
        finally:
            bus.close()
