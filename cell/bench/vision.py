"""`cell bench vision`: the vision worker's whole path on the X-ray twin's lines: the real-time factor, and
the latency from a battery device's last line to its job."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from cell.bench import BenchOptions
from cell.config.schema import CellConfig
from cell.io.links.jobs import Job
from cell.run.vision import scene_lines, score_jobs, truth_records, twin_calibration, twin_scene

DEVICES = 30  # devices on the twin's belt unless --devices says otherwise


def bench_vision(cfg: CellConfig, devices: int = 30, seed: int = 77, backend: str | None = None) -> dict[str, Any]:
    """The whole worker path (acquisition → models → fusion → jobs) on the twin's lines, rendered first so
    the twin's own cost is not counted: (1) as fast as it goes, the real-time factor = lines per second over
    the binned line rate; (2) paced at the line rate, the latency from each battery device's last line to
    its job (wall clock)."""
    from cell.vision_worker.fusion import belt_position_mm
    from cell.vision_worker.inference import device_threshold, load_models
    from cell.vision_worker.models.regions import open_belt_skip
    from cell.vision_worker.pipeline import VisionPipeline

    scene = twin_scene(devices, seed)
    lines = list(scene_lines(scene, cfg, seed))
    cal = twin_calibration(cfg, seed)
    v = cfg.vision
    models = load_models(backend or v.backend, v.threads, v.score_threshold or None, skip=open_belt_skip(v))
    thr = v.score_threshold or device_threshold()
    models.run(np.zeros((876, 2000, 3), dtype=np.uint8))  # warm up
    pipe = VisionPipeline(cfg, cal, models, score_threshold=thr)
    t0 = time.perf_counter()
    jobs: list[Job] = []
    for line in lines:
        jobs += pipe.push(line)
    jobs += pipe.finish()
    dt = time.perf_counter() - t0
    pitch = cfg.detector.binned_pixel_mm
    line_rate = cfg.belt.speed_mm_s / pitch
    rtf = len(lines) / dt / line_rate
    truth = truth_records(scene)
    score = score_jobs(jobs, truth, cfg.belt.encoder_counts_per_mm)
    # paced: lines at the line rate on the wall clock, each job's latency after its device's last line
    pipe = VisionPipeline(cfg, cal, models, score_threshold=thr)
    period = 1.0 / line_rate
    pushed_at = np.zeros(len(lines))
    latencies: list[float] = []
    start = time.perf_counter()
    for i, line in enumerate(lines):
        delay = start + i * period - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        pushed_at[i] = time.perf_counter()
        for job in pipe.push(line):
            s, y = belt_position_mm(job, cfg.belt.encoder_counts_per_mm)
            dev = next((d for d in truth if d["box_mm"][0] <= s <= d["box_mm"][2]
                        and d["box_mm"][1] <= y <= d["box_mm"][3]), None)
            if dev is None:
                continue
            last = min(math.ceil(dev["box_mm"][2] / pitch), i)
            latencies.append(1e3 * (time.perf_counter() - pushed_at[last]))
    lat = np.asarray(latencies) if latencies else np.asarray([math.nan])
    return {"realtime_factor": rtf, "lines": len(lines), "seconds": dt, "lines_per_s": len(lines) / dt,
            "latency_p50_ms": float(np.percentile(lat, 50)), "latency_p99_ms": float(np.percentile(lat, 99)),
            "latency_max_ms": float(np.max(lat)), "jobs": len(jobs), "battery_devices": score.battery_devices,
            "found": score.found, "false_picks": score.false_picks, "centre_rms_mm": score.centre_rms_mm,
            "models_ms_per_window": 1e3 * pipe.stats.models_s / max(pipe.stats.windows, 1),
            "backend": backend or v.backend, "threads": v.threads, "devices": devices}


def figures(cfg: CellConfig, options: BenchOptions) -> dict[str, Any]:
    """`cell bench vision`: :func:`bench_vision` on ``options.devices`` (default :data:`DEVICES`) devices of
    the belt ``options.seed``."""
    return bench_vision(cfg, devices=DEVICES if options.devices is None else options.devices, seed=options.seed)


def format_table(bv: dict[str, Any]) -> str:
    """The table `cell bench vision` prints, the real-time target beside the factor."""
    return "\n".join([
        f"vision worker on the twin's lines ({bv['devices']} devices, {bv['lines']} lines, "
        f"{bv['backend']} on {bv['threads']} threads)\n",
        f"real-time factor       {bv['realtime_factor']:6.2f}x   (target >= 2, aim 4: "
        f"{'met' if bv['realtime_factor'] >= 2 else 'NOT MET'})",
        f"models per window      {bv['models_ms_per_window']:6.1f} ms",
        f"latency last line->job p50 {bv['latency_p50_ms']:7.1f} ms   p99 {bv['latency_p99_ms']:7.1f} ms   "
        f"max {bv['latency_max_ms']:7.1f} ms",
        f"battery devices found  {bv['found']}/{bv['battery_devices']}, false picks {bv['false_picks']}, "
        f"centre error RMS {bv['centre_rms_mm']:.2f} mm",
    ])
