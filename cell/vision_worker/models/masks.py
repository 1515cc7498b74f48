"""The device mask from the segmenter's logits, touching devices split apart (decision 0024), in numpy: the
worker runs it without torch. The network is :mod:`.unet`'s."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def device_mask(logits: NDArray[np.float32], threshold: float = 0.0) -> NDArray[np.bool_]:
    """The device mask (H, W) of one window's logits (K, H, W): device logit > ``threshold`` (0:
    probability 0.5); where there is a contact output, touching devices split apart (:func:`split_contact`)."""
    mask: NDArray[np.bool_] = logits[0] > threshold
    if logits.shape[0] > 1:
        mask = split_contact(mask, mask & (logits[1] > 0.0))
    return mask


CONTACT_GROW_PX = 4
"""How far (full-resolution pixels) :func:`split_contact` widens the predicted contact before it cuts."""


def split_contact(mask: NDArray[np.bool_], contact: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``mask`` with the devices that touch apart: the mask less the (widened) contact falls into cores, one
    per device; every pixel of the contact goes back to its nearest core, and a one-pixel gap is left where
    two cores meet, wide enough for 8-connected blobs (the fusion's) — each device its own blob, almost all
    of it kept. Without contact, ``mask`` itself."""
    if not contact.any():
        return mask
    from scipy import ndimage

    if CONTACT_GROW_PX > 0:  # a predicted band that narrowly misses a neck still cuts it
        import cv2

        k = 2 * CONTACT_GROW_PX + 1
        contact = cv2.dilate(contact.astype(np.uint8), np.ones((k, k), np.uint8)).astype(np.bool_) & mask
    cores, n = ndimage.label(mask & ~contact)
    if n < 2:
        return mask
    nearest = ndimage.distance_transform_edt(cores == 0, return_distances=False, return_indices=True)
    grown = np.where(mask, cores[nearest[0], nearest[1]], 0).astype(np.int32)
    # the gap: a core's pixels next (8-connected: the fusion's blobs are) to a core of a larger label
    largest = ndimage.grey_dilation(grown, size=(3, 3), mode="constant", cval=0)
    gap = (grown > 0) & (largest > grown)
    out: NDArray[np.bool_] = (grown > 0) & ~gap
    return out
