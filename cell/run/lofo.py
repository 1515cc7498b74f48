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

**Folds** (``folds`` K ≥ 2): a detector per family costs 23 trainings. With folds the kinds are dealt into K
groups (:func:`fold_groups`: every K-th kind of :data:`ALL_KINDS`), and one detector is trained without all
the kinds of a group, then tested on each of them alone — on the same test belt (seed ``seed + 10·k + 1``)
as its own leave-one-out row. A family so held out was trained without it and without the others of its
group: a stricter test of it than leaving it out alone. Every fold that holds a family asked is run, and all
its families are tested; rows go to ``out/lofo-folds-K.json`` (each says its fold and the kinds held out with
it), a fold's belts and detector to ``out/fold-i-of-K/``; fold i trains on ``seed + 1000 + 100·K + 10·i``.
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
    folds: int = 0  # ≥ 2: one detector per group of kinds held out together (module docstring); 0: per kind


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


def fold_groups(folds: int) -> tuple[tuple[str, ...], ...]:
    """The kinds of :data:`ALL_KINDS` dealt into ``folds`` groups (group i: every ``folds``-th kind from the
    i-th), so that battery and battery-free kinds spread over them; ValueError for fewer than 2 folds or more
    than there are kinds."""
    from cell.sim.xray.devices import ALL_KINDS

    if not 2 <= folds <= len(ALL_KINDS):
        raise ValueError(f"--folds {folds}: between 2 and {len(ALL_KINDS)} (or 0: one family at a time)")
    return tuple(tuple(ALL_KINDS[i::folds]) for i in range(folds))


def lofo_command(cfg: CellConfig, opts: LofoOptions, log: Any = sys.stderr) -> int:
    """Run the families of ``opts`` not yet in the record (``out/lofo.json``, or ``out/lofo-folds-K.json``
    with folds: module docstring), print the table of all; 2 when a seed is reserved for the blind
    evaluation or the folds are none (said on ``log``)."""
    from cell.vision_worker.blind import ReservedSeedError

    out = Path(opts.out)
    try:
        groups = fold_groups(opts.folds) if opts.folds else tuple((f,) for f in opts.families)
    except ValueError as exc:
        print(f"cell eval --lofo: {exc}", file=log)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    record = out / (f"lofo-folds-{opts.folds}.json" if opts.folds else "lofo.json")
    rows: dict[str, dict[str, Any]] = json.loads(record.read_text()) if record.exists() else {}
    for i, group in enumerate(groups):
        if not set(group) & set(opts.families):
            continue
        if all(family in rows for family in group):
            print(f"lofo: {', '.join(group)}: in {record} already", file=log)
            continue
        try:
            if opts.folds:
                rows.update(run_fold(cfg, i, group, opts, log))
            else:
                rows[group[0]] = run_family(cfg, group[0], opts, log)
        except ReservedSeedError as exc:
            print(f"cell eval --lofo: {exc}", file=log)
            return 2
        record.write_text(json.dumps(rows, indent=1))
    print(format_table(rows))
    return 0


def run_family(cfg: CellConfig, family: str, opts: LofoOptions, log: Any = sys.stderr) -> dict[str, Any]:
    """Train without ``family`` and test on it (module docstring); the row of the table."""
    from cell.sim.xray.devices import ALL_KINDS

    k = ALL_KINDS.index(family)
    here = Path(opts.out) / family
    t0 = time.perf_counter()
    det_path, resumed, t_train = _train_without(cfg, (family,), here, opts.seed + 10 * k, opts, log)
    row = _test_on(cfg, family, det_path, here / "test", opts, opts.seed + 10 * k, resumed, log)
    row["seconds"] = {"datasets_and_eval": round(time.perf_counter() - t0 - t_train, 1),
                      "training": round(t_train, 1)}
    if not opts.keep_sets:
        shutil.rmtree(here / "train", ignore_errors=True)
    return row


def run_fold(cfg: CellConfig, index: int, group: tuple[str, ...], opts: LofoOptions,
             log: Any = sys.stderr) -> dict[str, dict[str, Any]]:
    """Train without every kind of ``group`` (fold ``index`` of ``opts.folds``) and test on each of them
    alone (module docstring); the rows of the table, by family."""
    here = Path(opts.out) / f"fold-{index}-of-{opts.folds}"
    train_seed = opts.seed + 1000 + 100 * opts.folds + 10 * index
    t0 = time.perf_counter()
    det_path, resumed, t_train = _train_without(cfg, group, here, train_seed, opts, log)
    rows = {}
    for family in group:
        t1 = time.perf_counter()
        row = _test_on(cfg, family, det_path, here / f"test-{family}", opts, train_seed, list(resumed), log)
        row["fold"] = {"index": index, "of": opts.folds, "held_out_with": [f for f in group if f != family]}
        row["seconds"] = {"test": round(time.perf_counter() - t1, 1), "training": round(t_train, 1),
                          "fold_so_far": round(time.perf_counter() - t0, 1)}
        rows[family] = row
    if not opts.keep_sets:
        shutil.rmtree(here / "train", ignore_errors=True)
    return rows


def _train_without(cfg: CellConfig, held_out: tuple[str, ...], here: Path, train_seed: int, opts: LofoOptions,
                   log: Any) -> tuple[Path, list[str], float]:
    """A training belt of every kind but ``held_out`` and a detector trained on it from scratch, in
    ``here/train`` and ``here/det`` (each stage kept from an earlier run where it finished): the detector's
    best checkpoint, the stages resumed, and the seconds the training took."""
    from cell.run.dataset import make_dataset, random_scanner
    from cell.sim.xray.devices import ALL_KINDS, LOOSE_CELL, Variety
    from cell.vision_worker.training.train import TrainConfig, train_detector

    others = [x for x in ALL_KINDS if x not in held_out]
    variety = Variety(layout_variants=True, empty_share=0.25, upside_down_share=0.5,
                      loose_cell_share=0.0 if LOOSE_CELL in held_out else 0.1)
    resumed = []
    if _rendered(here / "train", train_seed, opts.train_devices):
        resumed.append("train")
    else:
        print(f"lofo: {', '.join(held_out)}: training belt of {opts.train_devices} devices without "
              f"{'it' if len(held_out) == 1 else 'them'} (seed {train_seed})", file=log)
        make_dataset(random_scanner(cfg, np.random.default_rng([train_seed, 7])), opts.train_devices, train_seed,
                     here / "train", kinds=[x for x in others if x != LOOSE_CELL], variety=variety, progress=None,
                     raw=False)
    t0 = time.perf_counter()
    if _trained(here / "det", opts.epochs):
        resumed.append("det")
    else:
        train_detector(here / "train", here / "det", TrainConfig(epochs=opts.epochs,
                                                                 patience=max(5, opts.epochs // 4), lr=4e-3,
                                                                 threads=opts.threads), progress=None)
    return here / "det" / "best.pt", resumed, time.perf_counter() - t0


def _test_on(cfg: CellConfig, family: str, det_path: Path, test_dir: Path, opts: LofoOptions, train_seed: int,
             resumed: list[str], log: Any) -> dict[str, Any]:
    """The detector ``det_path``, trained without ``family`` on the belt of ``train_seed``, on a belt of
    ``family`` alone (its seed ``seed + 10·k + 1``, rendered into ``test_dir`` unless it is there; removed
    after unless ``keep_sets``): the family's row."""
    from cell.run.dataset import make_dataset, random_scanner
    from cell.sim.xray.devices import ALL_KINDS, Variety, holds_battery
    from cell.vision_worker.evaluate import evaluate_models
    from cell.vision_worker.models.checkpoint import load_detector
    from cell.vision_worker.models.regions import open_belt_skip
    from cell.vision_worker.models.shipped import device_score_threshold, load_shipped

    test_seed = opts.seed + 10 * ALL_KINDS.index(family) + 1
    if _rendered(test_dir, test_seed, opts.test_devices):
        resumed.append("test")
    else:
        make_dataset(random_scanner(cfg, np.random.default_rng([test_seed, 7])), opts.test_devices, test_seed,
                     test_dir, kinds=[family], variety=Variety(layout_variants=True, upside_down_share=0.5),
                     progress=None, raw=False)
    _, segmenter = load_shipped()
    m = evaluate_models(load_detector(det_path), segmenter, test_dir,
                        device_threshold=device_score_threshold(det_path), skip=open_belt_skip(cfg.vision))
    d = m.device
    battery = holds_battery(family)
    row = {"family": family, "holds_battery": battery, "train_seed": train_seed, "test_seed": test_seed,
           "train_devices": opts.train_devices, "test_devices": opts.test_devices, "epochs": opts.epochs,
           "device_tpr": d.tpr if battery else None, "device_fpr": None if battery else d.fpr,
           "counts": {"tp": d.tp, "fn": d.fn, "fp": d.fp, "tn": d.tn},
           "modified_recall": m.modified_recall["all"] if battery else None, "resumed": resumed}
    print(f"lofo: {family}: " + (f"TPR {d.tpr}" if battery else f"FPR {d.fpr}"), file=log)
    if not opts.keep_sets:
        shutil.rmtree(test_dir, ignore_errors=True)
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
    """One line per family: held out, the figure its kind is judged by, the counts behind it, and the fold
    it was held out in (with folds)."""
    lines = [f"{'family (held out)':22s} {'battery':>7s} | {'device TPR':>10s} | {'device FPR':>10s} | counts",
             "-" * 74]

    def fmt(v: Any) -> str:
        return "-" if v is None else f"{float(v):.3f}"

    for name, r in rows.items():
        c = r["counts"]
        counts = (f"{c['tp']}/{c['tp'] + c['fn']} found" if r["holds_battery"]
                  else f"{c['fp']}/{c['fp'] + c['tn']} flagged")
        fold = r.get("fold")
        if fold:
            counts += f" (fold {fold['index'] + 1} of {fold['of']}, held out with {len(fold['held_out_with'])})"
        lines.append(f"{name:22s} {'yes' if r['holds_battery'] else 'no':>7s} | {fmt(r['device_tpr']):>10s} | "
                     f"{fmt(r['device_fpr']):>10s} | {counts}")
    lines.append("(the shipped segmenter saw the default families: the held-out part is the detector)")
    return "\n".join(lines)

