"""What the ledger says: a run's figures, its devices, batteries removed by class and hour, misses by reason.

:func:`figures` is the one place the run report's removed / missed / false-pick figures are computed: from
the ledger's rows (the simulated cell's ``twin_devices`` truth, joined to the controller's ``job_ends``),
so ``report.json`` and ``cell ledger summary`` cannot disagree. A plant's ledger has no truth: there the
figures are the controller's (jobs picked, missed by reason) and the vision worker's (devices decided).
"""

from __future__ import annotations

import csv
import io
import time
from collections.abc import Sequence
from typing import Any

from cell.ledger.store import Store, rows_of


def runs(store: Store) -> list[dict[str, Any]]:
    """Every run in the ledger, oldest first: its id, cell, when it started, its processes, devices decided,
    jobs ended."""
    procs = store.query("SELECT run_id, MIN(cell), MIN(started_wall), COUNT(*) FROM processes GROUP BY run_id "
                        "ORDER BY MIN(started_wall)")
    dev = dict(store.query("SELECT run_id, COUNT(*) FROM devices GROUP BY run_id"))
    ends = dict(store.query("SELECT run_id, COUNT(*) FROM job_ends GROUP BY run_id"))
    return [{"run_id": r, "cell": c, "started": _date(t), "processes": int(n), "devices": int(dev.get(r, 0)),
             "job_ends": int(ends.get(r, 0))} for r, c, t, n in procs]


def latest_run(store: Store) -> str | None:
    """The id of the run that started last, or None for an empty ledger."""
    rows = store.query("SELECT run_id FROM processes ORDER BY started_wall DESC LIMIT 1")
    return str(rows[0][0]) if rows else None


def figures(store: Store, run_id: str) -> dict[str, Any]:
    """The run's figures (see the module docstring): ``devices`` (that entered the scanner: the twin's truth;
    None in a plant), ``battery_devices``, ``removed``, ``missed`` (reason → count), ``false_picks``, and
    always ``decided`` (devices the vision worker decided on), ``battery_decided``, ``jobs_ended``,
    ``picked``, ``missed_jobs`` (the controller's reason → count) and, on a line of several robots,
    ``by_robot`` (robot number from 1 → picked, passed on and missed jobs; a job passed on is counted where it
    ended, ``jobs_ended`` counts each job once)."""
    decided = store.query("SELECT COUNT(*), COALESCE(SUM(battery), 0) FROM devices WHERE run_id = ?", [run_id])[0]
    rows = store.query("SELECT robot, outcome, reason, COUNT(*) FROM job_ends WHERE run_id = ? "
                       "GROUP BY robot, outcome, reason", [run_id])
    ends = [(o, r, int(n)) for _, o, r, n in rows if o != "passed"]  # a pass is not an end: the job went on
    picked = sum(n for o, _, n in ends if o == "picked")
    missed_jobs: dict[str, int] = {}
    for _o, r, n in (e for e in ends if e[0] != "picked"):
        missed_jobs[str(r or "unknown")] = missed_jobs.get(str(r or "unknown"), 0) + n
    out: dict[str, Any] = {"run_id": run_id, "decided": int(decided[0]), "battery_decided": int(decided[1]),
                           "jobs_ended": sum(n for _, _, n in ends), "picked": picked,
                           "missed_jobs": missed_jobs}
    robots = sorted({int(r[0]) for r in rows})
    if len(robots) > 1:
        by: dict[int, dict[str, int]] = {k + 1: {"picked": 0, "passed": 0, "missed": 0} for k in robots}
        for robot, o, _r, n in rows:
            by[int(robot) + 1][str(o)] += int(n)
        out["by_robot"] = by
    truth = store.query("SELECT COUNT(*) FROM twin_devices WHERE run_id = ? AND scanned = 1", [run_id])[0][0]
    if not truth:
        out.update(devices=None, battery_devices=None, removed=None, missed=None, false_picks=None)
        return out
    battery = store.query("SELECT outcome, reason FROM twin_devices WHERE run_id = ? AND scanned = 1 AND "
                          "has_battery = 1", [run_id])
    missed: dict[str, int] = {}
    for outcome, reason in battery:
        if outcome != "in bin":
            key = str(reason or "unknown")
            missed[key] = missed.get(key, 0) + 1
    false_picks = store.query("SELECT COUNT(*) FROM twin_devices WHERE run_id = ? AND scanned = 1 AND "
                              "has_battery = 0 AND picked = 1", [run_id])[0][0]
    out.update(devices=int(truth), battery_devices=len(battery),
               removed=sum(1 for o, _ in battery if o == "in bin"), missed=missed, false_picks=int(false_picks))
    return out


def controller_clock(store: Store, run_id: str) -> tuple[float, int, str]:
    """The run controller's clock: its wall time at start (s), its clock's reading then (ns), and which clock
    (``wall``, the simulated one); ``(0.0, 0, "unknown")`` where the ledger has no controller row."""
    rows = store.query("SELECT started_wall, clock_origin_ns, clock FROM processes WHERE run_id = ? AND "
                       "process = 'controller'", [run_id])
    if not rows:
        return 0.0, 0, "unknown"
    return float(rows[0][0]), int(rows[0][1]), str(rows[0][2])


def job_ends(store: Store, run_id: str) -> list[dict[str, Any]]:
    """The run's job ends, each with its wall time (``at``: the controller's clock turned into a date;
    on the simulated clock, the run's start plus simulated time) and the device's battery classes."""
    wall0, origin, clock = controller_clock(store, run_id)
    classes = {int(j): c for j, c in store.query(
        "SELECT job_id, classes FROM devices WHERE run_id = ? AND job_id IS NOT NULL", [run_id])}
    out = []
    for r in rows_of(store, "job_ends", run_id, order=("t_ns", "job_id", "robot")):
        t = wall0 + (int(r["t_ns"]) - origin) * 1e-9
        out.append({**r, "at": _date(t), "at_s": t, "clock": clock, "classes": classes.get(int(r["job_id"]), "")})
    return out


def removed_by_class_and_hour(store: Store, run_id: str) -> list[dict[str, Any]]:
    """Batteries removed (picked jobs), counted per hour and battery class: a device holding a pouch and a
    button counts once under each."""
    counts: dict[tuple[str, str], int] = {}
    for e in job_ends(store, run_id):
        if e["outcome"] != "picked":
            continue
        hour = time.strftime("%Y-%m-%d %H:00", time.gmtime(e["at_s"]))
        for cls in (e["classes"] or "unknown").split(","):
            counts[(hour, cls)] = counts.get((hour, cls), 0) + 1
    return [{"hour": h, "class": c, "removed": n} for (h, c), n in sorted(counts.items())]


def misses_by_reason(store: Store, run_id: str) -> list[dict[str, Any]]:
    """Missed battery devices by reason (the twin's truth where there is one, else the controller's
    missed jobs)."""
    f = figures(store, run_id)
    by = f["missed"] if f["missed"] is not None else f["missed_jobs"]
    return [{"reason": k, "missed": v} for k, v in sorted(by.items(), key=lambda kv: (-kv[1], kv[0]))]


def devices(store: Store, run_id: str, since_s: float | None = None, until_s: float | None = None
            ) -> list[dict[str, Any]]:
    """The devices the vision worker decided on (without their crops), with the end of each one's job, in
    the period [since_s, until_s) of wall time where given."""
    ends = {int(e["job_id"]): e for e in job_ends(store, run_id) if e["outcome"] != "passed"}
    out = []
    for r in rows_of(store, "devices", run_id, order=("acquired_ns", "worker", "seq")):
        r.pop("crop_png", None)
        e = ends.get(int(r["job_id"])) if r["job_id"] is not None else None
        r["end"] = None if e is None else (e["outcome"] if e["reason"] is None else f"missed: {e['reason']}")
        r["ended_at"] = None if e is None else e["at"]
        t = e["at_s"] if e is not None else None
        if (since_s is not None or until_s is not None) and t is None:
            continue
        if since_s is not None and t is not None and t < since_s:
            continue
        if until_s is not None and t is not None and t >= until_s:
            continue
        out.append(r)
    return out


def _date(t: float | None) -> str:
    return "" if t is None else time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(float(t)))


def as_table(rows: Sequence[dict[str, Any]]) -> str:
    """Rows as a fixed-width text table (floats to 2 places)."""
    if not rows:
        return "(no rows)"
    cols = list(rows[0])

    def f(v: Any) -> str:
        return "—" if v is None else (f"{v:.2f}" if isinstance(v, float) else str(v))

    cells = [[f(r.get(c)) for c in cols] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(cols)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True))]
    lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)) for row in cells]
    return "\n".join(lines)


def as_csv(rows: Sequence[dict[str, Any]]) -> str:
    """Rows as CSV with a header line."""
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue()


def plot_removed(rows: Sequence[dict[str, Any]], path: str, title: str) -> None:
    """A bar chart of :func:`removed_by_class_and_hour`'s rows (stacked by class) to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hours = sorted({r["hour"] for r in rows})
    classes = sorted({r["class"] for r in rows})
    fig, ax = plt.subplots(figsize=(max(5.0, 0.8 * len(hours) + 3), 4))
    bottom = [0] * len(hours)
    for cls in classes:
        n = [sum(r["removed"] for r in rows if r["hour"] == h and r["class"] == cls) for h in hours]
        ax.bar(hours, n, bottom=bottom, label=cls)
        bottom = [a + b for a, b in zip(bottom, n, strict=True)]
    ax.set_ylabel("battery devices removed")
    ax.set_xlabel("hour (UTC)")
    ax.set_title(title)
    if classes:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
