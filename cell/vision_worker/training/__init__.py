"""Training of the vision worker's networks, offline (``cell train``): nothing here runs in the worker.

* :mod:`.data`: :class:`Windows` of a dataset from the twin, reduced for the models, with random crops,
  flips and noise (:func:`batch`) and the detector's targets (:func:`heat_targets`);
* :mod:`.train`: :func:`train_detector`, :func:`train_segmenter` (AdamW, cosine schedule, early stopping,
  checkpoints and the run's manifest), :func:`write_device_threshold`;
* :mod:`.threshold`: the choice of the device score threshold on a val split (:func:`choose_device_threshold`
  on :func:`device_scores`);
* :mod:`.verifier`: the verifier's training data mined from the detector (:func:`mine_candidates`), its fit
  (:func:`fit_verifier`) and :func:`train_verifier` (checkpoint, manifest, the pair's threshold).

Training imports the runtime networks and checkpoint loading of :mod:`cell.vision_worker.models`; nothing of
the worker's imports this package.
"""

from cell.vision_worker.training.data import (
    Augment,
    Windows,
    batch,
    concat_windows,
    heat_targets,
    load_windows,
    to_patches,
)
from cell.vision_worker.training.threshold import (
    DEFAULT_MISS_COST,
    SCORE_CEIL,
    SCORE_FLOOR,
    DeviceThreshold,
    calibrate_device_threshold,
    choose_device_threshold,
    device_scores,
)
from cell.vision_worker.training.train import (
    TrainConfig,
    TrainResult,
    code_version,
    repeat_factors,
    train_detector,
    train_segmenter,
    write_device_threshold,
)
from cell.vision_worker.training.verifier import (
    NEGATIVE_IOU,
    POSITIVE_IOU,
    Candidates,
    VerifierTrainConfig,
    candidate_label,
    concat_candidates,
    fit_verifier,
    mine_candidates,
    save_verifier,
    train_verifier,
)

__all__ = [
    "DEFAULT_MISS_COST",
    "NEGATIVE_IOU",
    "POSITIVE_IOU",
    "SCORE_CEIL",
    "SCORE_FLOOR",
    "Augment",
    "Candidates",
    "DeviceThreshold",
    "TrainConfig",
    "TrainResult",
    "VerifierTrainConfig",
    "Windows",
    "batch",
    "calibrate_device_threshold",
    "candidate_label",
    "choose_device_threshold",
    "code_version",
    "concat_candidates",
    "concat_windows",
    "device_scores",
    "fit_verifier",
    "heat_targets",
    "load_windows",
    "mine_candidates",
    "repeat_factors",
    "save_verifier",
    "to_patches",
    "train_detector",
    "train_segmenter",
    "train_verifier",
    "write_device_threshold",
]
