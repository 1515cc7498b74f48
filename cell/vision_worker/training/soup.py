"""A weight soup: checkpoints of one network, fine-tuned from a common start, averaged into one.

Averaging the weights of a model and its fine-tune (WiSE-FT, Wortsman et al. 2022, "Robust fine-tuning of
zero-shot models"; Wortsman et al. 2022, "Model soups") keeps much of what the fine-tune gained on the
belts it was tuned for and much of what the start held on the belts it left out, without another training.
It works only between checkpoints of the same architecture that lie in one basin — a fine-tune and its
``--init`` — which :func:`average_checkpoints` cannot check; it checks that they are the same network.

``python -m cell.vision_worker.training.soup A.pt B.pt --weights 0.5 0.5 --out DIR`` writes ``DIR/best.pt``
and ``DIR/manifest.json``: the ingredients (path, SHA-256, weight and each one's manifest) and the union of
their training data. A soup has no val pass of its own, so its manifest chooses no device threshold: a
verifier trained on it (``cell train verifier --detector DIR/best.pt``) chooses the pair's.
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from cell.vision_worker.models.checkpoint import file_sha256
from cell.vision_worker.training.train import code_version


class SoupError(ValueError):
    """The checkpoints cannot be averaged (other networks, other weights, bad weights)."""


def average_checkpoints(checkpoints: Sequence[dict[str, Any]], weights: Sequence[float]) -> dict[str, Any]:
    """One checkpoint whose floating-point tensors are the ``weights``-weighted mean of the ``checkpoints``'
    (``{"config": ..., "model": state}``, as ``cell train`` writes them); integer tensors (BatchNorm's
    batch counters) are the last checkpoint's. The weights are positive and sum to 1 (within 1e-6).
    SoupError when the checkpoints are not the same network (config, tensor names, shapes)."""
    if len(checkpoints) < 2 or len(checkpoints) != len(weights):
        raise SoupError(f"{len(checkpoints)} checkpoints for {len(weights)} weights: a soup takes two or more")
    if any(w <= 0.0 for w in weights) or abs(sum(weights) - 1.0) > 1e-6:
        raise SoupError(f"weights {list(weights)}: each positive, together 1")
    first = checkpoints[0]
    for c in checkpoints[1:]:
        if c.get("config") != first.get("config"):
            raise SoupError("the checkpoints' model configs differ: not the same network")
        if c["model"].keys() != first["model"].keys():
            raise SoupError("the checkpoints' tensors differ: not the same network")
        for k, v in c["model"].items():
            if v.shape != first["model"][k].shape:
                raise SoupError(f"{k}: shape {tuple(v.shape)} against {tuple(first['model'][k].shape)}")
    state = {}
    for k, last in checkpoints[-1]["model"].items():
        if last.is_floating_point():
            mean = torch.zeros_like(last, dtype=torch.float64)
            for c, w in zip(checkpoints, weights, strict=True):
                mean += float(w) * c["model"][k].double()
            state[k] = mean.to(last.dtype)
        else:
            state[k] = last.clone()
    return {**checkpoints[-1], "model": state}


def _manifest_beside(path: Path) -> dict[str, Any] | None:
    """A checkpoint's manifest: ``manifest.json`` beside a run's ``best.pt``, ``NAME.manifest.json`` beside a
    shipped ``NAME.pt``; None where there is neither."""
    for m in (path.parent / f"{path.stem}.manifest.json", path.parent / "manifest.json"):
        if m.exists():
            found: dict[str, Any] = json.loads(m.read_text())
            return found
    return None


def _union_data(manifests: list[dict[str, Any]]) -> dict[str, Any]:
    """The ingredients' training data together: every dataset once (by seed), every seed once."""
    datasets: dict[Any, dict[str, Any]] = {}
    seeds: set[int] = set()
    for m in manifests:
        data = m.get("data") or {}
        for d in data.get("datasets", []):
            datasets.setdefault(d.get("seed", d.get("dir")), d)
        seeds |= {int(s) for s in data.get("seeds", [])}
        if isinstance(data.get("seed"), int):
            seeds.add(int(data["seed"]))
    ordered = sorted(seeds)
    return {"seed": ordered[0] if ordered else None, "seeds": ordered, "datasets": list(datasets.values())}


def write_soup(paths: Sequence[str | Path], weights: Sequence[float], out: str | Path) -> dict[str, Any]:
    """Average the checkpoints ``paths`` (:func:`average_checkpoints`) into ``out/best.pt`` and write
    ``out/manifest.json``; returns the manifest."""
    ps = [Path(p) for p in paths]
    ckpts = [torch.load(p, map_location="cpu", weights_only=True) for p in ps]
    soup = average_checkpoints(ckpts, weights)
    manifests = [_manifest_beside(p) or {} for p in ps]
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.save(soup, out_dir / "best.pt")
    last = manifests[-1]
    ingredients = [{"path": str(p), "sha256": file_sha256(p), "weight": float(w),
                    "manifest": {k: v for k, v in m.items() if k != "history"}}
                   for p, w, m in zip(ps, weights, manifests, strict=True)]
    manifest = {"kind": soup.get("kind", last.get("kind")), "config": last.get("config", {}),
                "model_config": soup["config"], "data": _union_data(manifests), "code_version": code_version(),
                "torch": torch.__version__, "epochs_run": max(int(m.get("epochs_run", 0)) for m in manifests),
                "soup": ingredients}
    (out_dir / "manifest.json").write_text(json.dumps(manifest, indent=1))
    return manifest


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cell.vision_worker.training.soup", description=__doc__.split(
        "\n\n")[0])
    parser.add_argument("checkpoints", nargs="+", help="two or more checkpoints of one network (best.pt)")
    parser.add_argument("--weights", type=float, nargs="+", help="one per checkpoint, together 1 (default: equal)")
    parser.add_argument("--out", required=True, help="where best.pt and manifest.json go")
    args = parser.parse_args(argv)
    weights = args.weights or [1.0 / len(args.checkpoints)] * len(args.checkpoints)
    try:
        m = write_soup(args.checkpoints, weights, args.out)
    except (ValueError, OSError, RuntimeError, pickle.UnpicklingError) as exc:  # SoupError, a corrupt file
        print(f"soup: {exc}", file=sys.stderr)
        return 2
    print(f"soup of {len(m['soup'])} checkpoints -> {Path(args.out) / 'best.pt'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
