"""The parts the twin's devices are built of: shapes, parts with materials and heights, battery labels,
devices, and the builder with the cells and components every generator shares.

A :class:`Device` is a set of :class:`Part` s in the device's own frame (mm; x along the device's length,
y across, origin at its centre), each a 2-D shape (:class:`Rect` — optionally rounded, optionally only a
ring along its outline —, :class:`Circle` — optionally an annulus —, :class:`Polygon` with holes, or a
:class:`Cylinder` lying flat) made of one material of :data:`cell.sim.xray.materials.LIBRARY`, with the
path length a vertical ray takes through it. Flat parts have one path (``thickness_mm``); a cylinder lying
on the belt has the chord ``2·√(R² − d²)`` at distance ``d`` from its axis (minus the inner chord of a
hollow one: a cell's can is a shell, its jelly roll the core), so a cell is dark along its axis and fades to
its edges as on a real radiograph. Walls that stand upright (a phone's frame, a can's side wall, a
housing's sides) are rings whose path is the wall's *height*: the dark outlines real images show.

Each device carries its batteries as :class:`Battery` labels: the paper's class (``cylindrical``,
``pouch``, ``button``, ``other``: :data:`CELL_CLASS`, the one place that says which cell is which), the cell
type, its footprint and its height range. :func:`upside_down` turns a device over. The kinds, their
generators and the harder twin's options are in :mod:`cell.sim.xray.devices` and
:mod:`cell.sim.xray.families`, which both build on this module.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from cell.sim.xray.materials import LIBRARY

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

CELL_CLASS: Mapping[str, str] = {
    "18650": "cylindrical", "21700": "cylindrical", "14500": "cylindrical", "13350": "cylindrical",
    "pouch": "pouch", "CR2032": "button", "CR2025": "button", "CR2016": "button", "CR1632": "button",
    "SR626": "button", "LIR1054": "button", "AA": "other", "AAA": "other", "prismatic": "other",
}
"""The class of every cell type the generator makes."""


_ARC_POINTS = 16  # boundary points per quarter circle


# --- shapes (canonical frame: centred at the origin, axis-aligned) ------------------------------------

@dataclass(frozen=True)
class Rect:
    """A rectangle ``length_mm`` along x by ``width_mm`` along y, corners rounded by ``corner_radius_mm``.

    ``wall_mm > 0`` keeps only a ring that wide inside the outline (a frame, a side wall).
    """

    length_mm: float
    width_mm: float
    corner_radius_mm: float = 0.0
    wall_mm: float = 0.0

    def inside(self, a: FloatArray, b: FloatArray) -> BoolArray:
        """Whether each point lies in the shape (the ring, when there is a wall)."""
        out = _in_rounded_rect(a, b, self.length_mm, self.width_mm, self.corner_radius_mm)
        if self.wall_mm > 0.0:
            w = self.wall_mm
            hole = _in_rounded_rect(a, b, self.length_mm - 2 * w, self.width_mm - 2 * w,
                                    max(self.corner_radius_mm - w, 0.0))
            return out & ~hole
        return out

    def boundary(self) -> FloatArray:
        """Points on the outer outline, counter-clockwise."""
        hl, hw = self.length_mm / 2, self.width_mm / 2
        r = min(self.corner_radius_mm, hl, hw)
        pts = []
        for (sx, sy), start in (((1, 1), 0.0), ((-1, 1), 0.5 * math.pi), ((-1, -1), math.pi),
                                ((1, -1), 1.5 * math.pi)):
            cx, cy = sx * (hl - r), sy * (hw - r)
            for k in range(_ARC_POINTS + 1):
                ang = start + 0.5 * math.pi * k / _ARC_POINTS
                pts.append((cx + r * math.cos(ang), cy + r * math.sin(ang)))
        return np.asarray(pts)


@dataclass(frozen=True)
class Circle:
    """A disc of ``radius_mm``; an annulus when ``inner_radius_mm > 0``."""

    radius_mm: float
    inner_radius_mm: float = 0.0

    def inside(self, a: FloatArray, b: FloatArray) -> BoolArray:
        """Whether each point lies in the disc (annulus)."""
        rho2 = a * a + b * b
        ok: BoolArray = rho2 <= self.radius_mm ** 2
        if self.inner_radius_mm > 0.0:
            ok &= rho2 >= self.inner_radius_mm ** 2
        return ok

    def boundary(self) -> FloatArray:
        """Points on the outer circle."""
        ang = np.linspace(0.0, 2 * math.pi, 4 * _ARC_POINTS, endpoint=False)
        return np.stack([self.radius_mm * np.cos(ang), self.radius_mm * np.sin(ang)], axis=1)


@dataclass(frozen=True)
class Polygon:
    """One or more closed rings of vertices (mm), combined by the even-odd rule: inner rings are holes."""

    rings: tuple[tuple[tuple[float, float], ...], ...]

    def inside(self, a: FloatArray, b: FloatArray) -> BoolArray:
        """Even-odd point-in-polygon over all rings."""
        odd = np.zeros(np.broadcast_shapes(np.shape(a), np.shape(b)), dtype=np.bool_)
        for ring in self.rings:
            n = len(ring)
            for i in range(n):
                x0, y0 = ring[i]
                x1, y1 = ring[(i + 1) % n]
                if y0 == y1:
                    continue
                crosses = (b >= min(y0, y1)) & (b < max(y0, y1))
                x_at = x0 + (b - y0) * (x1 - x0) / (y1 - y0)
                odd ^= crosses & (a < x_at)
        return odd

    def boundary(self) -> FloatArray:
        """The vertices of every ring."""
        return np.asarray([p for ring in self.rings for p in ring], dtype=np.float64)


@dataclass(frozen=True)
class Cylinder:
    """A cylinder lying flat, its axis along x: ``length_mm`` long, ``radius_mm``; hollow inside
    ``inner_radius_mm`` (a can, a cable's insulation).

    A vertical ray at distance ``d = |y|`` from the axis crosses ``2√(R² − d²) − 2√(r² − d²)`` of it
    (the second term only where ``d < r``).
    """

    length_mm: float
    radius_mm: float
    inner_radius_mm: float = 0.0

    def inside(self, a: FloatArray, b: FloatArray) -> BoolArray:
        """Whether a vertical ray at each point crosses material (hollow core excluded only at d = 0)."""
        ok: BoolArray = (np.abs(a) <= self.length_mm / 2) & (np.abs(b) < self.radius_mm)
        return ok

    def chord_mm(self, a: FloatArray, b: FloatArray) -> FloatArray:
        """Path length of a vertical ray at each point through the cylinder (shell)."""
        b2 = b * b
        chord = 2.0 * np.sqrt(np.maximum(self.radius_mm ** 2 - b2, 0.0))
        if self.inner_radius_mm > 0.0:
            chord -= 2.0 * np.sqrt(np.maximum(self.inner_radius_mm ** 2 - b2, 0.0))
        out: FloatArray = np.where(np.abs(a) <= self.length_mm / 2, chord, 0.0)
        return out

    def boundary(self) -> FloatArray:
        """The corners of its footprint."""
        hl, r = self.length_mm / 2, self.radius_mm
        return np.asarray([(hl, r), (-hl, r), (-hl, -r), (hl, -r)], dtype=np.float64)


Shape = Rect | Circle | Polygon | Cylinder


def _in_rounded_rect(a: FloatArray, b: FloatArray, length: float, width: float, radius: float) -> BoolArray:
    hl, hw = length / 2, width / 2
    if hl <= 0.0 or hw <= 0.0:
        return np.zeros(np.broadcast_shapes(np.shape(a), np.shape(b)), dtype=np.bool_)
    r = min(radius, hl, hw)
    qa = np.abs(a) - (hl - r)
    qb = np.abs(b) - (hw - r)
    box: BoolArray = (qa <= r) & (qb <= r)
    if r <= 0.0:
        return box
    corner = (qa > 0.0) & (qb > 0.0)
    return box & (~corner | (qa * qa + qb * qb <= r * r))


def _to_local(x: FloatArray, y: FloatArray, centre: tuple[float, float],
              angle_rad: float) -> tuple[FloatArray, FloatArray]:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    dx, dy = x - centre[0], y - centre[1]
    return c * dx + s * dy, -s * dx + c * dy


def _from_local(points: FloatArray, centre: tuple[float, float], angle_rad: float) -> FloatArray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    rot = np.array([[c, -s], [s, c]])
    out: FloatArray = points @ rot.T + np.asarray(centre)
    return out


# --- parts, batteries, devices ------------------------------------------------------------------------

@dataclass(frozen=True)
class Part:
    """One part: a shape placed at ``centre_mm`` turned by ``angle_rad`` in the device frame, of one material.

    ``thickness_mm`` is the part's height; for a flat shape it is the path of every vertical ray through
    the part; for a :class:`Cylinder` the path is the chord (its diameter is the height). ``z_mm`` is
    how high above the device's underside the part begins (0: it lies on the belt; a housing's top face
    and side walls are the parts that do not): only an oblique ray (fan-beam geometry,
    :mod:`cell.sim.xray.geometry`) sees it. ``fill_fraction`` scales the path: the share of the volume that
    is this material (a coil's copper, a stranded conductor). ``name`` says what the part is (housing,
    frame, screw_head, …).
    """

    name: str
    material: str
    shape: Shape
    thickness_mm: float
    centre_mm: tuple[float, float] = (0.0, 0.0)
    angle_rad: float = 0.0
    fill_fraction: float = 1.0
    z_mm: float = 0.0

    def __post_init__(self) -> None:
        if self.material not in LIBRARY:
            raise ValueError(f"part {self.name!r}: unknown material {self.material!r}")
        if not self.thickness_mm > 0.0 or not 0.0 < self.fill_fraction <= 1.0 or not self.z_mm >= 0.0:
            raise ValueError(f"part {self.name!r}: thickness {self.thickness_mm} mm, fill "
                             f"{self.fill_fraction}, z {self.z_mm} mm")

    def path_mm(self, x: FloatArray, y: FloatArray) -> FloatArray:
        """Path length (mm) through the part of a vertical ray at each device-frame point."""
        a, b = _to_local(x, y, self.centre_mm, self.angle_rad)
        if isinstance(self.shape, Cylinder):
            return self.fill_fraction * self.shape.chord_mm(a, b)
        out: FloatArray = np.where(self.shape.inside(a, b), self.thickness_mm * self.fill_fraction, 0.0)
        return out

    def inside(self, x: FloatArray, y: FloatArray) -> BoolArray:
        """Whether each device-frame point lies in the part's footprint."""
        a, b = _to_local(x, y, self.centre_mm, self.angle_rad)
        return self.shape.inside(a, b)

    def boundary_mm(self) -> FloatArray:
        """Points on the part's outline in the device frame."""
        return _from_local(self.shape.boundary(), self.centre_mm, self.angle_rad)


@dataclass(frozen=True)
class Battery:
    """A battery's label: class, cell type, footprint (a shape placed in the device frame) and the heights it
    spans: from ``z_mm`` above the device's underside to ``z_mm + height_mm`` (what a fan beam's label box
    needs). Today's layouts put every cell on the underside (``z_mm`` 0); a cell stacked over another, or
    one in a device turned over (:func:`upside_down`), begins higher."""

    cls: str
    cell: str
    shape: Shape
    centre_mm: tuple[float, float]
    angle_rad: float = 0.0
    height_mm: float = 0.0
    z_mm: float = 0.0

    def boundary_mm(self) -> FloatArray:
        """Points on the battery's outline in the device frame."""
        return _from_local(self.shape.boundary(), self.centre_mm, self.angle_rad)

    def inside(self, x: FloatArray, y: FloatArray) -> BoolArray:
        """Whether each device-frame point lies in the battery's footprint."""
        a, b = _to_local(x, y, self.centre_mm, self.angle_rad)
        return self.shape.inside(a, b)


@dataclass(frozen=True)
class Device:
    """A generated device: its kind, its parts and its batteries (all in the device frame)."""

    kind: str
    parts: tuple[Part, ...]
    batteries: tuple[Battery, ...]

    @property
    def contains_battery(self) -> bool:
        """Whether the device holds at least one battery."""
        return bool(self.batteries)

    @property
    def materials(self) -> frozenset[str]:
        """The materials its parts are made of."""
        return frozenset(p.material for p in self.parts)

    @property
    def height_mm(self) -> float:
        """The top of its tallest part above its underside."""
        return max(p.z_mm + p.thickness_mm for p in self.parts)

    def boundary_mm(self) -> FloatArray:
        """Points on every part's outline (the device's footprint lies inside their convex hull)."""
        return np.concatenate([p.boundary_mm() for p in self.parts])

    def inside(self, x: FloatArray, y: FloatArray) -> BoolArray:
        """The device mask: whether each device-frame point lies in some part."""
        mask = np.zeros(np.broadcast_shapes(np.shape(x), np.shape(y)), dtype=np.bool_)
        for p in self.parts:
            mask |= p.inside(x, y)
        return mask

    def path_mm(self, x: FloatArray, y: FloatArray) -> dict[str, FloatArray]:
        """Path length per material of a vertical ray at each device-frame point (slow: for tests)."""
        out: dict[str, FloatArray] = {}
        for p in self.parts:
            t = p.path_mm(x, y)
            out[p.material] = out[p.material] + t if p.material in out else t
        return out


# --- the builder ----------------------------------------------------------------------------------------

@dataclass
class _Build:
    """Parts and batteries collected in the device frame; ``frame`` places sub-assemblies."""

    rng: np.random.Generator
    vary: np.random.Generator | None = None  # the layout variants' draws (None: today's layouts)
    parts: list[Part] = field(default_factory=list)
    batteries: list[Battery] = field(default_factory=list)
    cell_parts: list[tuple[int, int]] = field(default_factory=list)  # each battery's parts: [first, last)

    def u(self, lo: float, hi: float) -> float:
        return float(self.rng.uniform(lo, hi))

    def i(self, lo: int, hi: int) -> int:
        """An integer in lo … hi inclusive."""
        return int(self.rng.integers(lo, hi + 1))

    def add(self, name: str, material: str, shape: Shape, t: float, at: tuple[float, float] = (0.0, 0.0),
            angle: float = 0.0, fill: float = 1.0, z: float = 0.0) -> None:
        self.parts.append(Part(name, material, shape, t, (float(at[0]), float(at[1])), float(angle), fill,
                               float(z)))

    def rect(self, name: str, material: str, t: float, at: tuple[float, float], length: float, width: float,
             angle: float = 0.0, radius: float = 0.0, wall: float = 0.0, fill: float = 1.0,
             z: float = 0.0) -> None:
        self.add(name, material, Rect(length, width, radius, wall), t, at, angle, fill, z)

    def circle(self, name: str, material: str, t: float, at: tuple[float, float], radius: float,
               inner: float = 0.0, fill: float = 1.0, z: float = 0.0) -> None:
        self.add(name, material, Circle(radius, inner), t, at, fill=fill, z=z)

    def cyl(self, name: str, material: str, at: tuple[float, float], length: float, radius: float,
            angle: float = 0.0, inner: float = 0.0, fill: float = 1.0, z: float = 0.0) -> None:
        self.add(name, material, Cylinder(length, radius, inner), 2.0 * radius, at, angle, fill, z)

    def shell(self, material: str, at: tuple[float, float], length: float, width: float, height: float,
              wall: float, radius: float, angle: float = 0.0) -> None:
        """A closed box housing ``height`` tall: bottom and top faces (one wall each) and the upright side
        walls between them."""
        side = max(height - 2 * wall, 0.5)
        self.rect("housing", material, wall, at, length, width, angle, radius)
        self.rect("housing_top", material, wall, at, length, width, angle, radius, z=wall + side)
        self.rect("housing_side", material, side, at, length, width, angle, radius, wall=wall, z=wall)

    def screw(self, at: tuple[float, float]) -> None:
        """A steel screw standing upright: head disc and shank (M1.4–M3)."""
        head = self.u(1.0, 2.2)
        self.circle("screw_head", "steel", self.u(0.6, 1.2), at, head)
        self.circle("screw_shank", "steel", self.u(2.0, 5.0), at, self.u(0.5, 0.6) * head)

    def battery(self, cell: str, shape: Shape, at: tuple[float, float], angle: float = 0.0,
                height: float = 0.0, first_part: int | None = None, z: float = 0.0) -> None:
        """The label of the cell whose parts are those from ``first_part`` on (what an emptied device loses)."""
        self.batteries.append(Battery(CELL_CLASS[cell], cell, shape, (float(at[0]), float(at[1])),
                                      float(angle), float(height), float(z)))
        self.cell_parts.append((len(self.parts) if first_part is None else first_part, len(self.parts)))

    def variant(self, options: Sequence[str], default: str) -> str:
        """One of the layout variants (uniformly), or ``default`` when they are off (no draw)."""
        return default if self.vary is None else str(self.vary.choice(list(options)))

    def vu(self, lo: float, hi: float) -> float:
        """A layout variant's uniform draw (from the variants' generator; call only when they are on)."""
        assert self.vary is not None
        return float(self.vary.uniform(lo, hi))

    def device(self, kind: str) -> Device:
        return Device(kind, tuple(self.parts), tuple(self.batteries))


def _at(origin: tuple[float, float], angle: float, local: tuple[float, float]) -> tuple[float, float]:
    """A point given in a sub-assembly's frame (at ``origin`` turned by ``angle``), in the device frame."""
    c, s = math.cos(angle), math.sin(angle)
    return origin[0] + c * local[0] - s * local[1], origin[1] + s * local[0] + c * local[1]


# --- batteries ------------------------------------------------------------------------------------------

def _pouch(b: _Build, at: tuple[float, float], length: float, width: float, stack_mm: float,
           angle: float = 0.0, z: float = 0.0) -> None:
    """A Li-ion pouch cell (DESIGN.md §8: stack ≈ 2.5 g/cm³) with its Al-laminate foil, side seals folded
    (1.5 mm), and the protection board (PCM) at one end, all inside the labelled footprint; ``z`` above
    the underside."""
    first = len(b.parts)
    pcm = b.u(4.0, 6.0)
    body = length - pcm
    body_c = _at(at, angle, (-pcm / 2, 0.0))
    b.rect("pouch_stack", "li_ion_pouch", stack_mm, body_c, body - 1.0, width - 3.0, angle, 1.0, z=z)
    b.rect("pouch_foil", "aluminium", 0.08, body_c, body, width, angle, 1.0, z=z)  # 2 × 40 µm Al laminate
    pcm_c = _at(at, angle, (length / 2 - pcm / 2, 0.0))
    b.rect("pcm_board", "fr4", 0.8, pcm_c, pcm - 0.5, width - 6.0, angle, z=z)
    b.rect("pcm_copper", "copper", 0.07, pcm_c, pcm - 0.5, width - 6.0, angle, z=z)
    for k in range(b.i(2, 4)):
        y = (k + 0.5) / 4.0 * (width - 10.0) - (width - 10.0) / 2
        b.rect("pcm_ic", "fr4", 0.9, _at(pcm_c, angle, (0.0, y)), 2.5, 3.0, angle, z=z)
    for side in (-1, 1):  # nickel tabs (steel stands in for nickel)
        b.rect("pouch_tab", "steel", 0.1, _at(at, angle, (length / 2 - pcm - 1.0, side * width / 5)),
               5.0, 3.5, angle, z=z)
    b.battery("pouch", Rect(length, width), at, angle, stack_mm + 0.08, first, z)


_CYLINDERS = {"18650": (9.0, 65.0), "21700": (10.5, 70.0), "14500": (7.0, 50.0), "13350": (6.5, 35.0)}
"""Cylindrical Li-ion cell types: (radius, length) mm, as the type's name says (Ø·10, length in mm)."""


def _cylindrical(b: _Build, at: tuple[float, float], angle: float, cell: str = "18650",
                z: float = 0.0) -> None:
    """An 18650 (Ø18 × 65 mm), 21700 (Ø21 × 70 mm), 14500 (Ø14 × 50 mm) or 13350 (Ø13 × 35 mm) Li-ion cell
    lying flat, axis along ``angle``: steel can 0.25 mm, jelly roll ≈ 2.6 g/cm³ round a 1 mm mandrel hole,
    steel end caps, PVC wrap; ``z`` above the underside."""
    first = len(b.parts)
    radius, length = _CYLINDERS[cell]
    can = b.u(0.2, 0.3)
    b.cyl("can", "steel", at, length - 1.0, radius, angle, inner=radius - can, z=z)
    b.cyl("jelly_roll", "jelly_roll_18650", at, length - 3.0, radius - can - 0.05, angle, inner=1.0, z=z)
    for side in (-1, 1):
        b.cyl("end_cap", "steel", _at(at, angle, (side * (length / 2 - 0.75), 0.0)), 0.5, radius, angle, z=z)
    b.cyl("top_assembly", "steel", _at(at, angle, (length / 2 - 1.8, 0.0)), 1.5, radius - 0.5, angle,
          fill=0.4, z=z)  # vent, PTC and CID: a porous stack of steel and aluminium discs
    b.cyl("wrap", "belt_pvc", at, length, radius + 0.1, angle, inner=radius, z=z)  # PVC sleeve
    b.battery(cell, Rect(length, 2 * radius + 0.2), at, angle, 2 * radius + 0.2, first, z)


def _alkaline(b: _Build, at: tuple[float, float], angle: float, cell: str) -> None:
    """An alkaline AA (Ø14.5 × 50.5 mm) or AAA (Ø10.5 × 44.5 mm) cell: steel can, MnO2 cathode ring,
    zinc gel anode core round a brass nail (copper stands in for brass), steel end caps."""
    first = len(b.parts)
    radius, length = (7.25, 50.5) if cell == "AA" else (5.25, 44.5)
    b.cyl("can", "steel", at, length - 1.0, radius, angle, inner=radius - 0.25)
    b.cyl("cathode", "alkaline_cathode", at, length - 4.0, radius - 0.25, angle, inner=0.6 * radius)
    b.cyl("anode", "alkaline_anode", at, length - 6.0, 0.57 * radius, angle)
    b.cyl("collector", "copper", _at(at, angle, (-0.1 * length, 0.0)), 0.7 * length, 0.08 * radius, angle)
    for side in (-1, 1):
        b.cyl("end_cap", "steel", _at(at, angle, (side * (length / 2 - 0.5), 0.0)), 0.4, radius, angle)
    b.cyl("terminal", "steel", _at(at, angle, (length / 2 - 0.75, 0.0)), 1.5, 0.38 * radius, angle)
    b.battery(cell, Rect(length, 2 * radius), at, angle, 2 * radius, first)


_COINS = {"CR2032": (10.0, 3.2), "CR2025": (10.0, 2.5), "CR2016": (10.0, 1.6), "CR1632": (8.0, 3.2),
          "SR626": (3.4, 2.6), "LIR1054": (5.0, 5.4)}


def _coin(b: _Build, at: tuple[float, float], cell: str, z: float = 0.0) -> None:
    """A button cell (DESIGN.md §8: CR2032 Ø20 × 3.2 mm): steel can and cap (two 0.25 mm faces), the
    upright side wall, polymer gasket, and the cell's chemistry: a lithium cell (CR) an MnO2 cathode pellet
    and a lithium anode, a silver-oxide cell (SR626) an Ag2O pellet and a gelled zinc anode of about equal
    height; a rechargeable Li-ion coin (LIR1054, Ø10 × 5.4 mm, the earbuds' cell) a small jelly roll. ``z``
    above the underside."""
    first = len(b.parts)
    radius, height = _COINS[cell]
    inner = height - 0.5
    b.circle("can", "steel", 0.5, at, radius, z=z)
    b.circle("can_wall", "steel", inner, at, radius, radius - 0.3, z=z)
    b.circle("gasket", "abs_pc", inner, at, radius - 0.3, max(radius - 1.0, 0.5), z=z)
    core = max(radius - 1.2, 1.0)
    if cell.startswith("SR"):
        b.circle("cathode", "silver_oxide_cathode", 0.45 * inner, at, core, z=z)
        b.circle("anode", "alkaline_anode", 0.45 * inner, at, core, z=z)
    elif cell.startswith("LIR"):
        b.circle("jelly_roll", "jelly_roll_18650", 0.9 * inner, at, core, z=z)
    else:
        b.circle("cathode", "mno2_cathode", 0.55 * inner, at, core, z=z)
        b.circle("anode", "lithium", 0.3 * inner, at, core, z=z)
    b.battery(cell, Circle(radius), at, height=height, first_part=first, z=z)


def _prismatic(b: _Build, at: tuple[float, float], length: float, width: float, height: float,
               angle: float = 0.0) -> None:
    """A prismatic Li-ion cell: aluminium can (0.3 mm faces and side walls), flattened jelly roll, steel
    top cap, with its protection board at the cap end; class ``other``."""
    first = len(b.parts)
    pcm = 5.0
    body_c = _at(at, angle, (-pcm / 2, 0.0))
    body = length - pcm
    b.rect("can", "aluminium", 0.6, body_c, body, width, angle, 1.0)
    b.rect("can_wall", "aluminium", height - 0.6, body_c, body, width, angle, 1.0, wall=0.3)
    b.rect("jelly_roll", "jelly_roll_18650", height - 0.8, body_c, body - 2.5, width - 1.0, angle, 1.0)
    b.rect("top_cap", "steel", 0.8, _at(at, angle, (length / 2 - pcm - 0.8, 0.0)), 1.2, width - 2.0, angle)
    pcm_c = _at(at, angle, (length / 2 - pcm / 2, 0.0))
    b.rect("pcm_board", "fr4", 0.8, pcm_c, pcm - 0.5, width - 4.0, angle)
    b.rect("pcm_copper", "copper", 0.07, pcm_c, pcm - 0.5, width - 4.0, angle)
    b.battery("prismatic", Rect(length, width), at, angle, height, first)


# --- electronics -----------------------------------------------------------------------------------------

def _pcb(b: _Build, at: tuple[float, float], length: float, width: float, angle: float = 0.0,
         thickness: tuple[float, float] = (0.8, 1.6), n_ics: tuple[int, int] = (2, 6),
         n_passives: tuple[int, int] = (6, 20), shields: int = 0, connectors: int = 0, z: float = 0.0) -> None:
    """An FR-4 board (DESIGN.md §8: 1.9 g/cm³, 0.8–1.6 mm) with 2–8 copper layers of 35 µm at 40–70 %
    cover, and components on it: ICs (mould compound, FR-4 standing in, with a copper lead frame),
    passives (copper terminations), steel shield cans and connectors with steel shells; ``z`` above the
    device's underside (every part of the board there: the fan beam sees a board over a cell as it is)."""
    first = len(b.parts)
    b.rect("pcb", "fr4", b.u(*thickness), at, length, width, angle, 0.5)
    layers = b.i(1, 4) * 2
    b.rect("pcb_copper", "copper", layers * 0.035 * b.u(0.4, 0.7), at, length, width, angle, 0.5)

    def spot(sx: float, sy: float) -> tuple[float, float]:
        return _at(at, angle, (b.u(-1, 1) * max(length / 2 - sx / 2 - 0.5, 0.0),
                               b.u(-1, 1) * max(width / 2 - sy / 2 - 0.5, 0.0)))

    for _ in range(shields):
        sx, sy = min(b.u(8.0, 22.0), 0.8 * length), min(b.u(8.0, 18.0), 0.8 * width)
        c = spot(sx, sy)
        b.rect("shield_lid", "steel", b.u(0.1, 0.2), c, sx, sy, angle, 0.5)
        b.rect("shield_wall", "steel", b.u(1.0, 1.6), c, sx, sy, angle, 0.5, wall=0.2)
        b.rect("ic", "fr4", 0.8, c, 0.6 * sx, 0.6 * sy, angle)
    for _ in range(b.i(*n_ics)):
        sx = min(b.u(3.0, 14.0), 0.8 * length)
        sy = min(sx * b.u(0.6, 1.0), 0.8 * width)
        c = spot(sx, sy)
        b.rect("ic", "fr4", b.u(0.8, 1.4), c, sx, sy, angle, 0.2)
        b.rect("ic_leadframe", "copper", 0.12, c, sx, sy, angle, 0.2, wall=min(0.6, sx / 4))
    for _ in range(b.i(*n_passives)):
        sx, sy = b.u(0.6, 2.0), b.u(0.3, 1.2)
        b.rect("passive", "copper", b.u(0.15, 0.4), spot(sx, sy), sx, sy, angle + b.i(0, 1) * math.pi / 2)
    for _ in range(connectors):
        sx, sy = min(b.u(6.0, 14.0), 0.9 * length), min(b.u(3.0, 6.0), 0.9 * width)
        c = spot(sx, sy)
        b.rect("connector_shell", "steel", 0.4, c, sx, sy, angle, 0.5)
        b.rect("connector_pins", "copper", 0.3, c, 0.8 * sx, 0.5 * sy, angle, fill=0.5)
    if z > 0.0:
        b.parts[first:] = [replace(p, z_mm=p.z_mm + float(z)) for p in b.parts[first:]]


def _magnet(b: _Build, at: tuple[float, float], length: float, width: float, angle: float = 0.0) -> None:
    """An NdFeB magnet (DESIGN.md §8: 7.5 g/cm³, 1–3 mm)."""
    b.rect("magnet", "ndfeb", b.u(1.0, 3.0), at, length, width, angle, 0.3)


def _speaker(b: _Build, at: tuple[float, float], length: float, width: float, angle: float = 0.0) -> None:
    """A micro speaker: steel frame ring, NdFeB magnet, copper voice coil."""
    b.rect("speaker_frame", "steel", 0.2, at, length, width, angle, 1.0)
    _magnet(b, at, 0.55 * length, 0.55 * width, angle)
    b.rect("voice_coil", "copper", 1.2, at, 0.7 * length, 0.7 * width, angle, 1.0, wall=0.3, fill=0.6)


def _coil(b: _Build, at: tuple[float, float], outer: float, inner: float, t: float) -> None:
    """A flat copper coil (wireless charging, NFC, transponder): an annulus, 60 % copper."""
    b.add("coil", "copper", Circle(outer, inner), t, at, fill=0.6)


def _camera(b: _Build, at: tuple[float, float], size: float) -> None:
    """A camera module: steel can, two voice-coil magnets, copper coil, plastic lens stack."""
    b.rect("camera_can", "steel", 0.2, at, size, size, 0.0, 1.0)
    b.rect("camera_wall", "steel", 4.0, at, size, size, 0.0, 1.0, wall=0.2)
    for side in (-1, 1):
        _magnet(b, (at[0] + side * 0.35 * size, at[1]), 0.15 * size, 0.6 * size)
    b.add("camera_coil", "copper", Circle(0.3 * size, 0.22 * size), 1.5, at, fill=0.5)
    b.circle("lens", "abs_pc", 3.0, at, 0.2 * size)


def _mirrored(shape: Shape) -> Shape:
    """The shape mirrored in its own x axis (y → −y); rectangles, circles and cylinders are their mirrors."""
    if isinstance(shape, Polygon):
        return Polygon(tuple(tuple((x, -y) for x, y in ring) for ring in shape.rings))
    return shape


def upside_down(device: Device) -> Device:
    """The device turned over about its x axis: mirrored in the belt plane (device-frame y → −y: every
    centre's y and every angle change sign, polygons are mirrored) and its heights reversed, a part from
    ``z`` to ``z + t`` going to ``H − z − t`` … ``H − z`` (H = :attr:`Device.height_mm`). Its batteries'
    labels turn with it: their z range is reversed the same way (:attr:`Battery.z_mm`), so a cell that lay
    on the underside now lies under the top. Turning it over twice gives the device back (to rounding)."""
    H = device.height_mm

    def flip(z: float, t: float) -> float:
        return max(H - (z + t), 0.0)

    parts = tuple(replace(p, shape=_mirrored(p.shape), centre_mm=(p.centre_mm[0], -p.centre_mm[1]),
                          angle_rad=-p.angle_rad, z_mm=flip(p.z_mm, p.thickness_mm)) for p in device.parts)
    batteries = tuple(replace(b, shape=_mirrored(b.shape), centre_mm=(b.centre_mm[0], -b.centre_mm[1]),
                              angle_rad=-b.angle_rad, z_mm=flip(b.z_mm, b.height_mm)) for b in device.batteries)
    return Device(device.kind, parts, batteries)
