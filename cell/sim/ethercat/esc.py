"""EtherCAT slave controllers (ESCs) in software, and a chain of them that answers frames.

Each :class:`EscSlave` holds a 64 KiB ESC address space with the side effects a real ESC has: station
address, AL control/status with the state machine's checks and status codes, the SII EEPROM interface,
the SM0/SM1 mailboxes with a CoE SDO server (expedited, normal and segmented transfers, abort codes),
FMMU-mapped process data for LRD/LWR/LRW with the working-counter rules, distributed-clock registers
(receive-time latch, system time, offset, delay, SYNC0 activation and cycle time) and a process-data
watchdog. Behind the process data sits the slave's behaviour model (:mod:`cell.io.ethercat.fake.slave_models`),
run once per SYNC0 period by :meth:`EscChain.tick`.

:class:`EscChain` is a line of slaves as on a real cable: auto-increment addressing counts along it, the
frame returns from the last slave that is present, and a removed slave cuts off everything behind it.
Time is passed in (``now_ns``); nothing here reads a clock.
"""

from __future__ import annotations

import struct
from collections import deque
from dataclasses import dataclass

from cell.io.ethercat.bringup import SdoStep
from cell.io.ethercat.fake.slave_models import ABORT_STATE, SdoAbortError, SlaveModel
from cell.io.ethercat.slaves import SlaveSpec
from cell.sim.ethercat.sii import layout_for

# Datagram commands.
NOP, APRD, APWR, APRW, FPRD, FPWR, FPRW, BRD, BWR, BRW, LRD, LWR, LRW, ARMW, FRMW = range(15)
COMMAND_NAMES = ("NOP", "APRD", "APWR", "APRW", "FPRD", "FPWR", "FPRW", "BRD", "BWR", "BRW", "LRD", "LWR",
                 "LRW", "ARMW", "FRMW")
_READS = {APRD, APRW, FPRD, FPRW, BRD, BRW}
_WRITES = {APWR, APRW, FPWR, FPRW, BWR, BRW}

# AL states and status codes (ETG.1000.6).
AL_INIT, AL_PREOP, AL_BOOT, AL_SAFEOP, AL_OP = 1, 2, 3, 4, 8
AL_ERROR_FLAG = 0x10
AL_OK = 0x0000
AL_INVALID_TRANSITION = 0x0011
AL_INVALID_MAILBOX = 0x0016
AL_SM_WATCHDOG = 0x001B
AL_INVALID_OUTPUTS = 0x001D
AL_INVALID_INPUTS = 0x001E
AL_INVALID_DC_SYNC = 0x0030
AL_INVALID_SYNC_CYCLE = 0x0035

# Registers.
R_STATION = 0x0010
R_DL_STATUS = 0x0110
R_AL_CONTROL = 0x0120
R_AL_STATUS = 0x0130
R_AL_CODE = 0x0134
R_EEP_CTRL = 0x0502
R_EEP_ADDR = 0x0504
R_EEP_DATA = 0x0508
R_FMMU = 0x0600
R_SM = 0x0800
R_DC_RECV = 0x0900
R_DC_SYSTIME = 0x0910
R_DC_RECV_LOCAL = 0x0918
R_DC_OFFSET = 0x0920
R_DC_DELAY = 0x0928
R_DC_ACTIVATION = 0x0981
R_DC_CYCLE0 = 0x09A0

MIN_SYNC0_NS = 250_000  # the EL7 drives accept cycles of 250 µs and longer
HOP_NS = 120  # propagation through one slave and its cable, for the DC receive times

_CO_E = 3  # mailbox type CoE
_SDO_REQUEST = 2
_SDO_RESPONSE = 3


def _u16(mem: bytearray, a: int) -> int:
    return int(mem[a] | (mem[a + 1] << 8))


@dataclass
class _Segmented:
    """An SDO transfer in progress over several mailbox exchanges."""

    index: int
    subindex: int
    upload: bool
    data: bytearray
    offset: int = 0
    toggle: int = 0
    total: int = 0


class EscSlave:
    """One emulated slave: ESC memory and side effects, SII, mailbox, and its behaviour model."""

    def __init__(self, spec: SlaveSpec, model: SlaveModel, sii: bytes, *, clock_offset_ns: int = 0,
                 watchdog_ns: int = 100_000_000) -> None:
        self.spec = spec
        self.model = model
        self.sii = bytearray(sii)
        self.layout = layout_for(spec)
        self.clock_offset_ns = clock_offset_ns
        self.watchdog_ns = watchdog_ns
        self.mem = bytearray(0x10000)
        self.mbx_counter = 0
        self.mbx_queue: deque[bytes] = deque()
        self.segmented: _Segmented | None = None
        self.fail_mapping_reads = 0  # fault switch: leave this many reads of a TxPDO's first entry unanswered
        self._last_mailbox: bytes | None = None
        self.last_output_ns = 0
        self.watchdog_fired = False
        self.outputs_seen = False
        self._fmmus: list[tuple[int, int, int, int]] | None = None  # (log start, len, phys start, type)
        self._has_next = False
        self.sdo_log: list[SdoStep] = []
        m = self.mem
        m[0x0000] = 0x11  # ESC type (ET1100-like)
        m[0x0001] = 0x02
        m[0x0004] = 8  # FMMUs
        m[0x0005] = 8  # SMs
        m[0x0006] = 8  # RAM in KiB
        m[0x0007] = 0x0F  # ports 0 and 1 MII
        struct.pack_into("<H", m, 0x0008, 0x000C if spec.has_dc else 0x0000)  # bit 2: DC, bit 3: 64-bit
        struct.pack_into("<H", m, R_AL_STATUS, AL_INIT)
        struct.pack_into("<H", m, 0x0140, 0x0C08)
        struct.pack_into("<H", m, R_EEP_CTRL, 0x0040)  # 8-byte reads
        struct.pack_into("<H", m, 0x0400, 2498)  # watchdog divider: 100 µs
        struct.pack_into("<H", m, 0x0420, 1000)  # process-data watchdog: 1000 × 100 µs
        self._set_dl_status(False)
        ro = set(range(0x0010)) | set(range(0x0110, 0x0112)) | set(range(0x0130, 0x0136))
        ro |= set(range(0x0900, 0x0920))
        for k in range(8):
            ro |= {0x0805 + 8 * k, 0x0807 + 8 * k}
        self._ro = ro

    # --- identity and state ----------------------------------------------------------------------
    @property
    def station(self) -> int:
        """The configured station address (0x0010)."""
        return _u16(self.mem, R_STATION)

    @property
    def al_state(self) -> int:
        """Current AL state (1, 2, 4, 8) without the error flag."""
        return self.mem[R_AL_STATUS] & 0x0F

    @property
    def al_error(self) -> bool:
        """True when the AL status shows an error."""
        return bool(self.mem[R_AL_STATUS] & AL_ERROR_FLAG)

    @property
    def al_code(self) -> int:
        """AL status code (0x0134)."""
        return _u16(self.mem, R_AL_CODE)

    def _set_dl_status(self, has_next: bool) -> None:
        self._has_next = has_next
        # Port 0: link and communication, loop open. Port 1: open toward the next slave, else closed.
        status = 0x0001 | 0x0010 | 0x0200 | 0x1000 | 0x4000
        status |= (0x0020 | 0x0800) if has_next else 0x0400
        struct.pack_into("<H", self.mem, R_DL_STATUS, status)

    def local_time_ns(self, now_ns: int) -> int:
        """This slave's local clock."""
        return now_ns + self.clock_offset_ns

    # --- memory access ---------------------------------------------------------------------------
    def read(self, address: int, length: int, now_ns: int) -> bytes:
        """What a read of ``length`` bytes at ``address`` returns."""
        if address <= R_DC_SYSTIME + 7 and address + length > R_DC_SYSTIME:
            offset = struct.unpack_from("<q", self.mem, R_DC_OFFSET)[0]
            struct.pack_into("<Q", self.mem, R_DC_SYSTIME,
                             (self.local_time_ns(now_ns) + offset) & 0xFFFFFFFFFFFFFFFF)
        return bytes(self.mem[address:address + length])

    def after_read(self, address: int, length: int) -> None:
        """Side effects of a read: reading the send mailbox's last byte empties it."""
        start, size = self.layout.mailbox_in
        if size and address <= start + size - 1 < address + length and self.mem[0x080D] & 0x08:
            self.mem[0x080D] &= ~0x08 & 0xFF
            if self.mbx_queue:
                self._put_mailbox(self.mbx_queue.popleft())

    def write(self, address: int, data: bytes, now_ns: int) -> None:
        """A write with the ESC's side effects; read-only registers keep their value."""
        n = len(data)
        end = address + n
        if address < 0x0920:
            saved = [(x, self.mem[x]) for x in range(address, min(end, 0x0920)) if x in self._ro]
            self.mem[address:end] = data
            for x, v in saved:
                self.mem[x] = v
        else:
            self.mem[address:end] = data
        if address <= R_AL_CONTROL < end or address <= R_AL_CONTROL + 1 < end:
            self._al_control(_u16(self.mem, R_AL_CONTROL))
        if address <= R_EEP_CTRL + 1 and end > R_EEP_CTRL:
            self._eeprom()
        if address < R_FMMU + 0x100 and end > R_FMMU:
            self._fmmus = None
        if address <= 0x080E < end and self.layout.mailbox_in[1]:
            self._mailbox_repeat()
        mo_start, mo_size = self.layout.mailbox_out
        if mo_size and address <= mo_start + mo_size - 1 < end and self.mem[0x0806] & 0x01:
            self._mailbox_in(bytes(self.mem[mo_start:mo_start + mo_size]))

    def latch_receive_times(self, port0_ns: int, port1_ns: int) -> None:
        """A write to 0x0900 latched the frame's arrival at port 0 (and port 1 on its way back)."""
        t0 = self.local_time_ns(port0_ns)
        t1 = self.local_time_ns(port1_ns) if self._has_next else 0
        struct.pack_into("<IIII", self.mem, R_DC_RECV, t0 & 0xFFFFFFFF, t1 & 0xFFFFFFFF, 0, 0)
        struct.pack_into("<Q", self.mem, R_DC_RECV_LOCAL, t0 & 0xFFFFFFFFFFFFFFFF)

    # --- SII EEPROM ------------------------------------------------------------------------------
    def _eeprom(self) -> None:
        ctl = _u16(self.mem, R_EEP_CTRL)
        command = (ctl >> 8) & 0x07
        addr = struct.unpack_from("<I", self.mem, R_EEP_ADDR)[0] * 2
        if command == 0x01:
            self.mem[R_EEP_DATA:R_EEP_DATA + 8] = bytes(self.sii[addr:addr + 8]).ljust(8, b"\xff")
        elif command == 0x02:
            self.sii[addr:addr + 2] = self.mem[R_EEP_DATA:R_EEP_DATA + 2]
        struct.pack_into("<H", self.mem, R_EEP_CTRL, 0x0040)

    # --- AL state machine ------------------------------------------------------------------------
    def _sm(self, k: int) -> tuple[int, int, int, int]:
        start, length, control, _status, activate = struct.unpack_from("<HHBBB", self.mem, R_SM + 8 * k)
        return start, length, control, activate

    def _pd_sms(self) -> tuple[int, int]:
        """Indices of the output and input process-data SMs."""
        return (2, 3) if self.spec.has_coe else (0, 1)

    def _check_mapping(self) -> int:
        """AL status code for the PDO assignment and the SM2/SM3 set-up the master made."""
        out_sm, in_sm = self._pd_sms()
        o_start, o_len, _, o_act = self._sm(out_sm)
        i_start, i_len, _, i_act = self._sm(in_sm)
        if o_start != self.layout.out_start or o_len != self.spec.output_bytes or not o_act & 1:
            return AL_INVALID_OUTPUTS
        if i_start != self.layout.in_start or i_len != self.spec.input_bytes or not i_act & 1:
            return AL_INVALID_INPUTS
        if self.spec.has_coe:
            for assign, pdo, code in ((0x1C12, self.spec.rx_pdo, AL_INVALID_OUTPUTS),
                                      (0x1C13, self.spec.tx_pdo, AL_INVALID_INPUTS)):
                if pdo is None:
                    continue
                if self._assigned_entries(assign) != [e.mapping_value for e in pdo[1]]:
                    return code
        return AL_OK

    def _assigned_entries(self, assign: int) -> list[int]:
        od = self.model.od
        out: list[int] = []
        try:
            for i in range(1, od.read_int(assign, 0) + 1):
                pdo = od.read_int(assign, i)
                out.extend(od.read_int(pdo, j) for j in range(1, od.read_int(pdo, 0) + 1))
        except SdoAbortError:
            return []
        return out

    def _al_control(self, control: int) -> None:
        requested = control & 0x0F
        ack = control & 0x10
        current = self.al_state
        if self.al_error and not ack and requested > current:
            return  # an error must be acknowledged before going up again
        code = AL_OK
        new = current
        if requested == AL_INIT:
            new = AL_INIT
            self.mem[0x0805] = self.mem[0x080D] = 0
            self.mbx_queue.clear()
            self.segmented = None
        elif requested == AL_PREOP:
            if self.spec.has_coe:
                s0, s1 = self._sm(0), self._sm(1)
                if ((s0[0], s0[1]) != self.layout.mailbox_out or (s1[0], s1[1]) != self.layout.mailbox_in
                        or not (s0[3] & 1 and s1[3] & 1)):
                    code = AL_INVALID_MAILBOX
                else:
                    new = AL_PREOP
            else:
                new = AL_PREOP
        elif requested == AL_SAFEOP:
            if current in (AL_PREOP, AL_SAFEOP, AL_OP):
                code = self._check_mapping()
                if code == AL_OK:
                    new = AL_SAFEOP
            else:
                code = AL_INVALID_TRANSITION
        elif requested == AL_OP:
            if current in (AL_SAFEOP, AL_OP):
                code = self._check_sync()
                if code == AL_OK:
                    new = AL_OP
                    self.watchdog_fired = False
                    self.outputs_seen = False
            else:
                code = AL_INVALID_TRANSITION
        else:
            code = AL_INVALID_TRANSITION
        self._set_al(new if code == AL_OK else current, code)

    def _check_sync(self) -> int:
        if not self.spec.has_dc:
            return AL_OK
        if self.mem[R_DC_ACTIVATION] & 0x03 != 0x03:
            return AL_INVALID_DC_SYNC
        cycle = struct.unpack_from("<I", self.mem, R_DC_CYCLE0)[0]
        if cycle < MIN_SYNC0_NS:
            return AL_INVALID_SYNC_CYCLE
        return AL_OK

    def _set_al(self, state: int, code: int) -> None:
        self.mem[R_AL_STATUS] = state | (AL_ERROR_FLAG if code else 0)
        self.mem[R_AL_STATUS + 1] = 0
        struct.pack_into("<H", self.mem, R_AL_CODE, code)

    @property
    def sync0_cycle_ns(self) -> int:
        """SYNC0 cycle time the master set (0 when not set)."""
        return int(struct.unpack_from("<I", self.mem, R_DC_CYCLE0)[0])

    # --- process data --------------------------------------------------------------------------------
    def _fmmu_table(self) -> list[tuple[int, int, int, int]]:
        if self._fmmus is None:
            table = []
            for k in range(8):
                base = R_FMMU + 16 * k
                if not self.mem[base + 12] & 1:
                    continue
                lstart, llen, _lsb, _leb, pstart, _psb, ftype = struct.unpack_from("<IHBBHBB", self.mem, base)
                table.append((lstart, llen, pstart, ftype))
            self._fmmus = table
        return self._fmmus

    def logical(self, command: int, laddr: int, frame: bytearray, dpos: int, length: int,
                now_ns: int) -> int:
        """Apply the FMMUs to a logical datagram in place; the working-counter increment."""
        if self.al_state < AL_SAFEOP:
            return 0
        read = wrote = False
        o_start, o_len = self.layout.out_start, self.spec.output_bytes
        for lstart, llen, pstart, ftype in self._fmmu_table():
            lo, hi = max(lstart, laddr), min(lstart + llen, laddr + length)
            if lo >= hi:
                continue
            d, p, n = dpos + (lo - laddr), pstart + (lo - lstart), hi - lo
            if ftype & 1 and command in (LRD, LRW):
                frame[d:d + n] = self.mem[p:p + n]
                read = True
            writes_outputs = o_start <= p < o_start + o_len
            if ftype & 2 and command in (LWR, LRW) and (self.al_state == AL_OP or not writes_outputs):
                self.mem[p:p + n] = frame[d:d + n]
                wrote = True
        if wrote and self.al_state == AL_OP:
            self.last_output_ns = now_ns
            self.outputs_seen = True
        return (1 if read else 0) + ((2 if command == LRW else 1) if wrote else 0)

    def tick(self, dt_s: float, now_ns: int) -> None:
        """One SYNC0 period of the slave's application: outputs in, model step, inputs out."""
        state = self.al_state
        if state < AL_SAFEOP:
            return
        # The process-data watchdog as the master set it: 0x0420 × 40 ns × (0x0400 + 2); 0 disables it.
        self.watchdog_ns = _u16(self.mem, 0x0420) * 40 * (_u16(self.mem, 0x0400) + 2)
        o, i = self.layout.out_start, self.layout.in_start
        outputs = memoryview(self.mem)[o:o + self.spec.output_bytes]
        inputs = memoryview(self.mem)[i:i + self.spec.input_bytes]
        if state == AL_OP and self.outputs_seen:
            if self.watchdog_ns and now_ns - self.last_output_ns > self.watchdog_ns:
                if not self.watchdog_fired:
                    self.watchdog_fired = True
                    self.model.watchdog_expired()
                self.model.hold(inputs, dt_s)
                return
            self.watchdog_fired = False
            self.model.apply(outputs, inputs, dt_s)
        else:
            self.model.hold(inputs, dt_s)

    # --- mailbox and CoE -----------------------------------------------------------------------------
    def _put_mailbox(self, packet: bytes) -> None:
        start, size = self.layout.mailbox_in
        self.mem[start:start + size] = packet[:size].ljust(size, b"\0")
        self.mem[0x080D] |= 0x08
        self._last_mailbox = packet

    def _mailbox_repeat(self) -> None:
        """The master lost a mailbox reply and toggled the repeat request (0x080E bit 1): present it again
        and acknowledge by matching the toggle in the PDI control byte (0x080F bit 1)."""
        request = self.mem[0x080E] & 0x02
        if request == self.mem[0x080F] & 0x02:
            return
        if self._last_mailbox is not None:
            start, size = self.layout.mailbox_in
            self.mem[start:start + size] = self._last_mailbox[:size].ljust(size, b"\0")
            self.mem[0x080D] |= 0x08
        self.mem[0x080F] = (self.mem[0x080F] & ~0x02 & 0xFF) | request

    def _send_mailbox(self, mtype: int, body: bytes) -> None:
        self.mbx_counter = self.mbx_counter % 7 + 1
        packet = struct.pack("<HHBB", len(body), 0, 0, (mtype & 0x0F) | (self.mbx_counter << 4)) + body
        if self.mem[0x080D] & 0x08:
            self.mbx_queue.append(packet)
        else:
            self._put_mailbox(packet)

    def _abort(self, index: int, subindex: int, code: int) -> None:
        # Sent with CoE service "SDO request" (2), as ETG.1000.6 has it; SOEM tells an abort by that.
        self.segmented = None
        self._send_mailbox(_CO_E, struct.pack("<HBHBI", _SDO_REQUEST << 12, 0x80, index, subindex, code))

    def _sdo_reply(self, command: int, index: int, subindex: int, payload: bytes) -> None:
        header = struct.pack("<HBHB", _SDO_RESPONSE << 12, command, index, subindex)
        self._send_mailbox(_CO_E, header + payload)

    def _mailbox_in(self, mbx: bytes) -> None:
        length, _addr, _chan, mtype = struct.unpack_from("<HHBB", mbx, 0)
        body = mbx[6:6 + length]
        if mtype & 0x0F != _CO_E or len(body) < 4:
            self._send_mailbox(0, struct.pack("<HH", 1, 0x0002))  # mailbox error: unsupported protocol
            return
        service = struct.unpack_from("<H", body, 0)[0] >> 12
        if service != _SDO_REQUEST:
            return  # SDO info and emergencies are not served
        command = body[2]
        ccs = command >> 5
        if ccs in (0, 3):  # download segment / upload segment
            self._segment(ccs, command, body)
            return
        if len(body) < 6:
            return
        index, subindex = struct.unpack_from("<HB", body, 3)
        if command & 0x10:
            self._abort(index, subindex, 0x06010000)  # complete access is not supported
            return
        if ccs == 2:
            self._upload(index, subindex)
        elif ccs == 1:
            self._download(command, index, subindex, body)
        else:
            self._abort(index, subindex, 0x05040001)  # command specifier not valid

    def _upload(self, index: int, subindex: int) -> None:
        if self.fail_mapping_reads and 0x1A00 <= index <= 0x1BFF and subindex == 1:
            self.fail_mapping_reads -= 1  # a reply lost on the wire: SOEM times out and maps the entry as 0 bits
            return
        try:
            value = self.model.sdo_read(index, subindex)
        except SdoAbortError as exc:
            self._abort(index, subindex, exc.code)
            return
        capacity = self.layout.mailbox_in[1] - 6 - 10  # mailbox header, CoE + SDO header + size
        if len(value) <= 4:
            command = 0x43 | ((4 - len(value)) << 2)
            self._sdo_reply(command, index, subindex, value.ljust(4, b"\0"))
        elif len(value) <= capacity:
            self._sdo_reply(0x41, index, subindex, struct.pack("<I", len(value)) + value)
        else:
            self.segmented = _Segmented(index, subindex, True, bytearray(value), total=len(value))
            self._sdo_reply(0x41, index, subindex, struct.pack("<I", len(value)))

    def _download(self, command: int, index: int, subindex: int, body: bytes) -> None:
        if command & 0x02:  # expedited
            n = 4 - ((command >> 2) & 3) if command & 0x01 else 4
            data = bytes(body[6:6 + n])
        else:
            total = struct.unpack_from("<I", body, 6)[0]
            data = bytes(body[10:10 + total])
            if len(data) < total:
                self.segmented = _Segmented(index, subindex, False, bytearray(data), total=total)
                self._sdo_reply(0x60, index, subindex, b"\0\0\0\0")
                return
        self._store(index, subindex, data)

    def _store(self, index: int, subindex: int, data: bytes, *, reply: bool = True) -> bool:
        """Write an object; on refusal send the abort. ``reply``: also send the download response."""
        mapping = index in (0x1C12, 0x1C13) or 0x1600 <= index <= 0x1BFF
        if mapping and self.al_state != AL_PREOP:
            self._abort(index, subindex, ABORT_STATE)
            return False
        try:
            self.model.sdo_write(index, subindex, data)
        except SdoAbortError as exc:
            self._abort(index, subindex, exc.code)
            return False
        self.sdo_log.append(SdoStep(index, subindex, data, "written by the master"))
        if reply:
            self._sdo_reply(0x60, index, subindex, b"\0\0\0\0")
        return True

    def _segment(self, ccs: int, command: int, body: bytes) -> None:
        seg = self.segmented
        toggle = (command >> 4) & 1
        if seg is None or toggle != seg.toggle or seg.upload != (ccs == 3):
            self._abort(seg.index if seg else 0, seg.subindex if seg else 0, 0x05030000)  # toggle bit
            return
        capacity = self.layout.mailbox_in[1] - 6 - 3  # mailbox header, CoE header, SDO command
        if seg.upload:
            chunk = seg.data[seg.offset:seg.offset + capacity]
            seg.offset += len(chunk)
            last = seg.offset >= seg.total
            pad = max(0, 7 - len(chunk))
            response = (toggle << 4) | (pad << 1) | (1 if last else 0)
            self._send_mailbox(_CO_E, struct.pack("<HB", _SDO_RESPONSE << 12, response) + bytes(chunk)
                               + b"\0" * pad)
            seg.toggle ^= 1
            if last:
                self.segmented = None
            return
        last = bool(command & 0x01)
        n = len(body) - 3
        data = body[3:] if not last or n > 7 else body[3:3 + 7 - (command >> 1 & 7)]
        seg.data += data
        seg.toggle ^= 1
        if last or len(seg.data) >= seg.total:
            self.segmented = None
            if self._store(seg.index, seg.subindex, bytes(seg.data[:seg.total]), reply=False):
                self._send_mailbox(_CO_E, _segment_ack(toggle))
            return
        self._send_mailbox(_CO_E, _segment_ack(toggle))


def _segment_ack(toggle: int) -> bytes:
    """The response to a download segment."""
    return struct.pack("<HB", _SDO_RESPONSE << 12, 0x20 | (toggle << 4)) + b"\0" * 7


class EscChain:
    """A line of emulated slaves answering EtherCAT frames, with fault switches."""

    def __init__(self, slaves: list[EscSlave]) -> None:
        self.slaves = slaves
        self.cut_from: int | None = None  # 1-based position from which no slave answers
        self.drop_next = 0
        self.corrupt_next = 0
        self.silent = False
        self.wkc_offset = 0
        self.wkc_offset_frames = 0
        self.frames = 0
        self.dropped = 0
        self._update_topology()

    def _update_topology(self) -> None:
        present = self.present
        for k, s in enumerate(present):
            s._set_dl_status(k + 1 < len(present))

    @property
    def present(self) -> list[EscSlave]:
        """The slaves the frame reaches, in order."""
        n = len(self.slaves) if self.cut_from is None else self.cut_from - 1
        return self.slaves[:n]

    def remove_from(self, position: int | None) -> None:
        """Cut the line before ``position`` (None: reconnect); the slaves behind it lose power."""
        if position is not None:
            for s in self.slaves[position - 1:]:
                s._set_al(AL_INIT, AL_OK)
                struct.pack_into("<H", s.mem, R_STATION, 0)
                s.mbx_queue.clear()
                s.segmented = None
                s.model.power_cycle()
        self.cut_from = position
        self._update_topology()

    def tick(self, dt_s: float, now_ns: int) -> None:
        """One SYNC0 period for every slave that has power."""
        for s in self.present:
            s.tick(dt_s, now_ns)

    def process(self, frame: bytes, now_ns: int) -> bytes | None:
        """The reply to one EtherCAT frame (after the Ethernet header), or None if nothing answers."""
        self.frames += 1
        if self.silent or self.drop_next > 0 or not self.present:
            if self.drop_next > 0:
                self.drop_next -= 1
            self.dropped += 1
            return None
        f = bytearray(frame)
        if len(f) < 2:
            return None
        p = 2
        present = self.present
        while p + 12 <= len(f):
            command, _idx, adp, ado, lenflags, _irq = struct.unpack_from("<BBHHHH", f, p)
            n = lenflags & 0x07FF
            dpos = p + 10
            wpos = dpos + n
            if wpos + 2 > len(f):
                break
            wkc = struct.unpack_from("<H", f, wpos)[0]
            inc, adp_out = self._datagram(present, f, command, adp, ado, dpos, n, now_ns)
            if command in (APRD, APWR, APRW, BRD, BWR, BRW, ARMW):
                struct.pack_into("<H", f, p + 2, adp_out & 0xFFFF)
            wkc += inc
            if self.wkc_offset_frames > 0:
                wkc += self.wkc_offset
            struct.pack_into("<H", f, wpos, wkc & 0xFFFF)
            p = wpos + 2
            if not lenflags & 0x8000:
                break
        if self.wkc_offset_frames > 0:
            self.wkc_offset_frames -= 1
        if self.corrupt_next > 0:
            # A garbled reply: the first datagram's index no longer matches what the master sent, as a
            # frame damaged on the wire (and let through) would; the master must discard it.
            self.corrupt_next -= 1
            f[3] ^= 0xA5
        return bytes(f)

    def _datagram(self, present: list[EscSlave], f: bytearray, command: int, adp: int, ado: int, dpos: int,
                  n: int, now_ns: int) -> tuple[int, int]:
        inc = 0
        if command in (APRD, APWR, APRW):
            pos = adp if adp < 0x8000 else adp - 0x10000
            for k, s in enumerate(present):
                if pos + k == 0:
                    inc += self._physical(s, f, command, ado, dpos, n, now_ns)
            return inc, adp + len(present)
        if command in (FPRD, FPWR, FPRW):
            for s in present:
                if s.station == adp:
                    inc += self._physical(s, f, command, ado, dpos, n, now_ns)
            return inc, adp
        if command in (BRD, BWR, BRW):
            if command == BWR and ado == R_DC_RECV:
                total = len(present)
                for k, s in enumerate(present):
                    s.latch_receive_times(now_ns + k * HOP_NS, now_ns + (2 * total - 1 - k) * HOP_NS)
            for s in present:
                if command == BRD:
                    cur = s.read(ado, n, now_ns)
                    for i in range(n):
                        f[dpos + i] |= cur[i]
                    s.after_read(ado, n)
                    inc += 1
                else:
                    inc += self._physical(s, f, command, ado, dpos, n, now_ns)
            return inc, adp + len(present)
        if command in (LRD, LWR, LRW):
            laddr = adp | (ado << 16)
            for s in present:
                inc += s.logical(command, laddr, f, dpos, n, now_ns)
            return inc, adp
        if command in (ARMW, FRMW):
            reader = None
            pos = adp if adp < 0x8000 else adp - 0x10000
            for k, s in enumerate(present):
                if (command == ARMW and pos + k == 0) or (command == FRMW and s.station == adp):
                    reader = k
            for k, s in enumerate(present):
                if k == reader:
                    inc += self._physical(s, f, FPRD, ado, dpos, n, now_ns)
                elif reader is not None and k > reader:
                    s.write(ado, bytes(f[dpos:dpos + n]), now_ns)
                    inc += 1
            return inc, adp + (len(present) if command == ARMW else 0)
        return 0, adp

    @staticmethod
    def _physical(s: EscSlave, f: bytearray, command: int, ado: int, dpos: int, n: int, now_ns: int) -> int:
        if command in _READS and command in _WRITES:
            data = bytes(f[dpos:dpos + n])
            f[dpos:dpos + n] = s.read(ado, n, now_ns)
            s.after_read(ado, n)
            s.write(ado, data, now_ns)
            return 3
        if command in _READS:
            f[dpos:dpos + n] = s.read(ado, n, now_ns)
            s.after_read(ado, n)
            return 1
        if command in _WRITES:
            s.write(ado, bytes(f[dpos:dpos + n]), now_ns)
            return 1
        return 0
