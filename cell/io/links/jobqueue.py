"""The job queue between the vision worker and the controller on one host: a ring in shared memory.

One producer (the vision worker) and one consumer (the controller's cycle) share a
``multiprocessing.shared_memory`` segment: a header and ``capacity`` fixed-size slots, one :class:`Job` each
(DESIGN.md §4). No lock anywhere: each side owns its own counter.

Header (little-endian, 128 bytes)::

    magic "CELLJOBQ" | version u32 | slot bytes u32 | capacity u32 | pad u32
    head u64        jobs committed so far (producer); job n (1, 2, …) lives in slot (n − 1) mod capacity
    tail u64        jobs taken so far (consumer)
    overflows u64   jobs the producer could not enqueue because the ring was full (producer)
    producer pid u64 | producer heartbeat ns u64 | producer attaches u64 | consumer pid u64
    flat taken s u64 when the producer's calibration took its flat field (s since 1970, UTC; 0: not recorded)
    lines lost u64  scanner lines the producers never got (gaps in the line stream: a worker that fell more
                    than the line ring behind), added up over every producer that attached (producer)

Slot: ``seq u64`` (the job's number, 0 while being written) | ``crc32 u32`` of the payload | payload.

Writing job n: the slot's seq is set to 0, the payload and its CRC written, then seq = n, then head = n.
Reading job n (n = tail + 1): the slot is taken only if its seq is n and the CRC matches; tail = n after the
copy. The producer never writes slot (n − 1) mod capacity while tail < n − capacity, so the slot the
consumer reads cannot change under it. A producer that dies anywhere in a write leaves either an
uncommitted slot (seq 0 or an old seq: the consumer does not see it and the restarted producer writes it
again) or a committed slot with head one behind (repaired when a producer attaches: it advances head over
every slot that holds the next seq with a good CRC). The slots keep the last ``capacity`` jobs after they
were read, so a restarted producer can see what it already sent (:meth:`JobRing.history`) and not send it
twice.

The segment is made by one owner (:meth:`JobRing.create`) and unlinked by it on :meth:`JobRing.close`;
everyone else attaches (:meth:`JobRing.attach`) and only closes. (Python 3.11's resource tracker would
unlink a segment when any attaching process exits; attaching unregisters it from the tracker.)
"""

from __future__ import annotations

import math
import os
import struct
import zlib
from multiprocessing import shared_memory
from typing import ClassVar, Self

from cell.io.links import shm as segments
from cell.io.links.jobs import BATTERY_CLASSES, Battery, Job

MAGIC = b"CELLJOBQ"
VERSION = 1
MAX_BATTERIES = 8  # per job in a slot; more are cut to the most confident eight (and counted)

_HEADER = struct.Struct("<8sIIII9Q")
HEADER_BYTES = 128
(_H_HEAD, _H_TAIL, _H_OVERFLOWS, _H_PID, _H_BEAT, _H_ATTACHES, _H_CONSUMER, _H_FLAT,
 _H_LINES_LOST) = (24 + 8 * i for i in range(9))
_SLOT_HEAD = struct.Struct("<QI4x")
_JOB = struct.Struct("<qqdddddqqqII")  # id, device, cx, cy, length, width, angle, count, ns, window, n, n_total
_BATTERY = struct.Struct("<B7xddddd")  # class index, cx, cy, length, width, confidence
PAYLOAD_BYTES = _JOB.size + MAX_BATTERIES * _BATTERY.size
SLOT_BYTES = _SLOT_HEAD.size + PAYLOAD_BYTES
_U64 = struct.Struct("<Q")


class QueueError(RuntimeError):
    """A segment that is not a job ring of this version, or of another slot layout."""


class RingNotReadyError(QueueError):
    """A segment whose header is still all zeros: its owner made it and has not written the header yet (a
    reader that attaches in that instant waits and tries again)."""


def encode_job(job: Job) -> bytes:
    """The slot payload of ``job`` (:data:`PAYLOAD_BYTES`); at most :data:`MAX_BATTERIES` batteries (the most
    confident, in their order). Raises ValueError for a battery class outside :data:`BATTERY_CLASSES`."""
    batteries = job.batteries
    if len(batteries) > MAX_BATTERIES:
        keep = sorted(sorted(range(len(batteries)), key=lambda i: -batteries[i].confidence)[:MAX_BATTERIES])
        batteries = tuple(batteries[i] for i in keep)
    out = bytearray(PAYLOAD_BYTES)
    _JOB.pack_into(out, 0, job.job_id, job.device_id, job.centre_mm[0], job.centre_mm[1], job.size_mm[0],
                   job.size_mm[1], job.angle_rad, job.encoder_count, job.acquired_ns, job.window_id,
                   len(batteries), len(job.batteries))
    for i, b in enumerate(batteries):
        if b.cls not in BATTERY_CLASSES:
            raise ValueError(f"battery class {b.cls!r} is not one of {BATTERY_CLASSES}")
        _BATTERY.pack_into(out, _JOB.size + i * _BATTERY.size, BATTERY_CLASSES.index(b.cls), b.centre_mm[0],
                           b.centre_mm[1], b.size_mm[0], b.size_mm[1], b.confidence)
    return bytes(out)


def decode_job(payload: bytes | memoryview) -> Job:
    """The job a payload written by :func:`encode_job` holds (its battery list cut as said there)."""
    (job_id, device_id, cx, cy, length, width, angle, count, ns, window, n, _n_total) = _JOB.unpack_from(payload, 0)
    batteries = []
    for i in range(min(n, MAX_BATTERIES)):
        k, bx, by, bl, bw, conf = _BATTERY.unpack_from(payload, _JOB.size + i * _BATTERY.size)
        batteries.append(Battery(BATTERY_CLASSES[k] if k < len(BATTERY_CLASSES) else "other", (bx, by), (bl, bw),
                                 conf))
    return Job(job_id, device_id, (cx, cy), (length, width), angle, count, ns, window, tuple(batteries))


def _crc(payload: bytes | memoryview) -> int:
    return zlib.crc32(payload) & 0xFFFFFFFF


class JobRing(segments.Segment):
    """One side's handle on the ring (see the module docstring). Use :meth:`create` or :meth:`attach`."""

    BYTES_PER_SLOT: ClassVar[int] = SLOT_BYTES

    def __init__(self, shm: shared_memory.SharedMemory, *, owner: bool) -> None:
        super().__init__(shm, owner=owner)
        buf = self._buf
        magic, version, slot, capacity, _pad, *_ = _HEADER.unpack_from(buf, 0)
        if magic == bytes(len(MAGIC)):
            raise RingNotReadyError(f"job ring {shm.name!r} is made but its header is not written yet")
        if magic != MAGIC:
            raise QueueError(f"shared memory {shm.name!r} is not a job ring (magic {magic!r})")
        if version != VERSION or slot != SLOT_BYTES:
            raise QueueError(f"job ring {shm.name!r} is version {version} with {slot}-byte slots; this code reads "
                             f"version {VERSION} with {SLOT_BYTES}-byte slots")
        if shm.size < HEADER_BYTES + capacity * SLOT_BYTES:
            raise QueueError(f"job ring {shm.name!r} is shorter than its {capacity} slots")
        self.capacity = int(capacity)
        self.truncated_batteries = 0

    # --- making and finding the segment --------------------------------------------------------------
    @classmethod
    def create(cls, name: str | None = None, capacity: int = 256) -> Self:
        """A new, empty ring (the caller owns it and unlinks it on :meth:`close`)."""
        if capacity < 1:
            raise ValueError("a ring needs at least one slot")
        shm = segments.create(name, HEADER_BYTES + capacity * SLOT_BYTES)
        assert shm.buf is not None
        shm.buf[:HEADER_BYTES + capacity * SLOT_BYTES] = bytes(HEADER_BYTES + capacity * SLOT_BYTES)
        _HEADER.pack_into(shm.buf, 0, MAGIC, VERSION, SLOT_BYTES, capacity, 0, *(0,) * 9)
        return cls(shm, owner=True)


    # --- header fields -------------------------------------------------------------------------------
    @property
    def head(self) -> int:
        """Jobs committed so far (the last job's seq)."""
        return self._get(_H_HEAD)

    @property
    def tail(self) -> int:
        """Jobs the consumer has taken so far."""
        return self._get(_H_TAIL)

    @property
    def overflows(self) -> int:
        """Jobs the producer could not enqueue because the ring was full."""
        return self._get(_H_OVERFLOWS)

    def __len__(self) -> int:
        return max(self.head - self.tail, 0)

    @property
    def producer_heartbeat_ns(self) -> int:
        """The time the producer last said it was alive (its own monotonic clock; 0 = never)."""
        return self._get(_H_BEAT)

    @property
    def producer_attaches(self) -> int:
        """How many times a producer attached (1 after the first start, 2 after one restart, …)."""
        return self._get(_H_ATTACHES)

    @property
    def flat_taken_s(self) -> int:
        """When the producer's scanner calibration took its flat field (s since 1970, UTC; 0: not recorded,
        or a producer that does not say)."""
        return self._get(_H_FLAT)

    @property
    def lines_lost(self) -> int:
        """Scanner lines the producers never got (a gap in the line stream), over every producer so far."""
        return self._get(_H_LINES_LOST)

    @property
    def producer_pid(self) -> int:
        """The process id of the producer that attached last."""
        return self._get(_H_PID)

    # --- slots ---------------------------------------------------------------------------------------
    def _slot(self, seq: int) -> int:
        return HEADER_BYTES + ((seq - 1) % self.capacity) * SLOT_BYTES

    def _committed(self, seq: int) -> bool:
        off = self._slot(seq)
        got, crc = _SLOT_HEAD.unpack_from(self._buf, off)
        if got != seq:
            return False
        body = self._buf[off + _SLOT_HEAD.size: off + SLOT_BYTES]
        ok = bool(_crc(body) == crc)
        body.release()
        return ok

    def _read_slot(self, seq: int) -> Job | None:
        if not self._committed(seq):
            return None
        off = self._slot(seq) + _SLOT_HEAD.size
        return decode_job(bytes(self._buf[off: off + PAYLOAD_BYTES]))


class JobProducer(JobRing):
    """The vision worker's side: :meth:`put` jobs, :meth:`beat` now and then."""

    def __init__(self, shm: shared_memory.SharedMemory, *, owner: bool) -> None:
        super().__init__(shm, owner=owner)
        head = self._get(_H_HEAD)
        while head < self._get(_H_TAIL) + self.capacity and self._committed(head + 1):
            head += 1  # a producer died between committing a slot and advancing head
        self._set(_H_HEAD, head)
        self._set(_H_PID, os.getpid())
        self._set(_H_ATTACHES, self._get(_H_ATTACHES) + 1)

    def put(self, job: Job, *, count_overflow: bool = True) -> int:
        """Commit ``job``; its seq (≥ 1), or 0 when the ring is full — then it is counted in
        :attr:`overflows` (unless ``count_overflow`` is False: a job offered again) and the ring does not keep
        it: the caller holds it and offers it again."""
        head = self._get(_H_HEAD)
        if head - self._get(_H_TAIL) >= self.capacity:
            if count_overflow:
                self._set(_H_OVERFLOWS, self._get(_H_OVERFLOWS) + 1)
            return 0
        if len(job.batteries) > MAX_BATTERIES:
            self.truncated_batteries += 1
        seq = head + 1
        payload = encode_job(job)
        off = self._slot(seq)
        _SLOT_HEAD.pack_into(self._buf, off, 0, 0)
        self._buf[off + _SLOT_HEAD.size: off + SLOT_BYTES] = payload
        _SLOT_HEAD.pack_into(self._buf, off, seq, _crc(payload))
        self._set(_H_HEAD, seq)
        return seq

    def note_overflows(self, n: int) -> None:
        """Count ``n`` more jobs that could not be enqueued (the producer holds them and offers them again)."""
        self._set(_H_OVERFLOWS, self._get(_H_OVERFLOWS) + n)

    def write_uncommitted(self, job: Job) -> None:
        """Write ``job``'s payload into the next slot and stop before committing it: what a producer that dies
        mid-write leaves behind (for tests of the recovery)."""
        seq = self._get(_H_HEAD) + 1
        off = self._slot(seq)
        _SLOT_HEAD.pack_into(self._buf, off, 0, 0)
        self._buf[off + _SLOT_HEAD.size: off + SLOT_BYTES] = encode_job(job)

    def beat(self, now_ns: int) -> None:
        """Say the producer is alive at ``now_ns``."""
        self._set(_H_BEAT, now_ns)

    def set_flat_taken(self, unix_s: int) -> None:
        """Say when this producer's calibration took its flat field (:attr:`flat_taken_s`; 0: unknown)."""
        self._set(_H_FLAT, max(int(unix_s), 0))

    def note_lines_lost(self, n: int) -> None:
        """Count ``n`` more scanner lines this producer never got (:attr:`lines_lost`)."""
        self._set(_H_LINES_LOST, self._get(_H_LINES_LOST) + max(int(n), 0))

    def history(self) -> list[tuple[int, Job]]:
        """The committed jobs still in the slots (the last ``capacity`` at most), oldest first, with their seq."""
        head = self._get(_H_HEAD)
        out = []
        for seq in range(max(1, head - self.capacity + 1), head + 1):
            job = self._read_slot(seq)
            if job is not None:
                out.append((seq, job))
        return out


class JobConsumer(JobRing):
    """The controller's side, a :class:`cell.io.links.jobs.JobSource`: :meth:`pop` in the cycle."""

    def __init__(self, shm: shared_memory.SharedMemory, *, owner: bool) -> None:
        super().__init__(shm, owner=owner)
        self._set(_H_CONSUMER, os.getpid())
        self.last_seq = self._get(_H_TAIL)

    def pop(self) -> Job | None:
        """The next committed job, or None (never blocks; allocates nothing when there is none)."""
        seq = self._get(_H_TAIL) + 1
        if int(_U64.unpack_from(self._buf, self._slot(seq))[0]) != seq:
            return None
        job = self._read_slot(seq)
        if job is None:
            return None
        self._set(_H_TAIL, seq)
        self.last_seq = seq
        return job

    def producer_alive(self, now_ns: int, timeout_ns: int) -> bool:
        """True if the producer beat within ``timeout_ns`` before ``now_ns`` (on the same monotonic clock)."""
        beat = self.producer_heartbeat_ns
        return beat > 0 and now_ns - beat <= timeout_ns


def slot_capacity_for(seconds: float, jobs_per_s: float) -> int:
    """Slots for ``seconds`` of jobs arriving at ``jobs_per_s`` while the consumer takes none (at least 16)."""
    return max(16, math.ceil(seconds * jobs_per_s))
