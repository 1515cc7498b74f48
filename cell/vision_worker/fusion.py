"""Fusion: device masks and battery detections of overlapping windows → one job per battery device.

Windows overlap by half (DESIGN.md §1), and a device may be longer than half a window (a tablet is 300 mm,
a window 350 mm), so no single window is sure to hold every device whole. The fusion therefore works on a
**strip**: the belt as a continuous band of rows (one row per detector line), into which each window writes
the rows it sees best — its middle half (the first window after a start also its first quarter) — so every
row comes from exactly one window, the one in which it lies farthest from an edge. Battery detections are
taken from every window whose inner three quarters hold their centre, and the same battery seen by two
windows (boxes overlapping by IoU > 0.3) is kept once, with the higher score: a rule by rows alone would
lose a battery whose centre the two windows place a pixel apart on either side of the boundary.

After each window, the strip's mask is split into connected blobs (OpenCV). A blob that does not reach the
strip's newest row is a whole device: its rotated rectangle gives centre, size and angle; a battery
belongs to it when the battery's centre lies on the blob (or within ``battery_tolerance_mm``). A device with
a battery becomes a job — or, where its blob narrows to a neck (``neck_thread_mm``, ``neck_depth_mm``,
:func:`neck_pieces`) or is two convex shapes meeting at a waist (``waist_depth_mm``, :func:`waist_pieces`):
touching devices the segmenter's contact output did not part — one job per piece that holds a battery,
each the rectangle of its body (``neck_core_mm``: a cable lying against it does not pull the grip point).
Its pixels are cleared, and rows no open blob needs are dropped. A battery on no device (the segmenter
missed the device) still becomes a job, centred on the battery: a wasted pick costs less than a battery in
the shredder. A blob still open after ``max_device_length_mm`` is closed as it is
(counted). Every job is compared with the recent jobs (:meth:`Fusion.remember`, also fed with what a
restarted worker finds in the job ring): one within ``merge_distance_mm`` of belt position is the same
device and is not sent again.

**Position** (DESIGN.md §3): a line is triggered by belt travel; when row k's line completed, the strip's
boundary k + 1 was on the scan line. A job carries the encoder count c_k of the row k under the device's
centre, and its centre's belt-frame x at that count, (k + 1 − u)·pitch for the centre's row coordinate u;
y is the column coordinate × pitch — with a fan-beam scanner, where that column's ray is at
``parallax_height_mm`` above the belt (the parallax correction, decision 0022). The controller adds the
belt travel since c_k, so a belt that slowed or stopped in between is followed. The belt position
s = c_k / counts_per_mm − x identifies a device on the belt (used for the merge).

The fusion never reads the clock, raises nothing for odd input (an empty mask, a detection outside the
window) and keeps its buffers between windows.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from cell.io.links.jobs import BATTERY_CLASSES, Battery, Job
from cell.io.links.scanner import FanBeam
from cell.vision_worker.models.boxes import Detection


def detection_rows(rows: int, *, first: bool = False, last: bool = False) -> tuple[int, int]:
    """The window rows [lo, hi) in which the fusion takes a battery detection's centre, for a window of
    ``rows`` rows: its inner three quarters — from its top in the first window of a stream (``first``), to
    its bottom in the last (``last``). A detection nearer an edge sees a battery cut by it; the neighbouring
    window, overlapping by half, holds that battery within its inner three quarters."""
    return (0 if first else rows // 8), (rows if last else rows - rows // 8)


@dataclass(frozen=True)
class FusionSettings:
    """Geometry and thresholds of the fusion (from ``CellConfig.vision`` and the detector)."""

    pitch_mm: float  # belt travel per line = pixel size across (0.4 mm binned)
    counts_per_mm: float
    score_threshold: float
    min_device_area_mm2: float = 300.0
    battery_tolerance_mm: float = 2.0
    merge_distance_mm: float = 15.0
    max_device_length_mm: float = 700.0
    remember_jobs: int = 512
    fan: FanBeam | None = None  # the scanner's fan beam (None: vertical rays)
    parallax_height_mm: float = 0.0  # the height whose parallax a job's grip point is corrected for
    neck_thread_mm: float = 0.0  # cut a battery device's blob at necks thinner than this half-width (0: never)
    neck_depth_mm: float = 0.0  # ... and at necks this much narrower than both sides (0: never)
    neck_core_mm: float = 0.0  # a piece cut off at a neck is at least this wide (half-width); a job's rectangle
    # is fitted to the parts of its blob this wide (0: to the whole blob)
    waist_depth_mm: float = 0.0  # cut a battery device's blob across a waist this deep (0: never; waist_pieces)
    body_core_share: float = 0.0  # a job's rectangle is fitted to the parts this share of the blob's thickest
    # part's half-width wide, where that is more than neck_core_mm (0: neck_core_mm alone; :func:`body_of`)


BatteryBox = Detection
"""A detection in one window: class index, score, box in window pixels (x across, y along rows); the
decoder's own type, so a box is written down once."""


@dataclass
class FusionStats:
    """What the fusion saw."""

    windows: int = 0
    devices: int = 0
    jobs: int = 0
    merged: int = 0  # jobs not sent again: the same device as a recent job
    orphan_batteries: int = 0  # batteries on no device mask, sent as jobs of their own
    late_batteries: int = 0  # batteries on a device already sent (not sent again)
    forced_closed: int = 0  # blobs closed because they were longer than max_device_length_mm
    cut_at_start: int = 0  # blobs that began before the strip did (at a start or restart)
    low_score: int = 0  # detections under the threshold
    neck_cuts: int = 0  # blobs with a battery cut at a neck into pieces (touching devices; :func:`neck_pieces`)
    waist_cuts: int = 0  # ... cut across a waist into two convex pieces (:func:`waist_pieces`)


@dataclass(frozen=True)
class DeviceDecision:
    """What the fusion decided on one device: a job (battery device) or none (battery-free), where it was
    on the belt (``belt_s_mm``: encoder travel, in mm, to its centre; ``belt_y_mm`` across), its box, the
    best battery score and classes it holds, and its centre in strip-global rows and image columns (for a
    crop of the window it closed in)."""

    window_id: int
    job_id: int | None
    acquired_ns: int
    encoder_count: int
    belt_s_mm: float
    belt_y_mm: float
    size_mm: tuple[float, float]
    angle_rad: float
    score: float | None
    classes: tuple[str, ...]
    row: float
    col: float


@dataclass
class _Pending:
    row: float  # centre, strip-global rows
    col: float
    box: BatteryBox  # in global rows: y0/y1 global


@dataclass
class Fusion:
    """The strip of the module docstring; :meth:`add_window` returns the jobs a window completed."""

    settings: FusionSettings
    width_px: int
    next_job_id: int = 1
    stats: FusionStats = field(default_factory=FusionStats)

    def __post_init__(self) -> None:
        s = self.settings
        self.decided: list[DeviceDecision] = []  # every device decided on, in order (:meth:`take_decided`)
        self._cap = max(math.ceil(s.max_device_length_mm / s.pitch_mm) * 2 + 4096, 8192)
        self._mask = np.zeros((self._cap, self.width_px), dtype=np.uint8)
        self._counts = np.zeros(self._cap, dtype=np.int64)
        self._times = np.zeros(self._cap, dtype=np.int64)
        self._start: int | None = None  # global row of strip row 0
        self._end = 0  # global row after the last written one
        self._began = 0  # global row where this strip began (rows before it were never seen)
        self._pending: list[_Pending] = []
        self._recent: deque[tuple[float, float]] = deque(maxlen=s.remember_jobs)
        self._footprints: deque[tuple[float, float, float, float, float]] = deque(maxlen=s.remember_jobs)
        self._min_area_px = s.min_device_area_mm2 / (s.pitch_mm ** 2)
        self._tol_px = s.battery_tolerance_mm / s.pitch_mm
        self._max_rows = math.ceil(s.max_device_length_mm / s.pitch_mm)

    # --- what the worker calls --------------------------------------------------------------------------
    def remember(self, job: Job) -> None:
        """Take ``job`` as already sent (a restarted worker feeds in the job ring's history)."""
        self._recent.append(self._belt_position(job))
        self.next_job_id = max(self.next_job_id, job.job_id + 1)

    def take_decided(self) -> list[DeviceDecision]:
        """The devices decided on since the last call (jobs and battery-free devices alike)."""
        out, self.decided = self.decided, []
        return out

    @property
    def restart_row(self) -> int:
        """The earliest global row a restarted worker must see again so that no device is lost."""
        return self._end if self._start is None else self._start

    def add_window(self, first_row: int, mask: NDArray[np.bool_], detections: list[BatteryBox],
                   encoder_counts: NDArray[np.int64], t_ns: NDArray[np.int64], window_id: int) -> list[Job]:
        """Take one window of a stream of windows overlapping by half (its first global row, device mask,
        detections, per-row encoder counts and times) and return the jobs of the devices it completed: it
        writes its middle half (the first window of a strip also its first quarter) and takes detections
        from its inner three quarters (:func:`detection_rows`)."""
        h = mask.shape[0]
        own0 = self._window_start(first_row, h)
        lo, hi = detection_rows(h, first=own0 == first_row)
        # rows before the next window's inner three quarters will get no more detections
        return self.add_piece(first_row, mask, detections, encoder_counts, t_ns, window_id,
                              own=(own0, first_row + h // 4 + h // 2), detect=(first_row + lo, first_row + hi),
                              settled_row=first_row + h // 2 + h // 8)

    def flush(self, window_id: int, first_row: int, mask: NDArray[np.bool_], detections: list[BatteryBox],
              encoder_counts: NDArray[np.int64], t_ns: NDArray[np.int64]) -> list[Job]:
        """The stream ended with this window: take it to its end, every detection in it, and close every open
        device."""
        h = mask.shape[0]
        return self.add_piece(first_row, mask, detections, encoder_counts, t_ns, window_id,
                              own=(self._window_start(first_row, h), first_row + h),
                              detect=(first_row, first_row + h), closed=True)

    def _window_start(self, first_row: int, rows: int) -> int:
        """The first row a window of ``rows`` at ``first_row`` writes: after the strip's end and its own first
        quarter, or its first row where it begins a strip (the first window, or one after a gap: the strip
        begins again there)."""
        if self._start is None or first_row > self._end:
            if self._start is not None:
                self._pending.clear()
            self._start, self._end, self._began = first_row, first_row, first_row
            return first_row
        return max(self._end, first_row + rows // 4)

    def add_piece(self, first_row: int, mask: NDArray[np.bool_], detections: list[BatteryBox],
                  encoder_counts: NDArray[np.int64], t_ns: NDArray[np.int64], piece_id: int, *,
                  own: tuple[int, int], detect: tuple[float, float], settled_row: int | None = None,
                  closed: bool = False) -> list[Job]:
        """Take one piece of the belt the models saw (its first global row, device mask, detections, per-row
        encoder counts and times) and return the jobs of the devices it completed.

        The piece writes its rows ``own`` = [own0, own1) (global) into the strip and gives the detections whose
        centre lies in ``detect`` = [lo, hi); rows before ``settled_row`` get no more detections from later
        pieces. ``closed``: nothing later joins a blob of this piece (its last rows are open belt, or the
        stream ended): every blob closes. A piece that begins after the strip's end continues the strip
        across open belt: the rows between hold nothing."""
        own0, own1 = own
        self.stats.windows += 1
        if self._start is None:
            self._start, self._end, self._began = own0, own0, min(own0, 0)
        elif own0 > self._end:
            if self._start == self._end:  # nothing open: the strip moves on
                self._start = self._end = own0
            else:
                self._write_open_belt(own0, int(encoder_counts[0]), int(t_ns[0]))
        self._write_rows(first_row, own0, own1, mask, encoder_counts, t_ns)
        self._take_detections(first_row, detections, lo=detect[0], hi=detect[1])
        if closed:
            return self._close(piece_id, final=True, settled_row=self._end)
        return self._close(piece_id, final=False, settled_row=self._end if settled_row is None else settled_row)

    def _take_detections(self, first_row: int, detections: list[BatteryBox], lo: float, hi: float) -> None:
        """Detections whose centre lies in [lo, hi) (global rows); one that overlaps a detection already taken
        from the previous window (IoU > :data:`SAME_BATTERY_IOU`) is the same battery: the higher score stays."""
        for d in detections:
            if d.score < self.settings.score_threshold:
                self.stats.low_score += 1
                continue
            cy = first_row + (d.y0 + d.y1) / 2.0
            if not lo <= cy < hi:
                continue
            box = BatteryBox(d.cls, d.score, d.x0, first_row + d.y0, d.x1, first_row + d.y1)
            new = _Pending(cy, (d.x0 + d.x1) / 2.0, box)
            for i, p in enumerate(self._pending):
                if _iou(p.box, box) > SAME_BATTERY_IOU:
                    if box.score > p.box.score:
                        self._pending[i] = new
                    break
            else:
                self._pending.append(new)

    # --- the strip --------------------------------------------------------------------------------------
    def _write_rows(self, first_row: int, own0: int, own1: int, mask: NDArray[np.bool_],
                    counts: NDArray[np.int64], t_ns: NDArray[np.int64]) -> None:
        assert self._start is not None
        own1 = min(own1, first_row + mask.shape[0])
        if own1 <= own0:
            return
        need = own1 - self._start
        if need > self._cap:  # a blob longer than the strip: close everything first (counted)
            self._drop_to(own0)
            need = own1 - self._start
        a, b = own0 - self._start, own1 - self._start
        self._mask[a:b] = mask[own0 - first_row: own1 - first_row]
        self._counts[a:b] = counts[own0 - first_row: own1 - first_row]
        self._times[a:b] = t_ns[own0 - first_row: own1 - first_row]
        self._end = own1

    def _write_open_belt(self, row: int, count: int, t_ns: int) -> None:
        """Rows from the strip's end to ``row`` hold nothing (open belt no piece covered)."""
        assert self._start is not None
        n = row - self._end
        if self._end + n - self._start > self._cap:
            self._drop_to(self._end)
            self._start = self._end = row
            return
        a = self._end - self._start
        self._mask[a:a + n] = 0
        self._counts[a:a + n] = count
        self._times[a:a + n] = t_ns
        self._end = row

    def _drop_to(self, row: int) -> None:
        assert self._start is not None
        k = min(max(row - self._start, 0), self._end - self._start)
        if k == 0:
            return
        n = self._end - self._start - k
        self._mask[:n] = self._mask[k:k + n]
        self._mask[n:n + k] = 0
        self._counts[:n] = self._counts[k:k + n]
        self._times[:n] = self._times[k:k + n]
        self._start += k
        self._pending = [p for p in self._pending if p.row >= self._start]

    def _close(self, window_id: int, *, final: bool, settled_row: int) -> list[Job]:
        assert self._start is not None
        n = self._end - self._start
        jobs: list[Job] = []
        if n <= 0:
            return jobs
        strip = self._mask[:n]
        count, labels, stats, _ = cv2.connectedComponentsWithStats(strip, connectivity=8)
        open_top = n
        used: set[int] = set()
        for lab in range(1, count):
            x, y, w, h, area = (int(v) for v in stats[lab])
            if area < self._min_area_px:  # cleared within its box: a whole-strip compare per speck costs more
                strip[y:y + h, x:x + w][labels[y:y + h, x:x + w] == lab] = 0
                continue
            reaches_end = y + h >= min(n, settled_row - self._start)
            too_long = h >= self._max_rows
            if reaches_end and not final and not too_long:
                open_top = min(open_top, y)
                continue
            if too_long and reaches_end and not final:
                self.stats.forced_closed += 1
            blob = labels[y:y + h, x:x + w] == lab
            if y == 0 and self._start == self._began and self._began > 0:  # began before a (re)start
                self.stats.cut_at_start += 1
                strip[y:y + h, x:x + w][blob] = 0
                self._claim(blob, x, y, used)
                continue
            self.stats.devices += 1
            jobs += self._device_jobs(blob, x, y, used, window_id)
            strip[y:y + h, x:x + w][blob] = 0
        # batteries nobody claimed whose rows are settled: a device the segmenter missed
        settled = min(self._start + (n if final else open_top), settled_row)
        keep: list[_Pending] = []
        for i, p in enumerate(self._pending):
            if i in used:
                continue
            if p.row < settled - (0 if final else self._tol_px + 1):
                if self._on_sent_device(p):
                    self.stats.late_batteries += 1
                    continue
                self.stats.orphan_batteries += 1
                job = self._orphan_job(p, window_id)
                if job is not None:
                    jobs.append(job)
            else:
                keep.append(p)
        self._pending = keep
        self._drop_to(self._start + open_top if open_top < n else self._end)
        return jobs

    def _claim(self, blob: NDArray[np.bool_], x: int, y: int, used: set[int]) -> list[_Pending]:
        assert self._start is not None
        h, w = blob.shape
        mine = []
        if self._tol_px > 0:
            k = math.ceil(self._tol_px)
            grown = cv2.dilate(blob.astype(np.uint8), np.ones((2 * k + 1, 2 * k + 1), np.uint8)) > 0
        else:
            grown = blob
        for i, p in enumerate(self._pending):
            if i in used:
                continue
            r = math.floor(p.row) - self._start - y
            c = math.floor(p.col) - x
            if 0 <= r < h and 0 <= c < w and grown[r, c]:
                used.add(i)
                mine.append(p)
        return mine

    def _device_jobs(self, blob: NDArray[np.bool_], x: int, y: int, used: set[int], window_id: int) -> list[Job]:
        """The jobs of one closed blob: none without a battery; else one — or, where the blob narrows to a neck
        (:func:`neck_pieces`) or meets itself at a waist (:func:`waist_pieces`: touching devices the segmenter
        left joined; looked for in each piece the necks leave, :func:`cut_waists`), one per piece that holds a
        battery, each centred on its piece."""
        batteries = self._claim(blob, x, y, used)
        if not batteries:
            self._battery_free(blob, x, y, window_id)
            return []
        s = self.settings
        pieces, n = neck_pieces(blob, s.neck_thread_mm / s.pitch_mm, s.neck_depth_mm / s.pitch_mm,
                                s.neck_core_mm / s.pitch_mm)
        if n > 1:
            self.stats.neck_cuts += 1
        pieces, n, waists = cut_waists(pieces, n, s.waist_depth_mm / s.pitch_mm, WAIST_NOTCH_MM / s.pitch_mm)
        self.stats.waist_cuts += waists
        if n == 1:
            job = self._blob_job(blob, x, y, batteries, window_id)
            return [] if job is None else [job]
        assert self._start is not None
        by_piece: dict[int, list[_Pending]] = {}
        for p in batteries:  # a battery belongs to the piece under its centre, else to the nearest piece
            r = min(max(math.floor(p.row) - self._start - y, 0), blob.shape[0] - 1)
            c = min(max(math.floor(p.col) - x, 0), blob.shape[1] - 1)
            k = int(pieces[r, c])
            by_piece.setdefault(k, []).append(p)
        jobs = []
        for k in sorted(by_piece):
            job = self._blob_job(pieces == k, x, y, by_piece[k], window_id)
            if job is not None:
                jobs.append(job)
        return jobs

    def _blob_job(self, blob: NDArray[np.bool_], x: int, y: int, batteries: list[_Pending],
                  window_id: int) -> Job | None:
        """The job of a device whose pixels are ``blob`` (at strip column ``x``, row ``y``): the centre, size
        and angle of the smallest rotated rectangle round its body (:func:`body_of`)."""
        assert self._start is not None
        s = self.settings
        body = body_of(blob, s.neck_core_mm / s.pitch_mm, s.body_core_share)
        contours, _ = cv2.findContours(body, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        pts = np.concatenate(contours).reshape(-1, 2).astype(np.float32)
        (cc, cr), (a, b), _ang = cv2.minAreaRect(pts)
        box = cv2.boxPoints(((cc, cr), (a, b), _ang))
        # centre in global continuous coordinates (pixel i spans [i, i + 1))
        col = x + cc + 0.5
        row = self._start + y + cr + 0.5
        e1, e2 = box[1] - box[0], box[2] - box[1]
        long_v = e1 if np.hypot(*e1) >= np.hypot(*e2) else e2
        length = float(max(np.hypot(*e1), np.hypot(*e2)) + 1.0) * self.settings.pitch_mm
        width = float(min(np.hypot(*e1), np.hypot(*e2)) + 1.0) * self.settings.pitch_mm
        angle = _belt_angle(float(long_v[0]), float(long_v[1]))
        return self._job(row, col, (length, width), angle, batteries, window_id)

    def _orphan_job(self, p: _Pending, window_id: int) -> Job | None:
        b = p.box
        length = (b.y1 - b.y0) * self.settings.pitch_mm
        width = (b.x1 - b.x0) * self.settings.pitch_mm
        size = (max(length, width), min(length, width))
        angle = 0.0 if length >= width else math.pi / 2
        return self._job(p.row, p.col, size, angle, [p], window_id)

    def _job(self, row: float, col: float, size: tuple[float, float], angle: float, batteries: list[_Pending],
             window_id: int) -> Job | None:
        assert self._start is not None
        pitch = self.settings.pitch_mm
        k = min(max(math.floor(row), self._start), self._end - 1)
        count = int(self._counts[k - self._start])
        x = (k + 1 - row) * pitch
        bats = tuple(Battery(BATTERY_CLASSES[p.box.cls] if 0 <= p.box.cls < len(BATTERY_CLASSES) else "other",
                             ((k + 1 - p.row) * pitch, self._belt_y(p.col)),
                             ((p.box.y1 - p.box.y0) * pitch, (p.box.x1 - p.box.x0) * pitch), float(p.box.score))
                     for p in batteries)
        job = Job(self.next_job_id, self.next_job_id, (x, self._belt_y(col)), size, angle, count,
                  int(self._times[k - self._start]), window_id, bats)
        key = self._belt_position(job)
        d = self.settings.merge_distance_mm
        if any(abs(key[0] - s) <= d and abs(key[1] - y) <= d for s, y in self._recent):
            self.stats.merged += 1
            return None
        self._recent.append(key)
        self._footprints.append((key[0], key[1], size[0], size[1], angle))
        self.decided.append(DeviceDecision(window_id, job.job_id, job.acquired_ns, count, key[0], key[1], size,
                                           angle, max(b.confidence for b in bats) if bats else None,
                                           tuple(sorted({b.cls for b in bats})), row, col))
        self.next_job_id += 1
        self.stats.jobs += 1
        return job

    def _battery_free(self, blob: NDArray[np.bool_], x: int, y: int, window_id: int) -> None:
        """Record the decision on a device with no battery: its bounding box's centre and size."""
        assert self._start is not None
        h, w = blob.shape
        pitch = self.settings.pitch_mm
        row, col = self._start + y + 0.5 * h, x + 0.5 * w
        k = min(max(math.floor(row), self._start), self._end - 1)
        count = int(self._counts[k - self._start])
        s = count / self.settings.counts_per_mm - (k + 1 - row) * pitch
        length, width = h * pitch, w * pitch
        self.decided.append(DeviceDecision(window_id, None, int(self._times[k - self._start]), count, s,
                                           self._belt_y(col), (max(length, width), min(length, width)),
                                           0.0 if length >= width else math.pi / 2, None, (), row, col))

    def _on_sent_device(self, p: _Pending) -> bool:
        """True if battery ``p`` lies on the footprint of a device already sent (belt positions, mm)."""
        assert self._start is not None
        k = min(max(math.floor(p.row), self._start), self._end - 1)
        pitch = self.settings.pitch_mm
        s_b = self._counts[k - self._start] / self.settings.counts_per_mm - (k + 1 - p.row) * pitch
        y_b = self._belt_y(p.col)
        tol = self.settings.battery_tolerance_mm
        for s, y, length, width, angle in self._footprints:
            # belt x grows opposite to s: a footprint's axis at angle a has direction (−cos a, sin a) in (s, y)
            ds, dy = s_b - s, y_b - y
            u = -ds * math.cos(angle) + dy * math.sin(angle)
            v = ds * math.sin(angle) + dy * math.cos(angle)
            if abs(u) <= length / 2 + tol and abs(v) <= width / 2 + tol:
                return True
        return False

    def _belt_y(self, col: float) -> float:
        """Across the belt (mm) under image column ``col``: with a fan beam, where that column's ray is at
        ``parallax_height_mm`` above the belt (a device's image is magnified about the central ray and
        pushed away from it by its height: :class:`cell.io.links.scanner.FanBeam`)."""
        y = col * self.settings.pitch_mm
        fan = self.settings.fan
        return y if fan is None else fan.ray_y(y, self.settings.parallax_height_mm)

    def _belt_position(self, job: Job) -> tuple[float, float]:
        return job.encoder_count / self.settings.counts_per_mm - job.centre_mm[0], job.centre_mm[1]


NECK_CONVEX_SOLIDITY = 0.97
"""A blob whose area is at least this share of its convex hull's is taken as convex: it has no neck (the
half-width of a convex shape rises to one peak), and :func:`neck_pieces` does not look."""


def body_of(blob: NDArray[np.bool_], core_px: float, core_share: float) -> NDArray[np.uint8]:
    """A device's body, whose rotated rectangle gives its job: ``blob`` opened by a disk of radius the larger
    of ``core_px`` and ``core_share`` × the half-width of its thickest part (the largest distance from
    inside to its edge), so that parts narrower than that — a cable lying against it, a charger's prongs, a
    fringe of the mask, a watch's strap stub that the segmenter's contact cut off the other lug — do not
    pull the grip point; the whole blob where nothing survives the opening. uint8, 1 on the body.

    The disk is Euclidean (every pixel whose centre lies within the radius, rounded to whole pixels), and the
    opening is two exact distance transforms: the pixels farther than the radius from the blob's edge are
    the centres of disks that fit inside it, and the body is every pixel within the radius of one of them.
    That costs the same whatever the radius (a structuring element of that size cost seconds a belt)."""
    whole = blob.astype(np.uint8)
    if not whole.any():
        return whole
    inside = cv2.distanceTransform(np.pad(whole, 1), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    r_px = max(core_px, core_share * float(inside.max())) if core_share > 0.0 else core_px
    r = round(r_px)
    if r <= 0:
        return whole
    # squared distances of whole pixels are whole numbers: half a unit apart from the radius's square
    r2 = r * r + 0.5
    centres = (inside * inside > r2).astype(np.uint8)
    if not centres.any():
        return whole
    reach = cv2.distanceTransform(1 - centres, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.ascontiguousarray((reach * reach <= r2)[1:-1, 1:-1].astype(np.uint8))


def neck_pieces(blob: NDArray[np.bool_], thread_px: float, depth_px: float, core_px: float
                ) -> tuple[NDArray[np.int32], int]:
    """``blob`` (one 8-connected device mask) cut at its necks: (labels, n), labels 1..n on the blob's pixels
    and 0 elsewhere; n = 1 (the blob whole) where it has none.

    The half-width of the blob at a pixel is its distance to the belt (a distance transform). *Cores* are
    parts where the half-width reaches ``core_px``. Two cores are joined by a *neck* when every path between
    them narrows to a half-width under ``thread_px`` (a thread: a plug on its cable lying against a power
    bank), or to one at least ``depth_px`` below each core's widest point (a watch strap resting on a
    charger; a watch's own lugs are not that much narrower than its straps). The cores are the components
    of {half-width ≥ t} at the lowest level t (in steps of a pixel) at which two or more of them qualify;
    every other pixel of the blob goes to its nearest core. A convex blob (:data:`NECK_CONVEX_SOLIDITY`)
    has no neck and is not searched. Thin ends (a cable, a strap's tip, a charger's prongs) have no core
    of their own and stay with the piece they hang on. ``thread_px`` ≤ 0 and ``depth_px`` ≤ 0: never cut.
    Pure: the same blob gives the same pieces."""
    whole = blob.astype(np.int32)
    if (thread_px <= 0 and depth_px <= 0) or not blob.any():
        return whole, 1
    u8 = np.pad(blob, 1).astype(np.uint8)  # the belt all round: a blob at the crop's edge ends there
    contours, _ = cv2.findContours(u8, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    hull = cv2.contourArea(cv2.convexHull(np.concatenate(contours)))
    if hull <= 0 or float(blob.sum()) >= NECK_CONVEX_SOLIDITY * hull:
        return whole, 1
    dist = cv2.distanceTransform(u8, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    peak = float(dist.max())
    deep = depth_px if depth_px > 0 else math.inf
    t = 1.0
    while (t <= thread_px or t + deep <= peak) and t <= peak:
        need = core_px if t <= thread_px else max(core_px, t + deep)
        n, lab = cv2.connectedComponents((dist >= t).astype(np.uint8), connectivity=8)
        if n > 2:
            tops = np.zeros(n, dtype=np.float32)
            np.maximum.at(tops, lab.ravel().astype(np.intp), dist.ravel())
            cores = [k for k in range(1, n) if tops[k] >= need]
            if len(cores) >= 2:
                markers = np.zeros_like(lab)
                for i, k in enumerate(cores, start=1):
                    markers[lab == k] = i
                from scipy import ndimage

                nearest = ndimage.distance_transform_edt(markers == 0, return_distances=False, return_indices=True)
                pieces: NDArray[np.int32] = np.where(blob, markers[nearest[0], nearest[1]], 0).astype(np.int32)
                return pieces, len(cores)
        t += 1.0
    return whole, 1


WAIST_NOTCH_MM = 3.0
"""The shallower of a waist's two concavities is at least this deep: less is the fringe of a mask."""

WAIST_PIECE_SOLIDITY = 0.90
"""A blob is cut across a waist only where both pieces are at least this convex (outline area / convex hull
area): two convex devices that touch, not one device with a notch (a watch whose strap meets its face)."""

WAIST_CHORD_INSIDE = 0.9
"""... and where at least this share of the cut lies on the blob (a chord across belt is no waist)."""

_WAIST_CONCAVITIES = 6  # the deepest concavities paired


def _outline_solidity(blob: NDArray[np.bool_]) -> float:
    """Area inside the outer outline of ``blob`` (its holes, a bracket's, count in) over its convex hull's."""
    contours, _ = cv2.findContours(np.pad(blob, 1).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return 1.0
    hull = cv2.contourArea(cv2.convexHull(np.concatenate(contours)))
    return sum(cv2.contourArea(c) for c in contours) / hull if hull > 0 else 1.0


def waist_pieces(blob: NDArray[np.bool_], depth_px: float, notch_px: float) -> tuple[NDArray[np.int32], int]:
    """``blob`` (one 8-connected device mask) cut across its waist: (labels, n), labels 1..n on the blob's
    pixels and 0 elsewhere; n = 1 (the blob whole) where it has none.

    Two convex devices that touch side to side (a key fob against a bracket, a loose cell against a vape)
    make one blob whose outline has two concavities facing each other, and no neck where the contact is as
    wide as the thinner device. The concavities are the outline's convexity defects; a *waist* is a pair of
    them, the deeper at least ``depth_px`` deep and the other at least ``notch_px``, whose chord lies on the
    blob (:data:`WAIST_CHORD_INSIDE`) and cuts it into two pieces each at least
    :data:`WAIST_PIECE_SOLIDITY` convex. Of several waists the one whose less convex piece is the more
    convex is cut; the chord's pixels go to the nearer piece. One device with a notch (a watch whose strap
    meets its face) leaves a piece as concave as itself and is not cut; nor is a convex blob
    (:data:`NECK_CONVEX_SOLIDITY`). ``depth_px`` ≤ 0: never cut. Pure: the same blob gives the same pieces."""
    whole = blob.astype(np.int32)
    if depth_px <= 0 or not blob.any():
        return whole, 1
    u8 = np.pad(blob, 1).astype(np.uint8)
    contours, _ = cv2.findContours(u8, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    outline = max(contours, key=len)
    if len(outline) < 8 or _outline_solidity(blob) >= NECK_CONVEX_SOLIDITY:
        return whole, 1
    hull = np.sort(cv2.convexHull(outline, returnPoints=False).ravel())  # sorted: convexityDefects wants order
    if len(hull) < 3:
        return whole, 1
    order = hull.reshape(-1, 1).astype(np.int32)
    defects: NDArray[np.integer[Any] | np.floating[Any]] | None = cv2.convexityDefects(outline, order)
    if defects is None:  # OpenCV's answer where the outline has no concavity
        return whole, 1
    deep = sorted(((float(d[3]) / 256.0, int(d[2])) for d in defects.reshape(-1, 4)
                   if float(d[3]) / 256.0 >= notch_px), reverse=True)[:_WAIST_CONCAVITIES]
    best: tuple[float, NDArray[np.int32]] | None = None
    from scipy import ndimage

    for i, (d1, f1) in enumerate(deep):
        if d1 < depth_px:
            break
        for _d2, f2 in deep[i + 1:]:
            a = (int(outline[f1][0][0]) - 1, int(outline[f1][0][1]) - 1)  # back to the blob's own coordinates
            b = (int(outline[f2][0][0]) - 1, int(outline[f2][0][1]) - 1)
            steps = max(abs(a[0] - b[0]), abs(a[1] - b[1]), 1)
            cols = np.clip(np.rint(np.linspace(a[0], b[0], steps + 1)).astype(np.intp), 0, blob.shape[1] - 1)
            rows = np.clip(np.rint(np.linspace(a[1], b[1], steps + 1)).astype(np.intp), 0, blob.shape[0] - 1)
            if float(blob[rows, cols].mean()) < WAIST_CHORD_INSIDE:
                continue
            cut = blob.astype(np.uint8)
            cv2.line(cut, a, b, 0, 3)
            n, lab, stats, _ = cv2.connectedComponentsWithStats(cut, connectivity=8)
            if n < 3:
                continue
            two = 1 + np.argsort(-stats[1:, cv2.CC_STAT_AREA])[:2]
            markers = np.where(lab == two[0], 1, np.where(lab == two[1], 2, 0)).astype(np.int32)
            nearest = ndimage.distance_transform_edt(markers == 0, return_distances=False, return_indices=True)
            pieces: NDArray[np.int32] = np.where(blob, markers[nearest[0], nearest[1]], 0).astype(np.int32)
            worst = min(_outline_solidity(pieces == 1), _outline_solidity(pieces == 2))
            if worst >= WAIST_PIECE_SOLIDITY and (best is None or worst > best[0]):
                best = (worst, pieces)
    return (whole, 1) if best is None else (best[1], 2)


def cut_waists(labels: NDArray[np.int32], n: int, depth_px: float, notch_px: float
               ) -> tuple[NDArray[np.int32], int, int]:
    """Each of the ``n`` pieces of ``labels`` (1..n; 0 off the blob) cut across its waist
    (:func:`waist_pieces`), so that touching devices the neck rule left joined in one piece are parted too:
    (labels, pieces, waists cut), the second piece of a cut numbered after the others. Pure."""
    out, count, cuts = labels, n, 0
    for k in range(1, n + 1):
        piece = labels == k
        halves, m = waist_pieces(piece, depth_px, notch_px)
        if m > 1:
            if cuts == 0:
                out = labels.copy()
            count += 1
            cuts += 1
            out[piece & (halves == 2)] = count
    return out, count, cuts


SAME_BATTERY_IOU = 0.3
"""Two detections whose boxes overlap by more than this IoU are one battery (the higher score stays)."""


def distinct_batteries(boxes: list[BatteryBox]) -> list[BatteryBox]:
    """One box per battery, as the fusion keeps them: of boxes overlapping by IoU > :data:`SAME_BATTERY_IOU`,
    the one with the highest score (for drawing a window: the detector gives a battery several boxes)."""
    kept: list[BatteryBox] = []
    for b in sorted(boxes, key=lambda d: -d.score):
        if all(_iou(b, k) <= SAME_BATTERY_IOU for k in kept):
            kept.append(b)
    return kept


def _iou(a: BatteryBox, b: BatteryBox) -> float:
    iw = min(a.x1, b.x1) - max(a.x0, b.x0)
    ih = min(a.y1, b.y1) - max(a.y0, b.y0)
    if iw <= 0 or ih <= 0:
        return 0.0
    inter = iw * ih
    return inter / ((a.x1 - a.x0) * (a.y1 - a.y0) + (b.x1 - b.x0) * (b.y1 - b.y0) - inter)


def _belt_angle(d_col: float, d_row: float) -> float:
    """The belt-frame angle of an image direction (columns → +y, rows → −x), folded into (−π/2, π/2]."""
    a = math.atan2(d_col, -d_row)
    while a <= -math.pi / 2:
        a += math.pi
    while a > math.pi / 2:
        a -= math.pi
    return a


def belt_position_mm(job: Job, counts_per_mm: float) -> tuple[float, float]:
    """Where on the belt a job's device is: belt travel when its centre crossed the scan line, and y."""
    return job.encoder_count / counts_per_mm - job.centre_mm[0], job.centre_mm[1]
