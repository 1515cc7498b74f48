"""Best-effort real-time set-up of the controller process: what it asked for and what it got.

Each step may be refused (no root, a container without CAP_SYS_NICE, memory limits); a refusal is a
warning in the returned list and the cell carries on — slower to answer, never stopped by it.

Besides the scheduling policy, a cycle needs its CPUs to wake fast: an idle CPU in a deep idle state (a
C-state on metal; on a virtual machine a halted vCPU, which the hypervisor must schedule again) answers an
interrupt or a wake-up hundreds of microseconds late. :func:`hold_cpu_wake_latency` asks the kernel's PM QoS
for a bound on that latency through ``/dev/cpu_dma_latency``, as ``cyclictest`` does by default; the request
holds while the file stays open, that is for the life of the process (decision 0040).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os

MCL_CURRENT = 1
MCL_FUTURE = 2
CPU_LATENCY_FILE = "/dev/cpu_dma_latency"

_latency_fd: int | None = None  # the open PM QoS request (closing it ends the request)
_latency_us: int | None = None


def hold_cpu_wake_latency(latency_us: int, path: str | None = None) -> str | None:
    """Ask that no CPU take longer than ``latency_us`` to leave its idle state (0: idle CPUs poll instead of
    halting), for the rest of this process's life; None when granted, else why not. A second call with
    another bound replaces the first; the kernel takes the smallest bound any process holds."""
    global _latency_fd, _latency_us
    if latency_us < 0:
        raise ValueError(f"a wake-up latency is not negative: {latency_us}")
    if _latency_fd is not None and _latency_us == latency_us:
        return None
    path = path or CPU_LATENCY_FILE
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CLOEXEC)
    except OSError as exc:
        return f"CPU wake-up latency {latency_us} µs refused: {path}: {exc.strerror or exc}"
    try:
        os.write(fd, latency_us.to_bytes(4, "little", signed=True))
    except OSError as exc:
        os.close(fd)
        return f"CPU wake-up latency {latency_us} µs refused: {path}: {exc.strerror or exc}"
    release_cpu_wake_latency()
    _latency_fd, _latency_us = fd, latency_us
    return None


def release_cpu_wake_latency() -> None:
    """End this process's PM QoS request, if it holds one."""
    global _latency_fd, _latency_us
    if _latency_fd is not None:
        with contextlib.suppress(OSError):
            os.close(_latency_fd)
    _latency_fd = _latency_us = None


def held_cpu_wake_latency() -> int | None:
    """The bound this process holds (µs), or None."""
    return _latency_us


def setup_realtime(priority: int | None = 50, cpus: set[int] | None = None,
                   lock_memory: bool = True, cpu_wake_latency_us: int | None = None) -> list[str]:
    """SCHED_FIFO at ``priority``, affinity to ``cpus``, mlockall, and with ``cpu_wake_latency_us`` a bound
    on every CPU's wake-up latency (:func:`hold_cpu_wake_latency`); returns a warning per refusal."""
    warnings: list[str] = []
    if cpus:
        try:
            os.sched_setaffinity(0, cpus)
        except OSError as exc:
            warnings.append(f"CPU affinity {sorted(cpus)} refused: {exc}")
    if priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except OSError as exc:
            warnings.append(f"SCHED_FIFO priority {priority} refused: {exc}")
    if lock_memory:
        name = ctypes.util.find_library("c")
        libc = ctypes.CDLL(name, use_errno=True) if name else None
        if libc is None or libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            err = ctypes.get_errno() if libc is not None else 0
            warnings.append(f"mlockall refused: {os.strerror(err) if err else 'no libc'}")
    if cpu_wake_latency_us is not None:
        refused = hold_cpu_wake_latency(cpu_wake_latency_us)
        if refused:
            warnings.append(refused)
    return warnings


def promote_other_threads(priority: int, cpus: set[int] | None) -> list[str]:
    """Every other thread of this process (Linux) to SCHED_FIFO ``priority`` on ``cpus``; a warning per
    refusal. The cycle's thread shares the interpreter lock with them: a helper thread that an ordinary
    process could push off its CPU while it holds the lock would hold up the cycle for a whole time slice
    (priority inversion through the GIL). At a real-time priority below the cycle's, on the cycle's CPU, a
    helper runs only while the cycle sleeps and gives the lock back within the switch interval."""
    import threading

    warnings: list[str] = []
    me = threading.get_native_id()
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError as exc:
        return [f"the process's threads cannot be listed: {exc}"]
    for tid in tids:
        if tid == me:
            continue
        try:
            if cpus:
                os.sched_setaffinity(tid, cpus)
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except OSError as exc:
            warnings.append(f"thread {tid} to SCHED_FIFO {priority} refused: {exc}")
    return warnings


def current_policy() -> tuple[str, int]:
    """The calling thread's scheduling policy name and priority."""
    policy = os.sched_getscheduler(0)
    names = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}
    return names.get(policy, str(policy)), os.sched_getparam(0).sched_priority


def reset_realtime() -> None:
    """Back to SCHED_OTHER, unlocked memory and no wake-up latency request (for tests and benchmarks that set
    it up temporarily)."""
    release_cpu_wake_latency()
    with contextlib.suppress(OSError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    name = ctypes.util.find_library("c")
    if name:
        ctypes.CDLL(name).munlockall()


_CLOCK_TICKS = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def process_cpu_s(pid: int) -> float | None:
    """CPU seconds (user + system, all its threads) process ``pid`` has used so far; None if it is gone or
    this is not Linux (/proc)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            stat = fh.read()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()
    return (int(fields[11]) + int(fields[12])) / _CLOCK_TICKS


def child_pids(pid: int) -> list[int]:
    """The child processes of ``pid`` (Linux /proc; empty elsewhere or if it is gone)."""
    out: list[int] = []
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tasks:
        try:
            with open(f"/proc/{pid}/task/{tid}/children") as fh:
                out += [int(c) for c in fh.read().split()]
        except (OSError, ValueError):
            continue
    return sorted(set(out))


def process_cmdline(pid: int) -> str:
    """The command line of ``pid``, arguments joined by spaces ("" if it is gone)."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            return fh.read().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return ""


class CpuMeter:
    """Where a run's CPU goes: the CPU seconds each named process used between :meth:`start` and
    :meth:`stop`, as a share of one core over the same wall time (1.0 = one core busy throughout)."""

    def __init__(self) -> None:
        self._start: dict[str, tuple[int, float]] = {}
        self._end: dict[str, float] = {}
        self._t0: float | None = None
        self._wall_s = 0.0

    def start(self, now_s: float, processes: dict[str, int]) -> None:
        """Begin counting for ``processes`` (name → pid) at wall time ``now_s``."""
        self._t0 = now_s
        for name, pid in processes.items():
            self.add(name, pid)

    def add(self, name: str, pid: int) -> None:
        """Count one more process from now (one started later, or a restarted one under a new name)."""
        used = process_cpu_s(pid)
        if used is not None:
            self._start[name] = (pid, used)

    def stop(self, now_s: float) -> None:
        """Stop counting (call while the processes still run)."""
        if self._t0 is None:
            return
        self._wall_s = now_s - self._t0
        for name, (pid, _used) in self._start.items():
            used = process_cpu_s(pid)
            if used is not None:
                self._end[name] = used

    def shares(self) -> dict[str, float]:
        """name → CPU share of one core (processes that ended before :meth:`stop` are left out)."""
        if self._wall_s <= 0.0:
            return {}
        return {name: round((self._end[name] - used) / self._wall_s, 3)
                for name, (_pid, used) in self._start.items() if name in self._end}
