"""The calibration step wedge: the one part that the X-ray twin renders and a plant's scanner scans, so that
``cell calibrate wedge`` can map the scanner's attenuations onto the reference scanner's (decision 0038,
:mod:`cell.vision_worker.material`).

The wedge is a crossed step wedge of three basis materials (:data:`WEDGE_STEPS`: plastic, aluminium, steel;
every combination of 4 × 5 × 5 thicknesses, open belt among them) laid out as a plate of strips
(:class:`WedgeLayout`): step ``k`` is the ``k``-th strip along the plate's length, ``step_mm`` long and
as wide as the plate's inside, its stack of the three materials (plastic at the bottom, steel on top), the
strips held in a plastic frame. The plate lies lengthwise along the belt and spans most of it, so that
every pixel but the outermost sees every step (the reading is the whole detector's, not a few columns',
whose spectral responses differ), and a fan beam's oblique rays, which run across the belt, stay inside
the strip they entered.

Plate frame: ``u`` along the plate's length, ``v`` across, in mm from its centre; step ``k``'s strip is
centred at ``u = (k + ½)·step − steps·step/2``, ``v = 0``.

The plate is as wide as the belt less :data:`BELT_MARGIN_MM` on each side (:func:`wedge_layout`): 760 mm
for the 800 mm belt (:data:`WEDGE_LAYOUT`, the plate the reference reading was taken on). Its steps and
their length along the belt are the same for every belt, so a narrower or wider plate reads the same
transmission per step, over fewer or more pixels.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass
from pathlib import Path

Steps = tuple[tuple[tuple[str, float], ...], ...]

WEDGE_STEPS: Steps = tuple(
    (("abs_pc", a), ("aluminium", b), ("steel", c))
    for a, b, c in itertools.product((0.0, 10.0, 30.0, 60.0), (0.0, 2.0, 5.0, 10.0, 20.0), (0.0, 0.5, 1.0, 2.0, 4.0)))
"""The steps: (material, thickness in mm) of plastic (ABS/PC), aluminium and steel, every combination of
4 × 5 × 5 (100 steps, open belt the first). Material names are the twin's (:mod:`cell.sim.xray.materials`):
ABS/PC, aluminium 1050, mild steel."""


@dataclass(frozen=True)
class WedgeLayout:
    """The plate: one strip ``step_mm`` long per step, ``width_mm`` wide overall, in a frame ``frame_mm`` wide
    of ``frame_material`` ``frame_thickness_mm`` thick. ValueError for sizes that are not positive or a frame
    that leaves no inside."""

    step_mm: float = 10.0
    width_mm: float = 760.0
    frame_mm: float = 10.0
    frame_material: str = "abs_pc"
    frame_thickness_mm: float = 5.0

    def __post_init__(self) -> None:
        if not (self.step_mm > 0 and self.frame_mm > 0 and self.frame_thickness_mm > 0
                and self.width_mm > 2 * self.frame_mm):
            raise ValueError(f"a wedge of {self.step_mm} mm steps, {self.width_mm} mm wide in a {self.frame_mm} mm "
                             f"frame {self.frame_thickness_mm} mm thick")

    @property
    def length_mm(self) -> float:
        """The plate's outer length (along the belt), frame included."""
        return len(WEDGE_STEPS) * self.step_mm + 2 * self.frame_mm

    @property
    def inside_mm(self) -> float:
        """The strips' width, inside the frame."""
        return self.width_mm - 2 * self.frame_mm

    def step_centre_mm(self, step: int) -> float:
        """u of step ``step``'s strip centre in the plate frame (module docstring)."""
        return (step + 0.5) * self.step_mm - len(WEDGE_STEPS) * self.step_mm / 2


BELT_MARGIN_MM = 20.0  # open belt beside the plate on each side: it is laid on by hand, and a pixel or two at
# the detector's edge may be bad
MIN_BELT_MM = 200.0  # the narrowest belt a plate is specified for: 160 mm wide, 140 mm of strips


def wedge_layout(belt_width_mm: float) -> WedgeLayout:
    """The plate for a belt ``belt_width_mm`` wide (module docstring); ValueError for a belt narrower than
    :data:`MIN_BELT_MM`."""
    if not belt_width_mm >= MIN_BELT_MM:
        raise ValueError(f"a step wedge is specified for belts of {MIN_BELT_MM:.0f} mm or more, not "
                         f"{belt_width_mm} mm")
    return WedgeLayout(width_mm=belt_width_mm - 2 * BELT_MARGIN_MM)


WEDGE_LAYOUT = wedge_layout(800.0)
"""The wedge for the 800 mm belt, on which the reference reading was taken: a plate of 1020 × 760 mm, 84 mm
at its thickest step."""


MAX_PLATE_DEVIATION = 0.25  # a plate's measured thickness may be this far from the nominal one (relative)


def plate_steps(steps: object) -> Steps:
    """A plate's measured steps (a certificate's: per step, the (material, mm) of :data:`WEDGE_STEPS`, in its
    order, each thickness as measured on the plate built) as :data:`Steps`; ValueError for steps of another
    wedge: other materials or order, a step that should be open holding something, or a thickness more than
    :data:`MAX_PLATE_DEVIATION` off the nominal one."""
    try:
        got = tuple(tuple((str(m), float(mm)) for m, mm in step) for step in steps)  # type: ignore[attr-defined]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"a plate's steps are {len(WEDGE_STEPS)} lists of [material, mm] pairs: {exc}") from exc
    if len(got) != len(WEDGE_STEPS):
        raise ValueError(f"a plate has {len(WEDGE_STEPS)} steps, not {len(got)}")
    for k, (step, nominal) in enumerate(zip(got, WEDGE_STEPS, strict=True)):
        if [m for m, _ in step] != [m for m, _ in nominal]:
            raise ValueError(f"step {k}: materials {[m for m, _ in step]}, not the wedge's {[m for m, _ in nominal]}")
        for (m, mm), (_, want) in zip(step, nominal, strict=True):
            if (want == 0.0 and mm != 0.0) or (want > 0.0 and not abs(mm / want - 1.0) <= MAX_PLATE_DEVIATION):
                raise ValueError(f"step {k}: {mm} mm of {m} where the wedge has {want} mm (at most "
                                 f"{MAX_PLATE_DEVIATION:.0%} off)")
    return got


WEDGE_MATERIALS: tuple[str, ...] = tuple(m for m, _ in WEDGE_STEPS[0])
"""The wedge's three materials in stacking order (plastic, aluminium, steel): the names a certificate's
compositions are given under."""
MASS_PERCENT_SLACK = 2.0  # a certificate's mass percentages may sum to 100 ± this (rounding, unlisted traces)


@dataclass(frozen=True)
class PlateMaterial:
    """One of the plate's materials as its certificate gives it: ``name``, which of :data:`WEDGE_MATERIALS`
    it is; ``mass_percent``, (formula, mass %) pairs of elements or compounds (formulas as xraydb reads
    them: "Al", "Mg", "C16H14O3"), as a mill certificate reports an alloy or a sheet's supplier a polymer;
    ``density_g_cm3``, its bulk density as measured or specified."""

    name: str
    mass_percent: tuple[tuple[str, float], ...]
    density_g_cm3: float


@dataclass(frozen=True)
class Plate:
    """A step wedge as built: its serial (None for the nominal plate), its measured ``steps`` and the
    compositions of those of its materials that its certificate gives (each other material is the twin's
    nominal one: ABS/PC, aluminium, mild steel)."""

    serial: str | None
    steps: Steps = WEDGE_STEPS
    materials: tuple[PlateMaterial, ...] = ()


NOMINAL_PLATE = Plate(None)
"""The plate the shipped reference reading was taken on: nominal thicknesses, the twin's own materials."""


def plate_materials(doc: object) -> tuple[PlateMaterial, ...]:
    """A certificate's ``materials`` (``{name: {"mass_percent": {formula: %}, "density_g_cm3": ρ}}``, each
    name one of :data:`WEDGE_MATERIALS`) in :data:`WEDGE_MATERIALS` order; ValueError (saying which and why)
    for another material, an empty or negative composition, percentages that do not sum to 100 within
    :data:`MASS_PERCENT_SLACK`, or a density that is not positive. Whether each formula is one is the
    physics' to say (:func:`cell.sim.xray.wedge.plate_library`)."""
    if not isinstance(doc, dict):
        raise ValueError("a certificate's materials are an object of {name: {mass_percent, density_g_cm3}}")
    unknown = sorted(set(doc) - set(WEDGE_MATERIALS))
    if unknown:
        raise ValueError(f"materials {unknown}: the wedge is made of {list(WEDGE_MATERIALS)} only")
    out = []
    for name in (m for m in WEDGE_MATERIALS if m in doc):
        entry = doc[name]
        try:
            parts = tuple((str(f), float(w)) for f, w in dict(entry["mass_percent"]).items())
            density = float(entry["density_g_cm3"])
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ValueError(f"material {name}: mass_percent {{formula: %}} and density_g_cm3 are needed: "
                             f"{exc}") from exc
        total = sum(w for _, w in parts)
        if not parts or any(not w > 0.0 for _, w in parts) or not abs(total - 100.0) <= MASS_PERCENT_SLACK:
            raise ValueError(f"material {name}: mass percentages {dict(parts)} must be positive and sum to "
                             f"100 ± {MASS_PERCENT_SLACK:g} (they sum to {total:g})")
        if not 0.0 < density < 30.0:
            raise ValueError(f"material {name}: density {density} g/cm³")
        out.append(PlateMaterial(name, parts, density))
    return tuple(out)


def load_plate(path: str | Path) -> Plate:
    """A plate's certificate (JSON: ``plate``, its serial; ``steps``, as :func:`plate_steps` takes them;
    optionally ``materials``, as :func:`plate_materials` takes them) as a :class:`Plate`. ValueError for a
    file that is not one (said why)."""
    try:
        doc = json.loads(Path(path).read_text())
        return Plate(str(doc["plate"]), plate_steps(doc["steps"]), plate_materials(doc.get("materials", {})))
    except (OSError, KeyError, TypeError, AttributeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path} is not a wedge plate's certificate (plate, steps): {exc}") from exc
