"""`cell ledger`: the ledger's runs, a run's figures, devices, batteries removed by class and hour, misses
by reason and the operator audit, as a table, CSV or (removed) a PNG plot."""

from __future__ import annotations

import calendar
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cell.ledger import query
from cell.ledger.store import SQLITE_FILE, LedgerError, ledger_location, open_store, rows_of

VIEWS = ("runs", "summary", "devices", "removed", "misses", "commands")
DEFAULT_DIRS = ("runs/sim", "runs/cell")  # where `cell run --sim` and `cell run --iface` keep theirs


@dataclass(frozen=True)
class LedgerQuery:
    """What `cell ledger` shows."""

    view: str
    ledger: str | None = None  # a path or URL (None: [ledger] url, else the newest default file)
    run_id: str | None = None  # None: the latest run
    csv: bool = False
    json: bool = False
    png: str | None = None
    since: str | None = None  # ISO date/time (UTC)
    until: str | None = None


def _when(text: str | None) -> float | None:
    if text is None:
        return None
    for fmt in ("%Y-%m-%dT%H:%M:%SZ", "%Y-%m-%dT%H:%M:%S", "%Y-%m-%dT%H:%M", "%Y-%m-%d"):
        try:
            return float(calendar.timegm(time.strptime(text, fmt)))
        except ValueError:
            continue
    raise ValueError(f"{text!r} is not a UTC date (YYYY-MM-DD or YYYY-MM-DDTHH:MM[:SS])")


def default_location(url: str) -> str:
    """``[ledger] url`` if set, else the newest of the default run directories' SQLite files."""
    if url:
        return ledger_location(url, ".")
    found = [Path(d) / SQLITE_FILE for d in DEFAULT_DIRS if (Path(d) / SQLITE_FILE).exists()]
    if not found:
        raise LedgerError(f"no ledger: none of {', '.join(str(Path(d) / SQLITE_FILE) for d in DEFAULT_DIRS)} "
                          "exists; give --ledger PATH or URL")
    return str(max(found, key=lambda p: p.stat().st_mtime))


def ledger_command(url: str, q: LedgerQuery, out: Any = None) -> int:
    """Print the view ``q`` asks for on ``out`` (None: standard output); 2 (said on stderr) when the ledger or
    the run cannot be found or a date is not one."""
    out = out if out is not None else sys.stdout
    try:
        since, until = _when(q.since), _when(q.until)
    except ValueError as exc:
        print(f"cell ledger: {exc}", file=sys.stderr)
        return 2
    try:
        where = ledger_location(q.ledger, ".") if q.ledger else default_location(url)
        if not where.startswith(("postgresql://", "postgres://")) and not Path(where).exists():
            raise LedgerError(f"no ledger at {where}")
        store = open_store(where)
    except LedgerError as exc:
        print(f"cell ledger: {exc}", file=sys.stderr)
        return 2
    try:
        if q.view == "runs":
            return _emit(query.runs(store), q, out)
        run_id = q.run_id or query.latest_run(store)
        if run_id is None or not store.query("SELECT 1 FROM processes WHERE run_id = ?", [run_id]):
            print(f"cell ledger: no run {run_id!r} in {store.where}", file=sys.stderr)
            return 2
        if q.view == "summary":
            f = query.figures(store, run_id)
            if q.json:
                print(json.dumps(f), file=out)
                return 0
            rows = [{"figure": k, "value": json.dumps(v) if isinstance(v, dict) else v} for k, v in f.items()]
            return _emit(rows, q, out)
        if q.view == "devices":
            return _emit(query.devices(store, run_id, since, until), q, out)
        if q.view == "removed":
            rows = query.removed_by_class_and_hour(store, run_id)
            if q.png:
                query.plot_removed(rows, q.png, f"batteries removed, run {run_id}")
                print(f"plot: {q.png}", file=sys.stderr)
            return _emit(rows, q, out)
        if q.view == "misses":
            return _emit(query.misses_by_reason(store, run_id), q, out)
        if q.view == "commands":
            return _emit(rows_of(store, "commands", run_id), q, out)
        print(f"cell ledger: no view {q.view!r} (one of {', '.join(VIEWS)})", file=sys.stderr)
        return 2
    finally:
        store.close()


def _emit(rows: list[dict[str, Any]], q: LedgerQuery, out: Any) -> int:
    if q.json:
        print(json.dumps(rows), file=out)
    elif q.csv:
        out.write(query.as_csv(rows))
    else:
        print(query.as_table(rows), file=out)
    return 0
