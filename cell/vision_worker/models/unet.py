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
from cell.vision_worker.models.masks import CONTACT_GROW_PX, device_mask, split_contact

__all__ = ["CONTACT_GROW_PX", "CONTACT_PX", "UNet", "UNetConfig", "contact_target", "device_mask", "segment",
           "split_contact"]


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
        logits = self.forward(F.avg_pool2d(x, s, s, ceil_mode=True) if s > 1 else x)
        # the size as the tensor's own shape, not Python ints, so that an exported graph takes any window size
        return F.interpolate(logits, size=x.shape[-2:], mode="bilinear", align_corners=False) if s > 1 else logits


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
