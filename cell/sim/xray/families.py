"""Further families of WEEE for the X-ray twin, outside the default pool: the harder twin's kinds.

:data:`cell.sim.xray.devices.EXTRA_KINDS` names them; :attr:`cell.sim.xray.devices.Variety.new_kinds` adds
them to the pool and ``generate_device`` builds any of them by name. Five are battery-free and dense with
metal, the parts a detector must not take for cells: a small DC motor, a hard disk, a mains transformer
block, a loudspeaker, a relay (or contactor) board. Four hold batteries: a disposable vape, a wireless-earbuds
case, a smartwatch or fitness band, an electric toothbrush or shaver handle. And :data:`LOOSE_CELL`: a cell
lying on the belt by itself (:attr:`~cell.sim.xray.devices.Variety.loose_cell_share`).

Each generator says the dimensions it draws; they are typical of such products (data sheets, form-factor
standards, teardowns), the materials DESIGN.md §8's. Materials the library lacks are stood in for, each
said where it is used. Ferrite (SrFe₁₂O₁₉, ≈ 5.0 g/cm³) is steel at 0.6 fill: xraydb gives it 0.56–0.63 of
iron's attenuation at 7.9 g/cm³ from 30 to 150 keV (a new library material would shift every coarse energy
bin the stream's response fits over the whole library, and so today's images). Silicon-steel laminations
are steel at 0.95 fill (the stacking factor), brass and bronze copper, rubber, paper, silicone, e-liquid and
cotton ABS/PC.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import numpy as np

from cell.sim.xray.parts import (
    _COINS,
    _CYLINDERS,
    Device,
    Polygon,
    _alkaline,
    _at,
    _Build,
    _coil,
    _coin,
    _cylindrical,
    _magnet,
    _pcb,
    _pouch,
    upside_down,
)

_FERRITE = 0.6  # steel's fill that stands in for ferrite (module docstring)
_LAMINATION = 0.95  # stacking factor of a laminated silicon-steel core


def _box(x: float, y: float, w: float, h: float) -> tuple[tuple[float, float], ...]:
    return ((x - w / 2, y - h / 2), (x + w / 2, y - h / 2), (x + w / 2, y + h / 2), (x - w / 2, y + h / 2))


def _sector(r_in: float, r_out: float, a0: float, a1: float, n: int = 12) -> tuple[tuple[float, float], ...]:
    """The outline of an annulus sector about the origin, from angle a0 to a1 (a voice-coil magnet)."""
    out = [(r_out * math.cos(a), r_out * math.sin(a)) for a in np.linspace(a0, a1, n)]
    out += [(r_in * math.cos(a), r_in * math.sin(a)) for a in np.linspace(a1, a0, n)]
    return tuple((float(x), float(y)) for x, y in out)


# --- battery-free, dense metal ----------------------------------------------------------------------------

def _motor(b: _Build, at: tuple[float, float], R: float, length: float, angle: float = 0.0,
           ferrite: bool = True) -> None:
    """A brushed DC motor lying flat, axis along ``angle``: steel can (0.5–0.8 mm) closed at the back, two arc
    magnets (ferrite, or NdFeB in small motors) covering ⅔ of the can's inside (a hollow cylinder at ⅔
    fill), a laminated steel armature with copper windings, a copper commutator, a plastic end cap with
    copper brushes and terminals, a steel shaft sticking out at the front."""
    wall = b.u(0.5, 0.8)
    tm = R * b.u(0.15, 0.22)
    zc = 0.0  # every part's axis at R above the belt: z = R − r
    b.cyl("motor_can", "steel", at, length, R, angle, inner=R - wall, z=zc)
    b.cyl("can_back", "steel", _at(at, angle, (-length / 2 + wall / 2, 0.0)), wall, R - wall, angle, z=wall)
    mag_len = 0.7 * length
    if ferrite:
        b.cyl("motor_magnet", "steel", at, mag_len, R - wall, angle, inner=R - wall - tm,
              fill=_FERRITE * 2 / 3, z=wall)
    else:
        b.cyl("motor_magnet", "ndfeb", at, mag_len, R - wall, angle, inner=R - wall - tm, fill=2 / 3, z=wall)
    ra = R - wall - tm - 0.4
    b.cyl("armature", "steel", at, 0.5 * length, ra, angle, fill=0.8 * _LAMINATION, z=R - ra)
    b.cyl("winding", "copper", at, 0.7 * length, ra, angle, fill=0.25, z=R - ra)
    rc = max(0.3 * R, 2.0)
    b.cyl("commutator", "copper", _at(at, angle, (0.42 * length, 0.0)), 0.12 * length, rc, angle, z=R - rc)
    cap = b.u(4.0, 6.0)
    b.cyl("end_cap", "abs_pc", _at(at, angle, (length / 2 + cap / 2, 0.0)), cap, R - 1.0, angle, z=1.0)
    for side in (-1, 1):
        b.rect("brush", "copper", 0.3, _at(at, angle, (0.42 * length, side * (rc + 0.8))), 0.12 * length, 1.2,
               angle, z=R)
        b.rect("terminal", "copper", 0.4, _at(at, angle, (length / 2 + cap + 2.0, side * 0.5 * R)), 5.0, 2.5,
               angle, z=R)
    rs = b.u(1.0, 2.5)
    out = b.u(8.0, 20.0)
    b.cyl("shaft", "steel", _at(at, angle, (out / 2 + cap / 2, 0.0)), length + cap + out, rs, angle, z=R - rs)


def _dc_motor(b: _Build) -> Device:
    """A small brushed DC motor by itself (toys, appliances, car parts): can sizes of the 130 (Ø20 × 25 mm),
    280/370 (Ø24 × 30 mm) and 385–555 (Ø28–36 × 38–50 mm) classes, ferrite magnets (NdFeB in a fifth of
    them); a third with a gearbox (plastic housing, brass and steel gears) on the shaft. No battery."""
    R, length = [(10.0, b.u(24.0, 27.0)), (12.0, b.u(28.0, 32.0)), (b.u(14.0, 18.0), b.u(38.0, 50.0))][b.i(0, 2)]
    _motor(b, (0.0, 0.0), R, length, 0.0, ferrite=b.rng.random() < 0.8)
    if b.rng.random() < 1 / 3:
        gl, gw = b.u(20.0, 35.0), 2 * R + b.u(2.0, 8.0)
        gx = length / 2 + b.u(8.0, 12.0) + gl / 2
        b.shell("abs_pc", (gx, 0.0), gl, gw, 2 * R, 1.5, 2.0)
        for k in range(b.i(3, 5)):
            gr = b.u(3.0, 0.45 * gw)
            b.circle("gear", "copper" if k % 2 else "steel", b.u(1.0, 2.0), (gx + b.u(-0.3, 0.3) * gl, 0.0), gr,
                     max(gr - 1.5, 0.5), z=2.0 + 2.5 * k)
    return b.device("dc_motor")


def _hard_disk(b: _Build) -> Device:
    """A hard disk drive: 3.5-inch (147 × 101.6 × 26.1 mm, 1–5 aluminium platters Ø95 × 1.27 mm) or 2.5-inch
    (100 × 69.85 × 7 or 9.5 mm, 1–2 platters Ø65 × 0.64–0.8 mm of aluminium or glass — cover glass stands
    in), the form factors' sizes. Cast aluminium base (floor 2.5–4 mm, upright side walls) over the board
    underneath, steel or aluminium cover; a spindle motor (steel hub, NdFeB ring magnet, copper stator); the
    actuator: aluminium arms, a copper voice coil between two NdFeB arc magnets on steel plates (the
    densest part), a steel pivot cartridge; a SATA connector; cover screws. No battery."""
    big = b.rng.random() < 0.6
    if big:
        L, W, H = 147.0, 101.6, 26.1
        rp, hole, tp, n = 47.5, 12.5, 1.27, b.i(1, 5)
        floor, cover, plate, mag, coil = b.u(2.5, 4.0), b.u(0.8, 1.0), b.u(2.0, 3.0), b.u(2.5, 3.5), 3.5
        z0 = 2.6  # the board and its parts under the base casting
    else:
        L, W, H = 100.0, 69.85, (7.0 if b.rng.random() < 0.6 else 9.5)
        rp, hole, tp, n = 32.5, 10.0, b.u(0.64, 0.8), 1 if H < 9.0 else 2
        floor, cover, plate, mag, coil = b.u(0.8, 1.2), b.u(0.4, 0.6), b.u(0.6, 0.8), b.u(0.8, 1.0), 0.8
        z0 = 1.0
    _pcb(b, (-0.1 * L, 0.0), 0.75 * L, W - 4.0, 0, (1.0, 1.6) if big else (0.6, 0.8), (3, 6), (10, 25))
    wall = 3.0 if big else 2.0
    b.rect("base_floor", "aluminium", floor, (0.0, 0.0), L, W, 0, 2.0, z=z0)
    b.rect("base_wall", "aluminium", H - z0 - floor - cover, (0.0, 0.0), L, W, 0, 2.0, wall=wall, z=z0 + floor)
    b.rect("cover", "steel" if b.rng.random() < 0.5 else "aluminium", cover, (0.0, 0.0), L - 1.0, W - 1.0, 0, 2.0,
           z=H - cover)
    # spindle and platters near the +x end
    sx = L / 2 - wall - 1.0 - rp
    inside = z0 + floor
    gap = (H - cover - inside - 2.0 - n * tp) / max(n, 1)
    platter = "aluminium" if big or b.rng.random() < 0.5 else "cover_glass"
    for k in range(n):
        b.circle("platter", platter, tp, (sx, 0.0), rp, hole, z=inside + 1.0 + gap / 2 + k * (tp + gap))
    hub_h = H - cover - inside - 0.5
    b.circle("spindle_hub", "steel", hub_h, (sx, 0.0), hole, hole - 1.0, z=inside)
    b.circle("spindle_magnet", "ndfeb", 0.5 * hub_h, (sx, 0.0), hole - 1.1, hole - 2.5, z=inside)
    b.circle("spindle_stator", "copper", 0.5 * hub_h, (sx, 0.0), hole - 2.6, 3.0, fill=0.5, z=inside)
    b.circle("spindle_shaft", "steel", hub_h, (sx, 0.0), 2.0, z=inside)
    # actuator: pivot in the −x, −y quarter; arms reach the platters, the voice coil is behind the pivot
    s = rp / 47.5
    px, py = -L / 2 + wall + 26.0 * s, -W / 2 + wall + 24.0 * s
    arm_len = math.hypot(sx - px, py) * 0.9
    arm_ang = math.atan2(-py, sx - px) + b.u(-0.25, 0.1)
    b.circle("pivot", "steel", hub_h, (px, py), 5.5 * s, z=inside)
    b.rect("arms", "aluminium", (n + 1) * 1.0, _at((px, py), arm_ang, (arm_len / 2, 0.0)), arm_len, 8.0 * s,
           arm_ang, 1.0, z=inside + 1.0)
    back = arm_ang + math.pi
    outline = Polygon((_sector(6.0 * s, 24.0 * s, back - 0.7, back + 0.7),))
    b.add("vcm_plate", "steel", outline, plate, (px, py), z=inside)
    b.add("vcm_magnet", "ndfeb", outline, mag, (px, py), z=inside + plate)
    z = inside + plate + mag + 0.2
    b.rect("voice_coil", "copper", coil, _at((px, py), back, (12.0 * s, 0.0)), 14.0 * s, 16.0 * s, back, 2.0,
           wall=3.0 * s, fill=0.6, z=z)
    z += coil + 0.2
    if big:  # a second magnet over the coil
        b.add("vcm_magnet", "ndfeb", outline, mag, (px, py), z=z)
        z += mag
    b.add("vcm_plate", "steel", outline, plate, (px, py), z=z)
    b.rect("sata_connector", "abs_pc", 5.5, (-L / 2 + 3.0, 0.1 * W), 5.0, 0.4 * W if big else 0.45 * W, z=z0)
    b.rect("sata_pins", "copper", 0.5, (-L / 2 + 3.0, 0.1 * W), 3.0, 0.36 * W if big else 0.4 * W, fill=0.4,
           z=z0 + 2.0)
    for cx, cy in ((-1, -1), (-1, 1), (1, -1), (1, 1), (0, -1), (0, 1)):
        b.circle("screw_head", "steel", 1.0, (cx * (L / 2 - 4.0), cy * (W / 2 - 4.0)), 2.2, z=H - 1.0)
    return b.device("hard_disk")


def _ei_core(b: _Build, at: tuple[float, float], a: float, depth: float, face_on: bool, z0: float = 0.0) -> float:
    """A laminated E-I core with its winding round the centre leg (tongue ``a`` wide: EI-X is 3a wide and
    2.5a tall, windows a/2 × 1.5a, stack ``depth``; the winding's build outside the windows 0.45a), seen
    face-on (laminations flat: the E-I outline with copper in its windows, the end turns under and over
    the stack) or edge-on (the stack across the belt: a ray crosses a leg's whole height of iron, or the two
    yokes and the window's copper), from ``z0`` up; returns its height."""
    build = 0.45 * a
    width, tall = 3.0 * a, 2.5 * a
    if face_on:
        outer = _box(0.0, 0.0, width, tall)
        holes = (_box(-0.75 * a, 0.0, 0.5 * a, 1.5 * a), _box(0.75 * a, 0.0, 0.5 * a, 1.5 * a))
        b.add("core", "steel", Polygon((outer, *holes)), depth, at, fill=_LAMINATION, z=z0 + build)
        for side in (-1, 1):
            b.rect("winding", "copper", depth, (at[0] + side * 0.75 * a, at[1]), 0.5 * a, 1.5 * a, fill=0.45,
                   z=z0 + build)
        for z in (z0, z0 + build + depth):  # the end turns round the tongue, under and over the stack
            b.rect("winding_end", "copper", build, at, 2.0 * a, 1.5 * a, 0, 0.2 * a, fill=0.45, z=z)
        return depth + 2 * build
    for x in (-1.25 * a, 0.0, 1.25 * a):  # legs: the ray crosses the lamination's whole height
        b.rect("core_leg", "steel", tall, (at[0] + x, at[1]), a if x == 0.0 else 0.5 * a, depth, fill=_LAMINATION,
               z=z0)
    for side in (-1, 1):
        wx = at[0] + side * 0.75 * a
        b.rect("core_yoke", "steel", 0.5 * a, (wx, at[1]), 0.5 * a, depth, fill=_LAMINATION, z=z0)
        b.rect("core_yoke", "steel", 0.5 * a, (wx, at[1]), 0.5 * a, depth, fill=_LAMINATION, z=z0 + 2.0 * a)
        b.rect("winding", "copper", 1.5 * a, (wx, at[1]), 0.5 * a, depth, fill=0.45, z=z0 + 0.5 * a)
        b.rect("winding_end", "copper", 1.5 * a, (at[0], at[1] + side * (depth + build) / 2), 2.0 * a, build,
               fill=0.45, z=z0 + 0.5 * a)
    return tall


def _transformer(b: _Build) -> Device:
    """A mains transformer block: a laminated E-I core EI-48 to EI-96 (tongue 16–32 mm, stack 1–1.5 × the
    tongue) with its copper winding, lying with its laminations flat or on edge, in a steel clamp frame
    with mounting feet; half of them in a plastic wall-plug box with mains pins and a rectifier board
    (linear power supply), half bare with flying leads. No battery."""
    a = b.u(16.0, 32.0)
    depth = a * b.u(1.0, 1.5)
    face_on = b.rng.random() < 0.5
    foot_x = 3.0 * a / 2 + 6.0
    boxed = b.rng.random() < 0.5
    if boxed:
        L, W = 3.0 * a + b.u(30.0, 50.0), max(2.5 * a, depth + 0.9 * a) + b.u(10.0, 20.0)
        T = (depth + 0.9 * a if face_on else 2.5 * a) + 6.0
        b.shell("abs_pc", (0.0, 0.0), L, W, T, 2.2, 4.0)
        at = (-L / 2 + 2.2 + 1.0 + 1.5 * a, 0.0)
        base = 2.2
    else:
        at, base = (0.0, 0.0), 0.0
    h = _ei_core(b, at, a, depth, face_on, base)
    y_extent = 1.25 * a if face_on else depth / 2
    for side in (-1, 1):  # clamp frame over the core's ends and its feet
        b.rect("clamp", "steel", b.u(0.8, 1.2), (at[0] + side * (foot_x - 3.0), at[1]), 6.0, 2 * y_extent + 2.0,
               z=base)
        b.rect("clamp_wall", "steel", h, (at[0] + side * (1.5 * a + 0.5), at[1]), 1.0, 2 * y_extent, z=base)
    if boxed:
        rest0 = at[0] + 1.5 * a + 7.0
        rest = L / 2 - 3.0 - rest0
        _pcb(b, (rest0 + rest / 2, 0.0), rest, W - 8.0, 0, (1.0, 1.6), (1, 2), (4, 10), z=base)
        r = min(5.0, rest / 3)
        b.cyl("capacitor", "aluminium", (rest0 + rest / 2, W / 4), min(20.0, rest - 2.0), r, 0.0, inner=r - 0.3,
              z=base + 1.6)
        for side in (-1, 1):
            b.rect("mains_pin", "copper", 2.0, (L / 2 + 8.0, side * 9.5), 18.0, 4.8, 0, 0.5)
    else:
        for k in range(b.i(2, 4)):
            lead = b.u(60.0, 150.0)
            ang = b.u(-0.6, 0.6)
            start = (at[0] + 1.5 * a, at[1] + (k - 1.5) * 3.0)
            b.cyl("lead", "belt_pvc", _at(start, ang, (lead / 2, 0.0)), lead, 1.0, ang, inner=0.5)
            b.cyl("lead_core", "copper", _at(start, ang, (lead / 2, 0.0)), lead, 0.5, ang, fill=0.8, z=0.5)
    return b.device("transformer")


def _loudspeaker(b: _Build) -> Device:
    """A cone loudspeaker Ø50–130 mm (2–5¼ inch), 0.3–0.45 of that deep: stamped steel basket (flange ring,
    slanted spokes), a magnet motor — a ferrite ring (0.45–0.6 of the basket's radius) between a steel back
    plate with its pole piece and a steel top plate, or (a third) an NdFeB disc in a steel cup —, a copper
    voice coil in the gap, paper cone, dust cap and rubber surround (ABS/PC stands in), copper terminals.
    Lying on its magnet or (half of them) face down. No battery."""
    D = b.u(50.0, 130.0)
    depth_share = b.u(0.3, 0.45)
    neo = b.rng.random() < 1 / 3
    tb = b.u(3.0, 6.0) * D / 100.0 + 1.0
    if neo:
        rm, tm = D * b.u(0.12, 0.18), b.u(3.0, 6.0)
        b.circle("cup", "steel", tb, (0.0, 0.0), rm + 2.5)
        b.circle("cup_wall", "steel", tm + 1.0, (0.0, 0.0), rm + 2.5, rm + 1.2, z=tb)
        b.circle("magnet", "ndfeb", tm, (0.0, 0.0), rm, z=tb)
        b.circle("pole_plate", "steel", 1.0, (0.0, 0.0), rm, z=tb + tm)
        coil_r, top = rm + 0.6, tb + tm + 1.0
    else:
        rm, tm = D / 2 * b.u(0.45, 0.6), b.u(5.0, 15.0) * D / 100.0 + 3.0
        rp = 0.35 * rm
        b.circle("back_plate", "steel", tb, (0.0, 0.0), rm)
        b.circle("magnet", "steel", tm, (0.0, 0.0), rm, rp + 2.5, fill=_FERRITE, z=tb)  # ferrite ring
        b.circle("top_plate", "steel", tb, (0.0, 0.0), rm, rp + 1.0, z=tb + tm)
        b.circle("pole_piece", "steel", tm + tb, (0.0, 0.0), rp, z=tb)
        coil_r, top = rp + 0.5, tb + tm + tb
    depth = max(D * depth_share, top + 8.0)
    b.circle("voice_coil", "copper", b.u(5.0, 10.0), (0.0, 0.0), coil_r + 0.3, coil_r - 0.2, fill=0.6,
             z=top - 3.0)
    b.circle("cone", "abs_pc", 0.6, (0.0, 0.0), D / 2 - 5.0, coil_r + 0.5, fill=0.7, z=top + 0.2)
    b.circle("dust_cap", "abs_pc", 0.3, (0.0, 0.0), coil_r + 3.0, z=top + 2.0)
    b.circle("surround", "abs_pc", 1.5, (0.0, 0.0), D / 2 - 2.0, D / 2 - 7.0, z=depth - 2.0)
    b.circle("basket_flange", "steel", 0.7, (0.0, 0.0), D / 2, D / 2 - 5.0, z=depth - 0.7)
    b.circle("basket_wall", "steel", depth - top, (0.0, 0.0), D / 2 - 4.0, D / 2 - 4.8, z=top)
    n_spokes = b.i(3, 6)
    for k in range(n_spokes):
        ang = 2 * math.pi * k / n_spokes
        r0, r1 = rm, D / 2 - 5.0
        b.rect("basket_spoke", "steel", 1.2, ((r0 + r1) / 2 * math.cos(ang), (r0 + r1) / 2 * math.sin(ang)),
               r1 - r0, 6.0, ang, z=top)
    for side in (-1, 1):
        b.rect("terminal", "copper", 0.4, (side * 2.5, D / 2 + 2.0), 2.0, 6.0, z=depth - 1.0)
    device = b.device("loudspeaker")
    return upside_down(device) if b.rng.random() < 0.5 else device


def _relay(b: _Build, at: tuple[float, float], angle: float) -> None:
    """A PCB relay of the SRD-05VDC size (19 × 15.5 × 15 mm): plastic case, copper coil on a steel core, an
    L-shaped steel yoke and armature, copper contact springs and pins."""
    b.rect("relay_case", "abs_pc", 0.8, at, 19.0, 15.5, angle, 0.5, z=14.2)
    b.rect("relay_wall", "abs_pc", 14.2, at, 19.0, 15.5, angle, 0.5, wall=0.8)
    c = _at(at, angle, (-3.0, 0.0))
    b.circle("relay_coil", "copper", 10.0, c, 5.5, 2.6, fill=0.6, z=1.5)
    b.circle("relay_core", "steel", 11.5, c, 2.5, z=1.0)
    b.rect("relay_yoke", "steel", 12.0, _at(at, angle, (-3.0, 6.5)), 12.0, 1.0, angle, z=1.0)
    b.rect("relay_armature", "steel", 0.8, _at(at, angle, (0.0, 0.0)), 12.0, 10.0, angle, z=12.6)
    for k in range(3):
        b.rect("contact_spring", "copper", 10.0, _at(at, angle, (6.5, (k - 1) * 4.0)), 0.4, 3.0, angle, z=1.0)
    for k in range(5):
        b.rect("relay_pin", "copper", 3.5, _at(at, angle, ((k % 3 - 1) * 7.0, (k // 3 - 0.5) * 12.0)), 0.8, 0.8,
               angle)


def _relay_board(b: _Build) -> Device:
    """A relay board (an appliance's or a 1–8 channel module: FR-4 50–140 × 40–100 mm, relays in a row,
    screw terminal blocks with steel screws and brass clamps) or, a third of them, a DIN-rail contactor
    (45 × 80 mm, 75 mm tall, lying on its back: a laminated steel E-I magnet with a copper coil, copper
    contact bridges, steel terminal screws, plastic housing). No battery."""
    if b.rng.random() < 1 / 3:
        L, W, T = 80.0, 45.0, 75.0
        b.shell("abs_pc", (0.0, 0.0), L, W, T, 2.5, 3.0)
        a = b.u(10.0, 14.0)
        _ei_core(b, (-10.0, 0.0), a, b.u(16.0, 22.0), False, 2.5)
        for k in range(b.i(3, 4)):
            b.rect("contact_bridge", "copper", 1.5, (20.0, (k - 1.5) * 10.0), 5.0, 8.0, z=40.0)
            b.rect("contact_spring", "steel", 8.0, (26.0, (k - 1.5) * 10.0), 1.0, 5.0, z=38.0)
        for sx in (-1, 1):
            for k in range(3):
                b.circle("screw_shank", "steel", 8.0, (sx * (L / 2 - 6.0), (k - 1) * 13.0), 1.75, z=T - 10.0)
                b.circle("screw_head", "steel", 2.0, (sx * (L / 2 - 6.0), (k - 1) * 13.0), 3.2, z=T - 2.0)
                b.rect("clamp", "copper", 4.0, (sx * (L / 2 - 6.0), (k - 1) * 13.0), 7.0, 7.0, fill=0.5, z=T - 14.0)
        return b.device("relay_board")
    n = b.i(1, 8)
    L, W = max(n * 21.0 + 20.0, b.u(50.0, 80.0)), b.u(40.0, 60.0) + 18.0
    _pcb(b, (0.0, 0.0), L, W, 0, (1.0, 1.6), (1, 4), (4, 20), connectors=1)
    for k in range(n):
        _relay(b, (-L / 2 + 12.0 + 21.0 * k, -W / 2 + 18.0), math.pi / 2)
    for k in range(n):
        tb = (-L / 2 + 12.0 + 21.0 * k, W / 2 - 6.0)
        b.rect("terminal_block", "abs_pc", 10.0, tb, 15.0, 7.5, 0, 0.5)
        for j in range(3):
            b.rect("clamp", "copper", 4.0, (tb[0] + (j - 1) * 5.0, tb[1]), 3.5, 4.0, fill=0.5, z=3.0)
            b.circle("screw_head", "steel", 3.0, (tb[0] + (j - 1) * 5.0, tb[1]), 1.5, z=7.0)
    for k in range(b.i(0, 2 * n)):
        b.cyl("diode", "steel", (-L / 2 + 8.0 + 6.0 * k % (L - 16.0), 0.0), 4.0, 1.2, math.pi / 2, fill=0.5)
    return b.device("relay_board")


# --- with batteries ---------------------------------------------------------------------------------------

def _vape(b: _Build) -> Device:
    """A disposable vape: an aluminium tube (round Ø16–22 mm or flat 20–28 × 12–16 mm, walls 0.4–0.6 mm,
    90–125 mm long) holding one Li-ion cell — a 13350 (Ø13 × 35 mm) or 14500 (Ø14 × 50 mm), or a small
    pouch (30–45 × 14–20 × 4–7 mm, in the flat ones) —, the e-liquid tank with a cotton wick round a
    FeCrAl heating coil (steel stands in), a plastic mouthpiece, silicone seals, an airflow sensor on a
    small board, copper leads."""
    L = b.u(90.0, 125.0)
    round_body = b.rng.random() < 0.6
    if round_body:
        R = b.u(8.0, 11.0)
        b.cyl("tube", "aluminium", (0.0, 0.0), L, R, 0.0, inner=R - b.u(0.4, 0.6))
        cell = "14500" if b.rng.random() < 0.5 else "13350"
        cr, cl = _CYLINDERS[cell]
        cx = -L / 2 + 3.0 + cl / 2
        _cylindrical(b, (cx, 0.0), b.i(0, 1) * math.pi, cell, z=R - cr)  # on the tube's axis
        inner_w, inner_h, end = 2 * (R - 0.6), 2 * R, cx + cl / 2
    else:
        Wt, Tt, wall = b.u(20.0, 28.0), b.u(12.0, 16.0), b.u(0.4, 0.6)
        b.shell("aluminium", (0.0, 0.0), L, Wt, Tt, wall, b.u(4.0, 6.0))
        pl, pw = b.u(30.0, 45.0), min(b.u(14.0, 20.0), Wt - 3.0)
        cx = -L / 2 + 2.0 + pl / 2
        _pouch(b, (cx, 0.0), pl, pw, b.u(4.0, min(7.0, Tt - 3.0)), b.i(0, 1) * math.pi, z=wall)
        inner_w, inner_h, end = Wt - 2 * wall, Tt, cx + pl / 2
    tank_l = L / 2 - 12.0 - end - 4.0
    tank_c = (end + 4.0 + tank_l / 2, 0.0)
    b.rect("tank", "abs_pc", inner_h - 2.0, tank_c, tank_l, 0.8 * inner_w, 0, 2.0, fill=0.9, z=1.0)  # e-liquid
    b.rect("wick", "abs_pc", 3.0, (tank_c[0] + tank_l / 2 - 5.0, 0.0), 4.0, 0.6 * inner_w, fill=0.3,
           z=inner_h / 2 - 1.5)
    b.cyl("heating_coil", "steel", (tank_c[0] + tank_l / 2 - 5.0, 0.0), 5.0, 1.5, math.pi / 2, inner=1.2,
          fill=0.35, z=inner_h / 2 - 1.5)
    b.rect("mouthpiece", "abs_pc", inner_h, (L / 2 - 6.0, 0.0), 12.0, inner_w, 0, 3.0, wall=1.2)
    b.rect("seal", "abs_pc", inner_h - 1.0, (end + 2.0, 0.0), 2.0, inner_w - 1.0, fill=0.8)
    b.rect("sensor_board", "fr4", 0.8, (-L / 2 + 2.0, 0.0), 1.0, 0.7 * inner_w, z=inner_h / 4)
    b.circle("airflow_sensor", "steel", 1.0, (-L / 2 + 4.0, 0.0), 3.5, z=inner_h / 4)
    b.rect("leads", "copper", 0.3, ((end + tank_c[0]) / 2, 0.3 * inner_w), tank_c[0] - end + tank_l / 2, 0.6,
           fill=0.6, z=inner_h / 2)
    return b.device("vape")


def _earbuds_case(b: _Build) -> Device:
    """A wireless-earbuds charging case lying on its back: plastic shell 45–65 × 40–55 × 20–30 mm, a Li-ion
    pouch cell (25–40 × 15–25 × 4–6 mm) in its base, a board with pogo contacts and a USB-C shell, lid and
    earbud magnets (NdFeB), a steel hinge pin, often a wireless-charging coil; often with both earbuds in
    it, each a plastic shell with a LIR1054 coin-sized Li-ion cell, a micro driver and a magnet."""
    L, W, T = b.u(45.0, 65.0), b.u(40.0, 55.0), b.u(20.0, 30.0)
    wall, r = b.u(1.2, 1.8), b.u(10.0, 18.0)
    b.shell("abs_pc", (0.0, 0.0), L, W, T, wall, r)
    # the cell lies along the base, its corners clear of the shell's rounded ones
    clear = L - 2 * r + 1.9 * math.sqrt(max(r * r - (r - wall - 2.0) ** 2, 0.0))
    pl, pw = min(b.u(25.0, 40.0), L - 2 * wall - 6.0, clear), min(b.u(15.0, 25.0), 0.45 * W)
    _pouch(b, (0.0, -W / 2 + wall + 2.0 + pw / 2), pl, pw, b.u(4.0, 6.0), b.i(0, 1) * math.pi, z=wall)
    _pcb(b, (0.0, -W / 2 + wall + 4.0 + pw + 4.0), L - 2 * wall - 8.0, 8.0, 0, (0.6, 0.8), (1, 3), (4, 12),
         z=wall)
    b.rect("usb_c_shell", "steel", 0.5, (0.0, -W / 2 + 3.0), 9.0, 6.0, 0, 1.0, z=wall + 2.0)
    for side in (-1, 1):
        _magnet(b, (side * (L / 2 - wall - 6.0), W / 2 - wall - 3.0), 8.0, 3.0)
        b.rect("pogo_pin", "steel", 3.0, (side * 10.0, 0.0), 1.5, 1.5, z=wall + 2.0)
    b.cyl("hinge_pin", "steel", (0.0, W / 2 - wall - 1.0), b.u(8.0, 14.0), 0.8, 0.0, z=T - 3.0)
    if b.rng.random() < 0.5:
        _coil(b, (0.0, 0.0), min(14.0, W / 3), 5.0, 0.3)
    if b.rng.random() < 0.6:
        for side in (-1, 1):
            at = (side * L / 4, b.u(2.0, 8.0))
            b.rect("earbud_shell", "abs_pc", 1.0, at, 18.0, 13.0, 0, 6.0, wall=1.0, z=wall + 6.0)
            b.rect("earbud_wall", "abs_pc", 12.0, at, 18.0, 13.0, 0, 6.0, wall=0.8, z=wall + 6.0)
            _coin(b, at, "LIR1054", z=wall + 8.0)
            drv = (at[0] + side * 4.5, at[1])  # micro driver: magnet and voice coil
            b.circle("driver_magnet", "ndfeb", 1.5, drv, 2.5, z=wall + 7.0)
            b.circle("driver_coil", "copper", 1.0, drv, 3.2, 2.8, fill=0.6, z=wall + 8.5)
            b.circle("earbud_magnet", "ndfeb", 2.0, (at[0] - side * 5.0, at[1]), 2.0, z=wall + 7.0)
    return b.device("earbuds_case")


def _smartwatch(b: _Build) -> Device:
    """A smartwatch (case 38–46 × 32–40 × 9–12 mm, aluminium or steel, with an upright case wall, a glass or
    ceramic back — cover glass stands in for both —, an OLED under cover glass, a system board with
    shields, a vibration motor, a wireless-charging coil and a digital crown) or, 40 % of them, a fitness
    band (plastic pod 35–45 × 16–22 × 9–12 mm); one small Li-ion pouch cell (class pouch)."""
    band = b.rng.random() < 0.4
    if band:
        L, W, H = b.u(35.0, 45.0), b.u(16.0, 22.0), b.u(9.0, 12.0)
        case, wall = "abs_pc", b.u(1.0, 1.5)
    else:
        L, W, H = b.u(38.0, 46.0), b.u(32.0, 40.0), b.u(9.0, 12.0)
        case, wall = ("aluminium" if b.rng.random() < 0.7 else "steel"), b.u(1.0, 2.0)
    r = b.u(4.0, 9.0) if not band else W / 2 - 1.0
    b.rect("case_back", "cover_glass" if not band else case, 1.0, (0.0, 0.0), L, W, 0, r)
    b.rect("case_wall", case, H - 2.0, (0.0, 0.0), L, W, 0, r, wall=wall, z=1.0)
    b.rect("cover_glass", "cover_glass", 1.0, (0.0, 0.0), L - 0.4, W - 0.4, 0, r, z=H - 1.0)
    b.rect("display", "cover_glass", 0.3, (0.0, 0.0), L - 2 * wall, W - 2 * wall, 0, max(r - wall, 0.0), z=H - 1.3)
    pl, pw = (L - 2 * wall - 6.0) * b.u(0.6, 0.85), (W - 2 * wall - 2.0) * b.u(0.6, 0.9)
    stack = b.u(3.0, 4.5) if not band else b.u(3.0, 4.0)
    _pouch(b, (-(L - 2 * wall) / 2 + 0.5 + pl / 2, 0.0), pl, pw, stack, b.i(0, 1) * math.pi, z=3.0)
    _pcb(b, (0.0, 0.0), L - 2 * wall - 2.0, W - 2 * wall - 2.0, 0, (0.6, 0.8), (2, 4), (6, 16),
         shields=1 if band else b.i(1, 2), z=3.0 + stack + 0.3)
    _coil(b, (0.0, 0.0), min(L, W) / 2 - wall - 2.0, 4.0, 0.2)
    b.rect("vibration_motor", "steel", 3.0, (L / 2 - wall - 5.0, -W / 4), 8.0, 4.0, 0, 1.0, z=3.0)
    _magnet(b, (L / 2 - wall - 5.0, -W / 4), 5.0, 2.5)
    if not band:
        b.cyl("crown", "steel", (L / 2 + 2.0, W / 6), 4.0, 3.0, 0.0, z=H / 2 - 3.0)
    return b.device("smartwatch")


def _toothbrush(b: _Build) -> Device:
    """An electric toothbrush handle (a plastic tube Ø24–30 × 180–210 mm holding a 14500 Li-ion cell, a DC
    motor Ø12–16 mm driving a steel shaft, an inductive charging coil on a ferrite core at its base, a
    board along it) or, 40 % of them, a shaver (plastic body 135–160 × 45–60 × 30–40 mm, an 18650, a
    motor, a steel foil head); one cylindrical cell."""
    if b.rng.random() < 0.4:
        L, W, T = b.u(135.0, 160.0), b.u(45.0, 60.0), b.u(30.0, 40.0)
        b.shell("abs_pc", (0.0, 0.0), L, W, T, 2.0, 10.0)
        _cylindrical(b, (-L / 2 + 5.0 + 32.5, 0.0), b.i(0, 1) * math.pi, "18650", z=2.0)
        _motor(b, (L / 2 - 45.0, 0.0), b.u(10.0, 13.0), b.u(25.0, 32.0), 0.0)
        _pcb(b, (-L / 2 + 5.0 + 32.5, W / 2 - 9.0), 60.0, 10.0, 0, (0.8, 1.2), (1, 3), (4, 10), z=2.0)
        b.rect("foil_head", "steel", 0.1, (L / 2 - 8.0, 0.0), 12.0, W - 8.0, 0, 4.0, z=T - 2.0)
        b.rect("cutter", "steel", 4.0, (L / 2 - 8.0, 0.0), 8.0, W - 12.0, 0, 2.0, fill=0.3, z=T - 7.0)
        return b.device("toothbrush")
    L, R = b.u(180.0, 210.0), b.u(12.0, 15.0)
    b.cyl("handle", "abs_pc", (0.0, 0.0), L, R, 0.0, inner=R - b.u(1.5, 2.5))
    cell_x = -L / 2 + 25.0 + 25.0
    _cylindrical(b, (cell_x, 0.0), b.i(0, 1) * math.pi, "14500", z=R - 7.1)
    mr = b.u(6.0, 8.0)
    _motor(b, (cell_x + 25.0 + 8.0 + 15.0, 0.0), mr, b.u(24.0, 32.0), 0.0)
    b.cyl("drive_shaft", "steel", (L / 2 - 30.0, 0.0), 60.0, 1.2, 0.0, z=R - 1.2)
    b.cyl("ferrite_core", "steel", (-L / 2 + 12.0, 0.0), 16.0, 4.0, 0.0, fill=_FERRITE, z=R - 4.0)
    b.cyl("charging_coil", "copper", (-L / 2 + 12.0, 0.0), 12.0, 7.0, 0.0, inner=4.2, fill=0.5, z=R - 7.0)
    _pcb(b, (cell_x, 0.0), 70.0, 2 * R - 8.0, 0, (0.8, 1.0), (1, 3), (4, 10), z=R + 7.5)
    return b.device("toothbrush")


# --- a cell by itself -------------------------------------------------------------------------------------

LOOSE_CELL = "loose_cell"
"""The kind of a cell lying on the belt by itself."""

LOOSE_CELLS = ("18650", "21700", "AA", "AAA", "CR2032", "CR2025", "CR2016", "SR626", "pouch")
"""The cells found loose on a WEEE belt, drawn uniformly (a bare pouch: a phone or tablet battery out of its
device, 30–100 × 20–65 × 3–8 mm with its protection board, in its printed sleeve)."""


def _loose_cell(b: _Build) -> Device:
    """One cell lying on the belt by itself (:data:`LOOSE_CELLS`), centred on the device frame's origin."""
    cell = str(b.rng.choice(list(LOOSE_CELLS)))
    if cell in ("18650", "21700"):
        _cylindrical(b, (0.0, 0.0), 0.0, cell)
    elif cell in ("AA", "AAA"):
        _alkaline(b, (0.0, 0.0), 0.0, cell)
    elif cell in _COINS:
        _coin(b, (0.0, 0.0), cell)
    else:
        length = b.u(30.0, 100.0)
        width = min(b.u(20.0, 65.0), length)
        _pouch(b, (0.0, 0.0), length, width, b.u(3.0, 8.0))
        b.rect("label_wrap", "abs_pc", 0.1, (0.0, 0.0), length, width)  # the printed sleeve round it (PET)
    return b.device(LOOSE_CELL)


GENERATORS: Mapping[str, Callable[[_Build], Device]] = {
    "dc_motor": _dc_motor, "hard_disk": _hard_disk, "transformer": _transformer, "loudspeaker": _loudspeaker,
    "relay_board": _relay_board, "vape": _vape, "earbuds_case": _earbuds_case, "smartwatch": _smartwatch,
    "toothbrush": _toothbrush, LOOSE_CELL: _loose_cell,
}
"""The further kinds' generators, by kind (:data:`cell.sim.xray.devices.EXTRA_KINDS` and the loose cell)."""
