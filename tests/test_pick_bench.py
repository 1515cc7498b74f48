"""`cell bench pick` times the phases of real picks on the lockstep rig."""

from __future__ import annotations

import json
import subprocess
import sys

from cell.bench.pick import PICK_STATES, pick_phases
from cell.config.schema import CellConfig


def test_the_phases_of_every_pick_add_up_to_its_cycle() -> None:
    r = pick_phases(CellConfig(), 350.0, devices=4)
    assert r["picked"] == 4 and r["missed"] == {}
    assert set(r["phase_ms"]) == set(PICK_STATES)
    for moving in ("approach", "grip", "place"):
        assert r["phase_ms"][moving] > 20.0
    assert r["phase_ms"]["lift"] < 5.0  # blended into the place move (decision 0030)
    for move in ("approach", "place"):  # timed to a limit: the one that bounds it is named, near its share
        assert r["bounds"][move]["moves"] == 4 and 0.9 < r["bounds"][move]["share_of_limit"] <= 1.0
    assert abs(r["cycle_ms"] - sum(r["phase_ms"].values())) < 1e-9
    assert 300.0 < r["cycle_ms"] < 3000.0


def test_a_pick_on_a_faster_belt_is_still_made() -> None:
    r = pick_phases(CellConfig(), 700.0, devices=3, pitch_mm=900.0)
    assert r["picked"] == 3, r["missed"]


def test_cell_bench_pick_prints_a_table_and_its_json_last() -> None:
    out = subprocess.run([sys.executable, "-m", "cell.cli", "bench", "pick", "--json"], capture_output=True, text=True,
                         timeout=300, check=True).stdout.strip().splitlines()
    figures = json.loads(out[-1])
    assert "cycle" in out[2] and figures["cycle_ms"] > 0 and len(figures["runs"]) == 2
    assert figures["before_cycle_ms"] > figures["cycle_ms"]  # the pick before #19, measured in the same run
    assert any(line.startswith("approach bound by joint") for line in out)
