"""Acquisition: calibration, normalisation, binning, windows, 8-bit mapping, bad lines."""

from __future__ import annotations

import numpy as np
import pytest

from cell.sim.xray import materials as mt
from cell.sim.xray import physics as ph
from cell.vision_worker.acquisition import (
    Acquisition,
    Calibration,
    LineFlag,
    calibrate,
    channels,
    ratio_channel,
    to_8bit,
)

N = 400  # native pixels in these tests


def _detector(seed: int = 0) -> tuple[ph.BeamResponse, np.random.Generator]:
    settings = ph.DetectorSettings(n_pixels=N, gain_sigma=0.05, n_dead_pixels=3, n_noisy_pixels=0)
    rng = np.random.default_rng(seed)
    pixels = ph.draw_pixel_map(settings, rng)
    return ph.build_response(ph.tube_spectrum(), settings, pixels, [mt.ALUMINIUM]), rng


def _open_lines(resp: ph.BeamResponse, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    te, he = ph.open_counts(resp)
    return tuple(reversed(ph.sample_counts(resp, np.tile(te, (n, 1)), np.tile(he, (n, 1)), rng)))  # type: ignore[return-value]


def _flat_calibration() -> Calibration:
    ones = np.ones(N, dtype=np.float32)
    return Calibration("test", 0 * ones, 0 * ones, 1000 * ones, 1000 * ones, np.zeros(N, dtype=bool))


def test_flat_field_removes_nine_tenths_of_the_gain_non_uniformity_on_an_open_beam() -> None:
    resp, rng = _detector()
    dark = np.zeros((50, N), dtype=np.uint16)
    flat_he, flat_te = _open_lines(resp, rng, 400)
    cal = calibrate("det-1", dark, dark, flat_he, flat_te)
    assert cal.bad.sum() >= 3  # the dead pixels are found
    he, te = _open_lines(resp, rng, 400)
    good = ~cal.bad
    raw = te[:, good].astype(np.float64).mean(0)
    before = raw.std() / raw.mean()
    acq = Acquisition(cal, binning=1, window_rows=2)
    t = np.array([acq._normalise(he[k], te[k])[1] for k in range(400)])[:, good].mean(0)
    after = t.std() / t.mean()
    assert before > 0.03
    assert after <= 0.1 * before


def test_dead_pixels_are_repaired_from_their_neighbours() -> None:
    cal = _flat_calibration()
    bad = cal.bad.copy()
    bad[10] = True
    cal = Calibration("t", cal.dark_he, cal.dark_te, cal.flat_he, cal.flat_te, bad)
    acq = Acquisition(cal, binning=1, window_rows=2)
    te = np.full(N, 500, dtype=np.uint16)
    te[9], te[10], te[11] = 400, 0, 600
    _, t = acq._normalise(te.copy(), te)
    assert t[10] == pytest.approx(0.5)


def test_binning_averages_four_by_four_native_pixels_exactly() -> None:
    acq = Acquisition(_flat_calibration(), binning=4, window_rows=2)
    rng = np.random.default_rng(1)
    lines = rng.integers(100, 1000, size=(8, N)).astype(np.uint16)
    windows = []
    for k, line in enumerate(lines):
        windows += acq.push(line, line, k, k, k)
    assert len(windows) == 1
    w = windows[0]
    expected = (lines.astype(np.float64) / 1000.0).reshape(2, 4, N // 4, 4).mean(axis=(1, 3))
    assert w.t_te == pytest.approx(expected, abs=1e-6)
    assert w.encoder_counts.tolist() == [0, 4]


def test_every_row_lands_in_exactly_two_windows_at_its_place() -> None:
    acq = Acquisition(_flat_calibration(), binning=1, window_rows=10, counts_per_line=7)
    line = np.full(N, 500, dtype=np.uint16)
    windows = []
    for k in range(100):
        windows += acq.push(line, line, k, 7 * k, k)
    seen: dict[int, int] = {}
    for w in windows:
        for r, count in enumerate(w.encoder_counts):
            row = w.first_row + r
            assert count == 7 * row  # the right place: the row's own encoder count
            seen[row] = seen.get(row, 0) + 1
    assert [w.first_row for w in windows] == list(range(0, 91, 5))
    assert all(seen[r] == 2 for r in range(5, 95))
    assert all(seen[r] == 1 for r in range(5))


def test_eight_bit_mapping_is_monotone_and_spans_the_range() -> None:
    t = np.linspace(0.0, 1.2, 2001, dtype=np.float32)
    v = to_8bit(t, 0.002)
    assert np.all(np.diff(v.astype(int)) >= 0)
    assert v[0] == 0 and to_8bit(np.array([1.0], dtype=np.float32), 0.002)[0] == 255
    r = ratio_channel(np.array([0.9, 1.0], dtype=np.float32), np.array([0.5, 1.0], dtype=np.float32))
    assert r[1] == 0 and r[0] == round(255 * np.log(0.9) / np.log(0.5))


def test_the_rows_of_a_band_map_to_the_levels_of_the_formula_in_float64() -> None:
    rng = np.random.default_rng(3)
    he = rng.uniform(0.001, 1.3, (96, 2000)).astype(np.float32)
    te = rng.uniform(0.001, 1.3, (96, 2000)).astype(np.float32)
    te[:, :300] = np.float32(0.995)  # open TE beam: no ratio there
    planes = channels(he, te, 0.05, with_ratio=True)  # in cache-sized blocks, with OpenCV's logarithm
    lhe, lte = (np.log(np.clip(t.astype(np.float64), 1e-6, 1.0)) for t in (he, te))
    for got, log_t in zip(planes[:2], (lhe, lte), strict=True):
        want = np.clip(np.rint(255.0 * (1.0 - np.maximum(log_t, np.log(0.05)) / np.log(0.05))), 0, 255)
        off = np.abs(got.astype(int) - want)
        assert off.max() <= 1 and np.count_nonzero(off) <= 1e-4 * off.size  # a level only at a rounding edge
    with np.errstate(divide="ignore", invalid="ignore"):
        want_r = np.where(lte < np.log(0.98), np.clip(np.rint(255.0 * lhe / lte), 0, 255), 0)
    off = np.abs(planes[2].astype(int) - want_r)
    assert off.max() <= 1 and np.count_nonzero(off) <= 1e-4 * off.size
    assert np.all(planes[2][:, :300] == 0)


@pytest.mark.parametrize(("make", "flag"), [
    (lambda: np.full(N - 1, 500, dtype=np.uint16), LineFlag.WRONG_LENGTH),
    (lambda: np.full(N, 500, dtype=np.int32), LineFlag.WRONG_DTYPE),
    (lambda: np.zeros(N, dtype=np.uint16), LineFlag.ALL_ZERO),
    (lambda: np.full(N, 65535, dtype=np.uint16), LineFlag.SATURATED),
    (lambda: [500] * N, LineFlag.WRONG_DTYPE),
])
def test_each_kind_of_bad_line_is_flagged_counted_and_keeps_later_lines_in_place(make, flag) -> None:  # type: ignore[no-untyped-def]
    acq = Acquisition(_flat_calibration(), binning=1, window_rows=20)
    good = np.full(N, 800, dtype=np.uint16)
    windows = []
    for k in range(40):
        he = te = make() if k == 13 else good
        windows += acq.push(he, te, k, k, k)
    assert acq.stats.flagged == {flag.value: 1}
    assert acq.stats.filled == 1 and acq.stats.good == 39
    w = windows[-1]
    assert w.encoder_counts.tolist() == list(range(w.first_row, w.first_row + 20))
    assert w.filled_rows.sum() == (1 if w.first_row <= 13 < w.first_row + 20 else 0)


def test_gaps_in_line_index_or_encoder_count_are_filled_and_backwards_lines_dropped() -> None:
    acq = Acquisition(_flat_calibration(), binning=1, window_rows=20)
    line = np.full(N, 800, dtype=np.uint16)
    windows = []
    for k in list(range(10)) + list(range(13, 30)):  # lines 10–12 never arrive
        windows += acq.push(line, line, k, k, k)
    windows += acq.push(line, line, 30, 33, 30)  # the encoder says three lines' travel went unseen
    windows += acq.push(line, line, 29, 29, 29)  # an old line again
    assert acq.stats.flagged == {LineFlag.INDEX_GAP.value: 1, LineFlag.ENCODER_GAP.value: 1,
                                 LineFlag.BACKWARDS.value: 1}
    assert acq.stats.filled == 3 + 3 and acq.stats.dropped == 1
    assert acq.rows == 34  # 0..33, nothing shifted
    assert windows[-1].encoder_counts[-1] == 29


def test_a_jump_of_the_encoder_is_filled_in_blocks_that_keep_every_row_in_place() -> None:
    from cell.vision_worker.acquisition import MAX_BLOCK_LINES

    acq = Acquisition(_flat_calibration(), binning=1, window_rows=20)
    line = np.full(N, 800, dtype=np.uint16)
    jump = 3 * MAX_BLOCK_LINES + 5  # memory for this many stand-in lines at once is what a block bounds
    windows = acq.push_lines([(line, line, 0, 0, 0), (line, line, 1, 1 + jump, 1), (line, line, 2, 2 + jump, 2)])
    assert acq.stats.filled == jump and acq.stats.flagged == {LineFlag.ENCODER_GAP.value: 1}
    assert acq.rows == jump + 3
    assert len(windows) == (jump + 3 - 20) // 10 + 1
    assert windows[-1].encoder_counts[-1] == (jump + 3 - 20) // 10 * 10 + 19
    assert np.allclose(windows[-1].t_te, 0.8)


def test_calibration_round_trips_and_garbage_is_refused(tmp_path) -> None:  # type: ignore[no-untyped-def]
    cal = _flat_calibration()
    cal.save(tmp_path / "cal.npz")
    back = Calibration.load(tmp_path / "cal.npz")
    assert back.detector_id == "test" and np.array_equal(back.flat_te, cal.flat_te)
    (tmp_path / "bad.npz").write_text("no")
    with pytest.raises(ValueError, match="not a detector calibration"):
        Calibration.load(tmp_path / "bad.npz")


@pytest.mark.parametrize("binning", [1, 2])
def test_every_window_image_is_the_8bit_map_of_its_own_transmissions(binning: int) -> None:
    # The channels are mapped once per row as rows arrive, not per window: each window's image must still be
    # exactly to_8bit / ratio_channel of the transmissions it carries, across the ring's wrap-around.
    rng = np.random.default_rng(4)
    acq = Acquisition(_flat_calibration(), binning=binning, window_rows=40, with_ratio=True)
    windows = []
    for k in range(400):
        he = rng.integers(1, 1100, N).astype(np.uint16)
        te = rng.integers(1, 1100, N).astype(np.uint16)
        windows += acq.push(he, te, k, k, k)
    assert len(windows) > 6
    for w in windows:
        assert np.array_equal(w.image[..., 0], to_8bit(w.t_he, acq.t_8bit))
        assert np.array_equal(w.image[..., 1], to_8bit(w.t_te, acq.t_8bit))
        assert np.array_equal(w.image[..., 2], ratio_channel(w.t_he, w.t_te))
