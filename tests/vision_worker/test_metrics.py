"""Detector and segmenter metrics on hand-made cases whose answers are known."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cell.io.links.jobs import BATTERY_CLASSES
from cell.vision_worker.metrics import (
    Boxes,
    VisionMetrics,
    detection_metrics,
    device_rates,
    evaluate,
    mask_iou,
    merge_clusters,
    modified_recall,
    modified_recall_counts,
)

CYL, POUCH, BUTTON, OTHER = range(4)


def gt(*boxes: tuple[float, float, float, float, int]) -> Boxes:
    return Boxes([b[:4] for b in boxes], [b[4] for b in boxes])


def pred(*boxes: tuple[float, float, float, float, int, float]) -> Boxes:
    return Boxes([b[:4] for b in boxes], [b[4] for b in boxes], [b[5] for b in boxes])


# Two images holding one battery of each class, far apart.
GT_ALL = [gt((10, 10, 50, 30, CYL), (100, 100, 160, 140, POUCH)),
          gt((10, 10, 22, 22, BUTTON), (200, 50, 260, 90, OTHER))]


def perfect(gts: list[Boxes]) -> list[Boxes]:
    return [Boxes(g.xyxy, g.classes, np.full(len(g), 0.9)) for g in gts]


def test_perfect_predictions_score_one_in_every_figure_and_class() -> None:
    m = evaluate(GT_ALL, perfect(GT_ALL), [True, False], [True, False],
                 [np.eye(4, dtype=bool)], [np.eye(4, dtype=bool)])
    for name, scores in m.to_json().items():
        if isinstance(scores, dict) and name != "device":
            assert scores == {"all": 1.0, **dict.fromkeys(BATTERY_CLASSES, 1.0)}, name
    assert m.device.tpr == 1.0 and m.device.fpr == 0.0 and m.mask_iou == 1.0


def test_one_missed_box_of_four_gives_recall_three_quarters_and_keeps_precision_one() -> None:
    gts = [gt((0, 0, 10, 10, CYL), (20, 0, 30, 10, CYL), (40, 0, 50, 10, CYL), (60, 0, 70, 10, CYL))]
    preds = [pred((0, 0, 10, 10, CYL, 0.9), (20, 0, 30, 10, CYL, 0.8), (40, 0, 50, 10, CYL, 0.7))]
    d = detection_metrics(gts, preds)
    assert d.recall["cylindrical"] == pytest.approx(0.75)
    assert d.precision["cylindrical"] == 1.0
    # COCO's 101-point interpolation: precision 1 up to recall 0.75 (76 of 101 points), 0 beyond.
    assert d.map50["cylindrical"] == pytest.approx(76 / 101)
    assert d.recall["pouch"] is None and d.map50["pouch"] is None  # absent class: undefined, no crash
    assert d.recall["all"] == pytest.approx(0.75)  # the mean over the defined classes only


def test_a_false_positive_gives_known_precision_and_keeps_recall_one() -> None:
    gts = [gt((0, 0, 10, 10, CYL), (20, 0, 30, 10, CYL))]
    preds = [pred((0, 0, 10, 10, CYL, 0.9), (20, 0, 30, 10, CYL, 0.8), (100, 100, 110, 110, CYL, 0.7))]
    d = detection_metrics(gts, preds)
    assert d.precision["cylindrical"] == pytest.approx(2 / 3)
    assert d.recall["cylindrical"] == 1.0
    assert d.map50["cylindrical"] == 1.0  # the false positive ranks below both hits


def test_predictions_below_the_score_threshold_count_for_map_but_not_for_precision_and_recall() -> None:
    gts = [gt((0, 0, 10, 10, CYL), (20, 0, 30, 10, CYL))]
    preds = [pred((0, 0, 10, 10, CYL, 0.9), (20, 0, 30, 10, CYL, 0.1))]
    d = detection_metrics(gts, preds, score_threshold=0.25)
    assert d.recall["cylindrical"] == 0.5 and d.precision["cylindrical"] == 1.0
    assert d.map50["cylindrical"] == 1.0


def test_a_box_at_iou_0_6_is_a_hit_at_0_5_and_a_miss_from_0_65_so_map50_95_is_0_3() -> None:
    gts = [gt((0, 0, 10, 10, POUCH))]
    preds = [pred((0, 0, 6, 10, POUCH, 0.9))]  # IoU 60 / 100
    d = detection_metrics(gts, preds)
    assert d.map50["pouch"] == 1.0
    # AP is 1 at IoU thresholds 0.50, 0.55, 0.60 and 0 at 0.65 ... 0.95 (0.75 included): mean 3 / 10.
    assert d.map50_95["pouch"] == pytest.approx(0.3)
    assert d.recall["pouch"] == 1.0 and d.precision["pouch"] == 1.0


def test_a_prediction_of_the_wrong_class_is_a_miss_and_a_false_positive() -> None:
    gts = [gt((0, 0, 10, 10, CYL))]
    preds = [pred((0, 0, 10, 10, BUTTON, 0.9))]
    d = detection_metrics(gts, preds)
    assert d.recall["cylindrical"] == 0.0 and d.precision["cylindrical"] == 0.0 and d.map50["cylindrical"] == 0.0
    # Button has no ground truth: its precision is 0 (all false), its recall and AP are undefined.
    assert d.precision["button"] == 0.0 and d.recall["button"] is None and d.map50["button"] is None
    assert modified_recall(gts, preds)["cylindrical"] == 0.0


def test_three_touching_cylindrical_cells_with_one_prediction_give_modified_recall_one_and_recall_a_third() -> None:
    gts = [gt((0, 0, 10, 30, CYL), (10, 0, 20, 30, CYL), (20, 0, 30, 30, CYL))]
    preds = [pred((10, 0, 20, 30, CYL, 0.9))]
    assert merge_clusters(gts[0].xyxy).tolist() == [[0, 0, 30, 30]]
    counts = modified_recall_counts(gts, preds)
    assert counts.found[CYL] == 1 and counts.clusters[CYL] == 1
    assert modified_recall(gts, preds)["cylindrical"] == 1.0
    assert detection_metrics(gts, preds).recall["cylindrical"] == pytest.approx(1 / 3)


def test_two_far_apart_cells_with_one_prediction_give_modified_recall_one_half() -> None:
    gts = [gt((0, 0, 10, 30, CYL), (200, 0, 210, 30, CYL))]
    preds = [pred((0, 0, 10, 30, CYL, 0.9))]
    assert modified_recall(gts, preds)["cylindrical"] == 0.5


def test_cells_merge_transitively_within_the_gap_and_stay_apart_beyond_it() -> None:
    chain = [(0, 0, 10, 10), (13, 0, 23, 10), (26, 0, 36, 10), (100, 0, 110, 10)]  # gaps 3, 3, 64
    assert merge_clusters(chain, merge_gap_px=3.0).tolist() == [[0, 0, 36, 10], [100, 0, 110, 10]]
    assert len(merge_clusters(chain, merge_gap_px=2.9)) == 4
    # A diagonal neighbour: gaps of 2 in x and in y both lie within 3.
    assert len(merge_clusters([(0, 0, 10, 10), (12, 12, 20, 20)], merge_gap_px=3.0)) == 1
    # Merging is per class: a pouch between two cylindrical cells does not join them.
    gts = [gt((0, 0, 10, 10, CYL), (20, 0, 30, 10, POUCH), (40, 0, 50, 10, CYL))]
    preds = [pred((0, 0, 10, 10, CYL, 0.9))]
    assert modified_recall(gts, preds, merge_gap_px=15.0)["cylindrical"] == 0.5


def test_modified_recall_needs_the_prediction_centre_inside_the_cluster_and_a_score_above_threshold() -> None:
    gts = [gt((0, 0, 20, 20, CYL))]
    overlapping_but_centre_outside = [pred((15, 15, 35, 35, CYL, 0.9))]
    assert modified_recall(gts, overlapping_but_centre_outside)["cylindrical"] == 0.0
    low_score = [pred((0, 0, 20, 20, CYL, 0.1))]
    assert modified_recall(gts, low_score, score_threshold=0.25)["cylindrical"] == 0.0
    on_the_edge = [pred((10, 10, 30, 30, CYL, 0.9))]  # centre (20, 20): the cluster's corner
    assert modified_recall(gts, on_the_edge)["cylindrical"] == 1.0


def test_modified_recall_sums_over_images_per_class_and_averages_the_classes() -> None:
    gts = [gt((0, 0, 10, 10, CYL), (100, 0, 110, 10, CYL)), gt((0, 0, 10, 10, CYL), (50, 50, 60, 60, BUTTON))]
    preds = [pred((0, 0, 10, 10, CYL, 0.9)), pred((50, 50, 60, 60, BUTTON, 0.9))]
    mr = modified_recall(gts, preds)
    assert mr["cylindrical"] == pytest.approx(1 / 3) and mr["button"] == 1.0
    assert mr["pouch"] is None and mr["other"] is None
    assert mr["all"] == pytest.approx((1 / 3 + 1.0) / 2)


def test_empty_images_change_nothing_and_an_empty_set_is_undefined_not_a_crash() -> None:
    padded_gt = [Boxes.empty(), *GT_ALL, Boxes.empty()]
    padded_pred = [Boxes.empty(prediction=True), *perfect(GT_ALL), Boxes.empty(prediction=True)]
    assert evaluate(padded_gt, padded_pred).to_json() == evaluate(GT_ALL, perfect(GT_ALL)).to_json()

    nothing = evaluate([Boxes.empty()] * 3, [Boxes.empty(prediction=True)] * 3)
    assert all(v is None for v in nothing.to_json()["map50"].values())
    assert nothing.precision.all is None and nothing.modified_recall.all is None
    assert evaluate([], []).recall.all is None

    # Ground truth, but the detector saw nothing: recall and AP 0, precision 0 by convention.
    blind = detection_metrics([gt((0, 0, 10, 10, OTHER))], [Boxes.empty(prediction=True)])
    assert blind.recall["other"] == 0.0 and blind.precision["other"] == 0.0 and blind.map50["other"] == 0.0


def test_device_tpr_and_fpr_on_a_small_table() -> None:
    truth = [True, True, True, True, False, False, False, False, False]
    flagged = [True, True, True, False, True, False, False, False, False]
    r = device_rates(truth, flagged)
    assert (r.tp, r.fn, r.fp, r.tn) == (3, 1, 1, 4)
    assert r.tpr == pytest.approx(0.75) and r.fpr == pytest.approx(0.2)
    assert device_rates([False, False], [False, True]).tpr is None  # no battery device: undefined
    assert device_rates([True], [True]).fpr is None
    with pytest.raises(ValueError):
        device_rates([True], [True, False])


def test_mask_iou_pools_intersection_and_union_over_all_masks() -> None:
    g1 = np.zeros((4, 4), dtype=np.uint16)
    g1[:2, :] = 7  # device id 7: 8 pixels
    p1 = np.zeros((4, 4), dtype=bool)
    p1[:, :2] = True  # 8 pixels, 4 shared; union 12
    g2 = np.ones((2, 2), dtype=bool)
    p2 = np.ones((2, 2), dtype=bool)  # 4 shared, union 4
    assert mask_iou([g1], [p1]) == pytest.approx(4 / 12)
    assert mask_iou([g1, g2], [p1, p2]) == pytest.approx(8 / 16)  # pooled, not the mean of 1/3 and 1
    assert mask_iou([np.zeros((3, 3))], [np.zeros((3, 3))]) is None
    with pytest.raises(ValueError):
        mask_iou([np.zeros((2, 2))], [np.zeros((2, 3))])


def test_to_json_has_exactly_the_issues_keys_and_is_valid_json() -> None:
    m = evaluate([gt((0, 0, 10, 10, CYL))], [pred((0, 0, 10, 10, CYL, 0.9))], [True, False], [True, True])
    j = m.to_json()
    assert set(j) == {"modified_recall", "recall", "precision", "map50", "map50_95", "device", "mask_iou"}
    for key in ("modified_recall", "recall", "precision", "map50", "map50_95"):
        assert list(j[key]) == ["all", "cylindrical", "pouch", "button", "other"]
    assert j["device"] == {"tpr": 1.0, "fpr": 1.0} and j["mask_iou"] is None
    text = json.dumps(j, allow_nan=False)  # undefined figures are null, never NaN
    assert json.loads(text)["recall"]["pouch"] is None


def test_table_has_the_layout_of_the_papers_table_one_plus_device_lines() -> None:
    m = evaluate(GT_ALL, perfect(GT_ALL), [True, False], [True, False], [np.ones((2, 2))], [np.ones((2, 2))])
    lines = m.table().splitlines()
    header = [c.strip() for c in lines[0].split("|")]
    assert header == ["Class", "Modified Recall", "Recall", "Precision", "mAP", "mAP (0.5 IoU)"]
    rows = [[c.strip() for c in line.split("|")] for line in lines[2:7]]
    assert [r[0] for r in rows] == ["All", "Cylindrical", "Pouch", "Button", "Other"]
    assert all(r[1:] == ["1.000"] * 5 for r in rows)
    assert any(line.startswith("Device TPR") and "1.000 (1/1)" in line for line in lines)
    assert any(line.startswith("Device FPR") and "0.000 (0/1)" in line for line in lines)
    assert any(line.startswith("Device mask IoU") and "1.000" in line for line in lines)


def test_table_shows_undefined_figures_as_a_dash_and_the_columns_follow_the_paper() -> None:
    gts = [gt((0, 0, 10, 10, POUCH))]
    m = evaluate(gts, [pred((0, 0, 6, 10, POUCH, 0.9))])
    assert isinstance(m, VisionMetrics)
    pouch = next(line for line in m.table().splitlines() if line.startswith("Pouch"))
    # Modified Recall, Recall, Precision, mAP (= mAP50-95), mAP (0.5 IoU)
    assert [c.strip() for c in pouch.split("|")][1:] == ["1.000", "1.000", "1.000", "0.300", "1.000"]
    cyl = next(line for line in m.table().splitlines() if line.startswith("Cylindrical"))
    assert [c.strip() for c in cyl.split("|")][1:] == ["-"] * 5
    assert not any(math.isnan(v) for v in m.to_json()["map50"].values() if v is not None)


def test_malformed_boxes_and_unpaired_images_are_refused() -> None:
    with pytest.raises(ValueError):
        Boxes([[10, 0, 0, 10]], [CYL])  # x2 < x1
    with pytest.raises(ValueError):
        Boxes([[0, 0, 10, 10]], [4])  # no such class
    with pytest.raises(ValueError):
        Boxes([[0, 0, 10, 10]], [CYL], [0.5, 0.6])
    with pytest.raises(ValueError):
        detection_metrics([gt((0, 0, 10, 10, CYL))], [])
    with pytest.raises(ValueError):
        modified_recall([gt((0, 0, 10, 10, CYL))], [gt((0, 0, 10, 10, CYL))])  # predictions need scores
