"""Checkpoints as ``cell train`` writes them, loaded back into the networks: ``{"config": ..., "model": state}``.

:func:`load_detector`, :func:`load_segmenter` and :func:`load_verifier` build the network from the
checkpoint's ``config`` (the model's dataclass as a dict) and load its weights on the CPU (``weights_only``:
a checkpoint holds tensors and plain values, never code); :func:`file_sha256` names a checkpoint file (a
verifier's manifest names the detector it was trained with by it). Writing checkpoints is training's
(:mod:`cell.vision_worker.training`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import torch
from torch import nn

from cell.vision_worker.models.decision import file_sha256
from cell.vision_worker.models.detector import Detector, DetectorConfig
from cell.vision_worker.models.unet import UNet, UNetConfig
from cell.vision_worker.models.verifier import Verifier, VerifierConfig

M = TypeVar("M", bound=nn.Module)


def load_checkpoint(path: str | Path, build: Callable[[dict[str, Any]], M]) -> M:
    """The model ``build`` makes from a checkpoint's ``config`` (``{"config": ..., "model": state}``), with the
    checkpoint's weights, in eval mode."""
    ckpt = torch.load(Path(path), map_location="cpu", weights_only=True)
    model = build(ckpt["config"])
    model.load_state_dict(ckpt["model"])
    return model.eval()


def load_detector(path: str | Path) -> Detector:
    """A :class:`~.detector.Detector` from a checkpoint, in eval mode."""
    return load_checkpoint(path, lambda c: Detector(DetectorConfig(**c)))


def load_segmenter(path: str | Path) -> UNet:
    """A :class:`~.unet.UNet` from a checkpoint, in eval mode."""
    return load_checkpoint(path, lambda c: UNet(UNetConfig(**c)))


def load_verifier(path: str | Path) -> Verifier:
    """A :class:`~.verifier.Verifier` from a checkpoint, in eval mode."""
    return load_checkpoint(path, lambda c: Verifier(VerifierConfig(**c)))


__all__ = ["file_sha256", "load_checkpoint", "load_detector", "load_segmenter", "load_verifier"]
