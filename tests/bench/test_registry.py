"""`cell bench NAME`: one registry, one module per benchmark, each with its figures and its table."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import pytest

from cell.bench import BENCHES, BenchOptions, BenchUnavailableError, run
from cell.config.schema import CellConfig


def test_every_benchmark_has_its_figures_and_its_table() -> None:
    assert list(BENCHES) == ["host", "motion", "bus", "cycle", "pick", "xray", "vision-models", "vision", "e2e"]
    for bench in BENCHES.values():
        figures, table = bench.load()
        assert callable(figures) and callable(table)


def test_the_e2e_table_is_the_one_the_command_printed_before() -> None:
    from cell.bench.e2e import format_table

    row = {"belt_speed_m_s": 0.35, "spacing_mm": 300.0, "battery_devices": 14, "removed": 14, "false_picks": 0}
    e2e = {"runs": [row], "max_belt_speed_m_s": 0.35, "min_spacing_mm": None, "devices": 20}
    assert format_table(e2e) == ("\nend to end, lockstep (removal must stay at 100 %)\n"
                                 "  belt 0.35 m/s  spacing   300 mm  removed 14/14  false picks 0\n"
                                 "largest belt speed at 100 %: 0.35 m/s; smallest spacing at 0.35 m/s: None mm "
                                 "(20 devices per run)")


def test_the_e2e_table_of_several_lines_gives_each_count_s_limits_and_its_plot(tmp_path: Path) -> None:
    from cell.bench.e2e import format_table, plot_lines

    def line(robots: int, speed: float, spacing: float) -> dict[str, Any]:
        row = {"robots": robots, "belt_speed_m_s": 0.35, "spacing_mm": 300.0, "battery_devices": 14,
               "removed": 14, "false_picks": 0}
        return {"robots": robots, "runs": [row], "max_belt_speed_m_s": speed, "min_spacing_mm": spacing,
                "devices": 20}

    lines = [line(1, 0.5, 180.0), line(2, 0.85, 120.0)]
    png = plot_lines(lines, tmp_path / "e2e.png")
    assert Path(png).stat().st_size > 5_000
    text = format_table({"lines": lines, "devices": 20, "plot": png})
    assert "1 robot(s):" in text and "2 robot(s):" in text and text.endswith(f"plot: {png}")
    limits = [t for t in text.splitlines() if t.strip().startswith(("1 ", "2 ")) and "m/s" in t and "mm" in t]
    assert [t.split()[:3] for t in limits] == [["1", "0.5", "m/s"], ["2", "0.85", "m/s"]]


def test_the_vision_models_table_puts_the_target_on_the_sum() -> None:
    from cell.bench.vision_models import format_table

    text = format_table({"torch_ms": 700.0, "onnx_ms": 70.0, "verifier_ms": 60.0, "onnx_with_verifier_ms": 130.0})
    assert text.splitlines()[-1] == "ONNX + verifier  130.0 ms   (target <= 150 ms: met)"
    assert "(16 detections of a window, torch)" in text


def test_run_prints_the_table_then_the_json_last(monkeypatch: pytest.MonkeyPatch) -> None:
    import cell.bench.pick as pick

    monkeypatch.setattr(pick, "figures", lambda cfg, options: {"seen": options.devices})
    monkeypatch.setattr(pick, "format_table", lambda f: f"table {f['seen']}")
    out = io.StringIO()
    assert run("pick", CellConfig(), BenchOptions(devices=3), json_line=True, out=out) == 0
    assert out.getvalue().splitlines() == ["table 3", json.dumps({"seen": 3})]


def test_a_benchmark_that_cannot_run_here_says_why_and_exits_2(monkeypatch: pytest.MonkeyPatch) -> None:
    import cell.bench.bus as bus

    def refuse(cfg: CellConfig, options: BenchOptions) -> dict[str, Any]:
        raise BenchUnavailableError("needs root")

    monkeypatch.setattr(bus, "figures", refuse)
    out, err = io.StringIO(), io.StringIO()
    assert run("bus", CellConfig(), BenchOptions(), out=out, err=err) == 2
    assert err.getvalue() == "cell bench bus needs root\n" and out.getvalue() == ""
    assert run("nothing", CellConfig(), BenchOptions(), out=out, err=err) == 2
