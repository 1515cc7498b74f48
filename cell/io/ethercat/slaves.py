"""The EtherCAT slaves the cell knows: identities and process-data images.

Process data are little-endian packed ``ctypes`` structures laid over byte buffers, so every backend
(the SOEM master's IO map, the fake bus, the emulator) reads and writes the same bytes through the same
typed fields, without copying or allocating per field.

* ``el7_drive``: a Leadshine EL7-family CiA 402 servo drive. RxPDO 0x1600 is the drive's default
  mapping; TxPDO 0x1A00 is its default mapping extended with 0x606C (velocity actual) and 0x60F4
  (following error), which the cell logs and supervises. Identity as the real drive in
  shared/reference/ethercat reports it (vendor 0x4321, product 0x10B2); a line with other EL7 variants
  sets ``ethercat.drive_product_code``.
* ``dio``: an 8-in / 8-out 24 V digital I/O terminal (Beckhoff EL1859 identity): output 0 drives the
  suction valve, input 0 is the vacuum switch.
* ``encoder``: an incremental encoder interface (Beckhoff EL5101 identity) counting the belt encoder.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

from cell.config.schema import CellConfig

u8, i8, u16, u32, i32 = ctypes.c_uint8, ctypes.c_int8, ctypes.c_uint16, ctypes.c_uint32, ctypes.c_int32


class El7Outputs(ctypes.LittleEndianStructure):
    """RxPDO 0x1600 of the EL7 drive (master → drive)."""

    _pack_ = 1
    _fields_ = (("controlword", u16), ("target_position", i32), ("touch_probe_function", u16))


class El7Inputs(ctypes.LittleEndianStructure):
    """TxPDO 0x1A00 of the EL7 drive (drive → master), extended with velocity and following error."""

    _pack_ = 1
    _fields_ = (("error_code", u16), ("statusword", u16), ("mode_display", i8), ("position_actual", i32),
                ("touch_probe_status", u16), ("touch_probe_position", i32), ("digital_inputs", u32),
                ("velocity_actual", i32), ("following_error", i32))


class DioOutputs(ctypes.LittleEndianStructure):
    """Eight 24 V outputs, one bit each (bit 0: suction valve)."""

    _pack_ = 1
    _fields_ = (("outputs", u8),)


class DioInputs(ctypes.LittleEndianStructure):
    """Eight 24 V inputs, one bit each (bit 0: vacuum switch)."""

    _pack_ = 1
    _fields_ = (("inputs", u8),)


class EncoderOutputs(ctypes.LittleEndianStructure):
    """Encoder interface control (bit 2: set counter to ``set_counter``)."""

    _pack_ = 1
    _fields_ = (("control", u16), ("set_counter", u32))


class EncoderInputs(ctypes.LittleEndianStructure):
    """Encoder interface status and the 32-bit counter."""

    _pack_ = 1
    _fields_ = (("status", u16), ("counter", u32), ("latch", u32))


ENCODER_CONTROL_SET_COUNTER = 1 << 2
ENCODER_STATUS_SET_COUNTER_DONE = 1 << 2


@dataclass(frozen=True)
class PdoEntry:
    """One mapped object: index, subindex, length in bits."""

    index: int
    subindex: int
    bits: int

    @property
    def mapping_value(self) -> int:
        """The 32-bit value written into a 0x16xx/0x1Axx mapping entry."""
        return (self.index << 16) | (self.subindex << 8) | self.bits


@dataclass(frozen=True)
class SlaveSpec:
    """What the cell expects of one kind of slave."""

    kind: str
    name: str
    vendor: int
    product: int
    revision: int
    outputs: type[ctypes.Structure]
    inputs: type[ctypes.Structure]
    rx_pdo: tuple[int, tuple[PdoEntry, ...]] | None = None  # assigned to SM2 in PRE-OP, if configurable
    tx_pdo: tuple[int, tuple[PdoEntry, ...]] | None = None  # assigned to SM3
    has_coe: bool = True
    has_dc: bool = True

    @property
    def output_bytes(self) -> int:
        """Size of the outputs image."""
        return ctypes.sizeof(self.outputs)

    @property
    def input_bytes(self) -> int:
        """Size of the inputs image."""
        return ctypes.sizeof(self.inputs)


EL7_RX_PDO = (0x1600, (PdoEntry(0x6040, 0, 16), PdoEntry(0x607A, 0, 32), PdoEntry(0x60B8, 0, 16)))
EL7_TX_PDO = (0x1A00, (PdoEntry(0x603F, 0, 16), PdoEntry(0x6041, 0, 16), PdoEntry(0x6061, 0, 8),
                       PdoEntry(0x6064, 0, 32), PdoEntry(0x60B9, 0, 16), PdoEntry(0x60BA, 0, 32),
                       PdoEntry(0x60FD, 0, 32), PdoEntry(0x606C, 0, 32), PdoEntry(0x60F4, 0, 32)))

ENCODER_RX_PDO = (0x1600, (PdoEntry(0x7000, 1, 16), PdoEntry(0x7000, 2, 32)))
ENCODER_TX_PDO = (0x1A00, (PdoEntry(0x6000, 1, 16), PdoEntry(0x6000, 2, 32), PdoEntry(0x6000, 3, 32)))

LEADSHINE_VENDOR = 0x00004321
BECKHOFF_VENDOR = 0x00000002


def el7_spec(product: int = 0x000010B2, revision: int = 0x00000001) -> SlaveSpec:
    """The EL7-family drive's spec, with the product code and revision of the line's drives."""
    return SlaveSpec("el7_drive", "ELP-EC400S", LEADSHINE_VENDOR, product, revision, El7Outputs, El7Inputs,
                     EL7_RX_PDO, EL7_TX_PDO)


DIO_SPEC = SlaveSpec("dio", "EL1859", BECKHOFF_VENDOR, 0x07433052, 0x00110000, DioOutputs, DioInputs,
                     has_coe=False, has_dc=False)
ENCODER_SPEC = SlaveSpec("encoder", "EL5101", BECKHOFF_VENDOR, 0x13ED3052, 0x03FE0000, EncoderOutputs,
                         EncoderInputs, ENCODER_RX_PDO, ENCODER_TX_PDO, has_dc=True)

SLAVE_KINDS = ("el7_drive", "dio", "encoder")


def spec_for(kind: str, drive_product: int = 0x000010B2) -> SlaveSpec:
    """The spec of a slave kind named in the configuration's chain."""
    if kind == "el7_drive":
        return el7_spec(drive_product)
    if kind == "dio":
        return DIO_SPEC
    if kind == "encoder":
        return ENCODER_SPEC
    raise ValueError(f"unknown slave kind {kind!r} (known: {', '.join(SLAVE_KINDS)})")


# ctypes checks at import: the images must be exactly the mapped sizes.
assert ctypes.sizeof(El7Outputs) == sum(e.bits for e in EL7_RX_PDO[1]) // 8
assert ctypes.sizeof(El7Inputs) == sum(e.bits for e in EL7_TX_PDO[1]) // 8
assert ctypes.sizeof(EncoderOutputs) == sum(e.bits for e in ENCODER_RX_PDO[1]) // 8
assert ctypes.sizeof(EncoderInputs) == sum(e.bits for e in ENCODER_TX_PDO[1]) // 8


def chain_specs(cfg: CellConfig) -> list[SlaveSpec]:
    """The configured chain, position 1 first."""
    return [spec_for(kind, cfg.ethercat.drive_product_code) for kind in cfg.ethercat.chain]
