"""`cell train` and `cell eval`: the offline tools that fit the vision models and score them on a held-out
belt of the X-ray twin (a composition root: it joins training, the models and, for a fresh held-out set,
:mod:`cell.run.dataset`)."""

from __future__ import annotations

import json
import sys
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cell.config.schema import CellConfig

if TYPE_CHECKING:
    from cell.vision_worker.blind import ReservedSet
    from cell.vision_worker.training.verifier import VerifierTrainConfig


@dataclass(frozen=True)
class TrainOptions:
    """What `cell train MODEL` was asked (None: the model's own default)."""

    model: str  # detector, segmenter or verifier
    data: list[str]
    out: str
    epochs: int | None = None
    batch: int = 10
    patience: int = 20
    lr: float | None = None
    detector: str | None = None  # verifier: the detector whose candidates it learns
    seed: int = 0
    max_images: int | None = None
    threads: int | None = None
    repeat_threshold: float | None = None
    init: str | None = None
    small_box_cells: float = 0.0
    stem: str | None = None
    channels: int | None = None  # detector: window channels it reads (2: HE, TE; 3: and the ratio)
    device: str | None = None  # "cpu" or "cuda"; None: a GPU where there is one
    resume: bool = False  # detector, segmenter: go on from --out's resume.pt
    gain: float | None = None  # detector, segmenter: σ of the log-gain augmentation (None: TrainConfig's)
    width: int | None = None  # verifier: the network's first stage's channels (None: VerifierConfig's)


@contextmanager
def native_data(paths: list[str], *, need_masks: bool = False) -> Iterator[list[str]]:
    """The dataset directories ``paths`` name: each a dataset directory as it is, or a COCO / YOLO set
    (:mod:`cell.vision_worker.formats`) converted into a temporary one for as long as the block runs.
    ``need_masks``: a set without device masks is a :class:`FormatError` (the segmenter learns them)."""
    from cell.vision_worker.formats import FormatError, data_format, to_native

    with tempfile.TemporaryDirectory(prefix="cell-data-") as tmp:
        out = []
        for k, p in enumerate(paths):
            if data_format(p) == "native":
                out.append(p)
                continue
            imported = to_native(p, Path(tmp) / f"{k}")
            if need_masks and not imported.has_masks:
                raise FormatError(f"{p}: no device masks (COCO: a 'device' category with segmentations; "
                                  "YOLO: masks/<split>/*.png): the segmenter cannot learn from it")
            print(f"{p}: {imported.fmt}, {imported.windows} images, {imported.boxes} battery boxes, "
                  f"{imported.devices} devices", file=sys.stderr)
            out.append(imported.out)
        yield out


def train_command(opts: TrainOptions) -> int:
    """`cell train`: fit the model on the datasets (dataset directories, COCO or YOLO sets) and print one
    line of how it went; 2 when a set cannot be read (said on stderr)."""
    from cell.vision_worker.formats import FormatError

    refused = _refuse_reserved_data(opts.data, f"cell train {opts.model}")  # before anything reads the sets
    if refused:
        return refused
    try:
        with native_data(opts.data, need_masks=opts.model == "segmenter") as data:
            rc = _train(TrainOptions(**{**opts.__dict__, "data": data}))
            _name_sources(Path(opts.out) / "manifest.json", dict(zip(data, opts.data, strict=True)))
            return rc
    except FormatError as exc:
        print(exc, file=sys.stderr)
        return 2


def _name_sources(manifest: Path, sources: dict[str, str]) -> None:
    """The manifest names the sets as given, not the temporary directories they were converted into."""
    if not manifest.exists() or all(k == v for k, v in sources.items()):
        return

    def swap(v: object) -> object:
        if isinstance(v, dict):
            return {k: swap(x) for k, x in v.items()}
        if isinstance(v, list):
            return [swap(x) for x in v]
        return sources.get(v, v) if isinstance(v, str) else v

    manifest.write_text(json.dumps(swap(json.loads(manifest.read_text())), indent=1))


def _train(opts: TrainOptions) -> int:
    from cell.vision_worker.training.distributed import close, placement
    from cell.vision_worker.training.train import TrainConfig, train_detector, train_segmenter

    if opts.model == "verifier":
        return _train_verifier(opts)
    cfg = TrainConfig(epochs=150 if opts.epochs is None else opts.epochs, batch=opts.batch,
                      patience=opts.patience, seed=opts.seed, max_images=opts.max_images,
                      threads=opts.threads, lr=2e-3 if opts.lr is None else opts.lr,
                      repeat_threshold=opts.repeat_threshold, init=opts.init, stem=opts.stem, channels=opts.channels,
                      small_box_cells=opts.small_box_cells, device=opts.device, resume=opts.resume,
                      gain=TrainConfig.gain if opts.gain is None else opts.gain)
    fn = train_detector if opts.model == "detector" else train_segmenter
    where = placement(opts.device)  # under torchrun: joins the process group (distributed.py)
    try:
        result = fn(opts.data[0] if len(opts.data) == 1 else opts.data, opts.out, cfg)
    except ValueError as exc:  # a resume that cannot go on (no resume.pt, another recipe): said, not a traceback
        print(f"cell train {opts.model}: {exc}", file=sys.stderr)
        return 2
    finally:
        close(where)
    if where.main:
        print(f"{opts.model}: {result.epochs_run} epochs in {result.seconds:.0f} s on {where.world} × "
              f"{where.device}, best val loss {result.best_val_loss:.4f} at epoch {result.best_epoch} -> "
              f"{result.out}")
    return 0


def verifier_train_config(opts: TrainOptions) -> VerifierTrainConfig:
    """The verifier's recipe `cell train verifier` was asked for: :class:`VerifierTrainConfig`'s defaults
    where an option was not given (``--epochs``, ``--lr``, ``--seed``, ``--threads``, ``--width``)."""
    from cell.vision_worker.training.verifier import VerifierTrainConfig

    d = VerifierTrainConfig()
    return VerifierTrainConfig(epochs=d.epochs if opts.epochs is None else opts.epochs,
                               lr=d.lr if opts.lr is None else opts.lr, seed=opts.seed,
                               threads=opts.threads or d.threads,
                               model=d.model if opts.width is None else replace(d.model, width=opts.width))


def _train_verifier(opts: TrainOptions) -> int:
    from cell.vision_worker.models.shipped import shipped_path
    from cell.vision_worker.training.verifier import train_verifier

    detector = opts.detector or shipped_path("detector")
    cfg = verifier_train_config(opts)
    m = train_verifier(opts.data, detector, opts.out, cfg)
    t = m.get("device_threshold", {})
    print(f"verifier: {m['data']['train_candidates']} candidates ({m['data']['train_on_batteries']} on batteries), "
          f"{cfg.epochs} epochs in {m['seconds']:.0f} s; device threshold {t.get('threshold')} "
          f"({t.get('missed')} of {t.get('battery_devices')} val battery devices missed, {t.get('flagged_free')} of "
          f"{t.get('battery_free_devices')} battery-free flagged) -> {opts.out}")
    return 0


@dataclass(frozen=True)
class EvalOptions:
    """What `cell eval` was asked (None: the shipped model, or a fresh held-out set)."""

    devices: int = 60
    seed: int = 9001
    data: str | None = None
    detector: str | None = None
    segmenter: str | None = None
    verifier: str | None = None
    no_verifier: bool = False
    json: str | None = None
    device_scores: str | None = None
    png: str = "eval_samples.png"
    blind: bool = False  # the shipped models on the reserved sets, once (decision 0019)
    force_again: bool = False  # --blind: a second look at the same weights, recorded as such
    resume: bool = False  # --blind: go on with a look that stopped half-way (the sets it had not reached)
    variety: bool = False  # the fresh set: the harder belt (Variety.harder())
    touching: float = 0.0  # the fresh set: share of devices laid against the previous one
    overlap: float = 0.0  # the fresh set: share of devices laid partly on top of the previous one
    random_scanner: bool = False  # the fresh set: a scanner and belt drawn from the seed (decision 0025)
    robustness: bool = False  # the models on scanners at ±30 kV and ±10 keV HE threshold, recalibrated
    lofo: str | None = None  # leave one family out: "all" or kinds (cell.run.lofo)
    train_devices: int = 400  # --lofo: devices of each training belt
    epochs: int = 40  # --lofo: epochs of each held-out detector
    out_dir: str = "runs/lofo"  # --lofo: where each family's sets, detector and the table go
    threads: int | None = None  # --lofo: torch threads of the training
    keep_sets: bool = False  # --lofo: keep each family's rendered belts
    folds: int = 0  # --lofo: ≥ 2 kinds held out together in that many groups (cell.run.lofo); 0: one at a time


def _refuse_reserved_data(dirs: list[str], what: str) -> int:
    """2 (said on stderr) when a dataset directory's manifest names a seed reserved for the blind evaluation
    (decision 0019); else 0."""
    from cell.vision_worker.blind import ReservedSeedError, refuse_reserved_data

    for d in dirs:
        manifest = Path(d) / "manifest.json"
        try:
            if manifest.exists():
                refuse_reserved_data(json.loads(manifest.read_text()), what)
        except ReservedSeedError as exc:
            print(f"{what}: {d}: {exc}", file=sys.stderr)
            return 2
    return 0


def eval_command(cfg: CellConfig, opts: EvalOptions) -> int:
    """`cell eval`: the models on the held-out set (made from the twin unless ``opts.data`` names one); prints
    the table, writes the JSON and the device scores where asked; 2 when a checkpoint cannot be loaded or the
    seed or dataset is reserved for the blind evaluation (said on stderr). ``opts.blind``: :func:`blind_command`."""
    from cell.vision_worker.blind import ReservedSeedError, refuse_reserved
    from cell.vision_worker.evaluate import evaluate_models, write_json
    from cell.vision_worker.models.checkpoint import load_detector, load_segmenter
    from cell.vision_worker.models.regions import open_belt_skip
    from cell.vision_worker.models.shipped import (
        device_score_threshold,
        load_verifier_for,
        shipped_path,
        verifier_ships,
    )

    if opts.blind:
        return blind_command(cfg, opts)
    if opts.robustness:
        return robustness_command(cfg, opts)
    if opts.lofo is not None:
        from cell.run.lofo import LofoOptions, families_of, lofo_command

        try:
            families = families_of(opts.lofo)
        except ValueError as exc:
            print(f"cell eval --lofo: {exc}", file=sys.stderr)
            return 2
        base = 5000 if opts.seed == EvalOptions.seed else opts.seed  # not the fresh set's default seed
        return lofo_command(cfg, LofoOptions(families, opts.out_dir, opts.train_devices, opts.devices, opts.epochs,
                                             base, opts.threads, opts.keep_sets, opts.folds))
    if opts.force_again or opts.resume:
        print("cell eval: --force-again and --resume go with --blind", file=sys.stderr)
        return 2
    try:
        if opts.data is None:
            refuse_reserved(opts.seed, "cell eval --seed")
    except ReservedSeedError as exc:
        print(f"cell eval: {exc}", file=sys.stderr)
        return 2
    if opts.data is not None and _refuse_reserved_data([opts.data], "cell eval --data"):
        return 2
    try:
        det_path = opts.detector or shipped_path("detector")
        seg_path = opts.segmenter or shipped_path("segmenter")
        ver_path = None if opts.no_verifier else opts.verifier or (
            shipped_path("verifier") if opts.detector is None and verifier_ships() else None)
        verifier = None if ver_path is None else load_verifier_for(ver_path, det_path)
    except (FileNotFoundError, ValueError) as exc:
        print(exc, file=sys.stderr)
        return 2
    from cell.vision_worker.formats import FormatError

    try:
        with tempfile.TemporaryDirectory() as tmp, native_data([] if opts.data is None else [opts.data]) as given:
            data = given[0] if given else None
            if data is None:
                data = str(Path(tmp) / "heldout")
                _fresh_set(cfg, opts, data)
            rows: list[dict[str, object]] = []
            result = evaluate_models(load_detector(det_path), load_segmenter(seg_path), data, sample_png=opts.png,
                                     device_threshold=device_score_threshold(ver_path or det_path),
                                     device_rows=rows, verifier=verifier, skip=open_belt_skip(cfg.vision))
    except FormatError as exc:
        print(exc, file=sys.stderr)
        return 2
    print(result.table())
    if opts.json:
        from cell.vision_worker.blind import weight_hashes

        weights = {"detector": det_path, "segmenter": seg_path, **({} if ver_path is None else {"verifier": ver_path})}
        belt = {"data": str(opts.data)} if opts.data is not None else {
            "seed": opts.seed, "devices": opts.devices, "variety": opts.variety, "touching": opts.touching,
            "overlap": opts.overlap, "random_scanner": opts.random_scanner}
        write_json(result, opts.json, {"models": weight_hashes(weights), "set": belt})
    if opts.device_scores:
        Path(opts.device_scores).write_text("".join(json.dumps(r) + "\n" for r in rows))
    return 0


def _fresh_set(cfg: CellConfig, opts: EvalOptions, out: str) -> None:
    """The held-out set ``cell eval`` renders from the twin: ``opts.devices`` devices from ``opts.seed``, as
    hard as ``opts`` asks (variety, touching, a drawn scanner)."""
    import numpy as np

    from cell.run.dataset import make_dataset, random_scanner
    from cell.sim.xray.devices import Variety

    if opts.random_scanner:
        cfg = random_scanner(cfg, np.random.default_rng([opts.seed, 7]))
    make_dataset(cfg, opts.devices, opts.seed, out, progress=None, touching=opts.touching,
                 overlap=opts.overlap,
                 variety=Variety.harder() if opts.variety else None)


SCANNER_VARIANTS: tuple[tuple[str, str, float], ...] = (
    ("as configured", "", 0.0),
    ("tube −30 kV", "tube_voltage_kv", -30.0),
    ("tube +30 kV", "tube_voltage_kv", 30.0),
    ("HE threshold −10 keV", "he_threshold_kev", -10.0),
    ("HE threshold +10 keV", "he_threshold_kev", 10.0),
)
"""The scanners of ``cell eval --robustness``: (name, the detector setting moved, by how much)."""


def robustness_command(cfg: CellConfig, opts: EvalOptions) -> int:
    """`cell eval --robustness`: the models on the same belt (``opts.devices`` from ``opts.seed``, as hard
    as ``opts`` asks) seen by the scanners of :data:`SCANNER_VARIANTS` — each recalibrated (its own dark and
    flat, and with ``[vision] material_calibration`` its map onto the reference scanner), the models not
    retrained; one line per scanner (Modified Recall, device TPR and FPR) and the JSON of all where asked.
    2 for a reserved seed, a checkpoint that cannot be loaded, or a scanner the configuration check refuses
    (said on stderr)."""
    from dataclasses import replace

    from cell.config.loader import check_mapping, to_mapping
    from cell.vision_worker.blind import ReservedSeedError, refuse_reserved
    from cell.vision_worker.evaluate import evaluate_models
    from cell.vision_worker.models.checkpoint import load_detector, load_segmenter
    from cell.vision_worker.models.regions import open_belt_skip
    from cell.vision_worker.models.shipped import (
        device_score_threshold,
        load_verifier_for,
        shipped_path,
        verifier_ships,
    )

    try:
        refuse_reserved(opts.seed, "cell eval --robustness")
        det_path = opts.detector or shipped_path("detector")
        seg_path = opts.segmenter or shipped_path("segmenter")
        ver_path = None if opts.no_verifier else opts.verifier or (
            shipped_path("verifier") if opts.detector is None and verifier_ships() else None)
        verifier = None if ver_path is None else load_verifier_for(ver_path, det_path)
    except (ReservedSeedError, FileNotFoundError, ValueError) as exc:
        print(f"cell eval --robustness: {exc}", file=sys.stderr)
        return 2
    detector, segmenter = load_detector(det_path), load_segmenter(seg_path)
    threshold = device_score_threshold(ver_path or det_path)
    rows: list[dict[str, Any]] = []
    material = cfg.vision.material_calibration
    print(f"recalibrated: dark and flat{', and the material map onto the reference scanner' if material else ''}"
          f" ([vision] material_calibration = {str(material).lower()})")
    print(f"{'scanner':24s} {'kV':>5s} {'HE keV':>6s} | {'Mod. recall':>11s} | {'device TPR':>10s} | "
          f"{'device FPR':>10s}")
    for name, key, delta in SCANNER_VARIANTS:
        det = cfg.detector if not key else replace(cfg.detector, **{key: getattr(cfg.detector, key) + delta})
        variant = replace(cfg, detector=det)
        problems = check_mapping(to_mapping(variant))[1]
        if problems:
            print(f"cell eval --robustness: {name}: " + "; ".join(f"{p.path} {p.message}" for p in problems),
                  file=sys.stderr)
            return 2
        with tempfile.TemporaryDirectory() as tmp:
            data = str(Path(tmp) / "set")
            _fresh_set(variant, opts, data)
            m = evaluate_models(detector, segmenter, data, device_threshold=threshold, verifier=verifier,
                                skip=open_belt_skip(cfg.vision))
        d = m.device
        rows.append({"scanner": name, "tube_voltage_kv": det.tube_voltage_kv,
                     "he_threshold_kev": det.he_threshold_kev, **m.to_json(),
                     "device_counts": {"tp": d.tp, "fn": d.fn, "fp": d.fp, "tn": d.tn}})
        print(f"{name:24s} {det.tube_voltage_kv:5.0f} {det.he_threshold_kev:6.1f} | "
              f"{m.modified_recall['all'] or 0.0:11.3f} | {d.tpr or 0.0:6.3f} {d.tp:>2d}/{d.tp + d.fn:<2d} | "
              f"{d.fpr or 0.0:6.3f} {d.fp:>2d}/{d.fp + d.tn:<2d}", flush=True)
    if opts.json:
        Path(opts.json).write_text(json.dumps({"seed": opts.seed, "devices": opts.devices, "variety": opts.variety,
                                               "touching": opts.touching,
                                               "overlap": opts.overlap, "random_scanner": opts.random_scanner,
                                               "material_calibration": material,
                                               "detector": str(det_path), "segmenter": str(seg_path),
                                               "verifier": None if ver_path is None else str(ver_path),
                                               "scanners": rows}, indent=1))
    return 0


def blind_command(cfg: CellConfig, opts: EvalOptions, *, record: str | Path | None = None,
                  sets: Sequence[ReservedSet] | None = None, acceptance: str | Path | None = None) -> int:
    """`cell eval --blind`: the shipped models on every reserved set of :mod:`cell.vision_worker.blind`
    (decision 0019), each rendered from the twin as `cell dataset make` would; prints one table per set and
    appends the figures to the record under the SHA-256 of the weight files. 2 (said on stderr) when other
    models or data are named, when the shipped models' figures on issue #6's acceptance set are missing, of
    other weights or short of its targets (:func:`~cell.vision_worker.blind.acceptance_refusal`: that set
    comes first), or when the record holds these weights already and ``opts.force_again`` is not set.
    ``record``, ``sets`` and ``acceptance`` replace the repository's record, the reserved sets and the
    acceptance figures' file (for tests)."""
    import numpy as np

    from cell.run.dataset import make_dataset, random_scanner
    from cell.sim.xray.devices import Variety
    from cell.vision_worker import blind
    from cell.vision_worker.evaluate import evaluate_models
    from cell.vision_worker.models.checkpoint import load_detector, load_segmenter
    from cell.vision_worker.models.regions import open_belt_skip
    from cell.vision_worker.models.shipped import (
        device_score_threshold,
        load_shipped_verifier,
        shipped_path,
        verifier_ships,
    )
    from cell.vision_worker.training.train import code_version

    d = EvalOptions()
    if (opts.data or opts.detector or opts.segmenter or opts.verifier or opts.no_verifier
            or opts.seed != d.seed or opts.devices != d.devices):
        print("cell eval --blind evaluates the shipped models on the reserved sets: it takes no --data, "
              "--detector, --segmenter, --verifier, --no-verifier, --seed or --devices", file=sys.stderr)
        return 2
    kinds = ["detector", "segmenter"] + (["verifier"] if verifier_ships() else [])
    try:
        paths = {k: shipped_path(k) for k in kinds}
        verifier = load_shipped_verifier()
    except (FileNotFoundError, ValueError) as exc:
        print(exc, file=sys.stderr)
        return 2
    hashes = blind.weight_hashes(paths)
    why = blind.acceptance_refusal(hashes, blind.ACCEPTANCE_RECORD if acceptance is None else acceptance)
    if why:
        print(f"cell eval --blind: {why}", file=sys.stderr)
        return 2
    threshold = device_score_threshold()
    detector, segmenter = load_detector(paths["detector"]), load_segmenter(paths["segmenter"])

    def evaluate(s: blind.ReservedSet) -> dict[str, object]:
        with tempfile.TemporaryDirectory() as tmp:
            data = Path(tmp) / s.name
            seen_by = random_scanner(cfg, np.random.default_rng([s.seed, 7])) if s.random_scanner else cfg
            make_dataset(seen_by, s.devices, s.seed, data, kinds=s.kinds, progress=None, blind=True,
                         touching=s.touching, variety=Variety.harder() if s.variety else None)
            rows: list[dict[str, object]] = []
            result = evaluate_models(detector, segmenter, data, device_threshold=threshold, device_rows=rows,
                                     verifier=verifier, sample_png=None, skip=open_belt_skip(cfg.vision))
        print(f"{s.name} ({s.devices} devices{'' if s.kinds is None else ', ' + ','.join(s.kinds)}):")
        print(result.table())
        d = result.device
        battery = [r for r in rows if r["contains_battery"]]
        free = [r for r in rows if not r["contains_battery"]]
        return {"metrics": result.to_json(), "device_threshold": threshold,
                "device_counts": {"tp": d.tp, "fn": d.fn, "fp": d.fp, "tn": d.tn},
                "weakest_battery_device": min(battery, key=_top_score, default=None),
                "strongest_battery_free_device": max(free, key=_top_score, default=None)}

    command = "cell eval --blind" + (" --force-again" if opts.force_again else "") + (
        " --resume" if opts.resume else "")
    try:
        entry = blind.run_blind(evaluate, hashes, command=command, force_again=opts.force_again,
                                record_path=blind.RECORD if record is None else record,
                                code_version=code_version(), sets=blind.RESERVED if sets is None else sets,
                                resume=opts.resume)
    except (blind.AlreadyEvaluatedError, ValueError) as exc:
        print(f"cell eval --blind: {exc}", file=sys.stderr)
        return 2
    print(f"blind evaluation {entry['look']} of these weights recorded in "
          f"{blind.RECORD if record is None else record}")
    return 0


def _top_score(row: dict[str, object]) -> float:
    score = row["top_score"]
    assert isinstance(score, float | int)
    return float(score)
