"""The ``cell`` command: argparse and dispatch to the composition roots and benchmarks.

Subcommands: ``config show|check``, ``run --iface IF --jobs NAME | --link URL`` (the controller of a plant,
:mod:`cell.run.controller`), ``run --sim`` (the simulated cell), ``vision``, ``hmi``, ``plant twin|ethercat|
sim|belt|report`` (the plant twin's processes), ``sim net up|down``, ``sim mjcf``, ``bus scan``,
``cycles show``, ``dataset make|kinds``, ``train``, ``eval``, ``record``, ``bench motion|bus|cycle|pick|xray|
vision-models|vision|e2e``. Each returns an exit status; configuration problems are printed all at once with
their key paths.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from cell.config import ConfigError, check_file, load_config, to_toml

if TYPE_CHECKING:
    from cell.run.sim import SimOptions


# `cell run --sim` runs on the wall clock from this many CPUs (two hold the paper's experiment: decision 0015)
REALTIME_MIN_CPUS = 2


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
    cfg = load_config(args.config)
    if args.name == "motion":
        from cell.bench.motion import format_table, run_motion_bench

        result = run_motion_bench(cfg, points=args.points)
        print(format_table(result))
        if args.json:
            print(json.dumps(result.as_dict()))
        return 0
    if args.name == "bus":
        from cell.bench.bus import format_bus_table, run_bus_bench
        from cell.sim.ethercat.netns import can_make_networks

        ok, why = can_make_networks()
        if not ok:
            print(f"cell bench bus {why}", file=sys.stderr)
            return 2
        figures = run_bus_bench(cfg, seconds=args.seconds, config_path=args.config)
        print(format_bus_table(figures))
        if args.json:
            print(json.dumps(figures))
        return 0
    if args.name == "cycle":
        from cell.bench.cycle import format_cycle_table, realtime, update_cost
        from cell.sim.ethercat.netns import can_make_networks

        cycle_figures: dict[str, object] = dict(update_cost(cfg, seconds=min(args.seconds, 30.0)))
        ok, why = can_make_networks()
        if ok:
            cycle_figures.update(realtime(cfg, seconds=args.seconds, config_path=args.config))
        else:
            cycle_figures.update({"late_p50_us": None, "late_p99_us": None, "late_p999_us": None,
                                  "overruns": None, "rt_skipped": why})
        print(format_cycle_table(cycle_figures))
        if args.json:
            print(json.dumps(cycle_figures))
        return 0
    if args.name == "pick":
        from cell.bench.pick import bench_pick, format_pick_table

        pick = bench_pick(cfg)
        print(format_pick_table(pick))
        if args.json:
            print(json.dumps(pick))
        return 0
    if args.name == "vision-models":
        from cell.vision_worker.models.export import bench_models

        vm = bench_models()
        print("vision models: detector + segmenter per 876 × 2000 window, 2 threads (median of 10)\n")
        print(f"torch          {vm['torch_ms']:7.1f} ms")
        total = vm["onnx_ms"] + vm["verifier_ms"]
        print(f"ONNX Runtime   {vm['onnx_ms']:7.1f} ms")
        print(f"verifier       {vm['verifier_ms']:7.1f} ms   ({vm['candidates']:.0f} detections of a window, torch)")
        print(f"ONNX + verifier{total:7.1f} ms   (target <= 150 ms: {'met' if total <= 150 else 'NOT MET'})")
        if args.json:
            print(json.dumps({"torch_ms": vm["torch_ms"], "onnx_ms": vm["onnx_ms"], "verifier_ms": vm["verifier_ms"],
                              "onnx_with_verifier_ms": total}))
        return 0
    if args.name == "vision":
        from cell.run.vision import bench_vision

        bv = bench_vision(cfg, devices=args.devices, seed=args.seed)
        print(f"vision worker on the twin's lines ({bv['devices']} devices, {bv['lines']} lines, "
              f"{bv['backend']} on {bv['threads']} threads)\n")
        print(f"real-time factor       {bv['realtime_factor']:6.2f}x   (target >= 2, aim 4: "
              f"{'met' if bv['realtime_factor'] >= 2 else 'NOT MET'})")
        print(f"models per window      {bv['models_ms_per_window']:6.1f} ms")
        print(f"latency last line->job p50 {bv['latency_p50_ms']:7.1f} ms   p99 {bv['latency_p99_ms']:7.1f} ms   "
              f"max {bv['latency_max_ms']:7.1f} ms")
        print(f"battery devices found  {bv['found']}/{bv['battery_devices']}, false picks {bv['false_picks']}, "
              f"centre error RMS {bv['centre_rms_mm']:.2f} mm")
        if args.json:
            print(json.dumps(bv))
        return 0
    if args.name == "e2e":
        from cell.run.sim import bench_e2e

        e2e = bench_e2e(cfg, devices=args.devices if args.devices != 30 else 20)
        print("\nend to end, lockstep (removal must stay at 100 %)")
        for row in e2e["runs"]:
            print(f"  belt {row['belt_speed_m_s']:.2f} m/s  spacing {row['spacing_mm']:5.0f} mm  removed "
                  f"{row['removed']}/{row['battery_devices']}  false picks {row['false_picks']}")
        print(f"largest belt speed at 100 %: {e2e['max_belt_speed_m_s']} m/s; smallest spacing at 0.35 m/s: "
              f"{e2e['min_spacing_mm']} mm ({e2e['devices']} devices per run)")
        if args.json:
            print(json.dumps(e2e))
        return 0
    if args.name == "xray":
        from cell.run.dataset import measure_acquisition
        from cell.sim.xray.stream import measure_lines_per_s

        twin = measure_lines_per_s()
        acq = measure_acquisition(cfg)
        xray = {"twin_realtime_factor": twin["realtime_factor"], "twin_lines_per_s": twin["lines_per_s"],
                "acquisition_realtime_factor": acq["realtime_factor"], "acquisition_lines_per_s": acq["lines_per_s"]}
        print("X-ray benchmark (binned mode: 2000 px, 875 lines/s at 0.35 m/s)\n")
        print(f"twin          {twin['lines_per_s']:8.0f} lines/s  {twin['realtime_factor']:5.2f}x real time "
              f"(target >= 2: {'met' if twin['realtime_factor'] >= 2 else 'NOT MET'})")
        print(f"acquisition   {acq['lines_per_s']:8.0f} lines/s  {acq['realtime_factor']:5.2f}x real time "
              f"(target >= 10: {'met' if acq['realtime_factor'] >= 10 else 'NOT MET'})")
        if args.json:
            print(json.dumps(xray))
        return 0
    print(f"unknown benchmark {args.name!r}", file=sys.stderr)
    return 2


def _cmd_dataset(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    if args.dataset_command == "make":
        from cell.run.dataset import make_dataset

        s = make_dataset(cfg, args.devices, args.seed, args.out, kinds=args.kinds)
        print(f"{s.windows} windows of {s.devices} devices ({s.battery_devices} with batteries, "
              f"{s.batteries_labelled} battery boxes); train {s.train_windows}, val {s.val_windows} -> {s.out}")
        return 0
    from cell.run.dataset import kind_sheet

    print(kind_sheet(cfg, args.out, args.seed))
    return 0


def _device_kinds(text: str) -> list[str]:
    """``--kinds``: a comma-separated list of device kinds of the twin (argparse type)."""
    from cell.sim.xray.devices import KINDS

    kinds = [k.strip() for k in text.split(",") if k.strip()]
    unknown = [k for k in kinds if k not in KINDS]
    if not kinds or unknown:
        raise argparse.ArgumentTypeError(f"unknown device kind(s) {', '.join(unknown) or '(none given)'}; "
                                         f"kinds: {', '.join(KINDS)}")
    return kinds


def _cmd_train(args: argparse.Namespace) -> int:
    from cell.vision_worker.training.train import TrainConfig, train_detector, train_segmenter

    if args.model == "verifier":
        return _train_verifier(args)

    cfg = TrainConfig(epochs=150 if args.epochs is None else args.epochs, batch=args.batch,
                      patience=args.patience, seed=args.seed, max_images=args.max_images,
                      threads=args.threads, lr=2e-3 if args.lr is None else args.lr,
                      repeat_threshold=args.repeat_threshold, init=args.init, stem=args.stem,
                      small_box_cells=args.small_box_cells)
    fn = train_detector if args.model == "detector" else train_segmenter
    result = fn(args.data[0] if len(args.data) == 1 else args.data, args.out, cfg)
    print(f"{args.model}: {result.epochs_run} epochs in {result.seconds:.0f} s, best val loss "
          f"{result.best_val_loss:.4f} at epoch {result.best_epoch} -> {result.out}")
    return 0


def _train_verifier(args: argparse.Namespace) -> int:
    from cell.vision_worker.models.shipped import shipped_path
    from cell.vision_worker.training.verifier import VerifierTrainConfig, train_verifier

    detector = args.detector or shipped_path("detector")
    d = VerifierTrainConfig()
    cfg = VerifierTrainConfig(epochs=d.epochs if args.epochs is None else args.epochs,
                              lr=d.lr if args.lr is None else args.lr, seed=args.seed,
                              threads=args.threads or d.threads)
    m = train_verifier(args.data, detector, args.out, cfg)
    t = m.get("device_threshold", {})
    print(f"verifier: {m['data']['train_candidates']} candidates ({m['data']['train_on_batteries']} on batteries), "
          f"{cfg.epochs} epochs in {m['seconds']:.0f} s; device threshold {t.get('threshold')} "
          f"({t.get('missed')} of {t.get('battery_devices')} val battery devices missed, {t.get('flagged_free')} of "
          f"{t.get('battery_free_devices')} battery-free flagged) -> {args.out}")
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    from cell.vision_worker.evaluate import evaluate_models, write_json
    from cell.vision_worker.models.checkpoint import load_detector, load_segmenter
    from cell.vision_worker.models.shipped import (
        device_score_threshold,
        load_verifier_for,
        shipped_path,
        verifier_ships,
    )

    cfg = load_config(args.config)
    try:
        det_path = args.detector or shipped_path("detector")
        seg_path = args.segmenter or shipped_path("segmenter")
        ver_path = None if args.no_verifier else args.verifier or (
            shipped_path("verifier") if args.detector is None and verifier_ships() else None)
        verifier = None if ver_path is None else load_verifier_for(ver_path, det_path)
    except (FileNotFoundError, ValueError) as exc:
        print(exc, file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data
        if data is None:
            from cell.run.dataset import make_dataset

            data = str(Path(tmp) / "heldout")
            make_dataset(cfg, args.devices, args.seed, data, progress=None)
        rows: list[dict[str, object]] = []
        result = evaluate_models(load_detector(det_path), load_segmenter(seg_path), data, sample_png=args.png,
                                 device_threshold=device_score_threshold(ver_path or det_path), device_rows=rows,
                                 verifier=verifier)
    print(result.table())
    if args.json:
        write_json(result, args.json)
    if args.device_scores:
        Path(args.device_scores).write_text("".join(json.dumps(r) + "\n" for r in rows))
    return 0


def _cmd_record(args: argparse.Namespace) -> int:
    from cell.run.vision import record_twin

    cfg = load_config(args.config)
    r = record_twin(cfg, args.out, args.devices, args.seed, args.battery_share)
    print(f"{r['lines']} lines of {r['devices']} devices -> {r['out']} (calibration {r['calibration']})")
    return 0


def _cmd_vision(args: argparse.Namespace) -> int:
    import logging

    from cell.run.vision import worker_main

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    cfg = load_config(args.config)
    try:
        out = worker_main(cfg, lines=args.lines, jobs=args.jobs, calibration=args.calibration,
                          jobs_out=args.jobs_out, link=args.link, backend=args.backend,
                          until_end=True if args.until_end else None, stats=args.stats, devices=args.devices,
                          seed=args.seed, create_jobs=args.create_jobs, samples=args.samples)
    except (ValueError, FileNotFoundError) as exc:
        print(f"cell vision: {exc}", file=sys.stderr)
        return 2
    w = out["worker"]
    print(f"{w['lines']} lines, {out['pipeline']['windows']} windows, {w['jobs_sent']} jobs sent, "
          f"{w['overflows']} overflows, {w['lost_jobs']} lost")
    if "score" in out:
        sc = out["score"]
        print(f"against the truth: {sc['found']}/{sc['battery_devices']} battery devices with a job, "
              f"{sc['doubled']} doubled, {sc['false_picks']} battery-free picked, centre RMS "
              f"{sc['centre_rms_mm']:.2f} mm")
    return 0


def _sim_options(args: argparse.Namespace) -> SimOptions:
    from cell.run.sim import SimOptions

    return SimOptions(devices=args.devices, battery_share=args.battery_share, belt_speed_m_s=args.belt_speed,
                      spacing_mm=args.spacing, seed=args.seed, lockstep=getattr(args, "lockstep", False),
                      out=getattr(args, "out", "runs/sim"), backend=getattr(args, "backend", None),
                      max_belt_s=getattr(args, "max_belt_s", None), network=not getattr(args, "fake_bus", False),
                      config_path=args.config)


def _cmd_run_plant(args: argparse.Namespace) -> int:
    import logging

    from cell.run.controller import ControllerOptions, StartError, run_controller

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    logging.getLogger("transitions").setLevel(logging.WARNING)  # one line per callback otherwise
    cfg = load_config(args.config)
    opts = ControllerOptions(iface=args.iface, jobs=args.jobs, link=args.link, out=args.out or "runs/cell",
                             hmi=not args.no_hmi, max_s=args.max_s, cpu=args.cpu, auto_reset_s=args.auto_reset)
    try:
        run_controller(cfg, opts)
    except StartError as exc:
        print(f"cell run: {exc}", file=sys.stderr)
        return 2
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    if not args.sim:
        if not args.iface:
            print("cell run: give --iface IF (a plant's EtherCAT network) or --sim (the simulated cell)",
                  file=sys.stderr)
            return 2
        return _cmd_run_plant(args)
    if args.out is None:
        args.out = "runs/sim"
    from cell.run.report import format_report
    from cell.run.sim import run_sim

    cfg = load_config(args.config)
    if not args.lockstep and not args.realtime and (os.cpu_count() or 1) < REALTIME_MIN_CPUS:
        print(f"cell run --sim: {os.cpu_count()} CPU cannot hold the controller's 1 ms cycle beside the emulator, "
              "the plant twin and the vision worker in real time: running --lockstep (--realtime insists)",
              file=sys.stderr)
        args.lockstep = True
    if not args.lockstep and not args.realtime:
        from cell.sim.ethercat.netns import can_make_networks

        ok, why = (False, "asked for the fake bus") if args.fake_bus else can_make_networks()
        if not ok:
            # the in-process fake bus puts the plant's physics into the controller's cycle: measured in
            # lockstep only (decision 0015), so that is its default
            print(f"cell run --sim: no emulated network ({why}): running --lockstep (--realtime insists)",
                  file=sys.stderr)
            args.lockstep = True
    opts = _sim_options(args)
    from cell.sim.ethercat.netns import NetworkInUseError

    try:
        report = run_sim(cfg, opts)
    except NetworkInUseError as exc:
        print(f"cell run --sim: {exc}", file=sys.stderr)
        return 2
    print(format_report(report))
    print(f"report: {Path(args.out) / 'report.json'}; plots: {', '.join(report.get('plots', {}).values())}")
    return 0


def _cmd_plant_sim(args: argparse.Namespace) -> int:
    from cell.run.sim import plant_main

    cfg = load_config(args.config)
    return plant_main(cfg, args.iface, args.control, args.lines, _sim_options(args), args.cpu)


def _cmd_plant_twin(args: argparse.Namespace) -> int:
    from contextlib import ExitStack

    from cell.run.sim import twin_main

    cfg = load_config(args.config)
    opts = _sim_options(args)
    with ExitStack() as owned:
        if args.create:
            # started by hand: the twin owns the plant link and the line ring (removed when it ends)
            from cell.io.links.linering import LineRingWriter
            from cell.sim.plantlink import PlantLink

            pixels = round(cfg.detector.active_width_mm / cfg.detector.binned_pixel_mm)
            try:
                owned.enter_context(PlantLink.create(args.link))
                owned.enter_context(LineRingWriter.create(args.lines, pixels, cfg.vision.line_slots))
            except FileExistsError as exc:
                print(f"cell plant twin: {exc.filename or exc} exists already (another twin, or a leftover in "
                      "/dev/shm)", file=sys.stderr)
                return 2
        if args.calibration:
            from cell.run.vision import twin_calibration

            twin_calibration(cfg, opts.seed).save(args.calibration)
            print(f"plant twin: detector calibration written to {args.calibration}", flush=True)
        return twin_main(cfg, args.link, args.lines, args.control, opts)


def _cmd_plant_belt(args: argparse.Namespace) -> int:
    from cell.sim.ethercat.netns import EmulatorControl

    ctl = EmulatorControl(args.control, timeout_s=5.0)
    try:
        ctl.send(cmd="belt_speed", speed_mm_s=args.speed * 1000.0)
    except (OSError, RuntimeError) as exc:
        print(f"cell plant belt: the plant twin at {args.control} does not answer: {exc}", file=sys.stderr)
        return 2
    finally:
        ctl.close()
    print(f"belt at {args.speed:g} m/s")
    return 0


def _cmd_plant_report(args: argparse.Namespace) -> int:
    from cell.sim.ethercat.netns import EmulatorControl

    ctl = EmulatorControl(args.control, timeout_s=30.0)
    try:
        progress = ctl.send(cmd="progress")
        if args.out:
            ctl.send(cmd="report", path=str(Path(args.out).resolve()))
    except (OSError, RuntimeError) as exc:
        print(f"cell plant report: the plant twin at {args.control} does not answer: {exc}", file=sys.stderr)
        return 2
    finally:
        ctl.close()
    print(json.dumps({k: v for k, v in progress.items() if k != "ok"}))
    return 0


def _add_scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--devices", type=int, default=120, help="devices on the belt (the paper: 120)")
    p.add_argument("--battery-share", type=float, default=0.7, help="share of devices with batteries (0.7)")
    p.add_argument("--belt-speed", type=float, default=0.35, help="belt speed, m/s (0.35)")
    p.add_argument("--spacing", type=float, default=None,
                   help="mean pitch between devices, mm (drawn from 0.5 to 1.5 times this); default: the feed of "
                        "70 devices a minute, 300 mm at 0.35 m/s and in proportion at other belt speeds")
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
    from cell.sim.ethercat.emulator import build_chain, serve

    cfg = load_config(args.config)
    ticker = None
    if args.link:
        from cell.run.assemble import home_counts
        from cell.run.sim import link_slaves
        from cell.sim.ethercat.emulator import Ticker
        from cell.sim.plantlink import PlantLink

        chain = build_chain(cfg, home_counts(cfg), 0.0)
        link = PlantLink.attach(args.link)
        ticker = Ticker(chain, on_tick=link_slaves(cfg, [s.model for s in chain.slaves], link))
    else:
        chain = build_chain(cfg, belt_speed_mm_s=cfg.belt.speed_mm_s if args.belt_moving else 0.0)
    print(f"emulating {len(chain.slaves)} slaves on {args.iface}: "
          + ", ".join(s.spec.name for s in chain.slaves), flush=True)
    serve(chain, args.iface, args.control, cpu=args.cpu, log=sys.stdout, ticker=ticker)
    return 0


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
    p_bench.add_argument("name", choices=["motion", "bus", "cycle", "pick", "xray", "vision-models", "vision",
                                                   "e2e"])
    p_bench.add_argument("--json", action="store_true", help="also print one JSON object on the last line")
    p_bench.add_argument("--points", type=int, default=1_000_000, help="motion: points for the kinematics")
    p_bench.add_argument("--seconds", type=float, default=60.0, help="bus, cycle: how long to run in real time")
    p_bench.add_argument("--devices", type=int, default=30, help="vision: devices on the twin's belt")
    p_bench.add_argument("--seed", type=int, default=77, help="vision: the belt's seed")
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
    p_run.set_defaults(func=_cmd_run)

    p_rec = sub.add_parser("record", help="record the X-ray twin's lines of a random belt to a file")
    p_rec.add_argument("--out", required=True)
    p_rec.add_argument("--devices", type=int, default=30)
    p_rec.add_argument("--seed", type=int, default=1)
    p_rec.add_argument("--battery-share", type=float, default=0.7)
    p_rec.set_defaults(func=_cmd_record)

    p_train = sub.add_parser("train", help="train the battery detector, the device segmenter or the battery "
                                           "verifier on a dataset")
    p_train.add_argument("model", choices=["detector", "segmenter", "verifier"])
    p_train.add_argument("--data", required=True, nargs="+", metavar="DIR",
                         help="a directory written by `cell dataset make`, or several to train on together "
                              "(the union of their device-disjoint train and val splits)")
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
    p_train.set_defaults(func=_cmd_train)

    p_eval = sub.add_parser("eval", help="the models on a held-out set from the twin (Table I and device level)")
    p_eval.add_argument("--devices", type=int, default=60)
    p_eval.add_argument("--seed", type=int, default=9001, help="a seed not used for training")
    p_eval.add_argument("--data", help="evaluate on this dataset directory instead of a fresh one")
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
                        help="draw only these device kinds (still ~70%% battery devices when the list holds both "
                             "sorts; default: all kinds, as before)")
    p_make.set_defaults(func=_cmd_dataset)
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
