"""Cutting the belt into pieces at open belt: every row the networks must see is seen, once where devices lie
apart, and a device's piece comes as soon as its trailing margin has."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from cell.vision_worker.acquisition import Acquisition, Calibration, Window
from cell.vision_worker.cutting import BeltCutter, Cutting, Piece
from cell.vision_worker.models.regions import BLOCK_PX, OpenBeltSkip

W = 640  # pixels across
SKIP = OpenBeltSkip(level=2.0, min_cells=2, margin_px=128)


def _belt(rows: int, devices: list[tuple[int, int, int, int]]) -> np.ndarray:
    """An 8-bit belt of open belt (255) with dark rectangles (row0, row1, col0, col1)."""
    img = np.full((rows, W, 3), 255, np.uint8)
    for r0, r1, c0, c1 in devices:
        img[r0:r1, c0:c1] = 90
    return img


def _bands(img: np.ndarray) -> list[Window]:
    out = []
    for k, r in enumerate(range(0, img.shape[0], BLOCK_PX)):
        part = img[r:r + BLOCK_PX]
        n = part.shape[0]
        t = np.ones((n, W), np.float32)
        out.append(Window(k, r, t, t, part, np.arange(r, r + n, dtype=np.int64) * 10,
                          np.arange(r, r + n, dtype=np.int64), np.zeros(n, bool)))
    return out


def _cut(img: np.ndarray, cutting: Cutting) -> list[tuple[int, Piece]]:
    """Every piece with the number of bands pushed when it came."""
    cutter = BeltCutter(cutting)
    out: list[tuple[int, Piece]] = []
    bands = _bands(img)
    for k, band in enumerate(bands):
        out += [(k + 1, p) for p in cutter.push(band)]
    out += [(len(bands), p) for p in cutter.finish()]
    return out


def _check_owned_once(pieces: list[Piece]) -> None:
    """Own ranges follow each other without overlap and each lies in its piece's rows; images match rows."""
    last = 0
    for p in pieces:
        w = p.window
        assert w.image.shape[0] == len(w.encoder_counts) == len(w.t_ns)
        assert np.array_equal(w.encoder_counts, np.arange(w.first_row, w.first_row + w.image.shape[0]) * 10)
        assert w.first_row <= p.own[0] < p.own[1] <= w.first_row + w.image.shape[0]
        assert p.own[0] >= last
        last = p.own[1]


def test_devices_lying_apart_are_each_one_closed_piece_seen_once_and_cut_off_one_margin_after_their_end() -> None:
    devices = [(300, 500, 40, 200), (1100, 1400, 300, 600), (2000, 2030, 100, 120)]
    img = _belt(2600, devices)
    cut = _cut(img, Cutting.of(876, SKIP))
    pieces = [p for _, p in cut]
    assert len(pieces) == 3 and all(p.closed for p in pieces)
    _check_owned_once(pieces)
    margin = 2 * BLOCK_PX
    for (r0, r1, _, _), (pushed, p) in zip(devices, cut, strict=True):
        first, end = p.window.first_row, p.window.first_row + p.window.image.shape[0]
        assert first <= r0 - margin + BLOCK_PX and end >= r1 + margin - BLOCK_PX  # the margin round it, whole bands
        assert p.own == (first, end) and p.detect == (first, end)
        assert pushed * BLOCK_PX - r1 <= margin + BLOCK_PX  # out as soon as the trailing margin has come
        assert np.array_equal(p.window.image, img[first:end])
    seen = np.zeros(img.shape[0], bool)
    for p in pieces:
        seen[p.window.first_row:p.window.first_row + p.window.image.shape[0]] = True
    assert not seen[750:900].any() and not seen[1700:1800].any()  # open belt between is never seen


def test_devices_closer_than_the_margin_share_a_piece_and_a_margin_is_never_written_twice() -> None:
    img = _belt(1600, [(300, 420, 40, 200), (470, 600, 300, 500), (900, 1000, 40, 200)])
    pieces = [p for _, p in _cut(img, Cutting.of(876, SKIP))]
    assert len(pieces) == 2  # 50 rows apart: one segment; 300 rows on: the next
    _check_owned_once(pieces)
    a, b = pieces
    assert a.window.first_row <= 300 < 600 <= a.own[1]
    assert b.own[0] == max(a.own[1], b.window.first_row) and b.detect[0] == b.own[0]


def test_a_segment_longer_than_a_piece_goes_in_chunks_overlapping_by_half_and_ends_closed() -> None:
    cutting = Cutting.of(876, SKIP)
    n = cutting.max_rows
    assert n == 896
    img = _belt(4000, [(200, 2600, 100, 300)])  # devices end to end for 2400 rows
    pieces = [p for _, p in _cut(img, cutting)]
    _check_owned_once(pieces)
    chunks, last = pieces[:-1], pieces[-1]
    assert len(chunks) >= 3 and not any(p.closed for p in chunks) and last.closed
    for a, b in itertools.pairwise(chunks):
        assert a.window.image.shape[0] == n and b.window.first_row - a.window.first_row == n // 2
        assert b.own[0] == a.own[1]
        assert a.detect[1] > b.detect[0]  # detections overlap, the fusion keeps one of each battery
        assert b.own[0] - b.window.first_row >= 2 * BLOCK_PX  # context above what a chunk writes
        assert a.window.first_row + n - a.own[1] == 2 * BLOCK_PX  # ... and below it
        assert a.settled_row == a.own[1]
    owned = sum(p.own[1] - p.own[0] for p in pieces)
    assert owned == last.own[1] - pieces[0].own[0] and pieces[0].own[0] <= 200 - 2 * BLOCK_PX + BLOCK_PX
    assert last.own[1] >= 2600


def test_without_open_belt_skipping_the_whole_belt_goes_in_windows_overlapping_by_half() -> None:
    img = _belt(3000, [])
    pieces = [p for _, p in _cut(img, Cutting.of(876, None))]
    _check_owned_once(pieces)
    assert pieces[0].own[0] == 0 and pieces[-1].own[1] == 3000
    assert [p.window.first_row for p in pieces[:-1]] == [k * 448 for k in range(len(pieces) - 1)]


def test_the_last_rows_of_a_stream_close_the_open_segment() -> None:
    img = _belt(700, [(500, 700, 40, 200)])  # the device runs to the end of the stream
    cutter = BeltCutter(Cutting.of(876, SKIP))
    bands = _bands(img)
    assert not [p for b in bands[:-1] for p in cutter.push(b)]
    (piece,) = cutter.finish(bands[-1])  # the last, shorter band as the stream's tail
    assert piece.closed and piece.own[1] == 700


def test_restart_row_never_passes_the_first_row_of_a_piece_still_to_come() -> None:
    img = _belt(2000, [(600, 900, 40, 200)])
    cutter = BeltCutter(Cutting.of(876, SKIP))
    for k, band in enumerate(_bands(img)):
        pieces = cutter.push(band)
        row = cutter.restart_row
        if not pieces and 600 <= (k + 1) * BLOCK_PX <= 900:
            assert row <= 600 - BLOCK_PX
        assert row <= (k + 1) * BLOCK_PX


def test_cutting_refuses_settings_it_cannot_cut_by() -> None:
    with pytest.raises(ValueError):
        Cutting(-1, 896, SKIP)
    with pytest.raises(ValueError):
        Cutting(2, 900, SKIP)
    with pytest.raises(ValueError):
        Cutting(2, 128, SKIP)


def test_bands_that_do_not_overlap_hold_every_row_once_and_the_tail_the_rest() -> None:
    n = 64
    ones = np.ones(n, dtype=np.float32)
    cal = Calibration("t", 0 * ones, 0 * ones, 1000 * ones, 1000 * ones, np.zeros(n, dtype=bool))
    acq = Acquisition(cal, binning=1, window_rows=BLOCK_PX, stride_rows=BLOCK_PX)
    rows = 3 * BLOCK_PX + 10
    bands: list[Window] = []
    for k in range(rows):
        line = np.full(n, 100 + k, dtype=np.uint16)
        bands += acq.push(line, line, k, k, k)
    tail = acq.tail()
    assert tail is not None and acq.tail() is None
    got = np.concatenate([w.t_te[:, 0] for w in [*bands, tail]])
    assert np.allclose(got, (100 + np.arange(rows)) / 1000.0)
    assert [w.first_row for w in bands] == [0, 64, 128] and tail.first_row == 192 and len(tail.t_ns) == 10
    with pytest.raises(ValueError):
        Acquisition(cal, binning=1, window_rows=64, stride_rows=65)


def test_the_configured_overlap_sets_the_chunks_stride_within_what_keeps_their_context() -> None:
    assert Cutting.of(876, SKIP).stride == 448  # half, the default
    assert Cutting.of(876, SKIP, 0.75).stride == 256  # 224 rounded to whole bands
    assert Cutting.of(876, SKIP, 0.25).stride == 640  # 672 would leave less than a margin above the rows it writes
    cutting = Cutting.of(876, SKIP, 0.75)
    pieces = [p for _, p in _cut(_belt(4000, [(200, 2600, 100, 300)]), cutting)]
    _check_owned_once(pieces)
    chunks = [p for p in pieces if not p.closed]
    assert [b.window.first_row - a.window.first_row for a, b in itertools.pairwise(chunks)] == \
        [256] * (len(chunks) - 1)
    assert all(p.own[1] - p.own[0] == 256 for p in chunks[1:])
    with pytest.raises(ValueError):
        Cutting(2, 896, SKIP, stride_rows=700)
