"""Clean stops on SIGINT and SIGTERM: every ``with`` block and ``finally`` clause on the way out runs.

SIGTERM's default action (what ``timeout``, ``kill`` and service managers send) ends a Python process at
once, without unwinding: a ``cell`` command that had made the emulated network, or started the emulator,
the plant twin or the vision worker (each in a session of its own, so a Ctrl-C at the terminal does not
reach them), left them running, orphaned, and the namespace up.

:func:`stop_on_signals` (the ``cell`` command calls it first) makes the first SIGINT or SIGTERM raise
:class:`StopRequested` in the main thread. It is a :class:`KeyboardInterrupt`, so what stops cleanly on a
Ctrl-C stops the same way on SIGTERM, and the command's clean-up runs: the network comes down, the children
are stopped. Every later signal is reported and otherwise ignored, so a second Ctrl-C or an impatient
sender does not cut the clean-up short (each clean-up step bounds its own waits). Code with a graceful stop
of its own (the simulated run's executive) installs its own handlers for a while and puts these back.
"""

from __future__ import annotations

import signal
import sys
from types import FrameType

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopRequested(KeyboardInterrupt):
    """A SIGINT or SIGTERM asked the process to stop; ``signum`` says which."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(f"stopped by {signal.Signals(signum).name}")

    @property
    def exit_status(self) -> int:
        """The shell's convention for a process ended by a signal: 128 + its number."""
        return 128 + self.signum


class _Stopper:
    def __init__(self) -> None:
        self.stopping = 0  # the signal that started the stop, 0 before

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        if self.stopping:
            print(f"\ncell: {signal.Signals(signum).name} while stopping: still cleaning up", file=sys.stderr,
                  flush=True)
            return
        self.stopping = signum
        raise StopRequested(signum)


_stopper = _Stopper()


def stop_on_signals() -> None:
    """From now on, the first SIGINT or SIGTERM raises :class:`StopRequested` in the main thread and later
    ones are ignored. A signal this process was started ignoring (a background job's SIGINT) stays ignored.
    Call it from the main thread."""
    for sig in _SIGNALS:
        if signal.getsignal(sig) is signal.SIG_IGN:
            continue
        signal.signal(sig, _stopper)


def stopping() -> int:
    """The signal that asked this process to stop, 0 if none did."""
    return _stopper.stopping
