"""The operator's text HMI: a Textual app over the controller's status/command endpoint.

The app reads typed status snapshots (:class:`cell.io.links.status.StatusSnapshot`, decoded and checked by
:class:`cell.io.links.endpoint.StatusClient`; besides it, ``cell`` gives it only the state names,
:mod:`cell.states.names`; DESIGN.md §2) and sends operator
commands as messages. Each panel is a pure function of a snapshot (:data:`PANELS`), and every field of the
snapshot shows in one (tests/hmi/test_render.py). It fits 80×24 and grows with the terminal:

* a state bar (cell state, fault reason, bus and its recovery, belt speed, valve, vacuum, whether the vision
  worker is alive and how often it was restarted);
* the current job and the queue with each device's x, y and time to the pick window (negative: it has
  reached it);
  the counters; the alarms (active, acknowledged or waiting for acknowledgement; `a` acknowledges them);
* the drive table, cycle timing, recent events;
* a command line that says how the last command went (a refused one with the controller's reason);
* the key bindings in the footer.

The `e` key is a software quick stop sent over the network, not a safety function: the plant's hard-wired
safety chain (STO of the drives, a safety relay, guarding; decision 0027) stops the robot safely, this
does not. Leaving e-stop (reset while the cell is in e-stop) asks for confirmation first. When the connection is lost a
banner says so and the app reconnects every :data:`RETRY_S`; a refused token is said plainly and not retried.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

from rich.text import Text
from textual.app import App, ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.screen import ModalScreen, Screen
from textual.widget import Widget
from textual.widgets import Footer, Static

from cell.io.links.endpoint import JobRow, Reply, StatusClient, StatusSnapshot
from cell.states.names import PICKING, State

RETRY_S = 0.5
"""Seconds between reconnection attempts."""
BELT_STEP_MM_S = 50.0
"""How much ``+``/``-`` change the belt speed (simulation only)."""
BELT_MAX_MM_S = 2000.0
DEFAULT_URL = "ws://127.0.0.1:8765"
TOKEN_ENV = "CELL_HMI_TOKEN"

STATE_STYLE: dict[str, str] = {State.IDLE: "bold black on green", State.PAUSED: "bold black on yellow",
                               State.HOMING: "bold black on cyan", State.FAULT: "bold white on red",
                               State.ESTOP: "bold white on red"}
DRIVE_SHORT = {"NOT_READY_TO_SWITCH_ON": "not ready", "SWITCH_ON_DISABLED": "sw-on dis",
               "READY_TO_SWITCH_ON": "ready", "SWITCHED_ON": "switch on", "OPERATION_ENABLED": "op enabled",
               "QUICK_STOP_ACTIVE": "quick stop", "FAULT_REACTION_ACTIVE": "flt react", "FAULT": "FAULT"}


def state_label(state: str) -> str:
    """What the state bar calls a state: those of a pick in progress (:data:`cell.states.names.PICKING`) are
    'running (…)'."""
    if state in PICKING:
        return f"running ({state})"
    return "E-STOP" if state == State.ESTOP else state


def _why(exc: BaseException) -> str:
    """A short reason for a failed or lost connection."""
    if isinstance(exc, OSError) or not str(exc):
        return type(exc).__name__
    return f"{type(exc).__name__}: {str(exc)[:60]}"


def _num(value: float | None, fmt: str, missing: str = "—") -> str:
    return missing if value is None else format(value, fmt)


def render_state(s: StatusSnapshot) -> Text:
    """The state bar: state, bus (and its recovery, while there is one), belt, valve, vacuum, vision; the fault."""
    style = STATE_STYLE.get(s.state, "bold black on green" if s.state in PICKING else "bold")
    t = Text()
    t.append(f" {state_label(s.state)} ", style=style)
    t.append(f"  bus {s.bus}")
    if s.bus_recovery != "ok":
        t.append(f" ({s.bus_recovery})", style="bold yellow" if s.bus_recovery == "recovering" else "bold red")
    t.append(f"  belt {s.belt_speed_mm_s:.0f} mm/s")
    t.append(f"  valve {'on' if s.valve else 'off'}  vacuum {'on' if s.vacuum else 'off'}")
    vision = s.vision
    if vision is not None:
        flat = f" (flat field {vision.flat_age_h:.1f} h old)" if vision.flat_age_h is not None else ""
        if vision.alive:
            t.append("  vision ok" + flat)
        else:
            silent = vision.silent_s
            t.append("  vision LOST", style="bold red")
            t.append(flat)
            t.append("\nvision: ", style="bold red")
            t.append("no heartbeat " + (f"for {silent:.1f} s" if silent is not None else "yet")
                     + ": devices scanned now get no decision", style="red")
        if vision.restarts:
            t.append(f"  (restarted {vision.restarts}×)", style="yellow")
        if vision.lines_lost:
            t.append(f"  {vision.lines_lost} scanner lines lost", style="bold yellow")
    if s.fault:
        t.append("\nfault: ", style="bold red")
        t.append(s.fault, style="red")
    if s.state == "estop":
        t.append("\nsoftware quick stop, not a safety function: the plant's safety chain is", style="yellow")
    return t


def _job_line(job: JobRow) -> str:
    return (f"{job.job:>4} {job.device:>4} {job.x_mm:6.1f} {job.y_mm:6.1f} "
            f"{_num(job.to_window_s, '6.2f'):>6}")


def render_queue(s: StatusSnapshot, rows: int = 10) -> Text:
    """The current job (▶, bold) and the queue, each with where it is and its time to the pick window."""
    t = Text()
    t.append("  job  dev   x mm   y mm  win s", style="dim")
    if s.job is not None:
        t.append("\n▶" + _job_line(s.job), style="bold")
    else:
        t.append("\n▶ no job in progress", style="dim")
    for row in s.queue[:rows]:
        t.append("\n " + _job_line(row))
    if not s.queue:
        t.append("\n  queue empty", style="dim")
    return t


def render_counters(s: StatusSnapshot) -> Text:
    """Jobs, picked, missed by reason, queue overflows; on a line of several robots, then each robot's state,
    job, picked, passed on and missed."""
    c = s.counters
    total = sum(c.missed.values())
    t = Text()
    t.append(f"jobs      {c.jobs:>5}\npicked    {c.picked:>5}\n")
    t.append(f"missed    {total:>5}", style="bold red" if total else "")
    for reason, n in sorted(c.missed.items()):
        t.append(f"\n {n:>4} {reason}", style="red")
    t.append(f"\noverflows {c.queue_overflows:>5}", style="bold red" if c.queue_overflows else "")
    if len(s.robots) > 1:
        t.append("\nrobot state     job  v/vac jobs pick pass miss", style="dim")
        for r in s.robots:
            style = "bold red" if r.state in ("fault", "estop") else "yellow" if r.state == "paused" else ""
            job = str(r.job) if r.job is not None else "—"
            t.append(f"\n{r.name.removeprefix('robot '):>5} {r.state[:8]:<8} {job:>4}  {'V' if r.valve else '-'}/"
                     f"{'on ' if r.vacuum else 'off'} {r.jobs:>4} {r.picked:>4} {r.passed:>4} {r.missed:>4}",
                     style=style)
            if r.fault:
                t.append(f"\n      {r.fault}", style="red")
    return t


def _drive_label(name: str) -> str:
    """A drive's name in six columns: ``arm 2``, or ``r3 a2`` for robot 3's arm 2 on a line."""
    return name.replace("robot ", "r").replace(" arm ", " a")[:6]


def render_drives(s: StatusSnapshot) -> Text:
    """Drive table: state, position, following error, fault code."""
    t = Text()
    t.append("drive  state      pos rad  f.err  fault", style="dim")
    for d in s.drives:
        line = (f"\n{_drive_label(d.name):<6} {DRIVE_SHORT.get(d.state, d.state.lower())[:10]:<10} "
                f"{d.position_rad:7.4f}  {d.following_error:>5d}  ")
        t.append(line, style="bold red" if d.state.startswith("FAULT") else "")
        t.append(f"0x{d.error_code:04X}" if d.error_code else "—", style="bold red" if d.error_code else "")
    return t


def render_cycle(s: StatusSnapshot) -> Text:
    """Cycle timing: lateness p50/p99/max, execution p99, overruns."""
    c = s.cycle
    if c is None:
        return Text("no cycles yet", style="dim")
    t = Text(f"late p50 {c.late_p50_us:.1f}  p99 {c.late_p99_us:.1f}  max {c.late_max_us:.1f} µs\n"
             f"exec p99 {c.exec_p99_us:.1f} µs  ")
    t.append(f"overruns {c.overruns}", style="bold red" if c.overruns else "")
    return t


def render_events(s: StatusSnapshot) -> Text:
    """Recent state changes, newest last; then the last three jobs' ends."""
    t = Text("\n".join(f"{e.t_s:9.3f} s  → {e.state}" for e in s.events) if s.events else "none yet",
             style="" if s.events else "dim")
    line = len(s.robots) > 1
    for e in s.recent[-3:]:
        t.append(f"\njob {e.job} dev {e.device} " + (f"r{e.robot} " if line else "") + e.outcome
                 + (f": {e.reason}" if e.reason else ""),
                 style="green" if e.outcome == "picked" else "yellow" if e.outcome == "passed" else "red")
    return t


def render_alarms(s: StatusSnapshot) -> Text:
    """The listed alarms, oldest first, two lines each: ACTIVE (bold red: not acknowledged), active (red:
    acknowledged) or CLEARED (yellow: waiting for acknowledgement), the alarm and when it was raised; then
    what it says. `a` acknowledges them all."""
    if not s.alarms:
        return Text("none", style="dim")
    t = Text()
    for k, a in enumerate(s.alarms):
        if a.active:
            tag, style = ("active", "red") if a.acked else ("ACTIVE", "bold red")
        else:  # cleared and acknowledged leaves the list: "cleared" only shows between two snapshots
            tag, style = ("cleared", "dim") if a.acked else ("CLEARED", "yellow")
        t.append(("\n" if k else "") + f"{tag:<8}{a.code} {a.raised_s:.1f} s", style=style)
        t.append(f"\n  {a.detail}", style=style)
    return t


PANELS: dict[str, Callable[[StatusSnapshot], Text]] = {
    "#statebar": render_state, "#queue": render_queue, "#counters": render_counters, "#drives": render_drives,
    "#cycle": render_cycle, "#events": render_events, "#alarms": render_alarms,
}
"""Each widget of the main screen and the pure function that renders a snapshot into it."""


def render_all(s: StatusSnapshot) -> dict[str, Text]:
    """Every panel's text for ``s`` (what :meth:`HmiApp.show_status` puts on the screen)."""
    return {selector: render(s) for selector, render in PANELS.items()}


class ConfirmScreen(ModalScreen[bool]):
    """A yes/no question: ``y`` confirms, ``n`` or Escape cancels."""

    BINDINGS: ClassVar[list[BindingType]] = [Binding("y", "answer(True)", "yes"),
                                             Binding("n,escape", "answer(False)", "no")]
    DEFAULT_CSS = """
    ConfirmScreen { align: center middle; }
    ConfirmScreen > Vertical { width: 60; max-width: 95%; height: auto; border: thick $error;
                               background: $surface; padding: 1 2; }
    ConfirmScreen #question { text-style: bold; }
    """

    def __init__(self, question: str) -> None:
        super().__init__()
        self.question = question

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Static(self.question, id="question", markup=False)
            yield Static("press y to confirm, n or Esc to cancel", id="hint")

    def action_answer(self, yes: bool) -> None:
        self.dismiss(yes)


class HmiApp(App[None]):
    """The operator HMI for the controller at ``url`` (see the module docstring)."""

    TITLE = "cell HMI"
    ENABLE_COMMAND_PALETTE = False
    CSS = """
    Screen { layout: vertical; }
    #banner { display: none; height: auto; padding: 0 1; background: $error; color: $text; text-style: bold; }
    #banner.shown { display: block; }
    #statebar { height: auto; padding: 0 1; background: $panel; }
    #body { height: 1fr; }
    #body.stale { opacity: 60%; }
    #left { width: 45%; }
    #right { width: 55%; }
    .panel { border: round $primary; border-title-color: $text; padding: 0 1; }
    #queue { height: 1fr; }
    #counters, #drives, #cycle, #alarms { height: auto; }
    #events { height: 1fr; }
    #message { height: 1; padding: 0 1; }
    """
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("s", "command('start')", "start"),
        Binding("t", "command('stop')", "stop", show=False),  # the same as pause: the footer shows that one
        Binding("p", "command('pause')", "pause"),
        Binding("r", "command('resume')", "resume"),
        # a software quick stop over the network: never a safety function (the plant's hard-wired chain is;
        # decision 0027)
        Binding("e", "command('estop')", "quick stop", priority=True),
        Binding("a", "command('acknowledge')", "ack"),
        Binding("x", "reset", "reset"),
        Binding("h", "command('home')", "home"),
        Binding("plus,equals_sign", "belt(1)", "belt", key_display="+/-"),
        Binding("minus", "belt(-1)", "belt", key_display="-", show=False),
        Binding("q", "quit", "quit"),
    ]

    def __init__(self, url: str, token: str) -> None:
        super().__init__()
        self.url = url
        self.token = token
        self.client: StatusClient | None = None
        self.status: StatusSnapshot | None = None
        """The latest snapshot (None before the first)."""
        self.pushes = 0
        """Status snapshots shown so far."""
        self.connected = False
        self.refused: str | None = None
        """The controller's reason when it refused our token (then the app stops trying)."""
        self.attempts = 0
        """Failed connection attempts since the last connection."""
        self.last_reply: Reply | None = None
        self._belt_target: float | None = None
        self._home: Screen[Any] | None = None
        self._closing = False
        self._estop_sent = False

    # --- layout ---------------------------------------------------------------------------------
    def compose(self) -> ComposeResult:
        yield Static(id="banner", markup=False)
        yield Static(Text("waiting for status…", style="dim"), id="statebar")
        with Horizontal(id="body", classes="stale"):
            with Vertical(id="left"):
                yield self._panel("queue", "job & queue")
                yield self._panel("counters", "counters")
                yield self._panel("alarms", "alarms")
            with Vertical(id="right"):
                yield self._panel("drives", "drives")
                yield self._panel("cycle", "cycle (µs)")
                yield self._panel("events", "recent events")
        yield Static(id="message", markup=False)
        yield Footer(compact=True)

    @staticmethod
    def _panel(widget_id: str, title: str) -> Static:
        w = Static("", id=widget_id, classes="panel")
        w.border_title = title
        return w

    def _part(self, selector: str) -> Widget:
        """A widget of the main screen (``App.query_one`` searches the active screen: the modal while it is up)."""
        return (self._home or self.screen).query_one(selector)

    def _static(self, selector: str) -> Static:
        """A text widget of the main screen."""
        return (self._home or self.screen).query_one(selector, Static)

    def on_mount(self) -> None:
        self._home = self.screen
        self._show_banner(f"connecting to {self.url}…")
        self.run_worker(self._connection(), name="connection", exclusive=True, group="connection")

    async def on_unmount(self) -> None:
        """Close the connection cleanly (the endpoint then lets go of it at once)."""
        self._closing = True
        client, self.client = self.client, None
        if client is not None:
            with contextlib.suppress(Exception):
                await client.close()

    # --- connection -----------------------------------------------------------------------------
    async def _connection(self) -> None:
        """Connect, show status pushes; on loss show the banner and retry every RETRY_S."""
        while self._live():
            client = StatusClient(self.url, self.token)
            try:
                await client.connect(timeout_s=2.0)
            except PermissionError as exc:
                if self._live():
                    self._on_refused(str(exc) or "refused")
                return
            except Exception as exc:  # refused socket, timeout, handshake: all mean "not there (yet)"
                if not self._live():
                    return
                self.attempts += 1
                self._on_lost(f"retry {self.attempts}: {_why(exc)}")
                await asyncio.sleep(RETRY_S)
                continue
            if not self._live():
                await client.close()
                return
            self.client = client
            self._on_connected()
            why = "closed by the controller"
            try:
                async for snapshot in client.messages():
                    if not self._live():
                        break
                    self.show_status(snapshot)
            except Exception as exc:  # an abnormal close
                why = _why(exc)
            finally:
                self.client = None
                with contextlib.suppress(Exception):
                    await client.close()
            if not self._live():
                return
            self._on_lost(why)
            await asyncio.sleep(RETRY_S)

    def _live(self) -> bool:
        """The app still runs and shows things (false from the start of shutdown: its widgets go first)."""
        return self.is_running and not self._closing

    def _show_banner(self, text: str) -> None:
        banner = self._static("#banner")
        banner.update(text)
        banner.add_class("shown")

    def _on_connected(self) -> None:
        self.connected = True
        self.attempts = 0
        self._belt_target = None
        self._static("#banner").remove_class("shown")
        self._part("#body").remove_class("stale")
        self.set_message(Text(f"connected to {self.url}", style="green"))

    def _on_lost(self, why: str) -> None:
        was = self.connected
        self.connected = False
        self._part("#body").add_class("stale")
        if was:
            self.set_message(Text(""))
        head = "CONNECTION LOST" if was or self.status is not None else "NOT CONNECTED"
        self._show_banner(f"⚠ {head} — reconnecting to {self.url} every {RETRY_S:g} s ({why})")

    def _on_refused(self, reason: str) -> None:
        self.connected = False
        self.refused = reason
        self._part("#body").add_class("stale")
        self._show_banner(f"⛔ REFUSED by the controller at {self.url}: {reason}. "
                          f"Check --token or ${TOKEN_ENV}; not retrying (q quits).")
        self.set_message(Text(f"refused: {reason}", style="bold red"))

    # --- status ---------------------------------------------------------------------------------
    def show_status(self, s: StatusSnapshot) -> None:
        """Show one snapshot."""
        self.status = s
        self.pushes += 1
        if s.state == "estop":
            self._estop_sent = False
        for selector, text in render_all(s).items():
            self._static(selector).update(text)

    def set_message(self, text: Text) -> None:
        """The command line under the panels."""
        if not self._live():
            return
        self._static("#message").update(text)

    # --- commands -------------------------------------------------------------------------------
    def action_command(self, name: str, **args: Any) -> None:
        """Send ``name`` to the controller (the reply shows in the command line)."""
        if name == "estop":
            self._estop_sent = True  # until a snapshot shows it, a reset must still ask
        self.run_worker(self.send_command(name, **args), group="commands")

    def action_reset(self) -> None:
        """Reset faults; leaving e-stop asks first."""
        if self._estop_sent or (self.status is not None and self.status.state == "estop"):
            def answered(yes: bool | None) -> None:
                if yes:
                    self.action_command("reset")
                else:
                    self.set_message(Text("reset cancelled: the cell stays in e-stop", style="yellow"))

            self.push_screen(ConfirmScreen("Leave E-STOP? The drives will be reset and the robot homes."), answered)
            return
        self.action_command("reset")

    def action_belt(self, direction: int) -> None:
        """Belt speed ± BELT_STEP_MM_S (simulation)."""
        measured = self.status.belt_speed_mm_s if self.status is not None else None
        base = self._belt_target
        if base is None:
            if measured is None:
                self.set_message(Text("belt speed not known yet", style="yellow"))
                return
            base = round(float(measured) / 10.0) * 10.0
        target = min(BELT_MAX_MM_S, max(0.0, base + direction * BELT_STEP_MM_S))
        self._belt_target = target
        self.action_command("belt_speed", speed_mm_s=target)

    async def send_command(self, name: str, **args: Any) -> Reply | None:
        """Send a command and show the outcome; the reply, or None if it could not be sent or went unanswered."""
        label = name if not args else f"{name} {' '.join(f'{v:g}' for v in args.values())}"
        client = self.client
        if client is None or not self.connected:
            if name == "estop":
                self._estop_sent = False
            self.set_message(Text(f"{label}: not sent, not connected", style="bold red"))
            self.notify(f"{label} not sent: no connection to the controller", severity="error")
            return None
        try:
            reply = await client.command(name, **args)
        except TimeoutError:
            self.set_message(Text(f"{label}: no reply from the controller", style="bold red"))
            return None
        except Exception as exc:  # the connection went while sending
            self.set_message(Text(f"{label}: not sent ({type(exc).__name__})", style="bold red"))
            return None
        self.last_reply = reply
        reason = reply.reason
        if reply.ok:
            self.set_message(Text(f"{label}: ok" + (f" — {reason}" if reason else ""), style="green"))
        else:
            if name == "belt_speed":
                self._belt_target = None
            self.set_message(Text(f"{label} refused: {reason or 'no reason given'}", style="bold red"))
            self.notify(reason or "no reason given", title=f"{name} refused", severity="warning")
        return reply


def parse_args(argv: Sequence[str] | None = None) -> tuple[str, str]:
    """``--url`` and the token (``--token``, else ``$CELL_HMI_TOKEN``); exits with a usage error without one."""
    p = argparse.ArgumentParser(prog="cell hmi", description="The operator's text HMI of the sorting cell.")
    p.add_argument("--url", default=DEFAULT_URL, help=f"the controller's status endpoint (default {DEFAULT_URL})")
    p.add_argument("--token", default=None, help=f"the endpoint's token (default: ${TOKEN_ENV})")
    a = p.parse_args(argv)
    token = a.token if a.token is not None else os.environ.get(TOKEN_ENV, "")
    if not token:
        p.error(f"no token: pass --token or set ${TOKEN_ENV}")
    return str(a.url), str(token)


def main(argv: Sequence[str] | None = None) -> int:
    """``cell hmi``: run the HMI against the controller's endpoint; 1 if the token was refused, else 0."""
    url, token = parse_args(argv)
    app = HmiApp(url, token)
    app.run()
    if app.refused:
        print(f"cell hmi: refused by {url}: {app.refused}", file=sys.stderr)
        return 1
    return 0
