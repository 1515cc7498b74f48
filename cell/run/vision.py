"""Wiring of the vision worker, the CLI layer's part (it may import ``cell.sim``; DESIGN.md §2).

- :func:`record_twin`, :func:`record_command` — `cell record`: the twin's lines of a random belt to a line
  file, with the detector's calibration beside it and the belt's truth in the file's metadata (for
  regression runs).
- :func:`score_jobs` — jobs against the truth: which battery devices got exactly one job, which
  battery-free devices got one, how far the job centres are from the devices' centres.
- :func:`open_source`, :func:`worker_main`, :func:`vision_process` — `cell vision`: the worker process on a line ring, a
  recorded file or the twin paced in real time, writing to the job ring, the WebSocket link and/or a
  JSON-lines file.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import math
import os
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from cell.config import CellConfig
from cell.io.links.jobs import Job
from cell.io.links.lines import Line, LineSource
from cell.ledger.store import LedgerError

log = logging.getLogger("cell.vision")

# The worker shares its host with the real-time controller: torch's OpenMP threads (the verifier) sleep
# while they wait instead of spinning (set before torch is first imported, which is lazy here).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


# --- the twin's lines ------------------------------------------------------------------------------------
def twin_scene(devices: int, seed: int, battery_share: float = 0.7, pitch_mm: tuple[float, float] = (150.0, 450.0)
               ) -> Any:
    """A random belt of ``devices`` devices (the X-ray twin's scene); ReservedSeedError (a ValueError) for a
    seed reserved for the blind evaluation (decision 0019)."""
    from cell.sim.xray.scene import Layout, random_scene
    from cell.vision_worker.blind import refuse_reserved

    refuse_reserved(seed, "a twin belt")
    return random_scene(seed, devices, Layout(pitch_mm=pitch_mm), battery_fraction=battery_share)


def truth_records(scene: Any) -> list[dict[str, Any]]:
    """The scene's devices as JSON-able records (scene frame s, y in mm)."""
    return [{"device_id": d.device_id, "kind": d.kind, "contains_battery": d.contains_battery,
             "centre_mm": list(d.centre_mm), "box_mm": list(d.box_mm), "angle_rad": d.angle_rad}
            for d in scene.truth()]


def twin_calibration(cfg: CellConfig, seed: int) -> Any:
    """The calibration of the twin detector drawn from ``seed`` (dark: source off; flat: empty belt; with
    ``[vision] material_calibration`` the wedge's map, its step unrecorded), recorded as taken ``[detector]
    flat_field_age_h`` before now: when the twin's first line comes, its flat field is as old as its drift
    says."""
    from datetime import UTC, datetime, timedelta

    from cell.run.wedge import calibrate_twin
    from cell.vision_worker.acquisition import CalibrationStep, scanner_settings

    lines = 256
    cal = calibrate_twin(cfg, seed, lines)
    at = datetime.now(UTC) - timedelta(hours=cfg.detector.flat_field_age_h)
    return replace(cal, steps=tuple(CalibrationStep.taken(step, lines, at=at, scanner=scanner_settings(cfg.detector))
                                    for step in ("dark", "flat")))


def record_command(cfg: CellConfig, out: str, devices: int, seed: int, battery_share: float,
                   scene: str = "belt", count: int = 512, plate: str | None = None) -> int:
    """`cell record`: :func:`record_twin` (``scene`` "belt") or :func:`record_calibration_scan` (a
    calibration scene of :mod:`cell.run.wedge`; the wedge built as the certificate ``plate`` says, if
    given), and one line saying what it wrote; 2 for a seed reserved for the blind evaluation or a file that
    is no plate's certificate (said on stderr)."""
    from cell.io.links.wedge import NOMINAL_PLATE, load_plate
    from cell.vision_worker.blind import refusal

    why = refusal(seed, "cell record")
    if why:
        print(why, file=sys.stderr)
        return 2
    if scene != "belt":
        try:
            n = record_calibration_scan(cfg, out, seed, scene, count, load_plate(plate) if plate else NOMINAL_PLATE)
        except ValueError as exc:
            print(f"cell record: {exc}", file=sys.stderr)
            return 2
        print(f"{n} lines of the twin scanner (seed {seed}) over the {scene} scene -> {out}")
        return 0
    r = record_twin(cfg, out, devices, seed, battery_share)
    print(f"{r['lines']} lines of {r['devices']} devices -> {r['out']} (calibration {r['calibration']})")
    return 0


def record_calibration_scan(cfg: CellConfig, out: str | Path, seed: int, scene: str, count: int = 512,
                            plate: Any = None) -> int:
    """Write the twin scanner's lines over a calibration ``scene`` (dark, open, wedge:
    :func:`cell.run.wedge.calibration_lines`; the wedge ``plate`` as built, None: the nominal plate) to
    ``out``, with no calibration beside them (what ``cell calibrate`` makes of them); the number of lines.
    ValueError (before anything is written) for a certified formula the physics cannot read."""
    from cell.io.links.linefile import LineFileWriter
    from cell.run.wedge import calibration_lines

    pixels = cfg.detector.binned_pixels
    meta = {"source": "twin", "seed": seed, "scene": scene, "detector_id": f"twin-{seed}",
            "pitch_mm": cfg.detector.binned_pixel_mm, "counts_per_mm": cfg.belt.encoder_counts_per_mm}
    lines = calibration_lines(cfg, seed, scene, count, **({} if plate is None else {"plate": plate}))
    first = next(lines, None)  # the plate's materials are checked here, before the file is opened
    with LineFileWriter(out, pixels, meta) as w:
        for line in itertools.chain(() if first is None else (first,), lines):
            w.write(line)
        return w.lines


def record_twin(cfg: CellConfig, out: str | Path, devices: int, seed: int,
                battery_share: float = 0.7) -> dict[str, Any]:
    """Write the lines of a random belt to ``out`` and its calibration to ``out`` + ``.calibration.npz``."""
    from cell.io.links.linefile import LineFileWriter

    out = Path(out)
    scene = twin_scene(devices, seed, battery_share)
    cal_path = out.with_name(out.name + ".calibration.npz")
    twin_calibration(cfg, seed).save(cal_path)
    meta = {"source": "twin", "seed": seed, "devices": devices, "battery_share": battery_share,
            "calibration": cal_path.name, "truth": truth_records(scene),
            "pitch_mm": cfg.detector.binned_pixel_mm, "counts_per_mm": cfg.belt.encoder_counts_per_mm}
    pixels = cfg.detector.binned_pixels
    from cell.sim.xray.stream import scene_lines

    with LineFileWriter(out, pixels, meta) as w:
        for line in scene_lines(scene, cfg, seed):
            w.write(line)
        lines = w.lines
    return {"out": str(out), "lines": lines, "devices": devices, "calibration": str(cal_path)}


# --- scoring ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class JobScore:
    """Jobs against the truth."""

    battery_devices: int
    battery_free_devices: int
    found: int  # battery devices with at least one job
    doubled: int  # battery or battery-free devices with more than one job
    false_picks: int  # battery-free devices with a job
    unmatched_jobs: int  # jobs on no device
    centre_rms_mm: float
    missed_ids: tuple[int, ...]

    def as_dict(self) -> dict[str, Any]:
        """JSON-able figures."""
        return {**self.__dict__, "missed_ids": list(self.missed_ids)}


def score_jobs(jobs: Sequence[Job], truth: Sequence[dict[str, Any]], counts_per_mm: float) -> JobScore:
    """Match each job to the device whose box holds its belt position (the nearest centre if several)."""
    from cell.vision_worker import belt_position_mm

    hits: dict[int, int] = {}
    errors: list[float] = []
    unmatched = 0
    for job in jobs:
        s, y = belt_position_mm(job, counts_per_mm)
        best: tuple[float, dict[str, Any]] | None = None
        for d in truth:
            b = d["box_mm"]
            if b[0] <= s <= b[2] and b[1] <= y <= b[3]:
                dist = math.hypot(s - d["centre_mm"][0], y - d["centre_mm"][1])
                if best is None or dist < best[0]:
                    best = (dist, d)
        if best is None:
            unmatched += 1
            continue
        hits[best[1]["device_id"]] = hits.get(best[1]["device_id"], 0) + 1
        errors.append(best[0])
    bat = [d for d in truth if d["contains_battery"]]
    free = [d for d in truth if not d["contains_battery"]]
    return JobScore(len(bat), len(free), sum(1 for d in bat if d["device_id"] in hits),
                    sum(1 for n in hits.values() if n > 1), sum(1 for d in free if d["device_id"] in hits),
                    unmatched, float(np.sqrt(np.mean(np.square(errors)))) if errors else 0.0,
                    tuple(d["device_id"] for d in bat if d["device_id"] not in hits))


# --- the worker process ----------------------------------------------------------------------------------
class PacedTwinSource:
    """The twin's lines at the line rate of the belt, on the wall clock (for `cell vision --lines twin`)."""

    def __init__(self, lines: Any, line_period_ns: int, clock: Any = time.monotonic_ns) -> None:
        self._lines = iter(lines)
        self._period = line_period_ns
        self._clock = clock
        self._t0: int | None = None
        self._n = 0
        self.ended = False

    def read(self) -> Line | None:
        """The next line once the belt has reached it (None before, and at the end)."""
        now = self._clock()
        if self._t0 is None:
            self._t0 = now
        if self.ended or now < self._t0 + self._n * self._period:
            return None
        line = next(self._lines, None)
        if line is None:
            self.ended = True
            return None
        self._n += 1
        return Line(line.he, line.te, line.line_index, line.encoder_count, self._t0 + self._n * self._period)


def open_source(spec: str, cfg: CellConfig, *, devices: int = 30, seed: int = 1, paced: bool = True
                ) -> tuple[LineSource, Any, dict[str, Any], Any]:
    """The line source ``spec`` names — ``shm:NAME`` (a line ring), ``twin`` or a recorded file — with its
    calibration (or None when it must come from elsewhere), its metadata and the ring reader (or None)."""
    from cell.vision_worker import Calibration

    if spec.startswith("shm:"):
        from cell.io.links.linering import LineRingReader

        reader = LineRingReader.attach(spec[4:])
        return reader, None, {}, reader
    if spec == "twin":
        scene = twin_scene(devices, seed)
        period = round(1e9 * cfg.detector.binned_pixel_mm / cfg.belt.speed_mm_s)
        from cell.sim.xray.stream import scene_lines

        lines = scene_lines(scene, cfg, seed)
        src: LineSource = PacedTwinSource(lines, period) if paced else _IterSource(lines)
        return src, twin_calibration(cfg, seed), {"truth": truth_records(scene), "seed": seed}, None
    from cell.io.links.linefile import LineFileReader

    f = LineFileReader(spec)
    cal = None
    if "calibration" in f.metadata:
        cal = Calibration.load(Path(spec).with_name(f.metadata["calibration"]))
    return f, cal, f.metadata, None


class _IterSource:
    def __init__(self, lines: Any) -> None:
        self._it = iter(lines)

    def read(self) -> Line | None:
        return next(self._it, None)


JOB_RING_WAIT_S = 300.0  # how long `cell vision --jobs NAME` waits for the controller to make the job ring


def _attach_when_made(name: str, wait_s: float, stop: threading.Event | None) -> Any:
    """The job ring ``name`` once its owner (the controller, `cell run --jobs NAME`) has made it and written
    its header; waits up to ``wait_s`` (FileNotFoundError after that), saying once that it waits."""
    from cell.io.links.jobqueue import JobProducer, RingNotReadyError

    deadline = time.monotonic() + wait_s
    said = False
    while True:
        try:
            return JobProducer.attach(name)
        except (FileNotFoundError, RingNotReadyError):  # not made yet, or made and its header not written yet
            if time.monotonic() >= deadline or (stop is not None and stop.is_set()):
                raise FileNotFoundError(f"no job ring {name!r} after {wait_s:.0f} s: start the controller "
                                        f"(`cell run --iface IF --jobs {name}`)") from None
            if not said:
                log.info("models loaded; waiting for the job ring %s (the controller makes it)", name)
                said = True
            time.sleep(0.1)


@dataclass(frozen=True)
class VisionOptions:
    """What `cell vision` reads and writes (the keywords of :func:`worker_main`)."""

    lines: str  # shm:NAME, twin or a recorded file
    jobs: str | None = None
    calibration: str | None = None
    jobs_out: str | None = None
    link: bool = False
    backend: str | None = None
    until_end: bool | None = None  # None: the source's own (a file ends, a ring does not)
    stats: str | None = None
    devices: int = 30
    seed: int = 1
    create_jobs: bool = False
    samples: str | None = None
    ledger: str | None = None  # where the worker's device decisions go (None: [ledger] url, if set)
    run_id: str | None = None  # the run they belong to (None: a new id)


def vision_process(cfg: CellConfig, opts: VisionOptions) -> int:
    """`cell vision`: :func:`worker_main` with the process's logging set up, then one line of its figures
    (and one of its score where the source knows the truth); 2 when the source or the calibration cannot
    be opened (said on stderr)."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        out = worker_main(cfg, **asdict(opts))
    except (ValueError, FileNotFoundError, LedgerError) as exc:
        print(f"cell vision: {exc}", file=sys.stderr)
        return 2
    w = out["worker"]
    print(f"{w['lines']} lines, {out['pipeline']['windows']} pieces, {w['jobs_sent']} jobs sent, "
          f"{w['overflows']} overflows, {w['lost_jobs']} lost")
    if "score" in out:
        sc = out["score"]
        print(f"against the truth: {sc['found']}/{sc['battery_devices']} battery devices with a job, "
              f"{sc['doubled']} doubled, {sc['false_picks']} battery-free picked, centre RMS "
              f"{sc['centre_rms_mm']:.2f} mm")
    return 0


def _log_calibration(cal: Any, path: str | None, max_age_h: float) -> None:
    """Log what the calibration holds (``cell calibrate show``) and warn when its flat field is older than
    ``max_age_h`` (0: never) or its age is not recorded."""
    from datetime import UTC, datetime

    from cell.vision_worker.acquisition import describe_calibration

    now = datetime.now(UTC)
    log.info("calibration %s: %s", path or "of the source", "; ".join(describe_calibration(cal, now)))
    flat = cal.last("flat")
    if path and max_age_h > 0:
        try:
            age = flat.age_h(now) if flat is not None else None
        except ValueError:
            age = None
        if age is None:
            log.warning("calibration %s: when its flat field was taken is not recorded ([vision] flat_max_age_h "
                        "= %g h): take it with `cell calibrate dark` and `flat`", path, max_age_h)
        elif age > max_age_h:
            log.warning("calibration %s: its flat field is %.1f h old, more than [vision] flat_max_age_h = %g h: "
                        "take it again (`cell calibrate dark`, then `flat`)", path, age, max_age_h)


def worker_main(cfg: CellConfig, *, lines: str, jobs: str | None, calibration: str | None = None,
                jobs_out: str | None = None, link: bool = False, link_token: str | None = None,
                backend: str | None = None, until_end: bool | None = None, stats: str | None = None,
                devices: int = 30, seed: int = 1, create_jobs: bool = False,
                stop: threading.Event | None = None, samples: str | None = None, ledger: str | None = None,
                run_id: str | None = None) -> dict[str, Any]:
    """`cell vision`: run the worker (see the module docstring); returns its final figures. With a ledger
    (``ledger``, else ``[ledger] url``) every device decision goes there, with its crop, under ``run_id``."""
    from cell.io.links.jobqueue import JobProducer
    from cell.vision_worker import (
        Calibration,
        JobSink,
        JsonLinesSink,
        VisionPipeline,
        device_threshold,
        load_models,
        run_worker,
    )
    from cell.vision_worker.acquisition import calibration_mismatches
    from cell.vision_worker.models.regions import open_belt_skip

    with contextlib.ExitStack() as stack:  # whatever was opened is closed, however the start-up ends
        source, cal, meta, ring_reader = open_source(lines, cfg, devices=devices, seed=seed)
        stack.callback(ring_reader.close if ring_reader is not None else getattr(source, "close", lambda: None))
        if calibration:
            cal = Calibration.load(calibration)
        if cal is None:
            raise ValueError(f"no calibration for {lines}: give --calibration FILE")
        v = cfg.vision
        _log_calibration(cal, calibration, v.flat_max_age_h)
        moved = calibration_mismatches(cal, cfg.detector)
        if moved:  # a flat field or a map of other tube or threshold settings reads every device wrong
            raise ValueError(f"calibration {calibration or 'of the source'}: {'; '.join(moved)}: calibrate the scanner "
                             f"at its settings again (`cell calibrate flat`, then `wedge`), or set [detector] to the "
                             f"settings it runs at")
        # the models first (seconds of CPU): a worker may be started before the controller that makes its job ring,
        # so that loading them never competes with the controller's start-up
        models = load_models(backend or v.backend, v.threads, v.score_threshold or None, skip=open_belt_skip(v),
                             precision=v.precision)
        ring = None
        if jobs:
            ring = (JobProducer.create(jobs, cfg.vision.job_slots) if create_jobs
                    else _attach_when_made(jobs, JOB_RING_WAIT_S, stop))
            if ring is not None:
                stack.callback(ring.close)
        if ring is not None:
            ring.set_flat_taken(cal.flat_taken_s())  # the controller's "calibration stale" alarm reads it
        history = [j for _, j in ring.history()] if ring is not None else []
        threshold = v.score_threshold or device_threshold()
        writer = _decision_ledger(cfg, ledger or cfg.ledger.url or None, run_id)
        if writer is not None:
            stack.callback(writer.close)
        pipeline = VisionPipeline(cfg, cal, models, score_threshold=threshold, history=history,
                                  on_window=SampleWriter(samples, cfg) if samples else None,
                                  on_decisions=writer.decisions if writer is not None else None,
                                  crop_px=cfg.ledger.crop_px)
        checkpoint = None
        lost_at_start = 0
        if ring_reader is not None:
            cp = ring_reader.stored_checkpoint()
            if cp is not None and history:
                first = ring_reader.seek(cp)
                log.warning("vision worker resumes at line %d (checkpoint %d), %d jobs already sent", first, cp,
                            len(history))
                lost_at_start = max(first - cp, 0)  # overwritten while no worker read them
            else:
                ring_reader.seek(0)
            checkpoint = ring_reader.checkpoint
        sinks: list[JobSink] = []
        server = None
        if jobs_out:
            file_sink = JsonLinesSink(jobs_out)
            stack.callback(file_sink.close)
            sinks.append(file_sink)
        if link:
            from cell.io.links.joblink import JobLinkServer

            token = link_token or os.environ.get(v.link_token_env)
            if not token:
                raise ValueError(f"the job link needs a token: set {v.link_token_env}")
            server = JobLinkServer(token, v.link_host, v.link_port)
            stack.callback(server.stop)
            server.flat_taken_s = cal.flat_taken_s()
            for seq, job in (ring.history() if ring is not None else []):
                server.publish(seq, job)
            server.start()
            log.info("job link on %s", server.url)
            sinks.append(server)
        if until_end is None:
            until_end = not lines.startswith("shm:")
        result = run_worker(cfg, source, pipeline, ring, sinks, until_end=until_end, checkpoint=checkpoint,
                            stats_path=stats, stop=stop, lines_lost_at_start=lost_at_start)
    out = {"worker": result.as_dict(), "pipeline": pipeline.stats.as_dict(), "fusion": pipeline.fusion.stats.__dict__,
           "acquisition": pipeline.acquisition.stats.__dict__}
    if "truth" in meta and jobs_out:
        from cell.io.links.joblink import job_from_dict

        sent = [job_from_dict(json.loads(row)["job"]) for row in Path(jobs_out).read_text().splitlines()]
        out["score"] = score_jobs(sent, meta["truth"], cfg.belt.encoder_counts_per_mm).as_dict()
    return out


class _DecisionLedger:
    """The worker's side of the ledger: each device decision (and its crop) becomes a ``devices`` row."""

    def __init__(self, writer: Any, run_id: str) -> None:
        import uuid

        self.writer = writer
        self.run_id = run_id
        self.worker = uuid.uuid4().hex[:8]  # a restarted worker numbers its decisions afresh, under its own id
        self.seq = 0

    def decisions(self, decided: list[tuple[Any, bytes | None]]) -> None:
        """Hand the decisions of one window to the writer (never blocks)."""
        from cell.ledger.rows import decision_row

        for d, crop in decided:
            self.seq += 1
            self.writer.add("devices", decision_row(self.run_id, self.worker, self.seq, d, crop))

    def close(self) -> None:
        """Commit what is left."""
        self.writer.close()


def _decision_ledger(cfg: CellConfig, where: str | None, run_id: str | None) -> _DecisionLedger | None:
    """The ledger at ``where`` (a path or URL; None: no ledger) for this worker's decisions."""
    if where is None:
        return None
    from cell.ledger.rows import new_run_id, process_row
    from cell.ledger.store import ledger_location
    from cell.ledger.writer import LedgerWriter

    run_id = run_id or new_run_id(cfg.ledger.cell_name)
    writer = LedgerWriter(ledger_location(where, "."), commit_every_s=cfg.ledger.commit_every_ms / 1000.0)
    out = _DecisionLedger(writer.start(), run_id)
    writer.add("processes", process_row(run_id, f"vision-{out.worker}", cfg.ledger.cell_name, "lines",
                                        time.monotonic_ns()))
    log.info("ledger %s, run %s", writer.where, run_id)
    return out


class SampleWriter:
    """Writes the first ``limit`` windows that made jobs as PNGs (the paper's Fig. 3): HE channel, device mask
    outline, one box per battery with class and score (the fusion's: :func:`distinct_batteries`), job centres."""

    def __init__(self, out: str | Path, cfg: CellConfig, limit: int = 6) -> None:
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.cfg = cfg
        self.limit = limit
        self.written = 0

    def __call__(self, window: Any, boxes: Any, mask: Any, jobs: list[Job]) -> None:
        """Draw one window if it made jobs and the limit is not reached."""
        import cv2

        if not jobs or self.written >= self.limit:
            return
        from cell.io.links.jobs import BATTERY_CLASSES
        from cell.vision_worker.fusion import distinct_batteries

        img = cv2.cvtColor(np.ascontiguousarray(window.image[..., 0]), cv2.COLOR_GRAY2BGR)
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(img, contours, -1, (255, 160, 0), 2)
        for b in distinct_batteries(list(boxes)):  # one box per battery, the fusion's
            p0, p1 = (round(b.x0), round(b.y0)), (round(b.x1), round(b.y1))
            cv2.rectangle(img, p0, p1, (0, 0, 255), 2)
            cv2.putText(img, f"{BATTERY_CLASSES[b.cls] if 0 <= b.cls < len(BATTERY_CLASSES) else b.cls} {b.score:.2f}",
                        (p0[0], max(p0[1] - 4, 12)), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 255), 2)
        pitch = self.cfg.detector.binned_pixel_mm
        counts = window.encoder_counts
        for job in jobs:
            # the row whose encoder count the job carries, and the centre's offset from it
            rows = np.flatnonzero(counts == job.encoder_count)
            if not len(rows):
                continue
            r = rows[0] + 1 - job.centre_mm[0] / pitch
            c = job.centre_mm[1] / pitch
            cv2.drawMarker(img, (round(c), round(r)), (0, 255, 0), cv2.MARKER_CROSS, 40, 3)
        cv2.imwrite(str(self.out / f"window-{window.index:04d}.png"), img)
        self.written += 1
