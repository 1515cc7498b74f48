"""The shared-memory job ring: order, fields, overflow, crash recovery, history, cleanup, cross-process use."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
import uuid
from multiprocessing import shared_memory

import pytest

from cell.io.links.jobqueue import MAX_BATTERIES, JobConsumer, JobProducer, QueueError, decode_job, encode_job
from cell.io.links.jobs import Battery, Job


def _job(i: int, batteries: int = 1) -> Job:
    bats = tuple(Battery("pouch" if k % 2 else "cylindrical", (1.0 * k, 2.0 * k), (30.0, 10.0), 0.5 + 0.01 * k)
                 for k in range(batteries))
    return Job(i, 1000 + i, (12.5 + i, 400.25), (150.0, 70.0), 0.3, 123456 + i, 10**12 + i, i // 2, bats)


def _name() -> str:
    return f"cell-test-{uuid.uuid4().hex[:10]}"


def test_job_survives_encoding_with_every_field() -> None:
    job = _job(7, batteries=3)
    assert decode_job(encode_job(job)) == job


def test_more_batteries_than_a_slot_holds_keeps_the_most_confident() -> None:
    job = _job(1, batteries=MAX_BATTERIES + 3)
    back = decode_job(encode_job(job))
    assert len(back.batteries) == MAX_BATTERIES
    assert min(b.confidence for b in back.batteries) == pytest.approx(sorted(b.confidence for b in job.batteries)[3])


def test_jobs_come_out_in_order_and_pop_is_none_when_empty() -> None:
    name = _name()
    with JobProducer.create(name, capacity=8) as prod, JobConsumer.attach(name) as cons:
        assert cons.pop() is None
        for i in range(1, 21):
            assert prod.put(_job(i)) == i
            got = cons.pop()
            assert got == _job(i)
        assert cons.pop() is None
        assert cons.last_seq == 20 and len(cons) == 0


def test_a_full_ring_counts_overflows_and_the_consumer_sees_them() -> None:
    name = _name()
    with JobProducer.create(name, capacity=4) as prod, JobConsumer.attach(name) as cons:
        seqs = [prod.put(_job(i)) for i in range(1, 8)]
        assert seqs == [1, 2, 3, 4, 0, 0, 0]
        assert cons.overflows == 3
        assert [cons.pop().job_id for _ in range(4)] == [1, 2, 3, 4]  # type: ignore[union-attr]
        assert prod.put(_job(9)) == 5


def test_a_producer_that_died_mid_write_leaves_nothing_visible_and_its_successor_writes_the_slot() -> None:
    name = _name()
    with JobConsumer.create(name, capacity=8) as cons:
        first = JobProducer.attach(name)
        first.put(_job(1))
        first.write_uncommitted(_job(2))  # dies here
        first.close()
        assert cons.pop() == _job(1)
        assert cons.pop() is None
        second = JobProducer.attach(name)
        assert second.producer_attaches == 2
        assert second.put(_job(2)) == 2
        assert cons.pop() == _job(2)
        second.close()


def test_a_producer_that_died_between_commit_and_head_is_repaired_on_attach() -> None:
    name = _name()
    with JobConsumer.create(name, capacity=8) as cons:
        first = JobProducer.attach(name)
        first.put(_job(1))
        seq = first.put(_job(2))
        first._set(24, seq - 1)  # head not yet advanced when it died
        first.close()
        second = JobProducer.attach(name)
        assert second.head == 2
        assert second.put(_job(3)) == 3
        assert [cons.pop().job_id for _ in range(3)] == [1, 2, 3]  # type: ignore[union-attr]
        second.close()


def test_a_torn_slot_fails_its_crc_and_is_not_taken() -> None:
    name = _name()
    with JobConsumer.create(name, capacity=8) as cons, JobProducer.attach(name) as prod:
        prod.put(_job(1))
        off = prod._slot(1) + 20
        prod._buf[off] ^= 0xFF
        assert cons.pop() is None
        prod._buf[off] ^= 0xFF
        assert cons.pop() == _job(1)


def test_history_keeps_the_last_capacity_jobs_after_they_were_read() -> None:
    name = _name()
    with JobProducer.create(name, capacity=4) as prod, JobConsumer.attach(name) as cons:
        for i in range(1, 7):
            prod.put(_job(i))
            cons.pop()
        assert [s for s, _ in prod.history()] == [3, 4, 5, 6]
        assert [j.job_id for _, j in prod.history()] == [3, 4, 5, 6]


def test_heartbeat_tells_the_consumer_whether_the_producer_lives() -> None:
    name = _name()
    with JobProducer.create(name, capacity=4) as prod, JobConsumer.attach(name) as cons:
        assert not cons.producer_alive(10**9, 10**8)
        prod.beat(10**9)
        assert cons.producer_alive(10**9 + 5 * 10**7, 10**8)
        assert not cons.producer_alive(10**9 + 2 * 10**8, 10**8)


def test_the_owner_unlinks_the_segment_and_attachers_leave_it() -> None:
    name = _name()
    owner = JobConsumer.create(name, capacity=4)
    JobProducer.attach(name).close()
    shared_memory.SharedMemory(name=name).close()  # still there after an attacher closed
    owner.close()
    owner.close()
    with pytest.raises(FileNotFoundError):
        shared_memory.SharedMemory(name=name)


def test_a_segment_that_is_not_a_ring_is_refused() -> None:
    name = _name()
    shm = shared_memory.SharedMemory(name=name, create=True, size=4096)
    try:
        shm.buf[:8] = b"NOTARING"                      # (all zeros would be a ring whose header is coming)
        with pytest.raises(QueueError, match="not a job ring"):
            JobConsumer.attach(name)
    finally:
        shm.close()
        shm.unlink()


def _produce(name: str, n: int, start: int) -> None:
    prod = JobProducer.attach(name)
    for i in range(start, start + n):
        while prod.put(_job(i)) == 0:
            pass  # wait for room: the test's consumer drains
    prod.close()


def _produce_forever(name: str) -> None:
    prod = JobProducer.attach(name)
    i = prod.head + 1
    while True:
        if prod.put(_job(i)):
            i += 1


def test_jobs_cross_processes_in_order_through_a_small_ring() -> None:
    name = _name()
    ctx = mp.get_context("spawn")
    with JobConsumer.create(name, capacity=16) as cons:
        p = ctx.Process(target=_produce, args=(name, 2000, 1))
        p.start()
        got: list[int] = []
        deadline = time.monotonic() + 30.0
        while cons.overflows == 0 and time.monotonic() < deadline:
            time.sleep(0.001)  # let the producer fill the ring and be refused
        assert cons.head == 16  # full, nothing taken yet
        while len(got) < 2000 and time.monotonic() < deadline:
            job = cons.pop()
            if job is not None:
                got.append(job.job_id)
        p.join(10)
        assert got == list(range(1, 2001))
        assert cons.overflows > 0  # every refused put was counted


def test_a_producer_killed_at_random_moments_never_shows_a_torn_job() -> None:
    name = _name()
    ctx = mp.get_context("spawn")
    with JobConsumer.create(name, capacity=8) as cons:
        seen: list[int] = []
        for _ in range(3):
            p = ctx.Process(target=_produce_forever, args=(name,))
            p.start()
            while len(seen) < 50 * (_ + 1):
                job = cons.pop()
                if job is not None:
                    assert job == _job(job.job_id)
                    seen.append(job.job_id)
            assert p.pid is not None
            os.kill(p.pid, signal.SIGKILL)
            p.join(10)
            while (job := cons.pop()) is not None:
                assert job == _job(job.job_id)
                seen.append(job.job_id)
        assert seen == list(range(1, len(seen) + 1))


def test_a_worker_that_attaches_before_the_header_is_written_waits_for_it() -> None:
    """The controller makes the segment, then writes its header: a worker that attaches in between must
    wait, not give up on a ring of zeros (the race a clean-stop run of the whole cell once lost)."""
    import threading

    from cell.io.links.jobqueue import HEADER_BYTES, SLOT_BYTES, RingNotReadyError
    from cell.run.vision import _attach_when_made

    name = f"cell-test-{uuid.uuid4().hex[:8]}"
    raw = shared_memory.SharedMemory(name=name, create=True, size=HEADER_BYTES + 8 * SLOT_BYTES)
    try:
        with pytest.raises(RingNotReadyError):
            JobProducer.attach(name)

        def write_header_later() -> None:
            time.sleep(0.3)
            ring = JobConsumer.create(f"{name}-model", capacity=8)    # a real header, copied over
            raw.buf[:HEADER_BYTES] = ring._buf[:HEADER_BYTES]
            ring.close()

        t = threading.Thread(target=write_header_later)
        t.start()
        producer = _attach_when_made(name, 5.0, None)
        t.join()
        producer.close()
    finally:
        raw.close()
        raw.unlink()
