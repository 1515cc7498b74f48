"""`cell gateway opcua` against a running lockstep cell: an asyncua client reads the PackML state and the
counters, commands the cell with the configured user's credentials, and is refused without them."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Awaitable, Callable, Iterator
from dataclasses import replace
from typing import Any

import pytest
from asyncua import Client, ua

from cell.config import CellConfig
from cell.gateway.opcua import NAMESPACE, Gateway, GatewayOptions, serve
from cell.gateway.packml import PackMLCommand, PackMLState, cell_command, packml_state
from cell.states.names import STATES
from tests.hmi.harness import TOKEN, LiveCell
from tests.ports import free_port

PASSWORD = "opcua-secret"


def test_every_cell_state_has_a_packml_state_and_every_packml_command_a_cell_command() -> None:
    assert all(packml_state(s) is not PackMLState.UNDEFINED for s in STATES)
    assert packml_state(None) is PackMLState.UNDEFINED
    assert packml_state("paused") is PackMLState.HELD and packml_state("estop") is PackMLState.ABORTED
    assert {cell_command(c) for c in PackMLCommand} == {"start", "resume", "stop", "pause", "estop", "reset"}



@pytest.fixture
def gateway(monkeypatch: pytest.MonkeyPatch) -> Iterator[tuple[str, LiveCell, Gateway]]:
    """A paced lockstep cell and a gateway following its endpoint, in a thread of its own."""
    monkeypatch.setenv("CELL_OPCUA_PASSWORD", PASSWORD)
    live = LiveCell(n_devices=40, speed=2.0)
    url = f"opc.tcp://127.0.0.1:{free_port()}/cell"
    cfg = CellConfig()
    cfg = replace(cfg, gateway=replace(cfg.gateway, opcua_user="operator"))
    started = threading.Event()
    box: dict[str, Any] = {}

    def run() -> None:
        async def main() -> None:
            stop = asyncio.Event()
            box["loop"], box["stop"] = asyncio.get_running_loop(), stop

            def ready(gw: Gateway) -> None:
                box["gw"] = gw
                started.set()

            await serve(cfg, GatewayOptions(url=live.url, token=TOKEN, endpoint=url), stop, ready=ready)

        try:
            asyncio.run(main())
        except BaseException as exc:  # surfaced by the test below
            box["error"] = exc
            started.set()

    t = threading.Thread(target=run, name="gateway", daemon=True)
    t.start()
    assert started.wait(30.0) and "error" not in box, box.get("error")
    try:
        yield url, live, box["gw"]
    finally:
        box["loop"].call_soon_threadsafe(box["stop"].set)
        t.join(10.0)
        live.close()
    assert "error" not in box, box.get("error")


async def _until(read: Callable[[], Awaitable[Any]], ok: Callable[[Any], bool], timeout_s: float = 15.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        value = await read()
        if ok(value) or time.monotonic() > deadline:
            return value
        await asyncio.sleep(0.05)


@pytest.mark.timeout(120)
def test_a_client_reads_the_packml_state_and_counters_and_commands_only_with_credentials(
        gateway: tuple[str, LiveCell, Gateway]) -> None:
    url, live, _ = gateway

    async def scenario() -> None:
        async with Client(url) as anonymous:
            ns = await anonymous.get_namespace_index(NAMESPACE)
            node = anonymous.nodes.objects

            async def child(*path: str) -> Any:
                return await node.get_child([f"{ns}:{p}" for p in path])

            state = await child("Cell", "PackML", "StateCurrent")
            assert await _until(state.read_value, lambda v: v == PackMLState.EXECUTE) == PackMLState.EXECUTE
            picked = await child("Cell", "Counters", "Picked")
            assert await _until(picked.read_value, lambda v: v >= 1) >= 1
            robot_picked = await child("Cell", "Robots", "Robot1", "Picked")  # each robot's counters too
            assert await _until(robot_picked.read_value, lambda v: v >= 1) >= 1
            assert await (await child("Cell", "Robots", "Robot1", "State")).read_value() != ""
            assert await (await child("Cell", "Status", "Connected")).read_value() is True
            assert await (await child("Cell", "Vision", "Watched")).read_value() is False  # no worker here
            live.cell.controller.vision = lambda: {"alive": True, "silent_s": 0.05, "restarts": 1, "flat_age_h": 30.5,
                                                  "lines_lost": 2800}
            age = await child("Cell", "Vision", "FlatFieldAge_h")
            assert await _until(age.read_value, lambda v: v == 30.5) == 30.5
            assert await (await child("Cell", "Vision", "Alive")).read_value() is True
            active = await child("Cell", "Alarms", "Active")
            assert any(a.startswith("calibration stale: ") for a in await _until(
                active.read_value, lambda v: any(a.startswith("calibration stale") for a in v)))
            assert await (await child("Cell", "Vision", "LinesLost")).read_value() == 2800
            assert any(a.startswith("lines lost: the vision worker never got 2800 scanner lines") for a in await _until(
                active.read_value, lambda v: any(a.startswith("lines lost") for a in v)))
            hold = await child("Cell", "PackML", "Hold")
            with pytest.raises(ua.uaerrors.BadUserAccessDenied):
                await (await child("Cell", "PackML")).call_method(hold)
            with pytest.raises(ua.uaerrors.BadUserAccessDenied):
                await picked.write_value(ua.Variant(99, ua.VariantType.UInt64))
        assert live.cell.state != "paused"

        wrong = Client(url)
        wrong.set_user("operator")
        wrong.set_password("guess")
        with pytest.raises(ua.UaError):
            async with wrong:
                pass

        op = Client(url)
        op.set_user("operator")
        op.set_password(PASSWORD)
        async with op:
            ns = await op.get_namespace_index(NAMESPACE)
            packml = await op.nodes.objects.get_child([f"{ns}:Cell", f"{ns}:PackML"])
            state = await packml.get_child(f"{ns}:StateCurrent")
            assert await packml.call_method(f"{ns}:Hold") == ""
            assert await _until(state.read_value, lambda v: v == PackMLState.HELD) == PackMLState.HELD
            assert live.cell.state == "paused"
            refused = await packml.call_method(f"{ns}:Hold")
            assert refused == "already paused"
            assert await packml.call_method(f"{ns}:Command", ua.Variant(int(PackMLCommand.UNHOLD),
                                                                       ua.VariantType.Int32)) == ""
            assert await _until(state.read_value, lambda v: v == PackMLState.EXECUTE) == PackMLState.EXECUTE

    asyncio.run(scenario())
    audit = [(r.source, r.command, r.accepted) for r in live.cell.controller.audit]
    assert audit[0][0].startswith("hmi:") and audit[0][0].endswith(" for opcua:operator")
    assert [(c, ok) for _, c, ok in audit] == [("pause", True), ("pause", False), ("resume", True)]
