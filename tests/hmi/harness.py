"""A real controller for the HMI tests: the lockstep cell, paced in a thread, behind the real endpoint.

Nothing is mocked: the HMI talks WebSocket to :class:`cell.io.links.endpoint.StatusEndpoint`, which the real
:class:`cell.states.controller.Controller` feeds with snapshots and asks for commands every tick.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable

from textual.pilot import Pilot

from cell.io.links.endpoint import StatusEndpoint
from cell.run.lockstep import LockstepCell
from cell.sim.lockstep import Device
from hmi_cli.app import HmiApp

TOKEN = "operator-secret"
WAIT_S = 5.0
"""The longest any screen condition is waited for (polled, never slept)."""


class LiveCell:
    """A paced lockstep cell whose endpoint can be dropped and brought back on the same port."""

    def __init__(self, n_devices: int = 12, speed: float = 4.0) -> None:
        self.endpoint = StatusEndpoint(TOKEN)
        self.port = self.endpoint.start()
        devices = [Device(i, x_mm=-300.0 - 250.0 * i, y_mm=400.0) for i in range(n_devices)]
        self.cell = LockstepCell(devices, endpoint=self.endpoint)
        self.cell.start_paced(speed=speed)

    @property
    def url(self) -> str:
        return self.endpoint.url

    def drop_endpoint(self) -> None:
        """The endpoint goes away (every connection closed, the port free); the controller runs on."""
        self.endpoint.stop()

    def restore_endpoint(self) -> None:
        """A new endpoint on the same port, attached to the running controller."""
        ep = StatusEndpoint(TOKEN, port=self.port)
        ep.start()
        self.endpoint = ep
        self.cell.controller.endpoint = ep

    def close(self) -> None:
        self.cell.stop_paced()
        self.endpoint.stop()


def screen_text(app: HmiApp) -> str:
    """What the terminal shows of the top screen, as plain text lines."""
    return "\n".join(strip.text for strip in app.screen._compositor.render_strips())


async def wait_for(pilot: Pilot[None], done: Callable[[], bool], what: str, timeout_s: float = WAIT_S) -> None:
    """Let the app run until ``done()``; fail with the screen if that takes longer than ``timeout_s``."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not done():
        if loop.time() > deadline:
            app = pilot.app
            assert isinstance(app, HmiApp)
            raise AssertionError(f"gave up waiting for {what}; the screen shows:\n{screen_text(app)}")
        await pilot.pause(0.02)


async def wait_for_text(pilot: Pilot[None], text: str, timeout_s: float = WAIT_S) -> str:
    """Wait until ``text`` is on the screen; the screen."""
    app = pilot.app
    assert isinstance(app, HmiApp)
    await wait_for(pilot, lambda: text in screen_text(app), repr(text), timeout_s)
    return screen_text(app)


async def press(pilot: Pilot[None], *keys: str) -> None:
    """Press ``keys`` one after the other, each handled before the next.

    Not :meth:`Pilot.press`: after each key that waits until the *process* looks CPU-idle, which it never does
    with the controller thread running beside the app, so every press would cost its full one-second cap.
    The key events are the same (:meth:`App.simulate_key`); ``pilot.pause`` lets the app handle each one.
    """
    for key in keys:
        pilot.app.simulate_key(key)
        await pilot.pause(0.01)
