"""`cell.run.launch`: a process's function in a process of its own, its typed options on stdin."""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass
from pathlib import Path

from cell.config.schema import CellConfig
from cell.run import launch


@dataclass(frozen=True)
class _Options:
    status: int = 0
    label: str = "x"
    sleep_s: float = 0.0


def _entry(cfg: CellConfig, opts: _Options) -> int:
    print(f"period {cfg.cycle.period_ns} label {opts.label}", flush=True)
    time.sleep(opts.sleep_s)
    return opts.status


def test_the_child_runs_the_entry_with_the_configuration_and_options_and_exits_with_its_status(
        tmp_path: Path) -> None:
    log = tmp_path / "child.log"
    with log.open("wb") as out:
        proc = launch.start(_entry, CellConfig(), _Options(status=3, label="twin"), log=out)
    assert proc.wait(60) == 3
    assert f"period {CellConfig().cycle.period_ns} label twin" in log.read_text()
    assert list(map(str, proc.args))[-5:] == [f"{__name__}._entry", "--status", "3", "--label", "twin"]


def test_sigterm_stops_the_child_cleanly_with_128_plus_the_signal(tmp_path: Path) -> None:
    log = tmp_path / "child.log"
    with log.open("wb") as out:
        proc = launch.start(_entry, CellConfig(), _Options(sleep_s=60.0), log=out)
    deadline = time.monotonic() + 60
    while "label" not in log.read_text() and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.terminate()
    assert proc.wait(30) == 128 + signal.SIGTERM


def test_describe_names_the_options_that_differ_from_their_defaults() -> None:
    assert launch.describe(_Options(status=2, sleep_s=0.0)) == ["--status", "2"]
    assert launch.describe("not a dataclass") == []
