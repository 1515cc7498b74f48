"""Material calibration of a dual-energy scanner (issue #17, decision 0037): this scanner's logarithms of the
HE and TE transmissions mapped onto those the *reference scanner* would measure through the same material.

A scanner with another tube voltage or other thresholds sees the same object with other HE and TE
attenuations, and the ratio of the two, which tells the materials apart, moves most (by 40 levels of 255 for
a HE threshold 10 keV higher). Dark and flat fields do not undo that. Dual-energy scanners are calibrated for
it with a step wedge of basis materials. Any material's pair of attenuations is close to that of some
combination of two or three basis materials, so a map fitted on the wedge's steps carries over to the
materials between them. The wedge is a crossed wedge of plastic, aluminium and steel steps (the part:
:mod:`cell.io.links.wedge`; reading a scan of it: :mod:`.wedge`). The calibration scans it with this scanner
and knows what the reference scanner reads through it (the reading that ships with the models:
:func:`cell.vision_worker.models.shipped.reference_wedge`). The reference is the scanner the models were
trained around: ``[detector]``'s default tube voltage and thresholds (:data:`REFERENCE_FIELDS`).
:meth:`MaterialMap.fit` fits, per channel, a polynomial without a constant term in both logarithms (open belt
stays open). The acquisition applies the map of the calibration file before the 8-bit map (:mod:`.acquisition`;
the twin fits one where ``[vision] material_calibration`` says so).

Pure numpy. ``cell calibrate wedge`` fits a plant's map (:mod:`cell.run.calibrate`); the twin scans its own
wedge the same way (:mod:`cell.run.wedge`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

F32 = NDArray[np.float32]

REFERENCE_FIELDS = ("tube_voltage_kv", "te_threshold_kev", "he_threshold_kev")
"""The ``[detector]`` settings whose defaults make the reference scanner (the rest is this scanner's)."""

TERMS = 9
"""h, t, h², h·t, t², h³, t³, h²·t, h·t² of the two logarithms h = ln T_HE, t = ln T_TE."""


def _terms(h: NDArray[np.floating], t: NDArray[np.floating]) -> NDArray[np.float64]:
    h, t = np.asarray(h, np.float64), np.asarray(t, np.float64)
    return np.stack([h, t, h * h, h * t, t * t, h ** 3, t ** 3, h * h * t, h * t * t], axis=-1)


@dataclass(frozen=True)
class MaterialMap:
    """ln T_HE and ln T_TE of this scanner → the reference scanner's: per channel the coefficients of
    :data:`TERMS`; zero logarithms (open belt) map to zero."""

    he: tuple[float, ...]
    te: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.he) != TERMS or len(self.te) != TERMS or not np.all(np.isfinite([*self.he, *self.te])):
            raise ValueError(f"a material map has {TERMS} finite coefficients per channel")

    @classmethod
    def fit(cls, own_he: NDArray[np.floating], own_te: NDArray[np.floating], ref_he: NDArray[np.floating],
            ref_te: NDArray[np.floating]) -> MaterialMap:
        """The least-squares map from this scanner's logarithms of the wedge's steps to the reference's.
        ValueError for fewer steps than terms or logarithms that are not finite."""
        a = _terms(own_he, own_te)
        if a.shape[0] < TERMS or not (np.all(np.isfinite(a)) and np.all(np.isfinite(ref_he))
                                      and np.all(np.isfinite(ref_te))):
            raise ValueError(f"a material map needs at least {TERMS} finite steps, got {a.shape[0]}")
        he, *_ = np.linalg.lstsq(a, np.asarray(ref_he, np.float64), rcond=None)
        te, *_ = np.linalg.lstsq(a, np.asarray(ref_te, np.float64), rcond=None)
        return cls(tuple(float(v) for v in he), tuple(float(v) for v in te))

    def apply(self, log_he: F32, log_te: F32) -> tuple[F32, F32]:
        """The reference scanner's ln T_HE and ln T_TE for this scanner's (float32 arrays of one shape),
        clipped to ≤ 0 (no step the wedge holds transmits more than open belt)."""
        h, t = log_he, log_te
        hh, tt, ht = h * h, t * t, h * t
        out = []
        for c in (self.he, self.te):
            v = (np.float32(c[0]) * h + np.float32(c[1]) * t + np.float32(c[2]) * hh + np.float32(c[3]) * ht
                 + np.float32(c[4]) * tt + (np.float32(c[5]) * h + np.float32(c[7]) * t) * hh
                 + (np.float32(c[6]) * t + np.float32(c[8]) * h) * tt)
            out.append(np.minimum(v, np.float32(0.0)).astype(np.float32, copy=False))
        return out[0], out[1]

    def to_array(self) -> NDArray[np.float64]:
        """(2, TERMS): HE's coefficients, then TE's (for a calibration file)."""
        return np.array([self.he, self.te], dtype=np.float64)

    @classmethod
    def from_array(cls, a: NDArray[np.floating]) -> MaterialMap:
        """What :meth:`to_array` gave; ValueError for another shape."""
        a = np.asarray(a, np.float64)
        if a.shape != (2, TERMS):
            raise ValueError(f"a material map is ({2}, {TERMS}) coefficients, got {a.shape}")
        return cls(tuple(float(v) for v in a[0]), tuple(float(v) for v in a[1]))
