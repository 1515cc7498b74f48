"""The in-process EtherCAT network for the configured chain: a slave model per slave, and the fake bus over them."""

from __future__ import annotations

from collections.abc import Sequence

from cell.config.schema import CellConfig
from cell.io.ethercat.fake.drive_model import DriveModelParams
from cell.io.ethercat.fake.fake_bus import FakeBus
from cell.io.ethercat.fake.slave_models import DioSlave, DioWiring, DriveSlave, EncoderSlave, SlaveModel
from cell.io.ethercat.slaves import SlaveSpec, chain_specs


def drive_model_params(cfg: CellConfig) -> DriveModelParams:
    """The emulated drives' parameters from the drive configuration."""
    d = cfg.robot.drive
    return DriveModelParams(counts_per_motor_rev=d.counts_per_motor_rev,
                            max_motor_speed_rpm=d.max_motor_speed_rpm,
                            following_error_window_counts=d.following_error_window_counts)


def slave_models(cfg: CellConfig, specs: Sequence[SlaveSpec], drive_positions_counts: Sequence[int] = (),
                 belt_speed_mm_s: float = 0.0) -> list[SlaveModel]:
    """One model per slave of ``specs``: drives start at ``drive_positions_counts`` (default 0)."""
    models: list[SlaveModel] = []
    params = drive_model_params(cfg)
    drive_index = 0
    for spec in specs:
        if spec.kind == "el7_drive":
            start = drive_positions_counts[drive_index] if drive_index < len(drive_positions_counts) else 0
            models.append(DriveSlave(spec, params, start, serial=drive_index + 1))
            drive_index += 1
        elif spec.kind == "dio":
            e = cfg.ethercat
            models.append(DioSlave(spec, DioWiring(e.valve_output_bit, e.vacuum_input_bit,
                                                   e.valve_feedback_input_bit)))
        elif spec.kind == "encoder":
            models.append(EncoderSlave(spec, cfg.belt.encoder_counts_per_mm, belt_speed_mm_s))
        else:
            raise ValueError(f"no model for slave kind {spec.kind!r}")
    return models


def build_fake_bus(cfg: CellConfig, drive_positions_counts: Sequence[int] = (),
                   belt_speed_mm_s: float = 0.0, models: Sequence[SlaveModel] | None = None) -> FakeBus:
    """The in-process bus for the configured chain (models may be given to wire a mismatched network)."""
    specs = chain_specs(cfg)
    if models is None:
        models = slave_models(cfg, specs, drive_positions_counts, belt_speed_mm_s)
    return FakeBus(specs, models, cfg.cycle.period_s, cfg.cycle.bad_wkc_limit,
                   cfg.robot.drive.following_error_window_counts, watchdog_s=cfg.ethercat.watchdog_ms * 1e-3)
