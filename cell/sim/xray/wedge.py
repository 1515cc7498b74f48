"""The calibration step wedge as a part of the twin's belt (:mod:`cell.io.links.wedge`): every strip a stack
of its step's plastic, aluminium and steel (in that order from the belt up), in a plastic frame — what
``cell record --scene wedge`` scans so that ``cell calibrate wedge`` reads it as it would a plant's."""

from __future__ import annotations

from cell.io.links.wedge import WEDGE_LAYOUT, WEDGE_STEPS, Steps, WedgeLayout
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
