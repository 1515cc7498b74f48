"""The typed status snapshot: what the controller tells the HMI, about ten times a second.

:class:`StatusSnapshot` and its parts are frozen dataclasses; the controller builds one now and then (every
``snapshot_every_cycles``, outside the cycle's allocation-free path: a snapshot allocates), the endpoint
sends it as JSON (:meth:`StatusSnapshot.to_json`, the ``data`` of a ``status`` message) and the HMI's client
decodes it (:meth:`StatusSnapshot.from_json`), every field checked by its type (and the range its
``metadata`` gives) with :mod:`cell.io.links.validate`: a field missing, unknown, of the wrong type or out of
range is a :class:`~cell.io.links.validate.ProtocolError` naming its path (``drives[1].position_rad``).

The JSON form is the dataclasses' fields by name: nested parts as objects, tuples as lists, ``None`` as
``null``, the missed-job counts as an object of reason → count.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Self, TypeVar

from cell.io.links import validate as v

_COUNT = {"range": (0, v.INT64_MAX)}
"""Field metadata: a count (an integer ≥ 0)."""


@dataclass(frozen=True)
class JobRow:
    """A job as the HMI lists it: where its device is now (robot frame, mm) and when it reaches the pick window."""

    job: int = dataclasses.field(metadata=_COUNT)
    device: int = dataclasses.field(metadata=_COUNT)
    x_mm: float
    y_mm: float
    to_window_s: float | None
    """Seconds until the device reaches the pick window (negative: it has); None while the belt stands."""


@dataclass(frozen=True)
class Counters:
    """Jobs seen, devices picked, jobs missed by reason, jobs the queue could not take."""

    jobs: int = dataclasses.field(metadata=_COUNT)
    picked: int = dataclasses.field(metadata=_COUNT)
    missed: Mapping[str, int]
    """Reason (a :class:`cell.states.machine.MissReason` value) → how many jobs missed for it."""
    queue_overflows: int = dataclasses.field(metadata=_COUNT)


@dataclass(frozen=True)
class DriveStatus:
    """One drive: its CiA 402 power state, arm angle, following error and fault code."""

    name: str
    state: str
    """The :class:`cell.io.ethercat.cia402.DriveState` name (``OPERATION_ENABLED``)."""
    position_rad: float
    following_error: int
    """Counts (0x60F4)."""
    error_code: int = dataclasses.field(metadata={"range": (0, 0xFFFF)})
    """0x603F; 0 without a fault."""


@dataclass(frozen=True)
class CycleStats:
    """The executive's timing over its recent cycles (µs)."""

    late_p50_us: float
    late_p99_us: float
    late_max_us: float
    exec_p99_us: float
    overruns: int = dataclasses.field(metadata=_COUNT)


@dataclass(frozen=True)
class Event:
    """A state change: when (s on the controller's clock) and into which state."""

    t_s: float
    state: str


@dataclass(frozen=True)
class VisionStatus:
    """Whether the vision worker beats: alive, seconds since its last heartbeat (None before the first),
    restarts by this run; how old its scanner's flat field is (hours; None where its calibration does not
    say); how many scanner lines it never got (a device in them gets no job)."""

    alive: bool
    silent_s: float | None
    restarts: int = dataclasses.field(metadata=_COUNT)
    flat_age_h: float | None
    lines_lost: int = dataclasses.field(metadata=_COUNT)


@dataclass(frozen=True)
class EndRow:
    """How a job ended: picked, or missed with its reason ("" when picked)."""

    job: int = dataclasses.field(metadata=_COUNT)
    device: int = dataclasses.field(metadata=_COUNT)
    outcome: str
    reason: str
    robot: int = 1
    """Which robot (1: the upstream one) ended or passed it."""


@dataclass(frozen=True)
class RobotRow:
    """One robot of the cell: its state, why it is in fault, its job's id, valve and vacuum, and its counters
    (jobs it took, picked, passed on to the robots downstream, missed)."""

    name: str
    state: str
    fault: str
    job: int | None
    valve: bool
    vacuum: bool
    jobs: int = dataclasses.field(metadata=_COUNT)
    picked: int = dataclasses.field(metadata=_COUNT)
    passed: int = dataclasses.field(metadata=_COUNT)
    missed: int = dataclasses.field(metadata=_COUNT)


@dataclass(frozen=True)
class AlarmRow:
    """A listed alarm: its code (a :class:`cell.states.alarms.AlarmCode` value), what it says, when it was raised
    (s on the controller's clock), whether its condition still holds and whether an operator acknowledged it."""

    code: str
    detail: str
    raised_s: float
    active: bool
    acked: bool


@dataclass(frozen=True)
class StatusSnapshot:
    """The whole status (see the module docstring)."""

    state: str
    """The pick cycle's state."""
    fault: str
    """Why the cell is in fault ("" when it is not)."""
    bus: str
    """The :class:`cell.io.ethercat.bus.BusState` value."""
    bus_recovery: str
    """The :class:`cell.io.ethercat.supervisor.RecoveryState` value."""
    belt_speed_mm_s: float
    valve: bool
    vacuum: bool
    job: JobRow | None
    """The job in progress, if any."""
    queue: tuple[JobRow, ...]
    """The waiting jobs, the most downstream first (at most ten)."""
    counters: Counters
    drives: tuple[DriveStatus, ...]
    cycle: CycleStats | None
    """None before the first cycle."""
    events: tuple[Event, ...]
    """The recent state changes, oldest first."""
    vision: VisionStatus | None
    """None where no vision worker is watched."""
    alarms: tuple[AlarmRow, ...] = ()
    """The listed alarms, oldest first: active ones, and cleared ones not yet acknowledged."""
    recent: tuple[EndRow, ...] = ()
    """The last jobs' ends, oldest first (at most five)."""
    robots: tuple[RobotRow, ...] = ()
    """Every robot, upstream first (one row for a one-robot cell)."""

    def to_json(self) -> str:
        """The JSON text of this snapshot; :class:`ValueError` if a float is NaN or infinite (it would not
        decode)."""
        return json.dumps(dataclasses.asdict(self), allow_nan=False, separators=(",", ":"))

    @classmethod
    def from_json(cls, raw: str | bytes) -> Self:
        """The snapshot ``raw`` holds, every field checked; :class:`~cell.io.links.validate.ProtocolError`
        naming the first field that is wrong."""
        return cls.from_data(v.loads(raw))

    @classmethod
    def from_data(cls, data: Any, path: str = "") -> Self:
        """The snapshot parsed JSON ``data`` holds (the ``data`` of a ``status`` message), every field checked."""
        return decode(cls, data, path)


T = TypeVar("T")


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    hints = _HINTS.get(cls)
    if hints is None:
        hints = _HINTS[cls] = typing.get_type_hints(cls)
    return hints


def decode(cls: type[T], data: Any, path: str = "") -> T:
    """The dataclass ``cls`` that parsed JSON ``data`` describes: exactly its fields, each of its type."""
    hints = _hints(cls)
    fs = dataclasses.fields(cls)  # type: ignore[arg-type]
    d = v.fields(data, path, [f.name for f in fs])
    return cls(**{f.name: _value(hints[f.name], d[f.name], v.at(path, f.name), f.metadata) for f in fs})


def _value(tp: Any, value: Any, path: str, meta: Mapping[str, Any]) -> Any:
    origin = typing.get_origin(tp)
    if origin is types.UnionType or origin is typing.Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None and len(args) < len(typing.get_args(tp)):
            return None
        return _value(args[0], value, path, meta)
    if origin is tuple:
        item = typing.get_args(tp)[0]
        return tuple(_value(item, x, v.at(path, k), {}) for k, x in enumerate(v.array(value, path)))
    if origin is Mapping or origin is dict:
        key_tp, val_tp = typing.get_args(tp)
        assert key_tp is str
        return {v.text(k, path, 200): _value(val_tp, x, v.at(path, k), _COUNT) for k, x in v.obj(value, path).items()}
    if dataclasses.is_dataclass(tp):
        return decode(tp, value, path)  # type: ignore[arg-type]
    lo, hi = meta.get("range", (None, None))
    if tp is bool:
        return v.boolean(value, path)
    if tp is int:
        return v.integer(value, path, v.INT64_MIN if lo is None else lo, v.INT64_MAX if hi is None else hi)
    if tp is float:
        return v.number(value, path, -math.inf if lo is None else lo, math.inf if hi is None else hi)
    if tp is str:
        return v.text(value, path)
    raise TypeError(f"{path}: no decoder for {tp!r}")  # a field of a type this module does not know: a bug here
