"""Clocks for the executive: the real monotonic clock, and a simulated one that steps without sleeping.

Only the executive asks a clock for the time; everything it calls gets ``now_ns`` passed in.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol


class Clock(Protocol):
    """Monotonic nanoseconds and a way to wait for a deadline."""

    def now_ns(self) -> int:
        """The current time."""
        ...

    def sleep_until(self, deadline_ns: int) -> None:
        """Return at (or as soon as possible after) ``deadline_ns``."""
        ...


class RealClock:
    """``time.monotonic_ns`` with a sleep that ends in a short busy-wait, for punctual wake-ups.

    The kernel's sleep overshoots by tens of microseconds on a VM; sleeping until ``spin_ns`` before the
    deadline and spinning the rest trades a little CPU for much less lateness.
    """

    def __init__(self, spin_ns: int = 50_000) -> None:
        self.spin_ns = spin_ns

    def now_ns(self) -> int:
        """``time.monotonic_ns()``."""
        return time.monotonic_ns()

    def sleep_until(self, deadline_ns: int) -> None:
        """Sleep, then spin the last ``spin_ns``."""
        remaining = deadline_ns - time.monotonic_ns()
        if remaining > self.spin_ns:
            time.sleep((remaining - self.spin_ns) * 1e-9)
        while time.monotonic_ns() < deadline_ns:
            pass


class SimClock:
    """A clock that jumps to each deadline: lockstep runs take no wall time and are deterministic.

    ``advance(ns)`` lets a test model time spent inside a cycle (e.g. a slow update).
    """

    def __init__(self, start_ns: int = 0) -> None:
        self._now = start_ns

    def now_ns(self) -> int:
        """The simulated time."""
        return self._now

    def sleep_until(self, deadline_ns: int) -> None:
        """Jump to the deadline (never backwards)."""
        if deadline_ns > self._now:
            self._now = deadline_ns

    def advance(self, ns: int) -> None:
        """Let ``ns`` nanoseconds pass."""
        self._now += ns


class LockstepClock(SimClock):
    """A :class:`SimClock` whose wait for the next deadline first runs the hooks a composition root gave it.

    This is how a lockstep run keeps the executive's loop untouched (as ``use_sim_time`` does in
    ros2_control): a hook may advance the simulated plant by one period, or wait while a worker process lags,
    before time jumps to the deadline. Hooks run in the order they were added, each with the deadline it
    leads up to; a hook must not raise (the executive would take it for the cycle task's error) — it may ask
    the executive to stop instead.
    """

    def __init__(self, start_ns: int = 0) -> None:
        super().__init__(start_ns)
        self.hooks: list[Callable[[int], None]] = []

    def add_hook(self, hook: Callable[[int], None]) -> None:
        """Run ``hook(deadline_ns)`` before every jump from now on."""
        self.hooks.append(hook)

    def sleep_until(self, deadline_ns: int) -> None:
        """Run every hook, then jump to the deadline (never backwards)."""
        for hook in self.hooks:
            hook(deadline_ns)
        super().sleep_until(deadline_ns)
