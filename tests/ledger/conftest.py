"""The ledger's tests: a PostgreSQL server where CI started one (`.ci/postgres` exports CELL_TEST_PG_URL)."""

from __future__ import annotations

import os
import uuid

import pytest


@pytest.fixture
def pg_url() -> str:
    """A fresh, empty database on the test server (dropped afterwards); skipped where no server was started."""
    base = os.environ.get("CELL_TEST_PG_URL")
    if not base:
        pytest.skip("no PostgreSQL server: `source .ci/postgres` starts one (CI's .ci/run does)")
    import psycopg

    name = f"cell_test_{uuid.uuid4().hex[:10]}"
    with psycopg.connect(base, autocommit=True) as db:
        db.execute(f"CREATE DATABASE {name}")
    url = base.rsplit("/", 1)[0] + "/" + name
    yield url
    with psycopg.connect(base, autocommit=True) as db:
        db.execute(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)")
