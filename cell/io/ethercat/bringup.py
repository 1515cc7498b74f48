"""The per-slave setup written in PRE-OP, shared by every backend so that all bring a slave up alike.

For a drive: cyclic synchronous position mode (0x6060 = 8), the PDO assignment of SM2/SM3 (the EL7
defaults, TxPDO extended with velocity and following error), the following-error window (0x6065).
Each step is a plain (index, subindex, bytes) write; a backend performs them through its own SDO path.
After the writes, :func:`read_scaling` reads the drive's position scaling where it offers it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from cell.io.ethercat.bus import BusError
from cell.io.ethercat.cia402 import MODE_CSP, PositionScaling
from cell.io.ethercat.slaves import SlaveSpec


@dataclass(frozen=True)
class SdoStep:
    """One SDO write of the bring-up."""

    index: int
    subindex: int
    data: bytes
    why: str


def _u(bits: int, v: int) -> bytes:
    return int(v).to_bytes(bits // 8, "little", signed=False)


def setup_steps(spec: SlaveSpec, following_error_window_counts: int) -> list[SdoStep]:
    """The writes that configure a slave of ``spec`` in PRE-OP, in the order they must happen."""
    if not spec.has_coe:
        return []
    steps: list[SdoStep] = []
    if spec.kind == "el7_drive":
        steps.append(SdoStep(0x6060, 0, MODE_CSP.to_bytes(1, "little", signed=True), "mode: CSP"))
    for assign, pdo in ((0x1C12, spec.rx_pdo), (0x1C13, spec.tx_pdo)):
        if pdo is None:
            continue
        index, entries = pdo
        # CiA 301 order: clear the assignment, rewrite the mapping, then assign it again.
        steps.append(SdoStep(assign, 0, _u(8, 0), f"clear 0x{assign:04X}"))
        steps.append(SdoStep(index, 0, _u(8, 0), f"clear mapping 0x{index:04X}"))
        for n, e in enumerate(entries, start=1):
            steps.append(SdoStep(index, n, _u(32, e.mapping_value),
                                 f"map 0x{e.index:04X}:{e.subindex:02X} into 0x{index:04X}"))
        steps.append(SdoStep(index, 0, _u(8, len(entries)), f"0x{index:04X} has {len(entries)} entries"))
        steps.append(SdoStep(assign, 1, _u(16, index), f"assign 0x{index:04X}"))
        steps.append(SdoStep(assign, 0, _u(8, 1), f"0x{assign:04X} has 1 PDO"))
    if spec.kind == "el7_drive":
        steps.append(SdoStep(0x6065, 0, _u(32, following_error_window_counts), "following-error window"))
    return steps


def read_scaling(sdo_read: Callable[[int, int], bytes], reduction: float, default_counts_per_rev: int,
                 zero_offset_counts: int = 0) -> tuple[PositionScaling, str]:
    """The drive's position scaling from 0x608F/0x6091/0x6092, or the configured one if it lacks them.

    ``sdo_read`` raises :class:`BusError` for an object the drive lacks. Returns the scaling and a
    line saying where it came from.
    """
    def u32(index: int, sub: int) -> int:
        return int.from_bytes(sdo_read(index, sub)[:4], "little")

    try:
        enc = (u32(0x608F, 1), u32(0x608F, 2))
        gear = (u32(0x6091, 1), u32(0x6091, 2))
        feed = (u32(0x6092, 1), u32(0x6092, 2))
    except BusError as exc:  # the drive refused one of them: use the configured scaling
        return (PositionScaling(float(default_counts_per_rev), reduction, zero_offset_counts),
                f"drive offers no scaling objects ({exc}); using {default_counts_per_rev} counts/rev")
    scaling = PositionScaling.from_drive_objects(enc[0], enc[1], gear[0], gear[1], feed[0], feed[1],
                                                 reduction, zero_offset_counts)
    return scaling, (f"0x608F {enc[0]}/{enc[1]}, 0x6091 {gear[0]}/{gear[1]}, 0x6092 {feed[0]}/{feed[1]}: "
                     f"{scaling.counts_per_motor_rev:g} counts per motor turn")
