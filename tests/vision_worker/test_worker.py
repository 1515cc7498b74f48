"""The vision worker end to end on the X-ray twin's lines: one job per battery device, positions, restarts."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from cell.config import CellConfig
from cell.io.links.joblink import JobLinkClient, JobLinkServer
from cell.io.links.jobqueue import JobConsumer
from cell.io.links.jobs import Job
from cell.io.links.linering import LineRingWriter
from cell.run.vision import record_twin, score_jobs, truth_records, twin_calibration, twin_scene
from cell.sim.xray.stream import scene_lines
from cell.vision_worker.inference import device_threshold, load_models
from cell.vision_worker.pipeline import VisionPipeline
from cell.vision_worker.worker import VisionWorker

CFG = CellConfig()
CPM = CFG.belt.encoder_counts_per_mm


@pytest.fixture(scope="module")
def onnx_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Exported graphs shared by the tests of this module and the worker processes they start."""
    path = tmp_path_factory.mktemp("onnx-cache")
    os.environ["CELL_CACHE"] = str(path)
    return path


def _run_offline(devices: int, seed: int) -> tuple[list[Job], list[dict[str, object]], VisionPipeline]:
    scene = twin_scene(devices, seed)
    models = load_models("onnx", 2)
    pipe = VisionPipeline(CFG, twin_calibration(CFG, seed), models, score_threshold=device_threshold())
    jobs: list[Job] = []
    for line in scene_lines(scene, CFG, seed):
        jobs += pipe.push(line)
    jobs += pipe.finish()
    return jobs, truth_records(scene), pipe


def test_every_battery_device_on_twin_lines_gets_exactly_one_job_with_its_centre(onnx_cache: Path) -> None:
    jobs, truth, pipe = _run_offline(40, 4646)  # a belt seed no training set, threshold or model choice used
    score = score_jobs(jobs, truth, CPM)
    assert score.battery_devices >= 20
    assert score.found == score.battery_devices, f"battery devices without a job: {score.missed_ids}"
    assert score.doubled == 0
    assert score.unmatched_jobs == 0
    # 8 battery-free devices cannot resolve a rate: the shipped pair flags 3 % of them blind (README), so one
    # false pick here is within what it does (det5 + ver5 pick one of these 8); two would not be
    assert score.false_picks <= 1, score
    tp = [j for j in jobs if _device_of(j, truth) is not None and _device_of(j, truth)["contains_battery"]]
    assert score_jobs(tp, truth, CPM).centre_rms_mm < 2.0
    assert all(j.batteries for j in jobs)
    assert len({j.job_id for j in jobs}) == len(jobs)
    assert pipe.acquisition.stats.flagged == {}


def _device_of(job: Job, truth: list[dict[str, object]]) -> dict[str, object] | None:
    s = job.encoder_count / CPM - job.centre_mm[0]
    y = job.centre_mm[1]
    for d in truth:
        b = d["box_mm"]
        assert isinstance(b, list)
        if b[0] <= s <= b[2] and b[1] <= y <= b[3]:
            return d
    return None


def test_a_full_ring_makes_jobs_wait_and_is_reported_and_none_is_lost_on_ring_or_link(onnx_cache: Path) -> None:
    scene = twin_scene(12, 777)
    lines = list(scene_lines(scene, CFG, 777))
    name = f"cell-jobs-{uuid.uuid4().hex[:8]}"
    models = load_models("onnx", 2)
    pipe = VisionPipeline(CFG, twin_calibration(CFG, 777), models, score_threshold=device_threshold())
    with JobConsumer.create(name, capacity=4) as cons:
        from cell.io.links.jobqueue import JobProducer

        prod = JobProducer.attach(name)

        class Lines:
            i = 0

            def read(self) -> object:
                if self.i >= len(lines):
                    return None
                self.i += 1
                return lines[self.i - 1]

        server = JobLinkServer("s3cret")
        server.start()
        client = JobLinkClient(server.url, "s3cret")
        client.start()
        worker = VisionWorker(pipe, Lines(), prod, [server])  # type: ignore[arg-type]
        t = 0
        while worker.step(t) > 0:
            t += 10**6
        worker.finish(t)
        made = worker.stats.jobs_sent + worker.pending
        assert made > 4
        assert worker.stats.jobs_sent == 4 and worker.pending == made - 4
        assert cons.overflows == made - 4 == worker.stats.overflows  # each waiting job counted once
        got = []
        while len(got) < made:
            job = cons.pop()
            if job is None:
                worker.step(t)
                continue
            got.append(job)
        assert [j.job_id for j in got] == sorted(j.job_id for j in got)
        assert worker.stats.lost_jobs == 0 and cons.overflows == made - 4
        prod.close()
        # the link carried the same jobs under the same numbers, and told its client of the overflows
        linked: list[Job] = []
        deadline = time.monotonic() + 20
        while (len(linked) < made or client.overflows < made - 4) and time.monotonic() < deadline:
            job = client.pop()
            if job is not None:
                linked.append(job)
            else:
                time.sleep(0.01)
        client.stop()
        server.stop()
        assert linked == got
        assert client.last_seq == made and client.overflows == made - 4


def test_the_restart_checkpoint_never_passes_a_job_that_is_not_in_the_ring(onnx_cache: Path) -> None:
    # A worker killed while jobs wait in its backlog (the ring full, or the models still busy with the next
    # window) is restarted from its checkpoint: the checkpoint must not have moved past those devices.
    from cell.io.links.jobqueue import JobProducer

    scene = twin_scene(12, 777)
    lines = list(scene_lines(scene, CFG, 777))
    models = load_models("onnx", 2)
    cal = twin_calibration(CFG, 777)
    pipe = VisionPipeline(CFG, cal, models, score_threshold=device_threshold())
    name = f"cell-jobs-{uuid.uuid4().hex[:8]}"
    checkpoints: list[tuple[int, int]] = []
    with JobConsumer.create(name, capacity=4) as cons:
        prod = JobProducer.attach(name)
        it = iter(lines)
        source = type("Lines", (), {"read": lambda self: next(it, None)})()
        worker = VisionWorker(pipe, source, prod,
                              checkpoint=lambda line: checkpoints.append((line, worker.pending)))
        t = 0
        while worker.step(t) > 0:
            t += 10**6
        waiting = worker.pending  # killed here, before finish: these jobs never reached the ring
        in_ring = [job for job in (cons.pop() for _ in range(4)) if job is not None]
        prod.close()
    assert waiting > 0 and len(in_ring) == 4
    assert checkpoints and all(pending == 0 for _, pending in checkpoints)
    restart = checkpoints[-1][0]
    again = VisionPipeline(CFG, cal, models, score_threshold=device_threshold(), history=in_ring)
    jobs = [job for line in lines if line.line_index >= restart for job in again.push(line)] + again.finish()
    score = score_jobs(in_ring + jobs, truth_records(scene), CPM)
    assert score.found == score.battery_devices and score.doubled == 0, score


def _start_worker(lines: str, jobs: str, calibration: Path, stats: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-m", "cell.cli", "vision", "--lines", lines, "--jobs", jobs,
                             "--calibration", str(calibration), "--stats", str(stats)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=os.environ.copy())


@pytest.mark.timeout(420)
def test_killing_the_worker_mid_stream_and_restarting_it_loses_and_doubles_no_job(onnx_cache: Path,
                                                                                   tmp_path: Path) -> None:
    seed = 31337
    scene = twin_scene(14, seed)
    truth = truth_records(scene)
    cal = tmp_path / "cal.npz"
    twin_calibration(CFG, seed).save(cal)
    lines = list(scene_lines(scene, CFG, seed, lead_out_mm=400.0))
    uid = uuid.uuid4().hex[:8]
    line_name, job_name = f"cell-l-{uid}", f"cell-j-{uid}"
    stats = tmp_path / "stats.json"
    got: list[Job] = []
    with LineRingWriter.create(line_name, 2000, len(lines) + 16) as ring, \
            JobConsumer.create(job_name, capacity=64) as jobs:
        period = 1.0 / (2 * CFG.belt.speed_mm_s / CFG.detector.binned_pixel_mm)  # twice the line rate

        def feed() -> None:
            t0 = time.monotonic()
            for i, line in enumerate(lines):
                delay = t0 + i * period - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                ring.write(line)

        worker = _start_worker(f"shm:{line_name}", job_name, cal, stats)
        feeder = threading.Thread(target=feed, daemon=True)
        deadline = time.monotonic() + 120
        while not stats.exists() and time.monotonic() < deadline:  # the worker is up (models loaded)
            time.sleep(0.05)
        feeder.start()
        while not got and time.monotonic() < deadline:
            job = jobs.pop()
            if job is not None:
                got.append(job)
            time.sleep(0.005)
        assert got, "no job before the kill"
        time.sleep(0.3)
        worker.send_signal(signal.SIGKILL)
        worker.wait(10)
        assert worker.stderr is not None
        worker.stderr.close()  # the killed worker's pipe: nothing more comes, nothing is left open
        killed_at = ring.head
        worker = _start_worker(f"shm:{line_name}", job_name, cal, stats)
        feeder.join(120)
        idle_since = time.monotonic()
        deadline = time.monotonic() + 180
        while time.monotonic() - idle_since < 4.0 and time.monotonic() < deadline:
            job = jobs.pop()
            if job is not None:
                got.append(job)
                idle_since = time.monotonic()
            time.sleep(0.005)
        worker.send_signal(signal.SIGTERM)
        _, err = worker.communicate(timeout=30)
        assert worker.returncode == 0, err.decode()[-2000:]
        assert b"resumes at line" in err
        assert jobs.producer_attaches == 2
    assert 0 < killed_at < len(lines), "the kill did not happen mid-stream"
    score = score_jobs(got, truth, CPM)
    assert score.doubled == 0, score
    assert score.found == score.battery_devices, score
    assert len({j.job_id for j in got}) == len(got)
    assert np.all(np.diff([j.job_id for j in got]) > 0)


def test_a_recorded_file_replays_to_the_same_jobs(onnx_cache: Path, tmp_path: Path) -> None:
    rec = tmp_path / "belt.lines"
    record_twin(CFG, rec, 8, 2468)
    out1, out2 = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    for out in (out1, out2):
        r = subprocess.run([sys.executable, "-m", "cell.cli", "vision", "--lines", str(rec), "--jobs-out", str(out)],
                           capture_output=True, timeout=300, env=os.environ.copy())
        assert r.returncode == 0, r.stderr.decode()[-2000:]
        assert b"against the truth" in r.stdout
    assert out1.read_text() == out2.read_text()
    assert out1.read_text().count("\n") >= 1


def test_lines_a_worker_lost_behind_the_line_ring_reach_the_controller_by_ring_and_link_and_raise_an_alarm(
        onnx_cache: Path) -> None:
    """A worker that falls more than the line ring behind loses the oldest lines; it counts them (the ring
    reader and the acquisition agree), adds them to the job ring's header and tells the link's clients, and
    the controller's alarms say so: a device in them gets no job."""
    from cell.io.links.jobqueue import JobProducer
    from cell.io.links.linering import LineRingReader
    from cell.run.assemble import vision_liveness
    from cell.states.alarms import AlarmCode, Alarms, Conditions

    lines = list(scene_lines(twin_scene(4, 777), CFG, 777))
    assert len(lines) > 1300
    uid = uuid.uuid4().hex[:8]
    line_name, job_name = f"cell-l-{uid}", f"cell-j-{uid}"
    pipe = VisionPipeline(CFG, twin_calibration(CFG, 777), load_models("onnx", 2), score_threshold=device_threshold())
    server = JobLinkServer("s3cret")
    server.start()
    client = JobLinkClient(server.url, "s3cret")
    client.start()
    try:
        with LineRingWriter.create(line_name, lines[0].he.shape[0], 256) as ring, \
                JobConsumer.create(job_name, capacity=64) as cons:
            reader, prod = LineRingReader.attach(line_name), JobProducer.attach(job_name)
            worker = VisionWorker(pipe, reader, prod, [server])
            for line in lines[:250]:
                ring.write(line)
            while worker.step(0) > 0:
                pass
            assert worker.stats.lines_lost == 0 and cons.lines_lost == 0  # it kept up
            for line in lines[250:1250]:  # 1000 lines while the worker is away: the ring holds 256
                ring.write(line)
            while worker.step(0) > 0:
                pass
            assert reader.lost == 1000 - 256
            assert worker.stats.lines_lost == pipe.acquisition.stats.gap_lines == reader.lost
            assert cons.lines_lost == reader.lost  # in the job ring's header, for the controller
            status = vision_liveness(CFG, cons)()
            assert status["lines_lost"] == reader.lost
            alarms = Alarms()
            alarms.update(Conditions(lines_lost=status["lines_lost"]), 1)
            lost = alarms.listed[AlarmCode.LINES_LOST]
            assert f"never got {reader.lost} scanner lines" in lost.detail and not lost.acked
            deadline = time.monotonic() + 20
            while client.lines_lost < reader.lost and time.monotonic() < deadline:
                time.sleep(0.01)
            assert client.lines_lost == reader.lost  # the link's client hears of it too
            reader.close()
            prod.close()
    finally:
        client.stop()
        server.stop()


def test_a_restarted_worker_counts_the_lines_overwritten_while_it_was_down(onnx_cache: Path) -> None:
    from cell.io.links.jobqueue import JobProducer
    from cell.vision_worker.worker import run_worker

    name = f"cell-j-{uuid.uuid4().hex[:8]}"
    pipe = VisionPipeline(CFG, twin_calibration(CFG, 777), load_models("onnx", 2), score_threshold=device_threshold())
    with JobConsumer.create(name, capacity=8) as cons, JobProducer.attach(name) as prod:
        prod.note_lines_lost(40)  # what its predecessor counted
        stop = threading.Event()
        stop.set()

        class Nothing:
            def read(self) -> None:
                return None

        out = []  # run off the main thread: there it would take over SIGTERM and SIGINT
        t = threading.Thread(target=lambda: out.append(run_worker(CFG, Nothing(), pipe, prod, [], stop=stop,
                                                                  lines_lost_at_start=300)))
        t.start()
        t.join(30)
        assert out and out[0].lines_lost == 300
        assert cons.lines_lost == 340  # the header adds up every producer's
