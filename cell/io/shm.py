"""Shared-memory segments with one owner: the owner makes and removes a segment, others only attach.

Python 3.11's ``SharedMemory`` registers every segment it opens with the resource tracker, which removes
it when that process exits — so a vision worker that attached to the controller's ring would take the
ring with it when it ends. :func:`attach` undoes that registration, except for a segment this very process
made (the tracker holds one entry per name: undoing it would make the owner's own clean-up complain).
"""

from __future__ import annotations

import contextlib
from multiprocessing import resource_tracker, shared_memory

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
