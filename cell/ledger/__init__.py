"""The device ledger: every device the cell decided on and how every job ended, in a database.

A plant needs the evidence after a fire in the shredder: which device, when, which battery class, picked
or why not. The vision worker writes one ``devices`` row per device it decided on (with an X-ray crop),
the controller one ``job_ends`` row per job and one ``commands`` row per operator command, each through a
:class:`LedgerWriter` — a thread that commits in batches and never makes the cycle wait. The store is an
SQLite file (WAL) in the run's directory, or a PostgreSQL server that several cells share
(``[ledger] url``). :mod:`cell.ledger.query` reads it back (`cell ledger`); the simulated cell's report is
computed from it.
"""

from cell.ledger.query import figures, latest_run, runs
from cell.ledger.store import LedgerError, Store, ledger_location, open_store
from cell.ledger.writer import Follower, LedgerWriter

__all__ = ["Follower", "LedgerError", "LedgerWriter", "Store", "figures", "latest_run", "ledger_location",
           "open_store", "runs"]
