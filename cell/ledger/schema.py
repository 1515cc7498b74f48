"""The ledger's tables, written once for SQLite and PostgreSQL.

Every row carries the ``run_id`` of the run that wrote it, so that the cells of a plant (and one cell's
successive runs) share one database. Times on the cell's clock are ``*_ns`` (the controller's clock: the
host's monotonic clock in real time, the simulated clock in lockstep); ``processes`` says, for each process
of a run, which clock it keeps and where that clock stood at a known wall time, so that ``cell ledger``
turns them into dates. Booleans are 0/1 integers in both dialects. Rows are only ever added (alarm
changes are events), so a writer never updates and a reader never sees a half-written row.
"""

from __future__ import annotations

from dataclasses import dataclass

SCHEMA_VERSION = 1

_TYPES = {
    "sqlite": {"text": "TEXT", "int": "BIGINT", "real": "DOUBLE PRECISION", "blob": "BLOB"},
    "postgresql": {"text": "TEXT", "int": "BIGINT", "real": "DOUBLE PRECISION", "blob": "BYTEA"},
}


@dataclass(frozen=True)
class Column:
    """One column: its name, its portable type (text, int, real, blob) and whether it may be NULL."""

    name: str
    type: str
    null: bool = False


@dataclass(frozen=True)
class Table:
    """One table: its columns in insert order and its key (which makes a repeated insert harmless)."""

    columns: tuple[Column, ...]
    key: tuple[str, ...]
    doc: str


def _c(spec: str) -> tuple[Column, ...]:
    """Columns from ``"name type[?], ..."`` (``?``: may be NULL)."""
    out = []
    for item in spec.split(","):
        name, typ = item.split()
        out.append(Column(name, typ.rstrip("?"), typ.endswith("?")))
    return tuple(out)


TABLES: dict[str, Table] = {
    "processes": Table(_c(
        "run_id text, process text, cell text, host text, pid int, started_wall real, clock text, "
        "clock_origin_ns int, settings text?"), ("run_id", "process"),
        "each process of a run that writes to the ledger: which clock its *_ns are on, and the wall time "
        "(Unix seconds) at which that clock read clock_origin_ns"),
    "devices": Table(_c(
        "run_id text, worker text, seq int, window_id int, job_id int?, acquired_ns int, encoder_count int, "
        "belt_s_mm real, belt_y_mm real, length_mm real, width_mm real, angle_rad real, battery int, "
        "score real?, classes text, crop_png blob?"), ("run_id", "worker", "seq"),
        "every device the vision worker decided on: where it was (belt position s = encoder travel to the "
        "device's centre, mm; y across the belt), its box, battery or not, the best battery score, the "
        "battery classes found, the job it became (battery devices) and an 8-bit X-ray crop (PNG)"),
    "job_ends": Table(_c(
        "run_id text, job_id int, device_id int, robot int, outcome text, reason text?, t_ns int, "
        "grip_error_mm real?"), ("run_id", "job_id", "robot"),
        "how every job the controller took ended: picked (with the grip error) or missed with a reason, by "
        "which robot (0: the upstream one); on a line, each robot upstream that passed it on adds a row "
        "'passed' with its reason"),
    "commands": Table(_c(
        "run_id text, seq int, t_ns int, source text, command text, state text, accepted int, reason text"),
        ("run_id", "seq"),
        "the operator audit: every command, who sent it (the source and its token's fingerprint), the "
        "state it met, accepted or refused and why"),
    "alarm_events": Table(_c(
        "run_id text, seq int, t_ns int, alarm text, event text, detail text, source text"), ("run_id", "seq"),
        "alarms raised, cleared and acknowledged (by whom), each change one row"),
    "twin_devices": Table(_c(
        "run_id text, device_id int, kind text, has_battery int, scanned int, outcome text, picked int, "
        "scene_s_mm real, y_mm real, job_id int?, reason text?"), ("run_id", "device_id"),
        "the simulated cell only: the twin's truth for every device on the belt (what a plant cannot know), "
        "the job that named it and, for a battery device not in the bin, why"),
}


def create_statements(dialect: str) -> list[str]:
    """CREATE TABLE IF NOT EXISTS for every table (and the schema's version) in ``dialect``."""
    types = _TYPES[dialect]
    out = ["CREATE TABLE IF NOT EXISTS ledger_schema (version BIGINT NOT NULL)"]
    for name, t in TABLES.items():
        cols = ", ".join(f"{c.name} {types[c.type]}{'' if c.null else ' NOT NULL'}" for c in t.columns)
        out.append(f"CREATE TABLE IF NOT EXISTS {name} ({cols}, PRIMARY KEY ({', '.join(t.key)}))")
    out.append(f"INSERT INTO ledger_schema (version) SELECT {SCHEMA_VERSION} "
               "WHERE NOT EXISTS (SELECT 1 FROM ledger_schema)")
    return out
