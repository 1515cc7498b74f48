"""`cell calibrate dark|flat|wedge`: a plant's scanner calibrated from its own lines, one step at a time,
into the calibration file that ``cell vision --calibration FILE`` reads (decision 0038).

Each step reads lines from the scanner (``--lines shm:NAME``, the driver's line ring, or a file from
``cell record``) and updates ``--out``:

1. ``dark``, the X-ray source off: the mean of ``--count`` lines, per pixel. The file then holds a dark
   field only, which ``cell vision`` refuses (:meth:`Calibration.load`).
2. ``flat``, the source on and the belt empty: the open beam, and the pixels that cannot be trusted
   (:func:`cell.vision_worker.acquisition.calibrate`). A material map already in the file is kept: a flat
   field is taken every shift, a wedge after a change to the tube or the thresholds.
3. ``wedge``, the step wedge (:mod:`cell.io.links.wedge`) lying lengthwise on the running belt: lines are
   read until the plate has passed, its steps read (:mod:`cell.vision_worker.wedge`) and the map of this
   scanner's attenuations onto the reference scanner's fitted (:mod:`cell.vision_worker.material`) on the
   reference reading that ships with the models (:func:`cell.vision_worker.models.shipped.reference_wedge`).

Each step adds its record to the file (:class:`CalibrationStep`: UTC time, lines, the wedge's fit), and a
dark field taken again over a calibration of the same detector keeps its material map and record for the
next flat field: dark and flat every shift, the wedge when the tube or the thresholds change.
``cell calibrate show --out FILE`` prints the record with each step's age; ``cell vision`` logs it at start
and warns when the flat field is older than ``[vision] flat_max_age_h``.

A step that cannot finish (no lines, a wedge not found, a fit that does not hold) leaves the file as it was
and exits 2, saying why.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cell.config.schema import CellConfig
from cell.vision_worker.acquisition import CALIBRATION_STEPS as STEPS
from cell.vision_worker.acquisition import (
    Calibration,
    CalibrationStep,
    DarkField,
    calibrate,
    calibration_mismatches,
    describe_calibration,
    scanner_settings,
)
from cell.vision_worker.wedge import fit_to_reference, read_counts

WEDGE_MAX_BELT_MM = 3000.0  # belt read for the wedge before giving up
WEDGE_TAIL_MM = 100.0  # open belt after the plate that ends the wedge's scan
MAX_FIT_RESIDUAL_LEVELS = 2.0  # RMS of the fitted map on the wedge, in levels of the 8-bit map
HELD_T, HELD_SHARE = 0.9, 0.01  # a line with 1 % of its pixels under 90 % of the open beam holds something


class CalibrationStepError(ValueError):
    """A calibration step that could not finish (the message says why and what to do)."""


def _stage(path: Path) -> str | None:
    """"dark" for a dark field alone, "full" for a calibration, None for no file."""
    if not path.exists():
        return None
    try:
        return "dark" if DarkField.holds_one(path) else "full"
    except ValueError as exc:
        raise CalibrationStepError(str(exc)) from exc


def _dark_of(path: Path) -> DarkField:
    """The dark field in ``path`` (alone or in a whole calibration, with its map and record)."""
    stage = _stage(path)
    if stage is None:
        raise CalibrationStepError(f"{path} does not exist: take the dark field first (`cell calibrate dark`)")
    if stage == "dark":
        return DarkField.load(path)
    cal = Calibration.load(path)
    return DarkField(cal.detector_id, cal.dark_he, cal.dark_te, cal.material, cal.steps)


# --- reading lines ---------------------------------------------------------------------------------------
def read_lines(source: Any, count: int, timeout_s: float, *, until: Any = None, ends: bool = False
               ) -> tuple[NDArray[np.uint16], NDArray[np.uint16]]:
    """HE and TE (lines × pixels) of the next ``count`` lines of ``source`` (a :class:`LineSource`), or of
    fewer when ``until(he_lines, te_lines)`` says the scan is complete, or ``source`` (``ends``: a file) has
    no more; CalibrationStepError when none come within ``timeout_s``, or they change length."""
    he: list[NDArray[np.uint16]] = []
    te: list[NDArray[np.uint16]] = []
    last = time.monotonic()
    while len(te) < count:
        line = source.read()
        if line is None:
            if ends or time.monotonic() - last > timeout_s:
                break
            time.sleep(0.005)
            continue
        last = time.monotonic()
        if te and line.te.shape != te[0].shape:
            raise CalibrationStepError(f"line {line.line_index} has {line.te.shape} pixels, the first "
                                       f"{te[0].shape}: not one scanner's lines")
        he.append(np.asarray(line.he, np.uint16))
        te.append(np.asarray(line.te, np.uint16))
        if until is not None and len(te) % 256 == 0 and until(he, te):
            break
    if not te:
        raise CalibrationStepError(f"no lines came from the scanner within {timeout_s:.0f} s (is the belt "
                                   f"running and the scanner's driver writing its line ring?)")
    return np.stack(he), np.stack(te)


def _wedge_done(pitch_mm: float) -> Any:
    """The ``until`` of :func:`read_lines` for a wedge: something attenuating has passed and
    :data:`WEDGE_TAIL_MM` of open belt followed it (judged on the raw TE counts against the first lines: a
    line holds something where :data:`HELD_SHARE` of its pixels read below :data:`HELD_T` of them, far beyond
    photon noise)."""
    tail = max(1, round(WEDGE_TAIL_MM / pitch_mm))
    ref: list[NDArray[np.float32]] = []  # the open beam of the first lines, once there are enough of them
    seen = [False]  # whether a line has held something yet (every 16th line is looked at, each once)
    looked = [0]

    def holds(rows: NDArray[np.uint16]) -> NDArray[np.bool_]:
        below: NDArray[np.bool_] = np.mean(rows.astype(np.float32) / ref[0] < HELD_T, axis=1) > HELD_SHARE
        return below

    def done(_he: list[Any], te: list[NDArray[np.uint16]]) -> bool:
        if len(te) < 2 * tail:
            return False
        if not ref:
            ref.append(np.median(np.stack(te[:32]).astype(np.float32), axis=0) + 1.0)
        if not seen[0]:
            seen[0] = bool(holds(np.stack(te[looked[0]::16])).any())
            looked[0] = len(te) + (looked[0] - len(te)) % 16
        return seen[0] and not holds(np.stack(te[-tail:])).any()

    return done


# --- the command -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CalibrateOptions:
    """What `cell calibrate` was asked."""

    step: str
    lines: str | None
    out: str
    count: int = 512
    timeout_s: float = 30.0
    detector_id: str | None = None
    reference: str | None = None  # wedge: the reference reading of the plate scanned (None: the shipped one)


def calibrate_step(cfg: CellConfig, opts: CalibrateOptions, log: Any = None) -> dict[str, Any]:
    """Run one step (module docstring) and write ``opts.out``; what it did. CalibrationStepError (or a
    WedgeError, both ValueErrors) when it cannot, with the file untouched."""
    from cell.run.vision import open_source

    log = log or sys.stdout
    out = Path(opts.out)
    if opts.step == "show":
        stage = _stage(out)
        if stage is None:
            raise CalibrationStepError(f"{out} does not exist")
        held = _dark_of(out) if stage == "dark" else Calibration.load(out)
        for line in describe_calibration(held, datetime.now(UTC)):
            print(line, file=log)
        return {"step": "show", "stage": stage, "steps": [vars(s) for s in held.steps]}
    if opts.step not in STEPS:
        raise CalibrationStepError(f"no calibration step {opts.step!r}: {', '.join(STEPS)}, show")
    if not opts.lines:
        raise CalibrationStepError(f"{opts.step} reads lines: give --lines shm:NAME or a file from `cell record`")
    if opts.lines == "twin":
        raise CalibrationStepError("the twin's calibration scans are files: `cell record --scene dark|open|wedge`")
    source, _, meta, _ = open_source(opts.lines, cfg, paced=False)
    try:
        return _step(cfg, opts, source, meta, out, log, ends=not opts.lines.startswith("shm:"))
    finally:
        close = getattr(source, "close", None)  # a file and a ring reader have one
        if close is not None:
            close()


def _step(cfg: CellConfig, opts: CalibrateOptions, source: Any, meta: dict[str, Any], out: Path, log: Any, *,
          ends: bool) -> dict[str, Any]:
    pitch = cfg.detector.binned_pixel_mm
    at = scanner_settings(cfg.detector)  # every step records the settings it was taken at
    if opts.step == "dark":
        he, te = read_lines(source, opts.count, opts.timeout_s, ends=ends)
        replaced = ""
        try:
            before = _dark_of(out) if out.exists() else None
        except ValueError:  # an unreadable file: the dark field starts it again
            before, replaced = None, " (an unreadable file replaced)"
        ident = opts.detector_id or (before.detector_id if before is not None else
                                     str(meta.get("detector_id", "scanner")))
        same = before is not None and before.detector_id == ident and len(before.dark_te) == te.shape[1]
        if before is not None and not same:
            replaced = f" (detector {before.detector_id}'s calibration replaced)"
        kept, record = (before.material, before.steps) if same and before is not None else (None, ())
        DarkField(ident, he.astype(np.float32).mean(0), te.astype(np.float32).mean(0), kept,
                  (*record, CalibrationStep.taken("dark", len(te), scanner=at))).save(out)
        print(f"dark field of {len(te)} lines, {te.shape[1]} pixels{replaced} -> {out} (take the flat field next: "
              f"`cell calibrate flat`)", file=log)
        return {"step": "dark", "lines": len(te), "pixels": int(te.shape[1]), "material_kept": kept is not None}
    if opts.step == "flat":
        dark = _dark_of(out)
        he, te = read_lines(source, opts.count, opts.timeout_s, ends=ends)
        if te.shape[1] != dark.dark_te.shape[0]:
            raise CalibrationStepError(f"the flat's lines have {te.shape[1]} pixels, the dark field "
                                       f"{dark.dark_te.shape[0]}")
        cal = calibrate(opts.detector_id or dark.detector_id, dark.dark_he[None], dark.dark_te[None],  # type: ignore[arg-type]
                        he, te)
        kept = dark.material
        replace(cal, material=kept, steps=(*dark.steps, CalibrationStep.taken("flat", len(te), scanner=at))).save(out)
        print(f"flat field of {len(te)} lines: {int(cal.bad.sum())} of {cal.pixels} pixels bad"
              + ("; the material map kept" if kept is not None else "") + f" -> {out}", file=log)
        return {"step": "flat", "lines": len(te), "bad_pixels": int(cal.bad.sum()), "material_kept": kept is not None}
    from cell.io.links.scanner import FanBeam
    from cell.io.links.wedge import wedge_layout
    from cell.vision_worker.models.shipped import reference_wedge

    if _stage(out) != "full":
        raise CalibrationStepError(f"{out} holds no flat field yet: take the dark and flat fields first")
    cal = Calibration.load(out)
    moved = [m for m in calibration_mismatches(cal, cfg.detector) if m.startswith("its flat")]
    if moved:
        raise CalibrationStepError(f"{out}: {moved[0]}: take the flat field again at these settings first "
                                   f"(`cell calibrate flat`)")
    he, te = read_lines(source, round(WEDGE_MAX_BELT_MM / pitch), opts.timeout_s, until=_wedge_done(pitch),
                        ends=ends)
    if te.shape[1] != cal.pixels:
        raise CalibrationStepError(f"the wedge's lines have {te.shape[1]} pixels, the calibration {cal.pixels}")
    reading = read_counts(he, te, replace(cal, material=None), cfg.detector.binned_pixel_mm,
                          FanBeam.from_config(cfg.detector), wedge_layout(cfg.belt.width_mm))
    m, residual = fit_to_reference(reading, reference_wedge(opts.reference) if opts.reference else reference_wedge())
    if residual > MAX_FIT_RESIDUAL_LEVELS:
        raise CalibrationStepError(f"the map fits the wedge to {residual:.2f} levels RMS (at most "
                                   f"{MAX_FIT_RESIDUAL_LEVELS}): scan it again on a clean, empty belt; a plate "
                                   f"whose steps are off their nominal thicknesses needs the reference reading "
                                   f"of its certificate (--reference)")
    replace(cal, material=m, steps=(*cal.steps, CalibrationStep.taken("wedge", len(te), round(residual, 4), scanner=at))
            ).save(out)
    print(f"wedge read in {len(te)} lines (plate {reading.size_mm[0]:.0f} × {reading.size_mm[1]:.0f} mm at "
          f"{reading.centre_mm[1]:.0f} mm across, {math.degrees(reading.angle_rad):.1f}°; {reading.disorder:.1%} of "
          f"its ordered steps out of order): material map fitted to {residual:.2f} levels RMS -> {out}", file=log)
    return {"step": "wedge", "lines": len(te), "residual_levels": residual, "disorder": reading.disorder,
            "size_mm": list(reading.size_mm), "angle_rad": reading.angle_rad}


def calibrate_command(cfg: CellConfig, opts: CalibrateOptions) -> int:
    """`cell calibrate`: :func:`calibrate_step`; 2 with the reason on stderr when the step cannot finish."""
    try:
        calibrate_step(cfg, opts)
    except (ValueError, FileNotFoundError) as exc:
        print(f"cell calibrate {opts.step}: {exc}", file=sys.stderr)
        return 2
    return 0
