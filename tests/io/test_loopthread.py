"""The threaded asyncio loop the links share, and the field checks they share."""

from __future__ import annotations

import asyncio
import threading

import pytest

from cell.io.links import validate as v
from cell.io.links.loopthread import LoopThread


def test_a_loop_thread_runs_coroutines_and_stops_cleanly() -> None:
    lt = LoopThread("test-loop")
    lt.start()
    assert lt.running
    assert lt.run(asyncio.sleep(0, result=42)) == 42
    names: list[str] = []
    done = threading.Event()
    lt.call(lambda: (names.append(threading.current_thread().name), done.set()))
    assert done.wait(2.0) and names == ["test-loop"]

    async def boom() -> None:
        raise OSError("address in use")

    with pytest.raises(OSError, match="address in use"):
        lt.run(boom())
    cancelled = threading.Event()

    async def forever() -> None:
        try:
            await asyncio.sleep(3600)
        finally:
            cancelled.set()

    assert lt.submit(forever()) is not None
    lt.stop()
    assert cancelled.is_set() and not lt.running
    assert lt.submit(asyncio.sleep(0)) is None  # closed, not raised: callers from the cycle never see an error
    lt.call(lambda: None)
    with pytest.raises(RuntimeError, match="not running"):
        lt.run(asyncio.sleep(0))
    with pytest.raises(RuntimeError, match="runs once"):
        lt.start()
    lt.stop()  # twice: nothing


def test_a_coroutine_that_takes_too_long_is_cancelled() -> None:
    lt = LoopThread("test-slow")
    lt.start()
    try:
        with pytest.raises(RuntimeError, match="no answer"):
            lt.run(asyncio.sleep(10), timeout_s=0.05)
    finally:
        lt.stop()


@pytest.mark.parametrize(("check", "match", "kind"), [
    (lambda: v.fields({"a": 1, "z": 2}, "msg", ("a", "b")), "^msg: missing b; unknown z$", "bad field"),
    (lambda: v.integer(True, "msg.n"), "^msg.n must be an integer, not bool$", "bad field"),
    (lambda: v.number(float("inf"), "msg.x"), "^msg.x must be finite$", "bad field"),
    (lambda: v.text("", "msg.token", 10, 1), "^msg.token must be a non-empty string of at most 10", "bad field"),
    (lambda: v.envelope("[]", 1, ("a",)), "JSON object", "not an object"),
    (lambda: v.envelope('{"v": 1, "type": "b"}', 1, ("a",)), "expected one of a", "wrong type"),
    (lambda: v.envelope(b"{}", 1, ("a",), text_only=True), "text frames", "binary frame"),
    (lambda: v.envelope("x" * 20, 1, ("a",), max_bytes=10), "20 bytes", "oversized"),
])
def test_the_field_checks_name_the_path_and_the_kind(check: object, match: str, kind: str) -> None:
    with pytest.raises(v.ProtocolError, match=match) as err:
        check()  # type: ignore[operator]
    assert err.value.kind == kind
    assert v.at("job.batteries", 2) == "job.batteries[2]" and v.at("", "job") == "job"
