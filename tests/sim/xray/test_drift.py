"""The twin detector's drift away from its flat field, against the spectrum by hand and by the stream.

Threshold slopes: the counts above a threshold T fall by the absorbed spectrum's density at T per keV
(spekpy × xraydb CdTe absorption × the belt's transmission, computed here); the gain drift scales a pixel's
counts by 1 + rate·t; a flat field taken at age 0 and used hours later leaves streaks of that size.
"""

from __future__ import annotations

import numpy as np
import pytest
import xraydb  # type: ignore[import-untyped]

from cell.config import CellConfig, DetectorConfig
from cell.run.wedge import calibrate_twin
from cell.sim.xray import materials as mt
from cell.sim.xray import physics as ph
from cell.sim.xray import scene as sc
from cell.sim.xray import stream as st

WIDTH_MM = 40.0  # 400 native, 100 binned pixels


@pytest.fixture(scope="module")
def spectrum() -> ph.TubeSpectrum:
    return ph.tube_spectrum()


def _nominal(**kw: float) -> ph.DetectorSettings:
    return ph.DetectorSettings(n_pixels=4, n_dead_pixels=0, n_noisy_pixels=0, threshold_sigma_kev=0.0,
                               gain_sigma=0.0, **kw)  # type: ignore[arg-type]


def _density_at(spectrum: ph.TubeSpectrum, e_kev: float, belt: ph.BeltLayer) -> float:
    """Photons per keV in the spectrum's bin that holds ``e_kev`` that the CdTe sensor absorbs through the
    belt (spekpy × xraydb)."""
    k = int(np.searchsorted(spectrum.edges_kev, e_kev, side="right")) - 1
    e = float(spectrum.energy_kev[k])
    absorbed = 1.0 - np.exp(-float(xraydb.material_mu("CdTe", e * 1000.0, 5.85)) * 0.075)
    belt_t = np.exp(-float(xraydb.material_mu(belt.material.formula, e * 1000.0, belt.material.density_g_cm3))
                    * belt.thickness_mm / 10.0)
    return float(spectrum.fluence_per_mas_cm2[k]) / spectrum.bin_width_kev * absorbed * belt_t


@pytest.mark.parametrize("threshold", ["te", "he"])
def test_a_threshold_slope_is_minus_the_absorbed_spectrum_at_the_threshold(spectrum: ph.TubeSpectrum,
                                                                          threshold: str) -> None:
    s = _nominal(threshold_drift_kev_per_h=1.0)
    r = ph.build_response(spectrum, s, ph.ideal_pixel_map(s), (mt.ALUMINIUM,))
    e_te = s.te_threshold_kev if threshold == "te" else s.he_threshold_kev
    zero = np.zeros((1, 4, 1))
    slope_te, slope_he = ph.threshold_slopes(r, zero)
    slope = float((slope_te if threshold == "te" else slope_he)[0, 0])
    open_te, _ = ph.expected_counts(r, zero)
    # the count scale: open counts above TE per photon absorbed above TE, the spectrum summed by hand
    absorbed_above_te = sum(_density_at(spectrum, float(e), r.belt) * spectrum.bin_width_kev
                            for e in spectrum.energy_kev if e > s.te_threshold_kev)
    per_photon = float(open_te[0, 0]) / absorbed_above_te
    # a central difference over ±0.5 keV: the mean density of the two 0.5 keV bins either side of T
    want = -0.5 * (_density_at(spectrum, e_te - 0.25, r.belt) + _density_at(spectrum, e_te + 0.25, r.belt)) * per_photon
    assert slope < 0.0
    assert slope == pytest.approx(want, rel=0.03)


def test_a_drifting_threshold_moves_the_counts_as_a_response_built_at_the_moved_threshold(
        spectrum: ph.TubeSpectrum) -> None:
    """First order in the shift: against the exact counts of a detector whose thresholds are 1 keV higher."""
    s = _nominal(threshold_drift_kev_per_h=1.0)
    pixels = ph.ideal_pixel_map(s)
    r = ph.build_response(spectrum, s, pixels, (mt.ALUMINIUM, mt.STEEL))
    moved = ph.PixelMap(pixels.te_threshold_kev + 1.0, pixels.he_threshold_kev + 1.0, pixels.gain,
                        pixels.dead, pixels.noisy)
    r1 = ph.build_response(spectrum, s, moved, (mt.ALUMINIUM, mt.STEEL))
    path = np.zeros((3, 4, 2))
    path[1, :, 0] = 10.0   # 10 mm of aluminium
    path[2, :, 1] = 1.0    # 1 mm of steel
    te, he = ph.expected_counts(r, path)
    d_te, d_he = ph.threshold_slopes(r, path)
    te1, he1 = ph.expected_counts(r1, path)
    np.testing.assert_allclose(te + d_te, te1, rtol=2e-3)
    np.testing.assert_allclose(he + d_he, he1, rtol=2e-3)
    assert np.all(he1 / he < te1 / te)  # the spectrum is denser at 60 keV than it is behind 10 keV, relatively


def _stream(**detector: float) -> st.XrayLineStream:
    cfg = CellConfig(detector=DetectorConfig(active_width_mm=WIDTH_MM, **detector))  # type: ignore[arg-type]
    return st.make_stream(sc.Scene((), WIDTH_MM), cfg, 5)


def test_no_drift_keys_no_drift() -> None:
    s = _stream()
    assert s.drift is None and s.response.slope_te is None


def test_the_gain_drift_scales_each_pixels_counts_by_one_plus_rate_times_time() -> None:
    s = _stream(gain_drift_per_h=0.02, flat_field_age_h=3.0)
    plain = _stream()
    assert s.drift is not None
    te, he = s.expected(0, 8)
    te0, he0 = plain.expected(0, 8)
    t_h = s.drift.hours(0, 8)
    assert t_h[0] == pytest.approx(3.0, abs=1e-5)
    np.testing.assert_allclose(te / te0, 1.0 + s.drift.gain_per_h[None, :] * t_h[:, None], rtol=1e-5)
    np.testing.assert_allclose(he / he0, 1.0 + s.drift.gain_per_h[None, :] * t_h[:, None], rtol=1e-5)
    # a binned pixel drifts at the mean of its 4 native pixels' rates: σ/2 over the 100 binned pixels
    assert float(np.std(s.drift.gain_per_h)) == pytest.approx(0.01, rel=0.3)


def test_a_stale_flat_field_leaves_streaks_as_large_as_the_drift() -> None:
    cfg = CellConfig(detector=DetectorConfig(active_width_mm=WIDTH_MM, gain_drift_per_h=0.02,
                                             threshold_drift_kev_per_h=0.5, flat_field_age_h=4.0))
    cal = calibrate_twin(cfg, 5, lines=64)          # the flat field, taken 4 h before the first line
    s = st.make_stream(sc.Scene((), WIDTH_MM), cfg, 5)
    te, _ = s.expected(0, 1)
    flat_te = np.asarray(cal.flat_te, dtype=np.float64).reshape(-1)
    ratio = te[0] / flat_te
    assert s.drift is not None
    # the flat field's own Poisson noise is ≈ 0.1 %; the drift after 4 h is a few % and follows the rates
    predicted = (1.0 + 4.0 * s.drift.gain_per_h) * (1.0 + 4.0 * s.drift.te_kev_per_h
                                                   * s.response.slope_te.sum(axis=1) / s._open_te)  # type: ignore[union-attr]
    assert float(np.std(ratio)) > 0.02
    assert np.corrcoef(ratio, predicted)[0, 1] > 0.95


def test_the_blur_spreads_an_edge_as_a_gaussian_of_its_width_and_keeps_the_open_beam() -> None:
    """A steel plate's edge, blurred by 0.8 mm: the transmission across it is the error function of the
    distance to the edge over σ√2 (by hand), and the open belt beside it is untouched."""
    import math

    from cell.sim.xray.devices import Device, Part, Rect

    plate = Device("bracket", (Part("plate", "steel", Rect(60.0, 20.0), 1.0),), ())
    scene = sc.device_scene([(plate, (40.0, 30.0), 0.0)], WIDTH_MM)   # its edges at y = 20 and 40 mm
    cfg = CellConfig(detector=DetectorConfig(active_width_mm=WIDTH_MM, blur_mm=0.8))
    sharp = st.make_stream(scene, CellConfig(detector=DetectorConfig(active_width_mm=WIDTH_MM)), 2)
    soft = st.make_stream(scene, cfg, 2)
    row = int(40.0 / soft.pitch_mm)
    t_sharp = sharp.expected(row, 1)[0][0] / sharp._open_te
    t_soft = soft.expected(row, 1)[0][0] / soft._open_te
    y = (np.arange(soft.n_pixels) + 0.5) * soft.pitch_mm
    inside, outside = float(np.median(t_sharp[(y > 25) & (y < 35)])), 1.0
    # the Gaussian-blurred step of a pixel grid: the mean of erf over the pixel's width
    want = np.array([outside + (inside - outside) * 0.5 * (math.erf((v - 20.0) / (0.8 * math.sqrt(2)))
                                                          - math.erf((v - 40.0) / (0.8 * math.sqrt(2))))
                     for v in y])
    near = (np.abs(y - 20.0) < 3.0)
    assert np.max(np.abs(t_soft[near] - want[near])) < 0.03
    assert np.max(np.abs(t_sharp[near] - want[near])) > 0.2
    np.testing.assert_allclose(t_soft[y < 15], 1.0, rtol=1e-6)
