"""A single-stage, anchor-free battery detector with a heatmap head (CenterNet-like).

The window (3 × 876 × 2000, HE, TE, ratio in 0..1) is area-reduced by ``scale`` (4: 1.6 mm pixels) — or,
with ``stem="patch"``, cut into ``scale`` × ``scale`` patches that a learned 1 × 1 convolution maps to
:data:`PATCH_CHANNELS` channels at the same reduced size (initialised so that its first three are the area
average: :func:`patch_from_area` turns an area model into a patch model with the same output) —, run
through a small strided encoder to 1/16 of the reduced input and a feature-pyramid decoder back to 1/4 of it:
the output cells are ``stride = 4 * scale`` window pixels (16 px, 6.4 mm). A detector of ``in_channels=2``
(area stem) reads the window's first two channels only — HE and TE, not their ratio —, the ablation of the
material channel (decision 0025); every detector takes the whole window. Each cell predicts

* ``heat``: one logit per class, the likelihood that a battery's centre falls in the cell;
* ``reg``: the centre's offset from the cell's corner (x, y, in cells) and the box's log size (w, h, in cells).

:func:`decode` (:mod:`.boxes`, in numpy: the worker runs it without torch) takes the cells of the sigmoid
heatmap, the top ``k`` above a score threshold, turns them into boxes in window pixels and runs a class-wise
NMS.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 (torch's convention)
from numpy.typing import NDArray
from torch import Tensor, nn

from cell.io.links.jobs import BATTERY_CLASSES
from cell.vision_worker.models.boxes import PRE_NMS, Detection, box_iou, decode, nms, window_input

__all__ = ["N_CLASSES", "PATCH_CHANNELS", "PRE_NMS", "WINDOW_CHANNELS", "Detection", "Detector", "DetectorConfig",
           "box_iou", "conv_bn", "decode", "detect", "detector_config_dict", "nms", "pad_to", "patch_from_area",
           "patches", "to_input"]

N_CLASSES = len(BATTERY_CLASSES)
"""Heat-map channels, one per battery class of the job format (:data:`cell.io.links.jobs.BATTERY_CLASSES`)."""

PATCH_CHANNELS = 8
"""Channels of the learned patch stem's output (``stem="patch"``): the area average's and five more."""


def conv_bn(c_in: int, c_out: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    """3 × 3 convolution, batch norm, ReLU."""
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, padding=dilation, dilation=dilation, bias=False),
                         nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


def pad_to(x: Tensor, multiple: int) -> Tensor:
    """Pad the bottom and right of ``x`` with its edge values to a multiple of ``multiple``."""
    h, w = x.shape[-2:]
    ph, pw = (-h) % multiple, (-w) % multiple
    if ph or pw:
        x = F.pad(x, (0, pw, 0, ph), mode="replicate")
    return x


WINDOW_CHANNELS = 3
"""Channels of a window (HE, TE, HE/TE ratio), whatever a detector reads of them."""


@dataclass(frozen=True)
class DetectorConfig:
    """Shape of a :class:`Detector`."""

    in_channels: int = 3
    n_classes: int = N_CLASSES
    scale: int = 4
    width: int = 16
    stem: str = "area"  # "area": the window area-reduced by ``scale``; "patch": a learned patchify stem

    def __post_init__(self) -> None:
        if self.stem not in ("area", "patch"):
            raise ValueError(f"unknown detector stem {self.stem!r} (area, patch)")
        if not 1 <= self.in_channels <= WINDOW_CHANNELS or (self.stem == "patch" and self.in_channels != 3):
            raise ValueError(f"a detector reads 1 to {WINDOW_CHANNELS} of the window's channels (the patch stem "
                             f"all three), not {self.in_channels}")

    @property
    def stride(self) -> int:
        """Window pixels per output cell."""
        return 4 * self.scale


class Detector(nn.Module):
    """Encoder to 1/16, FPN decoder to 1/4 of the reduced input, shared 3 × 3 head, heat + reg outputs."""

    def __init__(self, config: DetectorConfig = DetectorConfig()) -> None:
        super().__init__()
        self.config = config
        w = config.width
        c0, c1, c2, c3 = w, 2 * w, 4 * w, 6 * w
        c_in = config.in_channels
        self.patch: nn.Conv2d | None = None
        if config.stem == "patch":  # (C · s², h, w) patches → PATCH_CHANNELS, the first C the area average
            s2 = config.scale * config.scale
            self.patch = nn.Conv2d(c_in * s2, PATCH_CHANNELS, 1)
            with torch.no_grad():
                nn.init.normal_(self.patch.weight, 0.0, 0.02)
                self.patch.weight[:c_in] = 0.0
                for c in range(c_in):  # pixel_unshuffle orders channels c · s² + dy · s + dx
                    self.patch.weight[c, c * s2:(c + 1) * s2] = 1.0 / s2
                assert self.patch.bias is not None
                nn.init.zeros_(self.patch.bias)
            c_in = PATCH_CHANNELS
        self.stem = nn.Sequential(conv_bn(c_in, c0, 2), conv_bn(c0, c0))  # 1/2
        self.d1 = nn.Sequential(conv_bn(c0, c1, 2), conv_bn(c1, c1))  # 1/4
        self.d2 = nn.Sequential(conv_bn(c1, c2, 2), conv_bn(c2, c2))  # 1/8
        self.d3 = nn.Sequential(conv_bn(c2, c3, 2), conv_bn(c3, c3), conv_bn(c3, c3, dilation=2))  # 1/16
        self.l3 = nn.Conv2d(c3, c2, 1)
        self.u2 = conv_bn(c2, c2)
        self.l2 = nn.Conv2d(c2, c1, 1)
        self.u1 = conv_bn(c1, c1)
        self.head = conv_bn(c1, c1)
        self.heat = nn.Conv2d(c1, config.n_classes, 1)
        self.reg = nn.Conv2d(c1, 4, 1)
        assert self.heat.bias is not None and self.reg.bias is not None
        nn.init.constant_(self.heat.bias, -math.log((1 - 0.05) / 0.05))  # prior 0.05: a calm start
        nn.init.zeros_(self.reg.weight)
        nn.init.constant_(self.reg.bias, 0.5)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Reduced input (B, C, h, w) — for the patch stem the window's patches (B, C · scale², h, w),
        :func:`patches` — → (heat logits (B, K, ⌈h/4⌉', w'), reg (B, 4, …)) on the padded grid."""
        if self.patch is not None:
            x = self.patch(x)
        elif x.shape[1] != self.config.in_channels:  # the window's first channels (HE, TE without the ratio)
            x = x[:, :self.config.in_channels]
        x = pad_to(x, 16)
        f1 = self.d1(self.stem(x))
        f2 = self.d2(f1)
        f3 = self.d3(f2)
        p2 = self.u2(f2 + F.interpolate(self.l3(f3), scale_factor=2.0, mode="nearest"))
        p1 = self.u1(f1 + F.interpolate(self.l2(p2), scale_factor=2.0, mode="nearest"))
        h = self.head(p1)
        return self.heat(h), self.reg(h)

    def forward_window(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """A full-resolution window (B, C, H, W) in 0..1: reduce by ``scale``, then :meth:`forward`."""
        s = self.config.scale
        if self.patch is not None:
            return self.forward(patches(x, s))
        return self.forward(F.avg_pool2d(x, s, s, ceil_mode=True) if s > 1 else x)


def patches(x: Tensor, scale: int) -> Tensor:
    """A full-resolution window (B, C, H, W) as its ``scale`` × ``scale`` patches (B, C · scale², ⌈H/s⌉, ⌈W/s⌉)
    (edge pixels repeated to a multiple of ``scale``)."""
    return F.pixel_unshuffle(pad_to(x, scale), scale)


def patch_from_area(area: Detector) -> Detector:
    """A patch-stem detector that computes what the area-stem ``area`` does (its weights; the extra stem
    inputs' weights zero), to fine-tune from: the learned stem starts as the area average."""
    if area.config.stem != "area":
        raise ValueError(f"not an area-stem detector: {area.config.stem}")
    model = Detector(DetectorConfig(**{**asdict(area.config), "stem": "patch"}))
    state = area.state_dict()
    first = "stem.0.0.weight"
    w = model.state_dict()[first].clone()
    w.zero_()
    w[:, :area.config.in_channels] = state[first]
    model.load_state_dict({**state, first: w, **{f"patch.{k}": v for k, v in model.patch.state_dict().items()}}
                          if model.patch is not None else state)
    return model.train(area.training)


def to_input(image: NDArray[np.uint8]) -> Tensor:
    """An RGB window (H, W, 3) uint8 as the dataset writes it (R = HE, G = TE, B = ratio) → (1, 3, H, W)
    (:func:`~cell.vision_worker.models.boxes.window_input` as a tensor)."""
    return torch.from_numpy(window_input(image))


@torch.no_grad()
def detect(model: Detector, image: NDArray[np.uint8], **decode_args: Any) -> list[Detection]:
    """Detections on one RGB window (H, W, 3) uint8, in window pixels."""
    model.eval()
    heat, reg = model.forward_window(to_input(image))
    return decode(heat, reg, model.config.stride, size=(image.shape[0], image.shape[1]), **decode_args)[0]


def detector_config_dict(config: DetectorConfig) -> dict[str, Any]:
    """The config as JSON-able values (for checkpoints and manifests)."""
    return asdict(config)
