"""The benchmarks (`cell bench NAME`): each measures one target and returns its figures.

One module per benchmark, each with the same two functions: ``figures(cfg, options)`` runs it and returns
its figures (a JSON-serialisable dict: what ``--json`` prints), ``format_table(figures)`` the table it
prints. :data:`BENCHES` names them; a benchmark's module is imported only when it runs (torch, MuJoCo and
SOEM are slow to load), so the registry costs nothing to the commands that do not use it. :func:`run` is
`cell bench NAME`: the table, then with ``--json`` one JSON object on the last line.

A benchmark that cannot run here (no rights to make the emulated network) raises :class:`BenchUnavailableError`
with the reason; `cell bench` prints it and exits with 2.
"""

from __future__ import annotations

import importlib
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TextIO

from cell.config.schema import CellConfig
from cell.vision_worker.blind import ReservedSeedError

__all__ = ["BENCHES", "BenchOptions", "BenchUnavailableError", "Benchmark", "run"]

Figures = dict[str, Any]


@dataclass(frozen=True)
class BenchOptions:
    """What `cell bench` was asked; each benchmark reads the options it has and ignores the others."""

    points: int = 1_000_000  # motion: points for the kinematics
    seconds: float = 60.0  # bus, cycle: how long to run in real time
    devices: int | None = None  # vision (default 30), e2e (default 20): devices on the twin's belt
    seed: int = 77  # vision: the belt's seed
    config_path: str | None = None  # the configuration file the processes a benchmark starts are given
    robots: tuple[int, ...] = ()  # e2e: the robot counts of the lines to measure (empty: the configuration's)


class BenchUnavailableError(RuntimeError):
    """The benchmark cannot run on this machine; the message says why (it follows ``cell bench NAME``)."""


@dataclass(frozen=True)
class Benchmark:
    """One entry of the registry: the module that holds the benchmark, imported when it runs."""

    module: str

    def load(self) -> tuple[Callable[[CellConfig, BenchOptions], Figures], Callable[[Figures], str]]:
        """The benchmark's ``figures`` and ``format_table`` functions."""
        m = importlib.import_module(self.module)
        return m.figures, m.format_table


BENCHES: dict[str, Benchmark] = {
    "host": Benchmark("cell.bench.host"),
    "motion": Benchmark("cell.bench.motion"),
    "bus": Benchmark("cell.bench.bus"),
    "cycle": Benchmark("cell.bench.cycle"),
    "pick": Benchmark("cell.bench.pick"),
    "xray": Benchmark("cell.bench.xray"),
    "vision-models": Benchmark("cell.bench.vision_models"),
    "vision": Benchmark("cell.bench.vision"),
    "e2e": Benchmark("cell.bench.e2e"),
}


def run(name: str, cfg: CellConfig, options: BenchOptions, *, json_line: bool = False,
        out: TextIO | None = None, err: TextIO | None = None) -> int:
    """`cell bench NAME`: run the benchmark, print its table to ``out`` (stdout) and, with ``json_line``,
    its figures as one JSON object on the last line; returns the exit status (2: no such benchmark, it
    cannot run here, or its belt's seed is reserved for the blind evaluation, said on ``err``)."""
    out = out or sys.stdout
    err = err or sys.stderr
    bench = BENCHES.get(name)
    if bench is None:
        print(f"unknown benchmark {name!r}", file=err)
        return 2
    figures_of, format_table = bench.load()
    try:
        figures = figures_of(cfg, options)
    except BenchUnavailableError as why:
        print(f"cell bench {name} {why}", file=err)
        return 2
    except ReservedSeedError as why:  # a belt of a seed reserved for the blind evaluation (decision 0019)
        print(f"cell bench {name}: {why}", file=err)
        return 2
    print(format_table(figures), file=out)
    if json_line:
        print(json.dumps(figures), file=out)
    return 0
