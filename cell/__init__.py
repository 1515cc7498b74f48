"""The WEEE battery-sorting cell: controller, vision worker and digital twin.

Packages, lowest layer first (DESIGN.md §2; decision 0018; ``tests/test_layering.py`` checks every import):
:mod:`cell.config` (settings), :mod:`cell.motion` (kinematics, pick moves, belt tracking), :mod:`cell.io`
(EtherCAT master and its fake sibling, the links between processes), :mod:`cell.cyclic` (the executive and
its clocks), :mod:`cell.states` (the pick cycle and the cycle task), :mod:`cell.vision_worker` (lines in, jobs
out), :mod:`cell.sim` (the twin); :mod:`cell.run` (one composition root per process) and :mod:`cell.bench`
(the benchmarks) above them; :mod:`cell.cli` (the ``cell`` command) on top.
"""

__version__ = "0.1.0"
