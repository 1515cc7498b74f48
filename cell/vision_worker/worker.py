"""The vision worker process: a line source in, jobs out to the shared-memory ring and/or the WebSocket link.

:class:`VisionWorker` is the loop body — poll the line source, run the pipeline, deliver jobs, beat — with
the clock passed in; :func:`run_worker` is the process (`cell vision`): it attaches to the rings, resumes
where a previous worker stopped, and runs until told to stop or, for a recorded file, until its end.

**Delivery.** Every job gets the next sequence number of the job ring (or, with the link alone, of the
worker's own count), and goes to the link under the same number. When the ring is full the job waits in a
bounded backlog and is offered again on every step; every job that had to wait is counted once as an
overflow (the controller reads the count from the ring's header, the link's clients from its stats). Only a backlog that
overflows too loses jobs — counted and logged as an error, never silent.

**Restart.** A worker that starts on a ring that already holds jobs (a predecessor died) takes those jobs
as already sent (the fusion will not send the same devices again), and begins reading lines at the
checkpoint its predecessor stored in the line ring: the earliest line of any device not yet sent.
"""

from __future__ import annotations

import json
import logging
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from cell.config import CellConfig
from cell.io.links.jobqueue import JobProducer
from cell.io.links.jobs import Job
from cell.io.links.lines import Line, LineSource
from cell.vision_worker.pipeline import VisionPipeline

log = logging.getLogger("cell.vision")

MAX_LINES_PER_STEP = 256
"""Lines a worker takes at once at most: all that wait, when it is behind (each step's cost per line falls
with the lines it takes, :meth:`VisionPipeline.push_lines`)."""

IDLE_SLEEP_S = 0.01
"""How long a worker that found no line sleeps before it looks again: about 9 lines come meanwhile at
0.35 m/s, which it then takes at once for less than half the CPU a line of one taken alone costs (10 ms
added to a job's latency of several hundred)."""


class JobSink(Protocol):
    """Somewhere jobs go besides the ring (the WebSocket link, a JSON-lines file)."""

    def publish(self, seq: int, job: Job) -> None:
        """Take job number ``seq`` (numbers strictly increase)."""
        ...

    def report_overflows(self, n: int) -> None:
        """``n`` more jobs had to wait because the ring was full."""
        ...

    def report_lines_lost(self, n: int) -> None:
        """``n`` more scanner lines never reached the worker."""
        ...


class JsonLinesSink:
    """Jobs as JSON lines (the link's schema) in a file, for regression runs."""

    def __init__(self, path: str | Path) -> None:
        from cell.io.links.joblink import job_to_dict

        self._to_dict = job_to_dict
        self._fh = Path(path).open("a")  # noqa: SIM115 - held open for the worker's life, closed by close()

    def publish(self, seq: int, job: Job) -> None:
        """Append one line ``{"seq": …, "job": {…}}``."""
        self._fh.write(json.dumps({"seq": seq, "job": self._to_dict(job)}) + "\n")
        self._fh.flush()

    def report_overflows(self, n: int) -> None:
        """Nothing to tell a file."""

    def report_lines_lost(self, n: int) -> None:
        """Nothing to tell a file (the worker's figures count them)."""

    def close(self) -> None:
        """Close the file."""
        self._fh.close()


@dataclass
class WorkerStats:
    """What the worker did (besides the pipeline's own figures)."""

    lines: int = 0
    jobs_sent: int = 0
    overflows: int = 0
    lost_jobs: int = 0
    lines_lost: int = 0  # scanner lines that never reached the pipeline (gaps in the line stream)
    backlog: int = 0
    started_ns: int = 0
    last_beat_ns: int = 0
    resumed_from_line: int | None = None
    history_jobs: int = 0
    sent: list[tuple[int, int]] = field(default_factory=list)  # (seq, now_ns) of the last 1000 jobs
    ages_ms: list[float] = field(default_factory=list)  # the last 1000 jobs' age when sent (now − acquired_ns)

    def as_dict(self) -> dict[str, Any]:
        """JSON-able figures; ``job_age_ms``: p50, p99 and max of the jobs' age when sent (from the device's
        centre line to the job in the ring: the windowing, the models and any backlog of lines)."""
        out = {k: v for k, v in self.__dict__.items() if k not in ("sent", "ages_ms")}
        if self.ages_ms:
            a = sorted(self.ages_ms)
            out["job_age_ms"] = {"p50": a[len(a) // 2], "p99": a[min(len(a) - 1, (99 * len(a)) // 100)],
                                 "max": a[-1]}
        return out


class VisionWorker:
    """One worker's loop body (see the module docstring)."""

    def __init__(self, pipeline: VisionPipeline, source: LineSource, ring: JobProducer | None,
                 sinks: list[JobSink] | None = None, *, heartbeat_ns: int = 100_000_000,
                 checkpoint: Callable[[int], None] | None = None, backlog_limit: int = 4096,
                 first_seq: int = 1) -> None:
        self.pipeline = pipeline
        self.source = source
        self.ring = ring
        self.sinks = sinks or []
        self.heartbeat_ns = heartbeat_ns
        self.checkpoint = checkpoint
        self.stats = WorkerStats()
        self._backlog: deque[Job] = deque()
        self._backlog_limit = backlog_limit
        self._next_seq = ring.head + 1 if ring is not None else first_seq
        self._bands_seen = 0
        self._waited: set[int] = set()
        self._gaps_told = 0

    def step(self, now_ns: int, max_lines: int = MAX_LINES_PER_STEP) -> int:
        """Process up to ``max_lines`` waiting lines, all at once (:meth:`VisionPipeline.push_lines`), and
        deliver what is ready; returns lines taken."""
        lines: list[Line] = []
        while len(lines) < max_lines:
            line = self.source.read()
            if line is None:
                break
            lines.append(line)
        n = len(lines)
        if lines:
            jobs = self.pipeline.push_lines(lines)
            if jobs:
                self._backlog.extend(jobs)
            if self.checkpoint is not None and self.pipeline.stats.bands != self._bands_seen:
                # A restart begins at the checkpoint and skips the devices before it: it may pass a device
                # only once that device's job is in the ring (a worker killed with jobs in its backlog would
                # lose them). While the ring is full the checkpoint waits.
                if self._backlog:
                    self._deliver(now_ns)
                if not self._backlog:
                    self._bands_seen = self.pipeline.stats.bands
                    self.checkpoint(self.pipeline.restart_line)
        self.stats.lines += n
        self._count_lost_lines()
        self._deliver(now_ns)
        if now_ns - self.stats.last_beat_ns >= self.heartbeat_ns:
            self.beat(now_ns)
        return n

    def note_lines_lost(self, n: int) -> None:
        """Count ``n`` scanner lines that never reached the pipeline and tell the ring and the sinks: a device
        in them gets no job, so the controller raises an alarm (a worker more than the line ring behind
        loses the oldest; a restarted one, the lines overwritten while it was down)."""
        if n <= 0:
            return
        self.stats.lines_lost += n
        if self.ring is not None:
            self.ring.note_lines_lost(n)
        for s in self.sinks:
            s.report_lines_lost(n)
        log.error("%d scanner lines lost (%d in all): the worker fell behind the line stream; a device in them "
                  "gets no job", n, self.stats.lines_lost)

    def _count_lost_lines(self) -> None:
        gaps = self.pipeline.acquisition.stats.gap_lines  # gaps in the stream's line index, filled
        self.note_lines_lost(gaps - self._gaps_told)
        self._gaps_told = gaps

    def finish(self, now_ns: int) -> None:
        """The source ended: close the last window's devices and deliver them."""
        self._backlog.extend(self.pipeline.finish())
        self._deliver(now_ns)

    def beat(self, now_ns: int) -> None:
        """Tell the controller the worker is alive."""
        self.stats.last_beat_ns = now_ns
        if self.ring is not None:
            self.ring.beat(now_ns)

    @property
    def pending(self) -> int:
        """Jobs made but not yet accepted by the ring."""
        return len(self._backlog)

    def _deliver(self, now_ns: int) -> None:
        while len(self._backlog) > self._backlog_limit:
            job = self._backlog.popleft()
            self.stats.lost_jobs += 1
            log.error("job %d (device at encoder count %d) lost: the ring and the backlog of %d are full",
                      job.job_id, job.encoder_count, self._backlog_limit)
        while self._backlog:
            job = self._backlog[0]
            if self.ring is not None:
                seq = self.ring.put(job, count_overflow=False)
                if seq == 0:
                    fresh = [j for j in self._backlog if j.job_id not in self._waited]
                    if fresh:
                        self._waited.update(j.job_id for j in fresh)
                        self.ring.note_overflows(len(fresh))
                        self.stats.overflows += len(fresh)
                        for s in self.sinks:
                            s.report_overflows(len(fresh))
                        log.warning("job ring full: %d jobs wait (%d new)", len(self._backlog), len(fresh))
                    break
            else:
                seq = self._next_seq
            self._next_seq = seq + 1
            self._backlog.popleft()
            self._waited.discard(job.job_id)
            for s in self.sinks:
                s.publish(seq, job)
            self.stats.jobs_sent += 1
            self.stats.sent.append((seq, now_ns))
            del self.stats.sent[:-1000]
            self.stats.ages_ms.append((now_ns - job.acquired_ns) * 1e-6)
            del self.stats.ages_ms[:-1000]
        self.stats.backlog = len(self._backlog)


def run_worker(cfg: CellConfig, source: LineSource, pipeline: VisionPipeline, ring: JobProducer | None,
               sinks: list[JobSink], *, until_end: bool = False, stop: threading.Event | None = None,
               checkpoint: Callable[[int], None] | None = None, stats_path: str | Path | None = None,
               clock: Callable[[], int] = time.monotonic_ns, idle_sleep_s: float = IDLE_SLEEP_S,
               lines_lost_at_start: int = 0) -> WorkerStats:
    """Run the worker loop until ``stop`` is set, SIGTERM/SIGINT arrives or (``until_end``) the source has
    been empty for a while after lines came; writes its figures to ``stats_path`` every second.
    ``lines_lost_at_start``: lines a restarted worker cannot read any more (:meth:`VisionWorker.note_lines_lost`)."""
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: stop.set())
    worker = VisionWorker(pipeline, source, ring, sinks,
                          heartbeat_ns=round(cfg.vision.heartbeat_ms * 1e6), checkpoint=checkpoint)
    worker.stats.started_ns = clock()
    worker.note_lines_lost(lines_lost_at_start)
    last_stats = 0
    idle_since: int | None = None
    while not stop.is_set():
        now = clock()
        n = worker.step(now)
        if n == 0:
            if until_end:
                idle_since = idle_since or now
                if now - idle_since > 200_000_000 and worker.stats.lines > 0:
                    break
            time.sleep(idle_sleep_s)
        else:
            idle_since = None
        if stats_path is not None and now - last_stats >= 1_000_000_000:
            last_stats = now
            write_stats(stats_path, worker)
    if until_end:
        worker.finish(clock())
    if stats_path is not None:
        write_stats(stats_path, worker)
    log.info("vision worker stops: %d lines, %d jobs sent, %d overflows, %d lost", worker.stats.lines,
             worker.stats.jobs_sent, worker.stats.overflows, worker.stats.lost_jobs)
    return worker.stats


def write_stats(path: str | Path, worker: VisionWorker) -> None:
    """The worker's, pipeline's, fusion's and acquisition's figures as one JSON file (atomically)."""
    p = worker.pipeline
    data = {"worker": worker.stats.as_dict(), "pipeline": p.stats.as_dict(), "fusion": p.fusion.stats.__dict__,
            "acquisition": p.acquisition.stats.__dict__}
    path = Path(path)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, default=str))
    tmp.replace(path)
