"""The line scanner's imaging geometry: a point source over the belt, magnification and parallax across it
(decision 0022). The twin renders through it; the vision worker corrects a job's grip point with it.

A line scanner's source is a focal spot ``H = source_height_mm`` above the belt's top surface, over the
line across the belt at ``y = centre_mm`` (the central ray); the detector line lies under the belt in the
plane through the spot and the scan line, so every ray lies in a plane of constant ``s`` (belt travel):
there is no magnification along the belt — the encoder triggers the lines, one per pitch of travel —, only
across it. The scanner is calibrated in the belt plane: image column ``y`` (mm from pixel 0) is where the
ray that reaches that pixel crosses the belt's top surface (how a plant calibrates such a scanner, with a
phantom lying on the belt). A point ``z`` above the belt at ``y`` is then imaged at

    y' = c + (y − c) · H / (H − z)                   (:meth:`FanBeam.image_y`)

— magnified by ``M(z) = H / (H − z)`` about the central ray and pushed away from it: the parallax. The ray
of image column ``y'`` is at ``y(z) = y' + (c − y') · z / H`` at height ``z`` (:meth:`FanBeam.ray_y`), and
it crosses a slab of height ``h`` along ``h · sec θ`` with ``tan θ = (y' − c) / H``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from cell.config import DetectorConfig

Box = tuple[float, float, float, float]
"""An axis-aligned box in the scene frame: (s0, y0, s1, y1), mm."""

Y = TypeVar("Y", float, NDArray[np.float64])


@dataclass(frozen=True)
class FanBeam:
    """The source ``source_height_mm`` above the belt's top surface, its central ray at ``centre_mm``
    across the belt from pixel 0. Raises ValueError for a height that is not positive."""

    source_height_mm: float
    centre_mm: float

    def __post_init__(self) -> None:
        if not self.source_height_mm > 0.0 or not math.isfinite(self.centre_mm):
            raise ValueError(f"fan beam: source height {self.source_height_mm} mm, centre {self.centre_mm} mm")

    @staticmethod
    def from_config(detector: DetectorConfig) -> FanBeam | None:
        """The configured scanner's fan beam, or None where the configuration says its rays are vertical
        (``fan_beam`` off: the twin's idealised scanner)."""
        if not detector.fan_beam:
            return None
        return FanBeam(detector.source_height_mm, detector.beam_centre_mm)

    def magnification(self, z_mm: float) -> float:
        """How much larger across the belt a point ``z_mm`` above the belt is imaged; ValueError at or above
        the source."""
        if not z_mm < self.source_height_mm:
            raise ValueError(f"fan beam: {z_mm} mm is not below the source ({self.source_height_mm} mm)")
        return self.source_height_mm / (self.source_height_mm - z_mm)

    def image_y(self, y_mm: Y, z_mm: float) -> Y:
        """Where across the image a point at ``y_mm``, ``z_mm`` above the belt, appears."""
        return self.centre_mm + (y_mm - self.centre_mm) * self.magnification(z_mm)

    def ray_y(self, image_y_mm: Y, z_mm: float) -> Y:
        """Where across the belt the ray of image column ``image_y_mm`` is at ``z_mm`` above the belt (the
        inverse of :meth:`image_y`: the parallax correction of a point known to lie at that height)."""
        return image_y_mm + (self.centre_mm - image_y_mm) * (z_mm / self.source_height_mm)

    def secant(self, image_y_mm: Y) -> Y:
        """sec θ of the ray of image column ``image_y_mm``: its path per mm of height."""
        t = (image_y_mm - self.centre_mm) / self.source_height_mm
        return np.sqrt(1.0 + t * t)  # type: ignore[no-any-return]

    def image_box(self, box: Box, z0_mm: float, z1_mm: float) -> Box:
        """The image of a prism on ``box`` between heights ``z0_mm`` and ``z1_mm``: its box in the image."""
        ys = [float(self.image_y(y, z)) for y in (box[1], box[3]) for z in (z0_mm, z1_mm)]
        return box[0], min(ys), box[2], max(ys)
