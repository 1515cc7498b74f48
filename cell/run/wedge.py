"""The twin scanner's calibration: its dark and flat fields and material map (:func:`calibrate_twin`), and
its calibration scans — the source off, the open belt, the step wedge — as lines, the same lines a
plant's scanner gives ``cell calibrate`` (:mod:`cell.run.calibrate`), and the reference scanner's reading of
the wedge that ships with the models (``python -m cell.run.wedge`` rewrites
``cell/vision_worker/models/shipped/reference_wedge.json``; decision 0038); ``python -m cell.run.wedge check
[--belt-width-mm W] [--fan-beam]`` measures how well the maps fitted that way carry other materials
(:func:`check_maps`).

The twin's pixels count no photons with the source off (it models no dark counts, as a photon-counting
detector's threshold above the noise keeps them near zero), so its dark lines are zeros.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterator
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from cell.config.schema import CellConfig, DetectorConfig
from cell.io.links.lines import Line
from cell.io.links.wedge import NOMINAL_PLATE, WEDGE_MATERIALS, WEDGE_STEPS, Plate, Steps

SCENES = ("dark", "open", "wedge")
REFERENCE_SEED = 0  # the reference scanner's pixels (its reading averages over them: near any seed's)


def at_flat(cfg: CellConfig) -> CellConfig:
    """``cfg`` at the moment of a calibration: the pixels not yet drifted from the flat field."""
    return replace(cfg, detector=replace(cfg.detector, flat_field_age_h=0.0))


def calibration_lines(cfg: CellConfig, seed: int, scene: str, lines: int = 512, *, plate: Plate = NOMINAL_PLATE
                      ) -> Iterator[Line]:
    """The twin scanner of ``cfg`` (pixels drawn from ``seed``) over ``scene``: ``dark`` (the source off,
    ``lines`` lines), ``open`` (the empty belt, ``lines`` lines) or ``wedge`` (the wedge lengthwise on the
    belt under the beam's centre, with open belt before and after it, as long as it takes; ``plate`` as
    built: its steps and its certified materials, nominal by default). ValueError for another scene or a
    certified formula the physics cannot read."""
    from cell.io.links.wedge import wedge_layout
    from cell.sim.xray.scene import Scene
    from cell.sim.xray.stream import scene_lines
    from cell.sim.xray.wedge import plate_library, wedge_scene

    if scene not in SCENES:
        raise ValueError(f"no calibration scene {scene!r}: {', '.join(SCENES)}")
    library = plate_library(plate)  # before the first line: a bad certificate is refused at once
    cfg = at_flat(cfg)
    pixels = cfg.detector.binned_pixels
    if scene == "dark":
        period = round(1e9 * cfg.detector.binned_pixel_mm / cfg.belt.speed_mm_s)
        per_line = cfg.detector.binned_pixel_mm * cfg.belt.encoder_counts_per_mm
        zero = np.zeros(pixels, np.uint16)
        for i in range(lines):
            yield Line(zero, zero, i, round(i * per_line), (i + 1) * period)
        return
    if scene == "open":
        empty = Scene((), cfg.belt.width_mm)
        for i, line in enumerate(scene_lines(empty, cfg, seed, lead_out_mm=lines * cfg.detector.binned_pixel_mm)):
            if i >= lines:
                return
            yield line
        return
    yield from scene_lines(wedge_scene(cfg.belt.width_mm, cfg.detector.beam_centre_mm,
                                       layout=wedge_layout(cfg.belt.width_mm), steps=plate.steps), cfg, seed,
                           library=library)


def calibrate_twin(cfg: CellConfig, seed: int, lines: int = 256) -> Any:
    """Dark and flat of the twin's detector drawn from ``seed``: no photons, then an empty belt, at the
    moment of the flat field (``flat_field_age_h`` before the scene's first line: the pixels have not
    drifted yet); with ``[vision] material_calibration``, also the map of this scanner's attenuations onto
    the reference scanner's, fitted as a plant's ``cell calibrate wedge`` fits it: the twin's scan of the
    step wedge read (:func:`cell.run.wedge.scan_twin_wedge`) and mapped onto the shipped reference reading."""
    from cell.sim.xray.scene import Scene
    from cell.sim.xray.stream import make_stream
    from cell.vision_worker.acquisition import calibrate
    from cell.vision_worker.models.shipped import reference_wedge
    from cell.vision_worker.wedge import fit_to_reference

    flat_cfg = at_flat(cfg)
    empty = make_stream(Scene((), cfg.belt.width_mm), flat_cfg, seed, binned=True)
    flat_te, flat_he = empty.render(0, lines)
    dark = np.zeros_like(flat_te)
    cal = calibrate(f"twin-{seed}", dark, dark, flat_he, flat_te)
    if not cfg.vision.material_calibration:
        return cal
    material, _ = fit_to_reference(scan_twin_wedge(flat_cfg, seed, cal), reference_wedge())
    return replace(cal, material=material)


def scan_twin_wedge(cfg: CellConfig, seed: int, cal: Any, plate: Plate = NOMINAL_PLATE) -> Any:
    """The wedge (``plate`` as built) as the twin scanner of ``cfg`` (pixels from ``seed``, calibrated by
    ``cal``, its material map not applied) reads it: a :class:`cell.vision_worker.wedge.WedgeReading`."""
    from cell.io.links.scanner import FanBeam
    from cell.io.links.wedge import wedge_layout
    from cell.vision_worker.wedge import read_counts

    lines = list(calibration_lines(cfg, seed, "wedge", plate=plate))
    he, te = np.stack([x.he for x in lines]), np.stack([x.te for x in lines])
    return read_counts(he, te, replace(cal, material=None), cfg.detector.binned_pixel_mm,
                       FanBeam.from_config(cfg.detector), wedge_layout(cfg.belt.width_mm))


def reference_reading(plate: Plate = NOMINAL_PLATE) -> dict[str, Any]:
    """The reference scanner (``[detector]``'s defaults, the rest of the configuration's defaults) reading
    the wedge, as the shipped file holds it; for another plate (its certificate's steps and materials), the
    reading ``cell calibrate wedge --reference`` takes for that plate."""
    from cell.io.links.wedge import WEDGE_LAYOUT
    from cell.vision_worker.material import REFERENCE_FIELDS

    cfg = CellConfig()
    cal = calibrate_twin(cfg, REFERENCE_SEED)
    r = scan_twin_wedge(cfg, REFERENCE_SEED, cal, plate)
    d = DetectorConfig()
    scanner: dict[str, Any] = {f: getattr(d, f) for f in REFERENCE_FIELDS}
    return {"about": "ln T_HE and ln T_TE of each step of cell.io.links.wedge's step wedge as the reference "
                     "scanner reads it (cell calibrate wedge maps a scanner onto these; decision 0038)",
            "made_by": "python -m cell.run.wedge",
            "scanner": {**scanner, "twin_seed": REFERENCE_SEED},
            **({} if plate.serial is None else {"plate": plate.serial}),
            **({} if not plate.materials else {"materials": {m.name: {"mass_percent": dict(m.mass_percent),
                                                                      "density_g_cm3": m.density_g_cm3}
                                                             for m in plate.materials}}),
            "layout": asdict(WEDGE_LAYOUT), "steps": [list(map(list, s)) for s in plate.steps],
            "log_he": [round(v, 6) for v in r.log_he], "log_te": [round(v, 6) for v in r.log_te],
            "disorder": r.disorder}


HELD_OUT_STEPS: Steps = (
    *((("copper", t),) for t in (0.2, 0.5, 1.0, 2.0)), *((("li_ion_pouch", t),) for t in (2.0, 5.0, 8.0)),
    *((("jelly_roll_18650", t),) for t in (5.0, 10.0, 18.0)), (("fr4", 1.6),), (("fr4", 5.0),),
    (("zinc", 1.0), ("alkaline_cathode", 4.0)))
"""Materials of batteries and boards that are not among the wedge's plastic, aluminium and steel: what a map
fitted on the wedge is checked on."""
OTHER_SCANNERS: tuple[dict[str, float], ...] = ({"he_threshold_kev": 10.0}, {"he_threshold_kev": -10.0},
                                                 {"tube_voltage_kv": -30.0}, {"tube_voltage_kv": 30.0})
"""Issue #17's scanners: the reference scanner's tube voltage and HE threshold moved by these."""


def physics_logs(cfg: CellConfig, steps: Any) -> tuple[np.ndarray, np.ndarray]:
    """ln T_HE, ln T_TE through each of ``steps`` ((material, mm) pairs each) from the twin's physics alone,
    the median over the live pixels of the scanner of ``cfg`` (pixels of seed 1): no scene, no image, no
    reader — the independent calculation a wedge reading and a map are checked against."""
    from cell.sim.xray.physics import transmission
    from cell.sim.xray.scene import Scene
    from cell.sim.xray.stream import make_stream

    r = make_stream(Scene((), cfg.belt.width_mm), cfg, 1, binned=True).response
    names = [m.name for m in r.materials]
    path = np.zeros((len(steps), r.n_pixels, len(names)), np.float32)
    for i, step in enumerate(steps):
        for material, mm in dict(step).items():
            path[i, :, names.index(material)] = mm
    t_te, t_he = transmission(r, path)
    return np.log(np.median(t_he[:, ~r.dead], axis=1)), np.log(np.median(t_te[:, ~r.dead], axis=1))


def moved_scanner(cfg: CellConfig, moved: dict[str, float]) -> CellConfig:
    """``cfg`` with its ``[detector]`` settings moved by ``moved`` (added to each)."""
    return replace(cfg, detector=replace(cfg.detector, **{k: getattr(cfg.detector, k) + v for k, v in moved.items()}))


def of_width(cfg: CellConfig, width_mm: float, *, fan_beam: bool = False) -> CellConfig:
    """``cfg`` for a belt ``width_mm`` wide: the detector as wide, the beam's centre over the belt's middle,
    its rays vertical or from a point source (``fan_beam``)."""
    return replace(cfg, belt=replace(cfg.belt, width_mm=width_mm),
                   detector=replace(cfg.detector, active_width_mm=width_mm, beam_centre_mm=width_mm / 2,
                                    fan_beam=fan_beam))


def plate_as_built(tolerance: dict[str, float], seed: int) -> Steps:
    """A plate built to ``tolerance`` (material → relative σ of each sheet's thickness; others exact): each
    step's thickness of each material drawn once from ``seed``, to a thousandth of a mm."""
    rng = np.random.default_rng(seed)
    return tuple(tuple((m, round(mm * (1 + tolerance.get(m, 0.0) * rng.standard_normal()), 3) if mm > 0 else 0.0)
                       for m, mm in step) for step in WEDGE_STEPS)


def check_maps(cfg: CellConfig, seeds: tuple[int, ...], log: Any = None, plate: Plate = NOMINAL_PLATE
               ) -> list[dict[str, Any]]:
    """For each of :data:`OTHER_SCANNERS` moved from ``cfg`` and each twin seed: the twin calibrated as a
    plant is (its scan of ``plate`` as built, the map fitted on the shipped reading and, for a plate off the
    nominal one, on that plate's own reading) and the largest error on :data:`HELD_OUT_STEPS`
    against the reference scanner's physics, in levels of the 8-bit map, as measured and mapped; a line each
    on ``log``."""
    from cell.vision_worker.acquisition import T_8BIT
    from cell.vision_worker.models.shipped import reference_wedge
    from cell.vision_worker.wedge import fit_to_reference

    levels = 255.0 / -math.log(T_8BIT)
    rh, rt = physics_logs(CellConfig(), HELD_OUT_STEPS)
    references = {"shipped": reference_wedge()}
    if plate.steps != WEDGE_STEPS or plate.materials:
        doc = reference_reading(plate)
        references["plate"] = (np.asarray(doc["log_he"]), np.asarray(doc["log_te"]))
    rows = []
    for moved in OTHER_SCANNERS:
        other = moved_scanner(cfg, moved)
        oh, ot = physics_logs(other, HELD_OUT_STEPS)
        raw = float(max(np.abs(oh - rh).max(), np.abs(ot - rt).max()) * levels)
        for seed in seeds:
            reading = scan_twin_wedge(at_flat(other), seed, calibrate_twin(other, seed), plate)
            row: dict[str, Any] = {"moved": moved, "seed": seed, "raw_levels": raw}
            for name, ref in references.items():
                m, residual = fit_to_reference(reading, ref)
                mh, mt = m.apply(oh.astype(np.float32), ot.astype(np.float32))
                row[name] = {"mapped_levels": float(max(np.abs(mh - rh).max(), np.abs(mt - rt).max()) * levels),
                             "fit_rms_levels": residual}
            rows.append(row)
            if log is not None:
                print(f"{moved} seed {seed}: largest error {raw:.2f} levels as measured; mapped "
                      + ", ".join(f"onto the {k} reading {row[k]['mapped_levels']:.2f} (fit "
                                  f"{row[k]['fit_rms_levels']:.2f} RMS)" for k in references), file=log, flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    """Rewrite the shipped reference reading (or write it to the path given); with ``check``, measure the
    maps of :func:`check_maps` on a belt of the width given (and a fan beam)."""
    import argparse

    from cell.io.links.wedge import load_plate
    from cell.sim.xray.wedge import plate_library
    from cell.vision_worker.models.shipped import REFERENCE_WEDGE

    p = argparse.ArgumentParser(prog="python -m cell.run.wedge")
    p.add_argument("path", nargs="?", help="where the reference reading goes (default: the shipped file), or "
                                           "`check`")
    p.add_argument("--plate", help="a plate's certificate (JSON: plate, steps as measured, materials as "
                                   "certified): the reference reading of that plate, for `cell calibrate wedge "
                                   "--reference`; with check, the plate the twin scanners scan")
    p.add_argument("--belt-width-mm", type=float, default=800.0, help="check: the belt (and detector) width")
    p.add_argument("--fan-beam", action="store_true", help="check: the scanners have a fan beam")
    p.add_argument("--seeds", default="1,7", help="check: the twin seeds of the scanners' pixels")
    p.add_argument("--tolerance", help="check: a plate built to these relative tolerances of plastic, "
                                       "aluminium and steel (e.g. 0.03,0.045,0.08), drawn from --plate-seed")
    p.add_argument("--plate-seed", type=int, default=1, help="check --tolerance: the draw of the plate")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    plate = NOMINAL_PLATE
    if args.plate:
        try:
            plate = load_plate(args.plate)
            plate_library(plate)
        except ValueError as exc:
            p.error(str(exc))
    if args.path == "check":
        cfg = of_width(CellConfig(), args.belt_width_mm, fan_beam=args.fan_beam)
        if args.tolerance:
            sigma = [float(x) for x in args.tolerance.split(",")]
            plate = replace(plate, serial=plate.serial or "as built", steps=plate_as_built(
                dict(zip(WEDGE_MATERIALS, sigma, strict=True)), args.plate_seed))
        check_maps(cfg, tuple(int(x) for x in args.seeds.split(",")), sys.stdout, plate)
        return 0
    if args.plate and not args.path:
        p.error("--plate: give the path its reference reading goes to (the shipped one is the nominal plate's)")
    doc = reference_reading(plate)
    path = Path(args.path) if args.path else REFERENCE_WEDGE
    path.write_text(json.dumps(doc, indent=1) + "\n")
    he = np.asarray(doc["log_he"])
    print(f"{len(he)} steps, ln T_HE {he.min():.3f}..{he.max():.3f} ({math.exp(he.min()):.3f} at the densest) "
          f"-> {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
