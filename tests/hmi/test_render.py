"""Every field of the typed status snapshot shows on the HMI: a new field without a rendering fails here.

The leaves of :class:`~cell.io.links.status.StatusSnapshot` are listed from ``dataclasses.fields``, recursively
(nested parts, every item of a tuple, every key and value of a mapping); each is changed alone and the
rendered panels must change with it. The same panels are what the app puts on its screen.
"""

from __future__ import annotations

import asyncio
import dataclasses
from collections.abc import Iterator, Mapping
from typing import Any

import pytest

from cell.io.links.status import (
    AlarmRow,
    Counters,
    CycleStats,
    DriveStatus,
    EndRow,
    Event,
    JobRow,
    RobotRow,
    StatusSnapshot,
    VisionStatus,
)
from hmi_cli.app import PANELS, HmiApp, render_all
from tests.hmi.harness import screen_text

Path = tuple[Any, ...]
"""A leaf's place: field names, tuple indices, ("key", k) for a mapping's key."""


def full_snapshot() -> StatusSnapshot:
    """A snapshot with every part present and a distinctive value in every field (the worst screen)."""
    return StatusSnapshot(
        state="track", fault="drive fault: arm 2 0x7500", bus="fault", bus_recovery="recovering",
        belt_speed_mm_s=347.0, valve=True, vacuum=True,
        job=JobRow(41, 1041, 123.4, 456.7, 1.23),
        queue=(JobRow(42, 1042, -210.5, 380.2, 2.34), JobRow(43, 1043, -777.7, 333.3, None)),
        counters=Counters(97, 61, {"too close": 5, "out of reach": 3}, 2),
        drives=(DriveStatus("arm 1", "OPERATION_ENABLED", 0.1234, 17, 0),
                DriveStatus("arm 2", "FAULT", -0.5678, -321, 0x7500),
                DriveStatus("arm 3", "SWITCH_ON_DISABLED", 1.0101, 5, 0)),
        cycle=CycleStats(12.3, 45.6, 78.9, 23.4, 3),
        events=(Event(12.345, "grip"), Event(13.456, "lift")),
        vision=VisionStatus(alive=False, silent_s=4.5, restarts=2, flat_age_h=None, lines_lost=0),
        alarms=(AlarmRow("drive fault", "arm 2 0x7500", 11.5, True, False),
                AlarmRow("queue overflow", "3 jobs not queued", 9.25, False, False)),
        recent=(EndRow(39, 1039, "picked", "", 1), EndRow(40, 1040, "missed", "too close", 2)),
        robots=(RobotRow("robot 1", "track", "", 41, True, True, 60, 31, 29, 0),
                RobotRow("robot 2", "fault", "drive fault: robot 2 arm 2 0x7500", None, False, False, 29, 30, 0, 8)),
    )


def leaves(value: Any, path: Path = ()) -> Iterator[Path]:
    """Every leaf of ``value`` (a snapshot or a part of one)."""
    if dataclasses.is_dataclass(value):
        for f in dataclasses.fields(value):
            yield from leaves(getattr(value, f.name), (*path, f.name))
    elif isinstance(value, tuple):
        for k, item in enumerate(value):
            yield from leaves(item, (*path, k))
    elif isinstance(value, Mapping):
        for key, item in value.items():
            yield (*path, ("key", key))
            yield from leaves(item, (*path, key))
    else:
        yield path


def changed(value: Any) -> Any:
    """A different value of the same kind that any sensible rendering tells apart."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 7
    if isinstance(value, float):
        return value + 13.7
    if isinstance(value, str):
        return "Z" + value
    assert value is None
    return 9.87


def with_leaf_changed(value: Any, path: Path) -> Any:
    """``value`` with the leaf at ``path`` :func:`changed` (frozen parts rebuilt)."""
    if not path:
        return changed(value)
    head, rest = path[0], path[1:]
    if dataclasses.is_dataclass(value):
        return dataclasses.replace(value, **{head: with_leaf_changed(getattr(value, head), rest)})  # type: ignore[type-var]
    if isinstance(value, tuple):
        return tuple(with_leaf_changed(x, rest) if k == head else x for k, x in enumerate(value))
    assert isinstance(value, Mapping)
    if isinstance(head, tuple):  # the key itself
        return {(changed(k) if k == head[1] else k): x for k, x in value.items()}
    return {k: (with_leaf_changed(x, rest) if k == head else x) for k, x in value.items()}


def shown(s: StatusSnapshot) -> str:
    return "\n".join(text.plain for text in render_all(s).values())


FULL = full_snapshot()
LEAVES = list(leaves(FULL))


def test_the_leaves_cover_every_field_of_every_part() -> None:
    """The walk reaches every dataclass field (so the next test checks them all)."""
    reached = {name for p in LEAVES for name in p if isinstance(name, str)}
    for part in (StatusSnapshot, JobRow, Counters, DriveStatus, CycleStats, Event, VisionStatus, AlarmRow, EndRow,
                 RobotRow):
        assert {f.name for f in dataclasses.fields(part)} <= reached, part
    assert len(LEAVES) >= 50  # 56 today: every item of every tuple, every key and value of the mapping


@pytest.mark.parametrize("path", LEAVES, ids=lambda p: ".".join(map(str, p)))
def test_every_field_of_the_snapshot_shows_on_the_hmi(path: Path) -> None:
    before = shown(FULL)
    after = shown(with_leaf_changed(FULL, path))
    assert after != before, f"changing {path} changes nothing the HMI shows"


def test_the_distinctive_values_are_on_the_screen_as_rendered() -> None:
    """What the app puts on its screen is what the pure render functions make of the snapshot."""
    app = HmiApp("ws://127.0.0.1:9", "token")  # nothing listens: the app retries and shows what it is given

    async def main() -> str:
        async with app.run_test(size=(160, 60)) as pilot:
            app.show_status(FULL)
            await pilot.pause(0.05)
            return screen_text(app)

    screen = asyncio.run(main())
    for selector, text in render_all(FULL).items():
        assert selector in PANELS
        for line in text.plain.splitlines():
            assert line.strip() in screen, (selector, line)
    for value in ("running (track)", "recovering", "1041", "456.7", "-777.7", "out of reach", "0x7500",
                  "-0.5678", "78.9", "13.456", "restarted 2", "for 4.5 s"):
        assert value in screen, value
