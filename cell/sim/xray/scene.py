"""Devices placed on the belt, their ground truth, and their rasterisation into per-pixel path lengths.

**The scene frame S** is fixed to the belt: ``s`` (mm) is the belt travel at which a point crosses the
scan line, ``y`` (mm) is across the belt from detector pixel 0 (DESIGN.md §3). A line scanner of pitch
``p`` images, in its line ``i``, the strip ``s ∈ [i·p, (i+1)·p)``, so rows of an image are ``s`` and
columns are ``y``: pixel (row i, column j) is centred at ``((i + ½)·p, (j + ½)·p)``. A point at ``s`` is,
when the belt has travelled ``T`` (encoder count ``c`` ↔ ``T = (c − c₀)/counts_per_mm``), at belt-frame
``x_B = T − s`` (:func:`belt_x_mm`). Every box, outline and angle below is in this frame; ``angle_rad`` turns
the device's x axis (its length) from +s towards +y.

**Placement** (:func:`place_devices`) puts devices one after the other onto a belt ``belt_width_mm`` wide
with a random in-plane angle and a random position across. Each device's leading edge is ``pitch_mm``
(random in a range) behind the previous one's, and at least ``min_gap_mm`` clear — along and across the
belt — of every device already placed in the columns it covers (a per-column *front*, on a 0.5 mm grid,
of how far devices reach). With probability ``touching_probability`` a device is instead put laterally
across the previous one and moved up along the belt until it just touches the front in its columns
(normally that previous device), to within the 0.5 mm grid, overlapping nothing; with
``overlap_probability`` it is moved up against the previous device and then 5–40 mm further (at most half
of what the two reach along the belt where they meet), so that it lies partly on top of it (X-rays add up
the path lengths of both; each keeps its own mask and boxes).

**Ground truth** (:class:`DeviceTruth`): per device its id, kind, whether it holds a battery, its
axis-aligned box (s0, y0, s1, y1) in mm, its outline (the convex hull of its parts), and the box and class
of every battery. The exact device mask (the union of its parts) is :meth:`Scene.masks` at any pitch.

**Rasterisation** (:meth:`Scene.rasterise`) evaluates every part that overlaps a band of rows at the pixel
centres (optionally ``supersample``² points per pixel, averaged), adding each part's path (thickness, or
the chord of a cylinder) to its material's image; it touches only the parts' bounding boxes, and tells
which columns and materials it touched so the physics needs to be evaluated only there.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from cell.io.links.scanner import Box, FanBeam
from cell.sim.xray.devices import Variety, random_kind
from cell.sim.xray.geometry import part_path_mm
from cell.sim.xray.parts import Cylinder, Device, Part

FloatArray = NDArray[np.float64]
Float32Array = NDArray[np.float32]
BoolArray = NDArray[np.bool_]

_PLACEMENT_GRID_MM = 0.5


def belt_x_mm(s_mm: float, travel_mm: float) -> float:
    """Where a scene point at ``s_mm`` is in the belt frame (x downstream of the scan line) after the belt
    has travelled ``travel_mm`` since travel 0."""
    return travel_mm - s_mm


def _hull(points: FloatArray) -> FloatArray:
    """Convex hull (counter-clockwise, monotone chain) of 2-D points."""
    pts = np.unique(np.round(points, 6), axis=0)
    if len(pts) < 3:
        return pts
    order = np.lexsort((pts[:, 1], pts[:, 0]))
    pts = pts[order]

    def half(seq: FloatArray) -> list[FloatArray]:
        out: list[FloatArray] = []
        for p in seq:
            while len(out) >= 2:
                (ax, ay), (bx, by) = out[-2], out[-1]
                if (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax) > 0:
                    break
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    return np.asarray(lower[:-1] + upper[:-1])


@dataclass(frozen=True)
class BatteryTruth:
    """A battery's label: the paper's class, the cell type, its axis-aligned box (s0, y0, s1, y1) in mm on
    the belt, and the box it casts in the image (the same box with vertical rays; magnified across the belt
    by a fan beam, :mod:`cell.sim.xray.geometry`)."""

    cls: str
    cell: str
    box_mm: Box
    image_box_mm: Box


@dataclass(frozen=True)
class DeviceTruth:
    """What the plant knows about a device on the belt (scene frame, mm)."""

    device_id: int
    kind: str
    contains_battery: bool
    box_mm: Box
    outline_mm: FloatArray  # convex hull of the parts, (n, 2) as (s, y), counter-clockwise
    centre_mm: tuple[float, float]
    angle_rad: float
    batteries: tuple[BatteryTruth, ...]
    image_box_mm: Box  # the box its image covers (box_mm with vertical rays)


@dataclass(frozen=True)
class _PlacedPart:
    material: str
    part: Part
    centre: tuple[float, float]  # scene frame
    cos: float
    sin: float
    box: Box


@dataclass(frozen=True)
class PlacedDevice:
    """A device at ``centre_mm`` = (s, y), turned by ``angle_rad``, with its id on this belt; ``lies_on`` is
    the id of the device it was laid partly on top of (``overlap_probability``), None when it lies on the
    belt alone."""

    device_id: int
    device: Device
    centre_mm: tuple[float, float]
    angle_rad: float
    lies_on: int | None = None

    def to_scene(self, points: FloatArray) -> FloatArray:
        """Device-frame points (n, 2) in the scene frame."""
        c, s = math.cos(self.angle_rad), math.sin(self.angle_rad)
        out: FloatArray = points @ np.array([[c, s], [-s, c]]) + np.asarray(self.centre_mm)
        return out

    def to_device(self, s_mm: FloatArray, y_mm: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Scene-frame coordinates in the device frame."""
        c, s = math.cos(self.angle_rad), math.sin(self.angle_rad)
        ds, dy = s_mm - self.centre_mm[0], y_mm - self.centre_mm[1]
        return c * ds + s * dy, -s * ds + c * dy

    @cached_property
    def placed_parts(self) -> tuple[_PlacedPart, ...]:
        """Each part with its scene-frame pose and bounding box."""
        out = []
        for p in self.device.parts:
            centre = self.to_scene(np.asarray([p.centre_mm]))[0]
            ang = self.angle_rad + p.angle_rad
            pts = self.to_scene(p.boundary_mm())
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            out.append(_PlacedPart(p.material, p, (float(centre[0]), float(centre[1])), math.cos(ang),
                                   math.sin(ang), (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))))
        return tuple(out)

    @cached_property
    def box_mm(self) -> Box:
        """The device's axis-aligned box (s0, y0, s1, y1)."""
        boxes = np.asarray([pp.box for pp in self.placed_parts])
        return (float(boxes[:, 0].min()), float(boxes[:, 1].min()), float(boxes[:, 2].max()),
                float(boxes[:, 3].max()))

    def mask(self, s_mm: FloatArray, y_mm: FloatArray) -> BoolArray:
        """The device mask on the grid of 1-D coordinates ``s_mm`` × ``y_mm`` (ascending): whether each point
        lies in some part (each part evaluated only inside its bounding box)."""
        out = np.zeros((len(s_mm), len(y_mm)), dtype=np.bool_)
        for pp in self.placed_parts:
            r0, r1 = np.searchsorted(s_mm, pp.box[0], "left"), np.searchsorted(s_mm, pp.box[2], "right")
            c0, c1 = np.searchsorted(y_mm, pp.box[1], "left"), np.searchsorted(y_mm, pp.box[3], "right")
            if r0 >= r1 or c0 >= c1:
                continue
            ds = s_mm[r0:r1, None] - pp.centre[0]
            dy = y_mm[None, c0:c1] - pp.centre[1]
            out[r0:r1, c0:c1] |= pp.part.shape.inside(pp.cos * ds + pp.sin * dy, -pp.sin * ds + pp.cos * dy)
        return out

    def image_mask(self, s_mm: FloatArray, y_mm: FloatArray, fan: FanBeam, step_mm: float) -> BoolArray:
        """The device's image through a fan beam on the grid ``s_mm`` × image columns ``y_mm``: whether each
        pixel's ray crosses some part (its shadow)."""
        out = np.zeros((len(s_mm), len(y_mm)), dtype=np.bool_)
        for pp in self.placed_parts:
            box = fan.image_box(pp.box, pp.part.z_mm, pp.part.z_mm + pp.part.thickness_mm)
            r0, r1 = np.searchsorted(s_mm, box[0], "left"), np.searchsorted(s_mm, box[2], "right")
            c0, c1 = np.searchsorted(y_mm, box[1], "left"), np.searchsorted(y_mm, box[3], "right")
            if r0 >= r1 or c0 >= c1:
                continue
            t = part_path_mm(pp.part, pp.centre, pp.cos, pp.sin, 0.0, s_mm[r0:r1, None], y_mm[None, c0:c1], fan,
                             step_mm)
            out[r0:r1, c0:c1] |= t > 0.0
        return out

    def truth(self, fan: FanBeam | None = None) -> DeviceTruth:
        """The device's ground truth; its image boxes as ``fan`` casts them (None: vertical rays)."""
        batteries = []
        for b in self.device.batteries:
            pts = self.to_scene(b.boundary_mm())
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            box = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
            batteries.append(BatteryTruth(b.cls, b.cell, box,
                                          box if fan is None else fan.image_box(box, b.z_mm,
                                                                                b.z_mm + b.height_mm)))
        image_box = self.box_mm
        if fan is not None:
            boxes = np.asarray([fan.image_box(pp.box, pp.part.z_mm, pp.part.z_mm + pp.part.thickness_mm)
                                for pp in self.placed_parts])
            image_box = (float(boxes[:, 0].min()), float(boxes[:, 1].min()), float(boxes[:, 2].max()),
                         float(boxes[:, 3].max()))
        return DeviceTruth(self.device_id, self.device.kind, self.device.contains_battery, self.box_mm,
                           _hull(self.to_scene(self.device.boundary_mm())), self.centre_mm, self.angle_rad,
                           tuple(batteries), image_box)


@dataclass(frozen=True)
class Raster:
    """Path lengths of a band of rows: per touched material a (rows, cols) float32 image (mm), and which
    columns anything touched. Materials not in ``path_mm`` have no path anywhere in the band."""

    first_row: int
    n_rows: int
    n_cols: int
    path_mm: dict[str, Float32Array]
    touched_cols: BoolArray

    def stacked(self, materials: Sequence[str], cols: NDArray[np.intp] | None = None) -> Float32Array:
        """(rows, cols, len(materials)) path lengths for the given materials (zero where untouched),
        restricted to ``cols`` when given."""
        n_c = self.n_cols if cols is None else len(cols)
        out = np.zeros((self.n_rows, n_c, len(materials)), dtype=np.float32)
        for k, m in enumerate(materials):
            img = self.path_mm.get(m)
            if img is not None:
                out[:, :, k] = img if cols is None else img[:, cols]
        return out


def _index_range(lo_mm: float, hi_mm: float, pitch_mm: float, first: int, n: int, pad: int) -> tuple[int, int]:
    """Indices i in [0, n) whose pixel centre ((first + i + ½)·pitch) may lie in [lo, hi], padded."""
    i0 = math.ceil(lo_mm / pitch_mm - 0.5 - first) - pad
    i1 = math.floor(hi_mm / pitch_mm - 0.5 - first) + 1 + pad
    return max(i0, 0), min(i1, n)


def _centres(first: int, i0: int, i1: int, pitch_mm: float, ss: int) -> FloatArray:
    """Sample positions of pixels i0 … i1−1 (ss per pixel, evenly inside it)."""
    k = np.arange(i0 * ss, i1 * ss, dtype=np.float64)
    out: FloatArray = (first + (k + 0.5) / ss) * pitch_mm
    return out


def _part_path(pp: _PlacedPart, s: FloatArray, y: FloatArray) -> FloatArray:
    """Path through a placed part on the grid s (rows, 1) × y (1, cols)."""
    ds, dy = s - pp.centre[0], y - pp.centre[1]
    a = pp.cos * ds + pp.sin * dy
    b = -pp.sin * ds + pp.cos * dy
    part = pp.part
    if isinstance(part.shape, Cylinder):
        return part.fill_fraction * part.shape.chord_mm(a, b)
    out: FloatArray = np.where(part.shape.inside(a, b), part.thickness_mm * part.fill_fraction, 0.0)
    return out


@dataclass(frozen=True)
class Scene:
    """Placed devices on a belt ``belt_width_mm`` wide, sorted by where they begin along the belt."""

    devices: tuple[PlacedDevice, ...]
    belt_width_mm: float
    _starts: FloatArray = field(init=False, repr=False, compare=False)
    _ends: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        ordered = tuple(sorted(self.devices, key=lambda d: (d.box_mm[0], d.device_id)))
        object.__setattr__(self, "devices", ordered)
        object.__setattr__(self, "_starts", np.asarray([d.box_mm[0] for d in ordered], dtype=np.float64))
        object.__setattr__(self, "_ends", np.asarray([d.box_mm[2] for d in ordered], dtype=np.float64))

    @property
    def end_mm(self) -> float:
        """Where the last device ends along the belt (0 for an empty scene)."""
        return float(self._ends.max()) if len(self._ends) else 0.0

    @property
    def materials(self) -> frozenset[str]:
        """Every material in the scene."""
        return frozenset(m for d in self.devices for m in d.device.materials)

    def truth(self, fan: FanBeam | None = None) -> tuple[DeviceTruth, ...]:
        """Ground truth of every device, in scene order; image boxes as ``fan`` casts them (None: vertical
        rays)."""
        return tuple(d.truth(fan) for d in self.devices)

    def devices_between(self, s0_mm: float, s1_mm: float) -> tuple[PlacedDevice, ...]:
        """The devices whose boxes overlap s0 ≤ s ≤ s1."""
        hit = np.flatnonzero((self._starts <= s1_mm) & (self._ends >= s0_mm))
        return tuple(self.devices[i] for i in hit)

    def rasterise(self, first_row: int, n_rows: int, pitch_mm: float, n_cols: int,
                  supersample: int = 1, fan: FanBeam | None = None) -> Raster:
        """Path lengths per material of rows ``first_row`` … ``first_row + n_rows − 1`` at ``pitch_mm``,
        over ``n_cols`` columns: the sum over every part of the path of the ray of each pixel centre (or
        the mean over ``supersample``² points inside the pixel) — vertical rays, or ``fan``'s
        (:func:`cell.sim.xray.geometry.part_path_mm`, its heights ``pitch_mm / supersample`` apart)."""
        ss = max(int(supersample), 1)
        s_lo, s_hi = first_row * pitch_mm, (first_row + n_rows) * pitch_mm
        paths: dict[str, Float32Array] = {}
        touched = np.zeros(n_cols, dtype=np.bool_)
        pad = 1 if ss > 1 else 0
        for dev in self.devices_between(s_lo, s_hi):
            for pp in dev.placed_parts:
                box = pp.box if fan is None else fan.image_box(pp.box, pp.part.z_mm,
                                                              pp.part.z_mm + pp.part.thickness_mm)
                r0, r1 = _index_range(box[0], box[2], pitch_mm, first_row, n_rows, pad)
                c0, c1 = _index_range(box[1], box[3], pitch_mm, 0, n_cols, pad)
                if r0 >= r1 or c0 >= c1:
                    continue
                s = _centres(first_row, r0, r1, pitch_mm, ss)[:, None]
                y = _centres(0, c0, c1, pitch_mm, ss)[None, :]
                if fan is None:
                    t = _part_path(pp, s, y)
                else:
                    t = part_path_mm(pp.part, pp.centre, pp.cos, pp.sin, 0.0, s, y, fan, pitch_mm / ss)
                if ss > 1:
                    t = t.reshape(r1 - r0, ss, c1 - c0, ss).mean(axis=(1, 3))
                img = paths.get(pp.material)
                if img is None:
                    img = paths[pp.material] = np.zeros((n_rows, n_cols), dtype=np.float32)
                img[r0:r1, c0:c1] += t
                touched[c0:c1] = True
        return Raster(first_row, n_rows, n_cols, paths, touched)

    def masks(self, first_row: int, n_rows: int, pitch_mm: float, n_cols: int,
              fan: FanBeam | None = None) -> dict[int, BoolArray]:
        """Exact device masks (union of each device's parts, at pixel centres; with ``fan``, the pixels
        whose ray crosses a part) of the devices in these rows, by device id: (n_rows, n_cols) each."""
        s = _centres(first_row, 0, n_rows, pitch_mm, 1)
        y = _centres(0, 0, n_cols, pitch_mm, 1)
        return {dev.device_id: dev.mask(s, y) if fan is None else dev.image_mask(s, y, fan, pitch_mm)
                for dev in self.devices_between(first_row * pitch_mm, (first_row + n_rows) * pitch_mm)}


# --- placement -------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Layout:
    """How devices are put onto the belt (see the module docstring)."""

    belt_width_mm: float = 800.0
    edge_margin_mm: float = 10.0
    lead_in_mm: float = 100.0
    pitch_mm: tuple[float, float] = (150.0, 450.0)
    min_gap_mm: float = 15.0
    touching_probability: float = 0.0
    overlap_probability: float = 0.0
    overlap_mm: tuple[float, float] = (5.0, 40.0)

    def __post_init__(self) -> None:
        problems = []
        if not self.belt_width_mm > 2 * self.edge_margin_mm >= 0.0:
            problems.append(f"belt {self.belt_width_mm} mm vs edge margins {self.edge_margin_mm} mm")
        if not 0.0 <= self.pitch_mm[0] <= self.pitch_mm[1]:
            problems.append(f"pitch_mm {self.pitch_mm}")
        if self.min_gap_mm < 0.0 or not 0.0 <= self.overlap_mm[0] <= self.overlap_mm[1]:
            problems.append(f"min_gap_mm {self.min_gap_mm}, overlap_mm {self.overlap_mm}")
        p_t, p_o = self.touching_probability, self.overlap_probability
        if not (p_t >= 0.0 and p_o >= 0.0 and p_t + p_o <= 1.0):
            problems.append(f"touching {p_t} + overlap {p_o} probabilities must be ≥ 0 and sum ≤ 1")
        if problems:
            raise ValueError("layout: " + "; ".join(problems))


def _profile(device: Device, angle_rad: float) -> tuple[int, FloatArray, FloatArray]:
    """The turned device's extent along s per placement-grid column, relative to its centre: (offset of the
    first column from the centre's column, min s, max s per column; +inf / −inf where it covers none)."""
    g = _PLACEMENT_GRID_MM
    turned = PlacedDevice(-1, device, (0.0, 0.0), angle_rad)
    pts = turned.to_scene(device.boundary_mm())
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    s_grid = np.arange(math.floor(lo[0] / g) - 1, math.ceil(hi[0] / g) + 2) * g
    c_idx = np.arange(math.floor(lo[1] / g) - 1, math.ceil(hi[1] / g) + 2)
    inside = turned.mask(s_grid, c_idx * g)
    s_min = np.where(inside, s_grid[:, None], np.inf).min(axis=0)
    s_max = np.where(inside, s_grid[:, None], -np.inf).max(axis=0)
    return int(c_idx[0]), s_min, s_max


def _dilate_min(v: FloatArray, k: int) -> FloatArray:
    """Sliding minimum over ±k entries; the result is k longer on both sides (entry j ↔ v[j − k])."""
    n = len(v)
    padded = np.full(n + 2 * k, np.inf)
    padded[k:k + n] = v
    out = padded.copy()
    for off in range(1, k + 1):
        out[off:] = np.minimum(out[off:], padded[:-off])
        out[:-off] = np.minimum(out[:-off], padded[off:])
    return out


def place_devices(devices: Sequence[Device], rng: np.random.Generator, layout: Layout = Layout(),
                  first_id: int = 0) -> Scene:
    """The devices put onto the belt in order (ids ``first_id``, ``first_id + 1``, …) as ``layout`` says.

    Raises ValueError when a device is wider than the belt allows in every orientation tried (10 angles).
    """
    g = _PLACEMENT_GRID_MM
    n_cols = math.ceil(layout.belt_width_mm / g)
    front = np.full(n_cols, -np.inf)  # how far along s devices reach, per column
    gap_cols = math.ceil(layout.min_gap_mm / g)
    placed: list[PlacedDevice] = []
    prev_lead = -math.inf
    prev: tuple[int, int] | None = None  # previous device's centre column and column span
    prev_reach = np.full((2, n_cols), np.nan)  # previous device's min and max s per column (NaN: not there)
    for k, device in enumerate(devices):
        for _ in range(10):
            angle = float(rng.uniform(0.0, 2 * math.pi))
            c_off, s_min, s_max = _profile(device, angle)
            width = len(s_min)
            lo_col = math.ceil(layout.edge_margin_mm / g) - c_off
            hi_col = math.floor((layout.belt_width_mm - layout.edge_margin_mm) / g) - (c_off + width - 1)
            if lo_col <= hi_col:
                break
        else:
            raise ValueError(f"device {k} ({device.kind}) does not fit on a {layout.belt_width_mm} mm belt")
        roll = float(rng.random())
        mode = "separate"
        if prev is not None and roll < layout.touching_probability + layout.overlap_probability:
            mode = "touch" if roll < layout.touching_probability else "overlap"
        if mode == "separate":
            centre_col = int(rng.integers(lo_col, hi_col + 1))
        else:
            assert prev is not None
            span = min(prev[1], width)
            centre_col = int(np.clip(prev[0] + round(float(rng.uniform(-0.4, 0.4)) * span), lo_col, hi_col))
        cols = np.arange(width) + centre_col + c_off
        lead_rel = float(np.min(s_min))
        if mode == "separate":
            dil = _dilate_min(s_min, gap_cols)
            dcols = np.arange(len(dil)) + centre_col + c_off - gap_cols
            ok = (dcols >= 0) & (dcols < n_cols)
            contact = float(np.max(front[dcols[ok]] - dil[ok])) if np.any(ok) else -math.inf
            pitch = float(rng.uniform(*layout.pitch_mm))
            s_c = max(layout.lead_in_mm - lead_rel if not placed else prev_lead + pitch - lead_rel,
                      contact + layout.min_gap_mm)
        elif mode == "touch":  # against the front: it touches what reaches furthest, and overlaps nothing
            s_c = float(np.max(front[cols] - s_min))
        else:  # onto the previous device: touch it, then slide on by less than the two reach in that column
            p_lo, p_hi = prev_reach[0, cols], prev_reach[1, cols]
            shared = np.isfinite(p_hi) & np.isfinite(s_min)
            if not np.any(shared):
                s_c = prev_lead - lead_rel
                mode = "beside"  # no column in common: it lies beside the previous one, on nothing
            else:
                need = np.where(shared, p_hi - s_min, -np.inf)
                c_star = int(np.argmax(need))
                reach = float(p_hi[c_star] - p_lo[c_star] + s_max[c_star] - s_min[c_star])
                depth = min(float(rng.uniform(*layout.overlap_mm)), 0.5 * reach)
                s_c = float(need[c_star]) - max(depth, g)
        s_c = round(s_c / g) * g  # on the grid, so that touching is exact to the grid
        front[cols] = np.maximum(front[cols], s_c + s_max)
        prev_reach[:] = np.nan
        covered = np.isfinite(s_min)
        prev_reach[0, cols[covered]] = s_c + s_min[covered]
        prev_reach[1, cols[covered]] = s_c + s_max[covered]
        placed.append(PlacedDevice(first_id + k, device, (s_c, centre_col * g), angle,
                                   lies_on=placed[-1].device_id if mode == "overlap" else None))
        prev_lead = s_c + lead_rel
        prev = (centre_col, width)
    return Scene(tuple(placed), layout.belt_width_mm)


def random_scene(seed: int, n_devices: int, layout: Layout = Layout(), battery_fraction: float = 0.7,
                 kinds: Sequence[str] | None = None, first_id: int = 0, variety: Variety | None = None) -> Scene:
    """``n_devices`` random devices (about ``battery_fraction`` of them holding batteries) placed by
    ``layout``, as hard as ``variety`` makes them (:class:`~cell.sim.xray.devices.Variety`; None is
    ``Variety()``, everything off: today's belts). Device ``i`` depends only on (seed, i); its place depends on the
    devices before it."""
    variety = variety or Variety()
    devices = []
    for i in range(n_devices):
        rng = np.random.default_rng([seed, 0, i])
        devices.append(variety.device(random_kind(rng, battery_fraction, kinds), rng, seed, i, kinds))
    return place_devices(devices, np.random.default_rng([seed, 1]), layout, first_id)


def device_scene(placements: Sequence[tuple[Device, tuple[float, float], float]],
                 belt_width_mm: float = 800.0, first_id: int = 0) -> Scene:
    """A scene of the given devices at the given (centre (s, y), angle): for tests and figures."""
    return Scene(tuple(PlacedDevice(first_id + i, d, (float(c[0]), float(c[1])), float(a))
                       for i, (d, c, a) in enumerate(placements)), belt_width_mm)

