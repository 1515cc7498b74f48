"""Flat-field tracking: the acquisition follows a drifted detector on the open belt and leaves objects alone.

Checked against numbers made here (pixel gains drawn by hand with Poisson counts) and against the twin
rendering the same device with a detector that has not drifted (the drift model: decision 0023).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cell.config import CellConfig, DetectorConfig
from cell.config.schema import VisionConfig
from cell.run.wedge import calibrate_twin
from cell.sim.xray import scene as sc
from cell.sim.xray import stream as st
from cell.sim.xray.devices import generate_device
from cell.vision_worker.acquisition import (
    Acquisition,
    Calibration,
    FlatTracker,
    FlatTracking,
    acquisition_for,
)

N = 300


def _rows(gain: np.ndarray, t: np.ndarray, rng: np.random.Generator, counts: float = 4000.0) -> np.ndarray:
    """Transmissions against a stale flat: Poisson counts of ``counts`` × gain × t, over ``counts``."""
    return (rng.poisson(counts * gain[None, :] * t) / counts).astype(np.float32)


def test_tracking_learns_each_pixels_gain_on_the_open_belt_and_not_under_an_object() -> None:
    rng = np.random.default_rng(1)
    gain = (1.0 + 0.05 * rng.standard_normal(N)).astype(np.float32)  # a flat field hours stale
    t = np.ones((1200, N))
    t[300:700, 100:160] = 0.3   # a dense object
    t[800:1000, 200:260] = 0.9  # a thin one, above the margin's reach
    raw = _rows(gain, t, rng)
    tracker = FlatTracker(N, FlatTracking(rows=512))
    out_te = np.array([tracker.correct(r, r)[1] for r in raw])
    # the open belt at the end reads 1 to the counting noise (1/√4000 = 1.6 % a pixel), not the 5 % stripes
    open_end = out_te[1100:, :].mean(axis=0)
    assert float(np.std(raw[1100:].mean(axis=0))) > 0.04
    assert float(np.std(open_end)) < 0.006
    # under the objects the transmission is the object's, not folded into the flat
    assert float(np.mean(out_te[400:700, 110:150])) == pytest.approx(0.3, rel=0.01)
    assert float(np.mean(out_te[850:1000, 210:250])) == pytest.approx(0.9, rel=0.01)
    np.testing.assert_allclose(tracker.gain_te, gain, atol=0.01)


def test_a_pixel_under_a_device_from_the_first_row_keeps_the_identity_until_it_sees_the_belt() -> None:
    rng = np.random.default_rng(2)
    gain = np.full(N, 1.03, dtype=np.float32)
    t = np.ones((200, N))
    t[:, 50:120] = 0.5
    tracker = FlatTracker(N, FlatTracking(rows=256))
    for r in _rows(gain, t, rng):
        tracker.correct(r, r)
    assert np.all(tracker.gain_te[60:110] == 1.0)
    assert float(np.mean(tracker.gain_te[150:])) == pytest.approx(1.03, abs=0.003)


def test_rows_of_stand_in_lines_are_corrected_but_teach_nothing() -> None:
    ones = np.ones(N, dtype=np.float32)
    cal = Calibration("t", 0 * ones, 0 * ones, 1000 * ones, 1000 * ones, np.zeros(N, dtype=bool))
    acq = Acquisition(cal, binning=1, window_rows=4, tracking=FlatTracking(rows=64))
    line = np.full(N, 1100, dtype=np.uint16)
    for k in range(3):
        acq.push(line, line, k, k, 0)
    brighter = np.full(N, 1200, dtype=np.uint16)
    acq.push(brighter, brighter, 3, 3, 0)
    acq.push(brighter, brighter, 10, 10, 0)  # six stand-in lines (copies of line 3) for the gap, then line 10
    assert acq.stats.filled == 6
    assert acq.tracker is not None
    # the running mean of the five real lines; the stand-ins would have made it (3·1.1 + 8·1.2) / 11
    np.testing.assert_allclose(acq.tracker.gain_te, (3 * 1.1 + 2 * 1.2) / 5, atol=1e-4)


def test_no_tracking_is_the_calibrations_flat_alone() -> None:
    cfg = CellConfig(vision=VisionConfig(flat_tracking_rows=0))
    ones = np.ones(2000, dtype=np.float32)
    cal = Calibration("t", 0 * ones, 0 * ones, 1000 * ones, 1000 * ones, np.zeros(2000, dtype=bool))
    assert acquisition_for(cfg, cal, binning=1).tracker is None
    assert acquisition_for(CellConfig(), cal, binning=1).tracker is not None


@pytest.mark.parametrize("bad", [dict(rows=-1), dict(margin=0.0), dict(margin=1.0), dict(neighbourhood_px=0)])
def test_impossible_tracking_settings_are_refused(bad: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="flat tracking"):
        FlatTracking(**bad)  # type: ignore[arg-type]


def test_a_drifted_twin_detector_tracked_reads_the_device_as_a_detector_that_never_drifted() -> None:
    width = 200.0
    clean = CellConfig(detector=DetectorConfig(active_width_mm=width))
    drifted = replace(clean, detector=replace(clean.detector, gain_drift_per_h=0.02, flat_field_age_h=6.0))
    phone = generate_device("phone", np.random.default_rng(4))
    scene = sc.device_scene([(phone, (250.0, width / 2), 0.3)], width)

    def acquire(cfg: CellConfig, tracking_rows: int) -> np.ndarray:
        cfg = replace(cfg, vision=VisionConfig(flat_tracking_rows=tracking_rows))
        stream = st.make_stream(scene, cfg, 7, binned=True)
        acq = acquisition_for(cfg, calibrate_twin(cfg, 7), binning=1)
        n = 1250  # 500 mm of belt
        te, he = stream.render(0, n)
        rows = []
        for k in range(n):
            acq.push(he[k], te[k], k, stream.encoder_count_of(k), 0)
            rows.append(acq._buf_te[(acq.rows - 1) % acq.window_rows].copy())
        return np.array(rows)

    truth = acquire(clean, 0)
    stale = acquire(drifted, 0)
    tracked = acquire(drifted, 2048)
    device = truth < 0.9
    device[:400] = False  # the phone lies at 250 mm ± 80: rows 420–830 of 0.4 mm
    assert device.sum() > 5000
    # the stale flat's error under the device is the drift (σ 6 % over pixels after 6 h); tracked, it is the noise
    err_stale = float(np.sqrt(np.mean((stale[device] / truth[device] - 1.0) ** 2)))
    err_tracked = float(np.sqrt(np.mean((tracked[device] / truth[device] - 1.0) ** 2)))
    assert err_stale > 0.03
    assert err_tracked < 0.25 * err_stale


@pytest.mark.parametrize("size", [1, 3, 5, 9, 15])
def test_the_open_test_by_doubling_windows_is_scipys_minimum_filter_exactly(size: int) -> None:
    from scipy.ndimage import minimum_filter1d

    from cell.vision_worker.acquisition import any_within

    rng = np.random.default_rng(size)
    r = size // 2
    for n in (1, 2, 7, 64, 2000):
        local = rng.random(n).astype(np.float32)
        padded = np.empty(n + 2 * r, bool)
        padded[r:r + n] = local <= 0.7
        padded[:r], padded[r + n:] = padded[r], padded[r + n - 1]
        assert np.array_equal(~any_within(padded, size, n), minimum_filter1d(local, size, mode="nearest") > 0.7)
