"""Procedural flat WEEE devices for the X-ray twin: parts with shapes, materials and thicknesses, and labels.

A :class:`Device` is a set of :class:`Part` s, each a shape of one material with a thickness and a height
(:mod:`cell.sim.xray.parts`, which also holds the builder and the cells every generator shares).

Each device carries its batteries as :class:`Battery` labels: the paper's class (``cylindrical``,
``pouch``, ``button``, ``other``), the cell type and its footprint; the battery's parts are among the
device's parts. Kinds and what they contain (:data:`BATTERY_LABELS`):

=====================  ======================================================================
kind                   batteries
=====================  ======================================================================
``phone``              exactly 1 pouch
``tablet``             1–3 pouch (cells side by side)
``power_bank_pouch``   1–2 pouch
``power_bank_18650``   1–4 cylindrical (18650)
``laptop_pack``        3–8 cylindrical (18650 / 21700 clusters)
``remote``             2 other (alkaline AA or AAA)
``toy``                1–4 other (alkaline AA/AAA, or one prismatic Li-ion cell)
``watch``              exactly 1 button (CR20xx or SR626)
``key_fob``            exactly 1 button (CR2016/2025/2032)
``pcb_gadget``,        none
``charger``,
``bracket``, ``cable``
=====================  ======================================================================

These are the default pool (:data:`KINDS`), today's layouts, on which the shipped models were trained:
``generate_device(kind, rng)`` and the belts drawn with the default :class:`Variety` give them draw for draw.
:class:`Variety` opts in to a harder twin: layout variants within the battery kinds (each generator's
docstring says which; counts widen as :data:`LABELS` says), battery kinds drawn empty (:func:`emptied`),
devices turned over (:func:`upside_down`), the further families of :mod:`cell.sim.xray.families`
(:data:`EXTRA_KINDS`) and loose cells (:data:`LOOSE_CELL`). :data:`LABELS` is the one table of what every
kind holds; :data:`BATTERY_LABELS` is its default-pool view.

Alkaline AA/AAA and prismatic cells are class ``other`` (issue 5's reading of the paper's four classes);
the one place that says so is :data:`CELL_CLASS`. Dimensions and thicknesses follow DESIGN.md §8; where
§8 names none (component sizes, layouts) the numbers are typical of such products and say so beside them.
Materials the library lacks are stood in for, each said where it is used (silicone keypads as ABS/PC,
nickel strips as steel, mould compound as FR-4, silver oxide as the MnO2 cathode, PVC insulation as the
belt's PVC).

:func:`generate_device` builds one device of a kind from a generator: the same generator state gives the
same device, part for part.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from cell.sim.xray.families import GENERATORS as _FAMILY_GENERATORS
from cell.sim.xray.families import LOOSE_CELL
from cell.sim.xray.parts import (
    _COINS,
    CELL_CLASS,
    Battery,
    BoolArray,
    Circle,
    Cylinder,
    Device,
    FloatArray,
    Part,
    Polygon,
    Rect,
    Shape,
    _alkaline,
    _at,
    _Build,
    _camera,
    _coil,
    _coin,
    _cylindrical,
    _magnet,
    _pcb,
    _pouch,
    _prismatic,
    _speaker,
    upside_down,
)

__all__ = [  # what other modules take from here: the kinds and the options, and the parts they are built of
    "ALL_KINDS", "BATTERY_FREE_KINDS", "BATTERY_KINDS", "BATTERY_LABELS", "CELL_CLASS", "EXTRA_BATTERY_FREE_KINDS",
    "EXTRA_BATTERY_KINDS", "EXTRA_KINDS", "KINDS", "LABELS", "LOOSE_CELL", "Battery", "BoolArray", "Circle",
    "Cylinder", "Device", "FloatArray", "KindLabel", "Part", "Polygon", "Rect", "Shape", "Variety", "emptied",
    "generate_device", "holds_battery", "random_kind", "upside_down",
]

_ALL_CLASSES: tuple[str, ...] = tuple(dict.fromkeys(CELL_CLASS.values()))


@dataclass(frozen=True)
class KindLabel:
    """What a device of a kind holds: the classes of its batteries, how many today's layout holds
    (``fewest`` … ``most``), and how many its layout variants hold (``varied``; None: as many).

    A battery kind drawn empty (:attr:`Variety.empty_share`) holds none whatever the table says."""

    classes: tuple[str, ...]
    fewest: int
    most: int
    varied: tuple[int, int] | None = None

    @property
    def holds_battery(self) -> bool:
        """Whether a device of the kind (not drawn empty) holds batteries."""
        return self.most > 0

    def counts(self, variants: bool) -> tuple[int, int]:
        """(fewest, most) batteries, with or without the layout variants."""
        return self.varied if variants and self.varied is not None else (self.fewest, self.most)


_NONE = KindLabel((), 0, 0)

LABELS: Mapping[str, KindLabel] = {
    "phone": KindLabel(("pouch",), 1, 1),
    "tablet": KindLabel(("pouch",), 1, 3),
    "power_bank_pouch": KindLabel(("pouch",), 1, 2),
    "power_bank_18650": KindLabel(("cylindrical",), 1, 4, (1, 6)),
    "laptop_pack": KindLabel(("cylindrical",), 3, 8, (3, 12)),
    "remote": KindLabel(("other",), 2, 2, (2, 4)),
    "toy": KindLabel(("other",), 1, 4),
    "watch": KindLabel(("button",), 1, 1),
    "key_fob": KindLabel(("button",), 1, 1, (1, 2)),
    "pcb_gadget": _NONE,
    "charger": _NONE,
    "bracket": _NONE,
    "cable": _NONE,
    # the further families (Variety.new_kinds; generators in cell.sim.xray.families)
    "dc_motor": _NONE,
    "hard_disk": _NONE,
    "transformer": _NONE,
    "loudspeaker": _NONE,
    "relay_board": _NONE,
    "vape": KindLabel(("cylindrical", "pouch"), 1, 1),
    "earbuds_case": KindLabel(("pouch", "button"), 1, 3),
    "smartwatch": KindLabel(("pouch",), 1, 1),
    "toothbrush": KindLabel(("cylindrical",), 1, 1),
    # a cell lying on the belt by itself (Variety.loose_cell_share)
    "loose_cell": KindLabel(_ALL_CLASSES, 1, 1),
}
"""Every kind the generator makes → what its devices hold: the one table of the twin's labels."""

EXTRA_KINDS: tuple[str, ...] = ("dc_motor", "hard_disk", "transformer", "loudspeaker", "relay_board", "vape",
                                "earbuds_case", "smartwatch", "toothbrush")
"""The further families of WEEE, outside the default pools (:attr:`Variety.new_kinds` adds them)."""
"""The kind of a cell lying on the belt by itself (:attr:`Variety.loose_cell_share`)."""

KINDS: tuple[str, ...] = tuple(k for k in LABELS if k not in EXTRA_KINDS and k != LOOSE_CELL)
"""The default pool: the kinds today's models were trained on."""
ALL_KINDS: tuple[str, ...] = tuple(LABELS)

BATTERY_LABELS: Mapping[str, tuple[str, int, int]] = {
    k: (LABELS[k].classes[0] if LABELS[k].classes else "", LABELS[k].fewest, LABELS[k].most) for k in KINDS}
"""kind → (battery class, fewest, most batteries) a device of a default kind has with today's layouts."""

BATTERY_KINDS: tuple[str, ...] = tuple(k for k in KINDS if LABELS[k].holds_battery)
BATTERY_FREE_KINDS: tuple[str, ...] = tuple(k for k in KINDS if k not in BATTERY_KINDS)
EXTRA_BATTERY_KINDS: tuple[str, ...] = tuple(k for k in EXTRA_KINDS if LABELS[k].holds_battery)
EXTRA_BATTERY_FREE_KINDS: tuple[str, ...] = tuple(k for k in EXTRA_KINDS if k not in EXTRA_BATTERY_KINDS)

# --- device kinds ----------------------------------------------------------------------------------------

def _phone(b: _Build) -> Device:
    """A smartphone: 138–166 × 66–78 × 7–9.5 mm; back of glass, plastic or aluminium; aluminium (or plastic)
    frame ring; aluminium mid-plate; cover glass and display; one pouch cell (3–5.5 mm); logic board with
    shields at the top, cameras, speakers, vibration motor, USB-C, screws, often a charging coil.

    Layout variants: the battery centred with the board at the top (today's layout); off-centre across
    (narrower, 70–90 %) and turned by up to ±3°; narrower (55–68 % of the width) with a second board
    strip beside it; or the board reaching 8–20 mm over the battery's top end, above it."""
    L, W, T = b.u(138, 166), b.u(66, 78), b.u(7.0, 9.5)
    r = b.u(6.0, 11.0)
    back = str(b.rng.choice(["cover_glass", "abs_pc", "aluminium"]))
    b.rect("back", back, {"cover_glass": 0.6, "abs_pc": 1.2, "aluminium": 0.7}[back], (0, 0), L, W, 0, r)
    frame = "aluminium" if b.rng.random() < 0.75 else "abs_pc"
    b.rect("frame", frame, T - 1.4, (0, 0), L, W, 0, r, wall=b.u(1.2, 2.0))
    b.rect("mid_plate", "aluminium", b.u(0.5, 0.8), (0, 0), L - 4, W - 4, 0, r - 2)
    b.rect("cover_glass", "cover_glass", b.u(0.55, 0.8), (0, 0), L - 0.6, W - 0.6, 0, r - 0.3)
    b.rect("display", "cover_glass", 0.25, (0, 0), L - 3, W - 3, 0, r - 1.5)
    b.rect("display_shield", "copper", 0.03, (0, 0), L - 4, W - 4, 0, r - 2)
    # layout along x: bottom zone (speaker, USB-C), battery, logic board at the top
    x0 = -L / 2 + 17.0
    Lb, Wb = b.u(0.45, 0.55) * L, W - b.u(10.0, 16.0)
    layout = b.variant(("centred", "off_centre", "beside", "over"), "centred")
    yb, turn, board_z, side = 0.0, 0.0, 0.0, 1.0
    if layout == "off_centre":
        Wb *= b.vu(0.7, 0.9)
        yb, turn = b.vu(-1.0, 1.0) * (W - 10.0 - Wb) / 2, b.vu(-0.05, 0.05)
    elif layout == "beside":
        Lb, Wb, side = b.vu(0.55, 0.7) * L, b.vu(0.55, 0.68) * W, 1.0 if b.vu(0.0, 1.0) < 0.5 else -1.0
        yb = side * (W / 2 - 5.0 - Wb / 2)
    stack = b.u(3.0, min(5.5, T - 2.5))
    _pouch(b, (x0 + Lb / 2, yb), Lb, Wb, stack, b.i(0, 1) * math.pi + turn)
    top0 = x0 + Lb + 2.0
    if layout == "over":
        top0, board_z = top0 - 2.0 - b.vu(8.0, 20.0), stack + 0.3
    board_len = L / 2 - 3.0 - top0
    _pcb(b, (top0 + board_len / 2, 0.0), board_len, W - 10.0, 0, (0.8, 1.0), (2, 5), (10, 25),
         shields=b.i(1, 3), connectors=b.i(1, 3), z=board_z)
    if layout == "beside":
        strip_w = W - 12.0 - Wb
        _pcb(b, (x0 + Lb / 2, -side * (W / 2 - 5.0 - strip_w / 2)), Lb - 4.0, strip_w, 0, (0.8, 1.0), (1, 3),
             (4, 12))
    cam = b.u(8.0, 12.0)
    for k in range(b.i(1, 3)):
        _camera(b, (L / 2 - 6.0 - cam / 2, W / 2 - 6.0 - cam / 2 - k * (cam + 1.5)), cam)
    _speaker(b, (-L / 2 + 9.0, -W / 4), 14.0, 9.0)
    _speaker(b, (L / 2 - 4.0, 0.0), 10.0, 3.0)  # earpiece
    b.rect("usb_c_shell", "steel", 0.5, (-L / 2 + 4.0, 0.0), 7.0, 9.0, 0, 1.0)
    b.rect("vibration_motor", "steel", 0.4, (-L / 2 + 9.0, W / 4), 9.0, 8.0, 0, 1.0)
    _magnet(b, (-L / 2 + 9.0, W / 4), 5.0, 4.0)
    if b.rng.random() < 0.5:
        _coil(b, (x0 + Lb / 2, 0.0), min(22.0, Wb / 2), 8.0, b.u(0.15, 0.25))
    b.rect("sim_tray", "steel", 0.35, (top0 + 8.0, -W / 2 + 6.0), 15.0, 11.0, 0, 1.0)
    b.rect("flex", "copper", 0.03, (x0 + Lb / 2, W / 2 - 4.0), Lb, 3.0)
    for sx, sy in ((L / 2 - 4.0, -W / 2 + 4.0), (top0 + 2.0, W / 2 - 4.0), (top0 + 2.0, -W / 2 + 4.0),
                   (-L / 2 + 3.5, W / 2 - 4.0), (-L / 2 + 3.5, -W / 2 + 4.0))[:b.i(2, 5)]:
        b.screw((sx, sy))
    return b.device("phone")


def _tablet(b: _Build) -> Device:
    """A tablet: 200–280 × 135–190 × 6–8 mm; aluminium unibody or plastic back with upright side walls;
    cover glass over an LCD (glass, light guide, steel back plate); 1–3 pouch cells (3–4.5 mm) side by
    side; a logic board along the top; speakers; cover magnets along one long edge; cameras; screws."""
    L, W, T = b.u(200, 280), b.u(135, 190), b.u(6.0, 8.0)
    r = b.u(6.0, 14.0)
    if b.rng.random() < 0.7:
        b.rect("back", "aluminium", b.u(0.6, 1.0), (0, 0), L, W, 0, r)
        b.rect("side_wall", "aluminium", T - 1.2, (0, 0), L, W, 0, r, wall=1.0)
    else:
        b.rect("back", "abs_pc", 1.5, (0, 0), L, W, 0, r)
        b.rect("side_wall", "abs_pc", T - 1.8, (0, 0), L, W, 0, r, wall=1.5)
    b.rect("cover_glass", "cover_glass", 0.7, (0, 0), L - 0.6, W - 0.6, 0, r - 0.3)
    b.rect("lcd_glass", "cover_glass", 1.0, (0, 0), L - 8, W - 8, 0, 2.0)
    b.rect("light_guide", "abs_pc", 0.6, (0, 0), L - 8, W - 8, 0, 2.0)
    b.rect("lcd_backplate", "steel", 0.15, (0, 0), L - 8, W - 8, 0, 2.0)
    n = b.i(1, 3)
    board_w = b.u(22.0, 32.0)
    region_x0, region_x1 = -L / 2 + 12.0, L / 2 - board_w - 8.0
    Lb = min(b.u(0.6, 0.8) * (region_x1 - region_x0), region_x1 - region_x0)
    gap = 2.0
    Wb = (W - 20.0 - (n - 1) * gap) / n
    xc = region_x0 + (region_x1 - region_x0) / 2
    for k in range(n):
        yc = -W / 2 + 10.0 + Wb / 2 + k * (Wb + gap)
        _pouch(b, (xc, yc), Lb, Wb, b.u(3.0, 4.5), b.i(0, 1) * math.pi)
    _pcb(b, (L / 2 - 5.0 - board_w / 2, 0.0), board_w, W - 30.0, 0, (0.8, 1.0), (3, 6), (10, 25),
         shields=b.i(1, 3), connectors=b.i(2, 4))
    for sx, sy in ((-1, -1), (-1, 1), (1, -1), (1, 1))[:b.i(2, 4)]:
        _speaker(b, (sx * (L / 2 - 12.0), sy * (W / 2 - 10.0)), 16.0, 10.0, math.pi / 2)
    for k in range(b.i(4, 10)):
        _magnet(b, (-L / 2 + 25.0 + k * (L - 50.0) / 9.0, -W / 2 + 3.0), 8.0, 2.5)
    _camera(b, (L / 2 - 12.0, W / 2 - 14.0), b.u(7.0, 10.0))
    for at in ((L / 2 - 5.0, W / 2 - 22.0), (L / 2 - 5.0, -W / 2 + 22.0), (-L / 2 + 6.0, 0.0))[:b.i(0, 3)]:
        b.screw(at)
    return b.device("tablet")


def _box_with_board(b: _Build, L: float, W: float, T: float, board_len: float) -> tuple[float, float]:
    """A plastic box (walls 1.5–2.5 mm, DESIGN.md §8) with a board at its +x end; returns the inner span
    along x left for what the box holds (x0, x1)."""
    wall = b.u(1.5, 2.5)
    b.shell("abs_pc", (0.0, 0.0), L, W, T, wall, b.u(3.0, 10.0))
    bx = L / 2 - wall - 1.0 - board_len / 2
    _pcb(b, (bx, 0.0), board_len, W - 2 * wall - 4.0, 0, (1.0, 1.6), (1, 3), (4, 12), connectors=b.i(1, 2))
    b.rect("usb_a_shell", "steel", 0.8, (L / 2 - wall - 6.0, W / 6), 12.0, 13.0, 0, 0.5)
    b.add("inductor", "copper", Circle(3.5, 1.5), 3.0, (bx - board_len / 4, -W / 5), fill=0.5)
    return -L / 2 + wall + 1.0, bx - board_len / 2 - 1.0


def _power_bank_pouch(b: _Build) -> Device:
    """A pouch power bank: plastic box 90–150 × 60–82 × 10–22 mm, 1–2 pouch cells of 5–10 mm (DESIGN.md §8)
    side by side along its length, a charging board with USB shells and an inductor, 0–4 screws.

    Layout variants: two thinner cells (3–6 mm) stacked one over the other, a 0.2 mm tape between."""
    L, W = b.u(90, 150), b.u(60, 82)
    stack = b.u(5.0, 10.0)
    stacked = b.variant(("beside", "stacked"), "beside") == "stacked"
    if stacked:
        stack = b.vu(3.0, 6.0)
    T = (2 * stack + 0.2 if stacked else stack) + b.u(5.0, 10.0)
    x0, x1 = _box_with_board(b, L, W, T, b.u(14.0, 22.0))
    n = 1 if b.rng.random() < 0.7 or x1 - x0 < 90.0 else 2
    if stacked:
        Lb = x1 - x0
        for k in range(2):
            _pouch(b, (x0 + Lb / 2, 0.0), Lb, W - 10.0, stack, b.i(0, 1) * math.pi, z=k * (stack + 0.3))
        n = 0
    else:
        Lb = (x1 - x0 - (n - 1) * 2.0) / n
    for k in range(n):
        _pouch(b, (x0 + Lb / 2 + k * (Lb + 2.0), 0.0), Lb, W - 10.0, stack, b.i(0, 1) * math.pi)
    for k in range(b.i(0, 4)):
        b.screw(((-1) ** k * (L / 2 - 5.0), (-1) ** (k // 2) * (W / 2 - 5.0)))
    return b.device("power_bank_pouch")


def _power_bank_18650(b: _Build) -> Device:
    """An 18650 power bank: plastic box holding 1–4 cells side by side, axes along its length, in a plastic
    holder, joined by nickel strips (steel stands in), with a charging board at one end.

    Layout variants: side by side (today's); 2–3 in a line end to end; or 2 × 1–3 (rows end to end)."""
    if b.vary is not None:
        return _power_bank_18650_varied(b)
    n = b.i(1, 4)
    W = n * 18.5 + b.u(8.0, 14.0)
    board = b.u(14.0, 20.0)
    L = 65.0 + board + b.u(10.0, 16.0)
    x0, x1 = _box_with_board(b, L, W, 18.0 + b.u(5.0, 8.0), board)
    xc = (x0 + x1) / 2
    for k in range(n):
        _cylindrical(b, (xc, (k - (n - 1) / 2) * 18.5), b.i(0, 1) * math.pi)
    b.rect("cell_holder", "abs_pc", 3.0, (xc, 0.0), 67.0, n * 18.5, 0, 1.0, wall=1.0)
    for side in (-1, 1):
        b.rect("nickel_strip", "steel", 0.15, (xc + side * 33.3, 0.0), 0.6, n * 18.5 - 4.0)
    return b.device("power_bank_18650")


def _power_bank_18650_varied(b: _Build) -> Device:
    """:func:`_power_bank_18650` with its layout variants drawn (see there)."""
    layout = b.variant(("side", "line", "grid"), "side")
    along, across = {"side": (1, b.i(1, 4)), "line": (b.i(2, 3), 1), "grid": (2, b.i(1, 3))}[layout]
    W = across * 18.5 + b.u(8.0, 14.0)
    board = b.u(14.0, 20.0)
    L = along * 67.0 - 2.0 + board + b.u(10.0, 16.0)
    x0, x1 = _box_with_board(b, L, W, 18.0 + b.u(5.0, 8.0), board)
    xc = (x0 + x1) / 2
    for i in range(along):
        cx = xc + (i - (along - 1) / 2) * 67.0
        for k in range(across):
            _cylindrical(b, (cx, (k - (across - 1) / 2) * 18.5), b.i(0, 1) * math.pi)
        b.rect("cell_holder", "abs_pc", 3.0, (cx, 0.0), 67.0, across * 18.5, 0, 1.0, wall=1.0)
        for side in (-1, 1):
            b.rect("nickel_strip", "steel", 0.15, (cx + side * 33.3, 0.0), 0.6, across * 18.5 - 4.0)
    return b.device("power_bank_18650")


def _laptop_pack(b: _Build) -> Device:
    """A laptop battery pack: plastic housing round 3–8 18650 (or 21700) cells, either in one row side by
    side (axes across the pack) or in two rows end to end (axes along it), nickel strips over the cell
    ends, a battery-management board along one side, a steel-shelled connector.

    Layout variants: today's two; one row staggered (every other cell shifted 3–8 mm along its axis); or
    a 2 × n block (two rows side by side, axes across the pack, 4–12 cells); nickel tabs on each cell's
    ends in the new ones."""
    cell = "18650" if b.rng.random() < 0.8 else "21700"
    d, cl = (18.2, 65.0) if cell == "18650" else (21.2, 70.0)
    if b.vary is not None:
        return _laptop_pack_varied(b, cell, d, cl)
    n = b.i(3, 8)
    two_rows = n % 2 == 0 and b.rng.random() < 0.5
    board_w = b.u(10.0, 16.0)
    if two_rows:
        per_row = n // 2
        L, W = per_row * (cl + 1.5) + 12.0, 2 * d + board_w + 10.0
        centres = [(-L / 2 + 6.0 + (cl + 1.5) * (k + 0.5), -W / 2 + 4.0 + d / 2 + row * d)
                   for row in range(2) for k in range(per_row)]
        angles = [0.0] * n
    else:
        L, W = n * (d + 0.5) + 14.0, cl + board_w + 10.0
        centres = [(-L / 2 + 7.0 + (d + 0.5) * (k + 0.5), -W / 2 + 4.0 + cl / 2) for k in range(n)]
        angles = [math.pi / 2] * n
    wall = b.u(1.5, 2.2)
    b.shell("abs_pc", (0.0, 0.0), L, W, d + 5.0, wall, b.u(2.0, 5.0))
    for c, a in zip(centres, angles, strict=True):
        _cylindrical(b, c, a + b.i(0, 1) * math.pi, cell)
    cells_x = (min(c[0] for c in centres), max(c[0] for c in centres))
    strip_y = [c[1] + s * (cl / 2 - 0.3) for c in centres[:1] for s in (-1, 1)] if not two_rows else []
    for y in strip_y:  # strips across the cell ends of a single row
        b.rect("nickel_strip", "steel", 0.15, ((cells_x[0] + cells_x[1]) / 2, y), cells_x[1] - cells_x[0] + d,
               7.0)
    if two_rows:
        for c in centres:
            for s in (-1, 1):
                b.rect("nickel_strip", "steel", 0.15, (c[0] + s * (cl / 2 - 0.3), c[1]), 0.6, d - 2.0)
    _pcb(b, (0.0, W / 2 - wall - 1.0 - board_w / 2), L - 2 * wall - 6.0, board_w, 0, (1.0, 1.6), (2, 5),
         (8, 20), connectors=1)
    b.rect("wires", "copper", 0.5, (0.0, W / 2 - wall - board_w - 2.0), L - 20.0, 1.5, fill=0.5)
    return b.device("laptop_pack")


def _laptop_pack_varied(b: _Build, cell: str, d: float, cl: float) -> Device:
    """:func:`_laptop_pack` with its layout variants drawn (see there)."""
    layout = b.variant(("row", "two_rows", "stagger", "block"), "row")
    board_w = b.u(10.0, 16.0)
    shift = b.vu(3.0, 8.0) if layout == "stagger" else 0.0
    if layout in ("two_rows", "block"):
        per_row = int(b.vary.integers(2, 7)) if b.vary is not None else 2
        n = 2 * per_row
    else:
        n = b.i(3, 8)
        per_row = n
    if layout == "two_rows":
        L, W = per_row * (cl + 1.5) + 12.0, 2 * d + board_w + 10.0
        centres = [(-L / 2 + 6.0 + (cl + 1.5) * (k + 0.5), -W / 2 + 4.0 + d / 2 + row * d)
                   for row in range(2) for k in range(per_row)]
        angles = [0.0] * n
    else:
        rows = 2 if layout == "block" else 1
        L, W = per_row * (d + 0.5) + 14.0, rows * (cl + 1.5) + 2 * shift + board_w + 10.0
        centres = [(-L / 2 + 7.0 + (d + 0.5) * (k + 0.5),
                    -W / 2 + 4.0 + shift + cl / 2 + row * (cl + 1.5) + (shift if k % 2 else -shift))
                   for row in range(rows) for k in range(per_row)]
        angles = [math.pi / 2] * n
    wall = b.u(1.5, 2.2)
    b.shell("abs_pc", (0.0, 0.0), L, W, d + 5.0, wall, b.u(2.0, 5.0))
    for c, a in zip(centres, angles, strict=True):
        _cylindrical(b, c, a + b.i(0, 1) * math.pi, cell)
        for s in (-1, 1):  # a nickel tab on each end
            b.rect("nickel_strip", "steel", 0.15, _at(c, a, (s * (cl / 2 - 0.3), 0.0)), 0.6, d - 2.0, a)
    _pcb(b, (0.0, W / 2 - wall - 1.0 - board_w / 2), L - 2 * wall - 6.0, board_w, 0, (1.0, 1.6), (2, 5),
         (8, 20), connectors=1)
    b.rect("wires", "copper", 0.5, (0.0, W / 2 - wall - board_w - 2.0), L - 20.0, 1.5, fill=0.5)
    return b.device("laptop_pack")


def _remote(b: _Build) -> Device:
    """A remote control: plastic box 140–210 × 38–56 × 15–25 mm, silicone keypad (ABS/PC stands in), a long
    board with an IR LED, two AA or AAA alkaline cells side by side, anti-parallel, in a compartment at one
    end with steel springs and contacts.

    Layout variants: 2–4 cells, side by side with their axes along the remote or across it (then in a row
    along it), in a compartment at the far end (today's) or at the IR LED's end."""
    cell = "AA" if b.rng.random() < 0.5 else "AAA"
    d, cl = (14.5, 50.5) if cell == "AA" else (10.5, 44.5)
    if b.vary is not None:
        return _remote_varied(b, cell, d, cl)
    L, W, T = b.u(140, 210), max(b.u(38, 56), 2 * d + 8.0), b.u(15.0, 25.0)
    wall = b.u(1.5, 2.0)
    b.shell("abs_pc", (0.0, 0.0), L, W, T, wall, b.u(5.0, 15.0))
    comp_x = -L / 2 + wall + 4.0 + cl / 2
    for k, side in enumerate((-1, 1)):
        _alkaline(b, (comp_x, side * (d / 2 + 0.5)), k * math.pi, cell)
    for side in (-1, 1):
        b.rect("spring", "steel", 0.5, (comp_x + side * (cl / 2 + 1.5), 0.0), 3.0, 2 * d - 2.0, fill=0.6)
    board_x0 = comp_x + cl / 2 + 4.0
    board_len = L / 2 - wall - 2.0 - board_x0
    _pcb(b, (board_x0 + board_len / 2, 0.0), board_len, W - 2 * wall - 3.0, 0, (0.8, 1.2), (1, 2), (4, 12))
    b.rect("keypad", "abs_pc", b.u(1.0, 2.5), (board_x0 + board_len / 2, 0.0), board_len - 4.0, W - 10.0, 0,
           3.0)
    for k in range(b.i(6, 20)):
        kx = board_x0 + 4.0 + (k % 10) * (board_len - 8.0) / 10.0
        b.circle("key", "abs_pc", 2.0, (kx, ((k // 10) - 0.5) * W / 3), 3.0)
    b.rect("ir_led", "copper", 0.3, (L / 2 - wall - 2.0, 0.0), 3.0, 2.0)
    return b.device("remote")


def _remote_varied(b: _Build, cell: str, d: float, cl: float) -> Device:
    """:func:`_remote` with its layout variants drawn (see there)."""
    n = int(b.vary.integers(2, 5)) if b.vary is not None else 2
    across = b.vu(0.0, 1.0) < 0.35
    at_led = b.vu(0.0, 1.0) < 0.3
    span_x, span_y = (n * (d + 1.0), cl) if across else (cl, n * (d + 1.0))  # the cells' block
    L, W, T = max(b.u(140, 210), span_x + 80.0), max(b.u(38, 56), span_y + 8.0), b.u(15.0, 25.0)
    wall = b.u(1.5, 2.0)
    b.shell("abs_pc", (0.0, 0.0), L, W, T, wall, b.u(5.0, 15.0))
    end = 1.0 if at_led else -1.0  # the IR LED is at +x
    comp_x = end * (L / 2 - wall - (8.0 if at_led else 4.0) - span_x / 2)
    for k in range(n):
        if across:
            _alkaline(b, (comp_x + (k - (n - 1) / 2) * (d + 1.0), 0.0), math.pi / 2 + k * math.pi, cell)
        else:
            _alkaline(b, (comp_x, (k - (n - 1) / 2) * (d + 1.0)), k * math.pi, cell)
    for side in (-1, 1):
        if across:
            b.rect("spring", "steel", 0.5, (comp_x, side * (cl / 2 + 1.5)), span_x - 2.0, 3.0, fill=0.6)
        else:
            b.rect("spring", "steel", 0.5, (comp_x + side * (cl / 2 + 1.5), 0.0), 3.0, span_y - 2.0, fill=0.6)
    # the board fills the rest of the length
    lo, hi = (-L / 2 + wall + 2.0, comp_x - span_x / 2 - 4.0) if at_led else (comp_x + span_x / 2 + 4.0,
                                                                              L / 2 - wall - 2.0)
    board_len = hi - lo
    _pcb(b, ((lo + hi) / 2, 0.0), board_len, W - 2 * wall - 3.0, 0, (0.8, 1.2), (1, 2), (4, 12))
    b.rect("keypad", "abs_pc", b.u(1.0, 2.5), ((lo + hi) / 2, 0.0), board_len - 4.0, W - 10.0, 0, 3.0)
    for k in range(b.i(6, 20)):
        kx = lo + 4.0 + (k % 10) * (board_len - 8.0) / 10.0
        b.circle("key", "abs_pc", 2.0, (kx, ((k // 10) - 0.5) * W / 3), 3.0)
    b.rect("ir_led", "copper", 0.3, (L / 2 - wall - 2.0, 0.0), 3.0, 2.0)
    return b.device("remote")


def _toy(b: _Build) -> Device:
    """A flat toy (handheld game, small car): plastic body, a DC motor (steel can, NdFeB ring magnet,
    copper winding) with plastic gears, a speaker, a small board; 2–4 AA/AAA cells or one prismatic
    Li-ion cell (class ``other``).

    Layout variants: the cells' axes along the toy (today's) or across it, the pack at one end (today's)
    or in the middle with the motor on one side and the board on the other, and off-centre across."""
    L, W, T = b.u(110, 190), b.u(60, 120), b.u(18.0, 30.0)
    wall = b.u(1.5, 2.5)
    corner = b.u(8.0, 25.0)
    b.shell("abs_pc", (0.0, 0.0), L, W, T, wall, corner)
    if b.vary is not None:
        return _toy_varied(b, L, W, wall, corner)
    if b.rng.random() < 0.7:
        cell = "AA" if b.rng.random() < 0.5 else "AAA"
        d, cl = (14.5, 50.5) if cell == "AA" else (10.5, 44.5)
        n = min(b.i(2, 4), int((W - 2 * wall - 8.0) // (d + 1.0)))
        for k in range(n):
            _alkaline(b, (-L / 2 + wall + 5.0 + cl / 2, (k - (n - 1) / 2) * (d + 1.0)), (k % 2) * math.pi,
                      cell)
        used = cl + 8.0
    else:
        pl, pw = b.u(35.0, 55.0), min(b.u(25.0, 40.0), W - 2 * wall - 6.0)
        _prismatic(b, (-L / 2 + wall + 4.0 + pl / 2, 0.0), pl, pw, b.u(5.0, 8.0), b.i(0, 1) * math.pi)
        used = pl + 6.0
    rest0 = -L / 2 + wall + 2.0 + used
    rest = L / 2 - wall - 2.0 - rest0
    mr, ml = b.u(6.0, 10.0), b.u(15.0, 25.0)
    mx = rest0 + min(ml / 2 + 2.0, rest / 2)
    b.cyl("motor_can", "steel", (mx, W / 4), ml, mr, 0.0, inner=mr - 0.5)
    b.cyl("motor_magnet", "ndfeb", (mx, W / 4), ml - 4.0, mr - 0.5, 0.0, inner=mr - 2.0)
    b.cyl("motor_winding", "copper", (mx, W / 4), ml - 6.0, mr - 2.5, 0.0, fill=0.5)
    for k in range(b.i(2, 4)):
        b.circle("gear", "abs_pc", 3.0, (mx + ml / 2 + 4.0 + 5.0 * k, W / 4 - 4.0 * k), b.u(3.0, 7.0))
    _pcb(b, (rest0 + rest / 2, -W / 5), rest * 0.6, W * 0.35, 0, (1.0, 1.6), (1, 3), (3, 10))
    _speaker(b, (rest0 + rest * 0.8, -W / 5), 12.0, 12.0)
    return b.device("toy")


def _toy_varied(b: _Build, L: float, W: float, wall: float, corner: float) -> Device:
    """:func:`_toy`'s inside with its layout variants drawn (see there); a pack at the end that reaches into
    the housing's rounded corners is moved in along the toy until it clears them."""
    inner_l, inner_w = L - 2 * wall - 6.0, W - 2 * wall - 6.0
    middle = b.vu(0.0, 1.0) < 0.5
    if b.rng.random() < 0.7:
        cell = "AA" if b.rng.random() < 0.5 else "AAA"
        d, cl = (14.5, 50.5) if cell == "AA" else (10.5, 44.5)
        across = b.vu(0.0, 1.0) < 0.5 and cl <= inner_w
        room = (inner_l * 0.45 if across else inner_w) // (d + 1.0)
        n = max(1, min(b.i(2, 4), int(room)))
        px, py = (n * (d + 1.0), cl) if across else (cl, n * (d + 1.0))
    else:
        cell, across = "prismatic", False
        px, py = b.u(35.0, 55.0), min(b.u(25.0, 40.0), inner_w)
        n, d, cl = 1, 0.0, 0.0
    pcx = b.vu(-0.1, 0.1) * L if middle else -inner_l / 2 + px / 2
    pcy = b.vu(-1.0, 1.0) * max(0.0, (inner_w - py) / 2)
    if not middle and abs(pcy) + py / 2 > W / 2 - corner:
        pcx += max(corner - wall - 3.0, 0.0)
    if cell == "prismatic":
        _prismatic(b, (pcx, pcy), px, py, b.u(5.0, 8.0), b.i(0, 1) * math.pi)
    else:
        for k in range(n):
            off = (k - (n - 1) / 2) * (d + 1.0)
            if across:
                _alkaline(b, (pcx + off, pcy), math.pi / 2 + (k % 2) * math.pi, cell)
            else:
                _alkaline(b, (pcx, pcy + off), (k % 2) * math.pi, cell)
    # the motor beyond the pack's +x side, the board and speaker in what is left (before it, or after the motor)
    mr, ml = b.u(6.0, 10.0), b.u(15.0, 25.0)
    after = pcx + px / 2 + 3.0
    mx = min(after + ml / 2, inner_l / 2 - ml / 2)
    my = W / 4 if pcy <= 0.0 else -W / 4
    b.cyl("motor_can", "steel", (mx, my), ml, mr, 0.0, inner=mr - 0.5)
    b.cyl("motor_magnet", "ndfeb", (mx, my), ml - 4.0, mr - 0.5, 0.0, inner=mr - 2.0)
    b.cyl("motor_winding", "copper", (mx, my), ml - 6.0, mr - 2.5, 0.0, fill=0.5)
    for k in range(b.i(2, 4)):
        b.circle("gear", "abs_pc", 3.0, (mx - ml / 2 - 4.0 - 5.0 * k, my - 4.0 * k), b.u(3.0, 7.0))
    lo, hi = (-inner_l / 2, pcx - px / 2 - 2.0) if middle else (after, inner_l / 2)
    if hi - lo < 15.0:
        lo, hi = after, inner_l / 2
    _pcb(b, ((lo + hi) / 2, -my * 0.8), (hi - lo) * 0.8, W * 0.3, 0, (1.0, 1.6), (1, 3), (3, 10))
    _speaker(b, (lo + (hi - lo) * 0.85, -my * 0.8), 12.0, 12.0)
    return b.device("toy")


def _watch(b: _Build) -> Device:
    """A wrist watch without its strap, or with two strap stubs: round or square case of steel, aluminium or
    plastic (the case wall is upright: its height is the path), case back, crystal, a quartz movement
    (plastic frame, brass gears — copper stands in —, steel bridges, copper stepper coil) and one button
    cell (CR2016/2025/2032 or SR626)."""
    size = b.u(34.0, 46.0)
    H = b.u(8.0, 12.0)
    case = str(b.rng.choice(["steel", "aluminium", "abs_pc"]))
    round_case = b.rng.random() < 0.6
    wall = b.u(2.0, 3.5)
    if round_case:
        b.circle("case_wall", case, H - 1.5, (0, 0), size / 2, size / 2 - wall)
    else:
        b.rect("case_wall", case, H - 1.5, (0, 0), size, size * b.u(0.85, 1.0), 0, b.u(3.0, 8.0), wall=wall)
    inner = size / 2 - wall
    b.circle("case_back", case, 0.8 if case != "abs_pc" else 1.5, (0, 0), inner + wall / 2)
    b.circle("crystal", "cover_glass", b.u(1.2, 2.5), (0, 0), inner)
    b.circle("movement_frame", "abs_pc", 3.0, (0, 0), 0.85 * inner)
    for _ in range(b.i(3, 6)):
        b.circle("gear", "copper", 0.3, (b.u(-0.4, 0.4) * inner, b.u(-0.4, 0.4) * inner), b.u(1.5, 4.0))
    b.rect("bridge", "steel", 0.4, (0.2 * inner, -0.3 * inner), 0.8 * inner, 3.0, b.u(0, math.pi))
    b.rect("stepper_coil", "copper", 1.2, (-0.35 * inner, 0.3 * inner), 7.0, 1.6, b.u(0, math.pi), fill=0.6)
    b.cyl("quartz_can", "steel", (0.35 * inner, 0.4 * inner), 6.0, 1.0, 0.3, inner=0.85)
    cell = str(b.rng.choice(["CR2016", "CR2025", "CR2032", "SR626"]))
    radius = _COINS[cell][0]
    off = max(0.0, 0.85 * inner - radius - 0.5)
    _coin(b, (b.u(-0.5, 0.5) * off, -b.u(0.3, 1.0) * off), cell)
    b.rect("crown", case if case != "abs_pc" else "steel", 4.0, (size / 2 + 1.5, 0.0), 3.0, 5.0, 0, 0.8)
    if b.rng.random() < 0.6:
        for side in (-1, 1):
            b.rect("lug", case, 3.0, (0.0, side * (size / 2 + 3.0)), 0.55 * size, 6.0, 0, 1.0)
            b.rect("strap_stub", "abs_pc", 3.5, (0.0, side * (size / 2 + 6.0 + 10.0)), 0.5 * size, 20.0, 0, 2.0)
    return b.device("watch")


def _key_fob(b: _Build) -> Device:
    """A car-key fob: plastic shell 52–75 × 28–40 × 10–14 mm, a small board with buttons and a transponder
    coil, one coin cell, often a steel flip-key blade folded along it and a key-ring loop.

    Layout variant: two CR2016 stacked (a 6 V fob), in a quarter of them."""
    L, W, T = b.u(52, 75), b.u(28, 40), b.u(10.0, 14.0)
    wall = b.u(1.5, 2.0)
    b.shell("abs_pc", (0.0, 0.0), L, W, T, wall, b.u(8.0, W / 2 - 1.0))
    cell = str(b.rng.choice(["CR2032", "CR2025", "CR2016"]))
    two = b.variant(("one", "one", "one", "two"), "one") == "two"
    if two:
        cell = "CR2016"
    radius = _COINS[cell][0]
    cx = -L / 2 + wall + 2.0 + radius
    _coin(b, (cx, 0.0), cell)
    if two:
        _coin(b, (cx, 0.0), cell, z=_COINS[cell][1])
    b.rect("cell_contact", "steel", 0.3, (cx, 0.0), 4.0, 2 * radius + 2.0)
    bx0 = cx + radius + 2.0
    blen = L / 2 - wall - 1.5 - bx0
    _pcb(b, (bx0 + blen / 2, 0.0), blen, W - 2 * wall - 2.0, 0, (0.8, 1.0), (1, 2), (4, 10))
    for k in range(b.i(2, 4)):
        b.circle("button", "abs_pc", 2.5, (bx0 + blen / 2, (k - 1.5) * 6.0), 2.5)
    _coil(b, (bx0 + blen / 2, 0.0), min(6.0, blen / 2), 4.0, 0.3)
    if b.rng.random() < 0.5:
        blade_len = b.u(45.0, 60.0)
        pts = ((L / 2 - 2.0, -4.0), (L / 2 - 2.0 - blade_len, -4.0), (L / 2 - 2.0 - blade_len - 3.0, 0.0),
               (L / 2 - 2.0 - blade_len, 4.5), (L / 2 - 2.0, 4.5))
        b.add("key_blade", "steel", Polygon((pts,)), b.u(2.0, 3.0), (0.0, W / 2 - 6.0))
    b.add("ring_loop", "steel", Circle(5.0, 3.8), 1.5, (L / 2 + 3.0, 0.0))
    return b.device("key_fob")


def _pcb_gadget(b: _Build) -> Device:
    """A bare board out of a device (router, hub, toy): FR-4 with many ICs and passives, shields,
    connectors, upright aluminium electrolytic capacitors, a crystal, a finned aluminium heat sink (fins
    edge-on: their height is the path), mounting screws. No battery."""
    L, W = b.u(40, 160), b.u(30, 110)
    _pcb(b, (0.0, 0.0), L, W, 0, (1.0, 1.6), (3, 10), (15, 45), shields=b.i(0, 2), connectors=b.i(1, 3))
    for _ in range(b.i(0, 4)):
        r = b.u(2.5, 5.0)
        at = (b.u(-1, 1) * (L / 2 - r - 1), b.u(-1, 1) * (W / 2 - r - 1))
        b.circle("capacitor_can", "aluminium", 0.6, at, r)
        b.circle("capacitor_wall", "aluminium", b.u(6.0, 12.0), at, r, r - 0.3)
        b.add("capacitor_roll", "aluminium", Circle(r - 0.4), b.u(6.0, 12.0), at, fill=0.15)
    b.cyl("crystal_can", "steel", (b.u(-0.3, 0.3) * L, b.u(-0.3, 0.3) * W), 10.0, 2.0, 0.0, inner=1.8)
    if b.rng.random() < 0.4:
        hx, hy = b.u(-0.2, 0.2) * L, b.u(-0.2, 0.2) * W
        size = min(20.0, 0.4 * L, 0.4 * W)
        b.rect("heatsink_base", "aluminium", 2.0, (hx, hy), size, size)
        for k in range(6):
            b.rect("heatsink_fin", "aluminium", 10.0, (hx - size / 2 + (k + 0.5) * size / 6, hy), 1.0, size)
    for sx, sy in ((-1, -1), (1, 1), (-1, 1), (1, -1))[:b.i(0, 4)]:
        b.screw((sx * (L / 2 - 3.5), sy * (W / 2 - 3.5)))
    return b.device("pcb_gadget")


def _charger(b: _Build) -> Device:
    """A mains charger lying flat: plastic box, an E-I transformer (laminated silicon-steel core, iron
    standing in, 12–25 mm deep in the beam; copper windings in its windows) or a small switch-mode one,
    a board with electrolytic capacitors, copper mains pins lying in the plane. No battery."""
    L, W, T = b.u(45, 90), b.u(38, 70), b.u(22.0, 32.0)
    wall = b.u(1.8, 2.5)
    b.shell("abs_pc", (0.0, 0.0), L, W, T, wall, b.u(3.0, 8.0))
    core_l, core_w = min(b.u(20.0, 40.0), L - 16.0), min(b.u(16.0, 32.0), W - 10.0)
    depth = b.u(12.0, 25.0) if b.rng.random() < 0.6 else b.u(6.0, 10.0)
    cx = -L / 2 + wall + 2.0 + core_l / 2
    window = (core_l * 0.2, core_w * 0.3)

    def box(x: float, y: float, w: float, h: float) -> tuple[tuple[float, float], ...]:
        return ((x - w / 2, y - h / 2), (x + w / 2, y - h / 2), (x + w / 2, y + h / 2), (x - w / 2, y + h / 2))

    outer = box(0.0, 0.0, core_l, core_w)
    holes = (box(-core_l * 0.22, 0.0, *window), box(core_l * 0.22, 0.0, *window))
    b.add("transformer_core", "steel", Polygon((outer, *holes)), depth, (cx, 0.0))
    for side in (-1, 1):
        b.rect("winding", "copper", depth, (cx + side * core_l * 0.22, 0.0), window[0], window[1], fill=0.45)
    rest0 = cx + core_l / 2 + 1.0
    rest = L / 2 - wall - 1.0 - rest0
    if rest > 8.0:
        _pcb(b, (rest0 + rest / 2, 0.0), rest, W - 2 * wall - 2.0, 0, (1.0, 1.6), (1, 2), (4, 12))
        r = min(4.0, rest / 2 - 0.5)
        b.cyl("capacitor", "aluminium", (rest0 + rest / 2, W / 4), 12.0, r, 0.0, inner=r - 0.3)
    for side in (-1, 1):
        b.rect("mains_pin", "copper", 2.0, (-L / 2 - 8.0, side * 9.5), 18.0, 4.8, 0, 0.5)
    return b.device("charger")


def _bracket(b: _Build) -> Device:
    """A sheet-metal bracket: steel 1–2 mm or aluminium 2–4 mm, a strip or an L, with 2–6 round holes, and
    often one edge bent upright (seen edge-on: the flange height is the path). No battery."""
    steel = b.rng.random() < 0.6
    material, t = ("steel", b.u(1.0, 2.0)) if steel else ("aluminium", b.u(2.0, 4.0))
    L, W = b.u(60, 220), b.u(15, 50)
    outer: tuple[tuple[float, float], ...]
    if b.rng.random() < 0.5:
        outer = ((-L / 2, -W / 2), (L / 2, -W / 2), (L / 2, W / 2), (-L / 2, W / 2))
    else:
        arm = b.u(30.0, 80.0)
        outer = ((-L / 2, -W / 2), (L / 2, -W / 2), (L / 2, W / 2), (-L / 2 + W, W / 2), (-L / 2 + W, arm),
                 (-L / 2, arm))
    holes = []
    for k in range(b.i(2, 6)):
        hr = b.u(1.5, min(4.0, W / 5))
        hx = -L / 2 + W / 2 + (k + 0.5) * (L - W) / 6.0
        ang = np.linspace(0.0, 2 * math.pi, 24, endpoint=False)
        holes.append(tuple((float(hx + hr * math.cos(a)), float(hr * math.sin(a))) for a in ang))
    b.add("bracket", material, Polygon((outer, *holes)), t)
    if b.rng.random() < 0.6:
        b.rect("flange", material, b.u(8.0, 20.0), (0.0, -W / 2 + t / 2), L, t)
    return b.device("bracket")


def _cable(b: _Build) -> Device:
    """A cable lying flat in 2–6 straight runs: PVC insulation (the belt's PVC stands in) round 2–3
    stranded copper cores (80 % fill), each run a cylinder; a plug at one end (plastic body, steel shell or
    copper pins). No battery."""
    radius = b.u(1.5, 3.0)
    cores = b.i(2, 3)
    core_r = radius * (0.32 if cores == 2 else 0.26)
    angle = b.u(0.0, 2 * math.pi)
    x, y = 0.0, 0.0
    for _ in range(b.i(2, 6)):
        seg = b.u(40.0, 120.0)
        mid = (x + math.cos(angle) * seg / 2, y + math.sin(angle) * seg / 2)
        b.cyl("insulation", "belt_pvc", mid, seg, radius, angle, inner=core_r * 2.2)
        for k in range(cores):
            off = (k - (cores - 1) / 2) * 2.2 * core_r
            b.cyl("core", "copper", _at(mid, angle, (0.0, off)), seg, core_r, angle, fill=0.8)
        x, y = x + math.cos(angle) * seg, y + math.sin(angle) * seg
        angle += b.u(-1.2, 1.2)
    b.rect("plug_body", "abs_pc", 9.0, (x, y), 22.0, 14.0, angle, 2.0)
    if b.rng.random() < 0.5:
        b.rect("plug_shell", "steel", 0.6, _at((x, y), angle, (8.0, 0.0)), 12.0, 8.0, angle, 1.0)
    else:
        for side in (-1, 1):
            b.rect("plug_pin", "copper", 1.5, _at((x, y), angle, (12.0, side * 4.0)), 12.0, 2.5, angle)
    # recentre on the bounding box's centre so the device frame's origin is its middle
    pts = np.concatenate([p.boundary_mm() for p in b.parts])
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    b.parts = [replace(p, centre_mm=(p.centre_mm[0] - float(centre[0]), p.centre_mm[1] - float(centre[1])))
               for p in b.parts]
    return b.device("cable")


_GENERATORS: Mapping[str, Callable[[_Build], Device]] = {
    "phone": _phone, "tablet": _tablet, "power_bank_pouch": _power_bank_pouch,
    "power_bank_18650": _power_bank_18650, "laptop_pack": _laptop_pack, "remote": _remote, "toy": _toy,
    "watch": _watch, "key_fob": _key_fob, "pcb_gadget": _pcb_gadget, "charger": _charger,
    "bracket": _bracket, "cable": _cable,
}


def _generator(kind: str) -> Callable[[_Build], Device]:
    if kind in _GENERATORS:
        return _GENERATORS[kind]
    if kind not in _FAMILY_GENERATORS:
        raise KeyError(f"unknown device kind {kind!r}; kinds: {', '.join(ALL_KINDS)}")
    return _FAMILY_GENERATORS[kind]


def generate_device(kind: str, rng: np.random.Generator, *, variants: np.random.Generator | None = None,
                    empty: np.random.Generator | None = None) -> Device:
    """One device of the kind, drawn from ``rng`` (the same generator state gives the same device).

    ``variants`` draws the kind's layout variants (each generator's docstring says which; None: today's
    layout, and ``rng`` draws exactly what it always did). ``empty`` draws the device without its batteries
    (:func:`emptied`; None: with them). Its batteries are as :data:`LABELS` says for the kind. Raises
    KeyError for an unknown kind.
    """
    b = _Build(rng, variants)
    device = _generator(kind)(b)
    return device if empty is None else emptied(device, b.cell_parts, empty)


def emptied(device: Device, cell_parts: Sequence[tuple[int, int]], rng: np.random.Generator) -> Device:
    """The device with its batteries taken out: the parts of each cell (``cell_parts``: [first, last) part
    indices per battery; a pouch's protection board and tabs go with it) are gone, its labels too, and
    what held each cell stays or is left behind (drawn from ``rng``): a pouch's or a prismatic cell's
    stretch-release adhesive strips (0.1–0.2 mm, ABS/PC standing in for the acrylic), a cylindrical or
    alkaline cell's steel end contacts (0.3 mm tabs standing 0.7 of the cell's diameter), a button cell's
    holder (an upright plastic ring and a steel spring clip). Holders the layout builds anyway (a remote's
    springs, a power bank's cell holder and nickel strips, a key fob's contact) are not cell parts and stay.
    """
    gone = {i for first, last in cell_parts for i in range(first, last)}
    parts = [p for i, p in enumerate(device.parts) if i not in gone]
    add = _Build(rng)
    for bat in device.batteries:
        at, ang, z = bat.centre_mm, bat.angle_rad, bat.z_mm
        if isinstance(bat.shape, Rect) and bat.cls in ("pouch", "other") and bat.cell not in ("AA", "AAA"):
            n = add.i(2, 3)
            for k in range(n):
                y = (k - (n - 1) / 2) * bat.shape.width_mm / (n + 0.5)
                add.rect("adhesive", "abs_pc", add.u(0.1, 0.2), _at(at, ang, (0.0, y)), 0.8 * bat.shape.length_mm,
                         add.u(4.0, 8.0), ang, z=z)
        elif isinstance(bat.shape, Rect):  # a cell lying flat: its contacts at both ends
            length, dia = bat.shape.length_mm, bat.shape.width_mm
            for side in (-1, 1):
                add.rect("cell_contact", "steel", 0.7 * dia, _at(at, ang, (side * (length / 2 + 0.2), 0.0)), 0.3,
                         0.6 * dia, ang, z=z)
        elif isinstance(bat.shape, Circle):
            r = bat.shape.radius_mm
            add.circle("coin_holder", "abs_pc", bat.height_mm, at, r + 1.3, r + 0.3, z=z)
            add.rect("coin_clip", "steel", 0.3, at, 1.4 * r, 3.0, add.u(0.0, math.pi), z=z + bat.height_mm)
    return Device(device.kind, (*parts, *add.parts), ())


def holds_battery(kind: str) -> bool:
    """Whether a device of the kind holds batteries (when not drawn empty)."""
    return LABELS[kind].holds_battery


def random_kind(rng: np.random.Generator, battery_fraction: float = 0.7,
                kinds: Sequence[str] | None = None) -> str:
    """A kind drawn so that about ``battery_fraction`` of devices hold batteries (the paper's experiment:
    70 %), uniformly among the battery kinds and among the battery-free kinds in ``kinds`` (default the
    default pool, :data:`KINDS`; ``kinds`` may name any of :data:`ALL_KINDS`)."""
    pool = tuple(kinds) if kinds is not None else KINDS
    with_b = [k for k in pool if holds_battery(k)]
    without = [k for k in pool if not holds_battery(k)]
    if not with_b or not without:
        return str(rng.choice(with_b or without))
    group = with_b if rng.random() < battery_fraction else without
    return str(rng.choice(group))


# --- variety: the harder twin, opt in ---------------------------------------------------------------

_STREAMS = {"new_kinds": 2, "loose_cell": 3, "layout_variants": 4, "empty": 5, "upside_down": 6}
"""Device ``i`` of a belt drawn from ``seed`` takes each option's draws from ``default_rng([seed, stream,
i])``, one stream per option, so that turning one on reshuffles nothing the others draw (the device's own
generator is ``default_rng([seed, 0, i])``, the placement's ``default_rng([seed, 1])``)."""


@dataclass(frozen=True)
class Variety:
    """How much harder than today's the twin's belt is. ``Variety()`` (everything off) draws exactly
    today's devices; :meth:`harder` turns everything on.

    * ``new_kinds``: the further families (:data:`EXTRA_KINDS`) join the default pool, drawn uniformly with
      the kinds of their group (battery or battery-free) when no ``kinds`` are named;
    * ``layout_variants``: the battery kinds' layouts vary within the kind (each generator says how);
    * ``empty_share``: that share of the battery-free draws is instead a battery kind drawn without its
      batteries (a remote without its cells, a phone with its battery removed; :func:`emptied`): the
      share of devices holding batteries stays as asked;
    * ``upside_down_share``: that share of devices lies turned over (:func:`upside_down`);
    * ``loose_cell_share``: that share of the battery draws is instead a cell lying on the belt by itself
      (kind :data:`LOOSE_CELL`).
    """

    new_kinds: bool = False
    layout_variants: bool = False
    empty_share: float = 0.0
    upside_down_share: float = 0.0
    loose_cell_share: float = 0.0

    def __post_init__(self) -> None:
        bad = [f"{name} {v}" for name, v in (("empty_share", self.empty_share),
                                            ("upside_down_share", self.upside_down_share),
                                            ("loose_cell_share", self.loose_cell_share)) if not 0.0 <= v <= 1.0]
        if bad:
            raise ValueError("variety: shares must lie in [0, 1]: " + ", ".join(bad))

    @classmethod
    def harder(cls) -> Variety:
        """Everything on: new kinds, layout variants, a quarter of the battery-free draws an emptied battery
        device, half the devices upside down (a device lands either way up), a tenth of the battery draws
        a loose cell."""
        return cls(new_kinds=True, layout_variants=True, empty_share=0.25, upside_down_share=0.5,
                   loose_cell_share=0.1)

    def device(self, kind: str, rng: np.random.Generator, seed: int, index: int,
               kinds: Sequence[str] | None = None) -> Device:
        """Device ``index`` of a belt drawn from ``seed``, whose kind :func:`random_kind` drew from ``rng``
        (from ``kinds``): the kind the options make of it, generated from ``rng`` with the options' own
        draws (:data:`_STREAMS`). With everything off this is ``generate_device(kind, rng)``."""
        def stream(name: str) -> np.random.Generator:
            return np.random.default_rng([seed, _STREAMS[name], index])

        battery = holds_battery(kind)
        pool = tuple(kinds) if kinds is not None else KINDS + (EXTRA_KINDS if self.new_kinds else ())
        if self.new_kinds and kinds is None:
            r = stream("new_kinds")
            extra = EXTRA_BATTERY_KINDS if battery else EXTRA_BATTERY_FREE_KINDS
            group = BATTERY_KINDS if battery else BATTERY_FREE_KINDS
            if r.random() < len(extra) / (len(extra) + len(group)):
                kind = str(r.choice(list(extra)))
        if battery and self.loose_cell_share > 0.0 and stream("loose_cell").random() < self.loose_cell_share:
            kind = LOOSE_CELL
        empty = None
        if not battery and self.empty_share > 0.0:
            r = stream("empty")
            full = [k for k in pool if holds_battery(k) and k != LOOSE_CELL]
            if r.random() < self.empty_share and full:
                kind, empty = str(r.choice(full)), r
        variants = stream("layout_variants") if self.layout_variants else None
        device = generate_device(kind, rng, variants=variants, empty=empty)
        if self.upside_down_share > 0.0 and stream("upside_down").random() < self.upside_down_share:
            device = upside_down(device)
        return device
