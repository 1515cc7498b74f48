"""An asyncio event loop in a daemon thread of its own, for the links that serve or read the network.

The status endpoint, the job-link server and the job-link client each keep their sockets on such a loop so
that the cycle (or the vision worker) never waits on the network. The shape is the same for all three::

    lt = LoopThread("cell-endpoint")
    lt.start()                                # the loop runs
    port = lt.run(open_server(), timeout_s=5)  # a coroutine on the loop, its result (or exception) here
    lt.call(wake_someone)                     # from any thread, never blocking; ignored once the loop is gone
    lt.submit(send(conn, msg))                # a coroutine from any thread, not waited for
    lt.stop()                                 # every task cancelled and finished, the loop closed, thread joined

A loop thread runs once: a link that starts again makes a new one.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import threading
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

T = TypeVar("T")


class LoopThread:
    """One asyncio loop in one daemon thread named ``name`` (see the module docstring)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None

    @property
    def running(self) -> bool:
        """Whether the loop runs now (started and not stopped)."""
        loop = self._loop
        return loop is not None and loop.is_running() and not loop.is_closed()

    def start(self, timeout_s: float = 5.0) -> None:
        """Start the thread and return once its loop runs; :class:`RuntimeError` if it did not within
        ``timeout_s``, or if this loop thread was started before."""
        if self._thread is not None:
            raise RuntimeError(f"the loop thread {self.name} runs once; make a new one")
        loop = asyncio.new_event_loop()
        ready = threading.Event()
        self._loop = loop

        def run() -> None:
            asyncio.set_event_loop(loop)
            loop.call_soon(ready.set)
            try:
                loop.run_forever()
            finally:
                with contextlib.suppress(Exception):
                    loop.run_until_complete(loop.shutdown_asyncgens())
                loop.close()

        self._thread = threading.Thread(target=run, name=self.name, daemon=True)
        self._thread.start()
        if not ready.wait(timeout_s):
            raise RuntimeError(f"the loop thread {self.name} did not start")

    def submit(self, coro: Coroutine[Any, Any, T]) -> concurrent.futures.Future[T] | None:
        """Schedule ``coro`` on the loop from any thread; its future, or None (the coroutine closed unrun)
        when the loop is not running."""
        loop = self._loop
        if loop is None or loop.is_closed():
            coro.close()
            return None
        try:
            return asyncio.run_coroutine_threadsafe(coro, loop)
        except RuntimeError:  # closed meanwhile
            coro.close()
            return None

    def run(self, coro: Coroutine[Any, Any, T], timeout_s: float = 5.0) -> T:
        """Run ``coro`` on the loop and wait for it: its result, or the exception it raised; :class:`RuntimeError`
        when the loop does not run or the coroutine takes longer than ``timeout_s`` (it is cancelled then)."""
        fut = self.submit(coro)
        if fut is None:
            raise RuntimeError(f"the loop thread {self.name} is not running")
        try:
            return fut.result(timeout_s)
        except concurrent.futures.TimeoutError:
            fut.cancel()
            raise RuntimeError(f"{self.name}: no answer from its loop within {timeout_s:g} s") from None

    def call(self, fn: Callable[[], object]) -> None:
        """Call ``fn`` on the loop soon, from any thread, without waiting; nothing once the loop is gone."""
        loop = self._loop
        if loop is not None:
            with contextlib.suppress(RuntimeError):  # the loop closed meanwhile: nobody to call
                loop.call_soon_threadsafe(fn)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Cancel every task on the loop and let each finish, stop and close the loop, join the thread
        (waiting at most ``timeout_s`` for each). Stopping a loop thread that never started, or twice, does
        nothing."""
        loop, thread = self._loop, self._thread
        if loop is None or thread is None:
            return
        fut = self.submit(self._cancel_all())
        if fut is not None:
            with contextlib.suppress(concurrent.futures.TimeoutError, concurrent.futures.CancelledError):
                fut.result(timeout_s)
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(loop.stop)
        if thread is not threading.current_thread():
            thread.join(timeout_s)

    @staticmethod
    async def _cancel_all() -> None:
        me = asyncio.current_task()
        tasks = [t for t in asyncio.all_tasks() if t is not me]
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
