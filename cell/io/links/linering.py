"""Detector lines between processes on one host: a ring of lines in shared memory.

The plant (or a scanner's driver process) writes every line as it comes; the vision worker reads them as a
:class:`cell.io.links.lines.LineSource`. The writer never waits: a reader that falls more than ``capacity``
lines behind loses the oldest (counted in :attr:`LineRingReader.lost`, and the acquisition sees the gap
in the line indices). The ring keeps the last ``capacity`` lines, so a vision worker that died and came
back resumes at the line it needs (:meth:`LineRingReader.seek`; the worker stores that line in the ring's
header, :meth:`LineRingReader.checkpoint`).

Header (little-endian, 128 bytes): magic "CELLLINE", version u32, pixels u32, capacity u32, pad, then
``head`` u64 (lines written), ``checkpoint`` u64 (line index + 1 a restarted reader should begin at; 0 =
none), writer pid, reader pid, ``read`` u64 (the number of the last line the reader took). Slot: ``seq``
u64 (the line's number, 1, 2, …; 0 while being written),
line index i64, encoder count i64, t_ns i64, HE uint16[pixels], TE uint16[pixels]. A reader copies a slot
and takes it only if its seq was the expected one before and after the copy (a seqlock without a lock).
"""

from __future__ import annotations

import os
import struct
from multiprocessing import shared_memory
from typing import Self

import numpy as np

from cell.io.links import shm as segments
from cell.io.links.lines import Line

MAGIC = b"CELLLINE"
VERSION = 1
HEADER_BYTES = 128
_HEADER = struct.Struct("<8sIIII")
_H_HEAD, _H_CHECKPOINT, _H_WRITER, _H_READER, _H_READ = 32, 40, 48, 56, 64
_META = struct.Struct("<Qqqq")
_U64 = struct.Struct("<Q")


class LineRingError(RuntimeError):
    """A segment that is not a line ring of this version and size."""


class _LineRing(segments.Segment):
    def __init__(self, shm: shared_memory.SharedMemory, *, owner: bool) -> None:
        super().__init__(shm, owner=owner)
        buf = self._buf
        magic, version, pixels, capacity, _ = _HEADER.unpack_from(buf, 0)
        if magic != MAGIC or version != VERSION:
            raise LineRingError(f"shared memory {shm.name!r} is not a version-{VERSION} line ring")
        self.pixels = int(pixels)
        self.capacity = int(capacity)
        self.slot_bytes = _META.size + 4 * self.pixels
        if shm.size < HEADER_BYTES + self.capacity * self.slot_bytes:
            raise LineRingError(f"line ring {shm.name!r} is shorter than its {capacity} slots")

    @classmethod
    def create(cls, name: str | None, pixels: int, capacity: int) -> Self:
        """A new, empty ring for lines of ``pixels`` pixels (the caller owns it and unlinks it on close)."""
        slot = _META.size + 4 * pixels
        size = HEADER_BYTES + capacity * slot
        shm = segments.create(name, size)
        assert shm.buf is not None
        shm.buf[:HEADER_BYTES] = bytes(HEADER_BYTES)
        for k in range(capacity):  # every slot's seq 0 (the rest need not be cleared)
            _U64.pack_into(shm.buf, HEADER_BYTES + k * slot, 0)
        _HEADER.pack_into(shm.buf, 0, MAGIC, VERSION, pixels, capacity, 0)
        return cls(shm, owner=True)


    @property
    def head(self) -> int:
        """Lines written so far."""
        return self._get(_H_HEAD)

    @property
    def read_count(self) -> int:
        """The number of the last line the reader took (how far behind the writer it is: head − this)."""
        return self._get(_H_READ)

    def _slot(self, seq: int) -> int:
        return HEADER_BYTES + ((seq - 1) % self.capacity) * self.slot_bytes


class LineRingWriter(_LineRing):
    """The writing side: :meth:`write` every line, never waits."""

    def __init__(self, shm: shared_memory.SharedMemory, *, owner: bool) -> None:
        super().__init__(shm, owner=owner)
        self._set(_H_WRITER, os.getpid())

    def write(self, line: Line) -> bool:
        """Put ``line`` into the ring; False (and nothing written) if its arrays are not ``pixels`` uint16."""
        p = self.pixels
        for a in (line.he, line.te):
            if not isinstance(a, np.ndarray) or a.shape != (p,):
                return False
        seq = self.head + 1
        off = self._slot(seq)
        _U64.pack_into(self._buf, off, 0)
        struct.pack_into("<qqq", self._buf, off + 8, line.line_index, line.encoder_count, line.t_ns)
        body = off + _META.size
        self._buf[body: body + 2 * p] = np.ascontiguousarray(line.he, dtype=np.uint16).tobytes()
        self._buf[body + 2 * p: body + 4 * p] = np.ascontiguousarray(line.te, dtype=np.uint16).tobytes()
        _U64.pack_into(self._buf, off, seq)
        self._set(_H_HEAD, seq)
        return True


class LineRingReader(_LineRing):
    """The reading side, a :class:`cell.io.links.lines.LineSource` (never blocks)."""

    def __init__(self, shm: shared_memory.SharedMemory, *, owner: bool) -> None:
        super().__init__(shm, owner=owner)
        self._set(_H_READER, os.getpid())
        self._next = 1
        self.lost = 0

    def oldest_seq(self) -> int:
        """The number of the oldest line the ring still holds (head + 1 when empty)."""
        return max(1, self.head - self.capacity + 1)

    def read(self) -> Line | None:
        """The next line, or None when none has arrived; lines the writer overwrote before they were read
        are skipped and counted in :attr:`lost`."""
        head = self.head
        if self._next > head:
            return None
        oldest = head - self.capacity + 1
        if self._next < oldest:
            self.lost += oldest - self._next
            self._next = oldest
        seq = self._next
        off = self._slot(seq)
        if self._get(off) != seq:
            return None  # being overwritten right now: the next call skips it as lost
        index, count, t_ns = struct.unpack_from("<qqq", self._buf, off + 8)
        body = off + _META.size
        p = self.pixels
        he = np.frombuffer(self._buf, dtype=np.uint16, count=p, offset=body).copy()
        te = np.frombuffer(self._buf, dtype=np.uint16, count=p, offset=body + 2 * p).copy()
        if self._get(off) != seq:
            self.lost += 1
            self._next += 1
            return None
        self._next += 1
        self._set(_H_READ, seq)
        return Line(he=he, te=te, line_index=int(index), encoder_count=int(count), t_ns=int(t_ns))

    def seek(self, line_index: int) -> int:
        """Read next from the oldest line held whose index is ≥ ``line_index`` (the newest if none is);
        returns the index it will read next (−1 when the ring is empty)."""
        head = self.head
        lo, hi = self.oldest_seq(), head
        if hi < lo:
            self._next = head + 1
            return -1
        while lo < hi:  # line indices grow with seq
            mid = (lo + hi) // 2
            if self._index_of(mid) < line_index:
                lo = mid + 1
            else:
                hi = mid
        self._next = lo
        return self._index_of(lo)

    def seek_end(self) -> None:
        """Read only lines written from now on."""
        self._next = self.head + 1

    def _index_of(self, seq: int) -> int:
        return int(struct.unpack_from("<q", self._buf, self._slot(seq) + 8)[0])

    def checkpoint(self, line_index: int) -> None:
        """Store the line a restarted reader must begin at."""
        self._set(_H_CHECKPOINT, line_index + 1)

    def stored_checkpoint(self) -> int | None:
        """The line stored by :meth:`checkpoint` (by this or an earlier reader), or None."""
        v = self._get(_H_CHECKPOINT)
        return v - 1 if v else None
