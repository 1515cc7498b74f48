"""Composition roots: where the parts of each process are put together (DESIGN.md §2).

:mod:`cell.run.assemble` builds the controller (the one place that does); :mod:`cell.run.controller` is
`cell run` for a plant. These modules may import every package below them; only a simulated run's root
imports :mod:`cell.sim`, and never the plant's.
"""
