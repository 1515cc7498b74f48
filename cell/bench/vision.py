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
from cell.run.vision import score_jobs, truth_records, twin_calibration, twin_scene
from cell.sim.xray.stream import scene_lines

DEVICES = 30  # devices on the twin's belt unless --devices says otherwise
RTF_TARGET = 8.0  # issue #20: eight times real time on two cores (2 before it)
LATENCY_P99_TARGET_MS = 600.0  # issue #20: a device's last line to its job



def bench_vision(cfg: CellConfig, devices: int = 30, seed: int = 77, backend: str | None = None) -> dict[str, Any]:
    """The whole worker path (acquisition → models → fusion → jobs) on the twin's lines, rendered first so
    the twin's own cost is not counted: (1) as fast as it goes, the real-time factor = lines per second over
    the binned line rate; (2) paced at the line rate, the latency from each battery device's last line to
    its job (wall clock)."""
    from cell.vision_worker.fusion import belt_position_mm
    from cell.vision_worker.inference import device_threshold, load_models
    from cell.vision_worker.models.regions import open_belt_skip
    from cell.vision_worker.pipeline import VisionPipeline
    from cell.vision_worker.worker import IDLE_SLEEP_S, MAX_LINES_PER_STEP

    scene = twin_scene(devices, seed)
    lines = list(scene_lines(scene, cfg, seed))
    cal = twin_calibration(cfg, seed)
    v = cfg.vision
    models = load_models(backend or v.backend, v.threads, v.score_threshold or None, skip=open_belt_skip(v),
                         precision=v.precision)
    thr = v.score_threshold or device_threshold()
    models.run(np.zeros((876, 2000, 3), dtype=np.uint8))  # warm up
    pipe = VisionPipeline(cfg, cal, models, score_threshold=thr)
    t0 = time.perf_counter()
    jobs: list[Job] = []
    for i in range(0, len(lines), MAX_LINES_PER_STEP):  # what a worker finds waiting when it is behind
        jobs += pipe.push_lines(lines[i:i + MAX_LINES_PER_STEP])
    jobs += pipe.finish()
    dt = time.perf_counter() - t0
    fast = pipe.stats
    pitch = cfg.detector.binned_pixel_mm
    line_rate = cfg.belt.speed_mm_s / pitch
    stages = _stages(pipe, fast.rows / line_rate)
    rtf = len(lines) / dt / line_rate
    truth = truth_records(scene)
    score = score_jobs(jobs, truth, cfg.belt.encoder_counts_per_mm)
    # paced: each line arrives at its time on the wall clock; the worker takes what has arrived whenever it
    # looks (after each block, or every 2 ms when idle); each job's latency after its device's last line
    pipe = VisionPipeline(cfg, cal, models, score_threshold=thr)
    period = 1.0 / line_rate
    latencies: list[float] = []
    start = time.perf_counter()
    i = 0
    while i < len(lines):
        due = min(len(lines), int((time.perf_counter() - start) / period) + 1)
        if due <= i:
            time.sleep(IDLE_SLEEP_S)
            continue
        block = lines[i:min(due, i + MAX_LINES_PER_STEP)]
        i += len(block)
        for job in pipe.push_lines(block):
            s, y = belt_position_mm(job, cfg.belt.encoder_counts_per_mm)
            dev = next((d for d in truth if d["box_mm"][0] <= s <= d["box_mm"][2]
                        and d["box_mm"][1] <= y <= d["box_mm"][3]), None)
            if dev is None:
                continue
            last = min(math.ceil(dev["box_mm"][2] / pitch), i - 1)
            latencies.append(1e3 * (time.perf_counter() - (start + last * period)))
    lat = np.asarray(latencies) if latencies else np.asarray([math.nan])
    return {"realtime_factor": rtf, "lines": len(lines), "seconds": dt, "lines_per_s": len(lines) / dt,
            "latency_p50_ms": float(np.percentile(lat, 50)), "latency_p99_ms": float(np.percentile(lat, 99)),
            "latency_max_ms": float(np.max(lat)), "jobs": len(jobs), "battery_devices": score.battery_devices,
            "found": score.found, "false_picks": score.false_picks, "centre_rms_mm": score.centre_rms_mm,
            "acquisition_us_per_line": 1e6 * fast.acquisition_s / max(fast.lines, 1),
            "pieces": fast.windows, "bands": fast.bands,
            "networks_saw_share": fast.seen_share,
            "stages_ms_per_belt_s": stages,
            "backend": backend or v.backend, "threads": v.threads, "devices": devices}


def _stages(pipe: Any, belt_s: float) -> dict[str, float]:
    """Milliseconds of CPU per second of belt (at the configured speed and line rate) per stage of the
    worker's path: a tenth of a percent of one core each."""
    acq, m = pipe.acquisition.stats, pipe.models.stats
    return {k: round(1e3 * v / max(belt_s, 1e-9), 2) for k, v in {
        "lines (checks, normalisation, binning, flat tracking)": pipe.stats.acquisition_s - acq.windows_s,
        "8-bit map and bands": acq.windows_s,
        "cutting (bands into pieces)": pipe.stats.cutting_s,
        "finding the parts": m.parts_s,
        "detector": m.detector_s,
        "segmenter": m.segmenter_s,
        "masks": m.masks_s,
        "decoding": m.decode_s,
        "verifier": m.verifier_s,
        "fusion": pipe.stats.fusion_s,
    }.items()}


def figures(cfg: CellConfig, options: BenchOptions) -> dict[str, Any]:
    """`cell bench vision`: :func:`bench_vision` on ``options.devices`` (default :data:`DEVICES`) devices of
    the belt ``options.seed``."""
    return bench_vision(cfg, devices=DEVICES if options.devices is None else options.devices, seed=options.seed)


def format_table(bv: dict[str, Any]) -> str:
    """The table `cell bench vision` prints, the real-time target beside the factor."""
    return "\n".join([
        f"vision worker on the twin's lines ({bv['devices']} devices, {bv['lines']} lines, "
        f"{bv['backend']} on {bv['threads']} threads)\n",
        f"real-time factor       {bv['realtime_factor']:6.2f}x   (target >= {RTF_TARGET:g}: "
        f"{'met' if bv['realtime_factor'] >= RTF_TARGET else 'NOT MET'})",
        f"latency last line->job p50 {bv['latency_p50_ms']:7.1f} ms   p99 {bv['latency_p99_ms']:7.1f} ms   "
        f"max {bv['latency_max_ms']:7.1f} ms   (target p99 <= {LATENCY_P99_TARGET_MS:g} ms: "
        f"{'met' if bv['latency_p99_ms'] <= LATENCY_P99_TARGET_MS else 'NOT MET'})",
        f"per stage              ms of CPU per second of belt ({bv['bands']} bands cut into {bv['pieces']} pieces; "
        f"the networks saw {100 * bv['networks_saw_share']:.0f} % of the belt)",
        *(f"  {name:54s} {ms:6.1f}" for name, ms in bv["stages_ms_per_belt_s"].items()),
        f"battery devices found  {bv['found']}/{bv['battery_devices']}, false picks {bv['false_picks']}, "
        f"centre error RMS {bv['centre_rms_mm']:.2f} mm",
    ])
