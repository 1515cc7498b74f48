"""The device generator and the belt scene: reproducible, labelled as built, placed as asked."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import ndimage  # type: ignore[import-untyped]

from cell.sim.xray import devices as dv
from cell.sim.xray import scene as sc

CELL_MATERIAL = {"pouch": "li_ion_pouch", "18650": "jelly_roll_18650", "21700": "jelly_roll_18650",
                 "AA": "alkaline_cathode", "AAA": "alkaline_cathode", "prismatic": "jelly_roll_18650",
                 "CR2032": "mno2_cathode", "CR2025": "mno2_cathode", "CR2016": "mno2_cathode",
                 "SR626": "silver_oxide_cathode"}


@pytest.mark.parametrize("kind", dv.KINDS)
def test_generator_is_reproducible_from_its_seed(kind: str) -> None:
    a = dv.generate_device(kind, np.random.default_rng(42))
    assert a == dv.generate_device(kind, np.random.default_rng(42))
    assert a != dv.generate_device(kind, np.random.default_rng(43))


def test_random_scene_is_reproducible_from_its_seed() -> None:
    layout = sc.Layout(touching_probability=0.3, overlap_probability=0.2)
    one, two = sc.random_scene(7, 12, layout), sc.random_scene(7, 12, layout)
    assert [d.device for d in one.devices] == [d.device for d in two.devices]
    assert [(t.box_mm, t.kind, t.batteries) for t in one.truth()] == [(t.box_mm, t.kind, t.batteries)
                                                                     for t in two.truth()]
    assert [d.device for d in sc.random_scene(8, 12, layout).devices] != [d.device for d in one.devices]


@pytest.mark.parametrize("kind", dv.KINDS)
def test_each_kind_holds_the_batteries_its_label_says(kind: str) -> None:
    cls, fewest, most = dv.BATTERY_LABELS[kind]
    for seed in range(12):
        device = dv.generate_device(kind, np.random.default_rng(seed))
        assert device.kind == kind
        assert fewest <= len(device.batteries) <= most
        assert device.contains_battery == (most > 0)
        assert all(b.cls == cls == dv.CELL_CLASS[b.cell] for b in device.batteries)
        for b in device.batteries:
            # the footprint lies in the device's mask, and the cell's active material is under its centre
            pts = b.boundary_mm()
            inner = b.centre_mm + 0.95 * (pts - np.asarray(b.centre_mm))
            assert np.all(device.inside(inner[:, 0], inner[:, 1]))
            path = device.path_mm(np.array([b.centre_mm[0]]), np.array([b.centre_mm[1]]))
            assert path[CELL_MATERIAL[b.cell]][0] > 0.0


def test_battery_free_kinds_have_no_battery_material() -> None:
    cells = {"li_ion_pouch", "jelly_roll_18650", "mno2_cathode", "silver_oxide_cathode", "lithium", "alkaline_anode",
             "alkaline_cathode"}
    for kind in dv.BATTERY_FREE_KINDS:
        for seed in range(5):
            assert not dv.generate_device(kind, np.random.default_rng(seed)).materials & cells


def test_each_placed_phone_has_exactly_one_pouch_box_inside_its_device_mask() -> None:
    pitch = 0.4
    scene = sc.random_scene(3, 8, sc.Layout(belt_width_mm=400.0), kinds=["phone"])
    for placed, truth in zip(scene.devices, scene.truth(), strict=True):
        assert truth.kind == "phone" and truth.contains_battery
        assert [b.cls for b in truth.batteries] == ["pouch"]
        (box,) = (b.box_mm for b in truth.batteries)
        d = truth.box_mm
        assert d[0] <= box[0] < box[2] <= d[2] and d[1] <= box[1] < box[3] <= d[3]
        r0, r1 = int(d[0] / pitch), int(d[2] / pitch) + 1
        mask = scene.masks(r0, r1 - r0, pitch, int(400 / pitch))[truth.device_id]
        s = (r0 + np.arange(r1 - r0) + 0.5)[:, None] * pitch
        y = (np.arange(mask.shape[1]) + 0.5)[None, :] * pitch
        x_l, y_l = placed.to_device(s, y)
        footprint = placed.device.batteries[0].inside(x_l, y_l)
        assert footprint.sum() > 0 and np.all(mask[footprint])
        in_box = (s >= box[0]) & (s <= box[2]) & (y >= box[1]) & (y <= box[3])
        assert np.all(footprint <= in_box)  # the box holds the battery
    upright = sc.device_scene([(scene.devices[0].device, (100.0, 100.0), 0.0)], 200.0)
    (b,) = upright.truth()[0].batteries
    s, y = np.meshgrid(np.linspace(b.box_mm[0], b.box_mm[2], 40), np.linspace(b.box_mm[1], b.box_mm[3], 40))
    assert np.all(upright.devices[0].device.inside(s - 100.0, y - 100.0))  # unturned, the whole box is inside


def test_a_cylinder_lying_flat_has_the_chord_as_its_path() -> None:
    cyl = dv.Cylinder(length_mm=65.0, radius_mm=9.0, inner_radius_mm=8.75)
    b = np.linspace(-9.5, 9.5, 20001)
    a = np.zeros_like(b)
    chord = cyl.chord_mm(a, b)
    assert chord[np.argmin(np.abs(b))] == pytest.approx(0.5, abs=1e-6)  # two walls on the axis
    assert chord.max() == pytest.approx(2 * math.sqrt(9.0 ** 2 - 8.75 ** 2), rel=1e-3)  # tangent to the core
    area = float(np.sum(chord) * (b[1] - b[0]))
    assert area == pytest.approx(math.pi * (9.0 ** 2 - 8.75 ** 2), rel=1e-3)  # the shell's cross-section
    assert np.all(cyl.chord_mm(np.full(3, 33.0), np.zeros(3)) == 0.0)  # beyond its length


def _pair_masks(a: sc.PlacedDevice, b: sc.PlacedDevice, width_mm: float,
                pitch: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    s0 = min(a.box_mm[0], b.box_mm[0]) - 5.0
    s1 = max(a.box_mm[2], b.box_mm[2]) + 5.0
    s = np.arange(s0, s1, pitch)
    y = np.arange(0.0, width_mm, pitch)
    return a.mask(s, y), b.mask(s, y)


def _in_placement_order(scene: sc.Scene) -> list[sc.PlacedDevice]:
    return sorted(scene.devices, key=lambda d: d.device_id)


def test_separate_devices_keep_their_gap_and_stay_on_the_belt() -> None:
    layout = sc.Layout(belt_width_mm=500.0, pitch_mm=(40.0, 120.0), min_gap_mm=10.0)
    scene = sc.random_scene(5, 25, layout)
    devs = scene.devices
    for d in devs:
        assert layout.edge_margin_mm - 1.0 <= d.box_mm[1] and d.box_mm[3] <= 500.0 - layout.edge_margin_mm + 1.0
    near = ndimage.generate_binary_structure(2, 1)
    for i in range(len(devs)):
        for j in range(i + 1, len(devs)):
            a, b = devs[i].box_mm, devs[j].box_mm
            if a[2] + 10.0 < b[0] or b[2] + 10.0 < a[0]:
                continue
            ma, mb = _pair_masks(devs[i], devs[j], scene.belt_width_mm)
            grown = ndimage.binary_dilation(ma, near, iterations=int((10.0 - 1.0) / 0.5))
            assert not np.any(grown & mb), (devs[i].device.kind, devs[j].device.kind)


def test_touching_devices_touch_and_overlapping_devices_lie_partly_on_the_one_before() -> None:
    near = ndimage.generate_binary_structure(2, 2)
    touching = _in_placement_order(sc.random_scene(11, 10, sc.Layout(belt_width_mm=500.0,
                                                                     touching_probability=1.0)))
    for a, b in itertools.pairwise(touching):
        ma, mb = _pair_masks(a, b, 500.0)
        overlap = int(np.sum(ma & mb))
        assert overlap <= 0.01 * min(ma.sum(), mb.sum())  # at most grid-sized slivers
        assert np.any(ndimage.binary_dilation(ma, near, iterations=4) & mb)  # within 2 mm
    overlapping = _in_placement_order(sc.random_scene(11, 10, sc.Layout(belt_width_mm=500.0,
                                                                        overlap_probability=1.0)))
    for a, b in itertools.pairwise(overlapping):
        ma, mb = _pair_masks(a, b, 500.0)
        assert np.sum(ma & mb) > 0.005 * min(ma.sum(), mb.sum())
        assert b.lies_on == a.device_id  # the later one lies on the earlier: the robot twin stacks them
    assert overlapping[0].lies_on is None and all(d.lies_on is None for d in touching)


def _centre_attenuation(cell: str, energy_kev: float) -> float:
    """μ·t summed over the parts on the centre ray of a lone button cell of type ``cell``."""
    from cell.sim.xray.materials import LIBRARY
    from cell.sim.xray.physics import attenuation_per_mm

    b = dv._Build(np.random.default_rng(0))
    dv._coin(b, (0.0, 0.0), cell)
    path = b.device("watch").path_mm(np.array([0.0]), np.array([0.0]))
    return sum(float(attenuation_per_mm(LIBRARY[m], energy_kev)) * float(t[0]) for m, t in path.items())


def test_a_silver_oxide_sr626_is_more_opaque_at_its_centre_than_a_thicker_lithium_coin_cell() -> None:
    # An SR626 (2.6 mm: Ag2O pellet, zinc gel) stops more of the beam than a CR2032 (3.2 mm: MnO2, lithium):
    # silver (K edge 25.5 keV) and zinc against manganese and lithium. The twin once drew it as a small
    # lithium cell, which left it barely darker than a watch's brass gears.
    for energy in (40.0, 60.0, 80.0):
        sr, cr = _centre_attenuation("SR626", energy), _centre_attenuation("CR2032", energy)
        assert sr > 1.5 * cr, (energy, sr, cr)
