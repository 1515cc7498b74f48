"""SII (slave information interface, the ESC's EEPROM) images in the ETG.2010 layout SOEM reads.

Word addresses (16-bit words): 0x08 vendor, 0x0A product, 0x0C revision, 0x0E serial, 0x18/0x19 receive
(master → slave) mailbox offset/size, 0x1A/0x1B send mailbox offset/size, 0x1C mailbox protocols,
0x3E size, 0x3F version; categories from word 0x40: u16 type, u16 length in words, data. Categories
written: 10 strings, 30 general, 40 FMMU, 41 sync managers, and for slaves without CoE, 50/51 TxPDO/RxPDO.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from cell.io.ethercat.slaves import PdoEntry, SlaveSpec

CAT_STRINGS = 10
CAT_GENERAL = 30
CAT_FMMU = 40
CAT_SM = 41
CAT_TXPDO = 50
CAT_RXPDO = 51
CAT_END = 0xFFFF

MBX_COE = 0x0004
MBX_FOE = 0x0008


@dataclass(frozen=True)
class SyncManagerSpec:
    """One SM as the SII describes it: start address, length, control byte, enable, type (1..4)."""

    start: int
    length: int
    control: int
    enable: int
    sm_type: int


@dataclass(frozen=True)
class SiiLayout:
    """Where a slave keeps its mailboxes and process data."""

    mailbox_out: tuple[int, int]  # (start, length), master → slave; (0, 0) without a mailbox
    mailbox_in: tuple[int, int]
    sync_managers: tuple[SyncManagerSpec, ...]
    out_start: int  # physical start of the output process data
    in_start: int


def layout_for(spec: SlaveSpec) -> SiiLayout:
    """The memory layout an emulated slave of ``spec`` uses (as the EL7 dump shows for mailbox slaves)."""
    if spec.has_coe:
        out_start, in_start = 0x1200, 0x1400
        sms: tuple[SyncManagerSpec, ...] = (
               SyncManagerSpec(0x1000, 64, 0x26, 1, 1), SyncManagerSpec(0x1100, 64, 0x22, 1, 2),
               SyncManagerSpec(out_start, spec.output_bytes, 0x64, 1, 3),
               SyncManagerSpec(in_start, spec.input_bytes, 0x20, 1, 4))
        return SiiLayout((0x1000, 64), (0x1100, 64), sms, out_start, in_start)
    out_start, in_start = 0x0F00, 0x1000
    sms = (SyncManagerSpec(out_start, spec.output_bytes, 0x44, 1, 3),
           SyncManagerSpec(in_start, spec.input_bytes, 0x00, 1, 4))
    return SiiLayout((0, 0), (0, 0), sms, out_start, in_start)


def _category(ctype: int, data: bytes) -> bytes:
    if len(data) % 2:
        data += b"\0"
    return struct.pack("<HH", ctype, len(data) // 2) + data


def _pdo_category(ctype: int, pdo_index: int, entries: tuple[PdoEntry, ...], sm: int) -> bytes:
    body = struct.pack("<HBBBBH", pdo_index, len(entries), sm, 0, 0, 0)
    for e in entries:
        body += struct.pack("<HBBBBH", e.index, e.subindex, 0, 0, e.bits, 0)
    return _category(ctype, body)


def _bit_entries(base_index: int, count: int) -> tuple[PdoEntry, ...]:
    return tuple(PdoEntry(base_index, n, 1) for n in range(1, count + 1))


def build_sii(spec: SlaveSpec, serial: int = 1, size_bytes: int = 2048) -> bytes:
    """An SII image for an emulated slave of ``spec``: identity, mailbox, strings, general, FMMU, SM."""
    lay = layout_for(spec)
    img = bytearray(b"\xff" * size_bytes)
    hdr = bytearray(0x80)
    struct.pack_into("<H", hdr, 0, 0x0C08)  # PDI control
    struct.pack_into("<IIII", hdr, 0x08 * 2, spec.vendor, spec.product, spec.revision, serial)
    proto = (MBX_COE | MBX_FOE) if spec.has_coe else 0
    struct.pack_into("<HHHHH", hdr, 0x18 * 2, lay.mailbox_out[0], lay.mailbox_out[1], lay.mailbox_in[0],
                     lay.mailbox_in[1], proto)
    struct.pack_into("<HH", hdr, 0x3E * 2, size_bytes // 128 - 1, 1)
    img[0:0x80] = hdr
    strings = [spec.name.encode("ascii"), spec.kind.encode("ascii"), b"cell emulated slave"]
    sdat = bytes([len(strings)]) + b"".join(bytes([len(s)]) + s for s in strings)
    general = bytearray(32)
    general[0], general[1], general[2], general[3] = 2, 0, 1, 1  # group, image, order, name: string 1
    if spec.has_coe:
        general[5] = 0x0D  # CoE details: SDO, SDO info, PDO assign (no complete access)
        general[6] = 0x01  # FoE
    general[9] = 1 if spec.kind == "el7_drive" else 0  # DS402 channels
    fmmus = b"\x01\x02\x03\xff" if spec.has_coe else b"\x01\x02"
    smd = b"".join(struct.pack("<HHBBBB", s.start, s.length, s.control, 0, s.enable, s.sm_type)
                   for s in lay.sync_managers)
    body = (_category(CAT_STRINGS, sdat) + _category(CAT_GENERAL, bytes(general)) + _category(CAT_FMMU, fmmus)
            + _category(CAT_SM, smd))
    if not spec.has_coe:
        # Without CoE the master takes the process-data sizes from the SII's PDO categories.
        sm_out = 0
        sm_in = 1
        body += _pdo_category(CAT_RXPDO, 0x1600, _bit_entries(0x7000, 8 * spec.output_bytes), sm_out)
        body += _pdo_category(CAT_TXPDO, 0x1A00, _bit_entries(0x6000, 8 * spec.input_bytes), sm_in)
    body += struct.pack("<H", CAT_END)
    img[0x80:0x80 + len(body)] = body
    return bytes(img)


@dataclass(frozen=True)
class SiiIdentity:
    """What the first words of an SII say."""

    vendor: int
    product: int
    revision: int
    serial: int
    mailbox_out: tuple[int, int]
    mailbox_in: tuple[int, int]
    mailbox_protocols: int
    categories: tuple[int, ...]
    name: str


def parse_sii(img: bytes) -> SiiIdentity:
    """Identity, mailbox and category list of an SII image (ours or a real device's)."""
    def w(i: int) -> int:
        return int(struct.unpack_from("<H", img, i * 2)[0])

    vendor, product, revision, serial = struct.unpack_from("<IIII", img, 0x10)
    cats: list[int] = []
    name = ""
    i = 0x40
    while i * 2 + 4 <= len(img):
        t, n = w(i), w(i + 1)
        if t == CAT_END or t == 0xFFFF:
            break
        cats.append(t)
        if t == CAT_STRINGS and n:
            data = img[(i + 2) * 2:(i + 2 + n) * 2]
            if data and data[0] >= 1:
                name = data[2:2 + data[1]].decode("latin-1")
        i += 2 + n
    return SiiIdentity(vendor, product, revision, serial, (w(0x18), w(0x19)), (w(0x1A), w(0x1B)), w(0x1C),
                       tuple(cats), name)
