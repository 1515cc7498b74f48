"""The harder twin (``Variety``): off, it is today's twin draw for draw; on, each effect against geometry worked
by hand — devices turned over, emptied, laid out otherwise, further families, loose cells."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from cell.io.links.scanner import FanBeam
from cell.sim.xray import devices as dv
from cell.sim.xray import scene as sc

CELL_MATERIAL = {"pouch": "li_ion_pouch", "18650": "jelly_roll_18650", "21700": "jelly_roll_18650",
                 "14500": "jelly_roll_18650", "13350": "jelly_roll_18650", "AA": "alkaline_cathode",
                 "AAA": "alkaline_cathode", "prismatic": "jelly_roll_18650", "CR2032": "mno2_cathode",
                 "CR2025": "mno2_cathode", "CR2016": "mno2_cathode", "SR626": "silver_oxide_cathode",
                 "LIR1054": "jelly_roll_18650"}
CELL_MATERIALS = {"li_ion_pouch", "jelly_roll_18650", "mno2_cathode", "silver_oxide_cathode", "lithium",
                  "alkaline_anode", "alkaline_cathode"}
VARIED = ("phone", "remote", "toy", "laptop_pack", "power_bank_18650", "power_bank_pouch", "key_fob")


def _fingerprint(scene: sc.Scene) -> str:
    """A hash of every part, battery label (today's fields) and placement of a belt."""
    rows = []
    for d in scene.devices:
        parts = [(p.name, p.material, repr(p.shape), p.thickness_mm, p.centre_mm, p.angle_rad, p.fill_fraction,
                  p.z_mm) for p in d.device.parts]
        bats = [(b.cls, b.cell, repr(b.shape), b.centre_mm, b.angle_rad, b.height_mm) for b in d.device.batteries]
        rows.append((d.device_id, d.device.kind, parts, bats, d.centre_mm, d.angle_rad))
    return hashlib.sha256(repr(rows).encode()).hexdigest()[:16]


def test_the_default_variety_draws_today_s_belts() -> None:
    # The shipped detectors were trained on these belts: Variety() must not move a single draw.
    layout = sc.Layout(touching_probability=0.3, overlap_probability=0.2)
    for seed in (1, 60606):
        today = sc.random_scene(seed, 25, layout)
        assert sc.random_scene(seed, 25, layout, variety=dv.Variety()) == today
    for kind in dv.KINDS:
        plain = dv.generate_device(kind, np.random.default_rng(5))
        assert dv.generate_device(kind, np.random.default_rng(5), variants=None, empty=None) == plain
    # pinned: the generator as it was when the models were trained (commit 46795b0)
    assert _fingerprint(sc.random_scene(2, 12)) == _fingerprint(sc.random_scene(2, 12, variety=dv.Variety()))
    assert _fingerprint(sc.random_scene(2, 12)) == "08d72ef8700d944a"


def test_the_new_kinds_are_outside_the_default_pools() -> None:
    assert not set(dv.EXTRA_KINDS) & set(dv.KINDS + dv.BATTERY_KINDS + dv.BATTERY_FREE_KINDS)
    assert dv.LOOSE_CELL not in dv.KINDS + dv.EXTRA_KINDS
    assert set(dv.ALL_KINDS) == set(dv.KINDS) | set(dv.EXTRA_KINDS) | {dv.LOOSE_CELL}
    rng = np.random.default_rng(0)
    assert {dv.random_kind(rng) for _ in range(400)} <= set(dv.KINDS)
    today = {"phone": ("pouch", 1, 1), "tablet": ("pouch", 1, 3), "power_bank_pouch": ("pouch", 1, 2),
             "power_bank_18650": ("cylindrical", 1, 4), "laptop_pack": ("cylindrical", 3, 8),
             "remote": ("other", 2, 2), "toy": ("other", 1, 4), "watch": ("button", 1, 1),
             "key_fob": ("button", 1, 1), "pcb_gadget": ("", 0, 0), "charger": ("", 0, 0), "bracket": ("", 0, 0),
             "cable": ("", 0, 0)}
    assert today == dv.BATTERY_LABELS and tuple(today) == dv.KINDS  # the table as the models knew it
    with pytest.raises(ValueError, match="shares"):
        dv.Variety(empty_share=1.5)


def test_each_option_draws_from_its_own_stream() -> None:
    base = sc.random_scene(5, 40)
    kinds = {d.device_id: d.device.kind for d in base.devices}
    holds = {d.device_id: d.device.contains_battery for d in base.devices}
    # new kinds replace a draw within its group, loose cells replace battery draws, emptied battery kinds
    # replace battery-free draws: which devices hold batteries does not change
    for variety in (dv.Variety(new_kinds=True), dv.Variety(loose_cell_share=1.0), dv.Variety(empty_share=1.0),
                    dv.Variety.harder()):
        harder = sc.random_scene(5, 40, variety=variety)
        assert {d.device_id: d.device.contains_battery for d in harder.devices} == holds
    everything_loose = sc.random_scene(5, 40, variety=dv.Variety(loose_cell_share=1.0))
    for d in everything_loose.devices:
        assert d.device.kind == (dv.LOOSE_CELL if holds[d.device_id] else kinds[d.device_id])
    emptied = sc.random_scene(5, 40, variety=dv.Variety(empty_share=1.0))
    assert all(dv.LABELS[d.device.kind].holds_battery for d in emptied.devices)
    # turning one option on leaves what the others drew alone
    one = sc.random_scene(5, 40, variety=dv.Variety(empty_share=0.5, new_kinds=True))
    two = sc.random_scene(5, 40, variety=dv.Variety(empty_share=0.5, new_kinds=True, upside_down_share=0.5))
    assert [d.device.kind for d in one.devices] == [d.device.kind for d in two.devices]
    flipped = {d.device_id: d.device for d in sc.random_scene(5, 40, variety=dv.Variety(upside_down_share=1.0))
               .devices}
    assert all(flipped[d.device_id] == dv.upside_down(d.device) for d in base.devices)
    new = sc.random_scene(5, 60, variety=dv.Variety(new_kinds=True))
    assert {d.device.kind for d in new.devices} & set(dv.EXTRA_KINDS)
    named = sc.random_scene(5, 30, kinds=["phone", "cable"], variety=dv.Variety(new_kinds=True))
    assert {d.device.kind for d in named.devices} <= {"phone", "cable"}  # named kinds are the pool


def test_random_kind_groups_named_new_kinds_by_whether_they_hold_batteries() -> None:
    rng = np.random.default_rng(3)
    drawn = [dv.random_kind(rng, 0.7, ["vape", "hard_disk", "dc_motor"]) for _ in range(2000)]
    assert drawn.count("vape") / len(drawn) == pytest.approx(0.7, abs=0.04)


# --- upside down -----------------------------------------------------------------------------------------

def test_a_device_turned_over_is_mirrored_about_its_axis_and_its_heights_reversed() -> None:
    # by hand: a triangle 2 … 3 mm up at (10, 20) turned 0.3 rad, a 4 mm block on the underside at (−15, −5);
    # H = 4 mm. Turned over about x: the triangle at (10, −20) turned −0.3 rad, 1 … 2 mm up; the block 0 … 4.
    tri = dv.Polygon((((0.0, 0.0), (8.0, 0.0), (0.0, 5.0)),))
    dev = dv.Device("bracket", (dv.Part("tri", "steel", tri, 1.0, (10.0, 20.0), 0.3, z_mm=2.0),
                                dv.Part("block", "abs_pc", dv.Rect(6.0, 4.0), 4.0, (-15.0, -5.0))),
                    (dv.Battery("pouch", "pouch", dv.Rect(6.0, 4.0), (-15.0, -5.0), 0.0, 1.5),))
    over = dv.upside_down(dev)
    t, blk = over.parts
    assert t.centre_mm == (10.0, -20.0) and t.angle_rad == -0.3 and t.z_mm == pytest.approx(1.0)
    assert blk.centre_mm == (-15.0, 5.0) and blk.z_mm == 0.0 and over.height_mm == pytest.approx(4.0)
    (bat,) = over.batteries
    assert bat.centre_mm == (-15.0, 5.0) and bat.z_mm == pytest.approx(2.5) and bat.height_mm == 1.5
    # a point inside the triangle (local (2, 1)) and one outside it (local (6, 3): 6/8 + 3/5 > 1), placed by
    # hand, c + R(θ)·v: the turned-over device holds the first at its mirror image (x, −y) and not at (x, y)
    c, s = math.cos(0.3), math.sin(0.3)
    for (vx, vy), inside in (((2.0, 1.0), True), ((6.0, 3.0), False)):
        x, y = np.array([10.0 + c * vx - s * vy]), np.array([20.0 + s * vx + c * vy])
        assert dev.parts[0].inside(x, y)[0] == inside == over.parts[0].inside(x, -y)[0]
        assert not over.parts[0].inside(x, y)[0]
    assert dv.upside_down(over) == dev


@pytest.mark.parametrize("kind", ["phone", "key_fob", "bracket", "hard_disk", "laptop_pack", "loudspeaker"])
def test_the_vertical_ray_image_of_a_turned_over_device_is_the_mirror_of_the_device_s(kind: str) -> None:
    dev = dv.generate_device(kind, np.random.default_rng(4))
    over = dv.upside_down(dev)
    pitch, cols, rows = 0.5, 400, 600
    # centred at y = 100 mm: column j (centre (j + ½)·0.5) mirrors onto column 399 − j
    one = sc.device_scene([(dev, (150.0, 100.0), 0.0)], 200.0).rasterise(0, rows, pitch, cols)
    two = sc.device_scene([(over, (150.0, 100.0), 0.0)], 200.0).rasterise(0, rows, pitch, cols)
    assert set(one.path_mm) == set(two.path_mm)
    for m, img in one.path_mm.items():
        mirrored = img[:, ::-1]
        assert np.mean(np.isclose(two.path_mm[m], mirrored, atol=1e-4)) > 0.9999, m  # a pixel on an edge may differ
    spans = sorted((p.z_mm, p.z_mm + p.thickness_mm) for p in dev.parts)
    H = dev.height_mm
    np.testing.assert_allclose(sorted((p.z_mm, p.z_mm + p.thickness_mm) for p in over.parts),
                               sorted((max(H - z1, 0.0), H - z0) for z0, z1 in spans), atol=1e-9)
    assert over.height_mm == pytest.approx(H)


def test_a_turned_over_cell_s_label_is_the_shadow_of_where_it_now_lies() -> None:
    fan = FanBeam(source_height_mm=950.0, centre_mm=400.0)
    dev = dv.generate_device("power_bank_18650", np.random.default_rng(11))
    over = dv.upside_down(dev)
    H = dev.height_mm
    for d, (z0, z1) in ((dev, (0.0, None)), (over, (None, H))):
        (truth,) = sc.device_scene([(d, (150.0, 720.0), 0.0)]).truth(fan)
        for b, lab in zip(d.batteries, truth.batteries, strict=True):
            lo = z0 if z0 is not None else H - b.height_mm
            hi = z1 if z1 is not None else b.height_mm
            y0, y1 = lab.box_mm[1], lab.box_mm[3]  # right of the central ray: the top edge casts furthest out
            assert lab.image_box_mm[1] == pytest.approx(400.0 + (y0 - 400.0) * 950.0 / (950.0 - lo))
            assert lab.image_box_mm[3] == pytest.approx(400.0 + (y1 - 400.0) * 950.0 / (950.0 - hi))


# --- emptied ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", [k for k in dv.ALL_KINDS if dv.LABELS[k].holds_battery])
def test_an_emptied_device_keeps_everything_but_its_cells_and_what_held_them_stays(kind: str) -> None:
    for seed in range(4):
        full = dv.generate_device(kind, np.random.default_rng(seed))
        empty = dv.generate_device(kind, np.random.default_rng(seed), empty=np.random.default_rng(99))
        assert not empty.contains_battery and not empty.materials & CELL_MATERIALS
        kept = [p for p in full.parts if p in empty.parts]
        assert kept == list(empty.parts[:len(kept)])  # the rest, in order, then what held the cells
        for p in full.parts:
            if p not in empty.parts:  # what went lies in a cell's footprint
                x, y = np.array([p.centre_mm[0]]), np.array([p.centre_mm[1]])
                assert any(b.inside(x, y)[0] for b in full.batteries), (kind, p.name)
        left = {p.name for p in empty.parts[len(kept):]}
        assert left and left <= {"adhesive", "cell_contact", "coin_holder", "coin_clip"}
    holders = {"remote": "spring", "power_bank_18650": "cell_holder", "key_fob": "cell_contact"}
    if kind in holders:
        assert holders[kind] in {p.name for p in empty.parts}


# --- layout variants, new kinds, loose cells -------------------------------------------------------------

def _check_labels(device: dv.Device, kind: str, variants: bool) -> None:
    label = dv.LABELS[kind]
    fewest, most = label.counts(variants)
    assert device.kind == kind and fewest <= len(device.batteries) <= most
    assert all(b.cls in label.classes and b.cls == dv.CELL_CLASS[b.cell] for b in device.batteries)
    for b in device.batteries:
        pts = b.boundary_mm()
        inner = b.centre_mm + 0.95 * (pts - np.asarray(b.centre_mm))
        assert np.all(device.inside(inner[:, 0], inner[:, 1])), (kind, b.cell)
        path = device.path_mm(np.array([b.centre_mm[0]]), np.array([b.centre_mm[1]]))
        assert path[CELL_MATERIAL[b.cell]][0] > 0.0
    # no two cells share space: footprints that overlap lie at heights apart
    for i, a in enumerate(device.batteries):
        for b in device.batteries[i + 1:]:
            if a.z_mm < b.z_mm + b.height_mm - 1e-6 and b.z_mm < a.z_mm + a.height_mm - 1e-6:
                pts = a.centre_mm + 0.97 * (a.boundary_mm() - np.asarray(a.centre_mm))
                assert not np.any(b.inside(pts[:, 0], pts[:, 1])), (kind, a.cell)


@pytest.mark.parametrize("kind", VARIED)
def test_layout_variants_keep_the_labels_truthful(kind: str) -> None:
    counts = set()
    for seed in range(30):
        d = dv.generate_device(kind, np.random.default_rng(seed), variants=np.random.default_rng([seed, 4]))
        _check_labels(d, kind, variants=True)
        counts.add(len(d.batteries))
    _, most = dv.LABELS[kind].counts(True)
    if dv.LABELS[kind].varied is not None:
        assert most in counts and max(counts) > dv.LABELS[kind].most  # the wider ranges are drawn


def test_a_remote_s_cells_lie_along_or_across_and_a_fob_s_two_coins_are_stacked() -> None:
    across = along = 0
    for seed in range(30):
        d = dv.generate_device("remote", np.random.default_rng(seed), variants=np.random.default_rng([seed, 4]))
        for b in d.batteries:
            pts = b.boundary_mm()
            ext = pts.max(axis=0) - pts.min(axis=0)
            length = {"AA": 50.5, "AAA": 44.5}[b.cell]
            if abs(ext[1] - length) < 1e-6:  # the cell's axis across the remote
                across += 1
            else:
                assert ext[0] == pytest.approx(length)
                along += 1
    assert across and along
    stacked = 0
    for seed in range(30):
        d = dv.generate_device("key_fob", np.random.default_rng(seed), variants=np.random.default_rng([seed, 4]))
        if len(d.batteries) == 2:
            a, b = d.batteries
            assert a.cell == b.cell == "CR2016" and a.centre_mm == b.centre_mm
            assert a.z_mm == 0.0 and b.z_mm == pytest.approx(1.6)  # one on the other: a CR2016 is 1.6 mm high
            stacked += 1
    assert stacked


@pytest.mark.parametrize("kind", [*dv.EXTRA_KINDS, dv.LOOSE_CELL])
def test_each_new_kind_is_reproducible_and_labelled_as_built(kind: str) -> None:
    assert dv.generate_device(kind, np.random.default_rng(1)) == dv.generate_device(kind, np.random.default_rng(1))
    for seed in range(10):
        d = dv.generate_device(kind, np.random.default_rng(seed))
        _check_labels(d, kind, variants=False)
        assert d.contains_battery == dv.LABELS[kind].holds_battery
        if not d.contains_battery:
            assert not d.materials & CELL_MATERIALS
            # dense metal: somewhere a ray crosses ≥ 2 mm of steel, magnet or copper
            pts = d.boundary_mm()
            x, y = np.meshgrid(np.linspace(pts[:, 0].min(), pts[:, 0].max(), 120),
                               np.linspace(pts[:, 1].min(), pts[:, 1].max(), 120))
            path = d.path_mm(x, y)
            dense = sum(path.get(m, 0.0) for m in ("steel", "ndfeb", "copper"))
            assert np.max(dense) >= 2.0, kind


def test_a_hard_disk_has_its_form_factor() -> None:
    sizes = set()
    for seed in range(12):
        d = dv.generate_device("hard_disk", np.random.default_rng(seed))
        pts = d.boundary_mm()
        size = tuple(np.round(pts.max(axis=0) - pts.min(axis=0), 6))
        # 3.5-inch 147 × 101.6 × 26.1 mm, 2.5-inch 100 × 69.85 × 7 or 9.5 mm (SFF-8301, SFF-8201)
        assert (size, round(d.height_mm, 6)) in {((147.0, 101.6), 26.1), ((100.0, 69.85), 7.0), ((100.0, 69.85), 9.5)}
        sizes.add(size)
        assert {"platter", "vcm_magnet", "vcm_plate", "spindle_magnet"} <= {p.name for p in d.parts}
    assert len(sizes) == 2


def test_a_motor_s_can_casts_the_shell_chord_near_its_rim() -> None:
    for seed in range(6):
        d = dv.generate_device("dc_motor", np.random.default_rng(seed))
        (can,) = [p for p in d.parts if p.name == "motor_can"]
        assert isinstance(can.shape, dv.Cylinder)
        R, r = can.shape.radius_mm, can.shape.inner_radius_mm
        y = np.array([0.5 * (R + r)])  # in the wall: the ray crosses the shell once, 2√(R² − y²)
        steel = d.path_mm(np.array([0.0]), y)["steel"][0]
        assert steel == pytest.approx(2 * math.sqrt(R * R - y[0] ** 2))
        assert 2 * R in (20.0, 24.0) or 28.0 <= 2 * R <= 36.0


@pytest.mark.parametrize("cell, size", [("18650", (65.0, 18.2)), ("AA", (50.5, 14.5)), ("AAA", (44.5, 10.5)),
                                        ("21700", (70.0, 21.2)), ("CR2032", (20.0, 20.0)), ("SR626", (6.8, 6.8))])
def test_a_loose_cell_is_a_device_of_one_battery_the_cell_s_size(cell: str, size: tuple[float, float]) -> None:
    for seed in range(200):
        d = dv.generate_device(dv.LOOSE_CELL, np.random.default_rng(seed))
        if d.batteries[0].cell == cell:
            break
    else:
        pytest.fail(f"no loose {cell} in 200 seeds")
    assert d.contains_battery and len(d.batteries) == 1
    (truth,) = sc.device_scene([(d, (100.0, 100.0), 0.0)]).truth()
    (bat,) = truth.batteries
    s0, y0, s1, y1 = bat.box_mm
    assert (s1 - s0, y1 - y0) == pytest.approx(size, abs=1e-6)
    d0, e0, d1, e1 = truth.box_mm  # the cell is the whole device (an AA's negative cap is 0.3 mm short of its label)
    assert s0 <= d0 <= s0 + 0.3 + 1e-9 and d1 == pytest.approx(s1) and (e0, e1) == pytest.approx((y0, y1))
