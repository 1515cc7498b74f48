"""The X-ray twin's line stream: what the encoder-triggered dual-energy line scanner delivers.

:class:`XrayLineStream` implements :class:`cell.io.links.lines.LineSource`. It is driven by belt travel, never
by a clock: ``advance(travel_mm, now_ns)`` says the belt moved this far by ``now_ns`` (or
``advance_at_speed(speed_mm_s, now_ns)``, the travel since the previous call at that speed), and every
line pitch of travel completes one line; ``read()`` hands the lines out. A stopped belt completes none.

**Lines and tags.** Line ``i`` integrates the belt strip ``s ∈ [i·p, (i+1)·p)`` of the scene
(:mod:`cell.sim.xray.scene`) and is complete when the travel reaches ``(i+1)·p``: it is tagged with the
encoder count there, ``c₀ + ⌊(i+1)·p·counts_per_mm⌋`` (10 counts/mm: +1 per native line, +4 per binned
line), and with the time at which the travel got there (interpolated inside the ``advance`` call that
crossed it). At its tag the strip's centre is p/2 downstream of the scan line. A belt that runs back
completes no lines until it has come forward past the furthest point it had reached.

**Native and binned.** With the native response (0.1 mm, 8000 px) each line is one row of native pixels.
In *detector-binned* mode (``binning`` f = 4: 0.4 mm, 2000 px, 875 lines/s at 0.35 m/s) a binned pixel's
count is the **sum** of the counts of its f×f native pixels (f pixels across × f consecutive lines), as
charge- or count-summing binning does: a sum of independent Poisson counts is Poisson with the summed
mean, so nothing is lost and the count stays an integer. The open-beam level is therefore f² times the
native one: 16 × 2000 × T_belt ≈ 30 000 counts at the physics default, half of the 16-bit range;
:func:`bin_response` refuses a detector whose brightest binned pixel would expect more than
:data:`BINNED_OPEN_BEAM_LIMIT` (there would be no headroom for the Poisson spread and gain drift).

The twin forms binned lines *directly*: the path lengths are sampled once per 0.4 mm pixel (at its
centre, or averaged over ``supersample``² points), and each binned pixel's weights are the sums of its f
native pixels' weights, times f lines (:func:`bin_response`). What is exact, and what is not:

* the expected binned counts equal the f×f sums of the native expected counts wherever the path is the
  same over the f×f native pixels (open belt, inside a part) — to float32 rounding; at an edge that cuts a
  binned pixel they differ (the mean of the transmissions is not the transmission of the mean path);
* the binned counts are Poisson about those means, i.e. distributed as the sum of the 16 native counts
  would be (their noise is not drawn per native pixel, so a binned line is not sample-for-sample the
  binning of a native line; :func:`bin_counts` is that binning, exact, for native output);
* a dead native pixel leaves its binned pixel at (f−1)/f of the signal (flat-field correction removes it);
  a noisy native pixel makes its binned pixel flicker with σ/f^1.5 (one of f columns, f independent lines).

**Determinism.** Lines are computed in blocks of ``block_lines``; the noise of block k comes from
``default_rng([seed, k])``. A line's counts depend only on the scene, the response, the seed, the block
size and its index, not on how the belt moved or how the lines were read (``render`` and
``advance``/``read`` agree).

**Speed.** Per block: rasterise only the parts that overlap it, evaluate the physics only on the columns
something covers and only for the materials present (the open belt's counts are precomputed), then draw
the Poisson counts of the whole block. ``python -m cell.bench.xray`` measures binned lines/s.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from cell.config import CellConfig
from cell.io.links.lines import Line
from cell.io.links.scanner import FanBeam
from cell.sim.xray.belt import BeltWear, merged
from cell.sim.xray.materials import LIBRARY, Material
from cell.sim.xray.physics import (
    COUNT_MAX,
    DEFAULT_BELT,
    BeamResponse,
    BeltLayer,
    DetectorSettings,
    DriftMap,
    TubeSpectrum,
    build_response,
    draw_drift,
    draw_pixel_map,
    expected_counts,
    line_exposure_mas_cm2,
    open_counts,
    sample_counts,
    threshold_slopes,
    tube_spectrum,
)
from cell.sim.xray.scene import Raster, Scene

Float32Array = NDArray[np.float32]
UInt16Array = NDArray[np.uint16]

BINNED_OPEN_BEAM_LIMIT = 60000.0
"""Most open-beam counts a binned pixel may expect (of 65 535): room for noise and gain drift."""

_EPS_MM = 1e-9


def bin_response(native: BeamResponse, factor: int) -> BeamResponse:
    """The response of a detector binning ``factor`` × ``factor`` native pixels into one (counts summed).

    Binned pixel j's weights are the sum of native pixels ``factor·j … factor·j + factor − 1``, times
    ``factor`` (lines); it is dead only if all its native pixels are, noisy if any is (flicker
    σ/factor^1.5). Raises ValueError if the pixel count is not a multiple of ``factor`` or the brightest
    binned pixel expects more than :data:`BINNED_OPEN_BEAM_LIMIT` open-beam TE counts.
    """
    if factor < 1 or native.n_pixels % factor:
        raise ValueError(f"{native.n_pixels} pixels do not bin by {factor}")
    if factor == 1:
        return native
    n = native.n_pixels // factor

    def grouped(a: NDArray[np.float32]) -> Float32Array:
        summed: Float32Array = (a.reshape(n, factor, -1).sum(axis=1, dtype=np.float64) * factor).astype(
            np.float32)
        return np.ascontiguousarray(summed)

    dead: NDArray[np.bool_] = np.asarray(native.dead.reshape(n, factor).all(axis=1))
    noisy: NDArray[np.bool_] = np.asarray(native.noisy.reshape(n, factor).any(axis=1))
    binned = replace(native, weight_te=grouped(native.weight_te), weight_he=grouped(native.weight_he),
                     dead=dead, noisy=noisy,
                     slope_te=None if native.slope_te is None else grouped(native.slope_te),
                     slope_he=None if native.slope_he is None else grouped(native.slope_he),
                     noisy_sigma_fraction=native.noisy_sigma_fraction / factor ** 1.5,
                     native_per_pixel=native.native_per_pixel * factor * factor)
    brightest = float(open_counts(binned)[0].max())
    if brightest > BINNED_OPEN_BEAM_LIMIT:
        raise ValueError(f"binned open beam {brightest:.0f} counts > {BINNED_OPEN_BEAM_LIMIT:.0f}: lower "
                         f"open_beam_counts_te, or with exposure_counts the tube power or flux_scale, or "
                         f"raise the belt speed (summing {factor}×{factor} pixels)")
    return binned


def bin_counts(te: UInt16Array, he: UInt16Array, factor: int) -> tuple[UInt16Array, UInt16Array]:
    """Native lines (rows, pixels) binned ``factor`` × ``factor`` by summing counts, clipped to uint16.

    Rows and pixels must be multiples of ``factor``; this is what a binning detector does to its native
    counts, exactly.
    """
    rows, px = te.shape
    if rows % factor or px % factor or he.shape != te.shape:
        raise ValueError(f"shape {te.shape} / {he.shape} does not bin by {factor}")

    def one(a: UInt16Array) -> UInt16Array:
        s = a.reshape(rows // factor, factor, px // factor, factor).sum(axis=(1, 3), dtype=np.uint32)
        out: UInt16Array = np.minimum(s, COUNT_MAX).astype(np.uint16)
        return out

    return one(te), one(he)


class PacingClock(Protocol):
    """What pacing needs of a clock (``cell.cyclic.clock.RealClock`` and ``SimClock`` have it)."""

    def now_ns(self) -> int:
        """The current monotonic time."""
        ...

    def sleep_until(self, deadline_ns: int) -> None:
        """Return at or after ``deadline_ns``."""
        ...


@dataclass(frozen=True)
class _Pending:
    index: int
    encoder_count: int
    t_ns: int


class XrayLineStream:
    """The twin's line scanner over a scene (see the module docstring).

    ``response`` is at the output resolution (native, or :func:`bin_response` of it) and must hold every
    material of the scene; ``pitch_mm`` is its pixel pitch, also the line pitch along travel (square
    pixels); ``fan`` the scanner's fan beam (None: vertical rays); ``drift`` how its pixels move away
    from the flat field (None: they do not; the response must carry threshold slopes for a threshold
    drift); ``wear`` the dirt and scratches on the belt (None: a clean belt); ``blur_mm`` the standard
    deviation of the image's blur across the line (0: none). Raises ValueError on a scene material missing
    from the response or a bad setting.
    """

    def __init__(self, scene: Scene, response: BeamResponse, pitch_mm: float, counts_per_mm: float, seed: int,
                 *, start_encoder_count: int = 0, start_ns: int = 0, block_lines: int = 64,
                 supersample: int = 1, fan: FanBeam | None = None, drift: DriftMap | None = None,
                 wear: BeltWear | None = None, blur_mm: float = 0.0) -> None:
        problems = []
        names = [m.name for m in response.materials]
        missing = sorted(scene.materials - set(names))
        if missing:
            problems.append(f"response lacks materials {missing}")
        if not pitch_mm > 0.0 or not counts_per_mm > 0.0:
            problems.append(f"pitch_mm {pitch_mm} and counts_per_mm {counts_per_mm} must be > 0")
        if not 0.0 <= blur_mm < 100.0:
            problems.append(f"blur_mm {blur_mm} must be in [0, 100)")
        if block_lines < 1 or supersample < 1:
            problems.append(f"block_lines {block_lines} and supersample {supersample} must be >= 1")
        if problems:
            raise ValueError("line stream: " + "; ".join(problems))
        self.scene = scene
        self.response = response
        self.pitch_mm = float(pitch_mm)
        self.counts_per_mm = float(counts_per_mm)
        self.seed = int(seed)
        self.start_encoder_count = int(start_encoder_count)
        self.block_lines = int(block_lines)
        self.supersample = int(supersample)
        self.fan = fan
        self.drift = drift
        self.wear = wear
        self.blur_mm = float(blur_mm)
        slopes = response.slope_te is not None and response.slope_he is not None
        self._open_slopes = ((response.slope_te.sum(axis=1), response.slope_he.sum(axis=1))  # type: ignore[union-attr]
                             if drift is not None and slopes else None)
        self._names = names
        self._open_te, self._open_he = open_counts(response)
        self._travel_mm = 0.0
        self._t_ns = int(start_ns)
        self._next_line = 0  # the line being integrated now
        self._pending: deque[_Pending] = deque()
        self._cached_block = -1
        self._cached: tuple[UInt16Array, UInt16Array] | None = None
        self._ahead: tuple[UInt16Array, UInt16Array, int, object] | None = None

    # --- geometry ---------------------------------------------------------------------------------------
    @property
    def n_pixels(self) -> int:
        """Pixels per line."""
        return self.response.n_pixels

    @property
    def travel_mm(self) -> float:
        """Belt travel since the start (it may have run back)."""
        return self._travel_mm

    @property
    def lines_completed(self) -> int:
        """Lines completed so far (read or not)."""
        return self._next_line

    def encoder_count_of(self, line_index: int) -> int:
        """The encoder count line ``line_index`` is tagged with (the count when it completed)."""
        return self.start_encoder_count + math.floor((line_index + 1) * self.pitch_mm * self.counts_per_mm
                                                     + 1e-6)

    def travel_to_next_line_mm(self) -> float:
        """How much further the belt must travel to complete the next line."""
        return max((self._next_line + 1) * self.pitch_mm - self._travel_mm, 0.0)

    def line_rate_hz(self, speed_mm_s: float) -> float:
        """Lines per second at a belt speed (3500 native, 875 binned at 350 mm/s)."""
        return speed_mm_s / self.pitch_mm

    # --- driving ----------------------------------------------------------------------------------------
    def advance(self, travel_mm: float, now_ns: int) -> int:
        """The belt moved ``travel_mm`` (negative: backwards) between the previous call and ``now_ns``;
        complete the lines that travel triggers and queue them for :meth:`read`. Returns how many."""
        start_mm, start_ns = self._travel_mm, self._t_ns
        end_mm = start_mm + float(travel_mm)
        made = 0
        while travel_mm > 0.0:
            trigger = (self._next_line + 1) * self.pitch_mm
            if trigger > end_mm + _EPS_MM:
                break
            frac = min(max((trigger - start_mm) / travel_mm, 0.0), 1.0)
            t_ns = start_ns + round(frac * (now_ns - start_ns))
            self._pending.append(_Pending(self._next_line, self.encoder_count_of(self._next_line), t_ns))
            self._next_line += 1
            made += 1
        self._travel_mm = end_mm
        self._t_ns = int(now_ns)
        return made

    def advance_at_speed(self, speed_mm_s: float, now_ns: int) -> int:
        """:meth:`advance` by the travel at ``speed_mm_s`` since the previous call's time."""
        return self.advance(speed_mm_s * (now_ns - self._t_ns) * 1e-9, now_ns)

    def read(self) -> Line | None:
        """The oldest completed line not yet read, or None (never blocks)."""
        if not self._pending:
            return None
        p = self._pending.popleft()
        te, he = self._block_counts(p.index // self.block_lines)
        row = p.index % self.block_lines
        return Line(he=he[row].copy(), te=te[row].copy(), line_index=p.index, encoder_count=p.encoder_count,
                    t_ns=p.t_ns)

    # --- as fast as possible ----------------------------------------------------------------------------
    def render(self, first_line: int, n_lines: int) -> tuple[UInt16Array, UInt16Array]:
        """TE and HE counts (n_lines, n_pixels) of lines ``first_line`` …: the same counts ``read`` gives."""
        te = np.empty((n_lines, self.n_pixels), dtype=np.uint16)
        he = np.empty_like(te)
        i = first_line
        while i < first_line + n_lines:
            block = i // self.block_lines
            b_te, b_he = self._block_counts(block)
            lo = i - block * self.block_lines
            hi = min(self.block_lines, first_line + n_lines - block * self.block_lines)
            te[i - first_line:i - first_line + hi - lo] = b_te[lo:hi]
            he[i - first_line:i - first_line + hi - lo] = b_he[lo:hi]
            i += hi - lo
        return te, he

    def expected(self, first_line: int, n_lines: int) -> tuple[Float32Array, Float32Array]:
        """Noise-free expected TE and HE counts (n_lines, n_pixels) of lines ``first_line`` …."""
        raster = self._raster(first_line, n_lines)
        te = np.repeat(self._open_te[None, :], n_lines, axis=0)
        he = np.repeat(self._open_he[None, :], n_lines, axis=0)
        slopes = None
        if self._open_slopes is not None:
            slopes = (np.repeat(self._open_slopes[0][None, :], n_lines, axis=0),
                      np.repeat(self._open_slopes[1][None, :], n_lines, axis=0))
        cols = np.flatnonzero(raster.touched_cols)
        if len(cols):
            mats = [k for k, name in enumerate(self._names) if name in raster.path_mm]
            r = self.response

            def sub_cols(a: Float32Array | None) -> Float32Array | None:
                return None if a is None else np.ascontiguousarray(a[cols])

            sub = replace(r, materials=tuple(r.materials[k] for k in mats),
                          mu_per_mm=np.ascontiguousarray(r.mu_per_mm[mats]),
                          weight_te=np.ascontiguousarray(r.weight_te[cols]),
                          weight_he=np.ascontiguousarray(r.weight_he[cols]), dead=r.dead[cols],
                          noisy=r.noisy[cols], slope_te=sub_cols(r.slope_te), slope_he=sub_cols(r.slope_he))
            path = raster.stacked([self._names[k] for k in mats], cols)
            te[:, cols], he[:, cols] = expected_counts(sub, path)
            if slopes is not None:
                slopes[0][:, cols], slopes[1][:, cols] = threshold_slopes(sub, path)
        if self.blur_mm > 0.0:
            te, he = self._blurred(te, self._open_te), self._blurred(he, self._open_he)
        if self.drift is None:
            return te, he
        d_te, d_he = self.drift.apply(first_line, te.astype(np.float64), he.astype(np.float64),
                                      *(slopes if slopes is not None else (None, None)))
        return d_te.astype(np.float32), d_he.astype(np.float32)

    def _blurred(self, counts: Float32Array, open_counts: Float32Array) -> Float32Array:
        """The counts with the object's image blurred across the line: each pixel's transmission (counts
        over its open-beam counts) smoothed with a Gaussian of ``blur_mm``, times its own open-beam counts
        (so a dead pixel stays dead, and the blur acts on the image, not on the pixels' gains)."""
        from scipy.ndimage import gaussian_filter1d

        live = open_counts > 0.0
        t = np.where(live, counts / np.where(live, open_counts, 1.0), 1.0)
        t = gaussian_filter1d(t, self.blur_mm / self.pitch_mm, axis=1, mode="nearest")
        out: Float32Array = (t * open_counts).astype(np.float32)
        return out

    def path_mm(self, first_line: int, n_lines: int) -> Float32Array:
        """Path lengths (n_lines, n_pixels, materials in ``response.materials`` order) of these lines (a
        groove's negative in the belt's material)."""
        return self._raster(first_line, n_lines).stacked(self._names)

    def _raster(self, first_line: int, n_lines: int) -> Raster:
        raster = self.scene.rasterise(first_line, n_lines, self.pitch_mm, self.n_pixels, self.supersample,
                                      self.fan)
        if self.wear is not None:
            raster = merged(raster, self.wear.rasterise(first_line, n_lines, self.pitch_mm, self.n_pixels,
                                                        self.supersample))
        return raster

    # --- ahead of the belt ------------------------------------------------------------------------------
    def prerender(self, n_lines: int, workers: int = 1) -> float:
        """Compute the counts of the first ``n_lines`` lines now (in ``workers`` forked processes), so that
        :meth:`read` only copies them: the lines do not depend on the robot, and a real-time plant then
        spends nothing on the physics while the belt runs. Lines past them are computed as they come, as
        without this. The counts are the same either way (module docstring, "Determinism"). Returns the
        seconds it took. Memory: 4 bytes per pixel and line (a 120-device belt, ≈ 95 000 binned lines of
        2 000 pixels: 760 MB)."""
        t0 = time.perf_counter()
        blocks = max(0, -(-int(n_lines) // self.block_lines))
        shape = (blocks * self.block_lines, self.n_pixels)
        nbytes = 2 * int(np.prod(shape)) * 2
        if blocks == 0:
            return 0.0
        import mmap

        buf = mmap.mmap(-1, nbytes)  # anonymous and shared: forked workers write straight into it
        te = np.frombuffer(buf, dtype=np.uint16, count=int(np.prod(shape))).reshape(shape)
        he = np.frombuffer(buf, dtype=np.uint16, count=int(np.prod(shape)), offset=nbytes // 2).reshape(shape)
        workers = max(1, min(int(workers), blocks))
        import os

        pids = []
        for w in range(1, workers):
            pid = os.fork()
            if pid == 0:  # pragma: no cover - a child process
                code = 0
                try:
                    self._render_blocks(range(w, blocks, workers), te, he)
                except BaseException:
                    code = 1
                os._exit(code)
            pids.append(pid)
        self._render_blocks(range(0, blocks, workers), te, he)
        failed = sum(os.waitpid(pid, 0)[1] != 0 for pid in pids)
        if failed:
            raise RuntimeError(f"prerender: {failed} of {workers} workers failed")
        self._ahead = (te, he, blocks, buf)
        self._cached, self._cached_block = None, -1
        return time.perf_counter() - t0

    @property
    def lines_ahead(self) -> int:
        """Lines :meth:`prerender` computed (0 if it was not called)."""
        return self._ahead[2] * self.block_lines if self._ahead is not None else 0

    def _render_blocks(self, blocks: range, te: UInt16Array, he: UInt16Array) -> None:
        for block in blocks:
            lam_te, lam_he = self.expected(block * self.block_lines, self.block_lines)
            b_te, b_he = sample_counts(self.response, lam_te, lam_he, np.random.default_rng([self.seed, block]))
            rows = slice(block * self.block_lines, (block + 1) * self.block_lines)
            te[rows] = b_te
            he[rows] = b_he

    def _block_counts(self, block: int) -> tuple[UInt16Array, UInt16Array]:
        ahead = self._ahead
        if ahead is not None and block < ahead[2]:
            rows = slice(block * self.block_lines, (block + 1) * self.block_lines)
            return ahead[0][rows], ahead[1][rows]
        if block != self._cached_block or self._cached is None:
            lam_te, lam_he = self.expected(block * self.block_lines, self.block_lines)
            rng = np.random.default_rng([self.seed, block])
            self._cached = sample_counts(self.response, lam_te, lam_he, rng)
            self._cached_block = block
        return self._cached


def paced_lines(stream: XrayLineStream, clock: PacingClock, speed_mm_s: float, n_lines: int) -> Iterator[Line]:
    """Lines at the line rate of a belt at ``speed_mm_s`` (> 0): for each, sleep on ``clock`` until the belt
    would have completed it, advance the stream to that moment and yield the line. The stream's own logic
    never reads the clock; this driver is the only place that does."""
    if not speed_mm_s > 0.0:
        raise ValueError(f"speed_mm_s {speed_mm_s} must be > 0 to pace lines")
    t_ns = clock.now_ns()
    stream.advance(0.0, t_ns)
    for _ in range(n_lines):
        need = stream.travel_to_next_line_mm()
        t_ns += max(round(need / speed_mm_s * 1e9), 0)
        clock.sleep_until(t_ns)
        stream.advance(need, t_ns)
        line = stream.read()
        if line is not None:
            yield line


def detector_settings(config: CellConfig) -> DetectorSettings:
    """The twin's detector for a configured cell: pixels, thresholds, count level and the optional effects.

    Encoder-triggered, a native line integrates for one pitch of travel: line period = native pitch / belt
    speed (0.1 mm at 350 mm/s: 1/3500 s). With ``exposure_counts`` on, the count level follows the
    exposure (:func:`cell.sim.xray.physics.line_exposure_mas_cm2`): tube current = power / voltage
    (W / kV = mA), that period, the source–detector distance, the native pixel's area and
    ``flux_scale``; off, it is the fixed ``open_beam_counts_te``. Dead time and charge sharing as
    configured (0: none); the pixels' drift from the flat field as configured (0: none).
    """
    det = config.detector
    line_period_s = det.native_pixel_mm / config.belt.speed_mm_s
    exposure = 0.0
    if det.exposure_counts:
        exposure = line_exposure_mas_cm2(det.tube_power_w / det.tube_voltage_kv, line_period_s,
                                         det.source_detector_mm, det.native_pixel_mm ** 2, det.flux_scale)
    return DetectorSettings(n_pixels=det.native_pixels, te_threshold_kev=det.te_threshold_kev,
                            he_threshold_kev=det.he_threshold_kev, open_beam_counts_te=det.open_beam_counts_te,
                            exposure_mas_cm2=exposure, line_period_s=line_period_s,
                            dead_time_ns=det.dead_time_ns, paralyzable=det.dead_time_model == "paralyzable",
                            pixel_pitch_mm=det.native_pixel_mm, charge_cloud_um=det.charge_cloud_um,
                            gain_drift_per_h=det.gain_drift_per_h,
                            threshold_drift_kev_per_h=det.threshold_drift_kev_per_h,
                            flat_field_age_h=det.flat_field_age_h)


def make_stream(scene: Scene, config: CellConfig, seed: int, *, binned: bool = True,
                spectrum: TubeSpectrum | None = None, detector: DetectorSettings | None = None,
                belt: BeltLayer = DEFAULT_BELT, start_encoder_count: int = 0, start_ns: int = 0,
                block_lines: int = 64, supersample: int = 1, library: Mapping[str, Material] = LIBRARY
                ) -> XrayLineStream:
    """The twin's stream for a configured cell: tube voltage, thresholds, pixel count, pitch, binning and
    encoder resolution from ``config``; one detector drawn from ``seed`` (its pixel map from
    ``default_rng([seed, 1])``; line noise from ``seed``). ``spectrum`` (spekpy, ≈ 1 s) may be passed in to
    share one between streams. The count level, dead time, charge sharing and drift:
    :func:`detector_settings` (the drift rates from ``default_rng([seed, 3])``); the rays: the configured
    fan beam (:meth:`FanBeam.from_config`); the belt's dirt and scratches at the configured densities
    (:meth:`BeltWear.draw` from ``default_rng([seed, 4])``, a loop twice the belt's length); the image's
    blur across the line, ``blur_mm``; the scene's parts made of ``library``'s materials (the twin's own by
    default; a wedge plate's certified ones: :func:`cell.sim.xray.wedge.plate_library`)."""
    det = config.detector
    settings = detector or detector_settings(config)
    spec = spectrum or tube_spectrum(det.tube_voltage_kv)
    pixels = draw_pixel_map(settings, np.random.default_rng([seed, 1]))
    response = build_response(spec, settings, pixels, tuple(library.values()), belt)
    factor = det.binning if binned else 1
    if factor > 1:
        response = bin_response(response, factor)
    return XrayLineStream(scene, response, det.native_pixel_mm * factor, config.belt.encoder_counts_per_mm,
                          seed, start_encoder_count=start_encoder_count, start_ns=start_ns,
                          block_lines=block_lines, supersample=supersample, fan=FanBeam.from_config(det),
                          drift=draw_drift(settings, np.random.default_rng([seed, 3]), factor),
                          wear=belt_wear(config, seed, belt), blur_mm=det.blur_mm)


def belt_wear(config: CellConfig, seed: int, belt: BeltLayer = DEFAULT_BELT) -> BeltWear | None:
    """The configured belt's dirt and scratches (None for a clean belt), drawn from ``default_rng([seed, 4])``
    over a loop twice the belt's length."""
    b = config.belt
    if b.dirt_per_m2 <= 0.0 and b.scratches_per_m2 <= 0.0:
        return None
    return BeltWear.draw(np.random.default_rng([seed, 4]), b.width_mm, 2.0 * b.length_mm, b.dirt_per_m2,
                         b.scratches_per_m2, belt.thickness_mm)



def scene_lines(scene: Scene, config: CellConfig, seed: int, lead_out_mm: float = 200.0, block: int = 512,
                library: Mapping[str, Material] = LIBRARY) -> Iterator[Line]:
    """Every binned line of the scene through the scanner of ``config`` (:func:`make_stream`, its parts made
    of ``library``'s materials), in order, as :class:`Line` (rendered in blocks), up to ``lead_out_mm`` of
    open belt past its end."""
    stream = make_stream(scene, config, seed, library=library)
    n = math.ceil((scene.end_mm + lead_out_mm) / stream.pitch_mm)
    period_ns = round(1e9 * stream.pitch_mm / config.belt.speed_mm_s)
    for first in range(0, n, block):
        te, he = stream.render(first, min(block, n - first))
        for k in range(len(te)):
            i = first + k
            yield Line(he=he[k], te=te[k], line_index=i, encoder_count=stream.encoder_count_of(i),
                       t_ns=(i + 1) * period_ns)
