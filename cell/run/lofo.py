"""`cell eval --lofo`: leave one family out — train a detector without a device family, test it on that family.

A family is a device kind of the twin (:data:`cell.sim.xray.devices.ALL_KINDS`: the default kinds, the
further families and the loose cell). For each family asked, in its own directory under ``out``:

1. ``train``: a training belt of every other kind (``train_devices`` devices, the harder twin's variants:
   layout variants, emptied battery devices, devices upside down, and loose cells unless the family is the
   loose cell), seen by a scanner drawn for training for transfer (decision 0025);
2. ``det``: a detector trained on it from scratch (``epochs``; the device threshold chosen on its val split,
   as ``cell train detector`` does);
3. ``test``: a belt of that family alone (``test_devices``; its layout variants, half upside down), its
   own drawn scanner;
4. the device decision on it — the held-out detector, no verifier (the shipped verifier saw every default
   family), the shipped segmenter (which saw the default families: the one part of the pipeline that is not
   held out, said in the table's note) —: device TPR for a battery family, device FPR for a battery-free one.

Each family's training and test belts are removed when its row is written (their seeds are in the row;
``keep_sets`` keeps them): a training belt of 400 devices takes 4–5 GB. Rows go to ``out/lofo.json`` as each
family ends, and a family already there is not run again, so a long table can be built over several
sessions (or on a GPU machine: ``cell train`` uses one where it is). Within a family, a stage that finished
before a stop is not run again either: a belt whose manifest says it was rendered from the family's seed, a
detector of as many epochs whose manifest holds its chosen threshold (the row's ``resumed`` lists them; its
``seconds`` are this run's). Seeds:
family k of :data:`ALL_KINDS` trains on ``seed + 10·k`` and is tested on ``seed + 10·k + 1``.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cell.config.schema import CellConfig


@dataclass(frozen=True)
class LofoOptions:
    """What `cell eval --lofo` was asked."""

    families: tuple[str, ...]
    out: str = "runs/lofo"
    train_devices: int = 400
    test_devices: int = 60
    epochs: int = 40
    seed: int = 5000
    threads: int | None = None
    keep_sets: bool = False  # keep each family's rendered sets (4–5 GB a training belt of 400 devices)


def families_of(text: str) -> tuple[str, ...]:
    """``all`` or a comma-separated list of kinds, checked; ValueError names an unknown one."""
    from cell.sim.xray.devices import ALL_KINDS

    if text.strip() == "all":
        return tuple(ALL_KINDS)
    names = tuple(k.strip() for k in text.split(",") if k.strip())
    unknown = [k for k in names if k not in ALL_KINDS]
    if unknown or not names:
        raise ValueError(f"unknown families {unknown or [text]}; families: {', '.join(ALL_KINDS)}")
    return names


def lofo_command(cfg: CellConfig, opts: LofoOptions, log: Any = sys.stderr) -> int:
    """Run the families of ``opts`` not yet in ``out/lofo.json`` (module docstring), print the table of all;
    2 when a seed is reserved for the blind evaluation (said on ``log``)."""
    from cell.vision_worker.blind import ReservedSeedError

    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    record = out / "lofo.json"
    rows: dict[str, dict[str, Any]] = json.loads(record.read_text()) if record.exists() else {}
    for family in opts.families:
        if family in rows:
            print(f"lofo: {family}: in {record} already", file=log)
            continue
        try:
            rows[family] = run_family(cfg, family, opts, log)
        except ReservedSeedError as exc:
            print(f"cell eval --lofo: {exc}", file=log)
            return 2
        record.write_text(json.dumps(rows, indent=1))
    print(format_table(rows))
    return 0


def run_family(cfg: CellConfig, family: str, opts: LofoOptions, log: Any = sys.stderr) -> dict[str, Any]:
    """Train without ``family`` and test on it (module docstring); the row of the table."""
    from cell.run.dataset import make_dataset, random_scanner
    from cell.sim.xray.devices import ALL_KINDS, LOOSE_CELL, Variety, holds_battery
    from cell.vision_worker.evaluate import evaluate_models
    from cell.vision_worker.models.checkpoint import load_detector
    from cell.vision_worker.models.regions import open_belt_skip
    from cell.vision_worker.models.shipped import device_score_threshold, load_shipped
    from cell.vision_worker.training.train import TrainConfig, train_detector

    k = ALL_KINDS.index(family)
    train_seed, test_seed = opts.seed + 10 * k, opts.seed + 10 * k + 1
    here = Path(opts.out) / family
    others = [x for x in ALL_KINDS if x != family]
    variety = Variety(layout_variants=True, empty_share=0.25, upside_down_share=0.5,
                      loose_cell_share=0.0 if family == LOOSE_CELL else 0.1)
    t0 = time.perf_counter()
    resumed = []
    if _rendered(here / "train", train_seed, opts.train_devices):
        resumed.append("train")
    else:
        print(f"lofo: {family}: training belt of {opts.train_devices} devices without it (seed {train_seed})",
              file=log)
        make_dataset(random_scanner(cfg, np.random.default_rng([train_seed, 7])), opts.train_devices, train_seed,
                     here / "train", kinds=[x for x in others if x != LOOSE_CELL], variety=variety, progress=None,
                     raw=False)
    t_data = time.perf_counter() - t0
    if _trained(here / "det", opts.epochs):
        resumed.append("det")
    else:
        train_detector(here / "train", here / "det", TrainConfig(epochs=opts.epochs,
                                                                 patience=max(5, opts.epochs // 4), lr=4e-3,
                                                                 threads=opts.threads), progress=None)
    t_train = time.perf_counter() - t0 - t_data
    if _rendered(here / "test", test_seed, opts.test_devices):
        resumed.append("test")
    else:
        make_dataset(random_scanner(cfg, np.random.default_rng([test_seed, 7])), opts.test_devices, test_seed,
                     here / "test", kinds=[family], variety=Variety(layout_variants=True, upside_down_share=0.5),
                     progress=None, raw=False)
    _, segmenter = load_shipped()
    det_path = here / "det" / "best.pt"
    m = evaluate_models(load_detector(det_path), segmenter, here / "test",
                        device_threshold=device_score_threshold(det_path), skip=open_belt_skip(cfg.vision))
    d = m.device
    battery = holds_battery(family)
    row = {"family": family, "holds_battery": battery, "train_seed": train_seed, "test_seed": test_seed,
           "train_devices": opts.train_devices, "test_devices": opts.test_devices, "epochs": opts.epochs,
           "device_tpr": d.tpr if battery else None, "device_fpr": None if battery else d.fpr,
           "counts": {"tp": d.tp, "fn": d.fn, "fp": d.fp, "tn": d.tn},
           "modified_recall": m.modified_recall["all"] if battery else None,
           "seconds": {"datasets_and_eval": round(time.perf_counter() - t0 - t_train, 1),
                       "training": round(t_train, 1)}, "resumed": resumed}
    print(f"lofo: {family}: " + (f"TPR {d.tpr}" if battery else f"FPR {d.fpr}"), file=log)
    if not opts.keep_sets:
        for rendered in ("train", "test"):
            shutil.rmtree(here / rendered, ignore_errors=True)
    return row


def _rendered(belt: Path, seed: int, devices: int) -> bool:
    """Whether ``belt`` holds a finished rendering of ``devices`` devices from ``seed`` (the dataset's
    manifest is written when its windows, labels and masks are)."""
    try:
        m = json.loads((belt / "manifest.json").read_text())
    except (OSError, ValueError):
        return False
    return bool(m.get("seed") == seed and m.get("devices") == devices)


def _trained(run: Path, epochs: int) -> bool:
    """Whether ``run`` holds a finished detector training of ``epochs`` epochs at most (its manifest holds
    the threshold chosen after the last epoch)."""
    try:
        m = json.loads((run / "manifest.json").read_text())
    except (OSError, ValueError):
        return False
    return "device_threshold" in m and m.get("config", {}).get("epochs") == epochs and (run / "best.pt").exists()


def format_table(rows: dict[str, dict[str, Any]]) -> str:
    """One line per family: held out, the figure its kind is judged by, and the counts behind it."""
    lines = [f"{'family (held out)':22s} {'battery':>7s} | {'device TPR':>10s} | {'device FPR':>10s} | counts",
             "-" * 74]

    def fmt(v: Any) -> str:
        return "-" if v is None else f"{float(v):.3f}"

    for name, r in rows.items():
        c = r["counts"]
        counts = (f"{c['tp']}/{c['tp'] + c['fn']} found" if r["holds_battery"]
                  else f"{c['fp']}/{c['fp'] + c['tn']} flagged")
        lines.append(f"{name:22s} {'yes' if r['holds_battery'] else 'no':>7s} | {fmt(r['device_tpr']):>10s} | "
                     f"{fmt(r['device_fpr']):>10s} | {counts}")
    lines.append("(the shipped segmenter saw the default families: the held-out part is the detector)")
    return "\n".join(lines)

