"""A small U-Net for device masks (device vs belt) at a reduced resolution, upsampled to the window.

The window is area-reduced by ``scale`` (4: 1.6 mm pixels); four levels (widths ``w, 2w, 4w, 8w``) with
max-pool down, bilinear up and skip concatenation; one logit per reduced pixel and output.
:meth:`UNet.forward_window` reduces a full window, runs the net, and upsamples the logits bilinearly to the
window's size, so that the mask's edges fall between the reduced pixels.

**Touching devices** (decision 0023). A mask alone joins two devices that touch into one blob, and the
fusion would grip the pair between them. With ``outputs = 2`` the second logit marks *contact*: device
pixels within :data:`CONTACT_PX` full-resolution pixels of another device
(:func:`contact_target`); :func:`device_mask` carves the contact out of the mask, so each device becomes
its own blob. A checkpoint with one output (the first segmenter) gives the plain mask.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 (torch's convention)
from numpy.typing import NDArray
from torch import Tensor, nn

from cell.vision_worker.models.detector import conv_bn, pad_to, to_input


@dataclass(frozen=True)
class UNetConfig:
    """Shape of a :class:`UNet`."""

    in_channels: int = 3
    scale: int = 4
    width: int = 8
    outputs: int = 1  # 1: the device mask; 2: the mask and the contact between touching devices


CONTACT_PX = 8
"""How far (full-resolution pixels: 3.2 mm at 0.4 mm, two pixels of the segmenter's 1.6 mm grid) into a
device its contact with another one reaches: a band the reduced grid resolves and learns."""


def _double(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(conv_bn(c_in, c_out), conv_bn(c_out, c_out))


class UNet(nn.Module):
    """Segmenter: reduced input (B, C, h, w) → logits (B, outputs, h, w): device, then contact."""

    def __init__(self, config: UNetConfig = UNetConfig()) -> None:
        super().__init__()
        self.config = config
        w = config.width
        self.e0 = _double(config.in_channels, w)
        self.e1 = _double(w, 2 * w)
        self.e2 = _double(2 * w, 4 * w)
        self.e3 = _double(4 * w, 8 * w)
        self.u2 = _double(8 * w + 4 * w, 4 * w)
        self.u1 = _double(4 * w + 2 * w, 2 * w)
        self.u0 = _double(2 * w + w, w)
        self.out = nn.Conv2d(w, config.outputs, 1)

    def forward(self, x: Tensor) -> Tensor:
        h, w = x.shape[-2:]
        x = pad_to(x, 8)
        f0 = self.e0(x)
        f1 = self.e1(F.max_pool2d(f0, 2))
        f2 = self.e2(F.max_pool2d(f1, 2))
        f3 = self.e3(F.max_pool2d(f2, 2))
        up = F.interpolate
        g2 = self.u2(torch.cat([up(f3, scale_factor=2.0, mode="bilinear", align_corners=False), f2], 1))
        g1 = self.u1(torch.cat([up(g2, scale_factor=2.0, mode="bilinear", align_corners=False), f1], 1))
        g0 = self.u0(torch.cat([up(g1, scale_factor=2.0, mode="bilinear", align_corners=False), f0], 1))
        logits: Tensor = self.out(g0)[..., :h, :w]
        return logits

    def forward_window(self, x: Tensor) -> Tensor:
        """A full window (B, C, H, W) in 0..1 → logits (B, outputs, H, W): reduce, segment, upsample."""
        s = self.config.scale
        size = (int(x.shape[-2]), int(x.shape[-1]))
        logits = self.forward(F.avg_pool2d(x, s, s, ceil_mode=True) if s > 1 else x)
        return F.interpolate(logits, size=size, mode="bilinear", align_corners=False) if s > 1 else logits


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


def contact_target(ids: NDArray[np.integer], reach_px: int = CONTACT_PX) -> NDArray[np.bool_]:
    """The contact a segmenter learns from a device-id mask (0: belt): the pixels of a device within
    ``reach_px`` (Chebyshev) of a pixel of another device — where the largest id in the square around it is
    larger than its own, or the smallest device id there smaller (a grey dilation and erosion, milliseconds
    for a window)."""
    import cv2

    ids16 = np.ascontiguousarray(ids, dtype=np.uint16)
    kernel = np.ones((2 * reach_px + 1, 2 * reach_px + 1), np.uint8)
    largest = cv2.dilate(ids16, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    devices_only = np.where(ids16 > 0, ids16, np.uint16(65535))
    smallest = cv2.erode(devices_only, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=65535)
    out: NDArray[np.bool_] = (ids16 > 0) & ((largest > ids16) | (smallest < ids16))
    return out


@torch.no_grad()
def segment(model: UNet, image: NDArray[np.uint8], threshold: float = 0.0) -> NDArray[np.bool_]:
    """Device mask (H, W) of one RGB window (H, W, 3) uint8 (:func:`device_mask`)."""
    model.eval()
    logits = model.forward_window(to_input(image))
    return device_mask(logits[0].numpy(), threshold)
