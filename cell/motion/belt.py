"""Belt tracking from the encoder: where a job's device is now, and how fast the belt runs.

Positions come from belt travel measured by the encoder since the job's acquisition, never from wall
time, so a belt that slows or stops is followed exactly. The velocity estimate (for speed matching
only) is the travel over a short window of past cycles. Allocation-free per update.

:class:`BeltTracker` is the one piece of :mod:`cell.motion` with state (the encoder's recent counts); the
state machine updates it once a cycle and reads positions and speed from it.
"""

from __future__ import annotations

from dataclasses import dataclass

from cell.config.schema import CellConfig


@dataclass(frozen=True)
class Frames:
    """Belt frame B ↔ robot frame R (axes parallel; DESIGN.md §3)."""

    robot_x_mm: float
    robot_y_mm: float
    belt_z_robot_mm: float

    @classmethod
    def from_config(cls, cfg: CellConfig) -> Frames:
        """The configured layout."""
        return cls(cfg.layout.robot_x_mm, cfg.layout.robot_y_mm, cfg.layout.belt_z_robot_mm)

    def to_robot(self, x_belt_mm: float, y_belt_mm: float, z_above_belt_mm: float) -> tuple[float, float, float]:
        """A belt-frame point in the robot frame."""
        return (x_belt_mm - self.robot_x_mm, y_belt_mm - self.robot_y_mm, self.belt_z_robot_mm + z_above_belt_mm)


class BeltTracker:
    """Encoder count → belt travel (mm) and a windowed belt velocity (mm/s)."""

    __slots__ = ("_counts", "_head", "_n", "_times", "count", "counts_per_mm", "now_ns", "window")

    def __init__(self, counts_per_mm: float, window_cycles: int = 20) -> None:
        self.counts_per_mm = counts_per_mm
        self.window = max(2, window_cycles)
        self._counts = [0] * self.window
        self._times = [0] * self.window
        self._head = 0
        self._n = 0
        self.count = 0
        self.now_ns = 0

    @classmethod
    def from_config(cls, cfg: CellConfig) -> BeltTracker:
        """The tracker of the configured encoder, its velocity over ``[pick] belt_velocity_window_ms`` in cycles
        (at least 2)."""
        return cls(cfg.belt.encoder_counts_per_mm, round(cfg.pick.belt_velocity_window_ms * 1e-3 / cfg.cycle.period_s))

    def update(self, count: int, now_ns: int) -> None:
        """This cycle's encoder count."""
        self.count = count
        self.now_ns = now_ns
        self._counts[self._head] = count
        self._times[self._head] = now_ns
        self._head = (self._head + 1) % self.window
        if self._n < self.window:
            self._n += 1

    def travel_since_mm(self, encoder_count: int) -> float:
        """Belt travel since the encoder showed ``encoder_count``."""
        return (self.count - encoder_count) / self.counts_per_mm

    @property
    def velocity_mm_s(self) -> float:
        """Belt speed over the window (0 until two samples exist)."""
        if self._n < 2:
            return 0.0
        newest = (self._head - 1) % self.window
        oldest = (self._head - self._n) % self.window
        dt = self._times[newest] - self._times[oldest]
        if dt <= 0:
            return 0.0
        return (self._counts[newest] - self._counts[oldest]) / self.counts_per_mm / (dt * 1e-9)
