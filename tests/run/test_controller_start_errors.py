"""`cell run --iface` refuses to start, with one clear line and exit status 2, where a plant cannot run it:
no such interface, no rights to raw sockets, a network that does not match ``[ethercat].chain``."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from cell.sim.ethercat.netns import MASTER_IF, EmulatedNetwork, can_make_networks

_CAN, _WHY = can_make_networks()
ROOT = Path(__file__).resolve().parents[2]


def _cell_run(*args: str, config: Path | None = None, prefix: tuple[str, ...] = ()
              ) -> subprocess.CompletedProcess[str]:
    cmd = [*prefix, sys.executable, "-m", "cell.cli", *(("--config", str(config)) if config else ()), "run", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT, check=False)


def test_a_missing_interface_is_refused_with_exit_2_naming_it() -> None:
    r = _cell_run("--iface", "nosuchif0", "--jobs", f"cell-jobs-test-{os.getpid()}", "--out", "/tmp/cell-nosuchif")
    assert r.returncode == 2, r.stderr
    assert "no network interface 'nosuchif0'" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("setpriv") is None,
                    reason="needs root and util-linux's setpriv to drop CAP_NET_RAW")
def test_no_rights_to_raw_sockets_is_refused_with_exit_2(tmp_path: Path) -> None:
    # root without CAP_NET_RAW (as in a container that dropped it): being root is not enough
    r = _cell_run("--iface", "lo", "--jobs", f"cell-jobs-test-{os.getpid()}", "--out", str(tmp_path / "out"),
                  prefix=("setpriv", "--bounding-set=-net_raw", "--inh-caps=-net_raw", "--"))
    assert r.returncode == 2, r.stderr
    assert "no rights to raw sockets" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.skipif(not _CAN, reason=_WHY)
def test_a_network_that_does_not_match_the_chain_is_refused_naming_each_mismatch(tmp_path: Path) -> None:
    emulated = tmp_path / "emulated.toml"  # the network has no encoder terminal where the cell expects one
    emulated.write_text('[ethercat]\nchain = ["el7_drive", "el7_drive", "el7_drive", "dio"]\n')
    with EmulatedNetwork(config_path=str(emulated), claim_wait_s=120.0):
        r = _cell_run("--iface", MASTER_IF, "--jobs", f"cell-jobs-test-{os.getpid()}", "--out",
                      str(tmp_path / "out"))
    assert r.returncode == 2, r.stderr
    assert "does not match [ethercat].chain" in r.stderr and "Traceback" not in r.stderr
    assert "5" in r.stderr  # the missing fifth slave is named
