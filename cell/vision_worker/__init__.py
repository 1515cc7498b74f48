"""The vision worker: X-ray lines in, pick jobs out (DESIGN.md §4, §5).

The worker's run time:

* :mod:`.acquisition`: lines → calibrated windows (:class:`Acquisition`, :class:`Calibration`, :class:`Window`);
* :mod:`.inference`: the networks on one window (:func:`load_models`: ONNX Runtime or torch behind
  :class:`WindowModels`; :func:`device_threshold`);
* :mod:`.fusion`: detections and device masks of overlapping windows → jobs in the belt frame
  (:class:`Fusion`, :func:`belt_position_mm`);
* :mod:`.pipeline`: the three joined, pure (:class:`VisionPipeline`: lines in, jobs out);
* :mod:`.worker`: the loop around it (:func:`run_worker`, the job sinks);
* :mod:`.models`: what it loads — the networks, their checkpoints, the device decision, the shipped models.

Offline, beside it: :mod:`.training` (``cell train``; the worker imports none of it), :mod:`.evaluate` and
:mod:`.metrics` (``cell eval``, the paper's Table I), :mod:`.dataset` (a dataset directory read back).
The battery classes are the job format's, :data:`cell.io.links.jobs.BATTERY_CLASSES`.

The names below load their module on first use (PEP 562): ``cell run --sim`` imports
:mod:`.acquisition` for the twin's calibration in a process that must not load torch, which
:mod:`.inference` and :mod:`.pipeline` bring.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from cell.vision_worker.acquisition import Acquisition, Calibration, Window, calibrate
    from cell.vision_worker.fusion import BatteryBox, Fusion, FusionSettings, belt_position_mm
    from cell.vision_worker.inference import WindowModels, device_threshold, load_models
    from cell.vision_worker.pipeline import VisionPipeline
    from cell.vision_worker.worker import JobSink, JsonLinesSink, VisionWorker, run_worker

_HOME = {
    "Acquisition": "acquisition", "Calibration": "acquisition", "Window": "acquisition", "calibrate": "acquisition",
    "BatteryBox": "fusion", "Fusion": "fusion", "FusionSettings": "fusion", "belt_position_mm": "fusion",
    "WindowModels": "inference", "device_threshold": "inference", "load_models": "inference",
    "VisionPipeline": "pipeline",
    "JobSink": "worker", "JsonLinesSink": "worker", "VisionWorker": "worker", "run_worker": "worker",
}

__all__ = [
    "Acquisition",
    "BatteryBox",
    "Calibration",
    "Fusion",
    "FusionSettings",
    "JobSink",
    "JsonLinesSink",
    "VisionPipeline",
    "VisionWorker",
    "Window",
    "WindowModels",
    "belt_position_mm",
    "calibrate",
    "device_threshold",
    "load_models",
    "run_worker",
]


def __getattr__(name: str) -> object:
    """The public name ``name`` from the module that defines it (imported on first use)."""
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{home}"), name)
