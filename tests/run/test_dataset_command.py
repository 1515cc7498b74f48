"""`cell dataset make`'s options that shape the hard negatives and the belt's layout: refused where they
cannot apply."""

from __future__ import annotations

from pathlib import Path

import pytest

from cell.config import CellConfig
from cell.run.dataset import make_command


@pytest.mark.parametrize(("variety", "share"), [(False, 0.5), (True, 1.5), (True, -0.1)])
def test_an_empty_share_without_the_harder_belt_or_outside_0_to_1_is_refused_before_anything_is_written(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], variety: bool, share: float) -> None:
    out = tmp_path / "ds"
    assert make_command(CellConfig(), 3, 11, str(out), variety=variety, empty_share=share) == 2
    assert not out.exists()
    assert "cell dataset make:" in capsys.readouterr().err


@pytest.mark.parametrize(("touching", "overlap"), [(0.6, 0.6), (0.0, -0.1), (0.0, 1.5)])
def test_touching_and_overlap_shares_that_are_no_shares_are_refused_by_every_command_that_makes_a_belt(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], touching: float, overlap: float) -> None:
    from cell.cli import main

    out = tmp_path / "ds"
    assert make_command(CellConfig(), 3, 11, str(out), touching=touching, overlap=overlap) == 2
    shares = ["--touching", str(touching), "--overlap", str(overlap)]
    assert main(["run", "--sim", "--lockstep", "--devices", "3", *shares, "--out", str(tmp_path / "r")]) == 2
    assert main(["plant", "twin", "--devices", "3", *shares, "--control", str(tmp_path / "c.sock")]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    err = capsys.readouterr().err
    assert "cell dataset make: layout:" in err and err.count("are not shares") == 2
