"""Shared-memory segments with one owner: the owner makes and removes a segment, others only attach.

Python 3.11's ``SharedMemory`` registers every segment it opens with the resource tracker, which removes
it when that process exits — so a vision worker that attached to the controller's ring would take the
ring with it when it ends. :func:`attach` undoes that registration, except for a segment this very process
made (the tracker holds one entry per name: undoing it would make the owner's own clean-up complain).
"""

from __future__ import annotations

import contextlib
import struct
from multiprocessing import resource_tracker, shared_memory
from typing import Self

_MADE_HERE: set[str] = set()


def create(name: str | None, size: int) -> shared_memory.SharedMemory:
    """A new segment owned by this process (FileExistsError if ``name`` is taken)."""
    shm = shared_memory.SharedMemory(name=name, create=True, size=size)
    _MADE_HERE.add(shm._name)  # type: ignore[attr-defined]
    return shm


def attach(name: str) -> shared_memory.SharedMemory:
    """The existing segment ``name`` (FileNotFoundError if there is none), not removed when this process ends."""
    shm = shared_memory.SharedMemory(name=name, create=False)
    if shm._name not in _MADE_HERE:  # type: ignore[attr-defined]
        with contextlib.suppress(Exception):
            resource_tracker.unregister(shm._name, "shared_memory")  # type: ignore[attr-defined]
    return shm


def remove(shm: shared_memory.SharedMemory) -> None:
    """Close and remove a segment this process owns (nothing if it is already gone)."""
    shm.close()
    with contextlib.suppress(FileNotFoundError):
        shm.unlink()
    _MADE_HERE.discard(shm._name)  # type: ignore[attr-defined]


class Segment:
    """One side's handle on a segment: :meth:`close` lets go, and the owner also removes it; 64-bit header
    fields by byte offset. Subclasses check the layout in ``__init__`` and make segments in ``create``."""

    _U64 = struct.Struct("<Q")

    def __init__(self, shm: shared_memory.SharedMemory, *, owner: bool) -> None:
        self._shm = shm
        self._owner = owner
        self.name = shm.name
        buf = shm.buf
        assert buf is not None
        self._buf = buf
        self._closed = False

    @classmethod
    def attach(cls, name: str) -> Self:
        """The existing segment ``name`` as this kind; closing it leaves it in place (FileNotFoundError when
        there is none; the subclass's error when its layout does not match, the segment then let go)."""
        shm = attach(name)
        try:
            return cls(shm, owner=False)
        except Exception:
            shm.close()
            raise

    def close(self) -> None:
        """Let go of the segment; the owner also removes it. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        del self._buf
        if self._owner:
            remove(self._shm)
        else:
            self._shm.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _get(self, off: int) -> int:
        return int(self._U64.unpack_from(self._buf, off)[0])

    def _set(self, off: int, value: int) -> None:
        self._U64.pack_into(self._buf, off, value)
