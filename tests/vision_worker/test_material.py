"""Material calibration (issue #17, decision 0037): a map fitted on a step wedge carries another scanner's HE
and TE attenuations onto the reference scanner's, for materials the wedge does not hold (checked against the
twin's physics, an independent calculation of each scanner's transmission), and the acquisition applies it."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cell.config import CellConfig
from cell.io.links.wedge import WEDGE_STEPS
from cell.run.wedge import HELD_OUT_STEPS, moved_scanner, physics_logs
from cell.vision_worker.acquisition import Calibration
from cell.vision_worker.material import TERMS, MaterialMap

LEVELS_PER_LN = 255.0 / -np.log(0.05)  # the 8-bit map's levels per unit of ln T (t_8bit 0.05)
HELD_OUT = HELD_OUT_STEPS
_logs = physics_logs  # the twin's physics alone: the independent calculation


def _scanner(**moved: float) -> CellConfig:
    return moved_scanner(CellConfig(), moved)


WEDGE = [dict(step) for step in WEDGE_STEPS]


@pytest.mark.parametrize("moved", [{"he_threshold_kev": 10.0}, {"tube_voltage_kv": -30.0}])
def test_a_map_fitted_on_the_wedge_carries_other_materials_onto_the_reference_scanner(moved: dict[str, float]
                                                                                       ) -> None:
    other = _scanner(**moved)
    own, ref = _logs(other, WEDGE), _logs(CellConfig(), WEDGE)
    m = MaterialMap.fit(own[0], own[1], ref[0], ref[1])
    rh, rt = _logs(CellConfig(), HELD_OUT)
    oh, ot = _logs(other, HELD_OUT)
    mh, mt = m.apply(oh.astype(np.float32), ot.astype(np.float32))
    raw = max(np.abs(oh - rh).max(), np.abs(ot - rt).max()) * LEVELS_PER_LN
    mapped = max(np.abs(mh - rh).max(), np.abs(mt - rt).max()) * LEVELS_PER_LN
    assert raw > 20.0  # the two scanners see these materials 20 and more levels of 255 apart
    assert mapped < 0.2 * raw and mapped < 5.0  # measured: 0.1 and 0.9 levels


def test_open_belt_stays_open_and_a_map_survives_a_calibration_file(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    m = MaterialMap(tuple(rng.normal(size=TERMS)), tuple(rng.normal(size=TERMS)))
    zero = np.zeros(4, np.float32)
    assert all(np.all(v == 0.0) for v in m.apply(zero, zero))
    h, t = m.apply(np.float32([-1.0, -2.0]), np.float32([-0.5, -1.5]))
    assert h.dtype == np.float32 and np.all(h <= 0.0) and np.all(t <= 0.0)
    cal = Calibration("x", np.zeros(8, np.float32), np.zeros(8, np.float32), np.ones(8, np.float32),
                      np.ones(8, np.float32), np.zeros(8, bool), m)
    cal.save(tmp_path / "cal.npz")
    assert Calibration.load(tmp_path / "cal.npz").material == m
    plain = replace(cal, material=None)
    plain.save(tmp_path / "plain.npz")
    assert Calibration.load(tmp_path / "plain.npz").material is None
    with pytest.raises(ValueError):
        MaterialMap.from_array(np.zeros((2, TERMS - 1)))
    with pytest.raises(ValueError):
        MaterialMap.fit(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))  # fewer steps than terms


def test_the_twin_calibration_fits_a_map_only_where_the_configuration_asks_and_the_reference_maps_to_itself(
) -> None:
    from cell.run.wedge import calibrate_twin
    from cell.vision_worker.models.shipped import reference_wedge

    cfg = CellConfig()
    assert calibrate_twin(cfg, 5).material is None  # off by default: images as they were
    on = replace(cfg, vision=replace(cfg.vision, material_calibration=True))
    m = calibrate_twin(on, 5).material
    assert m is not None
    h, t = reference_wedge()
    mh, mt = m.apply(h.astype(np.float32), t.astype(np.float32))
    assert len(WEDGE) == 100
    assert np.abs(mh - h).max() * LEVELS_PER_LN < 1.0 and np.abs(mt - t).max() * LEVELS_PER_LN < 1.0


def test_the_acquisition_of_a_scanner_with_a_higher_he_threshold_gives_the_reference_scanners_images() -> None:
    from cell.run.vision import twin_scene
    from cell.run.wedge import calibrate_twin
    from cell.sim.xray.stream import scene_lines
    from cell.vision_worker.acquisition import acquisition_for

    seed = 4303

    def windows(cfg: CellConfig) -> np.ndarray:
        acq = acquisition_for(cfg, calibrate_twin(cfg, seed), binning=1)
        out = []
        for line in scene_lines(twin_scene(3, seed), cfg, seed):
            out += [w.image.copy() for w in acq.push(line.he, line.te, line.line_index, line.encoder_count, line.t_ns)]
        return np.stack(out[:3]).astype(np.int16)

    ref = windows(CellConfig())
    other = _scanner(he_threshold_kev=10.0)
    raw = windows(other)
    mapped = windows(replace(other, vision=replace(other.vision, material_calibration=True)))
    on_devices = ref[..., 1] < 245
    he_raw, he_mapped = (np.abs(x - ref)[..., 0][on_devices].mean() for x in (raw, mapped))
    ratio_raw, ratio_mapped = (np.abs(x - ref)[..., 2][on_devices].mean() for x in (raw, mapped))
    assert he_mapped < he_raw / 3 and ratio_mapped < ratio_raw / 3
