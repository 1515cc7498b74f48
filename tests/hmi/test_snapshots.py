"""The HMI's screens, compared with stored SVG snapshots (pytest-textual-snapshot, as Textual's own tests do).

A real :class:`~cell.io.links.endpoint.StatusEndpoint` serves one fixed snapshot, so the screen depends on
nothing but the snapshot and the HMI. A change to what the HMI draws fails here until the snapshots are
regenerated on purpose: ``python -m pytest tests/hmi/test_snapshots.py --snapshot-update`` (then look at the
new SVGs: they are the review).
"""

from __future__ import annotations

import asyncio
import dataclasses
from collections.abc import Iterator
from typing import Any

import pytest
from textual.pilot import Pilot

from cell.io.links.endpoint import StatusEndpoint
from hmi_cli.app import HmiApp
from tests.hmi.harness import TOKEN, screen_text
from tests.hmi.test_render import full_snapshot

SIZE = (100, 32)
PORTS = {"track": 47911, "fault": 47912}  # fixed (the HMI shows the endpoint's URL), one per screen


@pytest.fixture
def endpoint(request: pytest.FixtureRequest) -> Iterator[StatusEndpoint]:
    ep = StatusEndpoint(TOKEN, port=PORTS[request.node.callspec.params["state"]])
    ep.start()
    yield ep
    ep.stop()


def _shown(ep: StatusEndpoint, state: str) -> Any:
    """A ``run_before`` that publishes the snapshot in ``state`` and waits until the HMI shows it."""

    async def run_before(pilot: Pilot[None]) -> None:
        full = full_snapshot()
        snapshot = dataclasses.replace(full, state=state, robots=full.robots[:1])  # a one-robot cell's screen
        app = pilot.app
        assert isinstance(app, HmiApp)
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 10.0
        while app.status is None or app.status.state != state:
            assert loop.time() < deadline, f"the HMI never showed the snapshot; the screen:\n{screen_text(app)}"
            ep.publish(snapshot)  # as the controller does, every few cycles: the HMI may connect after one
            await pilot.pause(0.05)
        await pilot.pause()

    return run_before


@pytest.mark.parametrize("state", ["track", "fault"])
def test_the_hmi_screen_in_a_state_matches_its_snapshot(snap_compare: Any, endpoint: StatusEndpoint,
                                                        state: str) -> None:
    app = HmiApp(endpoint.url, TOKEN)
    assert snap_compare(app, terminal_size=SIZE, run_before=_shown(endpoint, state))
