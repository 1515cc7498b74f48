"""The ledger's writer: a thread that commits rows in batches and never makes its producers wait.

Producers hand rows over in two ways, neither of which blocks or fails:

- :meth:`LedgerWriter.add` appends one row to a deque (the vision worker's decisions);
- :meth:`LedgerWriter.follow` registers a :class:`Follower`, which the writer thread asks for new rows at
  every round: it reads the append-only lists the cycle keeps anyway (the pick cycle's job ends, the
  controller's command audit, the alarms), so the 1 ms cycle does nothing at all for the ledger.

Every ``commit_every_s`` the thread inserts what has come and commits it in one transaction. When the
database refuses (the server is down, the disk is full) it rolls back, keeps every row and tries again,
waiting longer each time (up to 30 s) and saying so once per failure; :meth:`close` makes a last attempt
and reports how many rows it could not write. A committed row is durable: a process killed after the
commit keeps it (SQLite: WAL with ``synchronous=FULL``).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from cell.ledger.store import LedgerError, Store, open_store

log = logging.getLogger("cell.ledger")

Row = tuple[str, Sequence[Any]]  # (table, values in the table's column order)
MAX_RETRY_S = 30.0


class Follower:
    """New rows from a list that another thread only appends to (read here without a lock: appending and
    ``len`` are atomic in CPython, and an item once appended never changes)."""

    def __init__(self, items: Sequence[Any], table: str, to_row: Callable[[Any], Sequence[Any]]) -> None:
        self.items = items
        self.table = table
        self.to_row = to_row
        self.taken = 0

    def __call__(self) -> list[Row]:
        """The rows of the items appended since the last call."""
        n = len(self.items)
        new = [(self.table, self.to_row(self.items[i])) for i in range(self.taken, n)]
        self.taken = n
        return new


@dataclass
class WriterStats:
    """What the writer did: rows committed, commits, failed attempts, rows waiting, the last error."""

    rows: int = 0
    commits: int = 0
    failures: int = 0
    pending: int = 0
    last_error: str = ""


class LedgerWriter:
    """Writes rows to the store at ``location`` from its own thread (see the module docstring).

    Raises :class:`~cell.ledger.store.LedgerError` at construction when the store cannot be opened: a cell
    that cannot keep its ledger says so before it starts.
    """

    def __init__(self, location: str, *, commit_every_s: float = 0.2,
                 opener: Callable[[str], Store] = open_store) -> None:
        self.location = location
        self.commit_every_s = commit_every_s
        self._opener = opener
        self._store: Store | None = opener(location)
        self.where = self._store.where
        self._rows: deque[Row] = deque()
        self._batch: list[Row] = []  # taken from producers, not yet committed
        self._followers: list[Follower] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()  # one round at a time (the thread's, or flush()'s)
        self.stats = WriterStats()
        self._retry_at = 0.0
        self._retry_s = 0.5

    # --- producers ------------------------------------------------------------------------------------
    def add(self, table: str, row: Sequence[Any]) -> None:
        """One row for ``table`` (never blocks)."""
        self._rows.append((table, row))

    def follow(self, follower: Follower) -> Follower:
        """Ask ``follower`` for rows at every round; returns it."""
        self._followers.append(follower)
        return follower

    # --- lifecycle ------------------------------------------------------------------------------------
    def start(self) -> LedgerWriter:
        """Start the thread; returns self."""
        self._thread = threading.Thread(target=self._run, name="ledger-writer", daemon=True)
        self._thread.start()
        return self

    def flush(self) -> bool:
        """One round now, in the caller's thread: True when everything handed over so far is committed."""
        with self._lock:
            return self._round(force=True)

    def close(self, timeout_s: float = 10.0) -> int:
        """Stop the thread, commit what is left (trying until ``timeout_s``) and close the store; the number
        of rows that could not be written (0 when all are in), said in the log."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        deadline = time.monotonic() + timeout_s
        while not self.flush() and time.monotonic() < deadline:
            time.sleep(min(1.0, max(0.0, deadline - time.monotonic())))
        left = len(self._batch) + len(self._rows)
        if left:
            log.error("ledger %s: %d rows could not be written (%s)", self.where, left, self.stats.last_error)
        if self._store is not None:
            try:
                self._store.close()
            except Exception as exc:  # closing a broken connection: nothing more to lose
                log.warning("ledger %s: closing failed: %s", self.where, exc)
            self._store = None
        return left

    def __enter__(self) -> LedgerWriter:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the thread -----------------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.wait(self.commit_every_s):
            with self._lock:
                self._round(force=False)

    def _take(self) -> None:
        for f in self._followers:
            self._batch += f()
        while self._rows:
            self._batch.append(self._rows.popleft())

    def _round(self, *, force: bool) -> bool:
        self._take()
        self.stats.pending = len(self._batch)
        if not self._batch:
            return True
        if not force and time.monotonic() < self._retry_at:
            return False
        try:
            store = self._store or self._opener(self.location)
            self._store = store
            by_table: dict[str, list[Sequence[Any]]] = {}
            for table, row in self._batch:
                by_table.setdefault(table, []).append(row)
            for table, rows in by_table.items():
                store.insert(table, rows)
            store.commit()
        except Exception as exc:  # the database's own errors differ by driver; every one keeps the rows
            self._failed(exc)
            return False
        self.stats.rows += len(self._batch)
        self.stats.commits += 1
        if self.stats.failures and self.stats.last_error:
            log.warning("ledger %s: writing again, %d rows caught up", self.where, len(self._batch))
            self.stats.last_error = ""
        self._batch = []
        self.stats.pending = 0
        self._retry_s = 0.5
        return True

    def _failed(self, exc: Exception) -> None:
        text = " ".join(str(exc).split()) or type(exc).__name__
        if text != self.stats.last_error:
            log.error("ledger %s: write failed, %d rows kept for the next try: %s", self.where,
                      len(self._batch), text)
        self.stats.failures += 1
        self.stats.last_error = text
        store, self._store = self._store, None
        if store is not None:
            try:
                store.rollback()
                self._store = store
            except Exception:  # a lost connection: open a new one at the next try
                try:
                    store.close()
                except Exception as close_exc:
                    log.debug("ledger %s: closing a dead connection: %s", self.where, close_exc)
        self._retry_at = time.monotonic() + self._retry_s
        self._retry_s = min(MAX_RETRY_S, 2 * self._retry_s)


def try_writer(location: str, *, log_to: Any = None, commit_every_s: float = 0.2) -> LedgerWriter:
    """A started writer at ``location``; raises :class:`LedgerError` (one line) when it cannot open."""
    w = LedgerWriter(location, commit_every_s=commit_every_s)
    if log_to is not None:
        print(f"ledger: {w.where}", file=log_to, flush=True)
    return w.start()


__all__ = ["Follower", "LedgerError", "LedgerWriter", "Row", "WriterStats", "try_writer"]
