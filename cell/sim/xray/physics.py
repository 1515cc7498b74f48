"""X-ray physics of the twin: tube spectrum, Beer–Lambert through layered parts, photon-counting detector.

The model (DESIGN.md §8):

* **Source.** A tungsten-anode tube (``spekpy``), 160 kV by default, behind ``filtration_mm_al`` of
  aluminium; photon fluence per energy bin on a fixed fine grid (0.5 keV bins by default).
* **Object.** Along the ray of a pixel the object has a path length ``t_m`` (mm) in each material ``m``;
  the belt adds a fixed layer under everything. The ray transmits ``exp(−Σ_m μ_m(E)·t_m)`` with μ from
  ``xraydb.material_mu`` (total attenuation, coherent scatter included: a collimated line detector sees
  no scattered photons).
* **Detector.** A direct-conversion (CdTe) photon-counting line. Every photon absorbed in the sensor
  (probability ``1 − exp(−μ_CdTe·d)``) counts in TE if its energy exceeds the pixel's TE threshold
  (default 10 keV) and in HE if it exceeds the pixel's HE threshold (default 60 keV). Each pixel has its
  own two thresholds (Gaussian spread, σ ≈ 1.5 keV) and its own gain (a sensitivity factor: pixel area,
  charge collection; Gaussian spread), a few pixels are dead (always 0) and a few are noisy (a gain
  that flickers from line to line). Counts are Poisson, HE a subset of TE (the photons between the two
  thresholds count in TE only), clipped to uint16.

**The fast path.** The exact expected count of a pixel p is a sum over the fine grid f,
``λ_p = Σ_f w_p(f)·exp(−Σ_m μ_m(E_f)·t_m)``, some 300 exponentials per pixel. :func:`build_response`
instead groups the fine bins into ``n_bins`` coarse bins (48 by default), chosen so that within each the
log of every material's μ varies by no more than a bound (bisected to give ``n_bins`` bins, which puts
narrow bins where μ falls steeply and across K edges), with extra narrow bins about the HE threshold, and
represents each material in each coarse bin by one μ: the one that gives the bin's exact
(spectrum-weighted) transmission through one mean free path of that material. The per-pixel weights
(thresholds, gain, sensor efficiency, belt, count scale) are summed *exactly* from the fine grid, once per
pixel, so only the transmission inside a coarse bin is approximated: the error is small while the spread
of μ·t inside a bin is, and it holds for mixtures as for single materials (there is no per-material
lookup table, so the beam hardening of one material by another is modelled, not ignored). Per line it
costs one (pixels × materials) @ (materials × n_bins) product, pixels × n_bins exponentials and two
weighted sums, in float32. Measured against the fine grid (all 15 materials, random stacks of 1–5 of
them, pixels with spread thresholds): slabs of DESIGN.md §8 within 0.1 %; any ray down to 1 %
transmission within 0.65 % of its count (99 % of rays within 0.2 %), and within 0.03 % of the open-beam
count in absolute terms. ``n_bins=64`` halves these errors for ≈ 25 % more time, 32 triples them.

**The count scale.** ``open_beam_counts_te`` (counts of a nominal pixel per line in TE, open beam, no belt)
is configured, 2000 by default: a few thousand per native pixel per line keeps the Poisson noise of a
4×4-binned pixel near 0.6 % and a 4×4 sum of open-beam counts (32 000)
inside uint16. The geometry alone — 200 W at 160 kV (1.25 mA), 1 m from the focal spot, a 0.1 × 0.1 mm
pixel, 1/3500 s per line — gives only ≈ 26 photons (:func:`photons_per_pixel_line`); a time-delay-
integration detector (the paper's DC-TDI800, as its name says) sums several pixel rows into each line,
which is one reason the configured level is higher; it is a setting, not a derived figure.

**Exposure, dead time, charge sharing** (decision 0021; each off by default, so the images stay as they
were). ``DetectorSettings.exposure_mas_cm2`` > 0 derives the level instead: fluence × exposure
(:func:`line_exposure_mas_cm2`) × sensor efficiency, so it follows the tube current and the line period
(a free ``flux_scale`` in the exposure stands for what the geometry lacks; 88.2337 reproduces 2000 at
0.35 m/s). ``dead_time_ns`` turns true into recorded counts before the Poisson draw (:func:`pile_up`);
``charge_cloud_um`` splits photons near pixel borders in the weights (:func:`build_response`).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import xraydb  # type: ignore[import-untyped]
from numpy.typing import ArrayLike, NDArray

from cell.sim.xray.materials import BELT_PVC, CDTE, Material

FloatArray = NDArray[np.float64]
Float32Array = NDArray[np.float32]
BoolArray = NDArray[np.bool_]
UInt16Array = NDArray[np.uint16]

DEFAULT_KVP_KV = 160.0
DEFAULT_FILTRATION_MM_AL = 1.0
DEFAULT_ANODE_ANGLE_DEG = 12.0
DEFAULT_BIN_WIDTH_KEV = 0.5
DEFAULT_N_BINS = 48
COUNT_MAX = 65535  # the detector's 16-bit counters

_CHUNK_ELEMENTS = 1 << 17  # pixel·bin products per evaluation step: a step stays in cache
_BISECT_STEPS = 60
# Subnormal float32 results (below 1.2e-38) are ten times slower to compute with: a transmission is kept
# at or above e^-60 ≈ 9e-27 (nothing, to a detector) and a weight below _MIN_WEIGHT counts is zero, so
# no product of the two is subnormal.
_MIN_EXPONENT = np.float32(-60.0)
_MAX_EXPONENT = np.float32(60.0)
"""Transmission exponents are clipped to ±60: a groove (a negative path in the belt's material) raises the
counts by at most the belt's own attenuation, far inside it; the clip keeps float32 exp finite whatever."""
_MIN_WEIGHT = 1e-9
_DARK_BIN_SHARE = 1e-12
"""A coarse bin whose open-beam weight through the belt is under this share of the whole is dark."""


# --- source --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class TubeSpectrum:
    """Photons per energy bin leaving a tungsten-anode tube, per mAs, per cm² at 1 m from the focal spot.

    ``energy_kev`` are the bin centres, ``bin_width_kev`` apart, the first bin starting at
    ``bin_width_kev`` or above; the last bin ends at ``kvp_kv``.
    """

    energy_kev: FloatArray
    fluence_per_mas_cm2: FloatArray
    bin_width_kev: float
    kvp_kv: float
    filtration_mm_al: float
    anode_angle_deg: float

    @property
    def edges_kev(self) -> FloatArray:
        """The bin edges: one more than there are bins."""
        return np.append(self.energy_kev - 0.5 * self.bin_width_kev,
                         self.energy_kev[-1] + 0.5 * self.bin_width_kev)


def tube_spectrum(kvp_kv: float = DEFAULT_KVP_KV, filtration_mm_al: float = DEFAULT_FILTRATION_MM_AL,
                  anode_angle_deg: float = DEFAULT_ANODE_ANGLE_DEG,
                  bin_width_kev: float = DEFAULT_BIN_WIDTH_KEV) -> TubeSpectrum:
    """The spectrum ``spekpy`` computes for a W anode at ``kvp_kv`` behind ``filtration_mm_al`` of Al.

    Works offline (spekpy ships its tables). Raises ValueError for a voltage outside 30–300 kV (spekpy's
    tungsten range), a negative filtration or a bin width that is not positive.
    """
    problems = []
    if not 30.0 <= kvp_kv <= 300.0:
        problems.append(f"kvp_kv {kvp_kv} outside 30–300 kV")
    if filtration_mm_al < 0.0:
        problems.append(f"filtration_mm_al {filtration_mm_al} < 0")
    if not bin_width_kev > 0.0:
        problems.append(f"bin_width_kev {bin_width_kev} must be > 0")
    if problems:
        raise ValueError("; ".join(problems))
    energy, fluence = _spekpy_spectrum(float(kvp_kv), float(filtration_mm_al), float(anode_angle_deg),
                                       float(bin_width_kev))
    return TubeSpectrum(energy, fluence, float(bin_width_kev), float(kvp_kv), float(filtration_mm_al),
                        float(anode_angle_deg))


@functools.lru_cache(maxsize=64)
def _spekpy_spectrum(kvp_kv: float, filtration_mm_al: float, anode_angle_deg: float,
                     bin_width_kev: float) -> tuple[FloatArray, FloatArray]:
    """spekpy's bins and fluence for these arguments, computed once per process (about 0.8 s each: every
    stream and calibration of the same tube shares them); read-only arrays, so no caller can change them."""
    import spekpy  # type: ignore[import-untyped]  # heavy (its tables load on first use): only when asked

    spek = spekpy.Spek(kvp=kvp_kv, th=anode_angle_deg, targ="W", dk=bin_width_kev)
    if filtration_mm_al > 0.0:
        spek.filter("Al", filtration_mm_al)
    energy, fluence = spek.get_spectrum(diff=False)
    out = np.array(energy, dtype=np.float64), np.array(fluence, dtype=np.float64)
    for a in out:
        a.flags.writeable = False
    return out


def photons_per_pixel_line(spectrum: TubeSpectrum, tube_power_w: float = 200.0,
                           source_detector_mm: float = 1000.0, pixel_area_mm2: float = 0.01,
                           line_period_s: float = 1.0 / 3500.0, min_energy_kev: float = 10.0) -> float:
    """Photons above ``min_energy_kev`` reaching one pixel in one line, from the tube's power and geometry.

    Current = power / voltage; fluence falls with the inverse square of the distance from the 1 m of the
    spectrum; no attenuation in air, no sensor efficiency.
    """
    current_ma = tube_power_w / spectrum.kvp_kv
    fluence_cm2 = float(spectrum.fluence_per_mas_cm2[spectrum.energy_kev > min_energy_kev].sum())
    inverse_square = (1000.0 / source_detector_mm) ** 2
    return fluence_cm2 * current_ma * line_period_s * inverse_square * pixel_area_mm2 / 100.0


def line_exposure_mas_cm2(current_ma: float, line_period_s: float, source_detector_mm: float = 1000.0,
                          pixel_area_mm2: float = 0.01, flux_scale: float = 1.0) -> float:
    """One pixel's exposure in one line, in the spectrum's units (mA·s × cm² at 1 m from the focal spot).

    ``current_ma × line_period_s`` is the charge through the tube while the line integrates,
    ``(1000 / source_detector_mm)²`` the inverse square from the spectrum's 1 m to the detector,
    ``pixel_area_mm2 / 100`` the pixel's area in cm². Times the spectrum's fluence per bin
    (photons / (mA·s·cm²) at 1 m) it gives the photons per bin reaching the pixel in one line.
    ``flux_scale`` multiplies the whole: a free factor (see :class:`DetectorSettings`).
    Raises ValueError unless every argument is > 0.
    """
    args = {"current_ma": current_ma, "line_period_s": line_period_s, "source_detector_mm": source_detector_mm,
            "pixel_area_mm2": pixel_area_mm2, "flux_scale": flux_scale}
    bad = [f"{k} {v} must be > 0" for k, v in args.items() if not v > 0.0]
    if bad:
        raise ValueError("; ".join(bad))
    return current_ma * line_period_s * (1000.0 / source_detector_mm) ** 2 * pixel_area_mm2 / 100.0 * flux_scale


# --- attenuation ---------------------------------------------------------------------------------------

def attenuation_per_mm(material: Material, energy_kev: ArrayLike) -> FloatArray:
    """Linear attenuation coefficient μ (1/mm) of the material at the energies (keV), from xraydb; a new
    array of the energies' shape."""
    energy = np.asarray(energy_kev, dtype=np.float64)
    mu = _mu_per_mm(material.formula, material.density_g_cm3, energy.shape, energy.tobytes())
    return mu.copy()


@functools.lru_cache(maxsize=512)
def _mu_per_mm(formula: str, density_g_cm3: float, shape: tuple[int, ...], energy_kev: bytes) -> FloatArray:
    """xraydb's μ (1/mm) of ``formula`` at ``density_g_cm3`` at the energies (keV, float64 bytes of
    ``shape``), computed once per process: every stream of the same scanner asks for the same bins."""
    energy_ev = np.frombuffer(energy_kev, dtype=np.float64).reshape(shape) * 1000.0
    mu_cm: FloatArray = np.asarray(xraydb.material_mu(formula, energy_ev, density_g_cm3), dtype=np.float64)
    return mu_cm / 10.0


@dataclass(frozen=True)
class BeltLayer:
    """The belt in the beam under every pixel: its material and thickness (a light PVC belt, 1.5–3 mm)."""

    material: Material = BELT_PVC
    thickness_mm: float = 2.0


DEFAULT_BELT = BeltLayer()
"""2 mm of PVC belt."""

NO_BELT = BeltLayer(thickness_mm=0.0)
"""No belt in the beam: for transmissions of bare slabs."""


# --- detector ------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class DetectorSettings:
    """A photon-counting line detector: its pixels' thresholds, their spreads, defects and count scale.

    ``gain_sigma`` is the relative standard deviation of the pixels' sensitivity, ``threshold_sigma_kev``
    that of each of a pixel's two thresholds (drawn independently). ``gain_drift_per_h`` and
    ``threshold_drift_kev_per_h`` are the standard deviations over pixels of how fast each pixel's gain
    (relative) and each of its thresholds (keV) move away from what they were at the flat field, which
    was taken ``flat_field_age_h`` before the first line (:class:`DriftMap`). A noisy pixel's counts are scaled by
    a factor drawn per line with standard deviation ``noisy_sigma_fraction``. ``open_beam_counts_te`` is the mean TE
    count per line of a pixel of unit gain and nominal threshold with nothing, not even the belt, in the
    beam. ``sensor_cdte_mm`` is the sensor's thickness (0: every photon that reaches it is absorbed).
    Construction validates everything and raises one ValueError listing every problem.
    """

    n_pixels: int = 8000
    te_threshold_kev: float = 10.0
    he_threshold_kev: float = 60.0
    threshold_sigma_kev: float = 1.5
    gain_sigma: float = 0.03
    n_dead_pixels: int = 4
    n_noisy_pixels: int = 4
    noisy_sigma_fraction: float = 0.1
    open_beam_counts_te: float = 2000.0
    sensor_cdte_mm: float = 0.75
    exposure_mas_cm2: float = 0.0
    line_period_s: float = 1.0 / 3500.0
    dead_time_ns: float = 0.0
    paralyzable: bool = True
    pixel_pitch_mm: float = 0.1
    charge_cloud_um: float = 0.0
    gain_drift_per_h: float = 0.0
    threshold_drift_kev_per_h: float = 0.0
    flat_field_age_h: float = 0.0

    @property
    def drifts(self) -> bool:
        """Whether the pixels drift away from their flat field (:class:`DriftMap`)."""
        return self.gain_drift_per_h > 0.0 or self.threshold_drift_kev_per_h > 0.0

    @property
    def sharing_fraction(self) -> float:
        """Share of photons absorbed within ``charge_cloud_um`` of a pixel border: 1 − (1 − 2r/p)² ≈ 4r/p."""
        edge = 2.0 * self.charge_cloud_um / 1000.0 / self.pixel_pitch_mm
        return float(1.0 - (1.0 - min(edge, 1.0)) ** 2)

    def __post_init__(self) -> None:
        problems = []
        if self.n_pixels < 1:
            problems.append(f"n_pixels {self.n_pixels} < 1")
        if not 0.0 < self.te_threshold_kev < self.he_threshold_kev:
            problems.append(f"thresholds must satisfy 0 < TE ({self.te_threshold_kev}) < HE "
                            f"({self.he_threshold_kev}) keV")
        for name in ("threshold_sigma_kev", "gain_sigma", "noisy_sigma_fraction", "sensor_cdte_mm"):
            if getattr(self, name) < 0.0:
                problems.append(f"{name} {getattr(self, name)} < 0")
        if self.n_dead_pixels < 0 or self.n_noisy_pixels < 0:
            problems.append("pixel defect counts must be >= 0")
        if self.n_dead_pixels + self.n_noisy_pixels > self.n_pixels:
            problems.append(f"{self.n_dead_pixels} dead + {self.n_noisy_pixels} noisy pixels > "
                            f"{self.n_pixels} pixels")
        if not self.open_beam_counts_te > 0.0:
            problems.append(f"open_beam_counts_te {self.open_beam_counts_te} must be > 0")
        for name in ("exposure_mas_cm2", "dead_time_ns", "charge_cloud_um", "gain_drift_per_h",
                     "threshold_drift_kev_per_h", "flat_field_age_h"):
            if getattr(self, name) < 0.0:
                problems.append(f"{name} {getattr(self, name)} < 0")
        for name in ("line_period_s", "pixel_pitch_mm"):
            if not getattr(self, name) > 0.0:
                problems.append(f"{name} {getattr(self, name)} must be > 0")
        if self.pixel_pitch_mm > 0.0 and not 2.0 * self.charge_cloud_um / 1000.0 < self.pixel_pitch_mm:
            problems.append(f"charge_cloud_um {self.charge_cloud_um} must be < half the pixel pitch "
                            f"({self.pixel_pitch_mm} mm)")
        if problems:
            raise ValueError("detector settings: " + "; ".join(problems))


@dataclass(frozen=True)
class PixelMap:
    """What every pixel of one detector is: its thresholds (keV), its gain, whether it is dead or noisy."""

    te_threshold_kev: FloatArray
    he_threshold_kev: FloatArray
    gain: FloatArray
    dead: BoolArray
    noisy: BoolArray

    @property
    def n_pixels(self) -> int:
        """How many pixels the map describes."""
        return len(self.gain)


def draw_pixel_map(settings: DetectorSettings, rng: np.random.Generator) -> PixelMap:
    """One detector's pixels drawn from the settings' spreads: the same generator state, the same detector.

    Thresholds are Gaussian about the nominal ones (a pixel's HE threshold is kept ≥ its TE threshold),
    gains Gaussian about 1 (clipped at 0); the dead and the noisy pixels are distinct, drawn uniformly.
    """
    n = settings.n_pixels
    te = settings.te_threshold_kev + settings.threshold_sigma_kev * rng.standard_normal(n)
    he = np.maximum(settings.he_threshold_kev + settings.threshold_sigma_kev * rng.standard_normal(n), te)
    gain = np.maximum(1.0 + settings.gain_sigma * rng.standard_normal(n), 0.0)
    bad = rng.choice(n, size=settings.n_dead_pixels + settings.n_noisy_pixels, replace=False)
    dead = np.zeros(n, dtype=np.bool_)
    noisy = np.zeros(n, dtype=np.bool_)
    dead[bad[:settings.n_dead_pixels]] = True
    noisy[bad[settings.n_dead_pixels:]] = True
    return PixelMap(te, he, gain, dead, noisy)


def ideal_pixel_map(settings: DetectorSettings) -> PixelMap:
    """The settings' pixels with the nominal thresholds, unit gain and no defects."""
    ones = np.ones(settings.n_pixels, dtype=np.float64)
    none = np.zeros(settings.n_pixels, dtype=np.bool_)
    return PixelMap(settings.te_threshold_kev * ones, settings.he_threshold_kev * ones, ones, none,
                    none.copy())


@dataclass(frozen=True)
class DriftMap:
    """How each pixel moves away from its flat field with time: relative gain and TE and HE thresholds
    (keV), each per hour, linear — the first-order model of the slow drift between two flat fields (CdTe
    polarisation changes a pixel's sensitivity; the comparators' thresholds move with the electronics'
    temperature). ``age_h`` is how long before line 0 the flat field was taken; a line's time is its index
    times ``line_period_s`` (the belt at its nominal speed: the twin's lines count travel, not time)."""

    gain_per_h: FloatArray
    te_kev_per_h: FloatArray
    he_kev_per_h: FloatArray
    age_h: float
    line_period_s: float

    def hours(self, first_line: int, n_lines: int) -> FloatArray:
        """Time since the flat field (h) at the middle of each of these lines."""
        lines = first_line + np.arange(n_lines, dtype=np.float64) + 0.5
        out: FloatArray = self.age_h + lines * (self.line_period_s / 3600.0)
        return out

    def apply(self, first_line: int, te: FloatArray, he: FloatArray, slope_te: FloatArray | None,
              slope_he: FloatArray | None) -> tuple[FloatArray, FloatArray]:
        """Drifted expected counts of lines ``first_line`` … (rows of ``te``/``he``): gain times the counts
        with each threshold moved by its rate × time, to first order (the slopes, per keV; None: no
        threshold drift). HE stays ≤ TE and both ≥ 0."""
        t = self.hours(first_line, te.shape[0])[:, None]
        gain = np.maximum(1.0 + self.gain_per_h[None, :] * t, 0.0)
        if slope_te is not None and slope_he is not None:
            te = te + (self.te_kev_per_h[None, :] * t) * slope_te
            he = he + (self.he_kev_per_h[None, :] * t) * slope_he
        te_d = np.maximum(gain * te, 0.0)
        return te_d, np.clip(gain * he, 0.0, te_d)


def draw_drift(settings: DetectorSettings, rng: np.random.Generator, factor: int = 1) -> DriftMap | None:
    """The drift rates of one detector (None if it does not drift): each native pixel's rates Gaussian with
    the settings' standard deviations, independent; a pixel binned from ``factor`` native pixels across
    drifts at their mean rate."""
    if not settings.drifts:
        return None
    n = settings.n_pixels

    def rates(sigma: float) -> FloatArray:
        native = sigma * rng.standard_normal(n)
        out: FloatArray = native.reshape(n // factor, factor).mean(axis=1)
        return out

    return DriftMap(rates(settings.gain_drift_per_h), rates(settings.threshold_drift_kev_per_h),
                    rates(settings.threshold_drift_kev_per_h), settings.flat_field_age_h,
                    settings.line_period_s * factor)


# --- precomputed response ------------------------------------------------------------------------------

@dataclass(frozen=True)
class BeamResponse:
    """Everything a line's expected counts need, precomputed: the fast path's tables.

    ``mu_per_mm[m, k]`` is material m's attenuation in coarse bin k, ``weight_te[p, k]`` and
    ``weight_he[p, k]`` the expected counts of pixel p from bin k through the belt alone; ``bin_edges_kev``
    the coarse bins' edges (n_bins + 1). Pile-up (:func:`pile_up`): ``dead_time_lines`` is the dead time
    over the line period (0: none), ``pair_spill`` the share of pairs of photons both between the two
    thresholds whose summed energy exceeds the HE threshold (open beam), ``native_per_pixel`` how many
    native pixel-lines a pixel's counts sum (binning: f²). ``slope_te`` and ``slope_he`` (only for a
    detector whose thresholds drift) are the weights' derivatives by the pixel's threshold, per keV.
    """

    materials: tuple[Material, ...]
    bin_edges_kev: FloatArray
    mu_per_mm: Float32Array
    weight_te: Float32Array
    weight_he: Float32Array
    dead: BoolArray
    noisy: BoolArray
    noisy_sigma_fraction: float
    belt: BeltLayer
    dead_time_lines: float = 0.0
    paralyzable: bool = True
    pair_spill: float = 0.0
    native_per_pixel: int = 1
    slope_te: Float32Array | None = None
    slope_he: Float32Array | None = None

    @property
    def n_pixels(self) -> int:
        """Pixels per line."""
        return int(self.weight_te.shape[0])

    @property
    def n_bins(self) -> int:
        """Coarse energy bins of the fast path."""
        return int(self.mu_per_mm.shape[1])

    def material_index(self, name: str) -> int:
        """The column of the named material in a path-length array."""
        for i, m in enumerate(self.materials):
            if m.name == name:
                return i
        raise KeyError(name)


def _above_fraction(threshold_kev: FloatArray, edges_kev: FloatArray) -> FloatArray:
    """(pixels, fine bins): the fraction of each fine bin above each pixel's threshold (flat in the bin)."""
    lo = edges_kev[:-1][None, :]
    hi = edges_kev[1:][None, :]
    frac: FloatArray = np.clip((hi - threshold_kev[:, None]) / (hi - lo), 0.0, 1.0)
    return frac


def _counted_fraction(threshold_kev: FloatArray, edges_kev: FloatArray, energy_kev: FloatArray,
                      share: float) -> FloatArray:
    """(pixels, fine bins): expected counts above each pixel's threshold per photon absorbed in the pixel.

    Without charge sharing (``share`` 0) it is :func:`_above_fraction`. A shared photon of energy E leaves
    u·E here and (1 − u)·E in the neighbour, u ~ U(0, 1): each part exceeds the threshold T with
    probability (1 − T/E)⁺, so the photon counts 2·(1 − T/E)⁺ times in all; in a uniform beam the
    neighbours give a pixel as many parts as it gives them, so that is its expected count per photon.
    """
    whole = _above_fraction(threshold_kev, edges_kev)
    if share <= 0.0:
        return whole
    split = 2.0 * np.clip(1.0 - threshold_kev[:, None] / energy_kev[None, :], 0.0, None)
    counted: FloatArray = (1.0 - share) * whole + share * split
    return counted


def _pair_spill(energy_kev: FloatArray, detected: FloatArray, settings: DetectorSettings) -> float:
    """Share of pairs of photons both between the nominal thresholds whose summed energy exceeds HE."""
    low = (energy_kev > settings.te_threshold_kev) & (energy_kev <= settings.he_threshold_kev)
    e = energy_kev[low]
    p = detected[low] / max(float(detected[low].sum()), 1e-300)
    over = (e[:, None] + e[None, :]) > settings.he_threshold_kev
    return float(p @ over @ p)


def pile_up(response: BeamResponse, expected_te: ArrayLike,
            expected_he: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Expected recorded TE and HE counts of a counter with dead time: the true ones if it has none.

    Per native pixel and line the true count above TE is λ = λ_TE / ``native_per_pixel`` and
    x = n·τ = λ·``dead_time_lines``. Recorded: λ_TE·e^(−x) (paralyzable) or λ_TE/(1 + x) (non-
    paralyzable) — Knoll, *Radiation Detection and Measurement*, ch. 4. A recorded event that held a
    second photon within τ (share 1 − e^(−x), to first order: three or more are counted as two) counts at
    the pair's summed energy: above HE if either photon was (1 − p_L²), or if both were between the
    thresholds and their sum exceeds HE (p_L²·``pair_spill``), p_L = 1 − λ_HE/λ_TE.
    """
    lam_te = np.asarray(expected_te, dtype=np.float64)
    lam_he = np.asarray(expected_he, dtype=np.float64)
    if response.dead_time_lines <= 0.0:
        return lam_te, lam_he
    x = lam_te / response.native_per_pixel * response.dead_time_lines
    kept = np.exp(-x) if response.paralyzable else 1.0 / (1.0 + x)
    with np.errstate(invalid="ignore", divide="ignore"):
        p_low = np.where(lam_te > 0.0, np.clip(1.0 - lam_he / lam_te, 0.0, 1.0), 0.0)
    pair = 1.0 - np.exp(-x)
    pair_high = 1.0 - p_low ** 2 * (1.0 - response.pair_spill)
    te = lam_te * kept
    he: FloatArray = te * ((1.0 - pair) * (1.0 - p_low) + pair * pair_high)
    return te, np.minimum(he, te)


def _group_starts(log_mu: FloatArray, max_spread: float, forced: frozenset[int]) -> list[int]:
    """Greedy grouping of fine bins: a new group starts at every forced index and wherever some material's
    ln μ would leave the range ``max_spread`` wide that the group has spanned so far."""
    starts = [0]
    lo = log_mu[:, 0].copy()
    hi = lo.copy()
    for f in range(1, log_mu.shape[1]):
        col = log_mu[:, f]
        new_lo = np.minimum(lo, col)
        new_hi = np.maximum(hi, col)
        if f in forced or float(np.max(new_hi - new_lo)) > max_spread:
            starts.append(f)
            lo = col.copy()
            hi = col.copy()
        else:
            lo, hi = new_lo, new_hi
    return starts


def _coarse_starts(log_mu: FloatArray, n_bins: int, forced: frozenset[int]) -> list[int]:
    """Group starts giving at most ``n_bins`` groups (if the forced ones allow) with the smallest ln μ
    spread that bisection finds."""
    n_fine = log_mu.shape[1]
    if n_bins >= n_fine:
        return list(range(n_fine))
    lo, hi = 0.0, float(np.ptp(log_mu, axis=1).max()) + 1.0
    for _ in range(_BISECT_STEPS):
        mid = 0.5 * (lo + hi)
        if len(_group_starts(log_mu, mid, forced)) > n_bins:
            lo = mid
        else:
            hi = mid
    return _group_starts(log_mu, hi, forced)


def _threshold_starts(edges_kev: FloatArray, settings: DetectorSettings) -> frozenset[int]:
    """Fine bins that start a coarse bin: those nearest to the nominal HE threshold and ±1σ, ±2σ, ±3σ
    about it (at least a fine bin apart).

    A pixel whose threshold cuts a coarse bin sees only part of it, whose mean μ differs from the bin's:
    narrow bins about the threshold keep that error small. The TE threshold needs none: μ falls so
    steeply near 10 keV that the ln μ criterion makes 1 keV bins there anyway.
    """
    step = max(settings.threshold_sigma_kev, edges_kev[1] - edges_kev[0])
    forced = set()
    for j in range(-3, 4):
        f = int(np.argmin(np.abs(edges_kev[:-1] - (settings.he_threshold_kev + j * step))))
        if f > 0:
            forced.add(f)
    return frozenset(forced)


def build_response(spectrum: TubeSpectrum, settings: DetectorSettings, pixels: PixelMap,
                   materials: Sequence[Material], belt: BeltLayer = DEFAULT_BELT,
                   n_bins: int | None = DEFAULT_N_BINS) -> BeamResponse:
    """The fast path's tables for these pixels and these materials (one path-length column each).

    ``n_bins=None`` keeps every fine bin: :func:`expected_counts` then *is* the exact fine-grid sum (slow;
    for reference). Bins below the lowest pixel threshold carry no weight and are dropped. Dead pixels get
    zero weight. Raises ValueError when the pixel map's size is not the settings' or no material is given.
    """
    if pixels.n_pixels != settings.n_pixels:
        raise ValueError(f"pixel map has {pixels.n_pixels} pixels, settings {settings.n_pixels}")
    if not materials:
        raise ValueError("at least one material")
    if n_bins is not None and n_bins < 1:
        raise ValueError(f"n_bins {n_bins} < 1")
    edges = spectrum.edges_kev
    lowest = float(pixels.te_threshold_kev.min()) - (1.0 if settings.threshold_drift_kev_per_h > 0.0 else 0.0)
    first = max(int(np.searchsorted(edges, lowest, side="right")) - 1, 0)  # (room for the slopes' −0.5 keV)
    edges = edges[first:]
    energy = spectrum.energy_kev[first:]
    fluence = spectrum.fluence_per_mas_cm2[first:]

    def mu_of(material: Material) -> FloatArray:  # on the spectrum's whole grid: one xraydb call per tube
        return attenuation_per_mm(material, spectrum.energy_kev)[first:]

    efficiency = np.ones_like(energy)
    if settings.sensor_cdte_mm > 0.0:
        efficiency = 1.0 - np.exp(-mu_of(CDTE) * settings.sensor_cdte_mm)
    detected = fluence * efficiency  # photons per bin that the sensor absorbs, open beam
    nominal_te = _above_fraction(np.array([settings.te_threshold_kev]), edges)[0]
    if settings.exposure_mas_cm2 > 0.0:
        scale = settings.exposure_mas_cm2
    else:
        scale = settings.open_beam_counts_te / float(np.sum(detected * nominal_te))
    belt_transmission = np.exp(-mu_of(belt.material) * belt.thickness_mm)
    through_belt = detected * belt_transmission

    mu = np.stack([mu_of(m) for m in materials])  # (materials, fine bins)
    if n_bins is None:
        starts = list(range(len(energy)))
    else:
        starts = _coarse_starts(np.log(mu), n_bins, _threshold_starts(edges, settings))
    idx = np.asarray(starts)
    # spectrum-weighted mean μ of each coarse bin (weights: what reaches the detector through the belt)
    w_sum = np.add.reduceat(through_belt, idx)
    # A bin that (almost) nothing reaches through the belt — below a low threshold, above the tube's
    # voltage — counts nothing; its μ is the plain mean over its energies, finite and never weighted, not a
    # ratio of two vanishing sums (which once gave 1700 /mm and, under a groove, exp overflow).
    lit = w_sum > _DARK_BIN_SHARE * float(w_sum.sum())
    widths = np.diff(np.append(idx, len(energy)))
    w_safe = np.where(lit, w_sum, 1.0)[None, :]
    mu_plain = np.add.reduceat(mu, idx, axis=1) / widths[None, :]
    mu_mean = np.where(lit[None, :], np.add.reduceat(mu * through_belt[None, :], idx, axis=1) / w_safe, mu_plain)
    # matched at one mean free path of each material in each bin (exact there, not only at t → 0)
    mean_fine = np.repeat(mu_mean, widths, axis=1)
    kept = np.add.reduceat(np.exp(-mu / mean_fine) * through_belt[None, :], idx, axis=1) / w_safe
    mu_coarse = np.where(lit[None, :], -mu_mean * np.log(np.maximum(kept, 1e-300)), mu_mean)

    per_pixel = scale * pixels.gain * ~pixels.dead  # (pixels,)
    share = settings.sharing_fraction

    def weights(threshold_kev: FloatArray) -> FloatArray:
        w: FloatArray = np.add.reduceat(_counted_fraction(threshold_kev, edges, energy, share) * through_belt,
                                        idx, axis=1) * per_pixel[:, None]
        return w

    weight_te = weights(pixels.te_threshold_kev)
    weight_he = weights(pixels.he_threshold_kev)
    weight_te[weight_te < _MIN_WEIGHT] = 0.0
    weight_he[weight_he < _MIN_WEIGHT] = 0.0
    slopes: tuple[Float32Array | None, Float32Array | None] = (None, None)
    if settings.threshold_drift_kev_per_h > 0.0:  # central differences over ±0.5 keV, per keV
        slopes = tuple(np.ascontiguousarray(weights(t + 0.5) - weights(t - 0.5), dtype=np.float32)  # type: ignore[assignment]
                       for t in (pixels.te_threshold_kev, pixels.he_threshold_kev))
    coarse_edges = np.append(edges[idx], edges[-1])
    return BeamResponse(
        materials=tuple(materials),
        bin_edges_kev=coarse_edges,
        mu_per_mm=np.ascontiguousarray(mu_coarse, dtype=np.float32),
        weight_te=np.ascontiguousarray(weight_te, dtype=np.float32),
        weight_he=np.ascontiguousarray(weight_he, dtype=np.float32),
        dead=pixels.dead.copy(),
        noisy=pixels.noisy.copy(),
        noisy_sigma_fraction=settings.noisy_sigma_fraction,
        belt=belt,
        dead_time_lines=settings.dead_time_ns * 1e-9 / settings.line_period_s,
        paralyzable=settings.paralyzable,
        pair_spill=_pair_spill(energy, through_belt, settings) if settings.dead_time_ns > 0.0 else 0.0,
        slope_te=slopes[0],
        slope_he=slopes[1],
    )


# --- per line ------------------------------------------------------------------------------------------

def expected_counts(response: BeamResponse, path_mm: ArrayLike) -> tuple[Float32Array, Float32Array]:
    """Expected TE and HE counts (float32) of every pixel through the given path lengths.

    ``path_mm`` has shape (..., n_pixels, n_materials): the length (mm) of each pixel's ray in each of the
    response's materials, columns in ``response.materials`` order, the belt not included (it is always
    there; a negative length of the belt's own material, down to minus its thickness, is belt that is
    missing: a groove). Returns two arrays of shape (..., n_pixels). Expected HE ≤ expected TE, and more
    path length in any material never raises either. Raises ValueError on a shape mismatch or a negative
    length.
    """
    te, he = _transmitted_sums(response, path_mm, (response.weight_te, response.weight_he))
    return te, he


def threshold_slopes(response: BeamResponse, path_mm: ArrayLike) -> tuple[Float32Array, Float32Array]:
    """How the expected TE and HE counts of :func:`expected_counts` change per keV of each pixel's
    threshold (negative: a higher threshold counts fewer photons). ValueError for a response without
    slopes (its detector's thresholds do not drift)."""
    if response.slope_te is None or response.slope_he is None:
        raise ValueError("this response has no threshold slopes (threshold_drift_kev_per_h is 0)")
    te, he = _transmitted_sums(response, path_mm, (response.slope_te, response.slope_he))
    return te, he


def _transmitted_sums(response: BeamResponse, path_mm: ArrayLike, weights: tuple[Float32Array, ...]
                      ) -> tuple[Float32Array, ...]:
    """Σ_k T_k(path) · w[p, k] for each of ``weights``: the transmissions computed once, in cache-sized steps."""
    t = np.asarray(path_mm, dtype=np.float32)
    n_pix, n_mat = response.n_pixels, len(response.materials)
    if t.ndim < 2 or t.shape[-2:] != (n_pix, n_mat):
        raise ValueError(f"path_mm shape {t.shape} does not end in (pixels, materials) = ({n_pix}, {n_mat})")
    lead = t.shape[:-2]
    flat = np.ascontiguousarray(t.reshape(-1, n_pix, n_mat))
    if flat.size and float(flat.min()) < 0.0:
        belt = [k for k, m in enumerate(response.materials) if m.name == response.belt.material.name]
        others = np.delete(flat, belt, axis=2)
        if (others.size and float(others.min()) < 0.0) or (
                belt and float(flat[..., belt[0]].min()) < -response.belt.thickness_mm - 1e-6):
            raise ValueError("negative path length (below the belt's thickness in the belt's material)")
    n_rows = flat.shape[0]
    out = tuple(np.empty((n_rows, n_pix), dtype=np.float32) for _ in weights)
    step = max(1, _CHUNK_ELEMENTS // (n_pix * response.n_bins))
    neg_mu = -response.mu_per_mm
    for r in range(0, n_rows, step):
        block = flat[r:r + step]
        rows = block.shape[0]
        transmitted = (block.reshape(rows * n_pix, n_mat) @ neg_mu).reshape(rows, n_pix, response.n_bins)
        np.clip(transmitted, _MIN_EXPONENT, _MAX_EXPONENT, out=transmitted)
        np.exp(transmitted, out=transmitted)
        for w, o in zip(weights, out, strict=True):
            np.einsum("lpk,pk->lp", transmitted, w, out=o[r:r + rows])
    return tuple(o.reshape((*lead, n_pix)) for o in out)


def open_counts(response: BeamResponse) -> tuple[Float32Array, Float32Array]:
    """Expected TE and HE counts of every pixel with only the belt in the beam (what a flat field sees)."""
    return (response.weight_te.sum(axis=1, dtype=np.float32),
            response.weight_he.sum(axis=1, dtype=np.float32))


def transmission(response: BeamResponse, path_mm: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """T_TE and T_HE: expected counts through the path lengths over the counts through the belt alone.

    Shapes as :func:`expected_counts`; a dead pixel's transmission is NaN.
    """
    te, he = expected_counts(response, path_mm)
    te0, he0 = open_counts(response)
    with np.errstate(invalid="ignore", divide="ignore"):
        t_te = np.where(response.dead, np.nan, te / te0).astype(np.float64)
        t_he = np.where(response.dead, np.nan, he / he0).astype(np.float64)
    return t_te, t_he


def sample_counts(response: BeamResponse, expected_te: ArrayLike, expected_he: ArrayLike,
                  rng: np.random.Generator) -> tuple[UInt16Array, UInt16Array]:
    """Counts the detector reads: Poisson draws about the expected counts, defects applied, uint16.

    HE is Poisson(λ_HE); TE is HE plus an independent Poisson(λ_TE − λ_HE) (the photons between the two
    thresholds), so TE ≥ HE in every sample. A noisy pixel's two counts are scaled together by a factor
    ``1 + noisy_sigma_fraction·z`` drawn per line (z standard normal, the factor clipped at 0): a gain that
    flickers, mean-preserving, which adds variance (σ·λ)² and keeps TE ≥ HE. Dead pixels read 0; counts are
    clipped to 0 … 65535. Shapes as the expected counts (..., n_pixels). A response with dead time first
    turns the true expected counts into recorded ones (:func:`pile_up`).
    """
    lam_te, lam_he = pile_up(response, expected_te, expected_he)
    he = rng.poisson(lam_he).astype(np.float64)
    between = rng.poisson(np.maximum(lam_te - lam_he, 0.0)).astype(np.float64)
    if np.any(response.noisy):
        cols = response.noisy
        z = rng.standard_normal(he[..., cols].shape)
        factor = np.maximum(1.0 + response.noisy_sigma_fraction * z, 0.0)
        he[..., cols] = np.rint(he[..., cols] * factor)
        between[..., cols] = np.rint(between[..., cols] * factor)
    te = he + between
    te[..., response.dead] = 0.0
    he[..., response.dead] = 0.0
    return (np.clip(te, 0, COUNT_MAX).astype(np.uint16), np.clip(he, 0, COUNT_MAX).astype(np.uint16))
