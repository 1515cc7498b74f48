"""Fusion on hand-made belts: one job per battery device across overlapping windows, exact positions."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from cell.io.links.jobs import Job
from cell.vision_worker.fusion import (
    WAIST_NOTCH_MM,
    BatteryBox,
    Fusion,
    FusionSettings,
    belt_position_mm,
    body_of,
    cut_waists,
    distinct_batteries,
    neck_pieces,
    waist_pieces,
)

PITCH = 0.4
CPM = 10.0
H, W = 876, 500


def _settings(**kw: float) -> FusionSettings:
    return FusionSettings(PITCH, CPM, 0.3, **kw)  # type: ignore[arg-type]


class Belt:
    """A global mask and battery boxes in global rows; cut into windows of H rows every H/2."""

    def __init__(self, rows: int) -> None:
        self.mask = np.zeros((rows, W), dtype=np.uint8)
        self.batteries: list[BatteryBox] = []
        self.counts = 4 * (np.arange(rows, dtype=np.int64) + 1)  # 0.4 mm per line at 10 counts/mm

    def rect(self, row: float, col: float, length_px: float, width_px: float, angle_deg: float = 0.0) -> None:
        """A device: centre (row, col), long side along rows at 0°, turned by angle_deg."""
        box = cv2.boxPoints(((col, row), (width_px, length_px), angle_deg))
        cv2.fillPoly(self.mask, [np.round(box - 0.5).astype(np.int32)], 1)

    def battery(self, row: float, col: float, size: float = 30.0, score: float = 0.8, cls: int = 1) -> None:
        self.batteries.append(BatteryBox(cls, score, col - size / 2, row - size / 2, col + size / 2, row + size / 2))

    def run(self, fusion: Fusion, start: int = 0, jitter_px: float = 0.0,
            only_in: dict[int, set[int]] | None = None) -> list[Job]:
        jobs: list[Job] = []
        rows = len(self.mask)
        first = start
        k = 0
        last = None
        while first + H <= rows:
            dets = [BatteryBox(b.cls, b.score, b.x0, b.y0 - first + (jitter_px if k % 2 else -jitter_px), b.x1,
                               b.y1 - first + (jitter_px if k % 2 else -jitter_px))
                    for i, b in enumerate(self.batteries) if b.y1 > first and b.y0 < first + H
                    and (only_in is None or i not in only_in or k in only_in[i])]
            win = (first, self.mask[first:first + H].astype(bool), dets, self.counts[first:first + H],
                   np.zeros(H, dtype=np.int64))
            jobs += fusion.add_window(win[0], win[1], win[2], win[3], win[4], k)
            last = win
            first += H // 2
            k += 1
        assert last is not None
        jobs += fusion.flush(k, last[0], last[1], last[2], last[3], last[4])
        return jobs


def _truth_s(row: float) -> float:
    return row * PITCH


def test_a_device_longer_than_half_a_window_gives_one_job_with_its_exact_centre() -> None:
    belt = Belt(5000)
    belt.rect(1500.0, 250.0, 750.0, 300.0)  # 300 mm long: no window holds it away from an edge
    belt.battery(1400.0, 240.0)
    jobs = belt.run(Fusion(_settings(), W))
    assert len(jobs) == 1
    s, y = belt_position_mm(jobs[0], CPM)
    assert s == pytest.approx(_truth_s(1500.0), abs=0.25)
    assert y == pytest.approx(250.0 * PITCH, abs=0.25)
    assert jobs[0].size_mm == pytest.approx((300.0, 120.0), abs=0.5)
    assert jobs[0].angle_rad == pytest.approx(0.0, abs=0.01) or abs(jobs[0].angle_rad) == pytest.approx(math.pi / 2,
                                                                                                          abs=0.01)
    (bat,) = jobs[0].batteries
    assert bat.cls == "pouch" and bat.confidence == 0.8
    assert jobs[0].encoder_count / CPM - bat.centre_mm[0] == pytest.approx(_truth_s(1400.0), abs=0.25)


@pytest.mark.parametrize("angle_deg", [0.0, 30.0, -30.0, 60.0])
def test_the_device_angle_is_measured_in_the_belt_frame(angle_deg: float) -> None:
    belt = Belt(3000)
    belt.rect(1300.0, 250.0, 300.0, 120.0, angle_deg)
    belt.battery(1300.0, 250.0)
    (job,) = belt.run(Fusion(_settings(), W))
    # image rows run upstream (−x), columns along +y; OpenCV turns the long side (0, 1) in (col, row) to
    # (−sin a, cos a), which in the belt frame is (−cos a, −sin a): the same axis as angle +a.
    assert math.degrees(job.angle_rad) == pytest.approx(angle_deg, abs=1.0)
    assert job.size_mm == pytest.approx((120.0, 48.0), abs=0.8)


def test_a_battery_on_a_window_boundary_seen_by_both_windows_counts_once() -> None:
    belt = Belt(4000)
    boundary = H // 4 + H // 2  # where window 0's owned rows end and window 1's begin
    belt.rect(boundary, 250.0, 200.0, 150.0)
    belt.battery(boundary, 250.0)
    fusion = Fusion(_settings(), W)
    jobs = belt.run(fusion, jitter_px=1.0)  # the two windows place it a pixel apart, on either side
    assert len(jobs) == 1 and len(jobs[0].batteries) == 1


def test_a_battery_that_only_the_later_window_sees_still_joins_its_device() -> None:
    belt = Belt(4000)
    # a device whose rows are final after window 1 (they end before row 438 + 657); its second battery
    # lies where window 1 and window 2 overlap, and only window 2 detects it
    belt.rect(900.0, 250.0, 300.0, 200.0)
    belt.battery(850.0, 250.0)
    belt.battery(1030.0, 250.0)
    fusion = Fusion(_settings(), W)
    jobs = belt.run(fusion, only_in={1: {2}})
    assert len(jobs) == 1 and len(jobs[0].batteries) == 2
    assert fusion.stats.orphan_batteries == 0


def test_devices_without_batteries_give_no_job_and_a_battery_on_no_device_still_does() -> None:
    belt = Belt(4000)
    belt.rect(900.0, 150.0, 200.0, 100.0)
    belt.rect(1800.0, 350.0, 200.0, 100.0)
    belt.battery(2600.0, 100.0)  # the segmenter missed this device
    fusion = Fusion(_settings(), W)
    jobs = belt.run(fusion)
    assert len(jobs) == 1
    s, y = belt_position_mm(jobs[0], CPM)
    assert s == pytest.approx(_truth_s(2600.0), abs=0.25) and y == pytest.approx(40.0, abs=0.25)
    assert fusion.stats.orphan_batteries == 1 and fusion.stats.devices == 2


def test_a_detection_under_the_threshold_does_not_make_a_job() -> None:
    belt = Belt(3000)
    belt.rect(1200.0, 250.0, 200.0, 100.0)
    belt.battery(1200.0, 250.0, score=0.2)
    fusion = Fusion(_settings(), W)
    assert belt.run(fusion) == []
    assert fusion.stats.low_score > 0


def test_a_job_is_tied_to_the_encoder_count_of_its_own_row() -> None:
    belt = Belt(3000)
    belt.counts[1000:] += 5000  # the count moved on by 500 mm between two lines (lines lost, belt jolted)
    belt.rect(1200.0, 250.0, 200.0, 100.0)
    belt.battery(1200.0, 250.0)
    (job,) = belt.run(Fusion(_settings(), W))
    # the job is tied to the count of the row under its centre, whatever happened to the belt before
    k = math.floor(1200.0)
    assert job.encoder_count == belt.counts[k]
    assert job.centre_mm[0] == pytest.approx((k + 1 - 1200.0) * PITCH, abs=0.25)


def test_a_job_already_sent_is_not_sent_again() -> None:
    belt = Belt(3000)
    belt.rect(1200.0, 250.0, 200.0, 100.0)
    belt.battery(1200.0, 250.0)
    (first,) = belt.run(Fusion(_settings(), W))
    again = Fusion(_settings(), W)
    again.remember(first)
    assert belt.run(again) == []
    assert again.stats.merged == 1 and again.next_job_id == first.job_id + 1


def test_a_strip_that_begins_inside_a_device_after_a_restart_does_not_send_its_remnant() -> None:
    belt = Belt(4000)
    belt.rect(1000.0, 250.0, 400.0, 100.0)  # rows 800..1200
    belt.battery(1100.0, 250.0)
    belt.rect(2200.0, 250.0, 200.0, 100.0)
    belt.battery(2200.0, 250.0)
    fusion = Fusion(_settings(), W)
    jobs = belt.run(fusion, start=1000)  # the worker came back at row 1000
    assert len(jobs) == 1
    assert belt_position_mm(jobs[0], CPM)[0] == pytest.approx(_truth_s(2200.0), abs=0.25)
    assert fusion.stats.cut_at_start == 1


def test_restart_row_never_passes_an_open_device() -> None:
    belt = Belt(4000)
    belt.rect(1300.0, 250.0, 700.0, 100.0)  # rows 950..1650
    fusion = Fusion(_settings(), W)
    first = 0
    seen = []
    while first + H <= 1800:
        fusion.add_window(first, belt.mask[first:first + H].astype(bool), [], belt.counts[first:first + H],
                          np.zeros(H, dtype=np.int64), 0)
        seen.append(fusion.restart_row)
        first += H // 2
    assert all(r <= 950 for r in seen)


def test_odd_input_gives_no_job_and_no_error() -> None:
    fusion = Fusion(_settings(), W)
    empty = np.zeros((H, W), dtype=bool)
    dets = [BatteryBox(9, 0.9, -50.0, -50.0, -10.0, -10.0), BatteryBox(0, 0.9, 600.0, 100.0, 700.0, 200.0)]
    jobs = fusion.add_window(0, empty, dets, np.arange(H, dtype=np.int64), np.zeros(H, dtype=np.int64), 0)
    jobs += fusion.flush(1, 0, empty, [], np.arange(H, dtype=np.int64), np.zeros(H, dtype=np.int64))
    assert all(isinstance(j, Job) for j in jobs)
    assert all(b.cls in ("cylindrical", "pouch", "button", "other") for j in jobs for b in j.batteries)


def test_with_a_fan_beam_the_grip_point_is_corrected_for_the_parallax_of_half_the_device_height() -> None:
    """A box 60 mm wide and 20 mm tall whose centre is 120 mm off the central ray: its shadow runs from its
    bottom near edge to its top far edge (similar triangles from the focal spot), so the shadow's centre
    lies 0.98 mm further out than the box's. The job puts it back to within the 2nd-order rest."""
    from cell.io.links.scanner import FanBeam

    fan = FanBeam(950.0, 0.0)  # the central ray at pixel 0: the belt below lies to one side
    y_mid, half, h = 120.0, 30.0, 20.0
    near, far = fan.image_y(y_mid - half, 0.0), fan.image_y(y_mid + half, h)
    belt = Belt(5000)
    belt.rect(1500.0, (near + far) / 2 / PITCH - 0.5, 200.0, (far - near) / PITCH)
    belt.battery(1500.0, (near + far) / 2 / PITCH)
    plain = belt.run(Fusion(_settings(), W))
    corrected = belt.run(Fusion(FusionSettings(PITCH, CPM, 0.3, fan=fan, parallax_height_mm=h / 2), W))
    (_, y_plain), (_, y_fixed) = (belt_position_mm(j[0], CPM) for j in (plain, corrected))
    assert y_plain - y_mid == pytest.approx((y_mid + half) * (fan.magnification(h) - 1.0) / 2, abs=0.3)
    assert abs(y_fixed - y_mid) < 0.3 < 0.9 < y_plain - y_mid
    assert corrected[0].batteries[0].centre_mm[1] == pytest.approx(fan.ray_y(y_plain, h / 2), abs=0.3)


# --- touching devices the segmenter left joined: cut at necks (neck_pieces) --------------------------------
THREAD_PX, DEPTH_PX, CORE_PX = 6.25, 25.0, 10.0  # the defaults of [vision] (2.5, 10, 4 mm) at 0.4 mm a pixel
NECKS = {"neck_thread_mm": 2.5, "neck_depth_mm": 10.0, "neck_core_mm": 4.0}


def _disk(mask: np.ndarray, row: int, col: int, r: int) -> None:
    cv2.circle(mask, (col, row), r, 1, -1)


def _pieces(mask: np.ndarray) -> tuple[np.ndarray, int]:
    return neck_pieces(mask > 0, THREAD_PX, DEPTH_PX, CORE_PX)


def test_two_devices_joined_by_a_thread_are_cut_apart_each_piece_round_its_own_device() -> None:
    m = np.zeros((200, 400), np.uint8)
    _disk(m, 100, 80, 50)
    _disk(m, 100, 300, 40)
    cv2.rectangle(m, (125, 98), (265, 102), 1, -1)  # a cable 5 px wide: half-width 2.5 px < the thread's 6.25
    labels, n = _pieces(m)
    assert n == 2
    assert set(np.unique(labels[m > 0])) == {1, 2} and not labels[m == 0].any()
    for row, col in ((100, 80), (100, 300)):
        k = labels[row, col]
        rr, cc = np.nonzero(labels == k)
        assert abs(cc.mean() - col) < 6 and abs(rr.mean() - row) < 1


def test_a_neck_far_narrower_than_both_sides_is_cut_and_a_watch_on_its_own_lugs_is_not() -> None:
    m = np.zeros((300, 400), np.uint8)
    _disk(m, 150, 100, 60)
    _disk(m, 150, 290, 55)
    cv2.rectangle(m, (150, 141), (250, 159), 1, -1)  # half-width 9 px: 40 px under both sides (> 25)
    assert _pieces(m)[1] == 2
    watch = np.zeros((420, 200), np.uint8)
    _disk(watch, 210, 100, 42)  # the face; straps 42 px wide (half-width 21) on lugs 16 px wide (half-width 8)
    cv2.rectangle(watch, (79, 20), (121, 150), 1, -1)
    cv2.rectangle(watch, (79, 270), (121, 400), 1, -1)
    cv2.rectangle(watch, (92, 140), (108, 280), 1, -1)
    watch[150:160] = 0
    watch[150:160, 92:109] = 1
    watch[260:270] = 0
    watch[260:270, 92:109] = 1
    _disk(watch, 210, 100, 42)
    assert _pieces(watch)[1] == 1  # the straps rise 13 px above their lugs, not 25: one device


def test_convex_shapes_an_l_bracket_and_a_device_with_a_cable_are_not_cut() -> None:
    rect = np.zeros((200, 400), np.uint8)
    cv2.rectangle(rect, (20, 20), (380, 180), 1, -1)
    assert _pieces(rect)[1] == 1
    cv2.line(rect, (380, 100), (399, 150), 1, 4)  # a cable has no core of its own
    assert _pieces(rect)[1] == 1
    bracket = np.zeros((300, 300), np.uint8)
    cv2.rectangle(bracket, (20, 20), (70, 280), 1, -1)
    cv2.rectangle(bracket, (20, 230), (280, 280), 1, -1)
    assert _pieces(bracket)[1] == 1
    assert neck_pieces(rect > 0, 0.0, 0.0, CORE_PX)[1] == 1  # both rules off: never cut


def test_a_watch_resting_on_a_charger_gives_the_job_of_the_watch_at_the_watch() -> None:
    belt = Belt(3000)
    belt.rect(1300.0, 250.0, 200.0, 160.0)  # a charger, 80 × 64 mm, no battery
    belt.mask[1395:1475, 240:262] = 1  # the watch's strap, 9 mm wide, rests on it
    _disk(belt.mask, 1520, 251, 50)  # the face, 40 mm across, its button cell in the middle
    belt.battery(1520.0, 251.0, size=30.0, cls=2)
    (job,) = belt.run(Fusion(_settings(**NECKS), W))
    s, y = belt_position_mm(job, CPM)
    assert math.hypot(s - _truth_s(1515.0), y - 251 * PITCH) < 4.0  # the face (+ its strap), not the pair
    (merged,) = belt.run(Fusion(_settings(), W))  # without the cut: the pair's centre, off the watch
    s, y = belt_position_mm(merged, CPM)
    assert math.hypot(s - _truth_s(1520.0), y - 251 * PITCH) > 20.0


def test_a_power_bank_with_a_plug_and_cable_against_it_is_gripped_at_its_own_centre() -> None:
    belt = Belt(3000)
    belt.rect(1300.0, 250.0, 300.0, 140.0)  # the power bank, 120 × 56 mm, a pouch inside
    belt.battery(1300.0, 250.0, size=60.0)
    cv2.line(belt.mask, (320, 1300), (420, 1300), 1, 3)  # a cable from its side, 1.2 mm wide
    _disk(belt.mask, 1300, 440, 22)  # and the plug at its end
    cv2.line(belt.mask, (250, 1450), (250, 1600), 1, 3)  # another cable trailing behind it
    (job,) = belt.run(Fusion(_settings(**NECKS), W))
    s, y = belt_position_mm(job, CPM)
    assert math.hypot(s - _truth_s(1300.0), y - 250 * PITCH) < 1.0
    assert job.size_mm == pytest.approx((120.0, 56.0), abs=1.5)


def test_two_battery_devices_joined_by_a_thread_become_two_jobs() -> None:
    belt = Belt(3000)
    belt.rect(1300.0, 150.0, 150.0, 100.0)
    belt.rect(1300.0, 350.0, 150.0, 100.0)
    cv2.line(belt.mask, (200, 1300), (300, 1300), 1, 3)
    belt.battery(1300.0, 150.0)
    belt.battery(1300.0, 350.0)
    jobs = belt.run(Fusion(_settings(**NECKS), W))
    assert sorted(round(belt_position_mm(j, CPM)[1]) for j in jobs) == [60, 140]


# --- touching convex devices with a contact as wide as the thinner one: cut across the waist ---------------
WAIST_PX, NOTCH_PX = 30.0, WAIST_NOTCH_MM / PITCH  # [vision] waist_depth_mm's default, 12 mm, at 0.4 mm a pixel


def _fob_against_bracket(mask: np.ndarray) -> None:
    mask[1200:1450, 200:250] = 1  # a bracket, 100 × 20 mm, along the belt
    mask[1380:1500, 250:340] = 1  # a key fob, 48 × 36 mm, against its side for 28 mm: no neck between them


def test_a_key_fob_against_a_bracket_is_cut_across_their_waist_and_gripped_at_its_own_centre() -> None:
    belt = Belt(3000)
    _fob_against_bracket(belt.mask)
    assert neck_pieces(belt.mask > 0, THREAD_PX, DEPTH_PX, CORE_PX)[1] == 1  # the neck rule sees one device
    labels, n = waist_pieces(belt.mask[1150:1550, 150:400] > 0, WAIST_PX, NOTCH_PX)
    assert n == 2 and not labels[belt.mask[1150:1550, 150:400] == 0].any()
    for rows, cols in (((1200, 1450), (200, 250)), ((1380, 1500), (250, 340))):  # each piece is one device
        piece = labels == labels[(rows[0] + rows[1]) // 2 - 1150, (cols[0] + cols[1]) // 2 - 150]
        truth = np.zeros_like(piece)
        truth[rows[0] - 1150:rows[1] - 1150, cols[0] - 150:cols[1] - 150] = True
        assert (piece & truth).sum() / (piece | truth).sum() > 0.97
    belt.battery(1440.0, 295.0, size=40.0, cls=2)  # the fob's coin cell
    fob_s, fob_y = _truth_s(1440.0), 295.0 * PITCH
    (job,) = belt.run(Fusion(_settings(**NECKS, waist_depth_mm=12.0), W))
    s, y = belt_position_mm(job, CPM)
    assert math.hypot(s - fob_s, y - fob_y) < 1.5
    (merged,) = belt.run(Fusion(_settings(**NECKS), W))  # without the cut: the pair's body, off the fob
    s, y = belt_position_mm(merged, CPM)
    assert math.hypot(s - fob_s, y - fob_y) > 10.0


def test_touching_devices_in_a_piece_the_neck_rule_cut_off_are_cut_across_their_waist_too() -> None:
    """A key fob against a bracket, and a third device that the fob touches at one corner: the neck rule
    parts the third device off, and the fob and the bracket, one piece of that, are parted across their
    waist (seed 11's phone, whose grip was 50 mm off, lay so)."""
    belt = Belt(3000)
    _fob_against_bracket(belt.mask)
    belt.mask[1250:1450, 352:452] = 1  # the third device, 80 × 40 mm, battery-free, 5 mm beside the fob
    belt.mask[1436:1444, 338:354] = 1  # where they touch: 3 mm across
    belt.battery(1440.0, 295.0, size=40.0, cls=2)  # the fob's coin cell
    fob_s, fob_y = _truth_s(1440.0), 295.0 * PITCH
    fusion = Fusion(_settings(**NECKS, waist_depth_mm=12.0), W)
    (job,) = belt.run(fusion)
    s, y = belt_position_mm(job, CPM)
    assert math.hypot(s - fob_s, y - fob_y) < 1.5
    assert fusion.stats.neck_cuts >= 1 and fusion.stats.waist_cuts >= 1
    labels = np.zeros((3, 3), np.int32)
    labels[:, 2] = 1
    same, n, cuts = cut_waists(labels, 1, 30.0, NOTCH_PX)
    assert same is labels and (n, cuts) == (1, 0)  # nothing to cut: the same pieces


def test_one_device_with_notches_an_l_shaped_one_and_a_convex_one_are_not_cut_across_a_waist() -> None:
    watch = np.zeros((500, 300), np.uint8)
    cv2.rectangle(watch, (135, 10), (165, 490), 1, -1)  # straps 12 mm wide through a face 48 mm across
    _disk(watch, 250, 150, 60)
    assert waist_pieces(watch > 0, WAIST_PX, NOTCH_PX)[1] == 1  # every chord leaves a piece with a strap
    ell = np.zeros((300, 300), np.uint8)
    cv2.rectangle(ell, (20, 20), (70, 280), 1, -1)
    cv2.rectangle(ell, (20, 230), (280, 280), 1, -1)
    assert waist_pieces(ell > 0, WAIST_PX, NOTCH_PX)[1] == 1  # one concavity: no waist
    rect = np.zeros((200, 400), np.uint8)
    cv2.rectangle(rect, (20, 20), (380, 180), 1, -1)
    assert waist_pieces(rect > 0, WAIST_PX, NOTCH_PX)[1] == 1
    pair = np.zeros((1600, 400), np.uint8)
    _fob_against_bracket(pair)
    assert waist_pieces(pair > 0, 0.0, NOTCH_PX)[1] == 1  # the rule off: never cut
    assert waist_pieces(np.zeros((5, 5), bool), WAIST_PX, NOTCH_PX)[1] == 1


def test_pieces_cut_at_open_belt_close_their_devices_at_once_with_the_same_centres_as_windows() -> None:
    belt = Belt(4 * H)
    devices = [(500.0, 120.0), (1500.0, 300.0), (2900.0, 200.0)]
    for row, col in devices:
        belt.rect(row, col, 200, 100)
        belt.battery(row + 20, col)
    windows = belt.run(Fusion(_settings(), W))
    fusion = Fusion(_settings(), W)
    pieces: list[Job] = []
    for k, (row, _) in enumerate(devices):  # one closed piece round each device, open belt between them
        a, b = int(row) - 228, int(row) + 228
        dets = [BatteryBox(d.cls, d.score, d.x0, d.y0 - a, d.x1, d.y1 - a) for d in belt.batteries
                if a <= d.y0 and d.y1 <= b]
        got = fusion.add_piece(a, belt.mask[a:b].astype(bool), dets, belt.counts[a:b], np.zeros(b - a, np.int64), k,
                               own=(a, b), detect=(a, b), closed=True)
        assert len(got) == 1  # its job at once: nothing later can join it
        pieces += got
    assert len(windows) == len(pieces) == 3
    for w, p in zip(windows, pieces, strict=True):
        assert np.allclose(belt_position_mm(w, CPM), belt_position_mm(p, CPM), atol=1e-6)
    assert fusion.restart_row == 2900 + 228  # nothing open: a restart need not see these rows again


def test_a_battery_seen_as_several_overlapping_boxes_is_drawn_once_with_its_best_score() -> None:
    boxes = [BatteryBox(2, 0.47, 10, 10, 50, 50), BatteryBox(2, 0.60, 12, 8, 52, 48),
             BatteryBox(3, 0.33, 5, 5, 55, 60), BatteryBox(1, 0.40, 100, 10, 140, 50)]
    kept = distinct_batteries(boxes)
    assert [(b.cls, b.score) for b in kept] == [(2, 0.60), (1, 0.40)]
    assert distinct_batteries([]) == []


def test_a_watch_whose_other_strap_stub_was_cut_off_is_gripped_at_its_face_and_a_power_bank_still_at_its_centre(
) -> None:
    """The segmenter's contact output can cut a watch's strap stub off at its lug, as if it were another
    device: what is left is the face and one stub, and its rectangle's centre lies half a stub off the face.
    The body of ``body_core_share`` leaves the stub out (it is half as wide as the face)."""
    belt = Belt(3000)
    _disk(belt.mask, 1300, 250, 50)  # the face, 40 mm across
    belt.mask[1350:1415, 225:276] = 1  # one lug and strap stub, 20 mm wide, 26 mm long; the other cut off
    belt.battery(1290.0, 250.0, size=30.0, cls=2)
    (job,) = belt.run(Fusion(_settings(body_core_share=0.6), W))
    s, y = belt_position_mm(job, CPM)
    assert math.hypot(s - _truth_s(1300.0), y - 250 * PITCH) < 1.5
    (pulled,) = belt.run(Fusion(_settings(), W))  # the rectangle round face and stub
    s, y = belt_position_mm(pulled, CPM)
    assert math.hypot(s - _truth_s(1300.0), y - 250 * PITCH) > 8.0

    bank = Belt(3000)
    bank.rect(1300.0, 250.0, 300.0, 140.0)  # a power bank, 120 × 56 mm, and a cable from its side
    bank.battery(1300.0, 250.0, size=60.0)
    cv2.line(bank.mask, (320, 1300), (420, 1300), 1, 3)
    (job,) = bank.run(Fusion(_settings(body_core_share=0.6), W))
    s, y = belt_position_mm(job, CPM)
    assert math.hypot(s - _truth_s(1300.0), y - 250 * PITCH) < 1.0
    assert job.size_mm == pytest.approx((120.0, 56.0), abs=1.5)


@pytest.mark.parametrize("radius_px", [0.4, 3.0, 6.6, 11.0, 25.0])
def test_a_body_is_the_blob_opened_by_a_euclidean_disk_as_scipy_opens_it(radius_px: float) -> None:
    """``body_of`` opens by distance transforms; scipy's binary opening with the disk as its footprint
    (every pixel whose centre is within the rounded radius) is the independent reference, on a blob with a
    thread, a notch, a fringe and a part thinner than the disk."""
    from scipy import ndimage

    rng = np.random.default_rng(7)
    blob = np.zeros((160, 200), dtype=bool)
    yy, xx = np.mgrid[:160, :200]
    blob |= ((yy - 70) / 45.0) ** 2 + ((xx - 80) / 60.0) ** 2 <= 1.0
    blob[60:68, 130:195] = True  # a cable
    blob[100:150, 20:32] = True  # a strap stub
    blob[30:40, 70:90] = False  # a notch
    blob |= (rng.random(blob.shape) < 0.02) & ndimage.binary_dilation(blob, iterations=2)  # a fringe
    r = round(radius_px)
    got = body_of(blob, radius_px, 0.0)
    if r <= 0:
        assert np.array_equal(got, blob.astype(np.uint8))
        return
    disk = np.hypot(*np.mgrid[-r:r + 1, -r:r + 1]) <= r
    padded = np.pad(blob, r + 1)
    want = ndimage.binary_opening(padded, structure=disk)[r + 1:-r - 1, r + 1:-r - 1]
    assert want.any()
    assert np.array_equal(got.astype(bool), want)
    assert got.dtype == np.uint8


def test_a_body_whose_disk_fits_nowhere_is_the_whole_blob_and_the_share_sets_the_disk() -> None:
    """Nothing survives an opening wider than the blob: the body is the blob. With ``core_share`` the disk's
    radius is that share of the thickest part's half-width (scipy's exact distance transform)."""
    from scipy import ndimage

    line = np.zeros((40, 120), dtype=bool)
    line[18:23, 5:115] = True
    assert np.array_equal(body_of(line, 8.0, 0.0), line.astype(np.uint8))
    blob = line.copy()
    blob[5:36, 10:50] = True  # a block with the line running out of it
    half_width = float(ndimage.distance_transform_edt(np.pad(blob, 1)).max())
    r = round(0.6 * half_width)
    disk = np.hypot(*np.mgrid[-r:r + 1, -r:r + 1]) <= r
    want = ndimage.binary_opening(np.pad(blob, r + 1), structure=disk)[r + 1:-r - 1, r + 1:-r - 1]
    got = body_of(blob, 2.0, 0.6)
    assert np.array_equal(got.astype(bool), want)
    assert not got[20, 60:115].any()  # the line is left out
