"""A `cell` command stopped by SIGTERM (what `timeout` sends) or SIGINT leaves nothing behind.

Each test starts a command in a session of its own, waits until it has made the emulated network and its
child processes, sends the signal to the command alone (its children are in sessions of their own and get
nothing from us), and then finds, within a bounded time: the command exited, none of the processes it had
started is alive, nothing in /proc names the run's namespace, interface or output directory, and the
namespace and the veth pair are gone. Needs root and iproute2 (the network namespace), as CI has.
"""

from __future__ import annotations

import fcntl
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from cell.sim.ethercat.netns import MASTER_IF, NAMESPACE, SLAVE_IF, can_make_networks, exists
from tests.ports import free_port

_CAN, _WHY = can_make_networks()
pytestmark = [pytest.mark.skipif(not _CAN, reason=_WHY), pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]


def _stat(pid: int) -> tuple[int, int] | None:
    """(parent pid, start time) of a live process, None when it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    if fields[0] == "Z":
        return None  # a zombie has ended; only its parent's wait is missing
    return int(fields[1]), int(fields[19])


def _pids() -> Iterator[int]:
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            yield int(entry)


def _descendants(root: int) -> dict[int, int]:
    """Every live descendant of ``root``: pid → start time (so a reused pid is not taken for it)."""
    children: dict[int, list[tuple[int, int]]] = {}
    for pid in _pids():
        st = _stat(pid)
        if st is not None:
            children.setdefault(st[0], []).append((pid, st[1]))
    out: dict[int, int] = {}
    todo = [root]
    while todo:
        for pid, start in children.get(todo.pop(), []):
            out[pid] = start
            todo.append(pid)
    return out


def _alive(procs: dict[int, int]) -> list[int]:
    return [pid for pid, start in procs.items() if (st := _stat(pid)) is not None and st[1] == start]


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")[:200]
    except OSError:
        return "(gone)"


def _cmdlines_naming(*needles: str) -> list[str]:
    found = []
    for pid in _pids():
        if pid == os.getpid():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if _stat(pid) is not None and any(n in cmd for n in needles):
            found.append(f"{pid}: {cmd[:200]}")
    return found


def _wait_for(what: Callable[[], bool], timeout_s: float, proc: subprocess.Popen[bytes], log: Path) -> None:
    deadline = time.monotonic() + timeout_s
    while not what():
        if proc.poll() is not None:
            pytest.fail(f"the command ended ({proc.returncode}) before it was stopped:\n{log.read_text()[-3000:]}")
        if time.monotonic() > deadline:
            pytest.fail(f"not ready after {timeout_s} s:\n{log.read_text()[-3000:]}")
        time.sleep(0.2)


def _wait_network_free(timeout_s: float = 300.0) -> None:
    """Wait while another run (another engineer's, a test beside this one) holds the emulated network."""
    path = Path(tempfile.gettempdir()) / f"cell-net-{NAMESPACE}.lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    deadline = time.monotonic() + timeout_s
    try:
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                fcntl.flock(fd, fcntl.LOCK_UN)
                return
            except BlockingIOError:
                if time.monotonic() > deadline:
                    pytest.skip(f"the emulated network stayed in use by another run for {timeout_s:.0f} s")
                time.sleep(1.0)
    finally:
        os.close(fd)


def _emulator_up() -> bool:
    return exists(NAMESPACE) and bool(_cmdlines_naming(f"--iface {SLAVE_IF}"))


def _sigint_as_a_terminal_gives_it() -> None:
    """In the child before exec: SIGINT at its default. A test run started as a background job (``cmd &`` in a
    shell without job control) ignores SIGINT, children inherit that, and `cell` rightly keeps a signal it
    was started ignoring ignored (cell/run/shutdown.py) — so the SIGINT test would test the launch, not the
    command."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _stop_and_check(args: list[str], sig: int, ready: Callable[[], bool], tmp_path: Path, *, settle_s: float,
                    ready_timeout_s: float, exit_within_s: float) -> str:
    """Start ``cell ARGS``, wait for ``ready()`` and ``settle_s`` more, send ``sig``; check that nothing is
    left. Returns what the command printed."""
    _wait_network_free()
    log = tmp_path / "command.log"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    with log.open("wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "cell.cli", *args], stdout=out, stderr=subprocess.STDOUT,
                                cwd=ROOT, env=env, start_new_session=True,
                                preexec_fn=_sigint_as_a_terminal_gives_it)
    started: dict[int, int] = {}
    try:
        _wait_for(ready, ready_timeout_s, proc, log)
        time.sleep(settle_s)
        started = _descendants(proc.pid)
        assert started, "the command had started no process"
        t0 = time.monotonic()
        os.kill(proc.pid, sig)
        try:
            proc.wait(exit_within_s)
        except subprocess.TimeoutExpired:
            pytest.fail(f"still running {exit_within_s} s after {signal.Signals(sig).name}:\n"
                        f"{log.read_text()[-3000:]}")
        took = time.monotonic() - t0
        text = log.read_text(errors="replace")
        deadline = time.monotonic() + 2.0  # a child that exits as its parent does is reaped by init shortly
        while _alive(started) and time.monotonic() < deadline:
            time.sleep(0.05)
        left = [f"{pid}: {_cmdline(pid)}" for pid in _alive(started)]
        assert left == [], f"left running after {signal.Signals(sig).name}: {left}\n{text[-3000:]}"
        assert _cmdlines_naming(NAMESPACE, f"--iface {SLAVE_IF}", str(tmp_path)) == [], text[-3000:]
        assert not exists(NAMESPACE), text[-3000:]
        assert not Path(f"/sys/class/net/{MASTER_IF}").exists(), text[-3000:]
        print(f"cell {' '.join(args)}: {signal.Signals(sig).name} → exit {proc.returncode} in {took:.1f} s, "
              f"{len(started)} process(es) stopped")
        return text
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
        for pid in _alive(started):  # a failed test must not leave processes for the next one
            os.kill(pid, signal.SIGKILL)
        if exists(NAMESPACE) and not _cmdlines_naming(f"--iface {SLAVE_IF}"):
            subprocess.run(["ip", "netns", "del", NAMESPACE], check=False)


def test_sigterm_stops_bench_cycle_with_its_emulator_and_namespace(tmp_path: Path) -> None:
    # The bug this guards: `timeout` sent SIGTERM, python died without unwinding, and `cell plant ethercat`
    # (in a session of its own) ran on, orphaned, with the namespace up.
    text = _stop_and_check(["bench", "cycle", "--seconds", "30"], signal.SIGTERM, _emulator_up, tmp_path,
                           settle_s=2.0, ready_timeout_s=120.0, exit_within_s=20.0)
    assert "stopped by SIGTERM" in text


def test_sigint_stops_bench_cycle_the_same_way(tmp_path: Path) -> None:
    text = _stop_and_check(["bench", "cycle", "--seconds", "30"], signal.SIGINT, _emulator_up, tmp_path,
                           settle_s=2.0, ready_timeout_s=120.0, exit_within_s=20.0)
    assert "stopped by SIGINT" in text


def _lines_scanned(out: Path) -> bool:
    """The vision worker has taken lines: the plant runs, so the controller cycles (in lockstep it steps it)."""
    try:
        return int(json.loads((out / "vision.json").read_text())["worker"]["lines"]) > 0
    except (OSError, ValueError, KeyError):
        return False


@pytest.mark.parametrize(("mode", "when"), [("--lockstep", "starting"), ("--lockstep", "cycling"),
                                            ("--realtime", "cycling")])
def test_sigterm_stops_a_simulated_run_with_every_process_it_started(mode: str, when: str, tmp_path: Path) -> None:
    # starting: the signal lands while the emulator and the plant twin come up (the command's own handler:
    # every `with` unwinds); cycling: while the executive runs (the run's graceful stop: the report is
    # written, then everything is stopped)
    out = tmp_path / "run"
    config = tmp_path / "cell.toml"  # the status endpoint on a port of its own (another run may hold the default)
    config.write_text(f"[endpoint]\nport = {free_port()}\n")
    args = ["--config", str(config), "run", "--sim", mode, "--devices", "6", "--seed", "3", "--out", str(out)]
    ready = _emulator_up if when == "starting" else (lambda: _emulator_up() and _lines_scanned(out))
    text = _stop_and_check(args, signal.SIGTERM, ready, tmp_path, settle_s=0.5 if when == "starting" else 2.0,
                           ready_timeout_s=240.0, exit_within_s=90.0)
    if when == "cycling":
        assert (out / "report.json").exists(), text[-3000:]
