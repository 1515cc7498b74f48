"""The vision worker's pipeline, line in → jobs out: acquisition → cutting → models → fusion → belt-frame position.

The acquisition gives bands of 64 rows; the cutter (:mod:`cell.vision_worker.cutting`) cuts the belt into
pieces at open belt, each row seen by the networks once (chunks overlapping by half only where devices lie
end to end for longer than a window); each piece goes through the models and into the fusion.

:class:`VisionPipeline` is the whole per-line path with no I/O and no clock: the worker process
(:mod:`cell.vision_worker.worker`) feeds it lines from a line source and hands its jobs to the job ring or
the WebSocket link; tests and benchmarks feed it the twin's lines directly.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cell.config import CellConfig
from cell.io.links.jobs import Job
from cell.io.links.lines import Line
from cell.io.links.scanner import FanBeam
from cell.vision_worker.acquisition import Calibration, Window, acquisition_for, window_rows
from cell.vision_worker.cutting import BeltCutter, Cutting, Piece
from cell.vision_worker.fusion import BatteryBox, DeviceDecision, Fusion, FusionSettings
from cell.vision_worker.inference import WindowModels
from cell.vision_worker.models.regions import BLOCK_PX, open_belt_skip


@dataclass
class PipelineStats:
    """Time spent per stage (seconds of the process's own CPU-bound work, measured by perf_counter);
    ``windows``: the pieces the models ran on (:mod:`.cutting`), ``bands``: the bands cut so far."""

    lines: int = 0
    rows: int = 0
    bands: int = 0
    windows: int = 0
    jobs: int = 0
    acquisition_s: float = 0.0
    cutting_s: float = 0.0
    models_s: float = 0.0
    fusion_s: float = 0.0
    window_ms: list[float] = field(default_factory=list)
    seen_share: float = 1.0  # of the belt's pixels, the share the networks ran on

    def as_dict(self) -> dict[str, Any]:
        """JSON-able figures."""
        return {k: v for k, v in self.__dict__.items() if k != "window_ms"}


class VisionPipeline:
    """Lines in, jobs out (see the module docstring).

    ``history``: jobs already sent (a restarted worker reads them from the job ring) — the same devices
    are not sent again. ``cutting``: how the belt is cut into pieces (default: the configured window and
    ``[vision]``'s open-belt settings, :meth:`Cutting.of`).
    """

    def __init__(self, cfg: CellConfig, calibration: Calibration, models: WindowModels, *, score_threshold: float,
                 history: Sequence[Job] = (),
                 on_window: Callable[[Window, list[BatteryBox], NDArray[np.bool_], list[Job]], None] | None = None,
                 on_decisions: Callable[[list[tuple[DeviceDecision, bytes | None]]], None] | None = None,
                 crop_px: int = 64, cutting: Cutting | None = None) -> None:
        det = cfg.detector
        binned_pixels = det.binned_pixels
        if calibration.pixels % binned_pixels:
            raise ValueError(f"a calibration of {calibration.pixels} pixels does not bin to {binned_pixels}")
        binning = calibration.pixels // binned_pixels
        pitch = det.binned_pixel_mm
        self.cfg = cfg
        self.acquisition = acquisition_for(cfg, calibration, binning=binning, band_rows=BLOCK_PX)
        self.cutter = BeltCutter(cutting or Cutting.of(window_rows(cfg), open_belt_skip(cfg.vision),
                                                       cfg.detector.window_overlap))
        v = cfg.vision
        self.fusion = Fusion(FusionSettings(pitch, cfg.belt.encoder_counts_per_mm, score_threshold,
                                            v.min_device_area_mm2, v.battery_tolerance_mm, v.merge_distance_mm,
                                            v.max_device_length_mm, fan=FanBeam.from_config(det),
                                            parallax_height_mm=v.parallax_height_mm,
                                            neck_thread_mm=v.neck_thread_mm, neck_depth_mm=v.neck_depth_mm,
                                            neck_core_mm=v.neck_core_mm, waist_depth_mm=v.waist_depth_mm,
                                            body_core_share=v.body_core_share),
                             binned_pixels)
        for job in history:
            self.fusion.remember(job)
        self.models = models
        self.on_window = on_window
        self.on_decisions = on_decisions
        self.crop_px = crop_px
        self._windows: deque[Window] = deque(maxlen=4)  # the last windows, for the crops of the devices they close
        self.binning = binning
        self.stats = PipelineStats()
        self._line0: int | None = None
        self._width_px = binned_pixels

    @property
    def restart_line(self) -> int:
        """The detector line a restarted worker must begin at so that no device is lost: the earliest row of
        a device not yet sent, or of the piece still to come (the first line this pipeline saw until it has
        cut a band)."""
        if self._line0 is None:
            return 0
        if not self.stats.bands:
            return self._line0
        row = self.cutter.restart_row
        if self.stats.windows:
            row = min(row, self.fusion.restart_row)
        return self._line0 + row * self.binning

    def push(self, line: Line) -> list[Job]:
        """Take one detector line; the jobs it completed (usually none)."""
        return self.push_lines([line])

    def push_lines(self, lines: Sequence[Line]) -> list[Job]:
        """Take detector lines, in order, at once (what the worker found waiting: cheaper per line than one
        by one, :meth:`Acquisition.push_lines`); the jobs they completed."""
        if not lines:
            return []
        if self._line0 is None:
            self._line0 = lines[0].line_index
        self.stats.lines += len(lines)
        t0 = time.perf_counter()
        bands = self.acquisition.push_lines([(ln.he, ln.te, ln.line_index, ln.encoder_count, ln.t_ns)
                                             for ln in lines])
        self.stats.acquisition_s += time.perf_counter() - t0
        jobs: list[Job] = []
        for band in bands:
            t0 = time.perf_counter()
            pieces = self.cutter.push(band)
            self.stats.cutting_s += time.perf_counter() - t0
            jobs += self._pieces(pieces, band)
        return jobs

    def finish(self) -> list[Job]:
        """The stream ended: the rows no band holds yet and the open piece, every device in it closed."""
        tail = self.acquisition.tail()
        t0 = time.perf_counter()
        pieces = self.cutter.finish(tail)
        self.stats.cutting_s += time.perf_counter() - t0
        return self._pieces(pieces, tail)

    def _pieces(self, pieces: list[Piece], band: Window | None) -> list[Job]:
        if band is not None:
            self.stats.bands += 1
            self.stats.rows += band.image.shape[0]
        jobs: list[Job] = []
        for p in pieces:
            jobs += self._piece(p)
        return jobs

    def _piece(self, p: Piece) -> list[Job]:
        w = p.window
        t0 = time.perf_counter()
        boxes, mask = self.models.run(w.image)
        t1 = time.perf_counter()
        jobs = self.fusion.add_piece(w.first_row, mask, boxes, w.encoder_counts, w.t_ns, w.index, own=p.own,
                                     detect=p.detect, settled_row=p.settled_row, closed=p.closed)
        self.stats.windows += 1
        t2 = time.perf_counter()
        self.stats.models_s += t1 - t0
        self.stats.seen_share = self.models.stats.seen_px / max(1, self.stats.rows * self._width_px)
        self.stats.fusion_s += t2 - t1
        self.stats.window_ms.append(1e3 * (t2 - t0))
        del self.stats.window_ms[:-1000]
        self.stats.jobs += len(jobs)
        if self.on_window is not None:
            self.on_window(w, boxes, mask, jobs)
        self._windows.append(w)
        decided = self.fusion.take_decided()
        if self.on_decisions is not None and decided:
            self.on_decisions([(d, device_crop(self._windows, d.row, d.col, self.crop_px)) for d in decided])
        return jobs


def device_crop(windows: Sequence[Window], row: float, col: float, size_px: int) -> bytes | None:
    """A ``size_px`` square of the first 8-bit channel round (``row``, ``col``) — strip-global row, image
    column — as PNG bytes, from the window of ``windows`` whose rows hold the centre nearest their middle, cut
    to that window; None when no window holds the centre or size is 0."""
    import cv2

    held = [w for w in windows if 0 <= round(row) - w.first_row < w.image.shape[0]]
    if size_px <= 0 or not held:
        return None
    w = min(held, key=lambda w: abs(row - w.first_row - 0.5 * w.image.shape[0]))
    r = round(row) - w.first_row
    c = round(col)
    rows, cols = w.image.shape[:2]
    if not (0 <= r < rows and 0 <= c < cols):
        return None
    h = size_px // 2
    crop = np.ascontiguousarray(w.image[max(0, r - h):r + h, max(0, c - h):c + h, 0])
    ok, png = cv2.imencode(".png", crop)
    return bytes(png.tobytes()) if ok else None
