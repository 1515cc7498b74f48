"""The twin's line stream: tags that follow the belt, counts that follow the physics, binning as documented."""

from __future__ import annotations

import numpy as np
import pytest

from cell.config import CellConfig, DetectorConfig
from cell.cyclic.clock import SimClock
from cell.io.links.lines import Line, LineSource
from cell.sim.xray import devices as dv
from cell.sim.xray import physics as ph
from cell.sim.xray import scene as sc
from cell.sim.xray import stream as st

WIDTH_MM = 200.0  # a narrow detector (2000 native px, 500 binned) keeps the tests quick
CONFIG = CellConfig(detector=DetectorConfig(active_width_mm=WIDTH_MM))


@pytest.fixture(scope="module")
def spectrum() -> ph.TubeSpectrum:
    return ph.tube_spectrum()


@pytest.fixture(scope="module")
def phone_scene() -> sc.Scene:
    phone = dv.generate_device("phone", np.random.default_rng(4))
    return sc.device_scene([(phone, (100.0, 100.0), 0.0)], WIDTH_MM)


def _stream(scene: sc.Scene, spectrum: ph.TubeSpectrum, binned: bool = True, **kw: int) -> st.XrayLineStream:
    return st.make_stream(scene, CONFIG, 3, binned=binned, spectrum=spectrum, **kw)


def test_lines_are_uint16_of_the_detector_width_native_and_binned(phone_scene: sc.Scene,
                                                                    spectrum: ph.TubeSpectrum) -> None:
    for binned, n_px, pitch in ((True, 500, 0.4), (False, 2000, 0.1)):
        stream = _stream(phone_scene, spectrum, binned)
        assert stream.n_pixels == n_px and stream.pitch_mm == pytest.approx(pitch)
        assert stream.advance(100.0, 1_000_000) == round(100.0 / pitch)
        source: LineSource = stream
        line = source.read()
        assert isinstance(line, Line)
        assert line.te.dtype == np.uint16 and line.he.dtype == np.uint16
        assert line.te.shape == line.he.shape == (n_px,) and line.n_pixels == n_px
    assert stream.line_rate_hz(350.0) == pytest.approx(3500.0)
    assert _stream(phone_scene, spectrum).line_rate_hz(350.0) == pytest.approx(875.0)


@pytest.mark.parametrize(("binned", "counts_per_line"), [(True, 4), (False, 1)])
def test_encoder_counts_and_indices_advance_with_belt_travel(phone_scene: sc.Scene, spectrum: ph.TubeSpectrum,
                                                             binned: bool, counts_per_line: int) -> None:
    stream = _stream(phone_scene, spectrum, binned, start_encoder_count=1000, start_ns=5_000)
    rng = np.random.default_rng(0)
    travel, t_ns, lines = 0.0, 5_000, []
    for _ in range(200):
        step = float(rng.choice([0.0, rng.uniform(0.0, 0.05), rng.uniform(0.0, 3.0)]))
        t_ns += int(rng.integers(1, 2_000_000))
        travel += step
        stream.advance(step, t_ns)
        while (line := stream.read()) is not None:
            lines.append(line)
    assert len(lines) == int(travel / stream.pitch_mm + 1e-9) == stream.lines_completed
    assert [ln.line_index for ln in lines] == list(range(len(lines)))
    assert [ln.encoder_count for ln in lines] == [1000 + counts_per_line * (i + 1) for i in range(len(lines))]
    times = np.array([ln.t_ns for ln in lines])
    assert np.all(np.diff(times) >= 0) and times[0] > 5_000 and times[-1] <= t_ns


def test_a_stopped_belt_yields_no_lines_and_a_reversing_one_none_until_it_is_back(
        phone_scene: sc.Scene, spectrum: ph.TubeSpectrum) -> None:
    stream = _stream(phone_scene, spectrum)
    stream.advance(2.0, 1_000)
    assert stream.lines_completed == 5
    for t in range(2_000, 50_000, 1_000):
        assert stream.advance(0.0, t) == 0
        assert stream.advance_at_speed(0.0, t + 500) == 0
    stream.advance(-3.0, 60_000)  # back 3 mm
    assert stream.advance(3.0, 70_000) == 0  # back where it had been: nothing new yet
    assert stream.advance(0.4, 80_000) == 1
    assert [ln.line_index for ln in iter(stream.read, None)] == list(range(6))


def test_line_times_follow_belt_speed_and_pacing_keeps_the_line_rate(phone_scene: sc.Scene,
                                                                     spectrum: ph.TubeSpectrum) -> None:
    stream = _stream(phone_scene, spectrum)
    stream.advance(4.0, 1_000_000_000)  # 10 lines in one second: a line every 0.1 s, at the end of each
    assert [ln.t_ns for ln in iter(stream.read, None)] == [100_000_000 * (i + 1) for i in range(10)]
    clock = SimClock(start_ns=2_000_000_000)
    paced = list(st.paced_lines(stream, clock, 350.0, 50))
    period = 1e9 * 0.4 / 350.0
    assert [ln.line_index for ln in paced] == list(range(10, 60))
    assert np.allclose(np.diff([ln.t_ns for ln in paced]), period, atol=1.0)
    assert clock.now_ns() == paced[-1].t_ns


def test_read_and_render_give_the_same_counts_however_the_belt_moved(phone_scene: sc.Scene,
                                                                     spectrum: ph.TubeSpectrum) -> None:
    te, he = _stream(phone_scene, spectrum).render(0, 300)
    stream = _stream(phone_scene, spectrum, block_lines=64)
    rng = np.random.default_rng(1)
    got: list[Line] = []
    t = 0
    while len(got) < 300:
        t += 1000
        stream.advance(float(rng.uniform(0.0, 7.0)), t)
        got.extend(iter(stream.read, None))
    assert np.array_equal(np.stack([ln.te for ln in got[:300]]), te)
    assert np.array_equal(np.stack([ln.he for ln in got[:300]]), he)
    assert not np.array_equal(st.make_stream(phone_scene, CONFIG, 4, spectrum=spectrum).render(0, 300)[0], te)


def test_lines_rendered_ahead_in_two_workers_are_the_lines_rendered_as_the_belt_runs(
        phone_scene: sc.Scene, spectrum: ph.TubeSpectrum) -> None:
    live = _stream(phone_scene, spectrum)
    ahead = _stream(phone_scene, spectrum)
    ahead.prerender(200, workers=2)  # four blocks of 64: two per worker; the lines past them come as usual
    assert ahead.lines_ahead == 256
    for s in (live, ahead):
        s.advance(350.0 * 0.4, 10**9)  # 350 lines, the last 94 past the rendered ones
    got = [list(iter(s.read, None)) for s in (live, ahead)]
    assert len(got[0]) == len(got[1]) == 350
    for a, b in zip(*got, strict=True):
        assert np.array_equal(a.te, b.te) and np.array_equal(a.he, b.he)
        assert (a.line_index, a.encoder_count, a.t_ns) == (b.line_index, b.encoder_count, b.t_ns)


def test_batteries_pcbs_and_screws_attenuate_more_than_housing_only(phone_scene: sc.Scene,
                                                                    spectrum: ph.TubeSpectrum) -> None:
    stream = _stream(phone_scene, spectrum)
    box = phone_scene.devices[0].box_mm
    first, n = int(box[0] / 0.4), int((box[2] - box[0]) / 0.4)
    te, he = (c.astype(np.float64) for c in stream.render(first, n))
    path = stream.path_mm(first, n)
    col = {m.name: k for k, m in enumerate(stream.response.materials)}
    good = ~stream.response.dead[None, :]
    battery = (path[..., col["li_ion_pouch"]] > 0) & good
    heavy = sum(path[..., col[m]] for m in ("fr4", "li_ion_pouch", "steel", "ndfeb", "copper"))
    housing = (path.sum(axis=-1) > 0) & (heavy < 0.05) & good
    pcb = (path[..., col["fr4"]] > 0.5) & (path[..., col["li_ion_pouch"]] == 0) & (
        path[..., col["steel"]] == 0) & (path[..., col["ndfeb"]] == 0) & good
    screw = (path[..., col["steel"]] >= 2.0) & good
    assert min(battery.sum(), housing.sum(), pcb.sum(), screw.sum()) > 10
    te0, he0 = ph.open_counts(stream.response)
    for counts, open_beam in ((te, te0), (he, he0)):
        t = counts / open_beam[None, :]
        assert t[housing].mean() < 0.97  # the housing attenuates a little …
        assert t[battery].mean() < 0.8 * t[housing].mean()  # … a 3–5.5 mm pouch far more
        assert t[pcb].mean() < 0.95 * t[housing].mean()
        assert t[screw].mean() < t[pcb].mean()


def test_binned_expected_counts_are_the_binned_native_ones_where_the_path_is_uniform(
        spectrum: ph.TubeSpectrum) -> None:
    slab = dv.Device("bracket", (dv.Part("plate", "aluminium", dv.Rect(80.0, 60.0), 2.0),
                                 dv.Part("plate", "steel", dv.Rect(40.0, 20.0), 1.0)), ())
    scene = sc.device_scene([(slab, (60.0, 100.0), 0.0)], WIDTH_MM)  # edges on the 0.4 mm grid
    native = _stream(scene, spectrum, binned=False)
    binned = _stream(scene, spectrum, binned=True)
    n = 300  # binned lines: 120 mm of belt
    te_n, he_n = native.expected(0, 4 * n)
    te_b, he_b = binned.expected(0, n)
    for fine, coarse in ((te_n, te_b), (he_n, he_b)):
        summed = fine.astype(np.float64).reshape(n, 4, -1, 4).sum(axis=(1, 3))
        assert np.allclose(coarse, summed, rtol=2e-5)
    assert te_b.min() < 0.5 * te_b.max()  # the slab is in there
    # the counts: Poisson about those means, as the sum of 16 native counts would be
    c_te, _ = binned.render(0, n)
    open_rows = slice(0, 40)  # 16 mm of open belt before the slab
    lam = te_b[open_rows].astype(np.float64)
    ok = ~binned.response.noisy & ~binned.response.dead
    z = (c_te[open_rows].astype(np.float64) - lam) / np.sqrt(lam)
    assert abs(z[:, ok].mean()) < 0.02 and z[:, ok].std() == pytest.approx(1.0, abs=0.03)
    nb_te, nb_he = st.bin_counts(*native.render(0, 4 * n), 4)
    assert nb_te.dtype == np.uint16 and nb_te.shape == c_te.shape
    assert np.all(nb_he <= nb_te)


def test_bin_counts_sums_each_4x4_block_exactly() -> None:
    rng = np.random.default_rng(2)
    te = rng.integers(0, 4000, size=(8, 12)).astype(np.uint16)
    he = (te // 2).astype(np.uint16)
    b_te, b_he = st.bin_counts(te, he, 4)
    assert b_te.shape == (2, 3)
    assert int(b_te[1, 2]) == int(te[4:8, 8:12].astype(np.int64).sum())
    assert int(b_he[0, 0]) == int(he[0:4, 0:4].astype(np.int64).sum())
    big = np.full((4, 4), 60000, dtype=np.uint16)
    assert st.bin_counts(big, big, 4)[0][0, 0] == ph.COUNT_MAX  # clipped, never wrapped
    with pytest.raises(ValueError, match="bin"):
        st.bin_counts(te[:6], he[:6], 4)


def test_binned_open_beam_fits_16_bits_and_a_brighter_detector_is_refused(phone_scene: sc.Scene,
                                                                         spectrum: ph.TubeSpectrum) -> None:
    stream = _stream(phone_scene, spectrum)
    te0, _ = ph.open_counts(stream.response)
    assert 25000.0 < float(np.median(te0)) < st.BINNED_OPEN_BEAM_LIMIT  # 16 × 2000 × belt
    bright = ph.DetectorSettings(n_pixels=2000, open_beam_counts_te=5000.0)
    with pytest.raises(ValueError, match="open beam"):
        st.make_stream(phone_scene, CONFIG, 3, spectrum=spectrum, detector=bright)


def test_a_scene_material_missing_from_the_response_is_refused(phone_scene: sc.Scene,
                                                                spectrum: ph.TubeSpectrum) -> None:
    settings = ph.DetectorSettings(n_pixels=500)
    response = ph.build_response(spectrum, settings, ph.ideal_pixel_map(settings), (ph.CDTE,))
    with pytest.raises(ValueError, match="lacks materials"):
        st.XrayLineStream(phone_scene, response, 0.4, 10.0, 1)
