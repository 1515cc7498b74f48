"""The cyclic executive: fixed-period read → update → write, cycle-time logging, watchdog (DESIGN.md §4).

* :mod:`.executive`: :class:`Executive` (absolute deadlines, skipped periods counted, the watchdog) and the
  :class:`CycleTask` protocol it runs;
* :mod:`.clock`: the :class:`Clock` protocol, the wall clock (:class:`RealClock`), the simulated clock
  (:class:`SimClock`) and the lockstep clock whose hooks step the plant (:class:`LockstepClock`);
* :mod:`.cyclelog`: lateness and execution per cycle (:class:`CycleLog`), summaries, files;
* :mod:`.realtime`: SCHED_FIFO, CPU affinity, mlock, helper threads' priority, per-process CPU;
* :mod:`.plot`: the cycle log as plots (matplotlib; imported on its own).
"""

from cell.cyclic.clock import Clock, LockstepClock, RealClock, SimClock
from cell.cyclic.cyclelog import CycleLog, CycleSummary
from cell.cyclic.executive import CycleTask, Executive, ExecutiveSettings, ExecutiveStats

__all__ = ["Clock", "CycleLog", "CycleSummary", "CycleTask", "Executive", "ExecutiveSettings", "ExecutiveStats",
           "LockstepClock", "RealClock", "SimClock"]
