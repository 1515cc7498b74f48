"""The twin scanner's calibration: its dark and flat fields and material map (:func:`calibrate_twin`), and
its calibration scans — the source off, the open belt, the step wedge — as lines, the same lines a
plant's scanner gives ``cell calibrate`` (:mod:`cell.run.calibrate`), and the reference scanner's reading of
the wedge that ships with the models (``python -m cell.run.wedge`` rewrites
``cell/vision_worker/models/shipped/reference_wedge.json``; decision 0038).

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

SCENES = ("dark", "open", "wedge")
REFERENCE_SEED = 0  # the reference scanner's pixels (its reading averages over them: near any seed's)


def at_flat(cfg: CellConfig) -> CellConfig:
    """``cfg`` at the moment of a calibration: the pixels not yet drifted from the flat field."""
    return replace(cfg, detector=replace(cfg.detector, flat_field_age_h=0.0))


def calibration_lines(cfg: CellConfig, seed: int, scene: str, lines: int = 512) -> Iterator[Line]:
    """The twin scanner of ``cfg`` (pixels drawn from ``seed``) over ``scene``: ``dark`` (the source off,
    ``lines`` lines), ``open`` (the empty belt, ``lines`` lines) or ``wedge`` (the wedge lengthwise on the
    belt under the beam's centre, with open belt before and after it, as long as it takes)."""
    from cell.sim.xray.scene import Scene
    from cell.sim.xray.stream import scene_lines
    from cell.sim.xray.wedge import wedge_scene

    if scene not in SCENES:
        raise ValueError(f"no calibration scene {scene!r}: {', '.join(SCENES)}")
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
    yield from scene_lines(wedge_scene(cfg.belt.width_mm, cfg.detector.beam_centre_mm), cfg, seed)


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


def scan_twin_wedge(cfg: CellConfig, seed: int, cal: Any) -> Any:
    """The wedge as the twin scanner of ``cfg`` (pixels from ``seed``, calibrated by ``cal``, its material
    map not applied) reads it: a :class:`cell.vision_worker.wedge.WedgeReading`."""
    from cell.io.links.scanner import FanBeam
    from cell.vision_worker.wedge import read_counts

    lines = list(calibration_lines(cfg, seed, "wedge"))
    he, te = np.stack([x.he for x in lines]), np.stack([x.te for x in lines])
    return read_counts(he, te, replace(cal, material=None), cfg.detector.binned_pixel_mm,
                       FanBeam.from_config(cfg.detector))


def reference_reading() -> dict[str, Any]:
    """The reference scanner (``[detector]``'s defaults, the rest of the configuration's defaults) reading
    the wedge, as the shipped file holds it."""
    from cell.io.links.wedge import WEDGE_LAYOUT, WEDGE_STEPS
    from cell.vision_worker.material import REFERENCE_FIELDS

    cfg = CellConfig()
    cal = calibrate_twin(cfg, REFERENCE_SEED)
    r = scan_twin_wedge(cfg, REFERENCE_SEED, cal)
    d = DetectorConfig()
    scanner: dict[str, Any] = {f: getattr(d, f) for f in REFERENCE_FIELDS}
    return {"about": "ln T_HE and ln T_TE of each step of cell.io.links.wedge's step wedge as the reference "
                     "scanner reads it (cell calibrate wedge maps a scanner onto these; decision 0038)",
            "made_by": "python -m cell.run.wedge",
            "scanner": {**scanner, "twin_seed": REFERENCE_SEED},
            "layout": asdict(WEDGE_LAYOUT), "steps": [list(map(list, s)) for s in WEDGE_STEPS],
            "log_he": [round(v, 6) for v in r.log_he], "log_te": [round(v, 6) for v in r.log_te],
            "disorder": r.disorder}


def main(argv: list[str] | None = None) -> int:
    """Rewrite the shipped reference reading (or write it to the path given)."""
    from cell.vision_worker.models.shipped import REFERENCE_WEDGE

    args = sys.argv[1:] if argv is None else argv
    path = Path(args[0]) if args else REFERENCE_WEDGE
    doc = reference_reading()
    path.write_text(json.dumps(doc, indent=1) + "\n")
    he = np.asarray(doc["log_he"])
    print(f"{len(he)} steps, ln T_HE {he.min():.3f}..{he.max():.3f} ({math.exp(he.min()):.3f} at the densest) "
          f"-> {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
