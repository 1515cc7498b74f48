"""Start a process's function in a process of its own, with typed options instead of command-line strings
(decision 0017).

:func:`start` runs ``entry(cfg, options)`` in a fresh interpreter (``python -m cell.run.launch``): the entry
is named by module and qualified name, and it, the configuration and the options (frozen dataclasses) are
pickled to the child's stdin. The child installs the same clean stop on SIGINT and SIGTERM as the ``cell``
command (:mod:`cell.run.shutdown`) and exits with the entry's status, or 128 + the signal's number. What
the caller gets back is a :class:`subprocess.Popen` in a session of its own with its output in ``log``:
``poll``, ``terminate``, ``pid`` and the CPU meter work as for any child, and a ``prefix`` (``ip netns exec
NS``) runs it inside a network namespace, which a :mod:`multiprocessing` child cannot be started in.

The entry is the same function the command calls after parsing its arguments (`cell plant twin` and
:func:`cell.run.plant.twin_process`), so a plant engineer's command and the simulated cell's process run
the same code; mypy checks the options at the call of :func:`start`. The child's command line names the
entry and the options that differ from their defaults (:func:`describe`), so ``ps`` tells the processes
apart; it is a label, never read back.
"""

from __future__ import annotations

import importlib
import pickle
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import fields, is_dataclass
from typing import IO, Any, TypeVar

from cell.config.schema import CellConfig

O = TypeVar("O")


def start(entry: Callable[[CellConfig, O], int], cfg: CellConfig, options: O, *, log: IO[bytes],
          prefix: Sequence[str] = ()) -> subprocess.Popen[bytes]:
    """``entry(cfg, options)`` in a new process (its own session; stdout and stderr to ``log``, which the
    child keeps its own descriptor of); returns once the child has its arguments."""
    payload = pickle.dumps((entry.__module__, entry.__qualname__, cfg, options))
    argv = [*prefix, sys.executable, "-m", "cell.run.launch", f"{entry.__module__}.{entry.__qualname__}",
            *describe(options)]
    proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    assert proc.stdin is not None
    try:
        proc.stdin.write(payload)
        proc.stdin.close()
    except BrokenPipeError:  # the child is gone already: its exit status says why
        pass
    return proc


def describe(options: object) -> list[str]:
    """The options that differ from their defaults as ``--name value`` (``--name`` for a true flag): what
    the child's command line shows in ``ps`` and ``/proc`` to say which process it is. The child reads
    nothing of it (its options come on stdin); nested and other values are left out."""
    if not is_dataclass(options):
        return []
    out: list[str] = []
    for f in fields(options):
        value = getattr(options, f.name)
        if value is None or value is False or value == f.default or not isinstance(value, (str, int, float)):
            continue
        out += [f"--{f.name.replace('_', '-')}"] + ([] if value is True else [str(value)])
    return out


def _resolve(module: str, qualname: str) -> Callable[[CellConfig, Any], int]:
    target: Any = importlib.import_module(module)
    for part in qualname.split("."):
        target = getattr(target, part)
    return target  # type: ignore[no-any-return]


def main() -> int:
    """The child's side: read the entry and its arguments from stdin, run it, return its exit status."""
    from cell.run.shutdown import StopRequested, stop_on_signals

    module, qualname, cfg, options = pickle.load(sys.stdin.buffer)
    stop_on_signals()
    try:
        return _resolve(module, qualname)(cfg, options)
    except StopRequested as stop:
        print(f"{qualname}: {stop}; everything it started is stopped", file=sys.stderr)
        return stop.exit_status


if __name__ == "__main__":
    raise SystemExit(main())
