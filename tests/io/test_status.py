"""The typed status snapshot: JSON both ways, every field checked on decoding with its path."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import pytest

from cell.io.links.status import StatusSnapshot, VisionStatus
from cell.io.links.validate import ProtocolError
from cell.run.lockstep import LockstepCell
from cell.sim.lockstep import Device
from tests.hmi.test_render import full_snapshot


def test_a_snapshot_survives_json_both_ways() -> None:
    s = full_snapshot()
    assert StatusSnapshot.from_json(s.to_json()) == s
    bare = dataclasses.replace(s, job=None, queue=(), cycle=None, events=(), vision=None)
    assert StatusSnapshot.from_json(bare.to_json()) == bare


def test_the_controller_makes_one_that_decodes() -> None:
    cell = LockstepCell([Device(1, x_mm=-300.0, y_mm=400.0)])
    snap = cell.controller.snapshot()
    assert isinstance(snap, StatusSnapshot) and len(snap.drives) == 3
    assert StatusSnapshot.from_json(snap.to_json()) == snap


def _edit(path: tuple[Any, ...], value: Any) -> Any:
    def edit(d: dict[str, Any]) -> None:
        for p in path[:-1]:
            d = d[p]
        if value is KeyError:
            del d[path[-1]]
        else:
            d[path[-1]] = value
    return edit


@pytest.mark.parametrize(("edit", "match"), [
    (_edit(("state",), 3), "^state must be a string, not int"),
    (_edit(("valve",), 1), "^valve must be true or false, not int"),
    (_edit(("drives", 1, "position_rad"), "0.5"), r"^drives\[1\]\.position_rad must be a number, not str"),
    (_edit(("drives", 2, "error_code"), 0x10000), r"^drives\[2\]\.error_code = 65536 is outside \[0, 65535\]"),
    (_edit(("counters", "picked"), -1), r"^counters\.picked = -1 is outside"),
    (_edit(("counters", "missed", "too close"), 1.5), r"^counters\.missed\.too close must be an integer"),
    (_edit(("queue", 0, "to_window_s"), float("nan")), r"^not JSON"),  # NaN never makes it onto the wire
    (_edit(("job", "device"), True), r"^job\.device must be an integer, not bool"),
    (_edit(("cycle",), {"late_p50_us": 1.0}), r"^cycle: missing late_p99_us, late_max_us, exec_p99_us, overruns"),
    (_edit(("vision", "colour"), "red"), r"^vision: unknown colour"),
    (_edit(("events",), {}), r"^events must be a list, not dict"),
    (_edit(("bus",), KeyError), r"^the message: missing bus"),
])
def test_a_malformed_snapshot_is_refused_naming_the_field(edit: Any, match: str) -> None:
    d = json.loads(full_snapshot().to_json())
    edit(d)
    with pytest.raises(ProtocolError, match=match):
        StatusSnapshot.from_json(json.dumps(d))


def test_a_snapshot_with_a_nan_is_not_encoded() -> None:
    s = dataclasses.replace(full_snapshot(), vision=VisionStatus(False, float("nan"), 0, None, 0))
    with pytest.raises(ValueError, match="Out of range float"):
        s.to_json()
