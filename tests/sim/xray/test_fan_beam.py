"""The fan beam's oblique rays against geometry worked by hand and a ray march (decision 0022)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from cell.config import CellConfig
from cell.config.loader import check_mapping
from cell.io.links.scanner import FanBeam
from cell.sim.xray import devices as dv
from cell.sim.xray.scene import device_scene
from cell.sim.xray.stream import make_stream

FAN = FanBeam(source_height_mm=950.0, centre_mm=400.0)
PITCH = 0.1
COLS = 8000


def _one_part(part: dv.Part, centre: tuple[float, float], angle: float = 0.0) -> tuple[np.ndarray, float]:
    """The path of every column of the row through ``centre``'s s (pitch 0.1 mm), and that row's s."""
    scene = device_scene([(dv.Device("bracket", (part,), ()), centre, angle)])
    row = int(centre[0] / PITCH)
    raster = scene.rasterise(row, 1, PITCH, COLS, fan=FAN)
    path = raster.path_mm.get(part.material)
    assert path is not None
    return path[0].astype(np.float64), (row + 0.5) * PITCH


def _columns() -> np.ndarray:
    return (np.arange(COLS) + 0.5) * PITCH


def test_image_and_ray_are_inverse_and_magnify_about_the_central_ray() -> None:
    y, z = 700.0, 100.0
    img = FAN.image_y(y, z)
    assert img == pytest.approx(400.0 + 300.0 * 950.0 / 850.0)   # similar triangles from the focal spot
    assert FAN.ray_y(img, z) == pytest.approx(y)
    assert FAN.image_y(400.0, 50.0) == 400.0                       # the central ray does not move
    assert FAN.image_y(123.0, 0.0) == 123.0                         # the belt plane is the calibrated one
    assert FAN.magnification(475.0) == pytest.approx(2.0)
    with pytest.raises(ValueError):
        FAN.magnification(950.0)
    with pytest.raises(ValueError):
        FanBeam(0.0, 400.0)


def test_a_thin_plate_high_above_the_belt_is_magnified_shifted_and_crossed_obliquely() -> None:
    plate = dv.Part("plate", "steel", dv.Rect(10.0, 10.0), 0.5, z_mm=100.0)  # 10 × 10 mm, 100 mm up
    path, _ = _one_part(plate, (50.0, 700.0))
    y = _columns()
    hit = y[path > 0]
    # The shadow's edges: the near edge's bottom corner and the far edge's top corner, by similar triangles.
    near, far = FAN.image_y(695.0, 100.0), FAN.image_y(705.0, 100.5)
    # (within a pixel, plus the midpoint rule's half of the 0.18 mm the ray moves inside the plate)
    assert hit.min() == pytest.approx(near, abs=2 * PITCH) and hit.max() == pytest.approx(far, abs=2 * PITCH)
    assert far - near == pytest.approx(10.0 * 950.0 / 849.5 + (FAN.image_y(695.0, 100.5) - near), abs=1e-9)
    # Where the ray crosses the whole plate its path is the thickness over cos θ, tan θ = (y' − c) / H.
    inner = (y > FAN.image_y(695.0, 100.5) + PITCH) & (y < FAN.image_y(705.0, 100.0) - PITCH)
    sec = np.sqrt(1.0 + ((y[inner] - 400.0) / 950.0) ** 2)
    np.testing.assert_allclose(path[inner], 0.5 * sec, rtol=1e-6)
    assert path[inner].min() > 0.5 * 1.05  # 5 % longer than the vertical path, 335 mm off the central ray


def test_a_tall_wall_off_centre_casts_a_band_whose_paths_follow_the_ray_through_it() -> None:
    """A wall 2 mm thick and 20 mm tall, 300 mm off the central ray: each ray crosses it between the
    heights where it enters its near face and leaves its far face (or the top, or the belt)."""
    wall = dv.Part("wall", "aluminium", dv.Rect(50.0, 2.0), 20.0)
    path, _ = _one_part(wall, (50.0, 701.0))
    y = _columns()

    def exact(yp: np.ndarray) -> np.ndarray:
        k = (yp - 400.0) / 950.0                    # the ray moves k mm towards the centre per mm of height
        z_in = np.clip((yp - 702.0) / k, 0.0, 20.0)  # where it is at y = 702, the far face
        z_out = np.clip((yp - 700.0) / k, 0.0, 20.0)
        return (z_out - z_in) * np.sqrt(1.0 + k * k)

    want = exact(y)
    n = 64  # the heights the midpoint rule takes here (the cap)
    step = 20.0 / n * math.sqrt(1.0 + (310.0 / 950.0) ** 2)
    assert np.max(np.abs(path - want)) <= step + 1e-6
    # Integrated across the band the midpoint rule is much closer: the wall's cross-section, seen obliquely.
    assert path.sum() * PITCH == pytest.approx(want.sum() * PITCH, rel=0.01)
    assert y[path > 0].max() == pytest.approx(FAN.image_y(702.0, 20.0), abs=2 * PITCH)  # grid + a height step
    assert y[path > 0].min() == pytest.approx(700.0, abs=PITCH)
    j = int(want.argmax())                                 # through both faces: w / sin θ = w · sec θ / tan θ
    k = (y[j] - 400.0) / 950.0
    assert path[j] == pytest.approx(2.0 * math.sqrt(1.0 + k * k) / k, rel=0.05)


@pytest.mark.parametrize("angle_deg", [0.0, 30.0, 90.0])
def test_the_chord_through_a_lying_cell_equals_a_ray_march_through_it(angle_deg: float) -> None:
    """An 18650's can (a shell 0.25 mm thick, R 9 mm, 65 mm long) lying 250 mm off the central ray,
    its axis turned in the belt plane: the exact intersection against 20 000 steps along each ray."""
    r_out, r_in, length = 9.0, 8.75, 65.0
    angle = math.radians(angle_deg)
    can = dv.Part("can", "steel", dv.Cylinder(length, r_out, r_in), 2 * r_out)
    centre = (100.0, 650.0)
    path, s_row = _one_part(can, centre, angle)
    y = _columns()
    cols = np.flatnonzero(path > 0)
    assert len(cols) > 50
    pick = cols[np.linspace(0, len(cols) - 1, 25).astype(int)]
    z = (np.arange(20000) + 0.5) * (2 * r_out / 20000)
    for j in pick:
        yz = FAN.ray_y(y[j], z)                               # the ray's y at each height
        ds, dy = s_row - centre[0], yz - centre[1]
        a = math.cos(angle) * ds + math.sin(angle) * dy       # along the axis
        b = -math.sin(angle) * ds + math.cos(angle) * dy      # across it, in the belt plane
        rho = np.hypot(b, z - r_out)
        inside = (np.abs(a) <= length / 2) & (rho <= r_out) & (rho >= r_in)
        marched = inside.sum() * (2 * r_out / 20000) * FAN.secant(y[j])
        assert path[j] == pytest.approx(marched, abs=0.01), j


def test_a_source_far_away_gives_the_vertical_rays() -> None:
    far = FanBeam(1e9, 400.0)
    dev = dv.generate_device("laptop_pack", np.random.default_rng(3))
    scene = device_scene([(dev, (150.0, 300.0), 0.4)])
    vertical = scene.rasterise(200, 300, 0.4, 2000)
    fan = scene.rasterise(200, 300, 0.4, 2000, fan=far)
    assert set(vertical.path_mm) == set(fan.path_mm)
    for m, img in vertical.path_mm.items():
        np.testing.assert_allclose(fan.path_mm[m], img, atol=1e-3)  # a chord at grazing incidence


def test_labels_and_masks_are_the_shadows_the_fan_beam_casts() -> None:
    dev = dv.generate_device("power_bank_18650", np.random.default_rng(11))
    scene = device_scene([(dev, (150.0, 720.0), 0.0)])
    rows, pitch, cols = 500, 0.4, 2000
    raster = scene.rasterise(0, rows, pitch, cols, fan=FAN)
    shadow = sum(img for img in raster.path_mm.values()) > 0
    mask = scene.masks(0, rows, pitch, cols, fan=FAN)[0]
    assert (mask == shadow).mean() > 0.999                   # the same rays; a sliver of wall may differ
    (truth,) = scene.truth(FAN)
    yc = (np.flatnonzero(shadow.any(axis=0)) + 0.5) * pitch
    assert truth.image_box_mm[1] <= yc.min() + pitch and yc.max() - pitch <= truth.image_box_mm[3]
    assert truth.image_box_mm[3] > truth.box_mm[3] + 5.0      # a 20 mm box 320 mm off centre: 7 mm further out
    cans = [pp for pp in scene.devices[0].placed_parts if pp.part.name == "can"]
    for bat in truth.batteries:
        y0, y1 = bat.image_box_mm[1], bat.image_box_mm[3]
        covered = [pp for pp in cans if bat.box_mm[1] - 0.5 <= pp.centre[1] <= bat.box_mm[3] + 0.5]
        assert covered
        for pp in covered:
            one = device_scene([(dv.Device("bracket", (pp.part,), ()), (150.0, 720.0), 0.0)])
            r = one.rasterise(0, rows, pitch, cols, fan=FAN).path_mm["steel"] > 0
            yc = (np.flatnonzero(r.any(axis=0)) + 0.5) * pitch
            assert y0 - pitch <= yc.min() and yc.max() <= y1 + pitch
        assert y1 - y0 > (bat.box_mm[3] - bat.box_mm[1]) * 1.005


def test_the_configuration_switches_the_fan_beam_and_refuses_a_source_under_the_detector() -> None:
    cfg = CellConfig()
    assert FanBeam.from_config(cfg.detector) is None
    on = replace(cfg, detector=replace(cfg.detector, fan_beam=True))
    assert FanBeam.from_config(on.detector) == FanBeam(950.0, 400.0)
    scene = device_scene([(dv.generate_device("toy", np.random.default_rng(2)), (100.0, 700.0), 0.0)])
    assert make_stream(scene, on, 1).fan == FanBeam(950.0, 400.0)
    assert make_stream(scene, cfg, 1).fan is None
    _, problems = check_mapping({"detector": {"fan_beam": True, "source_height_mm": 1200.0}})
    assert [p.path for p in problems] == ["detector.source_height_mm"]
