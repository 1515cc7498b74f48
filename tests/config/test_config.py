"""Configuration: defaults, TOML loading, validation that reports every problem, derived limits."""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path

import pytest

from cell.cli import main
from cell.config import (
    DEFAULT_TOML,
    CellConfig,
    ConfigError,
    check_file,
    check_mapping,
    derive_joint_limits,
    load_config,
    to_toml,
)


def test_default_toml_holds_exactly_the_dataclass_defaults() -> None:
    assert load_config(DEFAULT_TOML) == CellConfig()


def test_written_configuration_reads_back_equal(tmp_path: Path) -> None:
    changed = dataclasses.replace(CellConfig(), belt=dataclasses.replace(CellConfig().belt, speed_mm_s=250.5))
    f = tmp_path / "line.toml"
    f.write_text(to_toml(changed))
    assert load_config(f) == changed
    assert load_config(f).belt.speed_mm_s == 250.5


def test_file_with_a_few_keys_keeps_the_defaults_for_the_rest(tmp_path: Path) -> None:
    f = tmp_path / "line.toml"
    f.write_text("[belt]\nspeed_mm_s = 200\n\n[robot.limits]\nvelocity_rad_s = 5.0\n")
    cfg = load_config(f)
    assert cfg.belt.speed_mm_s == 200.0 and isinstance(cfg.belt.speed_mm_s, float)
    assert cfg.robot.limits.velocity_rad_s == 5.0
    assert cfg.robot.geometry == CellConfig().robot.geometry


def test_check_reports_every_problem_at_once_with_its_key_path(tmp_path: Path) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(
        "[belt]\n"
        "speed_m_s = 0.35\n"          # wrong unit
        "widht_mm = 800\n"            # unknown key
        "[detector]\n"
        "binning = 2.5\n"             # not a whole number
        "line_rate_hz = -5\n"         # out of range
        "[robot.geometry]\n"
        "arm_angles_deg = [0, 120]\n"  # wrong length
        "[robot.limits]\n"
        "jerk_rad_s3 = 'fast'\n"      # wrong type
        "[trajectory]\n"
        "profile = 'bezier'\n"        # not a choice
        "[conveyor]\n"                # unknown table
        "x = 1\n"
    )
    _cfg, problems = check_file(f)
    paths = {p.path: p.message for p in problems}
    assert set(paths) == {
        "belt.speed_m_s", "belt.widht_mm", "detector.binning", "detector.line_rate_hz",
        "robot.geometry.arm_angles_deg", "robot.limits.jerk_rad_s3", "trajectory.profile", "conveyor",
    }
    assert "wrong unit" in paths["belt.speed_m_s"] and "belt.speed_mm_s" in paths["belt.speed_m_s"]
    assert "unknown key" in paths["belt.widht_mm"]
    assert "out of range" in paths["detector.line_rate_hz"]
    assert "whole number" in paths["detector.binning"]
    assert "expected 3 values" in paths["robot.geometry.arm_angles_deg"]
    assert "bezier" in paths["trajectory.profile"]
    with pytest.raises(ConfigError) as err:
        load_config(f)
    assert len(err.value.problems) == 8
    assert "8 problem(s)" in str(err.value)


def test_settings_that_contradict_each_other_are_reported() -> None:
    _, problems = check_mapping({"detector": {"he_threshold_kev": 5.0, "charge_cloud_um": 60.0},
                                 "robot": {"limits": {"position_min_rad": 2.0},
                                           "geometry": {"forearm_length_mm": 300.0}}})
    paths = {p.path for p in problems}
    assert paths == {"detector.he_threshold_kev", "detector.charge_cloud_um", "robot.limits.position_min_rad",
                     "robot.geometry.forearm_length_mm"}


def test_unreadable_or_broken_files_are_reported_not_raised(tmp_path: Path) -> None:
    _, problems = check_file(tmp_path / "missing.toml")
    assert len(problems) == 1 and "cannot read" in problems[0].message
    broken = tmp_path / "broken.toml"
    broken.write_text("[belt\nspeed_mm_s = 1\n")
    _, problems = check_file(broken)
    assert len(problems) == 1 and "not valid TOML" in problems[0].message and "line 1" in problems[0].message


def test_configuration_is_frozen() -> None:
    cfg = CellConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.belt.speed_mm_s = 1.0  # type: ignore[misc]


def test_default_joint_limits_do_not_exceed_what_the_motor_data_gives() -> None:
    cfg = CellConfig()
    d = derive_joint_limits(cfg.robot.drive, cfg.robot.mass, cfg.robot.geometry)
    lim = cfg.robot.limits
    assert lim.velocity_rad_s <= d.velocity_rad_s
    assert lim.acceleration_rad_s2 <= d.acceleration_rad_s2
    assert lim.jerk_rad_s3 <= d.jerk_rad_s3
    # ...and are the derived figures rounded down, not arbitrary lower numbers.
    assert lim.velocity_rad_s >= 0.95 * d.velocity_rad_s
    assert lim.acceleration_rad_s2 >= 0.95 * d.acceleration_rad_s2
    assert lim.jerk_rad_s3 >= 0.95 * d.jerk_rad_s3
    # 3000 rpm through 25:1 is 12.57 rad/s; the rotor alone reflects 0.56e-4 kg m² × 625.
    assert d.velocity_rad_s == pytest.approx(3000 / 60 * 2 * 3.141592653589793 / 25)
    assert d.rotor_reflected_kg_m2 == pytest.approx(0.035)


def test_heavier_payload_lowers_the_acceleration_limit() -> None:
    cfg = CellConfig()
    light = derive_joint_limits(cfg.robot.drive, cfg.robot.mass, cfg.robot.geometry)
    heavy = derive_joint_limits(cfg.robot.drive, dataclasses.replace(cfg.robot.mass, payload_kg=2.0),
                                cfg.robot.geometry)
    assert heavy.acceleration_rad_s2 < light.acceleration_rad_s2
    assert heavy.velocity_rad_s == light.velocity_rad_s


def test_cli_config_show_prints_a_file_that_reads_back(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "show"]) == 0
    out = capsys.readouterr().out
    assert "[robot.geometry]" in out and "forearm_length_mm = 820.0" in out
    cfg, problems = check_mapping(tomllib.loads(out))
    assert not problems and cfg == CellConfig()


def test_cli_config_check_lists_problems_and_fails(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = tmp_path / "good.toml"
    good.write_text("[belt]\nspeed_mm_s = 300.0\n")
    assert main(["config", "check", str(good)]) == 0
    assert "ok" in capsys.readouterr().out
    bad = tmp_path / "bad.toml"
    bad.write_text("[belt]\nspeed_m_s = 0.3\n[cycle]\nperiod_ns = 10\n")
    assert main(["config", "check", str(bad)]) == 1
    out = capsys.readouterr().out
    assert "2 problem(s)" in out and "belt.speed_m_s" in out and "cycle.period_ns" in out


def test_cli_refuses_a_bad_config_file_with_its_problems(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[belt]\nspeed_mm_s = -1\n")
    assert main(["--config", str(bad), "config", "show"]) == 2
    assert "belt.speed_mm_s" in capsys.readouterr().err


def test_cli_bench_motion_prints_a_table_and_one_json_object(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "motion", "--json", "--points", "20000"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    figures = json.loads(lines[-1])
    for key in ("ik_points_per_s", "fk_points_per_s", "plan_check_ms", "ratio_default", "ratio_paper_spline"):
        assert isinstance(figures[key], float) and figures[key] > 0.0
    assert figures["pick_ok"] is True
    assert any("ratio, default move" in line for line in lines)
