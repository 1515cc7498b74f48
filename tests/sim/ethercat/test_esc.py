"""The emulated ESC on its own: SII images, the real object dictionary, AL checks, mailbox SDO, watchdog."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from cell.config import CellConfig
from cell.io.ethercat.fake.chain import slave_models
from cell.io.ethercat.fake.drive_model import ERR_SYNC_WATCHDOG
from cell.io.ethercat.fake.slave_models import DriveSlave
from cell.io.ethercat.slaves import DIO_SPEC, chain_specs, el7_spec
from cell.sim.ethercat.emulator import REFERENCE_DUMP, build_chain, handle_command
from cell.sim.ethercat.esc import (
    AL_INVALID_DC_SYNC,
    AL_INVALID_MAILBOX,
    AL_INVALID_OUTPUTS,
    AL_OP,
    AL_PREOP,
    AL_SAFEOP,
    EscSlave,
)
from cell.sim.ethercat.od_dump import parse_dump
from cell.sim.ethercat.sii import build_sii, layout_for, parse_sii

REFERENCE = Path(__file__).resolve().parents[3].parent / "shared" / "reference" / "ethercat"
NOW = 1_000_000_000


def _drive() -> EscSlave:
    cfg = CellConfig()
    spec = el7_spec()
    model = slave_models(cfg, [spec])[0]
    return EscSlave(spec, model, build_sii(spec))


def _mailboxes(s: EscSlave) -> None:
    s.write(0x0800, struct.pack("<HHBBBBHHBBBB", 0x1000, 64, 0x26, 0, 1, 0, 0x1100, 64, 0x22, 0, 1, 0), NOW)


def _al(s: EscSlave, state: int) -> None:
    s.write(0x0120, struct.pack("<H", state), NOW)


def _sdo(s: EscSlave, body: bytes) -> bytes:
    """Send one CoE body through SM0 and return the CoE body of the reply read from SM1."""
    mbx = struct.pack("<HHBB", len(body), 0, 0, 0x13) + body
    s.write(0x1000, mbx.ljust(64, b"\0"), NOW)
    assert s.mem[0x080D] & 0x08, "no reply in the send mailbox"
    reply = s.read(0x1100, 64, NOW)
    s.after_read(0x1100, 64)
    length = struct.unpack_from("<H", reply, 0)[0]
    return reply[6:6 + length]


def test_sii_image_carries_identity_mailbox_and_categories() -> None:
    info = parse_sii(build_sii(el7_spec(), serial=7))
    assert (info.vendor, info.product, info.revision, info.serial) == (0x4321, 0x10B2, 1, 7)
    assert info.mailbox_out == (0x1000, 64) and info.mailbox_in == (0x1100, 64)
    assert info.categories == (10, 30, 40, 41) and info.name == "ELP-EC400S"
    dio = parse_sii(build_sii(DIO_SPEC))
    assert dio.mailbox_out == (0, 0) and 50 in dio.categories and 51 in dio.categories


@pytest.mark.skipif(not REFERENCE.exists(), reason="shared reference data not beside the checkout")
def test_sii_parser_reads_a_real_beckhoff_image() -> None:
    info = parse_sii((REFERENCE / "el2004-eeprom-dump.bin").read_bytes())
    assert info.vendor == 0x2 and info.product == 0x07D43052  # EL2004
    assert "EL2004" in info.name


def test_reference_dictionary_of_the_real_drive_is_parsed() -> None:
    od = parse_dump(REFERENCE_DUMP)
    assert len(od) > 800
    assert int.from_bytes(od[(0x608F, 1)].value, "little") == 10000
    assert int.from_bytes(od[(0x1018, 1)].value, "little") == 0x4321
    assert od[(0x1600, 1)].value == (0x60400010).to_bytes(4, "little")
    assert od[(0x1008, 0)].value.rstrip(b"\0") == b"L7EC-400S"
    assert od[(0x6060, 0)].writable and not od[(0x6041, 0)].writable


def test_the_emulated_drive_serves_the_real_drives_other_objects() -> None:
    chain = build_chain(CellConfig())
    model = chain.slaves[0].model
    assert isinstance(model, DriveSlave)
    assert model.sdo_read(0x1008, 0).rstrip(b"\0") == b"ELP-EC400S"  # our identity wins
    assert int.from_bytes(model.sdo_read(0x6072, 0), "little") == 3000  # the real drive's max torque


def test_al_state_machine_checks_the_mailbox_the_mapping_and_dc_sync() -> None:
    s = _drive()
    _al(s, AL_PREOP)
    assert s.al_error and s.al_code == AL_INVALID_MAILBOX and s.al_state == 1
    _mailboxes(s)
    _al(s, AL_PREOP | 0x10)  # acknowledge the error, ask again
    assert s.al_state == AL_PREOP and not s.al_error
    _al(s, AL_SAFEOP)  # SM2/SM3 not set up
    assert s.al_error and s.al_code == AL_INVALID_OUTPUTS
    lay = layout_for(s.spec)
    s.write(0x0810, struct.pack("<HHBBBBHHBBBB", lay.out_start, s.spec.output_bytes, 0x64, 0, 1, 0,
                                lay.in_start, s.spec.input_bytes, 0x20, 0, 1, 0), NOW)
    _al(s, AL_SAFEOP | 0x10)
    assert s.al_state == AL_SAFEOP and not s.al_error
    _al(s, AL_OP)  # no SYNC0
    assert s.al_error and s.al_code == AL_INVALID_DC_SYNC
    s.write(0x09A0, struct.pack("<I", 1_000_000), NOW)
    s.write(0x0981, b"\x03", NOW)
    _al(s, AL_OP | 0x10)
    assert s.al_state == AL_OP and not s.al_error


def test_sdo_expedited_normal_and_segmented_transfers_and_aborts() -> None:
    s = _drive()
    _mailboxes(s)
    _al(s, AL_PREOP)
    # Expedited upload of 0x6060 and download of 8.
    r = _sdo(s, struct.pack("<HBHB", 0x2000, 0x40, 0x6060, 0) + bytes(4))
    assert r[2] & 0xE0 == 0x40 and r[6] == 0
    r = _sdo(s, struct.pack("<HBHBb", 0x2000, 0x2F, 0x6060, 0, 8) + bytes(3))
    assert r[2] == 0x60
    assert s.model.sdo_read(0x6060, 0) == b"\x08"
    # A long object: segmented upload, then segmented download of new contents.
    value = bytes(range(100))
    s.model.od.add(0x2FF0, 0, value, writable=True)
    r = _sdo(s, struct.pack("<HBHB", 0x2000, 0x40, 0x2FF0, 0) + bytes(4))
    assert r[2] == 0x41 and struct.unpack_from("<I", r, 6)[0] == 100
    got = b""
    toggle = 0
    while True:
        r = _sdo(s, struct.pack("<HB", 0x2000, 0x60 | (toggle << 4)) + bytes(7))
        assert (r[2] >> 4) & 1 == toggle
        data = r[3:]
        if r[2] & 0x01:
            got += data[:len(data) - ((r[2] >> 1) & 7)]
            break
        got += data
        toggle ^= 1
    assert got[:100] == value
    new = bytes(reversed(value))
    first = 64 - 6 - 10
    r = _sdo(s, struct.pack("<HBHBI", 0x2000, 0x21, 0x2FF0, 0, 100) + new[:first])
    assert r[2] == 0x60
    r = _sdo(s, struct.pack("<HB", 0x2000, 0x01) + new[first:])
    assert r[2] & 0xE0 == 0x20
    assert s.model.sdo_read(0x2FF0, 0) == new
    # Aborts: an object that does not exist, a read-only object, the PDO mapping outside PRE-OP.
    r = _sdo(s, struct.pack("<HBHB", 0x2000, 0x40, 0x2FFF, 0) + bytes(4))
    assert r[2] == 0x80 and struct.unpack_from("<I", r, 6)[0] == 0x06020000
    r = _sdo(s, struct.pack("<HBHBH", 0x2000, 0x2B, 0x6041, 0, 1) + bytes(2))
    assert r[2] == 0x80 and struct.unpack_from("<I", r, 6)[0] == 0x06010002


def test_a_drive_in_op_without_new_outputs_faults_on_the_watchdog() -> None:
    chain = build_chain(CellConfig())
    s = chain.slaves[0]
    model = s.model
    assert isinstance(model, DriveSlave)
    model.sdo_write(0x6060, 0, b"\x08")
    s._set_al(AL_OP, 0)
    out = s.layout.out_start
    t = NOW
    for cw in (0x00, 0x00, 0x06, 0x07, 0x0F, 0x0F):  # outputs arrive every period, as LRW would bring them
        s.mem[out:out + 8] = struct.pack("<HiH", cw, 0, 0)
        s.last_output_ns, s.outputs_seen = t, True
        t += 1_000_000
        chain.tick(1e-3, t)
    assert model.drive.state.name == "OPERATION_ENABLED"
    for _ in range(99):  # the frames stop: 99 ms is still inside the 100 ms watchdog
        t += 1_000_000
        chain.tick(1e-3, t)
    assert model.drive.state.name == "OPERATION_ENABLED"
    for _ in range(10):
        t += 1_000_000
        chain.tick(1e-3, t)
    assert model.drive.error_code == ERR_SYNC_WATCHDOG
    assert model.drive.state.name in ("FAULT_REACTION_ACTIVE", "FAULT")


def test_control_commands_reach_the_plant_and_refuse_nonsense() -> None:
    chain = build_chain(CellConfig())
    assert handle_command(chain, {"cmd": "belt", "speed_mm_s": 200.0}) == {"ok": True}
    assert handle_command(chain, {"cmd": "status"})["slaves"][4]["speed_mm_s"] == 200.0
    assert not handle_command(chain, {"cmd": "fly"})["ok"]
    with pytest.raises(ValueError, match="not a drive"):
        handle_command(chain, {"cmd": "drive_fault", "position": 4, "code": 1})
    handle_command(chain, {"cmd": "remove", "position": 4})
    assert len(chain.present) == 3
    handle_command(chain, {"cmd": "reconnect"})
    assert len(chain.present) == 5


def test_models_of_the_configured_chain_match_its_specs() -> None:
    cfg = CellConfig()
    specs = chain_specs(cfg)
    models = slave_models(cfg, specs)
    assert [m.spec.kind for m in models] == list(cfg.ethercat.chain)


def test_a_lost_mailbox_reply_is_presented_again_on_the_repeat_request() -> None:
    s = _drive()
    _mailboxes(s)
    _al(s, AL_PREOP)
    first = _sdo(s, struct.pack("<HBHB", 0x2000, 0x40, 0x1018, 1) + bytes(4))  # reading it empties SM1
    assert not s.mem[0x080D] & 0x08
    status = struct.unpack_from("<H", s.mem, 0x080D)[0]
    s.write(0x080D, struct.pack("<H", status ^ 0x0200), NOW)  # toggle the repeat request, as SOEM does
    assert s.mem[0x080F] & 0x02 == 0x02  # acknowledged
    assert s.mem[0x080D] & 0x08
    again = s.read(0x1100, 64, NOW)
    assert again[6:6 + len(first)] == first
