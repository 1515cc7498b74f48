"""The state graph: every state reachable, none a dead end, e-stop from everywhere, fault from every moving state."""

from __future__ import annotations

from pathlib import Path

from cell.states.machine import TRANSITIONS, mermaid
from cell.states.names import MOVING, STATES


def _edges() -> dict[str, set[str]]:
    out: dict[str, set[str]] = {s: set() for s in STATES}
    for t in TRANSITIONS:
        sources = t["source"] if isinstance(t["source"], list) else [t["source"]]
        for s in sources:
            out[s].add(t["dest"])
    return out


def test_every_state_is_reachable_from_homing() -> None:
    edges = _edges()
    seen = {"homing"}
    todo = ["homing"]
    while todo:
        for nxt in edges[todo.pop()]:
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    assert seen == set(STATES)


def test_no_state_is_a_dead_end_and_idle_is_reachable_from_every_state() -> None:
    edges = _edges()
    for s in STATES:
        assert edges[s], f"{s} has no way out"
        seen, todo = {s}, [s]
        while todo:
            for nxt in edges[todo.pop()]:
                if nxt not in seen:
                    seen.add(nxt)
                    todo.append(nxt)
        assert "idle" in seen, f"idle cannot be reached from {s}"


def test_estop_is_one_step_from_every_state_and_fault_from_every_moving_state() -> None:
    edges = _edges()
    for s in STATES:
        assert "estop" in edges[s]
    for s in MOVING:
        assert "fault" in edges[s]


def test_the_documented_graph_is_the_codes_graph() -> None:
    doc = (Path(__file__).resolve().parents[2] / "docs" / "states.md").read_text()
    assert mermaid() in doc
