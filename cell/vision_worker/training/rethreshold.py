"""The detector–verifier pair's device threshold chosen again, on development sets instead of the val splits.

``cell train verifier`` chooses the pair's threshold on the val devices of its training sets
(:func:`~cell.vision_worker.training.verifier.train_verifier`). Those splits are drawn like the training data:
rich in hard negatives (``--empty-share``) and in the kinds a round aimed at, so the cost rule's threshold
there answers another mix of devices than a plant's belt. The development sets — belts of the blind sets'
definitions that are retired from the blind protocol (decision 0019) — are drawn like the belts the pair is
judged on. This chooses the threshold by the same rule
(:func:`~cell.vision_worker.training.threshold.choose_device_threshold`: a miss costs ten false picks) on
the per-device verified scores ``cell eval --device-scores`` wrote for the pair on those sets, and writes it
into the verifier's manifest as its ``device_threshold`` (the worker's threshold), keeping the val split's
choice as ``val_device_threshold``. The sets so used chose a threshold: they are development sets, and the
figures on them say how well the pair fits them, not how it does blind.

``python -m cell.vision_worker.training.rethreshold --verifier RUN/verifier.pt --device-scores A.jsonl ...``
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cell.vision_worker.models.shipped import manifest_of
from cell.vision_worker.training.threshold import DEFAULT_MISS_COST, DeviceThreshold, choose_device_threshold


def read_device_scores(paths: Sequence[str | Path]) -> tuple[list[float], list[bool]]:
    """The ``top_score`` and ``contains_battery`` of every device row in the ``cell eval --device-scores``
    files ``paths``; ValueError naming the file and line of a row that lacks either or is not JSON."""
    scores: list[float] = []
    truth: list[bool] = []
    for p in paths:
        for n, line in enumerate(Path(p).read_text().splitlines(), start=1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
                score, battery = float(row["top_score"]), row["contains_battery"]
            except (ValueError, KeyError, TypeError) as exc:
                raise ValueError(f"{p}:{n}: not a device row of `cell eval --device-scores` ({exc})") from None
            if not isinstance(battery, bool):
                raise ValueError(f"{p}:{n}: contains_battery is {battery!r}, not true or false")
            scores.append(score)
            truth.append(battery)
    if not scores:
        raise ValueError("no device rows in " + ", ".join(str(p) for p in paths))
    return scores, truth


def rethreshold(verifier: str | Path, device_scores: Sequence[str | Path],
                miss_cost: float = DEFAULT_MISS_COST) -> DeviceThreshold:
    """Choose the pair's threshold on ``device_scores`` (files of the pair's own verified scores) and write
    it into the manifest beside ``verifier`` (``RUN/manifest.json`` or ``verifier.manifest.json``): the
    entry ``device_threshold`` (split "development", the files named) and ``device_score_threshold``; the
    entry before is kept as ``val_device_threshold`` (once: a second run keeps the first val entry)."""
    manifest_path = manifest_of(verifier)
    if manifest_path is None:
        raise FileNotFoundError(f"no manifest beside {verifier}")
    manifest: dict[str, Any] = json.loads(manifest_path.read_text())
    if manifest.get("kind") != "verifier":
        raise ValueError(f"{manifest_path} is not a verifier's manifest")
    scores, truth = read_device_scores(device_scores)
    chosen = choose_device_threshold(scores, truth, miss_cost=miss_cost)
    if "device_threshold" in manifest and "val_device_threshold" not in manifest:
        manifest["val_device_threshold"] = manifest["device_threshold"]
    manifest["device_threshold"] = {**chosen.to_json(), "split": "development", "devices": "every device",
                                    "score": "verified", "device_scores": [str(p) for p in device_scores]}
    manifest["device_score_threshold"] = chosen.threshold
    manifest_path.write_text(json.dumps(manifest, indent=1))
    return chosen


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cell.vision_worker.training.rethreshold",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--verifier", required=True, help="the pair's verifier checkpoint (its manifest is written)")
    parser.add_argument("--device-scores", required=True, nargs="+", metavar="JSONL",
                        help="`cell eval --device-scores` files of this pair on development sets")
    parser.add_argument("--miss-cost", type=float, default=DEFAULT_MISS_COST,
                        help="a missed battery device costs this many false picks (default: 10)")
    args = parser.parse_args(argv)
    try:
        t = rethreshold(args.verifier, args.device_scores, args.miss_cost)
    except (OSError, ValueError) as exc:
        print(f"rethreshold: {exc}", file=sys.stderr)
        return 2
    print(f"device threshold {t.threshold}: {t.missed} of {t.battery_devices} battery devices missed, "
          f"{t.flagged_free} of {t.battery_free_devices} battery-free flagged")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
