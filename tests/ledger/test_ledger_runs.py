"""The ledger of whole runs: the simulated cell's tables in PostgreSQL, and a controller killed mid-run leaves
every committed row intact and the ledger readable (the report then comes from the ledger alone)."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from cell.config import CellConfig
from cell.ledger import figures, open_store
from cell.ledger.store import rows_of
from cell.run.sim import run_sim
from cell.run.twin import SimOptions
from cell.sim.ethercat.netns import can_make_networks
from tests.ports import free_port

_CAN, _WHY = can_make_networks()



@pytest.mark.timeout(600)
def test_a_run_with_a_postgresql_url_fills_the_same_tables_there(pg_url: str, tmp_path: Path,
                                                                 onnx_cache: None) -> None:
    cfg = CellConfig()
    cfg = replace(cfg, ledger=replace(cfg.ledger, url=pg_url))
    opts = SimOptions(devices=4, seed=3, lockstep=True, out=str(tmp_path / "run"), progress=False, hmi=False,
                      network=False)
    report = run_sim(cfg, opts)
    assert report["ledger"] == pg_url
    assert not (tmp_path / "run" / "ledger.sqlite").exists()
    store = open_store(pg_url)
    try:
        run = report["run_id"]
        assert {p["process"].split("-")[0] for p in rows_of(store, "processes", run)} == {"controller", "vision"}
        assert len(rows_of(store, "twin_devices", run)) == report["devices"] == 4
        ends = rows_of(store, "job_ends", run)
        assert len(ends) == report["controller"]["counters"]["jobs_seen"] > 0
        decided = rows_of(store, "devices", run)
        assert {d["job_id"] for d in decided if d["battery"]} >= {e["job_id"] for e in ends}
        assert all(d["crop_png"][:4] == b"\x89PNG" for d in decided)
        f = figures(store, run)
        assert (f["removed"], f["false_picks"]) == (report["removed"], report["false_picks"])
    finally:
        store.close()



def _controller_pid(out: Path) -> int | None:
    """The pid of the run's controller process (`cell.run.launch` names its entry and --out on its command line)."""
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"cell.run.controller.controller_process" in cmd and str(out / "controller").encode() in cmd:
            return int(d.name)
    return None


def _job_ends(path: Path) -> list[tuple[object, ...]]:
    try:
        db = sqlite3.connect(path, timeout=5.0)
        try:
            return list(db.execute("SELECT * FROM job_ends ORDER BY job_id"))
        finally:
            db.close()
    except sqlite3.Error:  # not made yet
        return []


@pytest.mark.skipif(not _CAN, reason=f"needs a network namespace: {_WHY}")
@pytest.mark.timeout(600)
def test_a_controller_killed_mid_run_leaves_every_committed_row_and_a_readable_ledger(tmp_path: Path) -> None:
    # a slow belt (fewer lines a second): the test is about the ledger, not whether a loaded host's vision keeps up
    out = tmp_path / "run"
    config = tmp_path / "cell.toml"
    config.write_text(f"[endpoint]\nport = {free_port()}\n")
    ledger = out / "ledger.sqlite"
    rings_before = set(Path("/dev/shm").glob("cell-jobs-*"))
    proc = subprocess.Popen([sys.executable, "-m", "cell.cli", "--config", str(config), "run", "--sim", "--realtime",
                             "--devices", "8", "--seed", "3", "--belt-speed", "0.15", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 300.0
        seen: list[tuple[object, ...]] = []
        while len(seen) < 2:  # two jobs have ended and are committed: another connection sees them
            if proc.poll() is not None:  # say what the run said: the reason is in its output
                said = proc.communicate()[0].decode(errors="replace")
                pytest.fail("the run ended before two jobs did:\n" + said[-4000:])
            assert time.monotonic() < deadline, "two jobs did not end in 300 s"
            time.sleep(0.2)
            seen = _job_ends(ledger)
        pid = _controller_pid(out)
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        text = proc.communicate(timeout=240.0)[0].decode(errors="replace")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, text[-3000:]
    assert "the report comes from the ledger alone" in text, text[-3000:]
    db = sqlite3.connect(ledger)
    assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    after = list(db.execute("SELECT * FROM job_ends ORDER BY job_id"))
    db.close()
    assert set(seen) <= set(after)
    report = json.loads((out / "report.json").read_text())
    assert report["controller"]["final_state"] == "lost"
    store = open_store(str(ledger))
    try:
        f = figures(store, report["run_id"])
    finally:
        store.close()
    assert f["jobs_ended"] == len(after) >= len(seen)
    assert (f["removed"], f["missed"], f["false_picks"]) == (report["removed"], report["missed"],
                                                             report["false_picks"])
    assert set(Path("/dev/shm").glob("cell-jobs-*")) <= rings_before  # the dead controller's ring is removed
