"""The pick cycle: the state machine and the jobs around it, and the controller's cycle task that runs it.

``names`` (the states, which the HMI imports too), ``machine`` (the graph and its tick handlers), ``scheduler``
(which job next, and whether a pick can be served), ``ledger`` (how every job ended), ``commands`` (what an
operator command asks), ``planner`` (moves planned away from the beat) and ``controller`` (bus in, tick, bus
out). The belt tracking and the belt-matched moves are :mod:`cell.motion`'s.

Nothing is imported here, so that importing :mod:`cell.states.names` stays light.
"""
