"""The EtherCAT slave emulator process: the configured chain answering real frames on a Linux interface.

``cell plant ethercat --iface IF --control SOCK`` runs :func:`serve`: a raw AF_PACKET socket bound to
EtherType 0x88A4 receives the master's frames, the :class:`~cell.sim.ethercat.esc.EscChain` answers
them, and every SYNC0 period the slaves' applications run. A Unix datagram socket takes JSON commands
that inject faults and drive the plant (see :func:`handle_command`). It must run in a process of its
own: pysoem holds the GIL while it waits for a frame (DESIGN.md §7).
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import select
import signal
import socket
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from cell.config.schema import CellConfig
from cell.io.ethercat.fake.chain import slave_models
from cell.io.ethercat.fake.slave_models import DioSlave, DriveSlave, EncoderSlave
from cell.io.ethercat.slaves import chain_specs
from cell.sim.ethercat.esc import EscChain, EscSlave
from cell.sim.ethercat.od_dump import extend_dictionary, parse_dump
from cell.sim.ethercat.sii import build_sii

ETH_P_ECAT = 0x88A4
REFERENCE_DUMP = Path(__file__).with_name("data") / "leadshine-el7-soem-slaveinfo.txt"
_DEFAULT_TICK_NS = 1_000_000
_MAX_CATCH_UP_TICKS = 20


def build_chain(cfg: CellConfig, drive_positions_counts: Sequence[int] = (), belt_speed_mm_s: float = 0.0,
                seed: int = 1) -> EscChain:
    """The configured chain as emulated slaves: SII images, the real EL7 dictionary, DC clock offsets."""
    specs = chain_specs(cfg)
    models = slave_models(cfg, specs, drive_positions_counts, belt_speed_mm_s)
    dump = parse_dump(REFERENCE_DUMP) if REFERENCE_DUMP.exists() else {}
    rng = random.Random(seed)
    slaves = []
    for k, (spec, model) in enumerate(zip(specs, models, strict=True)):
        if isinstance(model, DriveSlave) and dump:
            extend_dictionary(model.od, dump)
        slaves.append(EscSlave(spec, model, build_sii(spec, serial=k + 1),
                               clock_offset_ns=rng.randrange(1_000_000, 50_000_000)))
    return EscChain(slaves)


def _slave(chain: EscChain, position: int) -> Any:
    if not 1 <= position <= len(chain.slaves):
        raise ValueError(f"no slave at position {position}")
    return chain.slaves[position - 1]


def _model(chain: EscChain, position: int) -> Any:
    return _slave(chain, position).model


def status(chain: EscChain) -> dict[str, Any]:
    """The emulator's view of every slave, for a test or an operator."""
    out = []
    for k, s in enumerate(chain.slaves, start=1):
        row: dict[str, Any] = {"position": k, "name": s.spec.name, "al_state": s.al_state,
                               "al_error": s.al_error, "al_code": s.al_code, "present": s in chain.present,
                               "station": s.station}
        m = s.model
        if isinstance(m, DriveSlave):
            row.update(drive_state=m.drive.state.name, position_counts=m.drive.position_actual,
                       error_code=m.drive.error_code, mode=m.drive.mode)
        elif isinstance(m, DioSlave):
            row.update(outputs=m.outputs)
        elif isinstance(m, EncoderSlave):
            row.update(counter=m.counter, speed_mm_s=m.speed_mm_s)
        out.append(row)
    return {"slaves": out, "frames": chain.frames, "dropped": chain.dropped}


def handle_command(chain: EscChain, msg: dict[str, Any]) -> dict[str, Any]:
    """Carry out one control command; returns the reply. Unknown or malformed commands get an error."""
    cmd = msg.get("cmd")
    if cmd == "status":
        return {"ok": True, **status(chain)}
    if cmd == "drop":
        chain.drop_next = int(msg["frames"])
    elif cmd == "corrupt":
        chain.corrupt_next = int(msg["frames"])
    elif cmd == "silent":
        chain.silent = bool(msg["on"])
    elif cmd == "wkc_offset":
        chain.wkc_offset = int(msg["delta"])
        chain.wkc_offset_frames = int(msg.get("frames", 1_000_000_000))
    elif cmd == "drive_fault":
        m = _model(chain, int(msg["position"]))
        if not isinstance(m, DriveSlave):
            raise ValueError(f"slave {msg['position']} is not a drive")
        m.drive.raise_fault(int(msg["code"]))
    elif cmd == "freeze":
        m = _model(chain, int(msg["position"]))
        if not isinstance(m, DriveSlave):
            raise ValueError(f"slave {msg['position']} is not a drive")
        m.drive.freeze(bool(msg.get("on", True)))
    elif cmd == "fail_mapping_reads":
        _slave(chain, int(msg["position"])).fail_mapping_reads = int(msg["reads"])
    elif cmd == "remove":
        chain.remove_from(int(msg["position"]))
    elif cmd == "reconnect":
        chain.remove_from(None)
    elif cmd in ("belt", "seal", "stick"):
        for s in chain.slaves:
            if cmd == "belt" and isinstance(s.model, EncoderSlave):
                s.model.speed_mm_s = float(msg["speed_mm_s"])
            elif cmd == "seal" and isinstance(s.model, DioSlave):
                s.model.wiring.item_sealed = bool(msg["on"])
            elif cmd == "stick" and isinstance(s.model, DioSlave):
                value = msg.get("value")
                s.model.stick(int(msg["bit"]), None if value is None else bool(value))
    elif cmd == "quit":
        return {"ok": True, "quit": True}
    else:
        return {"ok": False, "error": f"unknown command {cmd!r}"}
    return {"ok": True}


def _realtime(priority: int, log: Any) -> None:
    """SCHED_FIFO, as a slave's ESC answers in hardware: a loaded host must not delay the replies."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        if log is not None:
            log.write(f"emulator: no real-time priority ({exc}); replies may be late on a loaded host\n")


class Ticker:
    """Runs the chain's slave applications (and a plant after them) in wall-clock or lockstep time.

    Wall clock: every SYNC0 period that has passed. Lockstep (the ``lockstep`` command): only when told
    (``tick`` with a number of periods), on a simulated clock that continues from the wall clock at the switch,
    so frames, DC times and watchdogs all see the simulated time and a paused master trips nothing.
    """

    def __init__(self, chain: EscChain, on_tick: Callable[[float, int], None] | None = None,
                 commands: Callable[[dict[str, Any]], dict[str, Any] | None] | None = None) -> None:
        self.chain = chain
        self.on_tick = on_tick
        self.commands = commands
        self.lockstep = False
        self.sim_ns = 0
        self.next_tick = time.monotonic_ns()
        self.skipped_ticks = 0  # periods run as part of one long period after a stall (wall clock)

    def cycle_ns(self) -> int:
        """The SYNC0 period the master set (1 ms until it has)."""
        return next((s.sync0_cycle_ns for s in self.chain.present if s.sync0_cycle_ns), 0) or _DEFAULT_TICK_NS

    def now_ns(self) -> int:
        """The time frames are answered at."""
        return self.sim_ns if self.lockstep else time.monotonic_ns()

    def _one(self, cycle: int, t_ns: int) -> None:
        self.chain.tick(cycle * 1e-9, t_ns)
        if self.on_tick is not None:
            self.on_tick(cycle * 1e-9, t_ns)

    def run_due(self, between: Callable[[], None] | None = None) -> float:
        """Wall clock: run every period that is due; the seconds until the next one (lockstep: a poll).
        ``between`` is called after each period run while more are due: an ESC answers frames in hardware
        whatever its application is doing, so the frames that arrive while the slaves catch up on a stall are
        answered then, not after the whole catch-up (which made the master's exchanges late several cycles in
        a row after one stall, and its watchdog trip)."""
        if self.lockstep:
            return 0.05
        now = time.monotonic_ns()
        cycle = self.cycle_ns()
        if now >= self.next_tick:
            behind = (now - self.next_tick) // cycle
            if behind > _MAX_CATCH_UP_TICKS:
                # A stalled host: the periods beyond the last few run as one long period, so the slaves
                # (the belt encoder, the drives' interpolators) still see every nanosecond that passed.
                skip = (behind - _MAX_CATCH_UP_TICKS) * cycle
                self.next_tick += skip
                self.skipped_ticks += behind - _MAX_CATCH_UP_TICKS
                self._one(skip, self.next_tick - cycle)
            while self.next_tick <= now:
                self._one(cycle, self.next_tick)
                self.next_tick += cycle
                if between is not None and self.next_tick <= now:
                    between()
        return max(0.0, (self.next_tick - time.monotonic_ns()) * 1e-9)

    def command(self, msg: dict[str, Any]) -> dict[str, Any]:
        """``lockstep`` {on}, ``tick`` {n}, the plant's commands, then the chain's (:func:`handle_command`)."""
        cmd = msg.get("cmd")
        if cmd == "lockstep":
            on = bool(msg["on"])
            if on and not self.lockstep:
                self.sim_ns = time.monotonic_ns()
            elif not on and self.lockstep:
                self.next_tick = time.monotonic_ns()
            self.lockstep = on
            return {"ok": True, "t_ns": self.sim_ns}
        if cmd == "tick":
            if not self.lockstep:
                return {"ok": False, "error": "tick needs lockstep on"}
            cycle = self.cycle_ns()
            for _ in range(int(msg.get("n", 1))):
                self.sim_ns += cycle
                self._one(cycle, self.sim_ns)
            return {"ok": True, "t_ns": self.sim_ns}
        if self.commands is not None:
            reply = self.commands(msg)
            if reply is not None:
                return reply
        return handle_command(self.chain, msg)


def serve(chain: EscChain, interface: str, control_path: str | None = None, *, cpu: int | None = None,
          log: Any = None, rt_priority: int | None = 40, ticker: Ticker | None = None) -> None:
    """Answer frames on ``interface`` until SIGTERM/SIGINT or a ``quit`` command; ``ticker`` (default: the
    chain alone on the wall clock) runs the slaves and the plant."""
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    if rt_priority:
        _realtime(rt_priority, log)
    raw = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ECAT))
    raw.bind((interface, ETH_P_ECAT))
    raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    raw.setblocking(False)
    sockets: list[socket.socket] = [raw]
    ctrl = None
    if control_path:
        Path(control_path).unlink(missing_ok=True)
        ctrl = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        ctrl.bind(control_path)
        ctrl.setblocking(False)
        sockets.append(ctrl)
    running = [True]

    def stop(*_: object) -> None:
        running[0] = False

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    ticker = ticker or Ticker(chain)
    if log is not None:
        log.write(f"emulator on {interface}: {len(chain.slaves)} slaves\n")
        log.flush()
    def answer() -> None:
        _answer_frames(chain, raw, ticker.now_ns())

    try:
        while running[0]:
            timeout = ticker.run_due(answer)
            ready, _, _ = select.select(sockets, [], [], timeout)
            for sock in ready:
                if sock is raw:
                    _answer_frames(chain, raw, ticker.now_ns())
                elif ctrl is not None and sock is ctrl and not _answer_control(ticker, ctrl):
                    running[0] = False
    finally:
        raw.close()
        if ctrl is not None:
            ctrl.close()
            Path(control_path or "").unlink(missing_ok=True)


def _answer_frames(chain: EscChain, raw: socket.socket, now_ns: int) -> None:
    while True:
        try:
            packet = raw.recv(2048)
        except BlockingIOError:
            return
        if len(packet) < 16 or packet[12:14] != b"\x88\xa4":
            continue
        reply = chain.process(packet[14:], now_ns)
        if reply is None:
            continue
        eth = bytearray(packet[:14])
        eth[6] |= 0x02  # an ESC sets the locally administered bit of the source MAC on the way back
        raw.send(bytes(eth) + reply)


def _answer_control(ticker: Ticker, ctrl: socket.socket) -> bool:
    """Serve pending commands; False when told to quit."""
    while True:
        try:
            data, addr = ctrl.recvfrom(65536)
        except BlockingIOError:
            return True
        try:
            msg = json.loads(data)
            if not isinstance(msg, dict):
                raise ValueError("a command is a JSON object")
            reply = ticker.command(msg)
        except (ValueError, KeyError, TypeError) as exc:
            reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
        if addr:
            with contextlib.suppress(OSError):
                ctrl.sendto(json.dumps(reply).encode(), addr)
        if reply.get("quit"):
            return False
