"""A second run never takes down the emulated network another run is using."""

from __future__ import annotations

import os
import uuid

import pytest

from cell.sim.ethercat.netns import EmulatedNetwork, NetworkInUseError, _claim, can_make_networks


def test_a_claimed_network_is_refused_to_a_second_claimant_naming_the_holder() -> None:
    name = f"cell-test-{uuid.uuid4().hex[:8]}"
    fd = _claim(name, 0.0)
    try:
        with pytest.raises(NetworkInUseError, match=f"pid {os.getpid()}"):
            _claim(name, 0.2)
    finally:
        os.close(fd)
    os.close(_claim(name, 0.0))  # released: free again


_CAN, _WHY = can_make_networks()


@pytest.mark.skipif(not _CAN, reason=_WHY)
def test_a_second_emulated_network_of_the_same_name_leaves_the_first_running_and_nothing_behind() -> None:
    with EmulatedNetwork() as first:
        refused = EmulatedNetwork()
        with pytest.raises(NetworkInUseError), refused:
            pass
        assert first.send(cmd="status")["ok"]
        assert refused._tmp == ""  # the refused one made no folder (a leaked /tmp/cell-emu-* per run)
    assert first._tmp == ""
