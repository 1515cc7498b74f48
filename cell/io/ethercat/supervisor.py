"""Bus recovery off the cycle: a supervisor thread owns :meth:`Bus.recover`, as SOEM's own ``ecatcheck`` does.

SOEM's examples run the process-data loop in one thread and ``ecatcheck`` in another: every 10 ms it looks
at the group's state and, when slaves left OP, acknowledges errors, reconfigures power-cycled slaves,
recovers lost ones and asks for OP again. Here the cycle never calls ``recover()`` (which may take seconds);
it asks for a recovery and goes on:

* :meth:`BusSupervisor.request_recovery` sets a flag (no lock, no allocation; a plain attribute store,
  atomic under the GIL). The supervisor thread looks at the flag every ``period_s`` and serves it.
* :attr:`BusSupervisor.state` is all the cycle sees: ``RECOVERING`` from the request until the attempt ends,
  then ``OK`` or ``FAILED`` with :attr:`BusSupervisor.reason`.
* :meth:`BusSupervisor.exchange` is the cycle's exchange. One lock guards every use of the bus: the thread
  holds it (blocking) for each ``recover()`` attempt; the cycle only *tries* it and, when the supervisor
  holds the bus, sends nothing and returns ``BUS_BUSY`` (a result code, as every cycle outcome is).

Why a lock at all: pysoem is not re-entrant across threads. Two interleaved ``send_processdata`` /
``receive_processdata`` pairs share SOEM's index stack, and the cycle's receive would take the supervisor's
frames. While the supervisor recovers it therefore owns the bus and exchanges process data itself (slaves
reach OP only while they get frames), sending the outputs the cycle last wrote; the cycle keeps running
on the wall clock, with stale inputs, and the state machine holds (homing waits for the bus).

What the lock cannot stop: pysoem holds the GIL inside most of its calls (``state_check``, ``read_state``,
``write_state``, a slave's ``recover``/``reconfig``), so a call made by the supervisor stops the cycle's
thread for as long as the call lasts. :meth:`cell.io.ethercat.soem.SoemBus.recover` therefore waits for states by
polling (one frame per poll, sleeping between polls) instead of ``state_check`` with a long timeout, and
receives its frames with the GIL released; what remains is a few frame round trips per call.

Not started (lockstep runs and unit tests, where a simulated clock stands still while the cycle runs), the
supervisor makes one attempt at once, inside :meth:`request_recovery`, so a lockstep run stays deterministic.
"""

from __future__ import annotations

import enum
import logging
import threading
import time
from collections.abc import Callable
from types import TracebackType

from cell.io.ethercat.bus import Bus, BusState, ExchangeResult

log = logging.getLogger("cell.io.ethercat.supervisor")

_BUSY = (ExchangeResult.BUS_BUSY, 0)


class RecoveryState(enum.Enum):
    """What the supervisor is doing about the bus, as the cycle sees it."""

    OK = "ok"  # nothing asked, or the last recovery brought the bus back to ACTIVE
    RECOVERING = "recovering"  # asked, or an attempt is under way
    FAILED = "failed"  # the last recovery gave up; ``reason`` says why


class BusSupervisor:
    """Owns the recovery of ``bus``; the cycle exchanges through :meth:`exchange` and asks with
    :meth:`request_recovery`. ``period_s``: how often the thread looks for a request; ``timeout_s``: how long
    one request is retried (every ``retry_s``) before it fails."""

    def __init__(self, bus: Bus, period_s: float = 0.005, *, timeout_s: float = 10.0, retry_s: float = 0.1,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.bus = bus
        self.period_s = period_s
        self.timeout_s = timeout_s
        self.retry_s = retry_s
        self._clock = clock
        self._lock = threading.Lock()
        self._pending = False  # written by the cycle (True) and the thread (False, when it takes the request)
        self._busy = False  # written by the thread only
        self._result = RecoveryState.OK
        self.reason = ""  # why the last recovery failed; the whole fault text, ready for the cycle
        self.recoveries = 0  # requests served
        self.failures = 0
        self.attempts = 0  # recover() calls
        self.busy_exchanges = 0  # cycles that found the bus held by the supervisor
        self.last_recovery_s = 0.0  # how long the last request took
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # --- what the cycle calls ------------------------------------------------------------------
    def exchange(self) -> tuple[ExchangeResult, int]:
        """The bus's exchange, or ``(BUS_BUSY, 0)`` with nothing sent while the supervisor holds the bus.
        Never blocks, never raises."""
        lock = self._lock
        if not lock.acquire(False):
            self.busy_exchanges += 1
            return _BUSY
        try:
            return self.bus.exchange()
        finally:
            lock.release()

    def request_recovery(self) -> None:
        """Ask for the bus to be brought back. Started: sets a flag and returns. Not started: one attempt now."""
        self._pending = True
        if self._thread is None:
            self._serve(retry=False)

    @property
    def state(self) -> RecoveryState:
        """RECOVERING from a request until its attempt ends, then OK or FAILED (see :attr:`reason`)."""
        if self._pending or self._busy:
            return RecoveryState.RECOVERING
        return self._result

    @property
    def running(self) -> bool:
        """True while the supervisor thread runs."""
        return self._thread is not None and self._thread.is_alive()

    # --- lifecycle (outside the cycle) ---------------------------------------------------------
    def start(self) -> BusSupervisor:
        """Start the supervisor thread (a daemon); returns self."""
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="bus-supervisor", daemon=True)
            self._thread.start()
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the thread (an attempt under way ends first, within ``timeout_s``); safe to call twice."""
        thread = self._thread
        if thread is None:
            return
        self._stop.set()
        thread.join(timeout_s)
        if thread.is_alive():
            log.warning("the bus supervisor did not stop within %.1f s", timeout_s)
        self._thread = None

    def __enter__(self) -> BusSupervisor:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    # --- the thread ----------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            if self._pending:
                self._serve(retry=True)

    def _serve(self, retry: bool) -> None:
        """One request: ``recover()`` under the lock until the bus is ACTIVE, retried until ``timeout_s``."""
        self._busy = True  # before the flag is cleared, so the state never reads OK in between
        self._pending = False
        t0 = self._clock()
        deadline = t0 + self.timeout_s
        ok = False
        why = ""
        attempts = 0
        while True:
            attempts += 1
            self.attempts += 1
            with self._lock:
                try:
                    ok = self.bus.recover() and self.bus.state is BusState.ACTIVE
                    if not ok:
                        lost = self.bus.lost_slaves()
                        why = (f"slave(s) {', '.join(map(str, lost))} not back" if lost
                               else f"the bus is {self.bus.state.value}")
                except Exception as exc:  # a recovery step that failed on the wire: try again, report at the end
                    ok = False
                    why = f"{type(exc).__name__}: {exc}"
            if ok or not retry or self._stop.is_set() or self._clock() >= deadline:
                break
            self._stop.wait(self.retry_s)
        self.last_recovery_s = self._clock() - t0
        self.recoveries += 1
        if ok:
            self.reason = ""
            self._result = RecoveryState.OK
            log.info("bus recovered in %.3f s (%d attempt(s))", self.last_recovery_s, attempts)
        else:
            self.failures += 1
            self.reason = f"EtherCAT bus fault: recovery failed after {self.last_recovery_s:.1f} s ({why})"
            self._result = RecoveryState.FAILED
            log.warning("%s", self.reason)
        self._busy = False
