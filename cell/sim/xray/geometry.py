"""Paths of the fan beam's oblique rays through the twin's parts (decision 0022; the geometry itself,
magnification and parallax, is :class:`cell.io.links.scanner.FanBeam`'s).

Paths through parts (:func:`part_path_mm`): a flat part (a prism: its 2-D shape from ``z0`` to ``z0 + h``)
by the midpoint rule over ``n`` heights, ``n`` chosen so that the ray moves at most ``step_mm`` across the
belt between two of them (one height where the ray is nearly vertical — then the path is exactly
``h · sec θ`` inside the shape); a cylinder lying flat exactly, by intersecting the ray with it. With the
source infinitely high, both reduce to the vertical rays of :mod:`cell.sim.xray.scene`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from cell.io.links.scanner import FanBeam
from cell.sim.xray.parts import Cylinder, Part

FloatArray = NDArray[np.float64]

_MAX_HEIGHTS = 64


def heights_needed(fan: FanBeam, height_mm: float, image_y_lo_mm: float, image_y_hi_mm: float,
                   step_mm: float) -> int:
    """How many heights the midpoint rule needs over a part ``height_mm`` tall imaged between these
    columns so that its ray moves at most ``step_mm`` across the belt from one height to the next."""
    reach = max(abs(image_y_lo_mm - fan.centre_mm), abs(image_y_hi_mm - fan.centre_mm))
    shift = height_mm * reach / fan.source_height_mm
    return min(max(math.ceil(shift / step_mm), 1), _MAX_HEIGHTS)


def part_path_mm(part: Part, centre: tuple[float, float], cos: float, sin: float, z_base_mm: float,
                 s: FloatArray, image_y: FloatArray, fan: FanBeam, step_mm: float) -> FloatArray:
    """Path (mm) of the fan beam's rays through one placed part, on the grid ``s`` (rows, 1) × ``image_y``
    (1, cols): the part's shape at scene ``centre`` = (s, y) turned by (cos, sin), from
    ``z_base_mm + part.z_mm`` up by its height, times its fill fraction."""
    z0 = z_base_mm + part.z_mm
    sec = fan.secant(image_y)
    ds = s - centre[0]
    if isinstance(part.shape, Cylinder):
        return part.fill_fraction * sec * _cylinder_dz(part.shape, ds, image_y, centre[1], cos, sin, z0, fan)
    h = part.thickness_mm
    n = heights_needed(fan, h, float(image_y.min()), float(image_y.max()), step_mm)
    hits = np.zeros(np.broadcast_shapes(ds.shape, image_y.shape), dtype=np.float64)
    for k in range(n):
        y = fan.ray_y(image_y, z0 + (k + 0.5) * h / n)
        dy = y - centre[1]
        hits += part.shape.inside(cos * ds + sin * dy, -sin * ds + cos * dy)
    out: FloatArray = (part.fill_fraction * h / n) * sec * hits
    return out


def _cylinder_dz(cyl: Cylinder, ds: FloatArray, image_y: FloatArray, y_c: float, cos: float, sin: float,
                 z0: float, fan: FanBeam) -> FloatArray:
    """The height span (mm) of the rays inside a cylinder lying on ``z0`` (its axis ``z0 + R`` up, along
    (cos, sin) in the (s, y) plane; the shell between ``inner`` and ``R``; ``|a| ≤ length/2``).

    At height z the ray is at y(z) = y' + k·z (k = (c − y')/H); in the cylinder's frame a = a₀ + sin·k·z
    along the axis and b = b₀ + cos·k·z across it, and a point is inside where b² + (z − z_c)² ≤ R²: a
    quadratic in z, cut to the z range where |a| ≤ L/2."""
    k = (fan.centre_mm - image_y) / fan.source_height_mm
    dy0 = image_y - y_c
    a0, b0 = cos * ds + sin * dy0, -sin * ds + cos * dy0
    ka, kb = sin * k, cos * k
    zc = z0 + cyl.radius_mm
    half = cyl.length_mm / 2
    # |a0 + ka·z| ≤ L/2  →  z ∈ [za_lo, za_hi]
    with np.errstate(divide="ignore", invalid="ignore"):
        za1 = np.where(ka != 0.0, (-half - a0) / ka, -np.inf)
        za2 = np.where(ka != 0.0, (half - a0) / ka, np.inf)
    za_lo, za_hi = np.minimum(za1, za2), np.maximum(za1, za2)
    vertical_out = (ka == 0.0) & (np.abs(a0) > half)
    za_lo = np.where(vertical_out, np.inf, za_lo)

    def span(radius: float) -> FloatArray:
        # (b0 + kb z)² + (z − zc)² ≤ r²  →  A z² + 2 B z + C ≤ 0
        a_ = 1.0 + kb * kb
        b_ = b0 * kb - zc
        c_ = b0 * b0 + zc * zc - radius * radius
        disc = b_ * b_ - a_ * c_
        root = np.sqrt(np.maximum(disc, 0.0))
        lo, hi = (-b_ - root) / a_, (-b_ + root) / a_
        lo, hi = np.maximum(lo, za_lo), np.minimum(hi, za_hi)
        out: FloatArray = np.where(disc > 0.0, np.maximum(hi - lo, 0.0), 0.0)
        return out

    dz = span(cyl.radius_mm)
    if cyl.inner_radius_mm > 0.0:
        dz = dz - span(cyl.inner_radius_mm)
    return dz
