"""Rows of the ledger's tables from what the cell's parts keep (the columns of :mod:`cell.ledger.schema`).

The parts are read by their attributes (a pick cycle's ledger entry, a controller's command record, a
fusion's device decision), so this layer depends on no other.
"""

from __future__ import annotations

import json
import os
import socket
import time
import uuid
from collections.abc import Callable, Sequence
from typing import Any


def new_run_id(cell: str) -> str:
    """A run id no other run has: the cell's name, the UTC start time and six random hex digits."""
    return f"{cell}-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}-{uuid.uuid4().hex[:6]}"


def process_row(run_id: str, process: str, cell: str, clock: str, clock_origin_ns: int,
                settings: dict[str, Any] | None = None, *, wall_s: float | None = None) -> tuple[Any, ...]:
    """A ``processes`` row: this process of run ``run_id`` keeps ``clock`` ("wall" or "simulated"), which
    read ``clock_origin_ns`` at wall time ``wall_s`` (default: now)."""
    return (run_id, process, cell, socket.gethostname(), os.getpid(), time.time() if wall_s is None else wall_s,
            clock, int(clock_origin_ns), json.dumps(settings) if settings is not None else None)


def job_end_row(run_id: str, robot: int = 0) -> Callable[[Any], Sequence[Any]]:
    """Turns a pick cycle's ledger entry (job_id, device_id, outcome, reason, t_ns, grip_error_mm) into a
    ``job_ends`` row."""
    def row(e: Any) -> Sequence[Any]:
        return (run_id, int(e.job_id), int(e.device_id), robot, e.outcome.value,
                e.reason.value if e.reason is not None else None, int(e.t_ns),
                None if e.grip_error_mm is None else float(e.grip_error_mm))
    return row


def command_row(run_id: str) -> Callable[[Any], Sequence[Any]]:
    """Turns a controller's command record into a ``commands`` row (numbered in the order they came)."""
    seq = [0]

    def row(c: Any) -> Sequence[Any]:
        seq[0] += 1
        return (run_id, seq[0], int(c.t_ns), c.source, c.command, c.state, int(bool(c.accepted)), c.reason)
    return row


def decision_row(run_id: str, worker: str, seq: int, d: Any, crop_png: bytes | None) -> tuple[Any, ...]:
    """A ``devices`` row from a fusion's device decision and its crop."""
    return (run_id, worker, seq, int(d.window_id), d.job_id, int(d.acquired_ns), int(d.encoder_count),
            float(d.belt_s_mm), float(d.belt_y_mm), float(d.size_mm[0]), float(d.size_mm[1]), float(d.angle_rad),
            int(d.job_id is not None), None if d.score is None else float(d.score), ",".join(d.classes), crop_png)


def twin_row(run_id: str, d: dict[str, Any], job_id: int | None, reason: str | None) -> tuple[Any, ...]:
    """A ``twin_devices`` row from one device of the plant twin's report."""
    return (run_id, int(d["device_id"]), d["kind"], int(bool(d["has_battery"])), int(bool(d["scanned"])),
            d["outcome"], int(d["gripped_at_s"] is not None), float(d["scene_s_mm"]), float(d["y_mm"]), job_id,
            reason)


def alarm_row(run_id: str) -> Callable[[Any], Sequence[Any]]:
    """Turns an alarm event (raised, cleared, acknowledged) into an ``alarm_events`` row."""
    seq = [0]

    def row(a: Any) -> Sequence[Any]:
        seq[0] += 1
        return (run_id, seq[0], int(a.t_ns), a.alarm, a.event, a.detail, a.source)
    return row
