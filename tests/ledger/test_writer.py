"""The ledger's writer: rows handed over are committed off the producer's thread, a refusing database loses
nothing, and SQLite and PostgreSQL hold the same tables."""

from __future__ import annotations

import sqlite3
import threading
from pathlib import Path
from typing import Any

import pytest

from cell.ledger.schema import TABLES
from cell.ledger.store import LedgerError, SqliteStore, Store, ledger_location, open_store, rows_of
from cell.ledger.writer import Follower, LedgerWriter


def _end(run: str, job: int) -> tuple[Any, ...]:
    return (run, job, job, 0, "picked", None, 1_000_000 * job, 0.5)


def test_rows_handed_over_are_committed_and_seen_by_another_connection(tmp_path: Path) -> None:
    path = tmp_path / "ledger.sqlite"
    with LedgerWriter(str(path), commit_every_s=0.01) as w:
        for k in range(1, 51):
            w.add("job_ends", _end("r", k))
        assert w.flush()
        other = sqlite3.connect(path)  # another process's view: only committed rows are visible
        assert other.execute("SELECT COUNT(*) FROM job_ends").fetchone()[0] == 50
        assert other.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        other.close()
    assert w.stats.rows == 50 and w.stats.pending == 0


def test_a_follower_takes_each_item_appended_by_another_thread_once(tmp_path: Path) -> None:
    items: list[int] = []
    path = tmp_path / "ledger.sqlite"
    w = LedgerWriter(str(path), commit_every_s=0.005)
    w.follow(Follower(items, "job_ends", lambda k: _end("r", k)))
    w.start()

    def produce() -> None:
        for k in range(1, 2001):
            items.append(k)

    t = threading.Thread(target=produce)
    t.start()
    t.join()
    assert w.close() == 0
    store = SqliteStore(path)
    ids = [r["job_id"] for r in rows_of(store, "job_ends", "r")]
    store.close()
    assert ids == list(range(1, 2001))


class _Refusing:
    """A store whose first ``n`` commits fail (a server that is down, a disk that is full)."""

    def __init__(self, inner: Store, n: int) -> None:
        self.inner, self.n = inner, n
        self.dialect, self.where = inner.dialect, inner.where

    def insert(self, table: str, rows: Any) -> None:
        self.inner.insert(table, rows)

    def commit(self) -> None:
        if self.n > 0:
            self.n -= 1
            raise OSError("disk full")
        self.inner.commit()

    def rollback(self) -> None:
        self.inner.rollback()

    def query(self, sql: str, params: Any = ()) -> Any:
        return self.inner.query(sql, params)

    def close(self) -> None:
        self.inner.close()


def test_a_database_that_refuses_keeps_every_row_until_it_accepts(tmp_path: Path) -> None:
    path = tmp_path / "ledger.sqlite"
    w = LedgerWriter(str(path), opener=lambda loc: _Refusing(SqliteStore(loc), 3))
    for k in range(1, 11):
        w.add("job_ends", _end("r", k))
    assert not w.flush() and not w.flush() and not w.flush()
    assert w.stats.failures == 3 and "disk full" in w.stats.last_error and w.stats.pending == 10
    w.add("job_ends", _end("r", 11))
    assert w.flush()
    assert w.close() == 0
    store = SqliteStore(path)
    assert len(rows_of(store, "job_ends", "r")) == 11
    store.close()


def test_a_ledger_that_cannot_be_opened_is_one_clear_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.raises(LedgerError, match="ledger"):
        LedgerWriter(str(blocker / "ledger.sqlite"))
    (tmp_path / "junk.sqlite").write_bytes(b"this is not a database" * 100)
    with pytest.raises(LedgerError, match="not a database"):
        open_store(str(tmp_path / "junk.sqlite"))


def test_ledger_urls_name_a_run_directory_file_another_file_or_a_server() -> None:
    assert ledger_location("", "runs/x") == "runs/x/ledger.sqlite"
    assert ledger_location("sqlite:///rel/l.db", "runs/x") == "rel/l.db"
    assert ledger_location("sqlite:////abs/l.db", "runs/x") == "/abs/l.db"
    assert ledger_location("postgresql://u@h/db", "runs/x") == "postgresql://u@h/db"


def test_a_repeated_row_is_left_as_it_was(tmp_path: Path) -> None:
    store = SqliteStore(tmp_path / "l.sqlite")
    store.insert("job_ends", [_end("r", 1)])
    store.insert("job_ends", [("r", 1, 1, 0, "missed", "fault", 5, None)])
    store.commit()
    assert [r["outcome"] for r in rows_of(store, "job_ends", "r")] == ["picked"]
    store.close()


def test_postgresql_holds_the_same_tables_and_rows(pg_url: str, tmp_path: Path) -> None:
    from cell.ledger.store import PostgresStore

    crop = bytes(range(256))
    dev = ("r", "w1", 1, 3, 7, 123, 4567, 456.7, 200.0, 120.0, 60.0, 0.3, 1, 0.9, "pouch", crop)
    for where in (pg_url, str(tmp_path / "l.sqlite")):
        with LedgerWriter(where) as w:
            w.add("devices", dev)
            w.add("job_ends", _end("r", 7))
        store = open_store(where)
        assert rows_of(store, "devices", "r")[0]["crop_png"] == crop
        assert rows_of(store, "job_ends", "r")[0]["grip_error_mm"] == 0.5
        tables = {t for (t,) in store.query(
            "SELECT table_name FROM information_schema.tables WHERE table_schema = 'public'"
            if where == pg_url else "SELECT name FROM sqlite_master WHERE type = 'table'")}
        assert set(TABLES) <= tables
        store.close()
    # a second cell opening the same server finds the tables and adds to them
    PostgresStore(pg_url).close()
