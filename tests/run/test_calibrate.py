"""`cell calibrate dark|flat|wedge` (decision 0038): a scanner calibrated from its own lines — the twin's
recorded scans stand in for a plant's — reads the step wedge as the twin's physics says it should, fits a
material map that carries other materials onto the reference scanner's, and refuses what is not a
calibration scan without touching the file."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cell.config import CellConfig
from cell.io.links.wedge import NOMINAL_PLATE, WEDGE_LAYOUT, WEDGE_STEPS, Plate
from cell.run.calibrate import CalibrateOptions, calibrate_command, calibrate_step
from cell.run.vision import record_calibration_scan
from cell.vision_worker.acquisition import Calibration
from tests.vision_worker.test_material import HELD_OUT, LEVELS_PER_LN, _logs, _scanner  # the physics of the steps

WEDGE = [dict(step) for step in WEDGE_STEPS]


def _calibrated(cfg: CellConfig, where: Path, seed: int) -> Path:
    """dark, flat and wedge of the twin scanner of ``cfg``, recorded and run through `cell calibrate`."""
    out = where / "cal.npz"
    for step, scene in (("dark", "dark"), ("flat", "open"), ("wedge", "wedge")):
        lines = where / f"{scene}.lines"
        record_calibration_scan(cfg, lines, seed, scene, 256)
        assert calibrate_command(cfg, CalibrateOptions(step, str(lines), str(out))) == 0
    return out


@pytest.mark.parametrize("moved", [{"he_threshold_kev": 10.0}, {"tube_voltage_kv": -30.0}])
def test_a_scanner_calibrated_from_its_own_wedge_scan_sees_other_materials_as_the_reference_scanner_does(
        tmp_path: Path, moved: dict[str, float]) -> None:
    other = _scanner(**moved)
    cal = Calibration.load(_calibrated(other, tmp_path, 11))
    assert cal.material is not None and not cal.bad.any()
    rh, rt = _logs(CellConfig(), HELD_OUT)
    oh, ot = _logs(other, HELD_OUT)
    mh, mt = cal.material.apply(oh.astype(np.float32), ot.astype(np.float32))
    raw = max(np.abs(oh - rh).max(), np.abs(ot - rt).max()) * LEVELS_PER_LN
    mapped = max(np.abs(mh - rh).max(), np.abs(mt - rt).max()) * LEVELS_PER_LN
    assert raw > 20.0
    assert mapped < 0.1 * raw and mapped < 2.0  # measured 0.07 (HE +10 keV) and 0.95 (−30 kV) levels


def test_the_twins_scan_of_the_wedge_reads_as_the_physics_of_its_steps_whichever_end_leads() -> None:
    """The wedge as a part of the twin's belt, scanned and read, against the transmission of each step computed
    from the twin's physics alone (no scene, no image: the mean over the pixels of the expected counts)."""
    from cell.run.wedge import calibrate_twin, scan_twin_wedge

    cfg = CellConfig()
    cal = calibrate_twin(cfg, 4)
    reading = scan_twin_wedge(cfg, 4, cal)
    h, t = reading.arrays()
    ph, pt = _logs(cfg, WEDGE)
    assert reading.disorder == 0.0 and abs(reading.angle_rad) < 0.005
    assert abs(reading.size_mm[0] - WEDGE_LAYOUT.length_mm) < 5 and abs(reading.size_mm[1] - WEDGE_LAYOUT.width_mm) < 5
    assert np.abs(h - ph).max() * LEVELS_PER_LN < 0.5 and np.abs(t - pt).max() * LEVELS_PER_LN < 0.5

    from cell.sim.xray.stream import scene_lines
    from cell.sim.xray.wedge import wedge_scene
    from cell.vision_worker.wedge import read_counts

    turned = list(scene_lines(wedge_scene(cfg.belt.width_mm, 400.0, angle_rad=np.pi + 0.01), cfg, 4))
    back = read_counts(np.stack([x.he for x in turned]), np.stack([x.te for x in turned]), cal,
                       cfg.detector.binned_pixel_mm)
    assert back.disorder == 0.0 and abs(abs(back.angle_rad) - (np.pi - 0.01)) < 0.005
    bh, bt = back.arrays()
    assert np.abs(bh - h).max() * LEVELS_PER_LN < 0.5 and np.abs(bt - t).max() * LEVELS_PER_LN < 0.5


def test_a_fan_beam_scanners_reading_is_that_of_vertical_rays() -> None:
    from cell.run.wedge import calibrate_twin, scan_twin_wedge
    from cell.vision_worker.models.shipped import reference_wedge

    cfg = CellConfig()
    fan = replace(cfg, detector=replace(cfg.detector, fan_beam=True))
    h, t = scan_twin_wedge(fan, 0, calibrate_twin(fan, 0)).arrays()
    rh, rt = reference_wedge()
    # measured 0.48 reading the near-vertical rays only; 2.2 over the whole plate, 5.3 with no secant either
    assert max(np.abs(h - rh).max(), np.abs(t - rt).max()) * LEVELS_PER_LN < 1.0


@pytest.mark.parametrize(("width_mm", "fan_beam", "moved"), [(600.0, False, {"he_threshold_kev": 10.0}),
                                                             (1200.0, True, {"tube_voltage_kv": -30.0})])
def test_a_scanner_of_another_belt_width_calibrates_on_its_own_plate_as_the_reference_scanner_reads(
        tmp_path: Path, width_mm: float, fan_beam: bool, moved: dict[str, float]) -> None:
    """The plate follows the belt (1160 mm wide for the 1200 mm belt: wider than it is long); its steps read
    as the 800 mm reference plate's, so one shipped reading serves every belt."""
    from cell.io.links.wedge import wedge_layout
    from cell.run.wedge import of_width

    other = of_width(_scanner(**moved), width_mm, fan_beam=fan_beam)
    out = _calibrated(other, tmp_path, 5)
    cal = Calibration.load(out)
    assert cal.material is not None
    rh, rt = _logs(CellConfig(), HELD_OUT)
    oh, ot = _logs(other, HELD_OUT)
    mh, mt = cal.material.apply(oh.astype(np.float32), ot.astype(np.float32))
    mapped = max(np.abs(mh - rh).max(), np.abs(mt - rt).max()) * LEVELS_PER_LN
    assert mapped < 2.0  # measured 0.06-0.07 (600 mm, HE +10 keV), 0.91-0.93 (1200 mm fan beam, -30 kV)
    assert wedge_layout(width_mm).width_mm == width_mm - 40.0
    with pytest.raises(ValueError, match="200 mm or more"):
        wedge_layout(150.0)


def test_under_a_fan_beam_a_plate_far_from_the_beams_centre_is_refused() -> None:
    from cell.io.links.scanner import FanBeam
    from cell.io.links.wedge import WEDGE_LAYOUT
    from cell.vision_worker.wedge import EDGE_MARGIN_MM, FAN_MAX_SECANT, WedgeError, _across

    fan = FanBeam.from_config(replace(CellConfig().detector, fan_beam=True))
    assert fan is not None
    pitch = 0.8
    lo, hi = _across((0.0, 400.0 / pitch), 0.0, pitch, WEDGE_LAYOUT, fan)  # under the centre: the band
    assert abs(-lo - hi) < 1e-9 and fan.secant(np.float64(400.0 + hi)) <= FAN_MAX_SECANT + 1e-9
    edge = WEDGE_LAYOUT.inside_mm / 2 - EDGE_MARGIN_MM
    assert _across((0.0, 400.0 / pitch), 0.0, pitch, WEDGE_LAYOUT, None) == (-edge, edge)  # no fan: all of it
    with pytest.raises(WedgeError, match="lay it under the centre"):
        _across((0.0, 900.0 / pitch), 0.0, pitch, WEDGE_LAYOUT, fan)


def test_the_shipped_reference_reading_is_the_twin_reference_scanners_reading_of_the_wedge() -> None:
    """`python -m cell.run.wedge` rewrites it; a change to the twin's physics or to the wedge shows here."""
    from cell.run.wedge import reference_reading
    from cell.vision_worker.models.shipped import reference_wedge

    doc = reference_reading()
    h, t = reference_wedge()
    assert np.abs(np.asarray(doc["log_he"]) - h).max() < 1e-5 and np.abs(np.asarray(doc["log_te"]) - t).max() < 1e-5


def test_steps_out_of_order_or_scans_without_the_wedge_are_refused_and_leave_the_file_as_it_was(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = CellConfig()
    out = tmp_path / "cal.npz"
    dark, open_ = tmp_path / "dark.lines", tmp_path / "open.lines"
    record_calibration_scan(cfg, dark, 2, "dark", 64)
    record_calibration_scan(cfg, open_, 2, "open", 600)

    assert calibrate_command(cfg, CalibrateOptions("flat", str(open_), str(out))) == 2  # no dark field yet
    assert "take the dark field first" in capsys.readouterr().err and not out.exists()
    assert calibrate_command(cfg, CalibrateOptions("dark", str(dark), str(out))) == 0
    with pytest.raises(ValueError, match="dark field only"):
        Calibration.load(out)  # what `cell vision --calibration` would read
    assert calibrate_command(cfg, CalibrateOptions("wedge", str(open_), str(out))) == 2
    assert "no flat field yet" in capsys.readouterr().err
    assert calibrate_command(cfg, CalibrateOptions("flat", str(open_), str(out))) == 0
    before = out.read_bytes()
    assert calibrate_command(cfg, CalibrateOptions("wedge", str(open_), str(out))) == 2
    assert "no wedge passed" in capsys.readouterr().err
    assert calibrate_command(cfg, CalibrateOptions("wedge", str(tmp_path / "none.lines"), str(out))) == 2
    assert out.read_bytes() == before and Calibration.load(out).material is None


def test_a_random_belt_is_not_read_as_a_wedge(tmp_path: Path) -> None:
    from cell.run.vision import record_twin
    from cell.vision_worker.wedge import WedgeError

    cfg = CellConfig()
    belt = tmp_path / "belt.lines"
    record_twin(cfg, belt, 6, 3)
    cal = tmp_path / "cal.npz"
    Calibration.load(belt.with_name(belt.name + ".calibration.npz")).save(cal)
    with pytest.raises(WedgeError):
        calibrate_step(cfg, CalibrateOptions("wedge", str(belt), str(cal)))


def test_the_file_records_each_step_and_keeps_the_wedges_map_through_the_next_dark_and_flat(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from datetime import UTC, datetime

    cfg = CellConfig()
    t0 = datetime.now(UTC).replace(microsecond=0)
    out = _calibrated(cfg, tmp_path, 3)
    first = Calibration.load(out)
    assert first.material is not None and [s.step for s in first.steps] == ["dark", "flat", "wedge"]
    wedge = first.last("wedge")
    assert wedge is not None and wedge.residual_levels is not None and wedge.residual_levels < 2.0
    assert all(t0 <= datetime.fromisoformat(s.taken_utc) <= datetime.now(UTC) for s in first.steps)
    assert [s.lines for s in first.steps[:2]] == [256, 256]

    dark, open_ = tmp_path / "dark.lines", tmp_path / "open.lines"  # the next shift: dark and flat again
    assert calibrate_command(cfg, CalibrateOptions("dark", str(dark), str(out))) == 0
    assert calibrate_command(cfg, CalibrateOptions("flat", str(open_), str(out))) == 0
    again = Calibration.load(out)
    assert again.material == first.material
    assert [s.step for s in again.steps] == ["dark", "flat", "wedge", "dark", "flat"]
    capsys.readouterr()
    assert calibrate_command(cfg, CalibrateOptions("show", None, str(out))) == 0
    shown = capsys.readouterr().out
    assert f"wedge: {wedge.taken_utc}" in shown and "map fitted to" in shown and "h ago" in shown

    # another detector's dark field starts the file again: its map and record are not this detector's
    assert calibrate_command(cfg, CalibrateOptions("dark", str(dark), str(out), detector_id="spare")) == 0
    assert "calibration replaced" in capsys.readouterr().out
    assert calibrate_command(cfg, CalibrateOptions("flat", str(open_), str(out))) == 0
    spare = Calibration.load(out)
    assert spare.detector_id == "spare" and spare.material is None
    assert [s.step for s in spare.steps] == ["dark", "flat"]
    # an unreadable file does not stop the dark field that starts it again
    out.write_bytes(b"not a calibration")
    assert calibrate_command(cfg, CalibrateOptions("show", None, str(out))) == 2
    assert calibrate_command(cfg, CalibrateOptions("dark", str(dark), str(out))) == 0
    assert "unreadable file replaced" in capsys.readouterr().out


def test_the_vision_worker_warns_at_start_when_the_flat_field_is_older_than_configured(
        caplog: pytest.LogCaptureFixture) -> None:
    from datetime import UTC, datetime, timedelta

    from cell.run.vision import _log_calibration
    from cell.vision_worker.acquisition import CalibrationStep

    ones = np.ones(8, np.float32)
    cal = Calibration("x", 0 * ones, 0 * ones, ones, ones, np.zeros(8, bool))
    hours_ago = (datetime.now(UTC) - timedelta(hours=30)).isoformat(timespec="seconds")
    old = replace(cal, steps=(CalibrationStep("dark", hours_ago, 512), CalibrationStep("flat", hours_ago, 512)))
    with caplog.at_level("INFO", logger="cell.vision"):
        _log_calibration(old, "cal.npz", 24.0)
    assert "30.0 h old" in caplog.text and "flat_max_age_h = 24 h" in caplog.text
    caplog.clear()
    with caplog.at_level("INFO", logger="cell.vision"):
        _log_calibration(old, "cal.npz", 48.0)
        assert not [r for r in caplog.records if r.levelname == "WARNING"]
        _log_calibration(cal, "cal.npz", 48.0)  # a file that does not say when
    assert "is not recorded" in caplog.text
    caplog.clear()
    garbled = replace(cal, steps=(CalibrationStep("flat", "yesterday", 512),
                                  CalibrationStep("flat", "2026-12-24T08:00", 1)))  # no UTC offset
    with caplog.at_level("INFO", logger="cell.vision"):
        _log_calibration(garbled, "cal.npz", 48.0)  # a time it cannot read: said, the worker starts
    assert "age unknown" in caplog.text and "is not recorded" in caplog.text


def test_a_calibration_taken_at_other_tube_or_threshold_settings_is_refused_until_taken_again(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Every step records the scanner's tube voltage and thresholds. After a tube change (160 → 130 kV) the
    wedge step refuses to fit onto the old flat field, and the vision worker refuses to start on the file
    (a flat field or map of another spectrum reads every device wrong); a flat taken again at the new
    settings, and the wedge after it, make the file good for them, and for them only."""
    from cell.run.vision import VisionOptions, vision_process
    from cell.vision_worker.acquisition import calibration_mismatches

    cfg = CellConfig()
    out = _calibrated(cfg, tmp_path, 5)
    first = Calibration.load(out)
    assert dict(first.last("flat").scanner) == {"tube_voltage_kv": 160.0, "te_threshold_kev": 10.0,  # type: ignore[union-attr]
                                                "he_threshold_kev": 60.0}
    assert calibration_mismatches(first, cfg.detector) == []
    serviced = _scanner(tube_voltage_kv=-30.0)
    moved = calibration_mismatches(first, serviced.detector)
    assert len(moved) == 2 and "tube_voltage_kv 160, [detector] says tube_voltage_kv 130" in moved[0]

    capsys.readouterr()
    assert calibrate_command(serviced, CalibrateOptions("show", None, str(out))) == 0
    assert "scanner at tube_voltage_kv 160" in capsys.readouterr().out
    wedge = tmp_path / "wedge.lines"
    record_calibration_scan(serviced, wedge, 5, "wedge")
    assert calibrate_command(serviced, CalibrateOptions("wedge", str(wedge), str(out))) == 2
    assert "take the flat field again" in capsys.readouterr().err
    assert Calibration.load(out).steps == first.steps  # the file as it was
    assert vision_process(serviced, VisionOptions(lines=str(tmp_path / "dark.lines"), calibration=str(out))) == 2
    assert "its flat was taken at tube_voltage_kv 160" in capsys.readouterr().err

    open_ = tmp_path / "open.lines"
    record_calibration_scan(serviced, open_, 5, "open", 256)
    assert calibrate_command(serviced, CalibrateOptions("flat", str(open_), str(out))) == 0
    moved = calibration_mismatches(Calibration.load(out), serviced.detector)
    assert len(moved) == 1 and moved[0].startswith("its wedge")  # the map is the old tube's still
    assert calibrate_command(serviced, CalibrateOptions("wedge", str(wedge), str(out))) == 0
    assert calibration_mismatches(Calibration.load(out), serviced.detector) == []
    assert len(calibration_mismatches(Calibration.load(out), cfg.detector)) == 2


def test_a_plate_built_off_its_nominal_thicknesses_calibrates_on_the_reading_of_its_certificate(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Sheets and plates are made to tolerances (here 3 % plastic, 4.5 % aluminium, 8 % steel, one draw): the
    shipped reading is the nominal plate's, so a scanner fitted onto it from such a plate is off by levels
    (measured 10.5 at most, 6.6 RMS on the wedge: refused). The reference reading of the plate as its
    certificate measures it (`python -m cell.run.wedge FILE --plate CERT`) brings it back to an exact plate's."""
    import json

    from cell.run.vision import record_command
    from cell.run.wedge import main as wedge_main
    from cell.run.wedge import plate_as_built

    steps = plate_as_built({"abs_pc": 0.03, "aluminium": 0.045, "steel": 0.08}, 2)
    cert = tmp_path / "plate.json"
    cert.write_text(json.dumps({"plate": "W-0002", "steps": steps}))
    other = _scanner(he_threshold_kev=10.0)
    out = tmp_path / "cal.npz"
    for step, scene in (("dark", "dark"), ("flat", "open"), ("wedge", "wedge")):
        lines = tmp_path / f"{scene}.lines"
        assert record_command(other, str(lines), 0, 11, 0.7, scene, 256, str(cert)) == 0
        if step != "wedge":
            assert calibrate_command(other, CalibrateOptions(step, str(lines), str(out))) == 0
    wedge = str(tmp_path / "wedge.lines")
    capsys.readouterr()
    assert calibrate_command(other, CalibrateOptions("wedge", wedge, str(out))) == 2
    assert "--reference" in capsys.readouterr().err and Calibration.load(out).material is None
    reference = tmp_path / "reference.json"
    assert wedge_main([str(reference), "--plate", str(cert)]) == 0
    assert json.loads(reference.read_text())["plate"] == "W-0002"
    assert calibrate_command(other, CalibrateOptions("wedge", wedge, str(out), reference=str(reference))) == 0
    cal = Calibration.load(out)
    assert cal.material is not None
    rh, rt = _logs(CellConfig(), HELD_OUT)
    oh, ot = _logs(other, HELD_OUT)
    mh, mt = cal.material.apply(oh.astype(np.float32), ot.astype(np.float32))
    assert max(np.abs(mh - rh).max(), np.abs(mt - rt).max()) * LEVELS_PER_LN < 0.5  # measured 0.06

    bad = [list(map(list, s)) for s in WEDGE_STEPS]
    bad[7][2][1] = 9.0  # steel 9 mm where the wedge has 1 mm: another plate
    cert.write_text(json.dumps({"plate": "W-0003", "steps": bad}))
    assert record_command(other, str(tmp_path / "x.lines"), 0, 11, 0.7, "wedge", 256, str(cert)) == 2
    assert "step 7" in capsys.readouterr().err


CERTIFIED = {  # a plate of polycarbonate, 6061 alloy and S235-like steel (decision 0038, "Left")
    "abs_pc": {"mass_percent": {"C16H14O3": 100.0}, "density_g_cm3": 1.20},
    "aluminium": {"mass_percent": {"Al": 97.2, "Mg": 1.0, "Si": 0.6, "Fe": 0.5, "Cu": 0.28, "Cr": 0.2, "Zn": 0.15,
                                   "Mn": 0.1}, "density_g_cm3": 2.70},
    "steel": {"mass_percent": {"Fe": 98.3, "Mn": 1.4, "C": 0.17, "Si": 0.13}, "density_g_cm3": 7.85},
}


def test_a_certified_material_attenuates_as_the_mixture_rule_of_its_elements_says() -> None:
    """The twin builds a certified plate of the certificate's compositions: each material's μ is ρ Σ wᵢ (μ/ρ)ᵢ
    over its elements' mass attenuation coefficients (xraydb's Elam tables, element by element: not the
    formula route the twin takes), and the nominal materials stay where the certificate names none."""
    import xraydb  # type: ignore[import-untyped]

    from cell.io.links.wedge import plate_materials
    from cell.sim.xray.materials import LIBRARY
    from cell.sim.xray.physics import attenuation_per_mm
    from cell.sim.xray.wedge import plate_library

    plate = Plate("W-1", WEDGE_STEPS, plate_materials({k: CERTIFIED[k] for k in ("aluminium", "steel")}))
    library = plate_library(plate)
    energy_kev = np.array([30.0, 60.0, 100.0])
    for name in ("aluminium", "steel"):
        cert = CERTIFIED[name]
        fractions = {el: w / 100.0 for el, w in cert["mass_percent"].items()}  # type: ignore[attr-defined]
        rule = cert["density_g_cm3"] * sum(w * xraydb.mu_elam(el, 1e3 * energy_kev) for el, w in fractions.items())
        got = attenuation_per_mm(library[name], energy_kev) * 10.0  # per cm
        assert np.allclose(got, rule, rtol=2e-3), (name, got, rule)
        assert not np.allclose(got, attenuation_per_mm(LIBRARY[name], energy_kev) * 10.0, rtol=5e-3)
    assert library["abs_pc"] == LIBRARY["abs_pc"] and plate_library(NOMINAL_PLATE) is LIBRARY


def test_a_plate_of_other_alloys_calibrates_on_the_reading_of_its_certified_compositions(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A plate of 6061, polycarbonate and S235 (each energy-dependently off the twin's pure aluminium, ABS/PC
    and iron, so no thickness can stand for it) scanned by a scanner 10 keV off: fitted onto the shipped
    reading (the nominal plate's) it carries other materials about 1.8 levels off; onto the reading of its
    certificate's compositions (`python -m cell.run.wedge FILE --plate CERT`), to an exact plate's 0.06. A
    certificate with a material the wedge lacks, percentages that do not add up, or a formula that is none is
    refused by `cell record` and `python -m cell.run.wedge`, saying which."""
    import json

    from cell.run.vision import record_command
    from cell.run.wedge import main as wedge_main

    cert = tmp_path / "plate.json"
    cert.write_text(json.dumps({"plate": "W-6061", "steps": WEDGE_STEPS, "materials": CERTIFIED}))
    other = _scanner(he_threshold_kev=10.0)
    out = tmp_path / "cal.npz"
    for step, scene in (("dark", "dark"), ("flat", "open"), ("wedge", "wedge")):
        lines = tmp_path / f"{scene}.lines"
        assert record_command(other, str(lines), 0, 11, 0.7, scene, 256, str(cert)) == 0
        if step != "wedge":
            assert calibrate_command(other, CalibrateOptions(step, str(lines), str(out))) == 0
    wedge = str(tmp_path / "wedge.lines")
    rh, rt = _logs(CellConfig(), HELD_OUT)
    oh, ot = _logs(other, HELD_OUT)

    def error_levels() -> float:
        cal = Calibration.load(out)
        assert cal.material is not None
        mh, mt = cal.material.apply(oh.astype(np.float32), ot.astype(np.float32))
        return float(max(np.abs(mh - rh).max(), np.abs(mt - rt).max()) * LEVELS_PER_LN)

    assert calibrate_command(other, CalibrateOptions("wedge", wedge, str(out))) == 0
    assert error_levels() > 1.0  # measured 1.75: the compositions, not the scanner
    reference = tmp_path / "reference.json"
    assert wedge_main([str(reference), "--plate", str(cert)]) == 0
    doc = json.loads(reference.read_text())
    assert doc["plate"] == "W-6061" and doc["materials"]["aluminium"]["density_g_cm3"] == 2.70
    assert calibrate_command(other, CalibrateOptions("wedge", wedge, str(out), reference=str(reference))) == 0
    assert error_levels() < 0.5  # measured 0.06

    for materials, says in (({"copper": CERTIFIED["aluminium"]}, "copper"),
                            ({"steel": {"mass_percent": {"Fe": 90.0}, "density_g_cm3": 7.85}}, "sum to 90"),
                            ({"steel": {"mass_percent": {"Fx": 100.0}, "density_g_cm3": 7.85}}, "material steel")):
        cert.write_text(json.dumps({"plate": "W-bad", "steps": WEDGE_STEPS, "materials": materials}))
        capsys.readouterr()
        assert record_command(other, str(tmp_path / "x.lines"), 0, 11, 0.7, "wedge", 256, str(cert)) == 2
        assert says in capsys.readouterr().err and not (tmp_path / "x.lines").exists()
        with pytest.raises(SystemExit):
            wedge_main([str(tmp_path / "r.json"), "--plate", str(cert)])
        assert says in capsys.readouterr().err
