"""The ``cell`` command: argparse and dispatch, one call per command into the module that does its work.

Subcommands and where their work is:

- ``config show|check`` (:mod:`cell.config`); ``hmi`` (:mod:`hmi_cli.app`); ``ledger`` (:mod:`cell.ledger.command`);
  ``gateway opcua`` (:mod:`cell.gateway.opcua`);
- ``run --iface IF --jobs NAME | --link URL``, the controller of a plant (:mod:`cell.run.controller`);
  ``run --sim``, the simulated cell (:mod:`cell.run.sim`);
- ``vision``, ``record`` (:mod:`cell.run.vision`); ``dataset make|export|kinds`` (:mod:`cell.run.dataset`);
  ``train``, ``eval`` (:mod:`cell.run.training`);
- ``plant twin|ethercat|sim|belt|report``, the plant twin's processes (:mod:`cell.run.plant`);
- ``sim net up|down`` (:mod:`cell.sim.ethercat.netns`), ``sim mjcf`` (:mod:`cell.sim.robot.mjcf`),
  ``bus scan`` (:mod:`cell.io.ethercat.soem`), ``cycles show`` (:mod:`cell.cyclic.cyclelog`);
- ``bench host|motion|bus|cycle|pick|xray|vision-models|vision|e2e`` (:mod:`cell.bench`, one module each).

Each returns an exit status; configuration problems are printed all at once with their key paths.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from dataclasses import fields
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

from cell.bench import BENCHES
from cell.config import CellConfig, ConfigError, ConfigProblem, check_file, load_config, to_toml

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

    from cell.run.twin import SimOptions


T = TypeVar("T", bound="DataclassInstance")


def _options(cls: type[T], args: argparse.Namespace, **overrides: object) -> T:
    """An options dataclass of a command from its parsed arguments (each field is the option of its name)."""
    values = {f.name: getattr(args, f.name) for f in fields(cls) if hasattr(args, f.name)}
    return cls(**{**values, **overrides})


def _cmd_config_show(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    sys.stdout.write(to_toml(cfg, comments=not args.bare))
    return 0


def _cmd_config_check(args: argparse.Namespace) -> int:
    _, problems = check_file(args.file)
    if problems:
        print(f"{args.file}: {len(problems)} problem(s)")
        for p in problems:
            print(f"  {p}")
        return 1
    print(f"{args.file}: ok")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from cell.bench import BenchOptions, run

    try:
        robots = tuple(int(n) for n in args.robots.split(",")) if args.robots else ()
    except ValueError:
        robots = (0,)
    if any(n < 1 for n in robots):
        print(f"cell bench: --robots {args.robots!r} is not a list of robot counts such as 1,2,3", file=sys.stderr)
        return 2
    return run(args.name, load_config(args.config), BenchOptions(points=args.points, seconds=args.seconds,
               devices=args.devices, seed=args.seed, config_path=args.config, robots=robots), json_line=args.json)


def _cmd_dataset(args: argparse.Namespace) -> int:
    from cell.run.dataset import export_command, kinds_command, make_command

    if args.dataset_command == "export":
        return export_command(args.data, args.format, args.out)
    cfg = load_config(args.config)
    if args.dataset_command == "make":
        return make_command(cfg, args.devices, args.seed, args.out, kinds=args.kinds, touching=args.touching,
                            overlap=args.overlap,
                            random_scanner_draw=args.random_scanner, variety=args.variety, workers=args.workers,
                            empty_share=args.empty_share, raw=not args.no_raw)
    return kinds_command(cfg, args.out, args.seed)


def _device_kinds(text: str) -> list[str]:
    """``--kinds``: a comma-separated list of device kinds of the twin (argparse type)."""
    from cell.sim.xray.devices import ALL_KINDS

    kinds = [k.strip() for k in text.split(",") if k.strip()]
    unknown = [k for k in kinds if k not in ALL_KINDS]
    if not kinds or unknown:
        raise argparse.ArgumentTypeError(f"unknown device kind(s) {', '.join(unknown) or '(none given)'}; "
                                         f"kinds: {', '.join(ALL_KINDS)}")
    return kinds


def _cmd_train(args: argparse.Namespace) -> int:
    from cell.run.training import TrainOptions, train_command

    return train_command(_options(TrainOptions, args))


def _cmd_eval(args: argparse.Namespace) -> int:
    from cell.run.training import EvalOptions, eval_command

    return eval_command(load_config(args.config), _options(EvalOptions, args))


def _cmd_record(args: argparse.Namespace) -> int:
    from cell.run.vision import record_command

    return record_command(load_config(args.config), args.out, args.devices, args.seed, args.battery_share,
                          args.scene, args.count, args.plate)


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from cell.run.calibrate import CalibrateOptions, calibrate_command

    return calibrate_command(load_config(args.config), _options(CalibrateOptions, args))


def _cmd_vision(args: argparse.Namespace) -> int:
    from cell.run.vision import VisionOptions, vision_process

    return vision_process(load_config(args.config), _options(VisionOptions, args,
                                                             until_end=True if args.until_end else None))


def _sim_options(args: argparse.Namespace) -> SimOptions:
    from cell.run.twin import SimOptions

    return SimOptions(devices=args.devices, battery_share=args.battery_share, touching_share=args.touching,
                      overlap_share=args.overlap,
                      variety=args.variety, belt_speed_m_s=args.belt_speed,
                      spacing_mm=args.spacing, seed=args.seed, lockstep=getattr(args, "lockstep", False),
                      out=getattr(args, "out", None) or "runs/sim", backend=getattr(args, "backend", None),
                      max_belt_s=getattr(args, "max_belt_s", None), network=not getattr(args, "fake_bus", False),
                      config_path=args.config)


def _run_config(args: argparse.Namespace) -> CellConfig:
    """The configuration of `cell run`: the file's, with ``--robots N`` robots on the line where given."""
    cfg = load_config(args.config)
    if args.robots is None:
        return cfg
    from cell.config.line import line_problems, with_robots

    cfg = with_robots(cfg, args.robots)
    problems = line_problems(cfg)
    if problems:
        raise ConfigError(f"--robots {args.robots}", [ConfigProblem(k, m) for k, m in problems])
    return cfg


def _cmd_run(args: argparse.Namespace) -> int:
    if args.robots is not None and args.robots < 1:
        print("cell run: --robots must be 1 or more", file=sys.stderr)
        return 2
    if args.sim:
        from cell.run.sim import sim_command

        return sim_command(_run_config(args), _sim_options(args), realtime=args.realtime)
    if not args.iface:
        print("cell run: give --iface IF (a plant's EtherCAT network) or --sim (the simulated cell)", file=sys.stderr)
        return 2
    from cell.run.controller import ControllerOptions, controller_process

    return controller_process(_run_config(args), ControllerOptions(
        iface=args.iface, jobs=args.jobs, link=args.link, out=args.out or "runs/cell", hmi=not args.no_hmi,
        max_s=args.max_s, cpu=args.cpu, auto_reset_s=args.auto_reset, ledger=args.ledger, run_id=args.run_id))


def _cmd_gateway(args: argparse.Namespace) -> int:
    from cell.gateway.opcua import GatewayOptions, gateway_process

    return gateway_process(load_config(args.config), GatewayOptions(url=args.url, token=args.token,
                                                                    endpoint=args.endpoint))


def _cmd_ledger(args: argparse.Namespace) -> int:
    from cell.ledger.command import LedgerQuery, ledger_command

    return ledger_command(load_config(args.config).ledger.url, LedgerQuery(
        view=args.view, ledger=args.ledger, run_id=args.run, csv=args.csv, json=args.json, png=args.png,
        since=args.since, until=args.until))


def _cmd_plant_sim(args: argparse.Namespace) -> int:
    from cell.run.plant import PlantSimOptions, plant_sim_process

    return plant_sim_process(load_config(args.config), PlantSimOptions(
        iface=args.iface, control=args.control, lines=args.lines, cpu=args.cpu, scene=_sim_options(args)))


def _cmd_plant_twin(args: argparse.Namespace) -> int:
    from cell.run.plant import TwinOptions, twin_process

    return twin_process(load_config(args.config), TwinOptions(
        link=args.link, lines=args.lines, control=args.control, create=args.create, calibration=args.calibration,
        scene=_sim_options(args)))


def _cmd_plant_belt(args: argparse.Namespace) -> int:
    from cell.run.plant import belt_command

    return belt_command(args.control, args.speed)


def _cmd_plant_report(args: argparse.Namespace) -> int:
    from cell.run.plant import report_command

    return report_command(args.control, args.out)


def _add_harder_belt_args(p: argparse.ArgumentParser) -> None:
    """--touching, --overlap and --variety: how much harder than the default the twin's belt is (decision 0024)."""
    p.add_argument("--touching", type=float, default=0.0, metavar="SHARE",
                   help="share of devices laid against the previous one, touching it (0)")
    p.add_argument("--overlap", type=float, default=0.0, metavar="SHARE",
                   help="share of devices laid partly on top of the previous one, 5-40 mm over it (0); "
                        "with --touching the two shares sum to at most 1")
    p.add_argument("--variety", action="store_true",
                   help="the harder belt: further device families, layout variants, emptied battery devices, "
                        "devices upside down, loose cells (which must be picked too)")


def _add_scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--devices", type=int, default=120, help="devices on the belt (the paper: 120)")
    p.add_argument("--battery-share", type=float, default=0.7, help="share of devices with batteries (0.7)")
    p.add_argument("--belt-speed", type=float, default=0.35, help="belt speed, m/s (0.35)")
    p.add_argument("--spacing", type=float, default=None,
                   help="mean pitch between devices, mm (drawn from 0.5 to 1.5 times this); default: the feed of "
                        "70 devices a minute, 300 mm at 0.35 m/s and in proportion at other belt speeds")
    _add_harder_belt_args(p)
    p.add_argument("--seed", type=int, default=1, help="the belt's seed")


def _cmd_hmi(args: argparse.Namespace) -> int:
    from hmi_cli.app import main as hmi_main

    cfg = load_config(args.config)
    ep = cfg.endpoint
    argv = ["--url", args.url or f"ws://{ep.host}:{ep.port}"]
    token = args.token or os.environ.get(ep.token_env)
    if token:
        argv += ["--token", token]
    return hmi_main(argv)


def _cmd_cycles_show(args: argparse.Namespace) -> int:
    from cell.cyclic.cyclelog import load, text_histogram
    from cell.cyclic.plot import plot_cycles

    try:
        log = load(args.file)
    except ValueError as exc:
        print(exc, file=sys.stderr)
        return 2
    s = log.summary
    print(f"{args.file}: {s.line()}")
    print("\nwake-up lateness")
    print(text_histogram(log.late_ns))
    print("\nexecution time")
    print(text_histogram(log.exec_ns))
    png = plot_cycles(log, args.png or str(args.file).rsplit(".", 1)[0] + ".png")
    print(f"\nplot: {png}")
    return 0


def _cmd_bus_scan(args: argparse.Namespace) -> int:
    from cell.io.ethercat.bus import BusError
    from cell.io.ethercat.soem import scan

    try:
        found = scan(args.iface)
    except BusError as exc:
        print(exc, file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps([{"position": s.position, "name": s.name, "vendor": s.vendor, "product": s.product,
                           "revision": s.revision, "state": s.state} for s in found]))
        return 0
    if not found:
        print(f"no EtherCAT slaves answer on {args.iface}")
        return 1
    print(f"{'pos':>3}  {'name':<16} {'vendor':>10} {'product':>10} {'revision':>10}  state")
    for s in found:
        print(f"{s.position:>3}  {s.name:<16} 0x{s.vendor:08X} 0x{s.product:08X} 0x{s.revision:08X}  {s.state}")
    return 0


def _cmd_sim_net(args: argparse.Namespace) -> int:
    from cell.sim.ethercat.netns import (
        MASTER_IF,
        NAMESPACE,
        SLAVE_IF,
        NetError,
        can_make_networks,
        net_down,
        net_up,
    )

    ok, why = can_make_networks()
    if not ok:
        print(f"cell sim net {args.action}: {why}", file=sys.stderr)
        return 2
    try:
        if args.action == "up":
            net_up()
            print(f"namespace {NAMESPACE}: master interface {MASTER_IF} (here) <-> {SLAVE_IF} (in {NAMESPACE})")
        else:
            net_down()
            print(f"removed {NAMESPACE} and {MASTER_IF}")
    except NetError as exc:
        print(exc, file=sys.stderr)
        return 2
    return 0


def _cmd_sim_mjcf(args: argparse.Namespace) -> int:
    from cell.sim.robot.mjcf import build_mjcf, random_devices

    cfg = load_config(args.config)
    devices = random_devices(cfg, args.devices, seed=args.seed) if args.devices > 0 else []
    Path(args.out).write_text(build_mjcf(cfg, devices))
    print(f"wrote {args.out}: the cell's MuJoCo twin with {len(devices)} device(s), world = belt frame in metres")
    return 0


def _cmd_plant_ethercat(args: argparse.Namespace) -> int:
    from cell.run.plant import EmulatorOptions, emulator_process

    return emulator_process(load_config(args.config), _options(EmulatorOptions, args))


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``cell`` command."""
    parser = argparse.ArgumentParser(prog="cell", description="WEEE battery-sorting cell")
    parser.add_argument("--config", metavar="FILE", help="configuration file (TOML) over the defaults")
    sub = parser.add_subparsers(dest="command", required=True)

    p_cfg = sub.add_parser("config", help="show or check the configuration")
    cfg_sub = p_cfg.add_subparsers(dest="config_command", required=True)
    p_show = cfg_sub.add_parser("show", help="print the effective configuration as TOML")
    p_show.add_argument("--bare", action="store_true", help="leave out the comments")
    p_show.set_defaults(func=_cmd_config_show)
    p_check = cfg_sub.add_parser("check", help="validate a file and list every problem")
    p_check.add_argument("file")
    p_check.set_defaults(func=_cmd_config_check)

    p_bench = sub.add_parser("bench", help="run a benchmark and print its table")
    p_bench.add_argument("name", choices=list(BENCHES))
    p_bench.add_argument("--json", action="store_true", help="also print one JSON object on the last line")
    p_bench.add_argument("--points", type=int, default=1_000_000, help="motion: points for the kinematics")
    p_bench.add_argument("--seconds", type=float, default=60.0, help="bus, cycle, host: how long to run in real time")
    p_bench.add_argument("--devices", type=int, default=None, help="vision, e2e: devices on the twin's belt "
                         "(default 30, e2e 20 a run)")
    p_bench.add_argument("--seed", type=int, default=77, help="vision: the belt's seed")
    p_bench.add_argument("--robots", metavar="N,N,...", help="e2e: measure a line of each of these robot counts "
                         "(1,2,3; default: the configuration's)")
    p_bench.set_defaults(func=_cmd_bench)

    p_vis = sub.add_parser("vision", help="the vision worker: lines in, pick jobs out")
    p_vis.add_argument("--lines", required=True,
                       help="shm:NAME (a line ring), twin (the X-ray twin in real time) or a file from `cell record`")
    p_vis.add_argument("--jobs", help="shared-memory job ring to write (attach; --create-jobs makes it)")
    p_vis.add_argument("--create-jobs", action="store_true", help="make the job ring (and remove it at the end)")
    p_vis.add_argument("--jobs-out", metavar="FILE", help="also append every job as a JSON line to FILE")
    p_vis.add_argument("--link", action="store_true", help="serve jobs over the WebSocket link ([vision] link_*)")
    p_vis.add_argument("--calibration", help="detector calibration (.npz; a recorded file names its own)")
    p_vis.add_argument("--backend", choices=["onnx", "torch"], help="inference backend (default: configuration)")
    p_vis.add_argument("--until-end", action="store_true", help="stop when the source has no more lines")
    p_vis.add_argument("--stats", metavar="FILE", help="write the worker's figures to FILE every second")
    p_vis.add_argument("--samples", metavar="DIR", help="write the first windows that made jobs as PNGs here")
    p_vis.add_argument("--devices", type=int, default=30, help="twin: devices on the belt")
    p_vis.add_argument("--seed", type=int, default=1, help="twin: the belt's seed")
    p_vis.add_argument("--ledger", metavar="PATH|URL", help="write every device decision to this ledger "
                       "(default: [ledger] url, if set)")
    p_vis.add_argument("--run-id", help="the run the decisions belong to (the controller's --run-id)")
    p_vis.set_defaults(func=_cmd_vision)

    p_run = sub.add_parser("run", help="run the cell: `cell run --iface IF --jobs NAME` the controller of a plant, "
                                       "`cell run --sim` the whole cell against the digital twin")
    p_run.add_argument("--iface", help="the EtherCAT network interface of the plant (the controller alone)")
    p_run.add_argument("--jobs", metavar="NAME", help="--iface: the shared-memory job ring to create (the vision "
                                                     "worker on this host attaches to it: start this first)")
    p_run.add_argument("--link", metavar="ws://HOST:PORT", help="--iface: take jobs over the WebSocket job link "
                       "from a vision PC (token in $CELL_LINK_TOKEN, or the variable [vision].link_token_env names)")
    p_run.add_argument("--no-hmi", action="store_true", help="no status endpoint for `cell hmi`")
    p_run.add_argument("--max-s", type=float, help="--iface: stop after this many seconds (default: at SIGINT/SIGTERM)")
    p_run.add_argument("--cpu", type=int, help="--iface: the CPU of the cycle (default: the last)")
    p_run.add_argument("--auto-reset", type=float, metavar="S", help="--iface, unattended runs: a simulated "
                       "operator resets a fault after S seconds (default: a fault waits for the HMI's reset)")
    p_run.add_argument("--sim", action="store_true", help="the simulated cell: plant twin, vision, controller")
    p_run.add_argument("--robots", type=int, default=None, metavar="N",
                       help="N robots along the belt, 1 m apart from [layout]'s (default: the configuration's "
                            "[[line.robots]], else one; decision 0029)")
    _add_scene_args(p_run)
    p_run.add_argument("--lockstep", action="store_true", help="one simulated clock instead of real time "
                       "(the default on one CPU; for slower machines)")
    p_run.add_argument("--realtime", action="store_true", help="real time even on one CPU")
    p_run.add_argument("--out", default=None, help="where the report and plots go (runs/sim), or the controller's "
                       "controller.json and cycles.npz (runs/cell)")
    p_run.add_argument("--backend", choices=["onnx", "torch"], help="vision inference backend")
    p_run.add_argument("--max-belt-s", type=float, help="stop after this much belt time")
    p_run.add_argument("--fake-bus", action="store_true",
                       help="the in-process fake bus instead of SOEM over the emulated cable")
    p_run.add_argument("--ledger", metavar="PATH|URL", help="--iface: the ledger (default: [ledger] url, else "
                       "ledger.sqlite in --out)")
    p_run.add_argument("--run-id", help="--iface: this run's id in the ledger (default: a new one; give the vision "
                       "worker the same)")
    p_run.set_defaults(func=_cmd_run)

    p_gw = sub.add_parser("gateway", help="the cell on the plant network: `cell gateway opcua` (PackML states)")
    gw_sub = p_gw.add_subparsers(dest="gateway_command", required=True)
    p_opc = gw_sub.add_parser("opcua", help="an OPC UA server that follows the controller's status endpoint")
    p_opc.add_argument("--url", help="the status endpoint, ws://HOST:PORT (default: from the configuration)")
    p_opc.add_argument("--token", help="its token (default: the environment variable [endpoint] token_env names)")
    p_opc.add_argument("--endpoint", metavar="opc.tcp://HOST:PORT/PATH", help="where to serve (default: "
                       "[gateway] opcua_host and opcua_port)")
    p_opc.set_defaults(func=_cmd_gateway)

    from cell.ledger.command import VIEWS

    p_led = sub.add_parser("ledger", help="query the device ledger: runs, a run's figures, devices, removed by "
                           "class and hour, misses by reason, the operator audit")
    p_led.add_argument("view", choices=VIEWS)
    p_led.add_argument("--ledger", metavar="PATH|URL", help="the ledger (default: [ledger] url, else the newest of "
                       "runs/sim/ledger.sqlite and runs/cell/ledger.sqlite)")
    p_led.add_argument("--run", metavar="ID", help="the run (default: the latest)")
    p_led.add_argument("--csv", action="store_true", help="CSV instead of a table")
    p_led.add_argument("--json", action="store_true", help="JSON instead of a table")
    p_led.add_argument("--png", metavar="FILE", help="removed: also a bar chart by hour and class")
    p_led.add_argument("--since", metavar="DATE", help="devices: ended at or after this UTC time")
    p_led.add_argument("--until", metavar="DATE", help="devices: ended before this UTC time")
    p_led.set_defaults(func=_cmd_ledger)

    p_rec = sub.add_parser("record", help="record the X-ray twin's lines of a random belt to a file")
    p_rec.add_argument("--out", required=True)
    p_rec.add_argument("--devices", type=int, default=30)
    p_rec.add_argument("--seed", type=int, default=1)
    p_rec.add_argument("--battery-share", type=float, default=0.7)
    p_rec.add_argument("--scene", choices=["belt", "dark", "open", "wedge"], default="belt",
                       help="belt: a random belt of devices; the calibration scans for `cell calibrate`: dark "
                            "(the source off), open (the empty belt), wedge (the step wedge)")
    p_rec.add_argument("--count", type=int, default=512, help="--scene dark|open: lines (512)")
    p_rec.add_argument("--plate", help="--scene wedge: the plate built as this certificate says (JSON: plate, "
                                       "steps as measured, materials as certified); default: the nominal plate")
    p_rec.set_defaults(func=_cmd_record)

    p_cal = sub.add_parser("calibrate", help="calibrate the scanner from its own lines, one step at a time: "
                                             "dark (source off), flat (empty belt), wedge (the step wedge)")
    p_cal.add_argument("step", choices=["dark", "flat", "wedge", "show"],
                       help="dark: the X-ray source off; flat: the source on, the belt empty; wedge: the step "
                            "wedge (cell/io/links/wedge.py) lengthwise on the running belt, after dark and flat; "
                            "show: when each step was taken and how well the map fits")
    p_cal.add_argument("--lines", help="dark, flat, wedge: shm:NAME (the scanner driver's line ring) or a file "
                                       "from `cell record`")
    p_cal.add_argument("--out", required=True, help="the calibration file each step updates (.npz; "
                                                    "`cell vision --calibration FILE`)")
    p_cal.add_argument("--count", type=int, default=512, help="dark, flat: lines averaged (512)")
    p_cal.add_argument("--timeout-s", type=float, default=30.0, help="give up when no line comes for this long")
    p_cal.add_argument("--detector-id", help="dark: the scanner's name in the file (default: the source's)")
    p_cal.add_argument("--reference", help="wedge: the reference reading of the plate on the belt (`python -m "
                                           "cell.run.wedge FILE --plate CERT`; default: the shipped reading of "
                                           "the nominal plate)")
    p_cal.set_defaults(func=_cmd_calibrate)

    p_train = sub.add_parser("train", help="train the battery detector, the device segmenter or the battery "
                                           "verifier on a dataset")
    p_train.add_argument("model", choices=["detector", "segmenter", "verifier"])
    p_train.add_argument("--data", required=True, nargs="+", metavar="PATH",
                         help="a directory written by `cell dataset make`, a COCO set (annotations JSON per "
                              "split) or a YOLO set (data.yaml), or several to train on together (the union of "
                              "their train and val splits)")
    p_train.add_argument("--out", required=True, help="where checkpoints and the manifest go")
    p_train.add_argument("--epochs", type=int, default=None, help="default: 150 (detector, segmenter), 15 "
                                                                  "(verifier)")
    p_train.add_argument("--batch", type=int, default=10)
    p_train.add_argument("--patience", type=int, default=20)
    p_train.add_argument("--lr", type=float, default=None, help="learning rate (default: 2e-3)")
    p_train.add_argument("--detector", help="verifier: the detector whose candidates it learns (default: the "
                                            "shipped one)")
    p_train.add_argument("--seed", type=int, default=0)
    p_train.add_argument("--max-images", type=int, default=None, help="shrink the recipe: at most this many windows")
    p_train.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p_train.add_argument("--repeat-threshold", type=float, default=None,
                         help="sample windows with rare kinds of battery more often (LVIS repeat factors; off)")
    p_train.add_argument("--init", help="start from this checkpoint's weights (a fine-tune)")
    p_train.add_argument("--small-box-cells", type=float, default=0.0,
                         help="detector: weigh the box regression of a battery smaller than this many output "
                              "cells (16 px) by this / its shorter side (0: every box alike)")
    p_train.add_argument("--stem", choices=["area", "patch"], default=None,
                         help="detector input: the window area-reduced (area), or a learned patchify stem on "
                              "the full-resolution window (patch; from an area --init it starts as the init); "
                              "default: the init's, else area")
    p_train.add_argument("--channels", type=int, choices=[2, 3], default=None,
                         help="detector: the window channels it reads, 2 (HE, TE) or 3 (and their ratio, the "
                              "material channel); default: the init's, else 3")
    p_train.add_argument("--device", choices=["cpu", "cuda"], default=None,
                         help="detector, segmenter: where to train (default: a GPU where torch sees one); "
                              "`torchrun --nproc_per_node N $(which cell) train ...` trains on N processes "
                              "(N GPUs, or N CPU processes), the same command")
    p_train.add_argument("--gain", type=float, default=None, metavar="SIGMA",
                         help="detector, segmenter: σ of a random log-gain on HE and TE per training window, "
                              "a common scale of every path's attenuation (Beer-Lambert: thicker or thinner "
                              "parts); the ratio channel stays (default: 0.03)")
    p_train.add_argument("--width", type=int, default=None,
                         help="verifier: channels of the network's first stage; later stages have 2 and 4 times "
                              "as many (default: 16)")
    p_train.add_argument("--resume", action="store_true",
                         help="detector, segmenter: go on from the last finished epoch of a run stopped in --out "
                              "(its resume.pt), with the same data and options; it ends as the run would have")
    p_train.set_defaults(func=_cmd_train)

    p_eval = sub.add_parser("eval", help="the models on a held-out set from the twin (Table I and device level)")
    p_eval.add_argument("--devices", type=int, default=60)
    p_eval.add_argument("--seed", type=int, default=9001,
                        help="the held-out belt's seed (9001: used by no training set, a development seed all the "
                             "same: decision 0019)")
    p_eval.add_argument("--data", metavar="PATH", help="evaluate on this dataset directory, COCO set or YOLO set "
                                                       "(data.yaml) instead of a fresh one")
    p_eval.add_argument("--detector", help="detector checkpoint (default: the shipped one)")
    p_eval.add_argument("--segmenter", help="segmenter checkpoint (default: the shipped one)")
    p_eval.add_argument("--verifier", help="verifier checkpoint for the device decision (default: the shipped "
                                           "one, with the shipped detector)")
    p_eval.add_argument("--no-verifier", action="store_true", help="the device decision on detector scores alone")
    p_eval.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    p_eval.add_argument("--device-scores", metavar="FILE",
                        help="write one JSON line per device: kind, battery or not, top detection score and "
                             "class on it, flagged or not (which devices a threshold separates)")
    p_eval.add_argument("--png", default="eval_samples.png", help="sample windows with boxes and masks")
    p_eval.add_argument("--blind", action="store_true", help="the shipped models on the reserved blind sets, "
                        "once per set of weights, recorded in docs/blind-evaluations.json (decision 0019)")
    _add_harder_belt_args(p_eval)  # the fresh set's
    p_eval.add_argument("--random-scanner", action="store_true",
                        help="the fresh set: a scanner and belt drawn from the seed (decision 0025)")
    p_eval.add_argument("--robustness", action="store_true",
                        help="the models on the same belt seen by scanners at ±30 kV tube voltage and ±10 keV HE "
                             "threshold, each recalibrated, not retrained: one line each (--json: all figures)")
    p_eval.add_argument("--lofo", metavar="FAMILIES", default=None,
                        help="leave one family out: for each kind (all, or KIND,KIND,...) train a detector on belts "
                             "without it and test it on belts of it (device TPR, or FPR for a battery-free kind); "
                             "rows go to DIR/lofo.json as each ends, and families already there are skipped")
    p_eval.add_argument("--train-devices", type=int, default=400, help="--lofo: devices per training belt (400)")
    p_eval.add_argument("--epochs", type=int, default=40, help="--lofo: epochs per held-out detector (40)")
    p_eval.add_argument("--out-dir", default="runs/lofo", metavar="DIR", help="--lofo: where it all goes")
    p_eval.add_argument("--threads", type=int, default=None, help="--lofo: torch threads of the training")
    p_eval.add_argument("--keep-sets", action="store_true", help="--lofo: keep each family's rendered belts "
                                                                 "(4–5 GB a training belt of 400 devices)")
    p_eval.add_argument("--folds", type=int, default=0, metavar="K",
                        help="--lofo: deal the kinds into K groups and train one detector without each group, "
                             "tested on each of its kinds alone (K trainings instead of one per kind; rows to "
                             "DIR/lofo-folds-K.json); 0, the default: one kind at a time")
    p_eval.add_argument("--resume", action="store_true", help="--blind: go on with a blind look that stopped "
                        "half-way (the twin or the machine failed): only the sets it had not reached")
    p_eval.add_argument("--force-again", action="store_true", help="--blind: evaluate weights the record holds "
                        "already (recorded as a second look: no longer blind)")
    p_eval.set_defaults(func=_cmd_eval)

    p_hmi = sub.add_parser("hmi", help="the operator's text HMI (connects to the controller's endpoint)")
    p_hmi.add_argument("--url", help="ws://HOST:PORT (default: from the configuration)")
    p_hmi.add_argument("--token", help="shared token (default: the environment variable the configuration names)")
    p_hmi.set_defaults(func=_cmd_hmi)

    p_ds = sub.add_parser("dataset", help="datasets from the X-ray twin")
    ds_sub = p_ds.add_subparsers(dest="dataset_command", required=True)
    p_make = ds_sub.add_parser("make", help="render, acquire and write a labelled dataset")
    p_make.add_argument("--devices", type=int, default=50)
    p_make.add_argument("--seed", type=int, default=1)
    p_make.add_argument("--out", required=True)
    p_make.add_argument("--kinds", type=_device_kinds, default=None, metavar="KIND,KIND,...",
                        help="draw only these device kinds, the further families and loose_cell among them (still "
                             "~70%% battery devices when the list holds both sorts; default: the default kinds, as "
                             "before)")
    _add_harder_belt_args(p_make)
    p_make.add_argument("--empty-share", type=float, default=None, metavar="SHARE",
                        help="--variety: share of the battery-free draws that are battery devices of the drawn "
                             "kinds with their cells removed (hard negatives; default 0.25)")
    p_make.add_argument("--random-scanner", action="store_true",
                        help="a scanner and belt drawn from the seed for training for transfer: tube voltage, "
                             "thresholds, flux, drift, blur, dead time, charge sharing, fan beam, belt wear "
                             "(decision 0025; the manifest records the draw)")
    p_make.add_argument("--workers", type=int, default=None, metavar="N",
                        help="processes that render the lines (default: one per CPU; the same dataset however many)")
    p_make.add_argument("--no-raw", action="store_true",
                        help="leave out raw/, the 16-bit counts of every window (training and evaluation read the "
                             "8-bit images; the counts are about three quarters of the bytes)")
    p_make.set_defaults(func=_cmd_dataset)
    p_export = ds_sub.add_parser("export", help="write a dataset directory as COCO or YOLO, for a labelling tool "
                                                "(decision 0020)")
    p_export.add_argument("--data", required=True, metavar="DIR", help="a directory written by `cell dataset make`")
    p_export.add_argument("--format", required=True, choices=["coco", "yolo"])
    p_export.add_argument("--out", required=True)
    p_export.set_defaults(func=_cmd_dataset)
    p_kinds = ds_sub.add_parser("kinds", help="a PNG of one device of every kind, HE and TE")
    p_kinds.add_argument("--seed", type=int, default=7)
    p_kinds.add_argument("--out", required=True)
    p_kinds.set_defaults(func=_cmd_dataset)

    p_cycles = sub.add_parser("cycles", help="cycle-time logs")
    cyc_sub = p_cycles.add_subparsers(dest="cycles_command", required=True)
    p_cshow = cyc_sub.add_parser("show", help="summary, histogram and a PNG plot of a saved cycle log")
    p_cshow.add_argument("file")
    p_cshow.add_argument("--png", help="where to write the plot (default: FILE with .png)")
    p_cshow.set_defaults(func=_cmd_cycles_show)

    p_bus = sub.add_parser("bus", help="look at an EtherCAT network")
    bus_sub = p_bus.add_subparsers(dest="bus_command", required=True)
    p_scan = bus_sub.add_parser("scan", help="list the slaves found on an interface")
    p_scan.add_argument("--iface", required=True, help="network interface")
    p_scan.add_argument("--json", action="store_true", help="print a JSON list")
    p_scan.set_defaults(func=_cmd_bus_scan)

    p_sim = sub.add_parser("sim", help="the simulated plant's infrastructure")
    sim_sub = p_sim.add_subparsers(dest="sim_command", required=True)
    p_net = sim_sub.add_parser("net", help="create or remove the emulated EtherCAT cable (needs root)")
    p_net.add_argument("action", choices=["up", "down"])
    p_net.set_defaults(func=_cmd_sim_net)
    p_mjcf = sim_sub.add_parser("mjcf", help="write the MJCF of the robot, belt, devices and bin (MuJoCo twin)")
    p_mjcf.add_argument("--out", required=True, help="file to write")
    p_mjcf.add_argument("--devices", type=int, default=0, help="add this many random flat boxes on the belt")
    p_mjcf.add_argument("--seed", type=int, default=0, help="seed of the random boxes")
    p_mjcf.set_defaults(func=_cmd_sim_mjcf)

    p_plant = sub.add_parser("plant", help="run a part of the plant twin")
    plant_sub = p_plant.add_subparsers(dest="plant_command", required=True)
    p_ecat = plant_sub.add_parser("ethercat", help="the EtherCAT slave emulator")
    p_ecat.add_argument("--iface", required=True, help="interface to answer frames on")
    p_ecat.add_argument("--control", help="Unix socket path for fault injection and plant commands")
    p_ecat.add_argument("--cpu", type=int, help="pin the emulator to this CPU")
    p_ecat.add_argument("--belt-moving", action="store_true", help="start with the belt at its nominal speed")
    p_ecat.add_argument("--link", help="a plant link (shared memory) to the plant twin in another process")
    p_ecat.set_defaults(func=_cmd_plant_ethercat)
    p_twin = plant_sub.add_parser("twin", help="the plant twin (robot, belt, X-ray) at the far end of a plant link "
                                               "to `cell plant ethercat --link`")
    p_twin.add_argument("--link", default="cell-plnk", help="the plant link (shared memory; default cell-plnk)")
    p_twin.add_argument("--lines", default="cell-lines",
                        help="the shared-memory line ring to write (default cell-lines)")
    p_twin.add_argument("--control", default="/tmp/cell-plant.sock",
                        help="Unix socket path for plant commands (default /tmp/cell-plant.sock)")
    p_twin.add_argument("--create", action="store_true", help="make the plant link and the line ring (and remove "
                        "them at the end): the twin started by hand, before the emulator and the vision worker")
    p_twin.add_argument("--calibration", metavar="FILE", help="write the twin detector's calibration (dark, flat) "
                        "here for `cell vision --calibration FILE`")
    _add_scene_args(p_twin)
    p_twin.set_defaults(func=_cmd_plant_twin)
    p_belt = plant_sub.add_parser("belt", help="set the twin's belt speed (the conveyor switch)")
    p_belt.add_argument("--speed", type=float, default=0.35, help="m/s (0 stops it; default 0.35)")
    p_belt.add_argument("--control", default="/tmp/cell-plant.sock", help="the twin's control socket")
    p_belt.set_defaults(func=_cmd_plant_belt)
    p_prep = plant_sub.add_parser("report", help="the twin's progress (JSON) and, with --out, its truth file")
    p_prep.add_argument("--control", default="/tmp/cell-plant.sock", help="the twin's control socket")
    p_prep.add_argument("--out", metavar="FILE", help="write the plant's truth (plant.json and its .npz) here")
    p_prep.set_defaults(func=_cmd_plant_report)
    p_psim = plant_sub.add_parser("sim", help="the whole plant twin behind the emulator (used by `cell run --sim`)")
    p_psim.add_argument("--iface", required=True)
    p_psim.add_argument("--control", required=True, help="Unix socket path for plant commands")
    p_psim.add_argument("--lines", required=True, help="the shared-memory line ring to write")
    p_psim.add_argument("--cpu", type=int)
    p_psim.add_argument("--lockstep", action="store_true", help="the controller will tick the plant")
    _add_scene_args(p_psim)
    p_psim.set_defaults(func=_cmd_plant_sim)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``cell`` command; returns the process exit status (128 + the signal's number when a SIGINT or
    SIGTERM stopped it, after everything it started was stopped: see :mod:`cell.run.shutdown`)."""
    from cell.run.shutdown import StopRequested, stop_on_signals

    args = build_parser().parse_args(argv)
    stop_on_signals()
    try:
        status: int = args.func(args)
    except ConfigError as exc:
        print(exc, file=sys.stderr)
        return 2
    except StopRequested as stop:
        print(f"cell: {stop}; everything it started is stopped", file=sys.stderr)
        return stop.exit_status
    return status


if __name__ == "__main__":
    raise SystemExit(main())
