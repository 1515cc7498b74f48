"""The operator HMI, headless (Textual's Pilot) against a real lockstep controller behind the real endpoint."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable, Iterator

import pytest
from textual.binding import Binding
from textual.pilot import Pilot

from hmi_cli.app import ConfirmScreen, HmiApp, parse_args
from tests.hmi.harness import TOKEN, LiveCell, press, screen_text, wait_for, wait_for_text


@pytest.fixture
def live() -> Iterator[LiveCell]:
    cell = LiveCell()
    try:
        yield cell
    finally:
        cell.close()


def drive(app: HmiApp, scenario: Callable[[Pilot[None]], Awaitable[None]]) -> None:
    """Run ``scenario`` against ``app`` on an 80×24 headless terminal."""

    async def main() -> None:
        async with app.run_test(size=(80, 24)) as pilot:
            await scenario(pilot)

    asyncio.run(main())


def state_bar(app: HmiApp) -> str:
    """The screen line with the cell state."""
    return next((line for line in screen_text(app).splitlines() if "  bus " in line), "")


async def wait_for_state(pilot: Pilot[None], app: HmiApp, *words: str) -> str:
    """Wait until the state bar names one of ``words``; the state bar."""
    await wait_for(pilot, lambda: any(f" {w}" in state_bar(app) for w in words), f"state bar showing {words}")
    return state_bar(app)


def test_keys_send_commands_and_the_screen_shows_the_new_state(live: LiveCell) -> None:
    app = HmiApp(live.url, TOKEN)

    async def scenario(pilot: Pilot[None]) -> None:
        await wait_for_state(pilot, app, "running", "idle")
        await press(pilot, "p")
        await wait_for_state(pilot, app, "paused")
        assert live.cell.state == "paused"
        await press(pilot, "r")
        await wait_for_state(pilot, app, "running", "idle")
        await press(pilot, "e")
        await wait_for_state(pilot, app, "E-STOP")
        assert live.cell.state == "estop"
        await press(pilot, "x")
        await wait_for(pilot, lambda: isinstance(app.screen, ConfirmScreen), "the e-stop confirmation")
        await wait_for_text(pilot, "Leave E-STOP?")
        seen = app.pushes
        await wait_for(pilot, lambda: app.pushes >= seen + 2, "status pushes arriving while the confirmation is up")
        assert live.cell.state == "estop", "nothing is sent before the operator confirms"
        await press(pilot, "y")
        await wait_for_text(pilot, "→ homing")
        await wait_for_state(pilot, app, "homing", "running", "idle")
        assert live.cell.state != "estop"

    drive(app, scenario)


def test_stop_start_and_home_keys_reach_the_controller(live: LiveCell) -> None:
    app = HmiApp(live.url, TOKEN)

    async def scenario(pilot: Pilot[None]) -> None:
        await wait_for_state(pilot, app, "running", "idle")
        await press(pilot, "t")
        await wait_for_state(pilot, app, "paused")
        await press(pilot, "h")
        await wait_for_text(pilot, "home: ok")
        await wait_for_text(pilot, "→ homing")
        assert "homing" in live.cell.states_seen[1:]
        await wait_for_state(pilot, app, "paused")  # homed, and still paused
        await press(pilot, "s")
        await wait_for_text(pilot, "start: ok")
        await wait_for_state(pilot, app, "running", "idle")

    drive(app, scenario)


def test_a_refused_command_shows_the_controllers_reason(live: LiveCell) -> None:
    app = HmiApp(live.url, TOKEN)

    async def scenario(pilot: Pilot[None]) -> None:
        await wait_for_state(pilot, app, "running", "idle")
        await press(pilot, "r")
        screen = await wait_for_text(pilot, "resume refused: already running")
        await press(pilot, "x")
        screen = await wait_for_text(pilot, "reset refused: nothing to reset: the cell is")
        assert app.last_reply is not None and app.last_reply.ok is False
        assert "CONNECTION LOST" not in screen

    drive(app, scenario)


def test_cancelling_the_confirmation_keeps_the_cell_in_estop(live: LiveCell) -> None:
    app = HmiApp(live.url, TOKEN)

    async def scenario(pilot: Pilot[None]) -> None:
        await wait_for_state(pilot, app, "running", "idle")
        await press(pilot, "e")
        await wait_for_state(pilot, app, "E-STOP")
        await press(pilot, "x")
        await wait_for(pilot, lambda: isinstance(app.screen, ConfirmScreen), "the e-stop confirmation")
        await press(pilot, "n")
        await wait_for_text(pilot, "reset cancelled")
        assert live.cell.state == "estop"
        assert "E-STOP" in state_bar(app)

    drive(app, scenario)


def test_a_reset_right_after_the_estop_key_still_asks_first(live: LiveCell) -> None:
    app = HmiApp(live.url, TOKEN)

    async def scenario(pilot: Pilot[None]) -> None:
        await wait_for_state(pilot, app, "running", "idle")
        await press(pilot, "e", "x")  # before any snapshot can show the e-stop
        await wait_for(pilot, lambda: isinstance(app.screen, ConfirmScreen), "the e-stop confirmation")
        # the e-stop's reply ("estop: ok") comes on its own time: once it has come, the cancel's message is the
        # last (in one CI run it came after the cancel and replaced its message)
        await wait_for(pilot, lambda: app.last_reply is not None, "the e-stop's reply")
        await press(pilot, "escape")
        await wait_for_text(pilot, "reset cancelled")
        await wait_for_state(pilot, app, "E-STOP")
        assert live.cell.state == "estop"

    drive(app, scenario)


def test_belt_speed_keys_change_the_simulated_belt(live: LiveCell) -> None:
    app = HmiApp(live.url, TOKEN)

    def belt() -> float:
        return float(live.cell.controller.tracker.velocity_mm_s)

    async def scenario(pilot: Pilot[None]) -> None:
        await wait_for_state(pilot, app, "running", "idle")
        await press(pilot, "plus")
        await wait_for_text(pilot, "belt_speed 400: ok")
        await wait_for(pilot, lambda: abs(belt() - 400.0) < 10.0, "the belt at 400 mm/s")
        await press(pilot, "minus", "minus")
        await wait_for_text(pilot, "belt_speed 300: ok")
        await wait_for(pilot, lambda: abs(belt() - 300.0) < 10.0, "the belt at 300 mm/s")
        await wait_for(pilot, lambda: "belt 29" in state_bar(app) or "belt 30" in state_bar(app),
                       "the state bar showing about 300 mm/s")

    drive(app, scenario)


def test_a_lost_connection_shows_the_banner_and_recovers(live: LiveCell) -> None:
    app = HmiApp(live.url, TOKEN)

    async def scenario(pilot: Pilot[None]) -> None:
        await wait_for_state(pilot, app, "running", "idle")
        assert "CONNECTION LOST" not in screen_text(app)
        await asyncio.to_thread(live.drop_endpoint)  # off the app's loop: the endpoint closes our socket
        await wait_for_text(pilot, "CONNECTION LOST")
        await press(pilot, "p")
        await wait_for_text(pilot, "pause: not sent, not connected")
        await wait_for(pilot, lambda: app.attempts >= 1 and "retry" in screen_text(app), "a failed reconnection")
        await asyncio.to_thread(live.restore_endpoint)
        await wait_for(pilot, lambda: "CONNECTION LOST" not in screen_text(app), "the banner to go")
        assert app.connected
        await press(pilot, "p")  # and commands work again
        await wait_for_state(pilot, app, "paused")
        assert live.cell.state == "paused"

    drive(app, scenario)


def test_a_wrong_token_is_refused_plainly_and_not_retried(live: LiveCell) -> None:
    app = HmiApp(live.url, "not-the-token")

    async def scenario(pilot: Pilot[None]) -> None:
        screen = await wait_for_text(pilot, "REFUSED")
        assert "wrong token" in screen
        await wait_for(pilot, lambda: all(w.is_finished for w in app.workers if w.group == "connection"),
                       "the connection worker to give up")
        assert app.refused == "wrong token"
        assert app.attempts == 0, "a refused token is not retried"
        assert live.endpoint.refused_clients == 1
        assert not app.connected and app.status is None

    drive(app, scenario)


def test_the_layout_fits_80x24_with_every_key_in_the_footer(live: LiveCell) -> None:
    app = HmiApp(live.url, TOKEN)

    async def scenario(pilot: Pilot[None]) -> None:
        await wait_for_state(pilot, app, "running", "idle")
        await wait_for_text(pilot, "arm 3")
        await wait_for_text(pilot, "q quit")
        lines = screen_text(app).splitlines()
        assert len(lines) == 24 and all(len(line) <= 80 for line in lines)
        footer = lines[-1]
        for key, what in (("s", "start"), ("p", "pause"), ("r", "resume"), ("e", "quick stop"), ("a", "ack"),
                          ("x", "reset"), ("h", "home"), ("+/-", "belt"), ("q", "quit")):
            assert f"{key} {what}" in footer, f"{key} {what} missing from the footer {footer!r}"
        # stop is pause and minus is the other half of +/-: bound, not shown twice
        assert {"t", "minus"} <= {b.key for b in app.BINDINGS if isinstance(b, Binding)}
        for title in ("job & queue", "counters", "drives", "cycle (µs)", "recent events"):
            widget = next(w for w in app.screen.query(".panel") if str(w.border_title) == title)
            region = widget.region
            assert region.height >= 3 and region.right <= 80 and region.bottom <= 24, title
        screen = screen_text(app)
        for label in ("jobs", "picked", "missed", "overflows", "p99", "overruns", "f.err", "win s", "y mm"):
            assert label in screen

    drive(app, scenario)


def test_the_layout_grows_with_the_terminal(live: LiveCell) -> None:
    app = HmiApp(live.url, TOKEN)

    async def main() -> None:
        async with app.run_test(size=(120, 40)) as pilot:
            await wait_for_text(pilot, "arm 3")
            queue = app.query_one("#queue")
            events = app.query_one("#events")
            assert queue.region.width > 50 and queue.region.height > 20
            assert events.region.width > 60

    asyncio.run(main())


def test_quit_key_leaves_the_app(live: LiveCell) -> None:
    app = HmiApp(live.url, TOKEN)

    async def scenario(pilot: Pilot[None]) -> None:
        await wait_for_state(pilot, app, "running", "idle")
        await press(pilot, "q")
        await wait_for(pilot, lambda: not app.is_running, "the app to exit")

    drive(app, scenario)


def test_the_command_line_takes_the_token_from_the_option_or_the_environment(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.delenv("CELL_HMI_TOKEN", raising=False)
    assert parse_args(["--url", "ws://127.0.0.1:9000", "--token", "abc"]) == ("ws://127.0.0.1:9000", "abc")
    monkeypatch.setenv("CELL_HMI_TOKEN", "from-env")
    assert parse_args([]) == ("ws://127.0.0.1:8765", "from-env")
    monkeypatch.delenv("CELL_HMI_TOKEN")
    with pytest.raises(SystemExit) as exit_:
        parse_args([])
    assert exit_.value.code == 2
    assert "CELL_HMI_TOKEN" in capsys.readouterr().err
