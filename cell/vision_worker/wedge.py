"""Reading a scan of the calibration step wedge (:mod:`cell.io.links.wedge`): the ln T_HE and ln T_TE of
each of its steps, as this scanner measures them — what ``cell calibrate wedge`` fits the material map on
(:mod:`.material`, decision 0038).

1. **Find the plate.** The pixels that attenuate the TE beam by 2 % or more (after a 5 × 5 mean, so that
   photon noise does not speckle the open belt) make components; the largest one's outer contour, holes
   filled (the open-belt step is a hole in the plate), gives the plate's smallest enclosing rectangle: its
   centre, its length axis and its size. A plate whose size differs from the layout's by more than
   :data:`SIZE_TOLERANCE` is not the wedge (:class:`WedgeError` says what was found).
2. **Orient it.** The rectangle fixes the plate up to a turn by half a circle (which end leads). Of the
   two, the one read is that under which the steps obey the wedge's physics best: a step with more of one
   material and as much of the others attenuates more, in both channels (every such pair of steps is
   counted). More than :data:`MAX_DISORDER` of the pairs out of order in the better one is not a wedge scan.
3. **Read each step**: ln of the mean transmission (trimmed by :data:`TRIM_SHARE` at either end) over the
   middle of its strip along the belt (:data:`SAMPLE_SHARE` of its length, away from its neighbours) and
   all of it across but :data:`EDGE_MARGIN_MM` inside the frame at either end (where a fan beam's oblique
   rays pass through the frame's wall). Under a fan beam, only where the rays are near vertical (their
   secant at most :data:`FAN_MAX_SECANT`, a band about the beam's centre), each column's ln T divided by
   its secant: ln T is not quite proportional to the path where the beam hardens, so the oblique rays at
   the belt's edges would read the steps as a vertical ray does not.

A plate about as wide as it is long (a belt of about 1060 mm) has two ways to be laid; both are read and
the one that obeys the physics kept, as for which end leads.

Pure numpy and OpenCV; nothing here knows the twin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from cell.io.links.scanner import FanBeam
from cell.io.links.wedge import WEDGE_LAYOUT, WEDGE_STEPS, WedgeLayout
from cell.vision_worker.acquisition import ATTENUATED_LOG_TE, T_8BIT, Acquisition, Calibration
from cell.vision_worker.material import MaterialMap

F32 = NDArray[np.float32]

SIZE_TOLERANCE = 0.08  # the plate found may be this much longer or wider than the layout's (relative)
SAMPLE_SHARE = 0.5  # the share of a strip's length read, about its centre
EDGE_MARGIN_MM = 50.0  # across, the strip is read up to this far from the frame
TRIM_SHARE = 0.1  # the share of a strip's samples left out at either end before the mean
MAX_DISORDER = 0.05  # the share of ordered step pairs that may read out of order
FAN_MAX_SECANT = 1.01  # under a fan beam, a strip is read only where the rays are this near vertical
FAN_MIN_BAND_MM = 100.0  # ... and at least this much of it across, or the plate lies too far off the beam


class WedgeError(ValueError):
    """The lines do not hold a readable scan of the wedge (the message says what they hold)."""


@dataclass(frozen=True)
class WedgeReading:
    """The steps' logarithms in :data:`WEDGE_STEPS` order, and where and how the plate lay."""

    log_he: tuple[float, ...]
    log_te: tuple[float, ...]
    centre_mm: tuple[float, float]  # (s from the scan's first row, y from pixel 0)
    angle_rad: float  # the direction from its first step to its last, from +s towards +y, in (−π, π]
    size_mm: tuple[float, float]  # (length, width) as found
    disorder: float  # the share of ordered step pairs that read out of order

    def arrays(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """ln T_HE and ln T_TE per step as float64 arrays."""
        return np.asarray(self.log_he, np.float64), np.asarray(self.log_te, np.float64)


def _ordered_pairs() -> NDArray[np.intp]:
    """(thinner, thicker) step pairs that differ in one material's thickness only, by one step."""
    index = {tuple(mm for _, mm in s): k for k, s in enumerate(WEDGE_STEPS)}
    levels = [sorted({s[m][1] for s in WEDGE_STEPS}) for m in range(len(WEDGE_STEPS[0]))]
    pairs = []
    for key, k in index.items():
        for m, lv in enumerate(levels):
            i = lv.index(key[m])
            if i + 1 < len(lv):
                pairs.append((k, index[(*key[:m], lv[i + 1], *key[m + 1:])]))
    return np.asarray(pairs, np.intp)


_PAIRS = _ordered_pairs()


def disorder(log_he: NDArray[np.floating], log_te: NDArray[np.floating]) -> float:
    """The share of the wedge's ordered step pairs (one material thicker, the rest equal) whose thicker
    step does not attenuate more in both channels; 0 for a scan that obeys the physics everywhere."""
    a, b = _PAIRS[:, 0], _PAIRS[:, 1]
    bad = (np.asarray(log_te)[b] >= np.asarray(log_te)[a]) | (np.asarray(log_he)[b] >= np.asarray(log_he)[a])
    return float(bad.mean())


def _plate(log_te: F32, pitch_mm: float, layout: WedgeLayout, fan: FanBeam | None
           ) -> list[tuple[tuple[float, float], float, tuple[float, float]]]:
    """Centre (row, column in pixels), length-axis angle (from +rows towards +columns) and size (length,
    width in mm) of the largest attenuating object, for each way its sides can be the plate's length and
    width (one, or two for a plate about as wide as long); WedgeError when it is not the plate's size."""
    smooth = cv2.blur(np.ascontiguousarray(log_te, np.float32), (5, 5))
    mask = (smooth < np.float32(ATTENUATED_LOG_TE)).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        raise WedgeError("the lines hold nothing that attenuates: no wedge passed the scanner")
    big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    contours, _ = cv2.findContours((labels == big).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    (cx, cy), (w, h), angle_deg = cv2.minAreaRect(max(contours, key=len))  # x: columns, y: rows
    theta = math.radians(angle_deg)
    ax_w = (math.cos(theta), math.sin(theta))  # the side of length w, in (column, row)
    tallest = max(sum(mm for _, mm in step) for step in WEDGE_STEPS)
    grown = 1.0 if fan is None else fan.magnification(tallest)  # a fan beam images the top wider
    widest = (1 + SIZE_TOLERANCE) * grown * layout.width_mm
    found = []
    for length, width, axis in ((w, h, ax_w), (h, w, (-ax_w[1], ax_w[0]))):
        length_mm, width_mm = length * pitch_mm, width * pitch_mm
        if (abs(length_mm / layout.length_mm - 1) <= SIZE_TOLERANCE
                and (1 - SIZE_TOLERANCE) * layout.width_mm <= width_mm <= widest):
            found.append(((cy, cx), math.atan2(axis[0], axis[1]), (length_mm, width_mm)))
    if not found:
        raise WedgeError(f"the largest object on the belt is {max(w, h) * pitch_mm:.0f} × {min(w, h) * pitch_mm:.0f} "
                         f"mm; the wedge is {layout.length_mm:.0f} × {layout.width_mm:.0f} mm (lay it flat, "
                         f"lengthwise along the belt, on its own)")
    return found


def _log_mean_t(log_t: F32) -> float:
    """ln of the mean transmission of samples, the highest and lowest :data:`TRIM_SHARE` left out: unbiased
    where few photons arrive (a median of Poisson counts is not), and deaf to a speck of dirt."""
    t = np.sort(np.exp(log_t.astype(np.float64)))
    cut = int(TRIM_SHARE * len(t))
    return float(np.log(t[cut:len(t) - cut].mean()))


def _across(centre_px: tuple[float, float], angle_rad: float, pitch_mm: float, layout: WedgeLayout,
            fan: FanBeam | None) -> tuple[float, float]:
    """The range of v (across the plate, mm) its strips are read over: all of the inside but
    :data:`EDGE_MARGIN_MM`, and under a fan beam only where the rays' secant is at most
    :data:`FAN_MAX_SECANT`; WedgeError when that leaves less than :data:`FAN_MIN_BAND_MM`."""
    half_v = max(layout.inside_mm / 2 - EDGE_MARGIN_MM, layout.inside_mm / 4)
    if fan is None:
        return -half_v, half_v
    band = fan.source_height_mm * math.sqrt(FAN_MAX_SECANT ** 2 - 1)  # half-width of the near-vertical rays
    c = abs(math.cos(angle_rad)) or 1e-9  # columns per mm of v
    mid = (fan.centre_mm - centre_px[1] * pitch_mm) / c
    lo, hi = max(-half_v, mid - band / c), min(half_v, mid + band / c)
    if hi - lo < FAN_MIN_BAND_MM:
        raise WedgeError(f"the plate lies {abs(mid):.0f} mm across from the beam's centre: lay it under the "
                         f"centre, where the rays are near vertical")
    return lo, hi


def _read_steps(log_he: F32, log_te: F32, centre_px: tuple[float, float], angle_rad: float, pitch_mm: float,
                layout: WedgeLayout, flip: int, across: tuple[float, float]
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    half_u = SAMPLE_SHARE * layout.step_mm / 2
    gu = np.linspace(-half_u, half_u, max(3, int(2 * half_u / pitch_mm)))
    gv = np.linspace(across[0], across[1], max(3, int((across[1] - across[0]) / pitch_mm)))
    du, dv = (g.ravel() for g in np.meshgrid(gu, gv, indexing="ij"))
    e_u = np.array([math.cos(angle_rad), math.sin(angle_rad)])  # (row, column) per mm along the plate
    e_v = np.array([-math.sin(angle_rad), math.cos(angle_rad)])
    rows, cols = log_te.shape
    he, te = np.empty(len(WEDGE_STEPS)), np.empty(len(WEDGE_STEPS))
    for k in range(len(WEDGE_STEPS)):
        u, v = flip * layout.step_centre_mm(k) + du, dv
        r = np.clip(np.rint(centre_px[0] + (u * e_u[0] + v * e_v[0]) / pitch_mm - 0.5).astype(np.intp), 0, rows - 1)
        c = np.clip(np.rint(centre_px[1] + (u * e_u[1] + v * e_v[1]) / pitch_mm - 0.5).astype(np.intp), 0, cols - 1)
        he[k], te[k] = _log_mean_t(log_he[r, c]), _log_mean_t(log_te[r, c])
    return he, te


def read_wedge(log_he: F32, log_te: F32, pitch_mm: float, layout: WedgeLayout = WEDGE_LAYOUT,
               fan: FanBeam | None = None) -> WedgeReading:
    """The wedge's steps in a scan: ``log_he`` and ``log_te`` are ln T (rows along the belt × pixels across,
    both at ``pitch_mm``) of flat-field-corrected lines that hold the whole plate on open belt (module
    docstring). With the scanner's ``fan`` beam, each column's ln T is first divided by its ray's secant, so
    that the reading is that of vertical rays, as the reference scanner's is, and the map fitted on it
    carries the spectrum only (the oblique paths stay in the images, as the models saw them). WedgeError when
    they hold no readable wedge."""
    if log_te.ndim != 2 or log_te.shape != log_he.shape or min(log_te.shape) < 8:
        raise WedgeError(f"a wedge scan is rows × pixels of ln T in both channels, got {log_he.shape} and "
                         f"{log_te.shape}")
    plates = _plate(log_te, pitch_mm, layout, fan)
    if fan is not None:
        sec = np.asarray(fan.secant((np.arange(log_te.shape[1]) + 0.5) * pitch_mm), np.float32)
        log_he, log_te = log_he / sec, log_te / sec
    rows_mm = log_te.shape[0] * pitch_mm
    best: tuple[float, int, int, NDArray[np.float64], NDArray[np.float64]] | None = None
    for i, (centre_px, angle, _) in enumerate(plates):
        along = (abs(math.cos(angle)) * layout.length_mm + abs(math.sin(angle)) * layout.width_mm) / 2  # rows' way
        if centre_px[0] * pitch_mm - along < 0 or centre_px[0] * pitch_mm + along > rows_mm:
            raise WedgeError("the wedge runs off the scan's first or last line: scan it whole, with open belt "
                             "before and after it")
        across = _across(centre_px, angle, pitch_mm, layout, fan)
        for flip in (1, -1):
            he, te = _read_steps(log_he, log_te, centre_px, angle, pitch_mm, layout, flip, across)
            d = disorder(he, te)
            if best is None or d < best[0]:
                best = (d, i, flip, he, te)
    assert best is not None
    d, i, flip, he, te = best
    centre_px, angle, size = plates[i]
    if d > MAX_DISORDER:
        raise WedgeError(f"the plate found does not read as the wedge: {d:.0%} of its ordered steps are out of "
                         f"order (at most {MAX_DISORDER:.0%})")
    heading = math.remainder(angle + (math.pi if flip < 0 else 0.0), 2 * math.pi)
    return WedgeReading(tuple(float(v) for v in he), tuple(float(v) for v in te),
                        (centre_px[0] * pitch_mm, centre_px[1] * pitch_mm), heading if heading > -math.pi else math.pi,
                        size, d)


def read_counts(he: NDArray[np.uint16], te: NDArray[np.uint16], cal: Calibration, pitch_mm: float,
                fan: FanBeam | None = None, layout: WedgeLayout = WEDGE_LAYOUT) -> WedgeReading:
    """:func:`read_wedge` of lines of counts (lines × pixels), normalised as the acquisition normalises them
    (dark, flat, bad pixels: :meth:`Acquisition.normalise`; a material map in ``cal`` is not applied)."""
    t_he, t_te = Acquisition(cal, binning=1, window_rows=2).normalise(he, te)
    return read_wedge(np.log(t_he), np.log(t_te), pitch_mm, layout, fan)


def fit_to_reference(reading: WedgeReading, reference: tuple[NDArray[np.float64], NDArray[np.float64]]
                     ) -> tuple[MaterialMap, float]:
    """The map from this scanner's reading onto the reference reading, and its RMS residual on the wedge in
    levels of the 8-bit map."""
    own_he, own_te = reading.arrays()
    m = MaterialMap.fit(own_he, own_te, reference[0], reference[1])
    mh, mt = m.apply(own_he.astype(np.float32), own_te.astype(np.float32))
    err = np.concatenate([mh - reference[0], mt - reference[1]])
    return m, float(np.sqrt(np.mean(err * err)) * 255.0 / -math.log(T_8BIT))
