"""Acquisition: from detector lines to the windows the models see.

Per line (HE and TE uint16 counts with line index and encoder count):

1. **Check.** A line of the wrong length or dtype, saturated (more than ``saturated_fraction`` of its
   pixels at the counter's maximum) or all zero is flagged and counted and stands in as the previous good
   line, so that later lines keep their place. A gap in the line index or in the encoder count is
   flagged and filled with that many stand-in lines; a line that goes backwards is dropped and counted.
2. **Normalise.** T = (I − D) / (F − D) per pixel with the detector's dark D and flat F (open beam),
   clipped to [``t_min``, 1.5]. Dead or noisy pixels (found at calibration) are repaired by linear
   interpolation from their nearest good neighbours.
3. **Bin.** ``binning`` × ``binning`` pixels (across × along) are averaged in transmission: exactly the
   mean of the normalised native pixels.
3a. **Track the flat field** (optional, :class:`FlatTracking`). The pixels' gain and thresholds drift
   away from the flat field between calibrations, so the open belt reads T ≠ 1 in fixed stripes. Each binned
   pixel keeps a running mean of its transmission over the rows where it sees open belt (its neighbourhood
   is within ``margin`` of the open beam after the correction so far) and every row is divided by it: the
   flat field follows the detector on the empty belt between devices, as a line scanner's automatic
   reference update does. The mean is exact over a pixel's first ``rows`` open rows and exponential with
   that time constant afterwards; a pixel under a device keeps its value.
4. **Window.** Binned rows fill a rolling buffer; a window of ``window_rows`` rows is emitted every
   ``window_rows / 2`` rows (50 % overlap), so every row lands in exactly two windows (the first half of
   the first window excepted).
5. **8 bits.** Each channel maps log-transmission linearly: ``v = 255 · (1 − ln T / ln t_8bit)``, clipped,
   so the open beam is 255 and a transmission of ``t_8bit`` (0.05 by default: 3 mean free paths) or less
   is 0 — monotone in T, and it spreads thin and dense materials evenly as attenuation does. Channel 0 is
   HE, channel 1 TE; an optional channel 2 holds the dual-energy ratio R = ln T_HE / ln T_TE (× 255,
   where the object attenuates the TE beam by at least 2 %; 0 elsewhere).

Nothing here raises on bad data; everything is counted in :class:`AcquisitionStats`.
"""

from __future__ import annotations

import enum
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import uniform_filter1d

from cell.vision_worker.material import REFERENCE_FIELDS, MaterialMap

if TYPE_CHECKING:
    from cell.config.schema import CellConfig

F32 = NDArray[np.float32]
COUNT_MAX = 65535
T_8BIT = 0.05  # the transmission the 8-bit map makes level 0 (step 5: 3 mean free paths)
ATTENUATED_LOG_TE = math.log(0.98)  # a pixel that lets less than this of the TE beam through holds something


class LineFlag(enum.Enum):
    """What was wrong with an incoming line."""

    WRONG_LENGTH = "wrong length"
    WRONG_DTYPE = "wrong dtype"
    SATURATED = "saturated"
    ALL_ZERO = "all zero"
    INDEX_GAP = "gap in line index"
    ENCODER_GAP = "gap in encoder count"
    BACKWARDS = "line index went backwards"


CALIBRATION_STEPS = ("dark", "flat", "wedge")  # `cell calibrate`, in the order a scanner takes them


@dataclass(frozen=True)
class CalibrationStep:
    """One step of ``cell calibrate`` as the calibration file records it: which (dark, flat, wedge), when
    (UTC, ISO 8601), from how many lines, for the wedge how closely the material map fits it (levels of
    the 8-bit map, RMS), and the scanner's settings it was taken at (:data:`SCANNER_FIELDS` of ``[detector]``;
    empty in a file from before they were recorded)."""

    step: str
    taken_utc: str
    lines: int
    residual_levels: float | None = None
    scanner: tuple[tuple[str, float], ...] = ()

    @classmethod
    def taken(cls, step: str, lines: int, residual_levels: float | None = None, *,
              at: datetime | None = None, scanner: tuple[tuple[str, float], ...] = ()) -> CalibrationStep:
        """The record of ``step`` taken ``at`` (an aware datetime; None: now), to the second, with the
        scanner at ``scanner`` (:func:`scanner_settings`)."""
        when = (at or datetime.now(UTC)).astimezone(UTC)
        return cls(step, when.isoformat(timespec="seconds"), lines, residual_levels, scanner)

    def age_h(self, now: datetime) -> float:
        """Hours from the step to ``now`` (an aware datetime); ValueError for a time that is not an ISO 8601
        one with its offset."""
        return (now.timestamp() - self.taken_unix_s()) / 3600.0

    def taken_unix_s(self) -> float:
        """When the step was taken, in seconds since 1970 (UTC); ValueError for a time that is not an ISO
        8601 one with its offset."""
        t = datetime.fromisoformat(self.taken_utc)
        if t.utcoffset() is None:
            raise ValueError(f"{self.taken_utc!r} has no UTC offset")
        return t.timestamp()


SCANNER_FIELDS = REFERENCE_FIELDS
"""The ``[detector]`` settings that change what a flat field and a material map are (the tube voltage, the
two thresholds): each calibration step records them, and the worker refuses a calibration taken at others."""


def scanner_settings(detector: Any) -> tuple[tuple[str, float], ...]:
    """The :data:`SCANNER_FIELDS` of a ``[detector]`` configuration, as a step records them."""
    return tuple((f, float(getattr(detector, f))) for f in SCANNER_FIELDS)


def _steps_to_json(steps: tuple[CalibrationStep, ...]) -> str:
    return json.dumps([{k: (dict(v) if k == "scanner" else v) for k, v in vars(s).items()
                        if v is not None and v != ()} for s in steps])


def _steps_of(z: Any) -> tuple[CalibrationStep, ...]:
    """The record of an open ``.npz``: none for a file written before it was kept, or one whose record
    cannot be read (the record says when, not what: the fields and the map are still good)."""
    if "steps" not in z.files:
        return ()
    try:
        return tuple(CalibrationStep(str(d["step"]), str(d["taken_utc"]), int(d["lines"]),
                                     None if d.get("residual_levels") is None else float(d["residual_levels"]),
                                     tuple((str(k), float(v)) for k, v in dict(d.get("scanner", {})).items()))
                     for d in json.loads(str(z["steps"])))
    except (ValueError, TypeError, KeyError):
        return ()


@dataclass(frozen=True)
class Calibration:
    """Dark and flat of one detector, per native pixel, the pixels that cannot be trusted, the map onto the
    reference scanner, and the record of the steps that made them (oldest first; empty for a calibration
    not made by ``cell calibrate``)."""

    detector_id: str
    dark_he: F32
    dark_te: F32
    flat_he: F32
    flat_te: F32
    bad: NDArray[np.bool_]
    material: MaterialMap | None = None  # this scanner's logarithms onto the reference scanner's (None: as they are)
    steps: tuple[CalibrationStep, ...] = ()

    @property
    def pixels(self) -> int:
        """Native pixels."""
        return len(self.dark_he)

    def last(self, step: str) -> CalibrationStep | None:
        """The latest record of ``step`` (None: never recorded)."""
        return next((s for s in reversed(self.steps) if s.step == step), None)

    def flat_taken_s(self) -> int:
        """When the flat field was taken (whole seconds since 1970, UTC): 0 where the record does not say,
        or says it in a form that cannot be read (what the vision worker tells the controller)."""
        flat = self.last("flat")
        try:
            return max(int(flat.taken_unix_s()), 0) if flat is not None else 0
        except ValueError:
            return 0

    def save(self, path: str | Path) -> None:
        """Store (``.npz``)."""
        arrays: dict[str, Any] = {"detector_id": self.detector_id, "dark_he": self.dark_he, "dark_te": self.dark_te,
                                  "flat_he": self.flat_he, "flat_te": self.flat_te, "bad": self.bad,
                                  "steps": _steps_to_json(self.steps)}
        if self.material is not None:
            arrays["material"] = self.material.to_array()
        np.savez_compressed(Path(path), **arrays)

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        """Read what :meth:`save` wrote; raises ValueError for anything else (a dark field alone included)."""
        if DarkField.holds_one(path):
            raise ValueError(f"{path} holds a dark field only: take the flat field (`cell calibrate flat`)")
        try:
            with np.load(Path(path)) as z:
                material = MaterialMap.from_array(z["material"]) if "material" in z.files else None
                return cls(str(z["detector_id"]), z["dark_he"].astype(np.float32), z["dark_te"].astype(np.float32),
                           z["flat_he"].astype(np.float32), z["flat_te"].astype(np.float32), z["bad"].astype(bool),
                           material, _steps_of(z))
        except (OSError, KeyError, ValueError, TypeError) as exc:
            raise ValueError(f"{path} is not a detector calibration: {exc}") from exc


@dataclass(frozen=True)
class DarkField:
    """A dark field on its own, per pixel: what ``cell calibrate dark`` stores until the flat field is taken
    (the same ``.npz`` then holds the whole :class:`Calibration`). A dark field taken again over a whole
    calibration of the same detector carries its material map and record along to the next flat field."""

    detector_id: str
    dark_he: F32
    dark_te: F32
    material: MaterialMap | None = None
    steps: tuple[CalibrationStep, ...] = ()

    def save(self, path: str | Path) -> None:
        """Store (``.npz``, marked as a dark field only)."""
        arrays: dict[str, Any] = {"detector_id": self.detector_id, "dark_he": self.dark_he, "dark_te": self.dark_te,
                                  "stage": "dark", "steps": _steps_to_json(self.steps)}
        if self.material is not None:
            arrays["material"] = self.material.to_array()
        np.savez_compressed(Path(path), **arrays)

    @staticmethod
    def holds_one(path: str | Path) -> bool:
        """Whether ``path`` holds a dark field alone (False for a calibration; ValueError for no ``.npz``)."""
        try:
            with np.load(Path(path)) as z:
                return "stage" in z.files and str(z["stage"]) == "dark"
        except (OSError, ValueError) as exc:
            raise ValueError(f"{path} is not a detector calibration: {exc}") from exc

    @classmethod
    def load(cls, path: str | Path) -> DarkField:
        """Read what :meth:`save` wrote; ValueError for anything else."""
        if not cls.holds_one(path):
            raise ValueError(f"{path} is not a dark field alone")
        try:
            with np.load(Path(path)) as z:
                material = MaterialMap.from_array(z["material"]) if "material" in z.files else None
                return cls(str(z["detector_id"]), z["dark_he"].astype(np.float32), z["dark_te"].astype(np.float32),
                           material, _steps_of(z))
        except (OSError, KeyError, ValueError, TypeError) as exc:
            raise ValueError(f"{path} is not a dark field: {exc}") from exc


def describe_calibration(cal: Calibration | DarkField, now: datetime) -> list[str]:
    """What a calibration file holds, a line each: the detector, the latest of each step with its age at
    ``now`` (an aware datetime), the material map."""
    out = [f"detector {cal.detector_id}: {len(cal.dark_te)} pixels"
           + (f", {int(cal.bad.sum())} bad" if isinstance(cal, Calibration) else ", a dark field only")]
    latest = {s.step: s for s in cal.steps}
    for step in CALIBRATION_STEPS:
        rec = latest.get(step)
        if rec is None:
            held = step == "dark" or (step == "flat" and isinstance(cal, Calibration)) or (
                step == "wedge" and cal.material is not None)
            out.append(f"{step}: " + ("held, when not recorded" if held else "not taken"))
            continue
        fit = f", map fitted to {rec.residual_levels:.2f} levels RMS" if rec.residual_levels is not None else ""
        try:
            age = f"{rec.age_h(now):.1f} h ago"
        except ValueError:
            age = "age unknown"
        at = f", scanner at {_settings_text(rec.scanner)}" if rec.scanner else ""
        out.append(f"{step}: {rec.taken_utc} ({age}), {rec.lines} lines{fit}{at}")
    if cal.material is None:
        out.append("no material map: the scanner's attenuations are read as the reference scanner's")
    return out


def _settings_text(settings: tuple[tuple[str, float], ...]) -> str:
    return ", ".join(f"{k} {v:g}" for k, v in settings)


def calibration_mismatches(cal: Calibration, detector: Any) -> list[str]:
    """Each step of ``cal`` that a scanner configured as ``detector`` cannot use, a line each: the latest
    flat field, and the latest wedge where the file holds its map, recorded at :data:`SCANNER_FIELDS` other
    than the configured ones (a step that recorded none is not judged: the file predates the record)."""
    now = dict(scanner_settings(detector))
    out = []
    for step in ("flat", "wedge"):
        rec = cal.last(step)
        if rec is None or not rec.scanner or (step == "wedge" and cal.material is None):
            continue
        moved = [(k, v, now[k]) for k, v in rec.scanner if k in now and abs(v - now[k]) > 1e-6]
        if moved:
            out.append(f"its {step} was taken at " + ", ".join(f"{k} {v:g}" for k, v, _ in moved)
                       + ", [detector] says " + ", ".join(f"{k} {w:g}" for k, _, w in moved))
    return out


def calibrate(detector_id: str, dark_he: NDArray[np.uint16], dark_te: NDArray[np.uint16],
              flat_he: NDArray[np.uint16], flat_te: NDArray[np.uint16], *, dead_fraction: float = 0.2,
              noisy_factor: float = 4.0) -> Calibration:
    """Dark and flat from stacks of lines (lines × pixels) taken with the source off and on an empty belt.

    A pixel is bad when its flat-minus-dark signal is below ``dead_fraction`` of the median, or its
    line-to-line scatter in the flat exceeds ``noisy_factor`` times what Poisson counting explains.
    """
    d_he, d_te = dark_he.astype(np.float32).mean(0), dark_te.astype(np.float32).mean(0)
    f_he, f_te = flat_he.astype(np.float32).mean(0), flat_te.astype(np.float32).mean(0)
    signal = f_te - d_te
    median = float(np.median(signal))
    bad = signal < dead_fraction * median
    if flat_te.shape[0] >= 4:
        scatter = flat_te.astype(np.float32).std(0)
        poisson = np.sqrt(np.maximum(f_te, 1.0))
        bad |= scatter > noisy_factor * poisson
    return Calibration(detector_id, d_he, d_te, f_he, f_te, bad)


@dataclass
class AcquisitionStats:
    """Counts of what came in and what was wrong with it."""

    lines: int = 0
    good: int = 0
    flagged: dict[str, int] = field(default_factory=dict)
    filled: int = 0
    gap_lines: int = 0  # lines missing from the stream (gaps in the line index or encoder count), filled
    dropped: int = 0
    windows: int = 0
    flat_drift_rms: float = 0.0  # RMS of the tracked flat-field correction − 1 (0: none, or tracking off)
    windows_s: float = 0.0  # seconds (perf_counter) spent mapping rows to 8 bits and cutting windows

    def flag(self, f: LineFlag, n: int = 1) -> None:
        """Count ``n`` lines with flag ``f``."""
        self.flagged[f.value] = self.flagged.get(f.value, 0) + n


@dataclass(frozen=True)
class Window:
    """One analysis window: binned transmissions, the 8-bit image, and where it lies on the belt."""

    index: int
    first_row: int  # index of its first binned row since the start
    t_he: F32  # rows × binned pixels
    t_te: F32
    image: NDArray[np.uint8]  # rows × pixels × channels
    encoder_counts: NDArray[np.int64]  # per row: the encoder count of the row's first native line
    t_ns: NDArray[np.int64]
    filled_rows: NDArray[np.bool_]  # rows made of stand-in lines only


def _log_t(t: F32) -> F32:
    """ln T, with T clipped to [1e-6, 1] (OpenCV's vectorised logarithm: within 5e-7 of numpy's, five times
    as fast on an AVX2 CPU)."""
    if t.ndim != 2 or not t.size:
        return np.log(np.minimum(np.maximum(t, np.float32(1e-6)), np.float32(1.0)))
    out = np.asarray(cv2.max(t, 1e-6), np.float32)  # OpenCV's clip: a third of numpy's two ufuncs' time
    cv2.min(out, 1.0, dst=out)
    return np.asarray(cv2.log(out, dst=out), np.float32)


def _8bit_of_log(log_t: F32, t_min: float) -> NDArray[np.uint8]:
    """ln T (from :func:`_log_t`) to 0..255: 255 · (1 − ln T / ln t_min), rounded to the nearest level."""
    floor = _log_t(np.full((1, 1), t_min, dtype=np.float32))[0, 0]  # ln t_min exactly as a clipped T's
    a: F32 = np.maximum(log_t, floor)  # 0 (open) to ln t_min: 255 to 0 in one pass
    return _to_u8(a, 255.0 / -math.log(t_min), 255.0)


def _to_u8(a: F32, scale: float = 1.0, offset: float = 0.0) -> NDArray[np.uint8]:
    """``scale · a + offset`` (≥ 0) rounded to the nearest integer and clipped to 255 as uint8, in one pass."""
    two_d = a.reshape(a.shape[0], -1) if a.ndim != 2 else a
    return np.asarray(cv2.convertScaleAbs(two_d, alpha=scale, beta=offset), np.uint8).reshape(a.shape)


def _ratio_of_logs(log_he: F32, log_te: F32) -> NDArray[np.uint8]:
    """ln T_HE / ln T_TE × 255 where ln T_TE < ln 0.98, else 0; clipped to 0..255."""
    if log_te.ndim != 2:
        return _ratio_of_logs(log_he.reshape(1, -1), log_te.reshape(1, -1)).reshape(log_te.shape)
    c = float(np.float32(ATTENUATED_LOG_TE))
    r = np.asarray(cv2.divide(log_he, cv2.min(log_te, c)), np.float32)  # finite; zeroed where the TE beam is open
    out = _to_u8(r, 255.0)
    np.multiply(out, (log_te < np.float32(c)).view(np.uint8), out=out)  # kept where attenuated by 2 % or more
    return out


def to_8bit(t: F32, t_min: float) -> NDArray[np.uint8]:
    """Log-transmission to 0..255 (see the module docstring); monotone non-decreasing in T."""
    return _8bit_of_log(_log_t(t), t_min)


def ratio_channel(t_he: F32, t_te: F32) -> NDArray[np.uint8]:
    """R = ln T_HE / ln T_TE scaled to 0..255 where the TE beam is attenuated by 2 % or more."""
    return _ratio_of_logs(_log_t(t_he), _log_t(t_te))


def channels(t_he: F32, t_te: F32, t_8bit: float, *, with_ratio: bool,
             material: MaterialMap | None = None) -> list[NDArray[np.uint8]]:
    """``[to_8bit(t_he), to_8bit(t_te)]`` and, if ``with_ratio``, ``ratio_channel(t_he, t_te)``, each
    logarithm taken once (the window's rows are mapped here as they arrive) and, with a ``material`` map,
    carried onto the reference scanner's first (:mod:`.material`). Many rows are mapped in blocks of about
    :data:`MAP_BLOCK_PIXELS`, whose temporaries stay in the CPU's cache: three times as fast as one pass
    over 64 rows of 2000 pixels."""
    rows = t_he.shape[0] if t_he.ndim == 2 else 0
    step = max(1, MAP_BLOCK_PIXELS // max(1, t_he.shape[-1]))
    if rows > step:
        planes = [np.empty(t_he.shape, np.uint8) for _ in range(3 if with_ratio else 2)]
        for i in range(0, rows, step):
            for plane, part in zip(planes, channels(t_he[i:i + step], t_te[i:i + step], t_8bit, with_ratio=with_ratio,
                                                    material=material), strict=True):
                plane[i:i + step] = part
        return planes
    lhe, lte = _log_t(t_he), _log_t(t_te)
    if material is not None:
        lhe, lte = material.apply(lhe, lte)
    out = [_8bit_of_log(lhe, t_8bit), _8bit_of_log(lte, t_8bit)]
    if with_ratio:
        out.append(_ratio_of_logs(lhe, lte))
    return out


MAP_BLOCK_PIXELS = 65536
"""Pixels :func:`channels` maps at once (256 kB of float32 a temporary: they stay in the cache)."""

MAX_BLOCK_LINES = 1024
"""The most lines :meth:`Acquisition.push_lines` works on at once (its memory: 16 kB a line of 2000 pixels)."""


@dataclass(frozen=True)
class FlatTracking:
    """Settings of the flat-field tracking (step 3a of the module docstring).

    ``rows``: the time constant of the running mean, in binned rows (0: no tracking); ``margin``: how far
    below the open beam (relative) a pixel's neighbourhood may read and still count as open belt;
    ``neighbourhood_px`` and ``reach_px``: the neighbourhood is the mean over ``neighbourhood_px`` binned
    pixels (a single pixel's gain error averages out there, an object's attenuation does not), and a pixel
    counts as open only if every neighbourhood within ``reach_px`` of it does (an object's edge does not
    leak into the flat)."""

    rows: int = 2048
    margin: float = 0.06
    neighbourhood_px: int = 15
    reach_px: int = 4

    def __post_init__(self) -> None:
        if self.rows < 0 or not 0.0 < self.margin < 1.0 or self.neighbourhood_px < 1 or self.reach_px < 0:
            raise ValueError(f"flat tracking: rows {self.rows} ≥ 0, 0 < margin {self.margin} < 1, "
                             f"neighbourhood {self.neighbourhood_px} ≥ 1 and reach {self.reach_px} ≥ 0 px")


def any_within(padded: NDArray[np.bool_], size: int, n: int) -> NDArray[np.bool_]:
    """Whether any of ``padded[..., i:i + size]`` is set, for i in 0..n−1 (the last axis is n + size − 1): a
    sliding OR of windows that double (log₂ size array operations; scipy's minimum filter cost 4× as much a
    row here)."""
    cover, a = 1, padded
    while 2 * cover <= size:
        a = a[..., :-cover] | a[..., cover:]
        cover *= 2
    out: NDArray[np.bool_] = a[..., :n] | a[..., size - cover:size - cover + n]
    return out


class FlatTracker:
    """The running flat-field correction of one detector's binned pixels (:class:`FlatTracking`).

    :meth:`correct` divides a binned row (transmissions against the calibration's flat) by the correction
    and then updates the correction from the pixels that saw open belt; it promises a row of the same shape,
    finite where the input is, and the identity while no pixel has seen open belt."""

    def __init__(self, pixels: int, settings: FlatTracking) -> None:
        self.settings = settings
        self.gain_he = np.ones(pixels, dtype=np.float32)
        self.gain_te = np.ones(pixels, dtype=np.float32)
        self._seen = np.zeros(pixels, dtype=np.float32)  # open rows so far, capped at ``rows``
        self._rows = np.float32(settings.rows)

    def correct(self, t_he: F32, t_te: F32, *, learn: bool = True) -> tuple[F32, F32]:
        """``t_he`` and ``t_te`` (one raw binned row each) divided by the correction; then, if ``learn``,
        the correction updated from this row's open pixels."""
        c_he, c_te = self.correct_rows(t_he[None], t_te[None], np.array([learn]))
        return c_he[0], c_te[0]

    def correct_rows(self, t_he: F32, t_te: F32, learn: NDArray[np.bool_]) -> tuple[F32, F32]:
        """Rows (R, pixels) of raw binned transmissions, in order, divided by the correction as it stood
        before the first of them; then the correction updated from each row with ``learn`` set, one after
        another, from its open pixels. For one row this is :meth:`correct`; for a block of rows each is
        divided by a correction at most R − 1 rows old (the correction's time constant is ``rows``)."""
        s = self.settings
        c_he = t_he / self.gain_he
        c_te = t_te / self.gain_te
        if not learn.any():
            return c_he, c_te
        local = uniform_filter1d(c_te, s.neighbourhood_px, axis=-1, mode="nearest")
        if s.reach_px:  # open only where no neighbourhood within reach is closed (the minimum's test, on bools)
            r, n = s.reach_px, local.shape[-1]
            p = np.empty((local.shape[0], n + 2 * r), dtype=np.bool_)  # the edges repeated ("nearest")
            np.less_equal(local, np.float32(1.0 - s.margin), out=p[:, r:r + n])
            p[:, :r], p[:, r + n:] = p[:, r:r + 1], p[:, r + n - 1:r + n]
            is_open = ~any_within(p, 2 * r + 1, n)
        else:
            is_open = local > np.float32(1.0 - s.margin)
        # every pixel at once (no masked indexing: it costs more than the arithmetic): an open pixel's count
        # grows to ``rows`` and its mean moves by 1/count of its open rows' deviations (for one row exactly
        # the running mean's step; over a block the running mean of its rows, and the exponential mean's
        # step to first order once the count is capped), a closed one's weight is 0
        learning = is_open & learn[:, None]
        seen = self._seen
        np.add(seen, np.add.reduce(learning, axis=0, dtype=np.float32), out=seen)
        np.minimum(seen, self._rows, out=seen)
        w = np.float32(1.0) / np.maximum(seen, np.float32(1.0))
        self.gain_he += w * np.add.reduce((t_he - self.gain_he) * learning, axis=0)
        self.gain_te += w * np.add.reduce((t_te - self.gain_te) * learning, axis=0)
        return c_he, c_te

    @property
    def rows_per_block(self) -> int:
        """How many rows :meth:`correct_rows` may take at once and stay close to :meth:`correct` row by row:
        a row moves a pixel's mean by 1/count of its deviation, so a block of count/64 rows leaves each row
        divided by a mean at most 1/64 of a deviation stale. One row while the means are young (their first
        64 rows: the identity and then the exact mean of a few rows), 32 once they hold 2048."""
        return max(1, int(np.add.reduce(self._seen)) // (64 * len(self._seen)))

    @property
    def drift_rms(self) -> float:
        """RMS of the TE correction − 1: how far the detector has left its flat field."""
        return float(np.sqrt(np.mean((self.gain_te - 1.0) ** 2)))


class Acquisition:
    """The line-by-line pipeline of the module docstring."""

    def __init__(self, calibration: Calibration, *, binning: int = 4, window_rows: int = 876, t_min: float = 0.002,
                 t_8bit: float = T_8BIT, counts_per_line: int = 1, with_ratio: bool = False,
                 saturated_fraction: float = 0.05, tracking: FlatTracking | None = None,
                 stride_rows: int | None = None) -> None:
        """``stride_rows``: rows from one window to the next (default half a window: the 50 % overlap of
        step 4; ``window_rows`` for windows that do not overlap: the bands of :mod:`.cutting`)."""
        if calibration.pixels % binning:
            raise ValueError(f"{calibration.pixels} pixels do not bin by {binning}")
        if stride_rows is None and window_rows % 2:
            raise ValueError("a window needs an even number of rows for a 50 % overlap")
        stride = window_rows // 2 if stride_rows is None else stride_rows
        if not 1 <= stride <= window_rows:
            raise ValueError(f"a stride of {stride} rows does not fit windows of {window_rows}")
        self.cal = calibration
        self.binning = binning
        self.window_rows = window_rows
        self.stride = stride
        self.t_min = t_min
        self.t_8bit = t_8bit
        self.counts_per_line = counts_per_line
        self.with_ratio = with_ratio
        self.saturated_fraction = saturated_fraction
        self.stats = AcquisitionStats()
        n = calibration.pixels
        self.out_pixels = n // binning
        self.tracker = (FlatTracker(self.out_pixels, tracking)
                        if tracking is not None and tracking.rows > 0 else None)
        self._den_he = np.maximum(calibration.flat_he - calibration.dark_he, 1e-3)
        self._den_te = np.maximum(calibration.flat_te - calibration.dark_te, 1e-3)
        good = np.flatnonzero(~calibration.bad)
        self._bad_idx = np.flatnonzero(calibration.bad)
        self._good_idx = good
        self._last_he = np.ones(n, dtype=np.float32)
        self._last_te = np.ones(n, dtype=np.float32)
        self._acc_he = np.zeros(self.out_pixels, dtype=np.float32)
        self._acc_te = np.zeros(self.out_pixels, dtype=np.float32)
        self._acc_n = 0
        self._acc_filled = True
        self._acc_count = 0
        self._acc_t = 0
        cap = window_rows
        self._buf_he = np.zeros((cap, self.out_pixels), dtype=np.float32)
        self._buf_te = np.zeros((cap, self.out_pixels), dtype=np.float32)
        self._buf_count = np.zeros(cap, dtype=np.int64)
        self._buf_t = np.zeros(cap, dtype=np.int64)
        self._buf_filled = np.zeros(cap, dtype=bool)
        self._img = np.zeros((cap, self.out_pixels, 3 if with_ratio else 2), dtype=np.uint8)
        self._mapped = 0  # rows whose 8-bit channels are in ``_img`` (each row is mapped once, not per window)
        self._windowed_to = 0  # rows when the last window was cut
        self._lo = np.float32(t_min)
        self._hi = np.float32(1.5)
        self.rows = 0
        self._last_index: int | None = None
        self._last_count: int | None = None
        self._windows = 0

    # --- per line --------------------------------------------------------------------------------
    def push(self, he: object, te: object, line_index: int, encoder_count: int, t_ns: int) -> list[Window]:
        """Take one detector line; returns the windows it completed (usually none)."""
        return self.push_lines([(he, te, line_index, encoder_count, t_ns)])

    def push_lines(self, lines: Sequence[tuple[object, object, int, int, int]]) -> list[Window]:
        """Take detector lines (HE, TE, line index, encoder count, time), in order; returns the windows they
        completed. The same as pushing them one by one (:meth:`push`), except that the flat-field tracking
        divides a block of rows by its correction as it stood at the block's start: blocks of at most
        :attr:`FlatTracker.rows_per_block` rows (one while the correction is young, 32 once it is not), so
        that no row is divided by a mean more than 1/64 of a row's deviation stale. A worker that keeps
        up takes a few lines a call; one that fell behind takes many, each for a fraction of the cost."""
        st = self.stats
        good_he: list[NDArray[np.uint16]] = []
        good_te: list[NDArray[np.uint16]] = []
        source: list[int] = []  # per native line to add: its good line g ≥ 1, or −g: a stand-in for good line g
        counts: list[int] = []  # (0: the last good line before the block)
        times: list[int] = []
        out: list[Window] = []

        def flush() -> None:  # the lines gathered so far, as one block
            if source:
                out.extend(self._add_block(good_he, good_te, source, counts, times))
            for gathered in (good_he, good_te, source, counts, times):
                gathered.clear()

        for he, te, line_index, encoder_count, t_ns in lines:
            st.lines += 1
            if self._last_index is not None:
                step = line_index - self._last_index
                if step <= 0:
                    st.dropped += 1
                    st.flag(LineFlag.BACKWARDS)
                    continue
                gap = step - 1
                if self._last_count is not None and self.counts_per_line > 0:
                    count_gap = (encoder_count - self._last_count) // self.counts_per_line - 1
                    if count_gap > gap:
                        st.flag(LineFlag.ENCODER_GAP)
                        gap = count_gap
                if step > 1:
                    st.flag(LineFlag.INDEX_GAP)
                st.gap_lines += gap
                for k in range(gap):
                    source.append(-len(good_he))  # stand-in for the last good line (−0: the one before)
                    counts.append((self._last_count or 0) + (k + 1) * self.counts_per_line)
                    times.append(t_ns)
                    st.filled += 1
                    if len(source) >= MAX_BLOCK_LINES:  # a long gap (a jump of the encoder) in bounded blocks
                        flush()
            self._last_index = line_index
            self._last_count = encoder_count
            flag = self._check(he, te)
            counts.append(encoder_count)
            times.append(t_ns)
            if flag is not None:
                st.flag(flag)
                st.filled += 1
                source.append(-len(good_he))
                continue
            assert isinstance(he, np.ndarray) and isinstance(te, np.ndarray)
            good_he.append(he)
            good_te.append(te)
            source.append(len(good_he))
            st.good += 1
            if len(source) >= MAX_BLOCK_LINES:
                flush()
        flush()
        return out

    def _add_block(self, good_he: list[NDArray[np.uint16]], good_te: list[NDArray[np.uint16]], source: list[int],
                   counts: list[int], times: list[int]) -> list[Window]:
        """One block of :meth:`push_lines`: its good lines normalised at once, every line (good or stand-in,
        ``source``) binned into rows."""
        # every line's transmissions: row 0 the last good line before this block, row g its good line g
        t_he = np.empty((len(good_he) + 1, self.cal.pixels), dtype=np.float32)
        t_te = np.empty_like(t_he)
        t_he[0], t_te[0] = self._last_he, self._last_te
        if good_he:
            self._normalise(np.stack(good_he), np.stack(good_te), t_he[1:], t_te[1:])
            self._last_he, self._last_te = t_he[-1].copy(), t_te[-1].copy()
        src = np.array(source)
        filled = src <= 0
        pick = np.where(filled, -src, src)
        return self._add_lines(t_he[pick], t_te[pick], counts, times, filled)

    def _check(self, he: object, te: object) -> LineFlag | None:
        n = self.cal.pixels
        for a in (he, te):
            if not isinstance(a, np.ndarray) or a.dtype != np.uint16:
                return LineFlag.WRONG_DTYPE
            if a.shape != (n,):
                return LineFlag.WRONG_LENGTH
        assert isinstance(te, np.ndarray)
        top = te.max()  # one pass: counting the saturated pixels only when there are any
        if top == 0:
            return LineFlag.ALL_ZERO
        if top == COUNT_MAX and np.count_nonzero(te == COUNT_MAX) > self.saturated_fraction * n:
            return LineFlag.SATURATED
        return None

    def normalise(self, he: NDArray[np.uint16], te: NDArray[np.uint16]) -> tuple[F32, F32]:
        """Lines (L, pixels) of counts → transmissions T_HE, T_TE as step 2 of the module docstring makes them
        (dark, flat, bad pixels repaired, clipped): for a calibration that reads a scan whole."""
        return self._normalise(np.asarray(he), np.asarray(te))

    def _normalise(self, he: NDArray[np.uint16], te: NDArray[np.uint16], t_he: F32 | None = None,
                   t_te: F32 | None = None) -> tuple[F32, F32]:
        """Lines (L, pixels) of counts, or one line, → transmissions (into ``t_he`` and ``t_te`` if given);
        many lines in blocks of about :data:`MAP_BLOCK_PIXELS` (cache-sized, as :func:`channels`)."""
        c = self.cal
        if t_he is None or t_te is None:
            t_he, t_te = np.empty(he.shape, np.float32), np.empty(te.shape, np.float32)
        step = max(1, MAP_BLOCK_PIXELS // he.shape[-1])
        if he.ndim == 2 and he.shape[0] > step:
            for i in range(0, he.shape[0], step):
                self._normalise(he[i:i + step], te[i:i + step], t_he[i:i + step], t_te[i:i + step])
            return t_he, t_te
        np.subtract(he, c.dark_he, out=t_he, dtype=np.float32)
        np.subtract(te, c.dark_te, out=t_te, dtype=np.float32)
        np.divide(t_he, self._den_he, out=t_he)
        np.divide(t_te, self._den_te, out=t_te)
        if len(self._bad_idx):
            for t in (*t_he.reshape(-1, he.shape[-1]), *t_te.reshape(-1, te.shape[-1])):
                t[self._bad_idx] = np.interp(self._bad_idx, self._good_idx, t[self._good_idx])
        for t in (t_he, t_te):  # the clip to [t_min, 1.5], as two ufuncs (np.clip's wrapper costs more)
            np.maximum(t, self._lo, out=t)
            np.minimum(t, self._hi, out=t)
        return t_he, t_te

    def _add_lines(self, t_he: F32, t_te: F32, counts: list[int], times: list[int], filled: NDArray[np.bool_]
                   ) -> list[Window]:
        """Native lines (L, pixels) of transmissions, in order, into binned rows; the windows completed."""
        b = self.binning
        if b == 1:  # a line is a row: no accumulation (the same values)
            return self._add_rows(t_he, t_te, np.array(counts, np.int64), np.array(times, np.int64), filled)
        rows_he: list[F32] = []
        rows_te: list[F32] = []
        r_counts: list[int] = []
        r_times: list[int] = []
        r_filled: list[bool] = []
        for k in range(len(t_he)):
            if self._acc_n == 0:
                self._acc_count, self._acc_t, self._acc_filled = counts[k], times[k], True
            self._acc_he += t_he[k].reshape(-1, b).mean(axis=1)
            self._acc_te += t_te[k].reshape(-1, b).mean(axis=1)
            self._acc_filled &= bool(filled[k])
            self._acc_n += 1
            if self._acc_n < b:
                continue
            rows_he.append(self._acc_he / np.float32(b))
            rows_te.append(self._acc_te / np.float32(b))
            r_counts.append(self._acc_count)
            r_times.append(self._acc_t)
            r_filled.append(self._acc_filled)
            self._acc_he[:] = 0.0
            self._acc_te[:] = 0.0
            self._acc_n = 0
        if not rows_he:
            return []
        return self._add_rows(np.stack(rows_he), np.stack(rows_te), np.array(r_counts, np.int64),
                              np.array(r_times, np.int64), np.array(r_filled))

    def _add_rows(self, t_he: F32, t_te: F32, counts: NDArray[np.int64], times: NDArray[np.int64],
                  filled: NDArray[np.bool_]) -> list[Window]:
        """Binned rows (R, pixels) into the ring, tracked, in pieces that end where a window is complete."""
        out: list[Window] = []
        i, n = 0, len(t_he)
        while i < n:
            due = self.window_rows if self.rows < self.window_rows else \
                self.rows + self.stride - (self.rows - self.window_rows) % self.stride  # rows at the next window
            k = min(n - i, due - self.rows)
            if self.tracker is not None:
                k = min(k, self.tracker.rows_per_block)
            at = np.arange(self.rows, self.rows + k) % self.window_rows
            part_he, part_te = t_he[i:i + k], t_te[i:i + k]
            if self.tracker is not None:  # a row of stand-in lines only is corrected but teaches nothing
                part_he, part_te = self.tracker.correct_rows(part_he, part_te, ~filled[i:i + k])
            self._buf_he[at] = part_he
            self._buf_te[at] = part_te
            self._buf_count[at] = counts[i:i + k]
            self._buf_t[at] = times[i:i + k]
            self._buf_filled[at] = filled[i:i + k]
            self.rows += k
            i += k
            if self.rows == due:
                out.append(self._window())
        return out

    def tail(self) -> Window | None:
        """The rows after the last window (fewer than a stride; all of them before the first window) as one
        shorter window, for the end of a stream; None when every row is in a window."""
        first = self._windowed_to if self._windows else 0
        if self.rows <= first:
            return None
        return self._window(first)

    def _window(self, first: int | None = None) -> Window:
        t0 = time.perf_counter()
        first = self.rows - self.window_rows if first is None else first
        self._windowed_to = self.rows
        order = (np.arange(self.rows - first) + first) % self.window_rows
        t_he, t_te = self._buf_he[order], self._buf_te[order]
        new = np.arange(max(self._mapped, first), self.rows) % self.window_rows  # rows no window mapped yet
        planes = channels(self._buf_he[new], self._buf_te[new], self.t_8bit, with_ratio=self.with_ratio,
                          material=self.cal.material)
        self._img[new] = cv2.merge(planes)  # interleaved at once: a third of three strided stores' time
        self._mapped = self.rows
        image = self._img[order]
        w = Window(self._windows, first, t_he, t_te, image, self._buf_count[order].copy(), self._buf_t[order].copy(),
                   self._buf_filled[order].copy())
        self._windows += 1
        self.stats.windows += 1
        if self.tracker is not None:
            self.stats.flat_drift_rms = self.tracker.drift_rms
        self.stats.windows_s += time.perf_counter() - t0
        return w


def window_rows(cfg: CellConfig) -> int:
    """Rows of an analysis window (even, so that it overlaps by exactly half)."""
    rows = round(cfg.detector.window_length_mm / cfg.detector.binned_pixel_mm)
    return rows + rows % 2


def acquisition_for(cfg: CellConfig, calibration: Calibration, *, binning: int,
                    band_rows: int | None = None) -> Acquisition:
    """The cell's acquisition of one detector: ``binning`` native pixels to one (1 for lines the twin bins
    itself), the configured window overlapping by half (or, with ``band_rows``, bands of that many rows that
    do not overlap: the cutter's, :mod:`cell.vision_worker.cutting`), the ratio channel, the encoder counts
    per native line and the configured flat-field tracking (``[vision] flat_tracking_rows``,
    ``flat_tracking_margin``)."""
    pitch = cfg.detector.binned_pixel_mm
    v = cfg.vision
    return Acquisition(calibration, binning=binning, window_rows=band_rows or window_rows(cfg), stride_rows=band_rows,
                       with_ratio=True,
                       counts_per_line=round(pitch / binning * cfg.belt.encoder_counts_per_mm),
                       tracking=FlatTracking(rows=v.flat_tracking_rows, margin=v.flat_tracking_margin))
