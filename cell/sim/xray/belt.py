"""Dirt and scratches on the twin's belt: marks that ride with it and come round once per loop.

A belt that has carried e-waste for a while is not the clean 2 mm of PVC of :data:`physics.DEFAULT_BELT`:
mineral dust and grime stick to it, metal fragments (swarf from shredded devices) press into it, pieces of
tape and labels stay on it, and stationary objects scrape grooves into it, mostly along the travel. None of
it is in the detector's flat field except what happened to lie in the beam while the flat was taken, so a
mark shows in the images as a faint blob, a bright line (a groove: less belt), or — inside the flat —
a streak down the whole image.

:class:`BeltWear` holds the marks of one loop of belt (``loop_mm`` of travel; the twin takes a loop of twice
the belt's length from the scan line to its end) in belt coordinates (u, y): u along the belt in
[0, loop), y across from pixel 0. Line ``i`` of a stream images the belt at s = i·pitch, u = s mod loop.
Marks lie in the belt plane, where the scanner is calibrated, so a fan beam images them in place
(:mod:`cell.io.links.scanner`) and they are rasterised with vertical rays. Dirt adds path in its material;
a groove adds a *negative* path in the belt's own material, down to at most the belt's thickness
(:func:`cell.sim.xray.physics.expected_counts` allows that one negative). Marks belong to no device: masks
and labels do not see them.

:meth:`BeltWear.draw` makes a worn belt from a generator: ``dirt_per_m2`` marks per square metre of belt —
60 % mineral dust (soda-lime glass standing in for silicate dust, discs 0.5–5 mm, 0.02–0.2 mm thick), 25 %
metal fragments (steel, aluminium or copper flakes 0.3–3 × 0.2–1.5 mm, 0.05–0.5 mm thick), 15 % tape or
label residue (ABS/PC standing in for the film and its glue, 10–50 × 5–25 mm, 0.05–0.15 mm) — and
``scratches_per_m2`` grooves (0.2–1.5 mm wide, 20–400 mm long, 0.05–0.5 mm deep; 80 % within 10° of the
travel, the rest at any angle). The shares and sizes are typical of a worn belt, not measured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cell.sim.xray.parts import Circle, Device, Part, Rect
from cell.sim.xray.scene import PlacedDevice, Raster, Scene, device_scene

Float32Array = NDArray[np.float32]

GROOVE_MATERIAL = "belt_pvc"
"""The belt's own material: what a groove removes."""


@dataclass(frozen=True)
class Groove:
    """A scratch: a straight groove ``width_mm`` wide, ``length_mm`` long, ``depth_mm`` deep, centred at
    (u, y) on the loop, its length turned ``angle_rad`` from the travel towards +y."""

    centre_mm: tuple[float, float]
    length_mm: float
    width_mm: float
    depth_mm: float
    angle_rad: float


@dataclass(frozen=True)
class BeltWear:
    """The marks of one loop of belt (see the module docstring). Raises ValueError for a loop that is
    not positive or a groove deeper than ``belt_thickness_mm``."""

    loop_mm: float
    belt_width_mm: float
    dirt: tuple[tuple[Part, tuple[float, float], float], ...]  # (part, centre (u, y), angle)
    grooves: tuple[Groove, ...]
    belt_thickness_mm: float = 2.0

    def __post_init__(self) -> None:
        if (not self.loop_mm > 0.0 or any(g.depth_mm > self.belt_thickness_mm for g in self.grooves)
                or any(p.material == GROOVE_MATERIAL for p, _, _ in self.dirt)):
            raise ValueError(f"belt wear: loop {self.loop_mm} mm, grooves deeper than the belt "
                             f"({self.belt_thickness_mm} mm), or dirt of the belt's own material")
        marks = [(Device("dirt", (p,), ()), c, a) for p, c, a in self.dirt]
        marks += [(Device("groove", (Part("groove", GROOVE_MATERIAL, Rect(g.length_mm, g.width_mm), g.depth_mm),),
                          ()), g.centre_mm, g.angle_rad) for g in self.grooves]
        object.__setattr__(self, "_loop", device_scene(marks, self.belt_width_mm))

    @staticmethod
    def draw(rng: np.random.Generator, belt_width_mm: float, loop_mm: float, dirt_per_m2: float,
             scratches_per_m2: float, belt_thickness_mm: float = 2.0) -> BeltWear:
        """A worn belt: Poisson numbers of marks at these densities, placed uniformly (module docstring)."""
        area_m2 = belt_width_mm * loop_mm * 1e-6
        dirt = []
        for _ in range(int(rng.poisson(dirt_per_m2 * area_m2))):
            at = (float(rng.uniform(0.0, loop_mm)), float(rng.uniform(0.0, belt_width_mm)))
            angle = float(rng.uniform(0.0, math.pi))
            kind = rng.random()
            if kind < 0.60:
                part = Part("dust", "cover_glass", Circle(float(rng.uniform(0.5, 5.0))), float(rng.uniform(0.02, 0.2)))
            elif kind < 0.85:
                metal = str(rng.choice(["steel", "aluminium", "copper"]))
                part = Part("fragment", metal, Rect(float(rng.uniform(0.3, 3.0)), float(rng.uniform(0.2, 1.5))),
                            float(rng.uniform(0.05, 0.5)))
            else:
                part = Part("tape", "abs_pc", Rect(float(rng.uniform(10.0, 50.0)), float(rng.uniform(5.0, 25.0))),
                            float(rng.uniform(0.05, 0.15)))
            dirt.append((part, at, angle))
        grooves = []
        for _ in range(int(rng.poisson(scratches_per_m2 * area_m2))):
            along = rng.random() < 0.8
            angle = float(rng.uniform(-math.radians(10), math.radians(10))) if along else float(
                rng.uniform(0.0, math.pi))
            grooves.append(Groove((float(rng.uniform(0.0, loop_mm)), float(rng.uniform(0.0, belt_width_mm))),
                                  float(rng.uniform(20.0, 400.0)), float(rng.uniform(0.2, 1.5)),
                                  float(min(rng.uniform(0.05, 0.5), belt_thickness_mm)), angle))
        return BeltWear(loop_mm, belt_width_mm, tuple(dirt), tuple(grooves), belt_thickness_mm)

    def rasterise(self, first_row: int, n_rows: int, pitch_mm: float, n_cols: int,
                  supersample: int = 1) -> Raster:
        """Path lengths of the marks in these rows (as :meth:`cell.sim.xray.scene.Scene.rasterise`; a
        groove's path negative, in :data:`GROOVE_MATERIAL`), the loop repeated along the belt."""
        paths: dict[str, Float32Array] = {}
        touched = np.zeros(n_cols, dtype=np.bool_)
        s_lo, s_hi = first_row * pitch_mm, (first_row + n_rows) * pitch_mm
        loop = self._loop  # type: ignore[attr-defined]
        for k in range(math.floor(s_lo / self.loop_mm) - 1, math.floor(s_hi / self.loop_mm) + 1):
            # this repetition of the loop, shifted by k loops: rasterise the loop at rows moved back by k·loop
            offset = k * self.loop_mm
            shifted = [PlacedDevice(d.device_id, d.device, (d.centre_mm[0] + offset, d.centre_mm[1]), d.angle_rad)
                       for d in loop.devices_between(s_lo - offset, s_hi - offset)]
            if not shifted:
                continue
            r = Scene(tuple(shifted), self.belt_width_mm).rasterise(first_row, n_rows, pitch_mm, n_cols, supersample)
            for m, img in r.path_mm.items():  # only grooves are of the belt's material: they remove it
                acc = paths.setdefault(m, np.zeros((n_rows, n_cols), dtype=np.float32))
                acc += -img if m == GROOVE_MATERIAL else img
            touched |= r.touched_cols
        if GROOVE_MATERIAL in paths:  # crossing grooves remove at most the whole belt
            np.maximum(paths[GROOVE_MATERIAL], np.float32(-self.belt_thickness_mm), out=paths[GROOVE_MATERIAL])
        return Raster(first_row, n_rows, n_cols, paths, touched)


def merged(a: Raster, b: Raster) -> Raster:
    """Two rasters of the same rows added: the paths of both, the columns either touched."""
    paths = {m: img.copy() for m, img in a.path_mm.items()}
    for m, img in b.path_mm.items():
        if m in paths:
            paths[m] += img
        else:
            paths[m] = img
    return Raster(a.first_row, a.n_rows, a.n_cols, paths, a.touched_cols | b.touched_cols)
