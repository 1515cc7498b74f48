"""The calibration step wedge as a part of the twin's belt (:mod:`cell.io.links.wedge`): every strip a stack
of its step's plastic, aluminium and steel (in that order from the belt up), in a plastic frame — what
``cell record --scene wedge`` scans so that ``cell calibrate wedge`` reads it as it would a plant's."""

from __future__ import annotations

from collections.abc import Mapping

from cell.io.links.wedge import WEDGE_LAYOUT, WEDGE_STEPS, Plate, Steps, WedgeLayout
from cell.sim.xray.materials import LIBRARY, Material, mixture_formula
from cell.sim.xray.parts import Device, Part, Rect
from cell.sim.xray.scene import Scene, device_scene

WEDGE_KIND = "calibration_wedge"


def wedge_device(layout: WedgeLayout = WEDGE_LAYOUT, steps: Steps = WEDGE_STEPS) -> Device:
    """The plate in its own frame (x along its length: the layout's u; y: v), battery-free; ``steps``: the
    thicknesses it was built with (a plate's certificate), nominal by default."""
    strip = Rect(layout.step_mm, layout.inside_mm)
    parts = [Part("frame", layout.frame_material, Rect(layout.length_mm, layout.width_mm, wall_mm=layout.frame_mm),
                  layout.frame_thickness_mm)]
    for k, step in enumerate(steps):
        centre, z = (layout.step_centre_mm(k), 0.0), 0.0
        for material, mm in step:
            if mm > 0:
                parts.append(Part(f"step{k}_{material}", material, strip, mm, centre, z_mm=z))
                z += mm
    return Device(WEDGE_KIND, tuple(parts), ())


def wedge_scene(belt_width_mm: float, y_mm: float, *, lead_mm: float = 200.0, angle_rad: float = 0.0,
                layout: WedgeLayout = WEDGE_LAYOUT, steps: Steps = WEDGE_STEPS) -> Scene:
    """A belt with the wedge alone on it: its centre ``lead_mm`` of open belt plus half its length from the
    scan's first line, ``y_mm`` across, its length turned ``angle_rad`` from the belt's direction; the plate
    built with ``steps`` (:func:`wedge_device`)."""
    plate = wedge_device(layout, steps)
    return device_scene([(plate, (lead_mm + layout.length_mm / 2, y_mm), angle_rad)], belt_width_mm)


def plate_library(plate: Plate) -> Mapping[str, Material]:
    """The twin's material library with the materials of ``plate``'s certificate in place of its nominal
    ones (under the same names, so the plate's parts, frame included, are made of them); the library itself
    for a plate that certifies none. ValueError for a formula xraydb cannot read (said which material)."""
    if not plate.materials:
        return LIBRARY
    out = dict(LIBRARY)
    for m in plate.materials:
        try:
            out[m.name] = Material(m.name, mixture_formula(dict(m.mass_percent)), m.density_g_cm3)
        except ValueError as exc:
            raise ValueError(f"material {m.name}: {exc}") from exc
    return out
