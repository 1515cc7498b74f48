"""Where the ledger's rows live: an SQLite file (WAL) or a PostgreSQL server, behind one small protocol.

:func:`open_store` takes the ``[ledger] url`` — empty for the run directory's ``ledger.sqlite``, a path or
``sqlite:///PATH`` for another file, ``postgresql://…`` for a server (libpq's environment, ``PGPASSWORD``
among it, fills what the URL leaves out) — and returns a :class:`Store` with the tables of
:mod:`cell.ledger.schema` made. SQL is written once, with ``?`` placeholders; the PostgreSQL store turns
them into its own. Both stores are for one thread: the ledger's writer thread, or a reader (`cell ledger`).
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, Protocol

from cell.ledger.schema import TABLES, create_statements

SQLITE_FILE = "ledger.sqlite"
"""The embedded ledger's file name, in the run's directory."""


class LedgerError(Exception):
    """The ledger's database cannot be opened or written; the message says which and why, in one line."""


class Store(Protocol):
    """A ledger database, for one thread."""

    dialect: str  # "sqlite" or "postgresql"
    where: str  # the file or the server, for messages (never a password)

    def insert(self, table: str, rows: Sequence[Sequence[Any]]) -> None:
        """Add ``rows`` (in the table's column order) to ``table``; a row whose key is there already is
        left as it was. Not committed until :meth:`commit`."""
        ...

    def commit(self) -> None:
        """Make every insert since the last commit durable (a killed process keeps it)."""
        ...

    def rollback(self) -> None:
        """Forget every insert since the last commit."""
        ...

    def query(self, sql: str, params: Sequence[Any] = ()) -> list[tuple[Any, ...]]:
        """The rows of a SELECT (``?`` placeholders)."""
        ...

    def close(self) -> None:
        """Commit nothing more and let the database go."""
        ...


def _insert_sql(table: str, on_conflict: str) -> str:
    cols = TABLES[table].columns
    names = ", ".join(c.name for c in cols)
    marks = ", ".join("?" for _ in cols)
    return f"INSERT INTO {table} ({names}) VALUES ({marks}) {on_conflict}"


class SqliteStore:
    """The embedded ledger: one SQLite file in WAL mode, ``synchronous=FULL`` (a commit survives a killed
    process and a power cut), a busy timeout so that the controller's and the vision worker's writers share
    the file."""

    dialect = "sqlite"

    def __init__(self, path: str | Path, *, busy_timeout_s: float = 10.0) -> None:
        self.path = Path(path)
        self.where = str(self.path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(self.path, timeout=busy_timeout_s, isolation_level="DEFERRED",
                                       check_same_thread=False)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            for stmt in create_statements("sqlite"):
                self._db.execute(stmt)
            self._db.commit()
        except (sqlite3.Error, OSError) as exc:
            raise LedgerError(f"ledger {self.path}: {exc}") from None

    def insert(self, table: str, rows: Sequence[Sequence[Any]]) -> None:
        """See :class:`Store`."""
        if rows:
            self._db.executemany(_insert_sql(table, "ON CONFLICT DO NOTHING"), rows)

    def commit(self) -> None:
        """See :class:`Store`."""
        self._db.commit()

    def rollback(self) -> None:
        """See :class:`Store`."""
        self._db.rollback()

    def query(self, sql: str, params: Sequence[Any] = ()) -> list[tuple[Any, ...]]:
        """See :class:`Store`."""
        return list(self._db.execute(sql, tuple(params)).fetchall())

    def close(self) -> None:
        """See :class:`Store`."""
        self._db.close()


class PostgresStore:
    """A PostgreSQL server (psycopg 3), so that the cells of a plant write to one ledger."""

    dialect = "postgresql"

    def __init__(self, url: str, *, connect_timeout_s: float = 10.0) -> None:
        try:
            import psycopg
        except ImportError:
            raise LedgerError("a PostgreSQL ledger needs psycopg: pip install 'cell[ledger-pg]'") from None
        self._psycopg = psycopg
        self.where = _without_password(url)
        try:
            self._db = psycopg.connect(url, connect_timeout=max(1, round(connect_timeout_s)), autocommit=False)
            with self._db.cursor() as cur:
                # one cell at a time makes the tables: concurrent CREATE IF NOT EXISTS can clash in the catalogue
                cur.execute("SELECT pg_advisory_xact_lock(7361636)")
                for stmt in create_statements("postgresql"):
                    cur.execute(stmt)
            self._db.commit()
        except psycopg.Error as exc:
            raise LedgerError(f"ledger {self.where}: {' '.join(str(exc).split())}") from None

    def insert(self, table: str, rows: Sequence[Sequence[Any]]) -> None:
        """See :class:`Store`."""
        if rows:
            sql = _insert_sql(table, "ON CONFLICT DO NOTHING").replace("?", "%s")
            with self._db.cursor() as cur:
                cur.executemany(sql, [tuple(r) for r in rows])

    def commit(self) -> None:
        """See :class:`Store`."""
        self._db.commit()

    def rollback(self) -> None:
        """See :class:`Store`."""
        self._db.rollback()

    def query(self, sql: str, params: Sequence[Any] = ()) -> list[tuple[Any, ...]]:
        """See :class:`Store`."""
        with self._db.cursor() as cur:
            cur.execute(sql.replace("?", "%s"), tuple(params))
            rows = list(cur.fetchall())
        self._db.commit()  # end the read's transaction: the next query sees rows committed since
        return [tuple(r) for r in rows]

    def close(self) -> None:
        """See :class:`Store`."""
        self._db.close()


def _without_password(url: str) -> str:
    head, sep, tail = url.partition("@")
    if not sep or "://" not in head:
        return url
    scheme, _, userinfo = head.partition("://")
    return f"{scheme}://{userinfo.split(':', 1)[0]}@{tail}"


def ledger_location(url: str, run_dir: str | Path) -> str:
    """The store ``url`` names: the PostgreSQL URL as it is, else an SQLite file's path (empty: the run
    directory's ``ledger.sqlite``)."""
    if url.startswith(("postgresql://", "postgres://")):
        return url
    if url.startswith("sqlite:///"):
        return url[len("sqlite:///"):]  # sqlite:///rel/path, sqlite:////abs/path
    return url or str(Path(run_dir) / SQLITE_FILE)


def open_store(location: str) -> Store:
    """The store at ``location`` (as :func:`ledger_location` gives it), its tables made; raises
    :class:`LedgerError` when it cannot be opened."""
    if location.startswith(("postgresql://", "postgres://")):
        return PostgresStore(location)
    return SqliteStore(location)


def rows_of(store: Store, table: str, run_id: str | None = None, order: Iterable[str] = ()) -> list[dict[str, Any]]:
    """Every row of ``table`` (of one run, if given) as dicts, ordered by ``order``'s columns."""
    cols = [c.name for c in TABLES[table].columns]
    sql = f"SELECT {', '.join(cols)} FROM {table}"
    params: list[Any] = []
    if run_id is not None:
        sql += " WHERE run_id = ?"
        params.append(run_id)
    by = list(order) or list(TABLES[table].key)
    sql += " ORDER BY " + ", ".join(by)
    return [dict(zip(cols, r, strict=True)) for r in store.query(sql, params)]
