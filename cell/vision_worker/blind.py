"""The blind protocol (decision 0019): the twin's belts reserved for the final evaluation, and the record of it.

The sets in :data:`RESERVED` are read by one step only, ``cell eval --blind``, which evaluates the shipped
models on every one of them and appends the figures to :data:`RECORD` under the SHA-256 of the models'
weight files. No development step reads them: every other entry point that draws a belt from a seed refuses
a reserved one (:func:`refuse_reserved`), and a second blind evaluation of the same weights is refused unless
asked for, when the record says it was a second look (:func:`run_blind`).

This module holds the only copy of the reserved seeds in ``cell/`` and ``tests/`` (a test checks it); it
imports nothing of the twin, the models or training.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import date
from pathlib import Path
from typing import Any

from cell.io.links.jobs import BATTERY_CLASSES

NOTE = "docs/decisions/0019-blind-protocol.md"
"""The decision note that states the protocol (named in every refusal)."""

RECORD = Path(__file__).resolve().parents[2] / "docs" / "blind-evaluations.json"
"""The record of blind evaluations, kept in the repository."""

ACCEPTANCE_SET: dict[str, Any] = {"seed": 60606, "devices": 100, "variety": False, "touching": 0.0, "overlap": 0.0,
                                  "random_scanner": False}
"""Issue #6's acceptance set, as ``cell eval --json`` names the belt it rendered (``cell eval --devices 100
--seed 60606``): a development set, not a reserved one."""

ACCEPTANCE_RECORD = Path(__file__).resolve().parent / "models" / "shipped" / "eval-seed60606-100devices.json"
"""Where the shipped models' figures on :data:`ACCEPTANCE_SET` are kept (``cell eval --devices 100 --seed
60606 --json`` this file): a blind look waits for them (:func:`acceptance_refusal`)."""


def issue6_failures(figures: Mapping[str, Any]) -> list[str]:
    """What misses issue #6's targets in ``figures`` (the JSON of ``cell eval --json``; empty: all met):
    Modified Recall ≥ 0.97 overall and ≥ 0.90 per battery class, mAP50 ≥ 0.93, device TPR ≥ 0.99 at FPR
    ≤ 0.05, device mask IoU ≥ 0.95."""
    fails = []

    def need(name: str, value: Any, ok: Callable[[float], bool]) -> None:
        if value is None or not ok(float(value)):
            fails.append(f"{name} = {value}")

    mr = figures["modified_recall"]
    need("Modified Recall (all) >= 0.97", mr["all"], lambda v: v >= 0.97)
    for c in BATTERY_CLASSES:
        need(f"Modified Recall ({c}) >= 0.90", mr[c], lambda v: v >= 0.90)
    need("mAP50 >= 0.93", figures["map50"]["all"], lambda v: v >= 0.93)
    need("device TPR >= 0.99", figures["device"]["tpr"], lambda v: v >= 0.99)
    need("device FPR <= 0.05", figures["device"]["fpr"], lambda v: v <= 0.05)
    need("mask IoU >= 0.95", figures["mask_iou"], lambda v: v >= 0.95)
    return fails


def acceptance_refusal(hashes: Mapping[str, str], path: str | Path = ACCEPTANCE_RECORD) -> str:
    """Why a blind look at the weights ``hashes`` (:func:`weight_hashes`) must wait ("" when it need not):
    issue #6's acceptance set comes first (decision 0019). The file at ``path`` must hold ``cell eval
    --json`` figures of these very weights on :data:`ACCEPTANCE_SET` that meet :func:`issue6_failures`."""
    how = (f"run `cell eval --devices 100 --seed 60606 --json {path}` with these models first (issue #6's "
           f"acceptance set comes before a blind look, {NOTE})")
    p = Path(path)
    try:
        figures = json.loads(p.read_text())
    except FileNotFoundError:
        return f"no figures of issue #6's acceptance set at {p}: {how}"
    except ValueError as exc:
        return f"{p} is not JSON ({exc}): {how}"
    if not isinstance(figures, dict) or figures.get("models") != dict(hashes):
        return f"{p} holds figures of other weights (or names none): {how}"
    if figures.get("set") != ACCEPTANCE_SET:
        return f"{p} holds figures of another belt ({figures.get('set')}): {how}"
    try:
        fails = issue6_failures(figures)
    except (KeyError, TypeError, ValueError) as exc:
        return f"{p} lacks a figure ({exc}): {how}"
    if fails:
        return f"these weights miss issue #6 on its acceptance set ({'; '.join(fails)}): they are not shippable"
    return ""


@dataclass(frozen=True)
class ReservedSet:
    """A blind set: the belt ``cell dataset make --devices DEVICES --seed SEED [--kinds ...] [--variety]
    [--touching SHARE] [--random-scanner]`` would draw."""

    name: str
    seed: int
    devices: int
    kinds: tuple[str, ...] | None = None  # None: the default kinds (with variety: and the further families)
    variety: bool = False  # the harder belt (Variety.harder())
    touching: float = 0.0  # share of devices laid against the previous one
    random_scanner: bool = False  # the scanner and belt drawn from the seed (decision 0025)


HARD_KINDS = ("watch", "key_fob", "charger", "bracket", "cable", "pcb_gadget")
"""The kinds the development sets found hardest (small coin cells; dense battery-free metal)."""

FURTHER_KINDS = ("dc_motor", "hard_disk", "transformer", "loudspeaker", "relay_board", "vape", "earbuds_case",
                 "smartwatch", "toothbrush", "loose_cell")
"""The families the harder twin added (issue #17), and the loose cell."""

RESERVED: tuple[ReservedSet, ...] = (
    ReservedSet("blind-a4", 70719, 200, variety=True, touching=0.3, random_scanner=True),
    ReservedSet("blind-b4", 79742, 200, variety=True, touching=0.3, random_scanner=True),
    ReservedSet("blind-hard4", 98793, 200, HARD_KINDS, variety=True, touching=0.3, random_scanner=True),
    ReservedSet("blind-families4", 53872, 200, FURTHER_KINDS, variety=True, touching=0.3, random_scanner=True),
)
"""The reserved sets (decision 0019 keeps their history: a set used for a decision is replaced)."""

RESERVED_SEEDS: frozenset[int] = frozenset(s.seed for s in RESERVED)


class ReservedSeedError(ValueError):
    """A development step asked for a belt of a reserved seed."""


class AlreadyEvaluatedError(RuntimeError):
    """The record already holds a blind evaluation of these weights."""


def refuse_reserved(seed: int, what: str = "this command") -> None:
    """ReservedSeedError when ``seed`` is a reserved blind seed: only ``cell eval --blind`` reads those."""
    if int(seed) in RESERVED_SEEDS:
        raise ReservedSeedError(f"seed {seed} is reserved for the blind evaluation ({NOTE}); {what} may not use "
                                f"it: choose another seed (only `cell eval --blind` reads the reserved sets)")


def refusal(seed: int, what: str) -> str | None:
    """The message of :func:`refuse_reserved` for ``seed`` (None where it is free): for a command that says
    it on stderr and exits 2."""
    try:
        refuse_reserved(seed, what)
    except ReservedSeedError as exc:
        return f"{what}: {exc}"
    return None


def refuse_reserved_data(manifest: Mapping[str, Any], what: str = "this command") -> None:
    """:func:`refuse_reserved` on every seed a dataset's or a run's manifest names (``seed``, ``seeds``)."""
    seeds = [manifest["seed"]] if isinstance(manifest.get("seed"), int) else []
    seeds += [s for s in manifest.get("seeds", []) if isinstance(s, int)]
    for seed in seeds:
        refuse_reserved(seed, what)


def weight_hashes(paths: Mapping[str, str | Path]) -> dict[str, str]:
    """SHA-256 (hex) of each weight file, by model name: what identifies the models in the record."""
    return {name: hashlib.sha256(Path(p).read_bytes()).hexdigest() for name, p in sorted(paths.items())}


def read_record(path: str | Path = RECORD) -> dict[str, Any]:
    """The record (``{"protocol": NOTE, "evaluations": [...]}``); an empty one where the file is missing."""
    p = Path(path)
    if not p.exists():
        return {"protocol": NOTE, "evaluations": []}
    record: dict[str, Any] = json.loads(p.read_text())
    record.setdefault("evaluations", [])
    return record


def earlier_evaluations(record: Mapping[str, Any], hashes: Mapping[str, str]) -> list[dict[str, Any]]:
    """The record's evaluations of exactly these weights."""
    return [e for e in record.get("evaluations", []) if e.get("models") == dict(hashes)]


def run_blind(evaluate: Callable[[ReservedSet], dict[str, Any]], hashes: Mapping[str, str], *, command: str,
              record_path: str | Path = RECORD, force_again: bool = False, sets: Sequence[ReservedSet] = RESERVED,
              today: str | None = None, code_version: Mapping[str, Any] | None = None,
              resume: bool = False) -> dict[str, Any]:
    """Evaluate the models named by ``hashes`` on every reserved set (``evaluate(set)`` gives the set's
    figures) and append the entry to the record; returns it. AlreadyEvaluatedError, before anything is
    evaluated, when the record holds these weights already, unless ``force_again``: the entry then says it
    is a second look (``look`` 2, 3, ...) and its figures are no longer blind (decision 0019).
    ``code_version`` (the commit the twin and the evaluation ran at) is stored with the entry. The entry is
    written before the first set is evaluated and after each (``complete`` once all are): an evaluation
    that stops half-way still counts as a look. ``resume`` goes on with such a look instead: the sets it
    had not reached (never rendered to the end, never evaluated) are evaluated, those it had are not
    touched again, and the entry lists the resumption (date, command, code version); ValueError when the
    record holds no unfinished look of these weights."""
    record = read_record(record_path)
    earlier = earlier_evaluations(record, hashes)
    if resume:
        open_looks = [e for e in earlier if not e.get("complete")]
        if not open_looks:
            raise ValueError(f"the record ({record_path}) holds no unfinished blind look of these weights to resume")
        unfinished = open_looks[-1]
        unfinished.setdefault("resumed", []).append({"date": today or date.today().isoformat(), "command": command,
                                                     "code_version": dict(code_version or {}),
                                                     "sets_done_before": list(unfinished["figures"])})
        _write(record_path, record)
        _evaluate_sets(evaluate, unfinished, record, record_path,
                       [x for x in sets if x.name not in unfinished["figures"]])
        return unfinished
    if earlier and not force_again:
        raise AlreadyEvaluatedError(
            f"these weights were evaluated blind on {earlier[0].get('date')} ({record_path}); a second look "
            f"spends the blind sets ({NOTE}): pass --force-again to take it anyway, and it is recorded as such")
    entry: dict[str, Any] = {"date": today or date.today().isoformat(), "command": command, "models": dict(hashes),
                             "look": len(earlier) + 1, "second_look": bool(earlier),
                             "code_version": dict(code_version or {}), "complete": False, "figures": {}}
    record["evaluations"].append(entry)
    record.setdefault("protocol", NOTE)
    # Recorded before the first set is read and after each: a look that fails half-way is still a look.
    _write(record_path, record)
    _evaluate_sets(evaluate, entry, record, record_path, sets)
    return entry


def _evaluate_sets(evaluate: Callable[[ReservedSet], dict[str, Any]], entry: dict[str, Any],
                   record: dict[str, Any], record_path: str | Path, sets: Sequence[ReservedSet]) -> None:
    """Each of ``sets`` into ``entry``'s figures, the record written after each; then the entry complete."""
    for s in sets:
        entry["figures"][s.name] = {"seed": s.seed, "devices": s.devices,
                                    "kinds": None if s.kinds is None else list(s.kinds), "variety": s.variety,
                                    "touching": s.touching, "random_scanner": s.random_scanner, **evaluate(s)}
        _write(record_path, record)
    entry["complete"] = True
    _write(record_path, record)


def _write(path: str | Path, record: Mapping[str, Any]) -> None:
    Path(path).write_text(json.dumps(record, indent=1) + "\n")


def reserved_in(texts: Iterable[tuple[str, str]]) -> list[str]:
    """Names of the (name, text) pairs whose text holds a reserved seed as a whole number."""
    import re

    pattern = re.compile(r"(?<![0-9])(" + "|".join(str(s) for s in sorted(RESERVED_SEEDS)) + r")(?![0-9])")
    return [name for name, text in texts if pattern.search(text)]
