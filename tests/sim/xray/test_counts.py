"""The twin detector's count level, dead time and charge sharing, each against an independent calculation.

Exposure: spekpy's fluence × xraydb's CdTe absorption × area × time × current × inverse square, by hand.
Dead time: the analytic counter formulas and a Monte Carlo of photon arrivals. Charge sharing: a Monte
Carlo of photons landing in a square pixel, split when they land near its border.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import xraydb  # type: ignore[import-untyped]

from cell.config import BeltConfig, CellConfig, DetectorConfig
from cell.sim.xray import materials as mt
from cell.sim.xray import physics as ph
from cell.sim.xray import scene as sc
from cell.sim.xray import stream as st

WIDTH_MM = 20.0  # 200 native pixels


@pytest.fixture(scope="module")
def spectrum() -> ph.TubeSpectrum:
    return ph.tube_spectrum()


def _config(speed_mm_s: float = 350.0, **detector: object) -> CellConfig:
    return CellConfig(belt=BeltConfig(speed_mm_s=speed_mm_s),
                      detector=DetectorConfig(active_width_mm=WIDTH_MM, **detector))  # type: ignore[arg-type]


def _one(**kw: object) -> ph.DetectorSettings:
    return ph.DetectorSettings(n_pixels=1, n_dead_pixels=0, n_noisy_pixels=0, **kw)  # type: ignore[arg-type]


def _nominal(settings: ph.DetectorSettings) -> ph.DetectorSettings:
    return replace(settings, n_dead_pixels=0, n_noisy_pixels=0, threshold_sigma_kev=0.0, gain_sigma=0.0)


def _open(spectrum: ph.TubeSpectrum, settings: ph.DetectorSettings,
          belt: ph.BeltLayer = ph.NO_BELT) -> tuple[float, float]:
    """Open-beam TE, HE expected counts of a nominal pixel."""
    s = _nominal(settings)
    response = ph.build_response(spectrum, s, ph.ideal_pixel_map(s), (mt.ALUMINIUM,), belt)
    te, he = ph.open_counts(response)
    return float(te[0]), float(he[0])


def _detected_by_hand(spectrum: ph.TubeSpectrum, sensor_mm: float = 0.75) -> tuple[np.ndarray, np.ndarray]:
    """Energies (keV) and photons per mA·s·cm² at 1 m that a CdTe sensor absorbs, straight from xraydb."""
    e = spectrum.energy_kev
    mu_cm = np.asarray(xraydb.material_mu("CdTe", e * 1000.0, 5.85))
    return e, spectrum.fluence_per_mas_cm2 * (1.0 - np.exp(-mu_cm * sensor_mm / 10.0))


# --- exposure ------------------------------------------------------------------------------------------

def test_default_keys_keep_todays_detector() -> None:
    settings = st.detector_settings(CellConfig())
    today = ph.DetectorSettings(n_pixels=8000, te_threshold_kev=10.0, he_threshold_kev=60.0)
    assert replace(settings, line_period_s=today.line_period_s) == today
    assert settings.line_period_s == pytest.approx(1.0 / 3500.0)


def test_exposure_at_todays_speed_reproduces_todays_counts(spectrum: ph.TubeSpectrum) -> None:
    today = _open(spectrum, st.detector_settings(_config()), ph.DEFAULT_BELT)
    exposed = _open(spectrum, st.detector_settings(_config(exposure_counts=True)), ph.DEFAULT_BELT)
    assert _open(spectrum, st.detector_settings(_config()))[0] == pytest.approx(2000.0, rel=1e-6)
    assert exposed[0] == pytest.approx(today[0], rel=1e-4)
    assert exposed[1] == pytest.approx(today[1], rel=1e-4)


def test_counts_follow_current_over_belt_speed(spectrum: ph.TubeSpectrum) -> None:
    base = _open(spectrum, st.detector_settings(_config(exposure_counts=True)))[0]
    faster = _open(spectrum, st.detector_settings(_config(700.0, exposure_counts=True)))[0]
    brighter = _open(spectrum, st.detector_settings(_config(exposure_counts=True, tube_power_w=400.0)))[0]
    nearer = _open(spectrum, st.detector_settings(_config(exposure_counts=True, source_detector_mm=500.0)))[0]
    assert faster == pytest.approx(base / 2.0, rel=1e-6)
    assert brighter == pytest.approx(2.0 * base, rel=1e-6)
    assert nearer == pytest.approx(4.0 * base, rel=1e-6)
    # off, the level is the free setting: the speed does not change it
    assert _open(spectrum, st.detector_settings(_config(700.0)))[0] == pytest.approx(2000.0, rel=1e-6)


def test_absolute_level_is_fluence_times_area_time_current_and_efficiency(spectrum: ph.TubeSpectrum) -> None:
    cfg = _config(500.0, exposure_counts=True, flux_scale=1.0, source_detector_mm=800.0, tube_power_w=320.0)
    te, he = _open(spectrum, st.detector_settings(cfg))
    e, detected = _detected_by_hand(spectrum)
    current_ma = 320.0 / 160.0                 # W / kV
    line_s = 0.1 / 500.0                       # one 0.1 mm pitch at 500 mm/s
    area_cm2 = 0.1 * 0.1 / 100.0
    per_line = detected * current_ma * line_s * area_cm2 * (1000.0 / 800.0) ** 2
    assert te == pytest.approx(per_line[e > 10.0].sum(), rel=2e-3)
    assert he == pytest.approx(per_line[e > 60.0].sum(), rel=2e-3)
    assert 20.0 < te < 60.0  # tens of photons: the geometric estimate, without the flux scale


# --- dead time and pile-up -----------------------------------------------------------------------------

def _dead(spectrum: ph.TubeSpectrum, dead_time_ns: float, paralyzable: bool = True) -> ph.BeamResponse:
    s = _nominal(_one(dead_time_ns=dead_time_ns, paralyzable=paralyzable))
    return ph.build_response(spectrum, s, ph.ideal_pixel_map(s), (mt.ALUMINIUM,), ph.DEFAULT_BELT)


@pytest.mark.parametrize("paralyzable", [True, False])
@pytest.mark.parametrize("n_counts", [200.0, 2000.0, 20000.0])
def test_dead_time_loss_is_the_counter_formula(spectrum: ph.TubeSpectrum, paralyzable: bool,
                                               n_counts: float) -> None:
    tau_s = 20e-9
    response = _dead(spectrum, tau_s * 1e9, paralyzable)
    te0, he0 = ph.open_counts(response)
    lam = np.array([n_counts])
    te, he = ph.pile_up(response, lam, lam * float(he0[0] / te0[0]))
    n = n_counts * 3500.0  # true rate per second
    m = n * np.exp(-n * tau_s) if paralyzable else n / (1.0 + n * tau_s)
    assert float(te[0]) == pytest.approx(m / 3500.0, rel=1e-9)
    assert float(he[0] / te[0]) > float(he0[0] / te0[0])  # pairs spill into HE


def test_no_dead_time_changes_nothing(spectrum: ph.TubeSpectrum) -> None:
    response = _dead(spectrum, 0.0)
    lam_te, lam_he = np.array([1000.0, 50.0]), np.array([400.0, 20.0])
    te, he = ph.pile_up(response, lam_te, lam_he)
    assert np.array_equal(te, lam_te) and np.array_equal(he, lam_he)


def _monte_carlo_counter(energies: np.ndarray, weights: np.ndarray, x: float, paralyzable: bool,
                         rng: np.random.Generator, n_photons: int = 400_000) -> tuple[float, float]:
    """Recorded events per photon and their HE share, photons at rate 1, dead time x: simulated."""
    gaps = rng.exponential(1.0, n_photons)
    t = np.cumsum(gaps)
    e = rng.choice(energies, size=n_photons, p=weights / weights.sum())
    if paralyzable:  # a pulse goes on while photons keep coming within x of the previous one
        starts = np.flatnonzero(np.concatenate(([True], gaps[1:] > x)))
        summed = np.add.reduceat(e, starts)
        return len(starts) / n_photons, float(np.mean(summed > 60.0))
    recorded, free_at = 0, -1.0
    for ti in t:
        if ti >= free_at:
            recorded += 1
            free_at = ti + x
    return recorded / n_photons, float("nan")


@pytest.mark.parametrize("x", [0.05, 0.2])
def test_pile_up_matches_a_simulated_paralyzable_counter(spectrum: ph.TubeSpectrum, x: float) -> None:
    lam = 2000.0
    tau_ns = x / lam * (1.0 / 3500.0) * 1e9
    response = _dead(spectrum, tau_ns)
    te0, he0 = ph.open_counts(response)
    te, he = ph.pile_up(response, te0.astype(np.float64) * lam / float(te0[0]),
                        he0.astype(np.float64) * lam / float(te0[0]))
    # the open beam's detected spectrum through the belt, from xraydb by hand
    e, detected = _detected_by_hand(spectrum)
    belt_mu = np.asarray(xraydb.material_mu(mt.BELT_PVC.formula, e * 1000.0, mt.BELT_PVC.density_g_cm3))
    beam = detected * np.exp(-belt_mu * 0.2)
    keep = e > 10.0
    kept, he_share = _monte_carlo_counter(e[keep], beam[keep], x, True, np.random.default_rng(7))
    assert float(te[0]) / lam == pytest.approx(kept, abs=0.004)
    assert float(he[0] / te[0]) == pytest.approx(he_share, abs=0.006)
    assert he_share > float(he0[0] / te0[0]) + 0.3 * x * 0.5  # a visible spill


def test_non_paralyzable_loss_matches_a_simulated_counter(spectrum: ph.TubeSpectrum) -> None:
    kept, _ = _monte_carlo_counter(np.array([50.0]), np.array([1.0]), 0.3, False, np.random.default_rng(8),
                                   n_photons=100_000)
    response = _dead(spectrum, 0.3 / 2000.0 / 3500.0 * 1e9, paralyzable=False)
    te, _ = ph.pile_up(response, np.array([2000.0]), np.array([500.0]))
    assert float(te[0]) / 2000.0 == pytest.approx(kept, abs=0.005)


def test_binned_pile_up_uses_the_native_pixels_rate(spectrum: ph.TubeSpectrum) -> None:
    s = _nominal(ph.DetectorSettings(n_pixels=8, dead_time_ns=40.0))
    native = ph.build_response(spectrum, s, ph.ideal_pixel_map(s), (mt.ALUMINIUM,))
    binned = st.bin_response(native, 4)
    assert binned.native_per_pixel == 16
    te_n, he_n = ph.open_counts(native)
    te_b, he_b = ph.open_counts(binned)
    lost_native = ph.pile_up(native, te_n, he_n)[0] / te_n
    lost_binned = ph.pile_up(binned, te_b, he_b)[0] / te_b
    assert float(lost_binned[0]) == pytest.approx(float(lost_native[0]), rel=1e-5)


# --- charge sharing ------------------------------------------------------------------------------------

def test_sharing_fraction_is_the_border_band_of_the_pixel() -> None:
    s = _one(pixel_pitch_mm=0.1, charge_cloud_um=2.0)
    assert s.sharing_fraction == pytest.approx(1.0 - (1.0 - 0.04) ** 2)
    assert s.sharing_fraction == pytest.approx(4.0 * 2.0 / 100.0, rel=0.03)  # ≈ 4r/p for small r
    with pytest.raises(ValueError, match="charge_cloud_um"):
        _one(pixel_pitch_mm=0.1, charge_cloud_um=60.0)


def test_charge_sharing_matches_a_simulated_pixel(spectrum: ph.TubeSpectrum) -> None:
    r_um, pitch = 10.0, 0.1
    plain = _open(spectrum, _one())
    shared = _open(spectrum, _one(charge_cloud_um=r_um, pixel_pitch_mm=pitch))
    # photons from the detected spectrum land uniformly in a square pixel; within r of a border the
    # charge splits u : 1 − u with the neighbour, and every part above a threshold counts
    rng = np.random.default_rng(9)
    e, detected = _detected_by_hand(spectrum)
    keep = e > 5.0
    n = 1_000_000
    energy = rng.choice(e[keep], size=n, p=detected[keep] / detected[keep].sum())
    xy = rng.uniform(0.0, pitch, size=(n, 2))
    near = (np.minimum(xy, pitch - xy).min(axis=1) < r_um / 1000.0)
    u = rng.uniform(0.0, 1.0, n)
    here = np.where(near, u * energy, energy)
    there = np.where(near, (1.0 - u) * energy, 0.0)
    for i, thr in enumerate((10.0, 60.0)):
        simulated = float(np.sum(here > thr) + np.sum(there > thr)) / float(np.sum(energy > thr))
        assert shared[i] / plain[i] == pytest.approx(simulated, abs=0.004)
    assert shared[1] < plain[1]  # HE loses counts to the split
    assert float(np.mean(near)) == pytest.approx(1.0 - (1.0 - 2.0 * r_um / 1000.0 / pitch) ** 2, abs=0.002)


def test_charge_sharing_keeps_he_below_te(spectrum: ph.TubeSpectrum) -> None:
    te, he = _open(spectrum, _one(charge_cloud_um=25.0), ph.DEFAULT_BELT)
    assert 0.0 < he < te


# --- through the stream --------------------------------------------------------------------------------

def test_a_stream_with_every_key_on_renders_the_expected_levels(spectrum: ph.TubeSpectrum) -> None:
    empty = sc.device_scene([], WIDTH_MM)
    means = {}
    for speed in (350.0, 700.0):
        cfg = _config(speed, exposure_counts=True, dead_time_ns=20.0, charge_cloud_um=5.0)
        stream = st.make_stream(empty, cfg, 3, spectrum=spectrum)
        te, he = stream.render(0, 256)
        lam_te, lam_he = ph.pile_up(stream.response, *ph.open_counts(stream.response))
        live = ~stream.response.dead
        assert float(te[:, live].mean()) == pytest.approx(float(lam_te[live].mean()), rel=2e-3)
        assert float(he[:, live].mean()) == pytest.approx(float(lam_he[live].mean()), rel=3e-3)
        means[speed] = float(te[:, live].mean())
    assert means[700.0] == pytest.approx(means[350.0] / 2.0, rel=5e-3)  # same rate, half the time
