"""The WebSocket job link over real loopback sockets: schema, order, resume, validation, auth, gaps."""

from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
import websockets
from websockets.asyncio.client import ClientConnection, connect
from websockets.asyncio.server import ServerConnection, serve

from cell.io.links.endpoint import ProtocolError
from cell.io.links.joblink import (
    BATTERY_CLASSES,
    JobLinkClient,
    JobLinkServer,
    LinkProtocolError,
    job_from_dict,
    job_to_dict,
    parse_link_message,
)
from cell.io.links.jobs import Battery, Job

TOKEN = "s3cret"
FAST: dict[str, Any] = {"backoff_s": (0.02, 0.2)}


def make_job(i: int) -> Job:
    """Job ``i`` (its job id is its sequence number), with 0–3 batteries of varying classes."""
    return Job(job_id=i, device_id=1000 + i, centre_mm=(-1234.5 + i, 400.25 - i / 7), size_mm=(150.0, 70.5),
               angle_rad=0.1 * (i % 30) - 1.5, encoder_count=-5 + 37 * i, acquired_ns=10**15 + i * 1_000_003,
               window_id=i // 2,
               batteries=tuple(Battery(BATTERY_CLASSES[(i + k) % 4], (-1230.0 + k, 401.0 - k), (18.0, 65.0 + k),
                                       0.5 + 0.1 * k) for k in range(i % 4)))


def wait_until(pred: Callable[[], bool], timeout_s: float = 5.0, what: str = "") -> None:
    """Poll ``pred`` every 10 ms until it holds; fail the test at the deadline."""
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what or pred}")
        time.sleep(0.01)


def drain(client: JobLinkClient) -> list[Job]:
    out = []
    while (job := client.pop()) is not None:
        out.append(job)
    return out


@pytest.fixture
def server() -> Iterator[JobLinkServer]:
    srv = JobLinkServer(TOKEN, max_message_bytes=4096, heartbeat_s=0.2, hello_timeout_s=0.5)
    srv.start()
    try:
        yield srv
    finally:
        srv.stop()


@pytest.fixture
def clients() -> Iterator[Callable[..., JobLinkClient]]:
    made: list[JobLinkClient] = []

    def make(url: str, token: str = TOKEN, **kw: Any) -> JobLinkClient:
        c = JobLinkClient(url, token, **{**FAST, **kw})
        c.start()
        made.append(c)
        return c

    yield make
    for c in made:
        c.stop()


async def _next_of(ws: ClientConnection, kind: str) -> dict[str, Any]:
    """The next message of type ``kind`` (heartbeats and others skipped)."""
    while True:
        msg: dict[str, Any] = json.loads(await asyncio.wait_for(ws.recv(), 3.0))
        if msg["type"] == kind:
            return msg


# --- schema ------------------------------------------------------------------------------------------------
def test_a_job_survives_its_json_form_with_every_field_intact() -> None:
    for i in range(1, 9):
        job = make_job(i)
        assert job_from_dict(json.loads(json.dumps(job_to_dict(job)))) == job


def test_numpy_numbers_from_the_worker_go_out_as_plain_json_numbers() -> None:
    import numpy as np

    job = Job(np.int64(7), 8, (np.float32(1.5), np.float64(-2.25)), (np.float32(10.0), 5), np.float32(0.25),
              np.int64(-7), 10, 1, (Battery("pouch", (1.0, 2.0), (3.0, 4.0), np.float32(0.75)),))
    text = json.dumps(job_to_dict(job))
    assert job_from_dict(json.loads(text)) == job


def _set(path: tuple[Any, ...], value: Any) -> Callable[[dict[str, Any]], None]:
    def edit(d: dict[str, Any]) -> None:
        for p in path[:-1]:
            d = d[p]
        d[path[-1]] = value
    return edit


@pytest.mark.parametrize(("edit", "match"), [
    (_set(("batteries", 0, "confidence"), 1.5), r"confidence = 1.5 is outside \[0, 1\]"),
    (_set(("batteries", 0, "confidence"), float("nan")), "confidence must be finite"),
    (_set(("centre_mm",), [float("inf"), 1.0]), "centre_mm must be finite"),
    (_set(("size_mm",), [0.0, 10.0]), "size_mm .* must be > 0"),
    (_set(("size_mm",), [10.0]), "size_mm must be a pair"),
    (_set(("batteries", 0, "cls"), "lithium"), "unknown class 'lithium'"),
    (_set(("batteries",), [{}] * 65), "65 batteries"),
    (_set(("job_id",), True), "job_id must be an integer, not bool"),
    (_set(("encoder_count",), 1.0), "encoder_count must be an integer, not float"),
    (_set(("acquired_ns",), -1), "acquired_ns = -1 is outside"),
    (_set(("angle_rad",), "0.5"), "angle_rad must be a number, not str"),
    (_set(("window_id",), 2**63), "window_id = .* is outside"),
    (lambda d: d.pop("device_id"), "missing device_id"),
    (_set(("colour",), "red"), "unknown colour"),
])
def test_a_job_that_breaks_the_schema_is_refused_with_the_reason(
        edit: Callable[[dict[str, Any]], None], match: str) -> None:
    d = job_to_dict(make_job(3))
    edit(d)
    with pytest.raises(ProtocolError, match=match):
        job_from_dict(d)


def test_the_server_will_not_publish_what_a_client_would_refuse() -> None:
    srv = JobLinkServer(TOKEN)
    bad_battery = Battery("pouch", (0.0, 0.0), (10.0, 10.0), float("nan"))
    with pytest.raises(ProtocolError, match="confidence must be finite"):
        srv.publish(1, Job(1, 1, (0.0, 0.0), (10.0, 10.0), 0.0, 0, 0, 0, (bad_battery,)))
    with pytest.raises(ProtocolError, match="unknown class 'lithium'"):
        lithium = Battery("lithium", (0.0, 0.0), (1.0, 1.0), 0.5)
        srv.publish(1, Job(1, 1, (0.0, 0.0), (10.0, 10.0), 0.0, 0, 0, 0, (lithium,)))
    with pytest.raises(ValueError, match="sequence number"):
        srv.publish(0, make_job(1))
    assert srv.last_seq == 0


@pytest.mark.parametrize(("raw", "kind"), [
    ("{not json", "not JSON"),
    ('{"v": 1, "type": "hello", "token": "x", "resume_after": NaN}', "not JSON"),
    ("[1, 2]", "not an object"),
    ('{"v": 2, "type": "hello", "token": "x", "resume_after": 0}', "wrong version"),
    ('{"v": true, "type": "hello", "token": "x", "resume_after": 0}', "wrong version"),
    ('{"v": 1, "type": "dance"}', "wrong type"),
    ('{"v": 1, "type": "hello", "token": "x"}', "bad field"),
    ('{"v": 1, "type": "hello", "token": "x", "resume_after": -1}', "bad field"),
    ('{"v": 1, "type": "hello", "token": "", "resume_after": 0}', "bad field"),
    ('{"v": 1, "type": "hello", "token": "x", "resume_after": 0, "admin": true}', "bad field"),
    ('"' + "x" * 5000 + '"', "oversized"),
    (b'{"v": 1}', "binary frame"),
])
def test_a_malformed_message_is_refused_with_its_kind(raw: str | bytes, kind: str) -> None:
    with pytest.raises(LinkProtocolError) as err:
        parse_link_message(raw, ("hello",), max_bytes=4096)
    assert err.value.kind == kind and str(err.value).startswith(kind)


def test_binds_to_loopback_by_default() -> None:
    srv = JobLinkServer(TOKEN)
    assert srv.host == "127.0.0.1"
    srv.start()
    try:
        assert srv.bound and all(host == "127.0.0.1" for host, _ in srv.bound)
        assert srv.url == f"ws://127.0.0.1:{srv.port}"
    finally:
        srv.stop()
    with pytest.raises(ValueError, match="token"):
        JobLinkServer("")
    with pytest.raises(ValueError, match="token"):
        JobLinkClient(srv.url, "")


# --- the link --------------------------------------------------------------------------------------------------
def test_jobs_arrive_in_order_with_all_fields_intact(
        server: JobLinkServer, clients: Callable[..., JobLinkClient]) -> None:
    client = clients(server.url)
    wait_until(lambda: client.connected, what="the client to connect")
    jobs = [make_job(i) for i in range(1, 51)]
    for i, job in enumerate(jobs, start=1):
        server.publish(i, job)
    wait_until(lambda: len(client) == 50, what="50 jobs")
    assert drain(client) == jobs
    assert client.pop() is None
    assert (client.last_seq, client.gaps, client.doubled, client.overflows, client.rejected) == (50, 0, 0, 0, {})
    with pytest.raises(ValueError, match="does not follow"):
        server.publish(50, make_job(50))


def test_the_client_learns_when_the_workers_flat_field_was_taken_and_an_older_client_just_skips_the_message(
        server: JobLinkServer, clients: Callable[..., JobLinkClient]) -> None:
    server.flat_taken_s = 1_766_570_400
    client = clients(server.url)
    wait_until(lambda: client.flat_taken_s == 1_766_570_400, what="the calibration message")
    server.flat_taken_s = 1_766_600_000  # a worker that took its flat field again says so
    server.publish(1, make_job(1))
    wait_until(lambda: client.flat_taken_s == 1_766_600_000 and len(client) == 1, what="the new time and a job")
    assert client.rejected == {}

    async def old_client() -> list[str]:  # what a client that predates the message sees: one more type
        async with connect(server.url) as ws:
            await ws.send(json.dumps({"v": 1, "type": "hello", "token": TOKEN, "resume_after": 0}))
            return [json.loads(await asyncio.wait_for(ws.recv(), 3.0))["type"] for _ in range(4)]

    assert asyncio.run(old_client()) == ["welcome", "calibration", "acquisition", "job"]


def test_the_client_hears_of_scanner_lines_the_worker_lost_and_adds_up_successive_workers(
        server: JobLinkServer, clients: Callable[..., JobLinkClient]) -> None:
    client = clients(server.url)
    wait_until(lambda: client.connected, what="the client to connect")
    assert client.lines_lost == 0
    server.report_lines_lost(744)
    wait_until(lambda: client.lines_lost == 744, what="the lost lines")
    server.report_lines_lost(6)
    wait_until(lambda: client.lines_lost == 750, what="more lost lines")
    with pytest.raises(ValueError, match="a line count"):
        server.report_lines_lost(-1)
    port = server.bound[0][1]
    server.stop()  # the worker died; its successor serves on the same port and counts from 0
    successor = JobLinkServer(TOKEN, "127.0.0.1", port, heartbeat_s=0.2)
    successor.report_lines_lost(300)  # overwritten while no worker read them
    successor.start()
    try:
        wait_until(lambda: client.lines_lost == 1050, timeout_s=15.0, what="the successor's lost lines")
        assert client.rejected == {}
    finally:
        successor.stop()


@pytest.mark.parametrize("drop", ["abort", "restart"])
def test_a_dropped_connection_resumes_without_loss_or_doubling(
        drop: str, server: JobLinkServer, clients: Callable[..., JobLinkClient]) -> None:
    n = 300
    jobs = [make_job(i) for i in range(1, n + 1)]
    client = clients(server.url)
    wait_until(lambda: client.connected, what="the client to connect")
    got: list[Job] = []
    done = threading.Event()

    def produce() -> None:
        for i, job in enumerate(jobs, start=1):
            server.publish(i, job)
            time.sleep(0.002)
        done.set()

    def consume() -> None:  # the controller's cycle, popping as it goes
        while len(got) < n and not (done.is_set() and time.monotonic() > deadline):
            job = client.pop()
            if job is None:
                time.sleep(0.001)
            else:
                got.append(job)

    deadline = time.monotonic() + 10.0
    threads = [threading.Thread(target=produce), threading.Thread(target=consume)]
    for t in threads:
        t.start()
    for k in range(1, 4):  # three drops while jobs are being published
        def flowing(k: int = k) -> bool:
            return client.connections == k and len(got) > 20 * k
        wait_until(flowing, what=f"connection {k} with jobs flowing")
        if drop == "abort":
            server.disconnect_all()
        else:
            server.stop()
            time.sleep(0.02)
            server.start()  # same port, same history
    for t in threads:
        t.join(10.0)
    assert client.connections == 4
    assert [j.job_id for j in got] == list(range(1, n + 1))
    assert got == jobs
    assert (client.gaps, client.doubled, client.overflows) == (0, 0, 0)


@pytest.mark.parametrize(("raw", "kind"), [
    ("{not json", "not JSON"),
    ('{"v": 2, "type": "hello", "token": "s3cret", "resume_after": 0}', "wrong version"),
    ('{"v": 1, "type": "dance"}', "wrong type"),
    ('"' + "x" * 5000 + '"', "oversized"),  # over the server's 4096, under the transport's limit
    (b"\x00\x01", "binary frame"),
])
def test_a_bad_message_from_a_client_is_rejected_with_the_reason_and_the_link_stays_up(
        raw: str | bytes, kind: str, server: JobLinkServer, clients: Callable[..., JobLinkClient],
        caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="cell.io.links.joblink")
    other = clients(server.url)
    wait_until(lambda: other.connected, what="the other client")

    async def go() -> None:
        async with connect(server.url) as ws:
            await ws.send(json.dumps({"v": 1, "type": "hello", "token": TOKEN, "resume_after": 0}))
            await _next_of(ws, "welcome")
            await ws.send(raw)
            error = await _next_of(ws, "error")
            assert error["reason"].startswith(kind)
            server.publish(1, make_job(1))  # the same connection is still served
            job = await _next_of(ws, "job")
            assert (job["seq"], job_from_dict(job["job"])) == (1, make_job(1))

    asyncio.run(go())
    assert server.rejected == {kind: 1}
    assert any(kind in r.getMessage() and r.name == "cell.io.links.joblink" for r in caplog.records)
    wait_until(lambda: len(other) == 1, what="the other client's job")
    assert other.connections == 1 and other.rejected == {}


@pytest.mark.parametrize(("first", "kind", "code"), [
    ('{"v": 1, "type": "job", "seq": 1, "job": {}}', "no hello", 4001),  # well-formed, but not a hello
    (None, "no hello", 4001),  # silence past hello_timeout_s
    ('{"v": 1, "type": "hello", "token": "guess", "resume_after": 0}', "wrong token", 4001),
    ("{not json", "not JSON", 4000),
])
def test_an_unauthenticated_client_is_refused_and_closed_while_others_are_served(
        first: str | None, kind: str, code: int, server: JobLinkServer,
        clients: Callable[..., JobLinkClient], caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="cell.io.links.joblink")
    other = clients(server.url)
    wait_until(lambda: other.connected, what="the other client")

    async def go() -> None:
        async with connect(server.url) as ws:
            if first is not None:
                await ws.send(first)
            error = json.loads(await asyncio.wait_for(ws.recv(), 3.0))
            assert error["type"] == "error" and error["reason"].startswith(kind)
            with pytest.raises(websockets.ConnectionClosed):
                await asyncio.wait_for(ws.recv(), 3.0)
            assert ws.close_code == code

    asyncio.run(go())
    assert server.rejected == {kind: 1}
    assert any(kind in r.getMessage() for r in caplog.records)
    server.publish(1, make_job(1))
    wait_until(lambda: len(other) == 1, what="the other client's job")


def test_a_wrong_token_is_refused(server: JobLinkServer, clients: Callable[..., JobLinkClient],
                                  caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="cell.io.links.joblink")
    client = clients(server.url, token="guess")
    wait_until(lambda: client.refusals >= 1, what="the refusal")
    server.publish(1, make_job(1))
    time.sleep(0.1)
    assert not client.connected and client.connections == 0 and len(client) == 0
    assert "wrong token" in client.last_refusal
    assert server.rejected.get("wrong token", 0) >= 1
    assert any("refused the connection: wrong token" in r.getMessage() for r in caplog.records)


def test_history_overflow_is_reported_as_a_counted_gap(
        clients: Callable[..., JobLinkClient], caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="cell.io.links.joblink")
    srv = JobLinkServer(TOKEN, history=10, heartbeat_s=0.2)
    srv.start()
    try:
        client = clients(srv.url)
        for i in range(1, 6):
            srv.publish(i, make_job(i))
        wait_until(lambda: client.last_seq == 5, what="jobs 1..5")
        client.stop()  # the controller is away while 25 more are published: 15 leave the history
        for i in range(6, 31):
            srv.publish(i, make_job(i))
        client.start()
        wait_until(lambda: client.last_seq == 30, what="the resume")
        assert [j.job_id for j in drain(client)] == [1, 2, 3, 4, 5, *range(21, 31)]
        assert (client.gaps, client.overflows, client.doubled) == (15, 15, 0)
        assert any("jobs 6..20 never arrived" in r.getMessage() for r in caplog.records)
        assert any("6..20 had left the history" in r.getMessage() for r in caplog.records)
    finally:
        srv.stop()


def test_the_workers_overflows_reach_the_controller_and_add_up_across_servers(
        clients: Callable[..., JobLinkClient]) -> None:
    first = JobLinkServer(TOKEN, heartbeat_s=0.2)
    port = first.start()
    client = clients(first.url)
    try:
        wait_until(lambda: client.connected, what="the client")
        first.report_overflows(3)
        wait_until(lambda: client.overflows == 3, what="the first report")
        first.stop()
        first.start()  # the same server again: its count is not added twice
        wait_until(lambda: client.connections == 2, what="the reconnect")
        first.report_overflows(1)
        wait_until(lambda: client.overflows == 4, what="the second report")
    finally:
        first.stop()
    second = JobLinkServer(TOKEN, port=port, heartbeat_s=0.2)  # a restarted worker: a new instance
    second.report_overflows(2)
    second.start()
    try:
        wait_until(lambda: client.overflows == 6, what="the new server's report")
        assert client.server_overflows == 6 and client.gaps == 0
    finally:
        second.stop()


def test_the_client_rejects_bad_messages_from_the_server_and_drops_doubled_jobs(
        caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="cell.io.links.joblink")

    def job(seq: int, **change: Any) -> str:
        d = job_to_dict(make_job(seq))
        d.update(change)
        return json.dumps({"v": 1, "type": "job", "seq": seq, "job": d})

    script = [
        job(1),
        "{not json",
        job(2).replace('"v": 1', '"v": 2'),
        job(2).replace('"angle_rad": ', '"angle_rad": NaN, "x": '),
        job(2, batteries=[{"cls": "pouch", "centre_mm": [0, 0], "size_mm": [1, 1], "confidence": 2}]),
        '"' + "x" * 5000 + '"',
        '{"v": 1, "type": "welcome"}',
        job(1),  # doubled
        job(2),
        job(4),  # 3 never comes
    ]

    async def handler(conn: ServerConnection) -> None:
        hello = json.loads(await conn.recv())
        assert hello["token"] == TOKEN and hello["resume_after"] == 0
        await conn.send(json.dumps({"v": 1, "type": "welcome", "server": "test", "instance": "x", "last_seq": 4,
                                    "oldest_seq": 1, "overflows": 0, "heartbeat_s": 1.0}))
        for text in script:
            await conn.send(text)
        await conn.wait_closed()

    async def go() -> JobLinkClient:
        async with serve(handler, "127.0.0.1", 0, max_size=None) as srv:
            port = next(iter(srv.sockets)).getsockname()[1]
            client = JobLinkClient(f"ws://127.0.0.1:{port}", TOKEN, max_message_bytes=4096, **FAST)
            client.start()
            deadline = time.monotonic() + 5.0
            while client.last_seq < 4 and time.monotonic() < deadline:
                await asyncio.sleep(0.01)
            await asyncio.to_thread(client.stop)
            return client

    client = asyncio.run(go())
    assert [j.job_id for j in drain(client)] == [1, 2, 4]
    assert client.rejected == {"not JSON": 2, "wrong version": 1, "bad job": 1, "oversized": 1, "wrong type": 1}
    assert (client.doubled, client.gaps, client.overflows, client.connections) == (1, 1, 1, 1)
    messages = [r.getMessage() for r in caplog.records]
    assert any("confidence = 2.0 is outside" in m for m in messages)
    assert any("dropped job seq 1, already held" in m for m in messages)
    assert any("jobs 3..3 never arrived" in m for m in messages)
