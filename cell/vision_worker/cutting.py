"""Cutting the belt: bands of rows in, the pieces the models run on out — each part of the belt seen once.

Windows that overlap by half send every row through the networks twice, and a device's job waits until a
window holds the device's end in its middle half: a quarter to three quarters of a window (0.25–0.75 s at
0.35 m/s) after its last line (issue #20). Most of a belt is open belt between devices, and the networks are
fully convolutional, so the worker cuts the belt where nothing lies instead:

* The acquisition gives **bands** of :data:`~cell.vision_worker.models.regions.BLOCK_PX` rows, on the grid of
  the stream's first row. A band holds something when one of its 64-pixel blocks does
  (:func:`~cell.vision_worker.models.regions.occupied_blocks`).
* A run of bands that hold something, with ``margin_bands`` of open belt before and after it, is a
  **segment**. A segment is cut off as one **closed piece** as soon as its trailing margin has come: nothing
  that comes later can touch it, so the fusion closes every device in it at once. The networks see each of
  its rows once, and a device's job waits for its last band and the margin only (about 150–220 ms at
  0.35 m/s with the default margin of 128 rows).
* A segment longer than ``max_rows`` (devices touching end to end, or skipping off, where every band counts
  as holding something) is cut into **chunks** of ``max_rows`` rows that overlap by half (``[detector]
  window_overlap``), as windows do: a chunk writes its rows from where the chunk before stopped down to a
  margin above its own end, and gives the detections of its inner three quarters
  (:func:`~cell.vision_worker.fusion.detection_rows`); the segment's last piece runs from where the next
  chunk would begin to the segment's end and is closed.

The cutter only decides; it copies the bands of the open segment into each piece's image and never reads
the clock.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from cell.vision_worker.acquisition import Window
from cell.vision_worker.fusion import detection_rows
from cell.vision_worker.models.regions import BLOCK_PX, OpenBeltSkip, occupied_blocks


@dataclass(frozen=True)
class Piece:
    """A part of the belt for the models and the fusion: its rows as a :class:`Window` (``window.index`` is
    the piece's number), the rows it writes into the fusion's strip (``own``), the rows whose detections
    it gives (``detect``), the row before which no later piece gives detections (``settled_row``) and
    whether every device in it is complete (``closed``); all rows global (from the stream's first)."""

    window: Window
    own: tuple[int, int]
    detect: tuple[int, int]
    settled_row: int
    closed: bool


@dataclass(frozen=True)
class Cutting:
    """How the belt is cut (:class:`BeltCutter`): ``margin_bands`` of open belt kept before and after what a
    segment holds, the longest piece ``max_rows`` (a multiple of two bands), and ``skip`` — what holds
    something (None: every band, so the whole belt goes in chunks of ``max_rows``)."""

    margin_bands: int
    max_rows: int
    skip: OpenBeltSkip | None
    stride_rows: int = 0  # from one chunk to the next (a multiple of a band); 0: half of max_rows

    def __post_init__(self) -> None:
        if self.margin_bands < 0:
            raise ValueError(f"margin_bands must be ≥ 0, not {self.margin_bands}")
        if self.max_rows < 4 * BLOCK_PX or self.max_rows % (2 * BLOCK_PX):
            raise ValueError(f"max_rows must be a multiple of {2 * BLOCK_PX} rows, at least {4 * BLOCK_PX}: "
                             f"not {self.max_rows}")
        top = self.max_rows - 2 * self.context_rows
        if self.stride % BLOCK_PX or not BLOCK_PX <= self.stride <= top:
            raise ValueError(f"stride_rows must be a multiple of {BLOCK_PX} rows from {BLOCK_PX} to {top} (a chunk "
                             f"keeps a context above and below what it writes): not {self.stride}")

    @property
    def stride(self) -> int:
        """Rows from one chunk to the next."""
        return self.stride_rows or self.max_rows // 2

    @property
    def context_rows(self) -> int:
        """Rows a chunk keeps below the rows it writes: one margin, at least a band."""
        return max(self.margin_bands, 1) * BLOCK_PX

    @classmethod
    def of(cls, window_rows: int, skip: OpenBeltSkip | None, overlap: float = 0.5) -> Cutting:
        """The cutting of a worker whose windows are ``window_rows`` long: pieces of at most that (rounded up
        to two bands), the margin of ``skip`` rounded up to whole bands, chunks that share ``overlap`` of their
        rows with the next one (``[detector] window_overlap``; the stride rounded to whole bands and kept
        where a chunk still has its context above and below what it writes)."""
        step = 2 * BLOCK_PX
        margin = 0 if skip is None else -(-skip.margin_px // BLOCK_PX)
        rows = max(4 * BLOCK_PX, -(-window_rows // step) * step)
        top = rows - 2 * max(margin, 1) * BLOCK_PX
        stride = min(top, max(BLOCK_PX, round(rows * (1.0 - overlap) / BLOCK_PX) * BLOCK_PX))
        return cls(margin, rows, skip, stride)


class BeltCutter:
    """Bands in, pieces out (see the module docstring)."""

    def __init__(self, cutting: Cutting) -> None:
        self.cutting = cutting
        self._bands: deque[Window] = deque()  # the open segment's bands from its current chunk, or the margin
        self._band = 0  # number of the next band (its first row: band · BLOCK_PX)
        self._open: int | None = None  # first band of the open segment
        self._chunk: int | None = None  # first band of the segment's current chunk (its first piece's, if none)
        self._chunked = False  # the open segment has been cut into chunks
        self._own_to = 0  # global row to which the pieces so far write the strip
        self._last_held = -1  # last band that held something
        self._pieces = 0

    @property
    def restart_row(self) -> int:
        """The earliest global row a restarted worker must see again for the pieces still to come: the open
        segment's first row, or (with none open) the margin before the next band."""
        if self._open is not None:
            return (self._chunk if self._chunk is not None else self._open) * BLOCK_PX
        return max(0, self._band - self.cutting.margin_bands) * BLOCK_PX

    def push(self, band: Window) -> list[Piece]:
        """Take the next band (``BLOCK_PX`` rows); the pieces it completed."""
        c = self.cutting
        b = self._take(band)
        if self._open is None:
            while len(self._bands) > c.margin_bands:  # keep the margin a segment that begins next needs
                self._bands.popleft()
            return []
        if b - self._last_held >= max(c.margin_bands, 1):
            return [self._closed(end_band=self._last_held + c.margin_bands + 1)]
        if (b + 1 - self._chunk_band) * BLOCK_PX >= c.max_rows:
            return [self._chunk_piece()]
        return []

    def finish(self, tail: Window | None = None) -> list[Piece]:
        """The stream ended (``tail``: its last rows, fewer than a band): the open segment, if any, as a
        closed piece."""
        if tail is not None:
            self._take(tail)
        if self._open is None:
            return []
        return [self._closed(end_band=self._band)]

    def _take(self, band: Window) -> int:
        """Keep ``band``, open a segment where it holds something; its number."""
        c = self.cutting
        b = self._band
        self._band += 1
        self._bands.append(band)
        if c.skip is None or bool(occupied_blocks(band.image, c.skip).any()):
            self._last_held = b
            if self._open is None:
                self._open = max(b - c.margin_bands, self._band - len(self._bands))
                self._chunk = self._open
                self._chunked = False
        return b

    @property
    def _chunk_band(self) -> int:
        assert self._chunk is not None
        return self._chunk

    def _rows(self, first_band: int, end_band: int) -> Window:
        """The bands [first_band, end_band) (all held) as one window."""
        bands = [w for w in self._bands if first_band * BLOCK_PX <= w.first_row < end_band * BLOCK_PX]
        first = bands[0].first_row
        w = Window(self._pieces, first, np.concatenate([x.t_he for x in bands]),
                   np.concatenate([x.t_te for x in bands]), np.concatenate([x.image for x in bands]),
                   np.concatenate([x.encoder_counts for x in bands]), np.concatenate([x.t_ns for x in bands]),
                   np.concatenate([x.filled_rows for x in bands]))
        self._pieces += 1
        return w

    def _closed(self, end_band: int) -> Piece:
        """The open segment from its current chunk to ``end_band`` as its last piece; the segment closes."""
        first = self._chunk_band
        end = min(end_band, self._band)
        w = self._rows(first, end)
        rows = w.image.shape[0]
        if self._chunked:  # after a chunk: from where it stopped writing, detections from the inner rows on
            lo = w.first_row + detection_rows(self.cutting.max_rows)[0]
            own = (self._own_to, w.first_row + rows)
        else:  # its leading margin may be the last piece's trailing one: written and searched once
            lo = max(w.first_row, self._own_to)
            own = (lo, w.first_row + rows)
        self._own_to = own[1]
        self._open = self._chunk = None
        self._chunked = False
        while len(self._bands) > self.cutting.margin_bands:
            self._bands.popleft()
        return Piece(w, own, (lo, w.first_row + rows), w.first_row + rows, True)

    def _chunk_piece(self) -> Piece:
        """The segment's current chunk (``max_rows``) as a window of overlapping windows; the next chunk
        begins a stride later."""
        n = self.cutting.max_rows
        first = self._chunk_band
        w = self._rows(first, first + n // BLOCK_PX)
        start = w.first_row
        lo, hi = detection_rows(n, first=not self._chunked)
        own = (max(start, self._own_to), start + n - self.cutting.context_rows)
        lo = max(start + lo, self._own_to) if not self._chunked else start + lo
        self._own_to = own[1]
        self._chunked = True
        self._chunk = first + self.cutting.stride // BLOCK_PX
        while self._bands and self._bands[0].first_row < self._chunk * BLOCK_PX:
            self._bands.popleft()
        return Piece(w, own, (lo, start + hi), own[1], False)
