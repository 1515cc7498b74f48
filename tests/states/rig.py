"""The scenario tests' rig is the cell's own lockstep wiring."""

from cell.run.lockstep import LockstepCell as Rig

__all__ = ["Rig"]
