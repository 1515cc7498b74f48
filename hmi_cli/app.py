"""The operator's text HMI: a Textual app over the controller's status/command endpoint.

The app reads status snapshots (:class:`cell.io.links.endpoint.StatusClient`; besides it, ``cell`` gives it only
the state names, :mod:`cell.states.names`; DESIGN.md §2) and sends operator commands as messages. It fits 80×24
and grows with the terminal:

* a state bar (cell state, fault reason, bus, belt speed, valve, vacuum, whether the vision worker is alive);
* the current job and the queue with each job's time to the pick window (negative: it has reached it);
  the counters;
* the drive table, cycle timing, recent events;
* a command line that says how the last command went (a refused one with the controller's reason);
* the key bindings in the footer.

Leaving e-stop (reset while the cell is in e-stop) asks for confirmation first. When the connection is lost a
banner says so and the app reconnects every :data:`RETRY_S`; a refused token is said plainly and not retried.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import sys
from collections.abc import Sequence
from typing import Any, ClassVar

from rich.text import Text
from textual.app import App, ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.screen import ModalScreen, Screen
from textual.widget import Widget
from textual.widgets import Footer, Static

from cell.io.links.endpoint import StatusClient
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


def _num(value: Any, fmt: str, missing: str = "—") -> str:
    return missing if not isinstance(value, (int, float)) or isinstance(value, bool) else format(value, fmt)


def render_state(s: dict[str, Any]) -> Text:
    """The state bar."""
    state = str(s.get("state", "?"))
    style = STATE_STYLE.get(state, "bold black on green" if state in PICKING else "bold")
    t = Text()
    t.append(f" {state_label(state)} ", style=style)
    t.append(f"  bus {s.get('bus', '?')}  belt {_num(s.get('belt_speed_mm_s'), '.0f')} mm/s")
    t.append(f"  valve {'on' if s.get('valve') else 'off'}  vacuum {'on' if s.get('vacuum') else 'off'}")
    vision = s.get("vision")
    if isinstance(vision, dict):
        if vision.get("alive"):
            t.append("  vision ok")
        else:
            silent = vision.get("silent_s")
            t.append("  vision LOST", style="bold red")
            t.append("\nvision: ", style="bold red")
            t.append("no heartbeat " + (f"for {silent:.1f} s" if isinstance(silent, (int, float)) else "yet")
                     + ": devices scanned now get no decision", style="red")
    if s.get("fault"):
        t.append("\nfault: ", style="bold red")
        t.append(str(s["fault"]), style="red")
    return t


def _job_line(job: dict[str, Any]) -> str:
    to = job.get("to_window_s")
    when = _num(to, "6.2f")
    return f"{job.get('job', '?'):>4} {job.get('device', '?'):>5} {_num(job.get('x_mm'), '7.1f'):>7}  {when:>6}"


def render_queue(s: dict[str, Any], rows: int = 10) -> Text:
    """The current job (▶, bold) and the queue, each with its time to the pick window."""
    t = Text()
    t.append("  job   dev    x mm  window s", style="dim")
    job = s.get("job")
    if isinstance(job, dict):
        t.append("\n▶" + _job_line(job), style="bold")
    else:
        t.append("\n▶ no job in progress", style="dim")
    queue = s.get("queue") or []
    for row in queue[:rows]:
        if isinstance(row, dict):
            t.append("\n " + _job_line(row))
    if not queue:
        t.append("\n  queue empty", style="dim")
    return t


def render_counters(s: dict[str, Any]) -> Text:
    """Jobs, picked, missed by reason, queue overflows."""
    c = s.get("counters") or {}
    missed = c.get("missed") or {}
    total = sum(v for v in missed.values() if isinstance(v, int))
    t = Text()
    t.append(f"jobs      {c.get('jobs', 0):>5}\npicked    {c.get('picked', 0):>5}\n")
    t.append(f"missed    {total:>5}", style="bold red" if total else "")
    for reason, n in sorted(missed.items()):
        t.append(f"\n {n:>4} {reason}", style="red")
    overflows = c.get("queue_overflows", 0)
    t.append(f"\noverflows {overflows:>5}", style="bold red" if overflows else "")
    return t


def render_drives(s: dict[str, Any]) -> Text:
    """Drive table: state, position, following error, fault code."""
    t = Text()
    t.append("drive  state      pos rad  f.err  fault", style="dim")
    for d in s.get("drives") or []:
        state = str(d.get("state", "?"))
        code = d.get("error_code") or 0
        line = (f"\n{str(d.get('name', '?'))[:6]:<6} {DRIVE_SHORT.get(state, state.lower())[:10]:<10} "
                f"{_num(d.get('position_rad'), '7.4f'):>7}  {_num(d.get('following_error'), 'd'):>5}  ")
        t.append(line, style="bold red" if state.startswith("FAULT") else "")
        t.append(f"0x{code:04X}" if code else "—", style="bold red" if code else "")
    return t


def render_cycle(s: dict[str, Any]) -> Text:
    """Cycle timing: lateness p50/p99/max, execution p99, overruns."""
    c = s.get("cycle") or {}
    if not c:
        return Text("no cycles yet", style="dim")
    t = Text(f"late p50 {_num(c.get('late_p50_us'), '.1f')}  p99 {_num(c.get('late_p99_us'), '.1f')}  "
             f"max {_num(c.get('late_max_us'), '.1f')} µs\nexec p99 {_num(c.get('exec_p99_us'), '.1f')} µs  ")
    overruns = c.get("overruns", 0)
    t.append(f"overruns {overruns}", style="bold red" if overruns else "")
    return t


def render_events(s: dict[str, Any]) -> Text:
    """Recent state changes, newest last."""
    events = s.get("events") or []
    if not events:
        return Text("none yet", style="dim")
    return Text("\n".join(f"{_num(e.get('t_s'), '9.3f')} s  → {e.get('state', '?')}" for e in events))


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
    #counters, #drives, #cycle { height: auto; }
    #events { height: 1fr; }
    #message { height: 1; padding: 0 1; }
    """
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("s", "command('start')", "start"),
        Binding("t", "command('stop')", "stop"),
        Binding("p", "command('pause')", "pause"),
        Binding("r", "command('resume')", "resume"),
        Binding("e", "command('estop')", "e-stop", priority=True),
        Binding("x", "reset", "reset"),
        Binding("h", "command('home')", "home"),
        Binding("plus,equals_sign", "belt(1)", "belt", key_display="+"),
        Binding("minus", "belt(-1)", "belt", key_display="-"),
        Binding("q", "quit", "quit"),
    ]

    def __init__(self, url: str, token: str) -> None:
        super().__init__()
        self.url = url
        self.token = token
        self.client: StatusClient | None = None
        self.status: dict[str, Any] | None = None
        """The latest snapshot (None before the first)."""
        self.pushes = 0
        """Status snapshots shown so far."""
        self.connected = False
        self.refused: str | None = None
        """The controller's reason when it refused our token (then the app stops trying)."""
        self.attempts = 0
        """Failed connection attempts since the last connection."""
        self.last_reply: dict[str, Any] | None = None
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
                async for msg in client.messages():
                    if not self._live():
                        break
                    if msg.get("type") == "status" and isinstance(msg.get("data"), dict):
                        self.show_status(msg["data"])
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
    def show_status(self, s: dict[str, Any]) -> None:
        """Show one snapshot."""
        self.status = s
        self.pushes += 1
        if s.get("state") == State.ESTOP:
            self._estop_sent = False
        self._static("#statebar").update(render_state(s))
        self._static("#queue").update(render_queue(s))
        self._static("#counters").update(render_counters(s))
        self._static("#drives").update(render_drives(s))
        self._static("#cycle").update(render_cycle(s))
        self._static("#events").update(render_events(s))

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
        if self._estop_sent or (self.status is not None and self.status.get("state") == State.ESTOP):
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
        measured = self.status.get("belt_speed_mm_s") if self.status else None
        base = self._belt_target
        if base is None:
            if not isinstance(measured, (int, float)):
                self.set_message(Text("belt speed not known yet", style="yellow"))
                return
            base = round(float(measured) / 10.0) * 10.0
        target = min(BELT_MAX_MM_S, max(0.0, base + direction * BELT_STEP_MM_S))
        self._belt_target = target
        self.action_command("belt_speed", speed_mm_s=target)

    async def send_command(self, name: str, **args: Any) -> dict[str, Any] | None:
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
        reason = str(reply.get("reason") or "")
        if reply.get("ok"):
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
