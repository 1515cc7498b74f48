"""`cell bench xray`: binned lines per second the X-ray twin computes, and the vision worker's acquisition
takes, each against the detector's binned line rate (875 lines/s at 0.35 m/s).

``python -m cell.bench.xray`` measures the twin alone on a default and a dense scene.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from cell.bench import BenchOptions
from cell.config.schema import CellConfig
from cell.run.wedge import calibrate_twin
from cell.sim.xray.scene import Layout, random_scene
from cell.sim.xray.stream import make_stream
from cell.vision_worker.acquisition import acquisition_for


def measure_lines_per_s(n_devices: int = 60, seconds_of_belt: float = 8.0, seed: int = 1,
                        dense: bool = False) -> dict[str, float]:
    """Binned lines per second the twin computes (lines read one by one through ``advance``/``read``) on a
    default cell and a random scene (``dense``: devices 40–120 mm apart, 30 % touching, 10 % overlapping;
    otherwise 150–450 mm, 10 % and 5 %); the realtime factor is that over the detector's binned line rate."""
    config = CellConfig()
    layout = (Layout(pitch_mm=(40.0, 120.0), touching_probability=0.3, overlap_probability=0.1) if dense
              else Layout(touching_probability=0.1, overlap_probability=0.05))
    scene = random_scene(seed, n_devices, layout)
    stream = make_stream(scene, config, seed)
    speed = config.belt.speed_mm_s
    n = round(seconds_of_belt * stream.line_rate_hz(speed))
    start = 100.0  # skip the empty lead-in
    stream.advance(start, 0)
    while stream.read() is not None:
        pass
    t0 = time.perf_counter()
    t_ns = 0
    period_ns = round(1e9 * stream.pitch_mm / speed)
    got = 0
    for _ in range(n):
        t_ns += period_ns
        stream.advance_at_speed(speed, t_ns)
        got += stream.read() is not None
    dt = time.perf_counter() - t0
    rate = got / dt
    end = start + n * stream.pitch_mm
    probes = np.arange(start, end, 5.0)
    covered = float(np.mean([len(scene.devices_between(p, p + stream.pitch_mm)) > 0 for p in probes]))
    return {"lines": float(got), "seconds": dt, "lines_per_s": rate,
            "realtime_factor": rate / stream.line_rate_hz(speed), "fraction_of_lines_with_devices": covered}


def measure_acquisition(cfg: CellConfig, n_lines: int = 4000, seed: int = 2) -> dict[str, float]:
    """Binned lines per second through the acquisition (check, normalise, repair, window, 8 bits), on lines the
    twin rendered beforehand; the realtime factor is that over the detector's binned line rate."""
    scene = random_scene(seed, 30)
    stream = make_stream(scene, cfg, seed, binned=True)
    te, he = stream.render(0, n_lines)
    acq = acquisition_for(cfg, calibrate_twin(cfg, seed), binning=1)
    t0 = time.perf_counter()
    for k in range(n_lines):
        acq.push(he[k], te[k], k, stream.encoder_count_of(k), 0)
    dt = time.perf_counter() - t0
    rate = n_lines / dt
    line_rate = cfg.belt.speed_mm_s / stream.pitch_mm
    return {"lines_per_s": rate, "realtime_factor": rate / line_rate, "windows": float(acq.stats.windows)}


def figures(cfg: CellConfig, options: BenchOptions) -> dict[str, Any]:
    """`cell bench xray`: :func:`measure_lines_per_s` (on a default cell) and :func:`measure_acquisition`
    (on ``cfg``); it takes no options."""
    twin = measure_lines_per_s()
    acq = measure_acquisition(cfg)
    return {"twin_realtime_factor": twin["realtime_factor"], "twin_lines_per_s": twin["lines_per_s"],
            "acquisition_realtime_factor": acq["realtime_factor"], "acquisition_lines_per_s": acq["lines_per_s"]}


def format_table(f: dict[str, Any]) -> str:
    """The table `cell bench xray` prints, the targets beside the factors."""
    twin, acq = f["twin_realtime_factor"], f["acquisition_realtime_factor"]
    return "\n".join([
        "X-ray benchmark (binned mode: 2000 px, 875 lines/s at 0.35 m/s)\n",
        f"twin          {f['twin_lines_per_s']:8.0f} lines/s  {twin:5.2f}x real time "
        f"(target >= 2: {'met' if twin >= 2 else 'NOT MET'})",
        f"acquisition   {f['acquisition_lines_per_s']:8.0f} lines/s  {acq:5.2f}x real time "
        f"(target >= 10: {'met' if acq >= 10 else 'NOT MET'})",
    ])


if __name__ == "__main__":  # pragma: no cover - a measurement, run by hand
    for dense in (False, True):
        print("dense scene:" if dense else "default scene:")
        for key, value in measure_lines_per_s(dense=dense).items():
            print(f"  {key}: {value:.3f}")
