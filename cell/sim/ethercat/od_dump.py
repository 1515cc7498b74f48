"""Reading a SOEM ``slaveinfo -sdo`` dump into an object dictionary.

The reference dump of a real Leadshine EL7-family drive (shared/reference/ethercat) lists every object
with its data type, bit length, access flags and the value the drive returned; the emulated drive serves
those, so a master reading any of them gets what the real drive would say.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from cell.io.ethercat.fake.slave_models import ObjectDictionary

_IDX = re.compile(r"^ Index: ([0-9a-fA-F]{4}) Datatype: ([0-9a-fA-F]{4}) Objectcode: ([0-9a-fA-F]{2}) "
                  r"Name: (.*)$")
_SUB = re.compile(r"^  Sub: ([0-9a-fA-F]{2}) Datatype: ([0-9a-fA-F]{4}) Bitlength: ([0-9a-fA-F]{4}) "
                  r"Obj\.access: ([0-9a-fA-F]{4}) Name: (.*)$")
_VAL = re.compile(r"^          Value :(.*)$")
_STRING_TYPES = {0x0009, 0x000A, 0x000B}  # visible string, octet string, unicode string
_WRITE_ACCESS = 0x0038  # write in PRE-OP, SAFE-OP or OP (ETG.1000.6 object access bits 3..5)


@dataclass
class DumpEntry:
    """One subindex as the dump shows it."""

    index: int
    subindex: int
    datatype: int
    bits: int
    access: int
    name: str
    value: bytes

    @property
    def writable(self) -> bool:
        """True if the master may write it in some state."""
        return bool(self.access & _WRITE_ACCESS)


def parse_dump(path: str | Path) -> dict[tuple[int, int], DumpEntry]:
    """Every (index, subindex) the dump lists, with the value bytes the device returned."""
    out: dict[tuple[int, int], DumpEntry] = {}
    index: int | None = None
    last: DumpEntry | None = None
    for line in Path(path).read_text(encoding="latin-1").splitlines():
        m = _IDX.match(line)
        if m:
            index = int(m.group(1), 16)
            last = None
            continue
        m = _SUB.match(line)
        if m and index is not None:
            bits = int(m.group(3), 16)
            last = DumpEntry(index, int(m.group(1), 16), int(m.group(2), 16), bits, int(m.group(4), 16),
                             m.group(5).strip(), bytes((bits + 7) // 8))
            out[(index, last.subindex)] = last
            continue
        m = _VAL.match(line)
        if m and last is not None:
            text = m.group(1)
            n = (last.bits + 7) // 8
            if last.datatype in _STRING_TYPES:
                last.value = text.encode("latin-1")[:n].ljust(n, b"\0")
            else:
                hm = re.match(r"0x([0-9a-fA-F]+)", text)
                if hm:
                    v = int(hm.group(1), 16)
                    last.value = (v & ((1 << (8 * n)) - 1)).to_bytes(n, "little") if n else b""
    return out


def extend_dictionary(od: ObjectDictionary, dump: dict[tuple[int, int], DumpEntry]) -> int:
    """Add every dumped object the dictionary does not define yet; returns how many were added.

    Objects the model defines itself (identity, PDO mapping, the CiA 402 objects it runs on) win.
    """
    added = 0
    for key, e in dump.items():
        if key in od.objects or e.bits == 0:
            continue
        od.add(e.index, e.subindex, e.value, writable=e.writable)
        added += 1
    return added
