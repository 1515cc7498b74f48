"""The virtual EtherCAT cable: a veth pair whose slave end lives in a network namespace.

``cell sim net up`` makes namespace ``cell-ecat`` and the pair ``cell-m0`` (master side, in the root
namespace, where the controller opens it) ↔ ``cell-s0`` (inside the namespace, where the emulator
answers). ``cell sim net down`` removes both. Both need root (CAP_NET_ADMIN), as creating any namespace
does. :class:`EmulatedNetwork` does the same for a test and starts the emulator, and always cleans up.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any

# The defaults; CELL_NET_NAMESPACE, CELL_NET_MASTER_IF and CELL_NET_SLAVE_IF name another cable, so that two
# emulated cells (two developers' runs, two CI jobs) can share one host.
NAMESPACE = os.environ.get("CELL_NET_NAMESPACE", "cell-ecat")
MASTER_IF = os.environ.get("CELL_NET_MASTER_IF", "cell-m0")
SLAVE_IF = os.environ.get("CELL_NET_SLAVE_IF", "cell-s0")


class NetError(RuntimeError):
    """The namespace or the veth pair could not be made or removed."""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    ip = shutil.which("ip")
    if ip is None:
        raise NetError("the 'ip' command (iproute2) is not installed")
    res = subprocess.run([ip, *args], capture_output=True, text=True, check=False)
    if check and res.returncode != 0:
        raise NetError(f"ip {' '.join(args)}: {res.stderr.strip() or res.stdout.strip()}")
    return res


def can_make_networks() -> tuple[bool, str]:
    """Whether this process may create namespaces and veth pairs, and why not if it may not."""
    if os.geteuid() != 0:
        return False, "needs root (CAP_NET_ADMIN) to create a network namespace"
    if shutil.which("ip") is None:
        return False, "the 'ip' command (iproute2) is not installed"
    return True, ""


def exists(namespace: str = NAMESPACE) -> bool:
    """True if the namespace exists."""
    return namespace in _ip("netns", "list", check=False).stdout.split()


def net_up(namespace: str = NAMESPACE, master_if: str = MASTER_IF, slave_if: str = SLAVE_IF) -> None:
    """Create the namespace and the veth pair (removing leftovers of an earlier run first)."""
    net_down(namespace, master_if)
    _ip("netns", "add", namespace)
    try:
        _ip("link", "add", master_if, "type", "veth", "peer", "name", slave_if, "netns", namespace)
        _ip("link", "set", master_if, "up")
        _ip("-n", namespace, "link", "set", "lo", "up")
        _ip("-n", namespace, "link", "set", slave_if, "up")
        for path in (f"/proc/sys/net/ipv6/conf/{master_if}/disable_ipv6",):
            if Path(path).exists():
                Path(path).write_text("1")
        _wait_carrier(master_if)
    except NetError:
        net_down(namespace, master_if)
        raise


def _wait_carrier(interface: str, timeout_s: float = 3.0) -> None:
    """Wait until ``interface`` has a carrier (a veth gets one a moment after both ends are up)."""
    carrier = Path(f"/sys/class/net/{interface}/carrier")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if carrier.read_text().strip() == "1":
                return
        except OSError:  # reading it fails while the link is down
            pass
        time.sleep(0.01)
    raise NetError(f"{interface} has no carrier {timeout_s} s after both ends were set up")


def net_down(namespace: str = NAMESPACE, master_if: str = MASTER_IF) -> None:
    """Remove the veth pair and the namespace; quiet if they are already gone."""
    _ip("link", "del", master_if, check=False)
    if exists(namespace):
        _ip("netns", "del", namespace)


class NetworkInUseError(NetError):
    """Another process holds the emulated network of that name."""


def _claim(namespace: str, wait_s: float) -> int:
    """An exclusive claim on the network ``namespace`` for this process (a lock file's descriptor).

    Waits up to ``wait_s`` for another holder; then raises :class:`NetworkInUseError` naming it. A holder that
    died leaves no claim (the kernel drops the lock), so its leftovers are then safe to remove.
    """
    path = Path(tempfile.gettempdir()) / f"cell-net-{namespace}.lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    deadline = time.monotonic() + wait_s
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except BlockingIOError:
            if time.monotonic() >= deadline:
                holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
                os.close(fd)
                raise NetworkInUseError(f"the emulated network {namespace!r} is in use by another run (pid {holder}); "
                                   "wait for it to end or stop it") from None
            time.sleep(0.1)
    os.ftruncate(fd, 0)
    os.pwrite(fd, str(os.getpid()).encode(), 0)
    return fd


class EmulatorControl:
    """Client of an emulator's control socket."""

    def __init__(self, path: str, timeout_s: float = 2.0) -> None:
        self.path = path
        self._dir = tempfile.mkdtemp(prefix="cell-ctl-")
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(os.path.join(self._dir, "c"))
        self._sock.settimeout(timeout_s)

    def send(self, **msg: Any) -> dict[str, Any]:
        """Send one command and return the emulator's reply."""
        self._sock.sendto(json.dumps(msg).encode(), self.path)
        data, _ = self._sock.recvfrom(1 << 20)
        reply: dict[str, Any] = json.loads(data)
        if not reply.get("ok"):
            raise RuntimeError(f"emulator refused {msg}: {reply.get('error')}")
        return reply

    def close(self) -> None:
        """Release the client socket."""
        self._sock.close()
        shutil.rmtree(self._dir, ignore_errors=True)


@dataclass
class EmulatedNetwork:
    """Namespace, veth pair and a running emulator; removed on exit even when the body fails.

    ``config_path`` is passed to the emulator (``--config``); ``extra_args`` go after the command. ``start``,
    where given, starts the emulator instead of that command: it is called with the command prefix that
    enters the namespace, the slave interface, the control socket's path and the log to write to, and
    returns the process (the simulated cell starts its emulator as a function: decision 0017).
    """

    namespace: str = NAMESPACE
    master_if: str = MASTER_IF
    slave_if: str = SLAVE_IF
    config_path: str | None = None
    extra_args: tuple[str, ...] = ()
    cpu: int | None = None
    plant_command: tuple[str, ...] = ("plant", "ethercat")  # `cell plant sim` serves the whole twin
    ready_timeout_s: float = 15.0
    claim_wait_s: float = 0.0  # how long to wait for another run that holds the network of this name
    start: Callable[[Sequence[str], str, str, IO[bytes]], subprocess.Popen[bytes]] | None = None

    def __post_init__(self) -> None:
        self._claim: int | None = None
        self.process: subprocess.Popen[bytes] | None = None
        self.control: EmulatorControl | None = None
        self._tmp = ""  # the control socket's and the log's folder: made on entering, removed on exit
        self.control_path = ""
        self.log_path = ""

    def __enter__(self) -> EmulatedNetwork:
        self._claim = _claim(self.namespace, self.claim_wait_s)  # never take down another run's network
        try:
            self._tmp = tempfile.mkdtemp(prefix="cell-emu-")
            self.control_path = os.path.join(self._tmp, "control.sock")
            self.log_path = os.path.join(self._tmp, "emulator.log")
            net_up(self.namespace, self.master_if, self.slave_if)
            prefix = ["ip", "netns", "exec", self.namespace]
            cmd = [*prefix, sys.executable, "-m", "cell.cli"]
            if self.config_path:
                cmd += ["--config", self.config_path]
            cmd += [*self.plant_command, "--iface", self.slave_if, "--control", self.control_path,
                    *self.extra_args]
            if self.cpu is not None:
                cmd += ["--cpu", str(self.cpu)]
            with open(self.log_path, "wb") as log:
                # a session of its own: a Ctrl-C at the terminal stops the caller, which stops the emulator
                if self.start is not None:
                    self.process = self.start(prefix, self.slave_if, self.control_path, log)
                else:
                    self.process = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                                    start_new_session=True)
            self._wait_ready()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + self.ready_timeout_s
        while time.monotonic() < deadline:
            if self.process is not None and self.process.poll() is not None:
                raise NetError(f"the emulator exited with {self.process.returncode}: {self.log()}")
            if os.path.exists(self.control_path):
                try:
                    self.control = EmulatorControl(self.control_path)
                    self.control.send(cmd="status")
                    return
                except (OSError, RuntimeError):
                    if self.control is not None:
                        self.control.close()
                    self.control = None
            time.sleep(0.05)
        raise NetError(f"the emulator did not come up within {self.ready_timeout_s} s: {self.log()}")

    def log(self) -> str:
        """What the emulator printed."""
        try:
            return Path(self.log_path).read_text(errors="replace")[-4000:]
        except OSError:
            return ""

    def send(self, **msg: Any) -> dict[str, Any]:
        """A command to the emulator (see :func:`cell.sim.ethercat.emulator.handle_command`)."""
        if self.control is None:
            raise NetError("the emulator is not running")
        return self.control.send(**msg)

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        """Stop the emulator, remove the namespace and the pair, release the claim: each step runs even when
        one before it failed, or a stop signal (:mod:`cell.run.shutdown`: only the first raises) cut it short."""
        try:
            if self.control is not None:
                self.control.close()
                self.control = None
            self._stop_emulator()
        finally:
            try:
                try:
                    net_down(self.namespace, self.master_if)
                except BaseException:
                    net_down(self.namespace, self.master_if)  # once more: the first try may have been cut short
                    raise
            finally:
                if self._tmp:
                    shutil.rmtree(self._tmp, ignore_errors=True)
                    self._tmp = ""
                if self._claim is not None:
                    os.close(self._claim)  # releases the lock
                    self._claim = None

    def _stop_emulator(self) -> None:
        """SIGTERM, then SIGKILL after 5 s; the emulator is gone on return, also when the wait is interrupted."""
        proc = self.process
        if proc is None or proc.poll() is not None:
            return
        try:
            proc.terminate()
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
        except BaseException:
            proc.kill()
            proc.wait(timeout=5)
            raise
