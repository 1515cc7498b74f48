"""The report of `cell run --sim`: what the plant's truth, the ledger and the vision worker say.

:func:`build_report` writes the twin's truth into the ledger beside the vision worker's decisions and the
controller's job ends, and reads the run's figures back from it: every device that entered the scanner is
counted once — battery devices removed (in the bin) or missed with a reason, battery-free devices wrongly
picked. :func:`write_plots` draws the paper's Fig. 8 (the executed trajectory against the
controller's reference and a linear interpolation; end-effector position and speed) and Fig. 3 (X-ray
windows with detections and device centres).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from cell.config import CellConfig
from cell.ledger.query import controller_clock, figures
from cell.ledger.rows import twin_row
from cell.ledger.store import Store, open_store, rows_of


def record_truth(store: Store, run_id: str, devices: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Write the twin's truth into the ledger's ``twin_devices``: each device that entered the scanner, the job
    that named it (the vision worker's decision whose belt position lies on the device's box: of several
    such boxes, a cable's lying over a key fob, the device whose centre is nearest) and, for a battery
    device not in the bin, why — the controller's reason for that job, "not detected" when no job named it,
    "still queued" / "never taken" when its job has no end, "another device lifted" when its job was picked
    but the gripper never held it (a device lying on it took the suction), "dropped" when it was gripped but
    did not reach the bin. Returns the missed battery devices."""
    decided = [r for r in rows_of(store, "devices", run_id, order=("acquired_ns", "worker", "seq"))
               if r["job_id"] is not None]
    ends = {int(r["job_id"]): r for r in rows_of(store, "job_ends", run_id) if r["outcome"] != "passed"}
    job_of_device: dict[int, int] = {}
    for r in decided:
        s, y = float(r["belt_s_mm"]), float(r["belt_y_mm"])
        under = [d for d in devices if abs(s - d["scene_s_mm"]) <= 0.5 * max(d["length_mm"], d["width_mm"])
                 and abs(y - d["y_mm"]) <= 0.5 * max(d["length_mm"], d["width_mm"])]
        if under:
            d = min(under, key=lambda d: math.hypot(s - d["scene_s_mm"], y - d["y_mm"]))
            prior = job_of_device.get(d["device_id"])
            # a device named twice (a restarted worker): the job that reached the controller counts
            if prior is None or (prior not in ends and int(r["job_id"]) in ends):
                job_of_device[d["device_id"]] = int(r["job_id"])
    rows, missed_devices = [], []
    for d in devices:
        job_id = job_of_device.get(d["device_id"])
        reason = None
        if d["has_battery"] and d["outcome"] != "in bin":
            if job_id is None:
                reason = "not detected"
            elif job_id not in ends:
                reason = "still queued" if d["outcome"] != "passed" else "never taken"
            elif ends[job_id]["outcome"] == "missed":
                reason = str(ends[job_id]["reason"])
            elif d.get("gripped_at_s") is None:
                reason = "another device lifted"
            else:
                reason = "dropped"
            missed_devices.append({"device_id": d["device_id"], "kind": d["kind"], "reason": reason,
                                   "outcome": d["outcome"]})
        rows.append(twin_row(run_id, d, job_id, reason))
    store.insert("twin_devices", rows)
    store.commit()
    return missed_devices


def run_alarms(store: Store, run_id: str) -> list[dict[str, Any]]:
    """The run's alarm events in order, each at ``t_s``: seconds since the controller started (its clock
    on the wall clock is the host's monotonic clock, whose reading means nothing to a reader)."""
    _wall0, t0, _clock = controller_clock(store, run_id)
    return [{"t_s": round((int(t) - t0) * 1e-9, 3), "alarm": a, "event": e, "detail": d}
            for t, a, e, d in store.query(
                "SELECT t_ns, alarm, event, detail FROM alarm_events WHERE run_id = ? ORDER BY t_ns", [run_id])]


def build_report(cfg: CellConfig, opts: Any, result: dict[str, Any], out: Path, *, ledger: str,
                 run_id: str) -> dict[str, Any]:
    """The run report (the keys issue #8 names, and more). The twin's truth goes into the ledger at
    ``ledger`` first (:func:`record_truth`); removed, missed and false picks are then the ledger's figures
    (:func:`cell.ledger.query.figures`), the figures `cell ledger summary` prints."""
    plant = result["plant"]
    devices = [d for d in plant["device_list"] if d["scanned"]]
    jobs = result["jobs"]
    store = open_store(ledger)
    try:
        missed_devices = record_truth(store, run_id, devices)
        fig = figures(store, run_id)
        picked_t = sorted(int(r[0]) for r in store.query(
            "SELECT t_ns FROM job_ends WHERE run_id = ? AND outcome = 'picked'", [run_id]))
        alarms = run_alarms(store, run_id)
    finally:
        store.close()
    ppm = None
    if len(picked_t) >= 2 and picked_t[-1] > picked_t[0]:
        ppm = (len(picked_t) - 1) / ((picked_t[-1] - picked_t[0]) * 1e-9) * 60.0
    vision: dict[str, Any] = {}
    vpath = out / "vision.json"
    if vpath.exists():
        vision = json.loads(vpath.read_text())
    battery = fig["battery_devices"]
    return {
        "run_id": run_id,
        "ledger": ledger,
        "devices": fig["devices"],
        "battery_devices": battery,
        "removed": fig["removed"],
        "removed_share": fig["removed"] / battery if battery else None,
        "missed": fig["missed"],
        "false_picks": fig["false_picks"],
        "picks_per_minute": ppm,
        "grip_error_rms_mm": plant["grip_error_rms_mm"],
        "grip_error_max_mm": plant["grip_error_max_mm"],
        "tracking_error_rms_mm": plant["tracking_error_rms_mm"],
        "tracking_error_max_mm": plant["tracking_error_max_mm"],
        "cycle": {**result["cycle"], "watchdog_trips": result.get("watchdog_trips", 0),
                  "operator_resets": result.get("resets", []),
                  "operator_gave_up": result.get("operator_gave_up", "")},
        "outcomes": plant["outcomes"],
        "missed_devices": missed_devices,
        "jobs": len(jobs),
        "job_overflows": result["overflows"],
        "alarms": alarms,  # every raise, clear and acknowledgement of the run, from the ledger
        "controller": {"counters": result["counters"], "final_state": result["final_state"],
                       "fault": result["fault"], "time": result.get("time", [])},
        "vision": {k: vision.get(k) for k in ("worker", "fusion", "acquisition")},
        "run": {"transport": result.get("transport"), "lockstep": opts.lockstep, "devices_asked": opts.devices,
                "battery_share": opts.battery_share, "belt_speed_m_s": opts.belt_speed_m_s,
                "spacing_mm": opts.pitch_mm, "seed": opts.seed, "belt_time_s": plant["time_s"],
                "wall_s": result["wall_s"], "interrupted": result["interrupted"],
                "vision_waits": result["vision_waits"], "vision_restarts": result.get("vision_restarts", 0),
                "belt_slip_mm": plant.get("belt_slip_mm"), "longest_plant_step_ms": plant.get("longest_step_ms")},
        "cpu_share": result.get("cpu", {}),  # real time: each process's CPU, as a share of one core
    }


def write_plots(cfg: CellConfig, result: dict[str, Any], out: Path) -> dict[str, str]:
    """trajectory.png, eef.png and xray_windows.png in ``out``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths: dict[str, str] = {}
    npz = out / "plant.npz"
    if npz.exists():
        with np.load(npz) as z:
            t, ref, act = z["t_s"], z["reference_mm"], z["actual_mm"]
        if len(t) > 10:
            # one pick: from 1.2 s before the first grip to 1.5 s after it (or the first 3 s); plant time
            grip = [d["gripped_at_s"] for d in result["plant"]["device_list"] if d["gripped_at_s"]]
            t_grip = min(grip) if grip else float(t[0]) + 1.5
            sel = (t >= t_grip - 1.2) & (t <= t_grip + 1.5)
            if sel.sum() < 10:
                sel = t <= t[0] + 3.0
            ts, rs, acs = t[sel], ref[sel], act[sel]
            knots = np.linspace(ts[0], ts[-1], 12)
            lin = np.stack([np.interp(ts, knots, np.interp(knots, ts, rs[:, k])) for k in range(3)], axis=1)
            fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
            for k, name in enumerate("xyz"):
                axes[k].plot(ts, rs[:, k], label="reference (controller setpoints, FK)")
                axes[k].plot(ts, acs[:, k], "--", label="executed (MuJoCo joints, FK)")
                axes[k].plot(ts, lin[:, k], ":", label="linear interpolation (12 knots of the reference)")
                axes[k].set_ylabel(f"{name} (mm, robot frame)")
            axes[0].legend(fontsize=7)
            axes[-1].set_xlabel("time (s)")
            fig.suptitle("one pick: executed trajectory against the reference (cf. the paper's Fig. 8)")
            fig.tight_layout()
            p = out / "trajectory.png"
            fig.savefig(p, dpi=110)
            plt.close(fig)
            paths["trajectory"] = str(p)
            dt = np.gradient(ts)
            vel = np.gradient(acs, axis=0) / dt[:, None]
            fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
            for k, name in enumerate("xyz"):
                axes[0].plot(ts, acs[:, k], label=name)
                axes[1].plot(ts, vel[:, k] / 1000.0, label=f"v{name}")
            axes[1].plot(ts, np.linalg.norm(vel, axis=1) / 1000.0, "k", label="|v|")
            axes[0].set_ylabel("EEF position (mm)")
            axes[1].set_ylabel("EEF velocity (m/s)")
            axes[1].set_xlabel("time (s)")
            axes[0].legend(fontsize=7)
            axes[1].legend(fontsize=7)
            fig.tight_layout()
            p = out / "eef.png"
            fig.savefig(p, dpi=110)
            plt.close(fig)
            paths["eef"] = str(p)
    windows = sorted((out / "windows").glob("*.png")) if (out / "windows").exists() else []
    if windows:
        import cv2

        images = [cv2.imread(str(w)) for w in windows[:3]]
        # half size, each piece as tall as it is (pieces cut at open belt are of any length)
        tiles = [cv2.resize(im, (1000, max(1, round(im.shape[0] * 1000 / im.shape[1])))) for im in images
                 if im is not None]
        p = out / "xray_windows.png"
        cv2.imwrite(str(p), np.concatenate(tiles, axis=0))
        paths["xray_windows"] = str(p)
    return paths


def format_report(report: dict[str, Any]) -> str:
    """The report as a short table for the terminal."""
    def f(v: Any, fmt: str = ".2f") -> str:
        return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)

    c = report["cycle"]
    r = report["run"]
    lines = [
        f"simulated cell: {r['transport']}, {'lockstep' if r['lockstep'] else 'real time'}, belt "
        f"{r['belt_speed_m_s']} m/s, {r['belt_time_s']:.0f} s of belt in {r['wall_s']:.0f} s",
        f"devices seen                 {report['devices']}",
        f"battery devices              {report['battery_devices']}",
        f"removed                      {report['removed']} ({f(100 * (report['removed_share'] or 0), '.1f')} %)",
        f"missed                       {sum(report['missed'].values())} {report['missed'] or ''}",
        f"battery-free wrongly picked  {report['false_picks']}",
        f"picks per minute             {f(report['picks_per_minute'], '.1f')}",
        f"grip position error RMS      {f(report['grip_error_rms_mm'])} mm (max {f(report['grip_error_max_mm'])})",
        f"tracking error RMS           {f(report['tracking_error_rms_mm'])} mm (max "
        f"{f(report['tracking_error_max_mm'])})",
        f"cycle lateness p50 / p99     {f(c['late_p50_us'], '.1f')} / {f(c['late_p99_us'], '.1f')} µs "
        f"({c['clock']} clock), {c['overruns']} overruns in {c['cycles']} cycles",
    ]
    if c.get("watchdog_trips"):
        lines.append(f"watchdog trips               {c['watchdog_trips']}")
    for t in report["controller"].get("time", []):
        busy = sum(v for k, v in t["seconds_in"].items() if k not in ("idle", "homing", "paused", "fault", "estop"))
        lines.append(f"robot {t['robot']} time                 busy {busy:.1f} s; waiting for the planner "
                     f"{t['admission_wait_s']:.1f} s to admit, {t['place_wait_s']:.1f} s at the lift's top")
    if report.get("cpu_share"):
        lines.append("CPU (share of one core)      " + ", ".join(
            f"{name} {100 * share:.0f} %" for name, share in report["cpu_share"].items()))
    for a in report.get("alarms", []):
        lines.append(f"alarm {a['event']:<22} {a['alarm']} {a['t_s']:.1f} s into the run: {a['detail']}")
    if c.get("operator_resets"):
        lines.append(f"faults reset by the simulated operator: {len(c['operator_resets'])} "
                     f"({'; '.join(sorted(set(c['operator_resets'])))})")
    if c.get("operator_gave_up"):
        lines.append(f"the simulated operator gave up: '{c['operator_gave_up']}' came back after every reset")
    if r["interrupted"]:
        lines.append("interrupted by Ctrl-C: the report covers the run so far")
    return "\n".join(lines)


def compare_runs(a: str | Path, b: str | Path) -> dict[str, Any]:
    """Device for device, where two runs of the same belt (e.g. one seed in lockstep and in real time) differ.

    Reads each run's ``plant.json``; a device *agrees* when both runs removed it or both did not, and when
    both picked it or neither did. Raises ValueError when the runs did not carry the same devices (another
    seed, count or spacing).
    """
    runs = [json.loads((Path(p) / "plant.json").read_text()) for p in (a, b)]
    lists = [{d["device_id"]: d for d in r["device_list"] if d["scanned"]} for r in runs]
    if sorted(lists[0]) != sorted(lists[1]) or any(
            lists[0][k]["kind"] != lists[1][k]["kind"] for k in lists[0]):
        raise ValueError(f"{a} and {b} did not run the same belt")
    differ = []
    for k in sorted(lists[0]):
        da, db = lists[0][k], lists[1][k]
        removed = (da["outcome"] == "in bin", db["outcome"] == "in bin")
        picked = (da["gripped_at_s"] is not None, db["gripped_at_s"] is not None)
        if removed[0] != removed[1] or picked[0] != picked[1]:
            differ.append({"device_id": k, "kind": da["kind"], "has_battery": da["has_battery"],
                           "outcome": [da["outcome"], db["outcome"]]})
    return {"devices": len(lists[0]), "differ": differ, "agree": len(lists[0]) - len(differ)}
