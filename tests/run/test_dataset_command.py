"""`cell dataset make`'s options that shape the hard negatives: refused where they cannot apply."""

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
