"""Shared fixtures: the default configuration and the geometry it describes."""

from __future__ import annotations

import os

import pytest

from cell.config import CellConfig
from cell.motion.kinematics import DeltaGeometry
from cell.motion.pick import MotionSettings


@pytest.fixture(scope="session")
def cfg() -> CellConfig:
    return CellConfig()


@pytest.fixture(scope="session")
def geometry(cfg: CellConfig) -> DeltaGeometry:
    return DeltaGeometry.from_config(cfg.robot.geometry)


@pytest.fixture(scope="session")
def settings(cfg: CellConfig) -> MotionSettings:
    return MotionSettings.from_config(cfg)


@pytest.fixture
def onnx_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    """The ONNX exports of the shipped models go to a folder of this test session (unless CELL_CACHE is set)."""
    os.environ.setdefault("CELL_CACHE", str(tmp_path_factory.mktemp("onnx-cache")))
