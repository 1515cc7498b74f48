"""Loading, validating and printing the configuration.

A file only needs the keys it changes: everything it leaves out keeps the default. Validation never
stops at the first problem: :func:`check_mapping` returns every problem with its key path, and
:func:`load_config` raises one :class:`ConfigError` that lists them all.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cell.config.schema import CellConfig

DEFAULT_TOML = Path(__file__).with_name("default.toml")

# Unit suffixes a key may end in; used to tell "wrong unit" from "unknown key".
_UNITS = (
    "mm_s", "m_s", "mm_s2", "m_s2", "rad_s", "rad_s2", "rad_s3", "deg_s", "kg_m2", "kg_cm2", "kg_mm2",
    "mm", "cm", "m", "um", "s", "ms", "us", "ns", "hz", "khz", "kev", "ev", "kv", "w", "kw", "kg", "g",
    "deg", "rad", "rpm", "nm", "counts", "px",
)
_UNIT_RE = re.compile(r"^(?P<stem>.+?)_(?P<unit>" + "|".join(sorted(_UNITS, key=len, reverse=True)) + r")$")


@dataclass(frozen=True)
class ConfigProblem:
    """One problem found in a configuration: where (dotted key path) and what."""

    path: str
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.message}"


class ConfigError(ValueError):
    """A configuration that cannot be used; ``problems`` lists every reason at once."""

    def __init__(self, source: str, problems: list[ConfigProblem]) -> None:
        self.source = source
        self.problems = problems
        lines = "\n".join(f"  - {p}" for p in problems)
        super().__init__(f"{source}: {len(problems)} problem(s) in the configuration:\n{lines}")


def _split_unit(key: str) -> tuple[str, str | None]:
    m = _UNIT_RE.match(key)
    if m is None:
        return key, None
    return m.group("stem"), m.group("unit")


def _type_hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _is_dataclass_type(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _table_list_type(tp: Any) -> Any:
    """The element type of ``tuple[SomeDataclass, ...]`` (an array of tables in TOML), else None."""
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis and _is_dataclass_type(args[0]):
            return args[0]
    return None


def _check_scalar(path: str, value: Any, tp: Any, meta: Mapping[str, Any],
                  problems: list[ConfigProblem]) -> Any:
    """Return the value converted to ``tp``, or None after recording a problem."""
    if tp is bool:
        if not isinstance(value, bool):
            problems.append(ConfigProblem(path, f"expected true or false, got {value!r}"))
            return None
        return value
    if tp is str:
        if not isinstance(value, str):
            problems.append(ConfigProblem(path, f"expected a string, got {value!r}"))
            return None
        choices = meta.get("choices") or ()
        if choices and value not in choices:
            problems.append(ConfigProblem(path, f"{value!r} is not one of {', '.join(choices)}"))
            return None
        return value
    if tp in (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            problems.append(ConfigProblem(path, f"expected a number, got {value!r}"))
            return None
        if tp is int and not isinstance(value, int):
            problems.append(ConfigProblem(path, f"expected a whole number, got {value!r}"))
            return None
        if not math.isfinite(value):
            problems.append(ConfigProblem(path, f"expected a finite number, got {value!r}"))
            return None
        lo, hi = meta.get("lo"), meta.get("hi")
        if lo is not None and (value < lo or (meta.get("lo_open") and value == lo)):
            rel = ">" if meta.get("lo_open") else ">="
            problems.append(ConfigProblem(path, f"{value!r} is out of range: must be {rel} {lo}"))
            return None
        if hi is not None and value > hi:
            problems.append(ConfigProblem(path, f"{value!r} is out of range: must be <= {hi}"))
            return None
        return tp(value)
    raise TypeError(f"unsupported setting type {tp!r} at {path}")  # a schema bug, not a user's


def _check_value(path: str, value: Any, tp: Any, meta: Mapping[str, Any],
                 problems: list[ConfigProblem]) -> Any:
    origin = typing.get_origin(tp)
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            if not isinstance(value, (list, tuple)):
                problems.append(ConfigProblem(path, f"expected a list, got {value!r}"))
                return None
            args = (args[0],) * len(value)
        if not isinstance(value, (list, tuple)):
            problems.append(ConfigProblem(path, f"expected a list of {len(args)} numbers, got {value!r}"))
            return None
        if len(value) != len(args):
            problems.append(ConfigProblem(path, f"expected {len(args)} values, got {len(value)}"))
            return None
        before = len(problems)
        items = [_check_scalar(f"{path}[{i}]", v, a, meta, problems) for i, (v, a) in
                 enumerate(zip(value, args, strict=True))]
        return None if len(problems) > before else tuple(items)
    if isinstance(tp, types.UnionType):
        raise TypeError(f"unions are not supported in the schema ({path})")
    return _check_scalar(path, value, tp, meta, problems)


def _build(cls: type, data: Mapping[str, Any], prefix: str, problems: list[ConfigProblem]) -> Any:
    hints = _type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {}
    by_stem: dict[str, str] = {}
    for name in fields:
        stem, unit = _split_unit(name)
        if unit is not None:
            by_stem[stem] = name
    for key, value in data.items():
        path = f"{prefix}{key}"
        if key not in fields:
            stem, unit = _split_unit(key)
            if unit is not None and stem in by_stem:
                problems.append(ConfigProblem(
                    path, f"wrong unit: this setting is '{prefix}{by_stem[stem]}' "
                          f"(unit {_split_unit(by_stem[stem])[1]}, not {unit})"))
            else:
                known = ", ".join(sorted(fields))
                problems.append(ConfigProblem(path, f"unknown key (known here: {known})"))
            continue
        f = fields[key]
        tp = hints[key]
        if _is_dataclass_type(tp):
            if not isinstance(value, Mapping):
                problems.append(ConfigProblem(path, f"expected a table [{path}], got {value!r}"))
                continue
            kwargs[key] = _build(tp, value, f"{path}.", problems)
        elif (item_type := _table_list_type(tp)) is not None:
            if not isinstance(value, list) or not all(isinstance(v, Mapping) for v in value):
                problems.append(ConfigProblem(path, f"expected tables [[{path}]], got {value!r}"))
                continue
            kwargs[key] = tuple(_build(item_type, v, f"{path}[{i}].", problems) for i, v in enumerate(value))
        else:
            checked = _check_value(path, value, tp, f.metadata, problems)
            if checked is not None:
                kwargs[key] = checked
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:  # a __post_init__ that rejects a combination
        problems.append(ConfigProblem(prefix.rstrip(".") or "<root>", str(exc)))
        return cls()


def _cross_checks(cfg: CellConfig, problems: list[ConfigProblem]) -> None:
    """Checks that involve more than one setting."""
    d = cfg.detector
    if d.he_threshold_kev <= d.te_threshold_kev:
        problems.append(ConfigProblem("detector.he_threshold_kev",
                                      "must be above detector.te_threshold_kev"))
    if d.he_threshold_kev >= d.tube_voltage_kv:
        problems.append(ConfigProblem("detector.he_threshold_kev",
                                      "must be below the tube voltage (no photon reaches it)"))
    if 2.0 * d.charge_cloud_um / 1000.0 >= d.native_pixel_mm:
        problems.append(ConfigProblem("detector.charge_cloud_um", "must be below half detector.native_pixel_mm"))
    if d.fan_beam and d.source_height_mm >= d.source_detector_mm:
        problems.append(ConfigProblem("detector.source_height_mm",
                                      "must be below detector.source_detector_mm (the detector is under the belt)"))
    lim = cfg.robot.limits
    if lim.position_min_rad >= lim.position_max_rad:
        problems.append(ConfigProblem("robot.limits.position_min_rad", "must be below position_max_rad"))
    x0, x1 = cfg.layout.pick_window_x_mm
    if x0 >= x1:
        problems.append(ConfigProblem("layout.pick_window_x_mm", "the first value must be below the second"))
    g = cfg.robot.geometry
    reach = g.base_radius_mm - g.platform_radius_mm + g.arm_length_mm
    if g.forearm_length_mm <= reach:
        problems.append(ConfigProblem(
            "robot.geometry.forearm_length_mm",
            f"must exceed R - r + l = {reach:g} mm, or the platform cannot hang below the base at θ = 0"))


def _line_checks(cfg: CellConfig, data: Mapping[str, Any], problems: list[ConfigProblem]) -> None:
    """The line's layout and wiring (:func:`cell.config.line.line_problems`), and no robot placed twice."""
    from cell.config.line import line_problems

    layout = data.get("layout", {})
    if cfg.line.robots and isinstance(layout, Mapping):
        first = cfg.line.robots[0]
        for key, theirs in (("robot_x_mm", first.x_mm), ("robot_y_mm", first.y_mm),
                            ("bin_robot_mm", first.bin_robot_mm)):
            if key in layout and getattr(cfg.layout, key) != theirs:
                problems.append(ConfigProblem(f"layout.{key}", f"[[line.robots]] places the robots and their bins: "
                                                               f"leave it out of [layout] (it says {layout[key]}, "
                                                               f"the first robot {theirs})"))
    # a one-robot configuration may describe any chain (an emulated network that is wrong on purpose, a bus
    # scan): the controller refuses one it cannot run at start-up; a line's chain must hold its robots' slaves
    problems.extend(ConfigProblem(path, message)
                    for path, message in line_problems(cfg, chain=bool(cfg.line.robots)))


def _first_robot_in_layout(cfg: CellConfig) -> CellConfig:
    """With ``[[line.robots]]`` given, ``[layout]`` places the first of them (so that ``[layout]`` is always
    the configuration as the first robot sees it)."""
    if not cfg.line.robots:
        return cfg
    first = cfg.line.robots[0]
    return dataclasses.replace(cfg, layout=dataclasses.replace(cfg.layout, robot_x_mm=first.x_mm,
                                                               robot_y_mm=first.y_mm, bin_robot_mm=first.bin_robot_mm))


def check_mapping(data: Mapping[str, Any]) -> tuple[CellConfig, list[ConfigProblem]]:
    """Validate a parsed TOML mapping; return the configuration it gives and every problem found."""
    problems: list[ConfigProblem] = []
    cfg = _build(CellConfig, data, "", problems)
    if not problems:
        _cross_checks(cfg, problems)
        _line_checks(cfg, data, problems)
        cfg = _first_robot_in_layout(cfg)
    return cfg, problems


def check_file(path: str | Path) -> tuple[CellConfig | None, list[ConfigProblem]]:
    """Validate a TOML file; unreadable or unparsable files give one problem naming the position."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        return None, [ConfigProblem(str(p), f"cannot read: {exc.strerror or exc}")]
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        return None, [ConfigProblem(str(p), f"not valid TOML: {exc}")]
    cfg, problems = check_mapping(data)
    return cfg, problems


def load_config(path: str | Path | None = None) -> CellConfig:
    """The configuration from ``path`` over the defaults (the defaults alone when ``path`` is None).

    Raises :class:`ConfigError` listing every problem when the file cannot be used.
    """
    if path is None:
        return CellConfig()
    cfg, problems = check_file(path)
    if problems or cfg is None:
        raise ConfigError(str(path), problems)
    return cfg


def to_mapping(cfg: Any) -> dict[str, Any]:
    """The configuration as plain TOML-ready data (tables, numbers, lists)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = to_mapping(value)
        elif isinstance(value, tuple) and value and dataclasses.is_dataclass(value[0]):
            out[f.name] = [to_mapping(v) for v in value]
        elif isinstance(value, tuple):
            out[f.name] = list(value)
        else:
            out[f.name] = value
    return out


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def _toml_lines(cfg: Any, prefix: str, comments: bool, lines: list[str], header: str = "[{}]") -> None:
    hints = _type_hints(type(cfg))
    fields = dataclasses.fields(cfg)
    listed = [f for f in fields if _table_list_type(hints[f.name]) is not None]
    tables = [f for f in fields if dataclasses.is_dataclass(getattr(cfg, f.name))]
    scalars = [f for f in fields if f not in listed and f not in tables]
    if scalars:
        if prefix:
            lines.append(header.format(prefix))
        for f in scalars:
            line = f"{f.name} = {_toml_value(getattr(cfg, f.name))}"
            doc = f.metadata.get("doc", "") if comments else ""
            lines.append(f"{line:<44} # {doc}" if doc else line)
        lines.append("")
    for f in tables:
        _toml_lines(getattr(cfg, f.name), f"{prefix}.{f.name}" if prefix else f.name, comments, lines)
    for f in listed:  # arrays of tables: one [[prefix.name]] per item (none: nothing written, the default)
        for item in getattr(cfg, f.name):
            _toml_lines(item, f"{prefix}.{f.name}" if prefix else f.name, comments, lines, "[[{}]]")


def to_toml(cfg: CellConfig, *, comments: bool = True) -> str:
    """The configuration as TOML text that :func:`load_config` reads back to an equal configuration."""
    lines: list[str] = []
    _toml_lines(cfg, "", comments, lines)
    return "\n".join(lines).rstrip() + "\n"
