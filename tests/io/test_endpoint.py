"""The status/command endpoint against a real lockstep controller: auth, validation, snapshots, commands."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Iterator

import pytest
from websockets.asyncio.client import connect

from cell.io.links.endpoint import ProtocolError, StatusClient, StatusEndpoint, parse_message
from cell.run.lockstep import LockstepCell
from cell.sim.lockstep import Device

TOKEN = "s3cret"


@pytest.fixture
def served() -> Iterator[tuple[StatusEndpoint, LockstepCell]]:
    ep = StatusEndpoint(TOKEN)
    ep.start()
    cell = LockstepCell([Device(1, x_mm=-2000.0, y_mm=400.0)], endpoint=ep)
    cell.start_paced(speed=2.0)
    try:
        yield ep, cell
    finally:
        cell.stop_paced()
        ep.stop()


@pytest.mark.parametrize(("raw", "match"), [
    ("not json", "not JSON"),
    ("[1, 2]", "JSON object"),
    ('{"v": 2, "type": "hello", "token": "x"}', "version"),
    ('{"v": 1, "type": "dance"}', "unexpected message type"),
    ('{"v": 1, "type": "command", "id": "7", "command": "pause"}', "command.id must be an integer, not str"),
    ('{"v": 1, "type": "command", "id": 7}', "command: missing command"),
    ('{"v": 1, "type": "command", "id": 7, "command": "pause", "colour": 1}', "command: unknown colour"),
    ('{"v": 1, "type": "hello", "token": 7}', "hello.token must be a string"),
    ('{"v": 1, "type": "command", "id": 7, "command": "fly"}', "unknown command"),
    ('{"v": 1, "type": "command", "id": 7, "command": "pause", "args": [1]}', "args must be an object"),
])
def test_malformed_messages_are_refused_with_the_reason(raw: str, match: str) -> None:
    with pytest.raises(ProtocolError, match=match):
        parse_message(raw, ("hello", "command"))


def test_binds_to_loopback_by_default() -> None:
    assert StatusEndpoint(TOKEN).host == "127.0.0.1"
    with pytest.raises(ValueError, match="token"):
        StatusEndpoint("")


def test_a_wrong_token_is_refused_and_the_connection_closed(served: tuple[StatusEndpoint, LockstepCell]) -> None:
    ep, _ = served

    async def go() -> None:
        with pytest.raises(PermissionError, match="wrong token"):
            await StatusClient(ep.url, "guess").connect()
        async with connect(ep.url) as ws:
            await ws.send(json.dumps({"v": 1, "type": "command", "id": 1, "command": "estop"}))
            msg = json.loads(await ws.recv())
            assert msg["type"] == "error" and "expected one of hello" in msg["reason"]

    asyncio.run(go())
    assert ep.refused_clients == 2
    assert served[1].machine.state != "estop"  # the unauthenticated e-stop never reached the cell


def test_snapshots_arrive_and_commands_change_the_state_or_say_why_not(
        served: tuple[StatusEndpoint, LockstepCell]) -> None:
    ep, cell = served

    async def go() -> None:
        client = StatusClient(ep.url, TOKEN)
        await client.connect()
        reader = asyncio.create_task(_drain(client))
        for _ in range(50):
            await asyncio.sleep(0.05)
            if client.last_status is not None and client.last_status.state == "idle":
                break
        data = client.last_status
        assert data is not None and data.state == "idle" and len(data.drives) == 3
        assert data.counters.jobs >= 0 and data.counters.queue_overflows == 0 and client.last_seq >= 1
        assert (await client.command("reset")).ok is False
        assert "nothing to reset" in (await client.command("reset")).reason
        assert (await client.command("pause")).ok is True
        assert (await client.command("belt_speed", speed_mm_s=-5)).reason.startswith("speed_mm_s must be")
        assert (await client.command("belt_speed", speed_mm_s=200.0)).ok is True
        for _ in range(50):
            await asyncio.sleep(0.05)
            if client.last_status.state == "paused":
                break
        assert client.last_status.state == "paused"
        await client._conn.send('{"v": 1, "type": "command", "id": 99, "command": "fly"}')  # type: ignore[union-attr]
        assert (await client.command("estop")).ok is True  # the connection survived the bad message
        reader.cancel()
        await client.close()

    asyncio.run(go())
    # The reply says the e-stop was accepted; the cell's thread takes it at the tick right after the reply,
    # which a loaded host may run after this thread reads the state: wait for it (a second at most).
    for _ in range(100):
        if cell.machine.state == "estop":
            break
        time.sleep(0.01)
    assert cell.machine.state == "estop"
    assert cell.plant.belt_speed_mm_s == 200.0


async def _drain(client: StatusClient) -> None:
    async for _ in client.messages():
        pass
