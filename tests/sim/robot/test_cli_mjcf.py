"""``cell sim mjcf`` writes the twin's MJCF for use in other tools."""

from __future__ import annotations

from pathlib import Path

import mujoco

from cell.cli import main


def test_cell_sim_mjcf_writes_a_file_mujoco_compiles_with_the_asked_number_of_devices(tmp_path: Path) -> None:
    out = tmp_path / "cell.xml"
    assert main(["sim", "mjcf", "--out", str(out), "--devices", "4", "--seed", "3"]) == 0
    model = mujoco.MjModel.from_xml_string(out.read_text())
    assert sum(model.body(i).name.startswith("device") for i in range(model.nbody)) == 4
    assert main(["sim", "mjcf", "--out", str(out)]) == 0
    assert mujoco.MjModel.from_xml_string(out.read_text()).neq == 6  # the loop closures only
