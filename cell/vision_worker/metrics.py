"""Metrics of the battery detector and the device segmenter, as in the paper's Table I.

Everything takes plain Python / numpy: per image one :class:`Boxes` of ground truth and one of predictions,
boxes ``xyxy`` in pixels (``x1 <= x2``, ``y1 <= y2``, continuous coordinates as in COCO: the box
``[0, 0, 10, 10]`` has area 100), class ids ``0..3`` in the order of :data:`BATTERY_CLASSES` (cylindrical, pouch,
button, other), and for predictions a score.

Definitions (every figure is a ``float`` in ``[0, 1]`` or ``None`` where it is undefined):

* **mAP50, mAP50-95** — COCO box AP computed by ``faster-coco-eval`` (never by hand): 101-point interpolated
  precision, IoU thresholds 0.50 (mAP50) and 0.50:0.05:0.95 (mAP50-95), area range "all", at most 100
  predictions per image and class, all predictions whatever their score.
* **Precision, Recall** — at one operating point: IoU ≥ 0.5 and score ≥ ``score_threshold``. Predictions
  below the threshold are dropped, the rest are matched to ground truth of their class by
  ``faster-coco-eval`` (COCO's greedy matching in descending score, one prediction per ground-truth box).
  Recall = TP / ground-truth boxes; Precision = TP / kept predictions. (Ultralytics' ``val`` instead reports
  P and R at the score that maximises the mean F1; ours is the score the plant runs at.)
* **Modified Recall** (the paper, §III): per image and class, ground-truth boxes that overlap, touch or lie
  within ``merge_gap_px`` of each other along both axes (the gap between two boxes is the larger of their
  horizontal and vertical gaps, 0 when they overlap) are merged transitively (union-find) into a cluster
  whose box is the union bounding box. A cluster is a true positive when the centre of at least one
  prediction of its class with score ≥ ``score_threshold`` lies inside the cluster box (edges included),
  else a false negative. Modified Recall = TP / (TP + FN), summed over all images.
* **"all"** — the unweighted mean over the classes whose figure is defined (not ``None``), as the paper's
  Table I computes its "All" row (its All row is the mean of its four class rows in every column) and as
  COCO's mAP averages categories. A class's figures are pooled over all images before the mean.
* **Undefined figures** — a class without ground truth in the set has ``None`` recall, Modified Recall,
  mAP50 and mAP50-95 (COCO's convention: it is left out of the mean). Its precision is 0.0 if it has kept
  predictions (all are false positives) and ``None`` if it has none; a class with ground truth but no kept
  prediction has precision 0.0 (nothing it found was right: Ultralytics' convention). Images without
  ground truth and without predictions are allowed and change nothing but the denominators they touch.
* **Device level** — "contains a battery" per device: TPR = TP / (TP + FN) over battery devices,
  FPR = FP / (FP + TN) over battery-free devices; ``None`` where the denominator is 0.
* **Mask IoU** — binary device masks (any non-zero pixel is device), pooled over all masks:
  Σ |gt ∧ pred| / Σ |gt ∨ pred|; ``None`` when the union is empty.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from faster_coco_eval import COCO, COCOeval_faster  # type: ignore[import-untyped]
from numpy.typing import ArrayLike, NDArray

from cell.io.links.jobs import BATTERY_CLASSES
from cell.vision_worker.models.decision import DEFAULT_SCORE_THRESHOLD

F64 = NDArray[np.float64]


DEFAULT_MERGE_GAP_PX = 5.0
"""Gap (pixels) up to which ground-truth batteries are neighbours: 2 mm at the binned 0.4 mm/px."""

TABLE_COLUMNS = ("Class", "Modified Recall", "Recall", "Precision", "mAP", "mAP (0.5 IoU)")
"""Header of :meth:`VisionMetrics.table`, the columns of the paper's Table I."""


def _silent(*_args: object, **_kwargs: object) -> None:
    """faster-coco-eval's progress printer, switched off."""


@dataclass(frozen=True, eq=False, init=False)
class Boxes:
    """The boxes of one image: ``xyxy`` (n, 4) float64, ``classes`` (n,) int64 in ``0..3``, ``scores``
    (n,) float64 for predictions or ``None`` for ground truth. Inputs are copied and checked; a malformed
    box, class or score raises :class:`ValueError`."""

    xyxy: F64
    classes: NDArray[np.int64]
    scores: F64 | None = None

    def __init__(self, xyxy: ArrayLike, classes: ArrayLike, scores: ArrayLike | None = None) -> None:
        b = np.array(xyxy, dtype=np.float64).reshape(-1, 4)
        c = np.array(classes, dtype=np.int64).reshape(-1)
        if c.shape[0] != b.shape[0]:
            raise ValueError(f"{b.shape[0]} boxes but {c.shape[0]} classes")
        if not np.all(np.isfinite(b)) or np.any(b[:, 2] < b[:, 0]) or np.any(b[:, 3] < b[:, 1]):
            raise ValueError("boxes must be finite xyxy with x1 <= x2 and y1 <= y2")
        if np.any((c < 0) | (c >= len(BATTERY_CLASSES))):
            raise ValueError(f"class ids must lie in 0..{len(BATTERY_CLASSES) - 1}")
        s: F64 | None = None
        if scores is not None:
            s = np.array(scores, dtype=np.float64).reshape(-1)
            if s.shape[0] != b.shape[0] or not np.all(np.isfinite(s)):
                raise ValueError(f"{b.shape[0]} boxes need as many finite scores")
        object.__setattr__(self, "xyxy", b)
        object.__setattr__(self, "classes", c)
        object.__setattr__(self, "scores", s)

    def __len__(self) -> int:
        return int(self.xyxy.shape[0])

    @staticmethod
    def empty(prediction: bool = False) -> Boxes:
        """An image with nothing in it (with an empty score array when ``prediction``)."""
        return Boxes(np.zeros((0, 4)), np.zeros(0, dtype=np.int64), np.zeros(0) if prediction else None)


@dataclass(frozen=True)
class ClassScores:
    """One figure over all classes (``all``) and per class (``per_class``, in the order of BATTERY_CLASSES)."""

    all: float | None
    per_class: tuple[float | None, ...]

    @staticmethod
    def from_per_class(per_class: Sequence[float | None]) -> ClassScores:
        """``all`` as the mean of the defined class figures (``None`` when none is defined)."""
        defined = [v for v in per_class if v is not None]
        return ClassScores(float(np.mean(defined)) if defined else None, tuple(per_class))

    def __getitem__(self, name: str) -> float | None:
        """The figure of ``"all"`` or of a class by name."""
        return self.all if name == "all" else self.per_class[BATTERY_CLASSES.index(name)]

    def to_json(self) -> dict[str, float | None]:
        """``{"all": ..., "cylindrical": ..., "pouch": ..., "button": ..., "other": ...}``."""
        return {"all": self.all, **dict(zip(BATTERY_CLASSES, self.per_class, strict=True))}


@dataclass(frozen=True)
class DetectionMetrics:
    """The COCO-based figures of a detector on a set of images (see the module's definitions)."""

    precision: ClassScores
    recall: ClassScores
    map50: ClassScores
    map50_95: ClassScores
    score_threshold: float


@dataclass(frozen=True)
class DeviceRates:
    """Device-level "contains a battery": counts and the rates they give (``None`` without denominator)."""

    tp: int
    fn: int
    fp: int
    tn: int

    @property
    def tpr(self) -> float | None:
        """TP / (TP + FN): the share of battery devices that are flagged."""
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else None

    @property
    def fpr(self) -> float | None:
        """FP / (FP + TN): the share of battery-free devices that are flagged."""
        return self.fp / (self.fp + self.tn) if self.fp + self.tn else None


@dataclass(frozen=True)
class VisionMetrics:
    """Everything ``cell eval`` reports."""

    modified_recall: ClassScores
    recall: ClassScores
    precision: ClassScores
    map50: ClassScores
    map50_95: ClassScores
    device: DeviceRates = field(default_factory=lambda: DeviceRates(0, 0, 0, 0))
    mask_iou: float | None = None

    def to_json(self) -> dict[str, Any]:
        """A dict for ``json.dumps`` with exactly the keys ``modified_recall``, ``recall``, ``precision``,
        ``map50``, ``map50_95`` (each ``all`` plus one key per class), ``device`` (``tpr``, ``fpr``) and
        ``mask_iou``; undefined figures are ``None`` (JSON ``null``)."""
        return {
            "modified_recall": self.modified_recall.to_json(),
            "recall": self.recall.to_json(),
            "precision": self.precision.to_json(),
            "map50": self.map50.to_json(),
            "map50_95": self.map50_95.to_json(),
            "device": {"tpr": self.device.tpr, "fpr": self.device.fpr},
            "mask_iou": self.mask_iou,
        }

    def table(self) -> str:
        """The layout of the paper's Table I (rows All and one per class; three decimals, ``-`` where
        undefined), then the device-level lines."""
        widths = ([max(len(TABLE_COLUMNS[0]), *(len(c) for c in BATTERY_CLASSES))]
                  + [max(5, len(c)) for c in TABLE_COLUMNS[1:]])
        columns = (self.modified_recall, self.recall, self.precision, self.map50_95, self.map50)

        def row(cells: Sequence[str]) -> str:
            first = cells[0].ljust(widths[0])
            return " | ".join([first, *(c.rjust(w) for c, w in zip(cells[1:], widths[1:], strict=True))])

        lines = [row(TABLE_COLUMNS), "-+-".join("-" * w for w in widths)]
        for name in ("all", *BATTERY_CLASSES):
            lines.append(row([name.capitalize(), *(_fmt(col[name]) for col in columns)]))
        d = self.device
        lines.append("")
        lines.append(f"Device TPR (battery devices flagged):      {_fmt(d.tpr)} ({d.tp}/{d.tp + d.fn})")
        lines.append(f"Device FPR (battery-free devices flagged): {_fmt(d.fpr)} ({d.fp}/{d.fp + d.tn})")
        lines.append(f"Device mask IoU:                           {_fmt(self.mask_iou)}")
        return "\n".join(lines)


def _fmt(value: float | None) -> str:
    return "-" if value is None or math.isnan(value) else f"{value:.3f}"


def _check_pairs(ground_truth: Sequence[Boxes], predictions: Sequence[Boxes]) -> None:
    if len(ground_truth) != len(predictions):
        raise ValueError(f"{len(ground_truth)} ground-truth images but {len(predictions)} prediction images")
    if any(p.scores is None for p in predictions):
        raise ValueError("predictions need scores")


def _coco_ground_truth(ground_truth: Sequence[Boxes]) -> Any:
    """A COCO object of the ground truth: image ids 1..N in order, category ids = class ids."""
    annotations: list[dict[str, Any]] = []
    for image_id, gt in enumerate(ground_truth, start=1):
        for (x1, y1, x2, y2), cls in zip(gt.xyxy.tolist(), gt.classes.tolist(), strict=True):
            annotations.append({"id": len(annotations) + 1, "image_id": image_id, "category_id": cls,
                                "bbox": [x1, y1, x2 - x1, y2 - y1], "area": (x2 - x1) * (y2 - y1), "iscrowd": 0})
    return COCO({"images": [{"id": i} for i in range(1, len(ground_truth) + 1)], "annotations": annotations,
                 "categories": [{"id": k, "name": c} for k, c in enumerate(BATTERY_CLASSES)]}, print_function=_silent)


def _coco_eval(coco_gt: Any, predictions: Sequence[Boxes], min_score: float | None,
               iou_thresholds: F64 | None, max_dets: int | None) -> Any:
    """Run faster-coco-eval on the predictions (those with score ≥ ``min_score`` when given); returns the
    evaluator with ``eval`` filled (``precision`` [T, R, K, A, M], ``recall`` [T, K, A, M])."""
    results: list[dict[str, Any]] = []
    for image_id, pred in enumerate(predictions, start=1):
        assert pred.scores is not None
        for (x1, y1, x2, y2), cls, score in zip(pred.xyxy.tolist(), pred.classes.tolist(), pred.scores.tolist(),
                                                strict=True):
            if min_score is None or score >= min_score:
                results.append({"image_id": image_id, "category_id": cls, "bbox": [x1, y1, x2 - x1, y2 - y1],
                                "score": score})
    coco_dt = coco_gt.loadRes(results)
    ev = COCOeval_faster(coco_gt, coco_dt, iouType="bbox", print_function=_silent)
    if iou_thresholds is not None:
        ev.params.iouThrs = iou_thresholds
    if max_dets is not None:
        ev.params.maxDets = [max_dets]
    ev.evaluate()
    ev.accumulate()
    return ev


def detection_metrics(ground_truth: Sequence[Boxes], predictions: Sequence[Boxes],
                      score_threshold: float = DEFAULT_SCORE_THRESHOLD) -> DetectionMetrics:
    """Precision and recall at IoU 0.5 and ``score_threshold``, mAP50 and mAP50-95 over all scores, per
    class and over all classes, by faster-coco-eval (definitions in the module's docstring). Image ``i`` of
    ``predictions`` belongs to image ``i`` of ``ground_truth``; raises :class:`ValueError` otherwise."""
    _check_pairs(ground_truth, predictions)
    n_classes = len(BATTERY_CLASSES)
    n_gt = np.zeros(n_classes, dtype=np.int64)
    n_kept = np.zeros(n_classes, dtype=np.int64)
    most_per_image = 1
    for gt, pred in zip(ground_truth, predictions, strict=True):
        assert pred.scores is not None
        n_gt += np.bincount(gt.classes, minlength=n_classes)
        kept = np.bincount(pred.classes[pred.scores >= score_threshold], minlength=n_classes)
        n_kept += kept
        most_per_image = max(most_per_image, int(kept.max()))
    if not ground_truth:
        none = ClassScores.from_per_class([None] * n_classes)
        return DetectionMetrics(none, none, none, none, score_threshold)

    coco_gt = _coco_ground_truth(ground_truth)
    # mAP: COCO's standard evaluation of all predictions; area range 0 is "all", maxDets index -1 is 100.
    ap = _coco_eval(coco_gt, predictions, None, None, None).eval["precision"][:, :, :, 0, -1]
    # The operating point: one IoU threshold (0.5), kept predictions only, none cut by maxDets. COCO's
    # recall is then exactly TP / ground truth, so TP = recall · ground truth.
    op = _coco_eval(coco_gt, predictions, score_threshold, np.array([0.5]), most_per_image)
    recall_at_op = op.eval["recall"][0, :, 0, 0]

    precision: list[float | None] = []
    recall: list[float | None] = []
    map50: list[float | None] = []
    map50_95: list[float | None] = []
    for k in range(n_classes):
        if n_gt[k] == 0:
            recall.append(None)
            map50.append(None)
            map50_95.append(None)
            precision.append(0.0 if n_kept[k] else None)
            continue
        tp = round(float(recall_at_op[k]) * int(n_gt[k]))
        recall.append(tp / int(n_gt[k]))
        precision.append(tp / int(n_kept[k]) if n_kept[k] else 0.0)
        map50.append(float(np.mean(ap[0, :, k])))
        map50_95.append(float(np.mean(ap[:, :, k])))
    return DetectionMetrics(ClassScores.from_per_class(precision), ClassScores.from_per_class(recall),
                            ClassScores.from_per_class(map50), ClassScores.from_per_class(map50_95),
                            score_threshold)


def merge_clusters(xyxy: ArrayLike, merge_gap_px: float = DEFAULT_MERGE_GAP_PX) -> F64:
    """Cluster boxes (k, 4) xyxy of the boxes (n, 4): boxes whose horizontal and vertical gaps are both
    ≤ ``merge_gap_px`` (overlapping or touching boxes have gap 0) are neighbours; clusters are the connected
    components of that relation (union-find) and each cluster box is the union bounding box of its members.
    Clusters come in the order of their first member."""
    b = np.asarray(xyxy, dtype=np.float64).reshape(-1, 4)
    n = b.shape[0]
    if n == 0:
        return np.zeros((0, 4))
    gap_x = np.maximum(b[:, None, 0], b[None, :, 0]) - np.minimum(b[:, None, 2], b[None, :, 2])
    gap_y = np.maximum(b[:, None, 1], b[None, :, 1]) - np.minimum(b[:, None, 3], b[None, :, 3])
    near = (gap_x <= merge_gap_px) & (gap_y <= merge_gap_px)

    parent = list(range(n))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, j in zip(*np.nonzero(np.triu(near, 1)), strict=True):
        ri, rj = find(int(i)), find(int(j))
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
    roots = [find(i) for i in range(n)]
    clusters = []
    for root in dict.fromkeys(roots):
        members = b[[r == root for r in roots]]
        clusters.append([members[:, 0].min(), members[:, 1].min(), members[:, 2].max(), members[:, 3].max()])
    return np.array(clusters, dtype=np.float64)


@dataclass(frozen=True)
class ClusterCounts:
    """Modified Recall's counts per class (order of BATTERY_CLASSES): clusters found (TP) and clusters in all."""

    found: tuple[int, ...]
    clusters: tuple[int, ...]

    def scores(self) -> ClassScores:
        """TP / (TP + FN) per class (``None`` without clusters) and their mean over the defined classes."""
        return ClassScores.from_per_class([f / c if c else None for f, c in zip(self.found, self.clusters,
                                                                               strict=True)])


def modified_recall_counts(ground_truth: Sequence[Boxes], predictions: Sequence[Boxes],
                           score_threshold: float = DEFAULT_SCORE_THRESHOLD,
                           merge_gap_px: float = DEFAULT_MERGE_GAP_PX) -> ClusterCounts:
    """The paper's Modified Recall counts: per image and class, ground truth merged by
    :func:`merge_clusters`; a cluster is found when the centre of a prediction of its class with score
    ≥ ``score_threshold`` lies inside its box (edges included)."""
    _check_pairs(ground_truth, predictions)
    found = [0] * len(BATTERY_CLASSES)
    clusters = [0] * len(BATTERY_CLASSES)
    for gt, pred in zip(ground_truth, predictions, strict=True):
        assert pred.scores is not None
        centres = (pred.xyxy[:, :2] + pred.xyxy[:, 2:]) / 2.0
        for k in np.unique(gt.classes).tolist():
            boxes = merge_clusters(gt.xyxy[gt.classes == k], merge_gap_px)
            c = centres[(pred.classes == k) & (pred.scores >= score_threshold)]
            inside = ((c[None, :, 0] >= boxes[:, None, 0]) & (c[None, :, 0] <= boxes[:, None, 2])
                      & (c[None, :, 1] >= boxes[:, None, 1]) & (c[None, :, 1] <= boxes[:, None, 3]))
            found[k] += int(np.count_nonzero(inside.any(axis=1)))
            clusters[k] += int(boxes.shape[0])
    return ClusterCounts(tuple(found), tuple(clusters))


def modified_recall(ground_truth: Sequence[Boxes], predictions: Sequence[Boxes],
                    score_threshold: float = DEFAULT_SCORE_THRESHOLD,
                    merge_gap_px: float = DEFAULT_MERGE_GAP_PX) -> ClassScores:
    """Modified Recall per class and over all classes (see :func:`modified_recall_counts`)."""
    return modified_recall_counts(ground_truth, predictions, score_threshold, merge_gap_px).scores()


def device_rates(contains_battery: Sequence[bool], predicted_battery: Sequence[bool]) -> DeviceRates:
    """Confusion counts of "contains a battery", one entry per device (truth, prediction)."""
    truth = np.asarray(contains_battery, dtype=bool).reshape(-1)
    pred = np.asarray(predicted_battery, dtype=bool).reshape(-1)
    if truth.shape != pred.shape:
        raise ValueError(f"{truth.size} device labels but {pred.size} predictions")
    return DeviceRates(tp=int(np.count_nonzero(truth & pred)), fn=int(np.count_nonzero(truth & ~pred)),
                       fp=int(np.count_nonzero(~truth & pred)), tn=int(np.count_nonzero(~truth & ~pred)))


def mask_iou(gt_masks: Sequence[ArrayLike], pred_masks: Sequence[ArrayLike]) -> float | None:
    """Pooled IoU of binary masks (non-zero = device): Σ intersection / Σ union over all pairs; ``None``
    when every union is empty. Pairs of different shapes raise :class:`ValueError`."""
    if len(gt_masks) != len(pred_masks):
        raise ValueError(f"{len(gt_masks)} ground-truth masks but {len(pred_masks)} predicted masks")
    inter = union = 0
    for g_in, p_in in zip(gt_masks, pred_masks, strict=True):
        g = np.asarray(g_in) != 0
        p = np.asarray(p_in) != 0
        if g.shape != p.shape:
            raise ValueError(f"mask shapes differ: {g.shape} vs {p.shape}")
        inter += int(np.count_nonzero(g & p))
        union += int(np.count_nonzero(g | p))
    return inter / union if union else None


def evaluate(ground_truth: Sequence[Boxes], predictions: Sequence[Boxes],
             contains_battery: Sequence[bool] = (), predicted_battery: Sequence[bool] = (),
             gt_masks: Sequence[ArrayLike] = (), pred_masks: Sequence[ArrayLike] = (),
             score_threshold: float = DEFAULT_SCORE_THRESHOLD,
             merge_gap_px: float = DEFAULT_MERGE_GAP_PX) -> VisionMetrics:
    """All of Table I plus the device-level figures: detection metrics and Modified Recall of the image
    boxes, TPR / FPR of the per-device decisions, pooled IoU of the device masks."""
    det = detection_metrics(ground_truth, predictions, score_threshold)
    return VisionMetrics(
        modified_recall=modified_recall(ground_truth, predictions, score_threshold, merge_gap_px),
        recall=det.recall, precision=det.precision, map50=det.map50, map50_95=det.map50_95,
        device=device_rates(contains_battery, predicted_battery),
        mask_iou=mask_iou(gt_masks, pred_masks),
    )
