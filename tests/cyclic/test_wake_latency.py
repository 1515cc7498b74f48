"""The controller holds the CPUs' wake-up latency through PM QoS (decision 0040): what it writes, how long it
holds, and that a refusal is a warning, not a stop."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from cell.config import CellConfig
from cell.config.schema import CycleConfig
from cell.cyclic import realtime
from cell.cyclic.realtime import (
    CPU_LATENCY_FILE,
    held_cpu_wake_latency,
    hold_cpu_wake_latency,
    release_cpu_wake_latency,
    setup_realtime,
)


@pytest.fixture(autouse=True)
def _released() -> object:
    yield
    release_cpu_wake_latency()


def test_the_request_is_the_bound_as_a_32_bit_integer_held_while_the_file_stays_open(tmp_path: Path) -> None:
    f = tmp_path / "cpu_dma_latency"
    f.write_bytes(b"")
    assert hold_cpu_wake_latency(7, str(f)) is None
    assert f.read_bytes() == (7).to_bytes(4, "little", signed=True)  # the binary form the kernel reads
    assert held_cpu_wake_latency() == 7
    fd = realtime._latency_fd
    assert fd is not None and os.fstat(fd)  # still open: the request holds
    release_cpu_wake_latency()
    assert held_cpu_wake_latency() is None
    with pytest.raises(OSError):
        os.fstat(fd)  # closed: the request is over


def test_a_refused_request_is_a_warning_and_the_set_up_goes_on(tmp_path: Path) -> None:
    missing = str(tmp_path / "no" / "such" / "file")
    why = hold_cpu_wake_latency(0, missing)
    assert why is not None and "refused" in why and missing in why
    assert held_cpu_wake_latency() is None
    with pytest.raises(ValueError):
        hold_cpu_wake_latency(-1)


def test_setup_realtime_reports_a_refused_latency_request_among_its_warnings(monkeypatch: pytest.MonkeyPatch,
                                                                            tmp_path: Path) -> None:
    monkeypatch.setattr(realtime, "CPU_LATENCY_FILE", str(tmp_path / "absent"))
    warnings = setup_realtime(priority=None, cpus=None, lock_memory=False, cpu_wake_latency_us=0)
    assert len(warnings) == 1 and "wake-up latency" in warnings[0]


def test_the_configured_bound_is_zero_and_minus_one_leaves_the_idle_states_alone() -> None:
    assert CellConfig().cycle.wake_latency_request_us == 0
    assert CycleConfig(cpu_wake_latency_us=-1).wake_latency_request_us is None
    assert CycleConfig(cpu_wake_latency_us=20).wake_latency_request_us == 20


def test_the_kernel_takes_the_request_where_it_may_and_a_host_that_refuses_says_why() -> None:
    why = hold_cpu_wake_latency(0)
    if os.access(CPU_LATENCY_FILE, os.W_OK):  # root on Linux (CI): the request is granted and held
        assert why is None
        assert held_cpu_wake_latency() == 0
    else:  # no root, or no PM QoS device: a warning naming the file, nothing held
        assert why is not None and CPU_LATENCY_FILE in why
        assert held_cpu_wake_latency() is None
