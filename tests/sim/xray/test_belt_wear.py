"""Dirt and grooves on the belt against Beer–Lambert by hand (spekpy × xraydb) and the loop's geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
import xraydb  # type: ignore[import-untyped]

from cell.config import BeltConfig, CellConfig, DetectorConfig
from cell.sim.xray import materials as mt
from cell.sim.xray import physics as ph
from cell.sim.xray import scene as sc
from cell.sim.xray import stream as st
from cell.sim.xray.belt import BeltWear, Groove
from cell.sim.xray.devices import Part, Rect

WIDTH_MM = 40.0


@pytest.fixture(scope="module")
def spectrum() -> ph.TubeSpectrum:
    return ph.tube_spectrum()


def _ideal(n: int = 400) -> ph.DetectorSettings:
    return ph.DetectorSettings(n_pixels=n, n_dead_pixels=0, n_noisy_pixels=0, threshold_sigma_kev=0.0,
                               gain_sigma=0.0)


def _stream(spectrum: ph.TubeSpectrum, wear: BeltWear) -> st.XrayLineStream:
    s = _ideal()
    r = ph.build_response(spectrum, s, ph.ideal_pixel_map(s), tuple(mt.LIBRARY.values()))
    return st.XrayLineStream(sc.Scene((), WIDTH_MM), r, 0.1, 10.0, 1, wear=wear)


def test_a_groove_transmits_as_a_thinner_belt(spectrum: ph.TubeSpectrum) -> None:
    wear = BeltWear(1000.0, WIDTH_MM, (), (Groove((50.0, 20.0), 60.0, 4.0, 0.5, 0.0),))
    s = _stream(spectrum, wear)
    te, he = s.expected(495, 10)                     # rows at s ≈ 49.5–50.5 mm: inside the groove
    set1 = _ideal(1)
    thinner = ph.build_response(spectrum, set1, ph.ideal_pixel_map(set1), (mt.STEEL,), ph.BeltLayer(thickness_mm=1.5))
    te15, he15 = (float(v[0]) for v in ph.open_counts(thinner))
    assert float(te[5, 200]) == pytest.approx(te15, rel=2e-3)
    assert float(he[5, 200]) == pytest.approx(he15, rel=2e-3)
    assert float(te[5, 5]) == pytest.approx(float(s._open_te[5]), rel=1e-6)   # beside it: the whole belt
    assert float(te[5, 200]) > float(s._open_te[200]) * 1.01                  # brighter: less belt


def test_a_metal_fragment_attenuates_as_beer_lambert_through_the_spectrum(spectrum: ph.TubeSpectrum) -> None:
    flake = Part("fragment", "steel", Rect(3.0, 3.0), 0.3)
    s = _stream(spectrum, BeltWear(1000.0, WIDTH_MM, ((flake, (50.0, 20.0), 0.0),), ()))
    te, _ = s.expected(499, 2)
    e = spectrum.energy_kev
    absorbed = spectrum.fluence_per_mas_cm2 * (1.0 - np.exp(-np.asarray(xraydb.material_mu("CdTe", e * 1e3, 5.85))
                                                            * 0.075))
    belt = np.exp(-np.asarray(xraydb.material_mu("C2H3Cl", e * 1e3, 1.35)) * 0.2)
    steel = np.exp(-np.asarray(xraydb.material_mu("Fe", e * 1e3, 7.9)) * 0.03)
    above = e > 10.0
    want = float(np.sum((absorbed * belt * steel)[above]) / np.sum((absorbed * belt)[above]))
    assert float(te[0, 200]) / float(s._open_te[200]) == pytest.approx(want, rel=5e-3)


def test_the_marks_come_round_once_per_loop() -> None:
    flake = Part("fragment", "copper", Rect(2.0, 1.0), 0.2)
    wear = BeltWear(800.0, WIDTH_MM, ((flake, (799.5, 10.0), 0.3),), (Groove((30.0, 30.0), 100.0, 1.0, 0.2, 0.1),))
    first = wear.rasterise(0, 100, 0.4, 100)       # s 0–40 mm: the groove, and the flake's end across the seam
    again = wear.rasterise(2000, 100, 0.4, 100)    # one loop (800 mm) later
    assert set(first.path_mm) == set(again.path_mm) == {"copper", "belt_pvc"}
    for m in first.path_mm:
        np.testing.assert_array_equal(first.path_mm[m], again.path_mm[m])
    assert float(first.path_mm["belt_pvc"].min()) == pytest.approx(-0.2)
    assert float(first.path_mm["copper"][0].max()) == pytest.approx(0.2)   # the flake straddles u = 0


def test_a_worn_belt_has_its_densities_and_no_groove_deeper_than_the_belt() -> None:
    rng = np.random.default_rng(4)
    wear = BeltWear.draw(rng, 800.0, 8000.0, dirt_per_m2=200.0, scratches_per_m2=20.0)
    area = 0.8 * 8.0
    assert len(wear.dirt) == pytest.approx(200.0 * area, rel=4 * math.sqrt(200 * area) / (200 * area))
    assert len(wear.grooves) == pytest.approx(20.0 * area, rel=4 * math.sqrt(20 * area) / (20 * area))
    names = [p.name for p, _, _ in wear.dirt]
    assert names.count("dust") / len(names) == pytest.approx(0.60, abs=0.06)
    assert max(g.depth_mm for g in wear.grooves) <= 2.0
    with pytest.raises(ValueError):
        BeltWear(100.0, 800.0, (), (Groove((1.0, 1.0), 10.0, 1.0, 2.5, 0.0),))


def test_the_configuration_wears_the_belt_and_crossing_grooves_never_cut_through_it() -> None:
    plain = CellConfig(detector=DetectorConfig(active_width_mm=WIDTH_MM), belt=BeltConfig(width_mm=WIDTH_MM * 10))
    assert st.make_stream(sc.Scene((), WIDTH_MM), plain, 1).wear is None
    worn = CellConfig(detector=DetectorConfig(active_width_mm=WIDTH_MM),
                      belt=BeltConfig(width_mm=WIDTH_MM * 10, dirt_per_m2=50.0, scratches_per_m2=5.0))
    s = st.make_stream(sc.Scene((), WIDTH_MM), worn, 1)
    assert s.wear is not None and s.wear.loop_mm == 2 * worn.belt.length_mm
    deep = BeltWear(500.0, WIDTH_MM, (), tuple(Groove((50.0, 20.0), 40.0, 2.0, 1.5, a) for a in (0.0, 1.0)))
    assert float(deep.rasterise(100, 50, 0.4, 100).path_mm["belt_pvc"].min()) == pytest.approx(-2.0)


def test_a_drawn_scanner_with_a_low_threshold_renders_grooves_with_finite_counts() -> None:
    # A scanner drawn for training (decision 0025; this draw: TE 8.3 keV, threshold drift) has coarse bins
    # at 1.5-2 keV that nothing reaches through the belt. Their attenuation once came out of 0/0 and, under
    # a groove (a negative path of belt), overflowed exp: a blind set's render stopped with "lam value too
    # large". Dark bins now take the plain mean of their μ and exponents are clipped.
    from dataclasses import replace

    from cell.run.dataset import random_scanner

    cfg = random_scanner(CellConfig(), np.random.default_rng([5041, 7]))
    assert cfg.detector.te_threshold_kev < 8.5
    cfg = replace(cfg, belt=replace(cfg.belt, scratches_per_m2=400.0))
    stream = st.make_stream(sc.Scene((), cfg.belt.width_mm), cfg, 5041)
    r = stream.response
    assert r.bin_edges_kev[0] < 3.0 and np.isfinite(r.mu_per_mm).all()
    assert float(r.mu_per_mm.max()) < 3000.0  # copper at 1.6 keV: about 2500 /mm (xraydb)
    te, he = stream.render(0, 2000)  # 200 mm of worn belt, grooves among it
    assert te.max() > 0 and he.max() > 0
