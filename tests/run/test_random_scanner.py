"""Training scanners drawn for transfer: inside their ranges, valid configurations, reproducible."""

from __future__ import annotations

import numpy as np

from cell.config import CellConfig
from cell.config.loader import check_mapping, to_mapping
from cell.run.dataset import BELT_RANGES, SCANNER_RANGES, random_scanner


def test_a_drawn_scanner_is_a_valid_configuration_inside_the_ranges_and_the_seed_fixes_it() -> None:
    fans = 0
    for seed in range(40):
        cfg = random_scanner(CellConfig(), np.random.default_rng([seed, 7]))
        assert check_mapping(to_mapping(cfg))[1] == []
        for key, (lo, hi) in SCANNER_RANGES.items():
            assert lo <= getattr(cfg.detector, key) <= hi, key
        for key, (lo, hi) in BELT_RANGES.items():
            assert lo <= getattr(cfg.belt, key) <= hi, key
        assert cfg.detector.source_height_mm < cfg.detector.source_detector_mm
        fans += cfg.detector.fan_beam
        assert cfg.robot == CellConfig().robot and cfg.vision == CellConfig().vision   # only the scanner
    assert 24 <= fans <= 38                                                          # 80 % of 40
    one = random_scanner(CellConfig(), np.random.default_rng([5, 7]))
    assert one == random_scanner(CellConfig(), np.random.default_rng([5, 7]))
    assert one != random_scanner(CellConfig(), np.random.default_rng([6, 7]))
