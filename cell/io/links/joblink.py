"""The WebSocket job link: pick jobs from the vision worker to a controller on another host.

On one host jobs go through the shared-memory ring; on two (vision PC and robot PC, as in the paper) the
vision worker serves them with a :class:`JobLinkServer` and the controller takes them from a
:class:`JobLinkClient`, which is a :class:`~cell.io.links.jobs.JobSource` like the ring. Both sides run
``websockets`` on an asyncio loop in a thread of their own (a :class:`~cell.io.links.loopthread.LoopThread`,
as the status endpoint does); the worker's :meth:`JobLinkServer.publish` and the cycle's
:meth:`JobLinkClient.pop` never wait on the network.

Every job carries the worker's sequence number (1, 2, 3, … continuing across worker restarts). The server
keeps the last ``history`` jobs; a client says in its ``hello`` the last sequence number it holds and gets
every later job still in the history, then the live ones, in order. The client drops a job it already
holds (counted in ``doubled``) and counts the sequence numbers it never got (``gaps``: jobs that had left
the server's history, or that failed validation) into :attr:`JobLinkClient.overflows`, together with the
overflows the worker reports, and logs both: nothing is lost silently.

Messages are JSON text frames, each an object with ``"v": 1`` and a ``type``; both sides check the length
first (so an oversized message is answered, not a reason for the library to drop the link), then the
JSON, the version, the type and every field (:mod:`cell.io.links.validate`, as the status endpoint does),
and reject anything else with a logged reason (logger
``cell.io.links.joblink``) counted in ``rejected`` (reason → count). Protocol::

    → {"v": 1, "type": "hello", "token": "…", "resume_after": 41}
    ← {"v": 1, "type": "welcome", "server": "cell-vision", "instance": "9f…", "last_seq": 57,
       "oldest_seq": 1, "overflows": 0, "heartbeat_s": 1.0}
          or {"v": 1, "type": "error", "reason": "…"} and close 4001 (no hello, wrong token) / 4000 (malformed)
    ← {"v": 1, "type": "job", "seq": 42, "job": JOB}               42, 43, … 57, then live ones
    ← {"v": 1, "type": "stats", "instance": "9f…", "last_seq": 57, "oldest_seq": 1, "published": 57,
       "overflows": 0, "clients": 1}                               every heartbeat_s, and at once on an overflow
    ← {"v": 1, "type": "calibration", "flat_taken_s": 1766570400}   first of all, and again when it changes
    ← {"v": 1, "type": "acquisition", "instance": "9f…", "lines_lost": 0}   first, and again when it grows
    ← {"v": 1, "type": "error", "reason": "…"}                      answer to anything a client sends after hello

``calibration`` says when the worker's scanner calibration took its flat field, in seconds since 1970 (UTC;
0 where the calibration's record does not say): the controller raises its "calibration stale" alarm from
it. It is a message of its own, not a field of ``welcome`` or ``stats``, so that a client older than it
counts it as a message of a type it does not know and goes on taking jobs. ``acquisition`` is one of the
same kind: how many scanner lines the worker never got (a worker that fell more than the line ring behind);
a device in them gets no job, so the controller raises its "lines lost" alarm from it (the client adds up
the counts of successive server instances).

After ``hello`` a client sends nothing; anything it does send is answered with an ``error`` and otherwise
ignored. ``instance`` names one server object (it keeps history and counters across stop/start), so the
client can add up the overflow counts of successive servers. ``oldest_seq`` is ``last_seq + 1`` while
the history is empty. ``JOB`` (all fields required, no others)::

    {"job_id": int ≥ 0, "device_id": int ≥ 0,
     "centre_mm": [x, y],            finite, |·| ≤ 1e6 (belt frame B at acquisition)
     "size_mm": [length, width],     finite, 0 < · ≤ 1e6
     "angle_rad": float,             finite, |·| ≤ 2π
     "encoder_count": int,           signed 64-bit
     "acquired_ns": int ≥ 0, "window_id": int ≥ 0,   (64-bit)
     "batteries": [BATTERY, …]}      at most 64

    BATTERY = {"cls": "cylindrical" | "pouch" | "button" | "other", "centre_mm": [x, y],
               "size_mm": [length, width], "confidence": 0 ≤ float ≤ 1}

Integers are JSON integers (not booleans, not floats); NaN and infinities are refused.
"""

from __future__ import annotations

import asyncio
import bisect
import contextlib
import hmac
import inspect
import json
import logging
import math
import numbers
import secrets
import threading
from collections import deque
from collections.abc import Callable, Iterator
from typing import Any

import websockets
from websockets.asyncio.client import ClientConnection, connect
from websockets.asyncio.server import Server, ServerConnection, serve

from cell.io.links import validate as v
from cell.io.links.endpoint import VERSION
from cell.io.links.jobs import BATTERY_CLASSES, Battery, Job
from cell.io.links.loopthread import LoopThread
from cell.io.links.validate import ProtocolError

log = logging.getLogger("cell.io.links.joblink")

MAX_BATTERIES = 64
MAX_ABS_MM = 1e6
MAX_ANGLE_RAD = 2 * math.pi
_INT64_MAX = v.INT64_MAX
_MAX_TOKEN_CHARS = 1024
_MAX_TEXT_CHARS = 1000

# websockets ≥ 15 reads a proxy from the environment unless told not to; a plant link never wants one.
_NO_PROXY: dict[str, Any] = {"proxy": None} if "proxy" in inspect.signature(connect.__init__).parameters else {}


class LinkProtocolError(ProtocolError):
    """A message that breaks the job-link protocol; ``kind`` is the short reason counted in ``rejected``
    (and the text's first words)."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}", kind)


@contextlib.contextmanager
def _as_link_error(kind: str | None = None) -> Iterator[None]:
    """A :class:`ProtocolError` from the checks inside becomes a :class:`LinkProtocolError` of ``kind``
    (default: the check's own kind)."""
    try:
        yield
    except LinkProtocolError:
        raise
    except ProtocolError as exc:
        raise LinkProtocolError(kind or exc.kind, str(exc)) from None


# --- the job schema ------------------------------------------------------------------------------------
def job_to_dict(job: Job) -> dict[str, Any]:
    """The JSON form of ``job`` (see the module docstring); :class:`ProtocolError` if it breaks the schema.

    Numbers of other numeric types (numpy's, say) become plain ``int`` and ``float``; nothing else is
    converted, so a string or a NaN is refused here rather than by the receiver.
    """
    d: dict[str, Any] = {
        "job_id": _plain(job.job_id),
        "device_id": _plain(job.device_id),
        "centre_mm": [_plain(x) for x in job.centre_mm],
        "size_mm": [_plain(x) for x in job.size_mm],
        "angle_rad": _plain(job.angle_rad),
        "encoder_count": _plain(job.encoder_count),
        "acquired_ns": _plain(job.acquired_ns),
        "window_id": _plain(job.window_id),
        "batteries": [
            {"cls": b.cls, "centre_mm": [_plain(x) for x in b.centre_mm],
             "size_mm": [_plain(x) for x in b.size_mm], "confidence": _plain(b.confidence)}
            for b in job.batteries
        ],
    }
    job_from_dict(d)  # the same checks the receiver makes: never send what the other side refuses
    return d


def _plain(x: Any) -> Any:
    if isinstance(x, bool):
        return x
    if isinstance(x, numbers.Integral):
        return int(x)
    if isinstance(x, numbers.Real):
        return float(x)
    return x


_JOB_FIELDS = ("job_id", "device_id", "centre_mm", "size_mm", "angle_rad", "encoder_count", "acquired_ns",
               "window_id", "batteries")


def job_from_dict(d: Any) -> Job:
    """The :class:`Job` that ``d`` (parsed JSON: pairs as lists or tuples) describes, every field checked.

    Raises :class:`ProtocolError` (a :class:`LinkProtocolError` of kind ``bad job``) naming the first
    field that breaks the schema of the module docstring by its path (``job.batteries[0].confidence``).
    """
    with _as_link_error("bad job"):
        v.fields(d, "job", _JOB_FIELDS)
        batteries = v.array(d["batteries"], "job.batteries")
        if len(batteries) > MAX_BATTERIES:
            raise ProtocolError(f"job.batteries: {len(batteries)} batteries (at most {MAX_BATTERIES})")
        return Job(
            job_id=v.integer(d["job_id"], "job.job_id", 0),
            device_id=v.integer(d["device_id"], "job.device_id", 0),
            centre_mm=v.pair(d["centre_mm"], "job.centre_mm", MAX_ABS_MM),
            size_mm=v.pair(d["size_mm"], "job.size_mm", MAX_ABS_MM, positive=True),
            angle_rad=v.number(d["angle_rad"], "job.angle_rad", -MAX_ANGLE_RAD, MAX_ANGLE_RAD),
            encoder_count=v.integer(d["encoder_count"], "job.encoder_count"),
            acquired_ns=v.integer(d["acquired_ns"], "job.acquired_ns", 0),
            window_id=v.integer(d["window_id"], "job.window_id", 0),
            batteries=tuple(_battery(b, v.at("job.batteries", i)) for i, b in enumerate(batteries)),
        )


def _battery(b: Any, path: str) -> Battery:
    v.fields(b, path, ("cls", "centre_mm", "size_mm", "confidence"))
    return Battery(cls=v.choice(b["cls"], v.at(path, "cls"), BATTERY_CLASSES, "class"),
                   centre_mm=v.pair(b["centre_mm"], v.at(path, "centre_mm"), MAX_ABS_MM),
                   size_mm=v.pair(b["size_mm"], v.at(path, "size_mm"), MAX_ABS_MM, positive=True),
                   confidence=v.number(b["confidence"], v.at(path, "confidence"), 0.0, 1.0))


# --- messages --------------------------------------------------------------------------------------------
_Check = Callable[[Any, str], object]


def _seq0(x: Any, path: str) -> int:
    return v.integer(x, path, 0)


def _seq1(x: Any, path: str) -> int:
    return v.integer(x, path, 1)


def _text(limit: int) -> _Check:
    return lambda x, path: v.text(x, path, limit, 1)


def _period(x: Any, path: str) -> float:
    return v.number(x, path, 1e-3, 3600.0)


_MESSAGES: dict[str, dict[str, _Check]] = {
    "hello": {"token": _text(_MAX_TOKEN_CHARS), "resume_after": _seq0},
    "welcome": {"server": _text(64), "instance": _text(64), "last_seq": _seq0, "oldest_seq": _seq1,
                "overflows": _seq0, "heartbeat_s": _period},
    "job": {"seq": _seq1, "job": v.obj},
    "stats": {"instance": _text(64), "last_seq": _seq0, "oldest_seq": _seq1, "published": _seq0,
              "overflows": _seq0, "clients": _seq0},
    "calibration": {"flat_taken_s": _seq0},
    "acquisition": {"instance": _text(64), "lines_lost": _seq0},
    "error": {"reason": _text(_MAX_TEXT_CHARS)},
}


def parse_link_message(raw: str | bytes, allowed: tuple[str, ...], max_bytes: int = 65536) -> dict[str, Any]:
    """A message of one of the ``allowed`` types with every field checked, or :class:`LinkProtocolError`.

    The checks (:mod:`cell.io.links.validate`) run in this order, each with its ``kind``: ``oversized``
    (more than ``max_bytes`` UTF-8 bytes), ``binary frame``, ``not JSON`` (NaN and infinities included),
    ``not an object``, ``wrong version``, ``wrong type``, ``bad field`` (missing, unknown or out of range,
    named by its path: ``hello.resume_after``). A job's own content is checked by :func:`job_from_dict`.
    """
    with _as_link_error():
        msg = v.envelope(raw, VERSION, allowed, max_bytes=max_bytes, text_only=True)
    kind = msg["type"]
    spec = _MESSAGES[kind]
    with _as_link_error("bad field"):
        v.fields(msg, kind, ["v", "type", *spec])
        for key, check in spec.items():
            check(msg[key], v.at(kind, key))
    return msg


def _dumps(msg: dict[str, Any]) -> str:
    return json.dumps(msg, allow_nan=False, separators=(",", ":"))


def _peer(conn: ServerConnection | ClientConnection) -> str:
    try:
        addr = conn.remote_address
        return f"{addr[0]}:{addr[1]}"
    except Exception:  # a connection already torn down has no address
        return "?"


def _count(rejected: dict[str, int], kind: str) -> None:
    rejected[kind] = rejected.get(kind, 0) + 1


# --- the server (vision worker side) -------------------------------------------------------------------------
class JobLinkServer:
    """Serves the worker's jobs to any number of authenticated clients, each from where it left off.

    ``publish`` and ``report_overflows`` may be called from any thread, before, during or after
    ``start``; the history and the counters belong to this object, so a stop and a start again (same
    port) lose nothing that is still in the history. Binds to loopback unless ``host`` says otherwise.
    """

    def __init__(self, token: str, host: str = "127.0.0.1", port: int = 0, history: int = 4096,
                 max_message_bytes: int = 65536, *, heartbeat_s: float = 1.0, hello_timeout_s: float = 5.0) -> None:
        if not token:
            raise ValueError("the job link needs a token")
        if history < 1:
            raise ValueError("history must hold at least one job")
        if max_message_bytes < 1024:
            raise ValueError("max_message_bytes below 1024 cannot carry a job")
        if not heartbeat_s > 0 or not hello_timeout_s > 0:
            raise ValueError("heartbeat_s and hello_timeout_s must be > 0")
        self.token = token
        self.host = host
        self.port = port
        self.max_message_bytes = max_message_bytes
        self.heartbeat_s = heartbeat_s
        self.hello_timeout_s = hello_timeout_s
        self.instance = secrets.token_hex(8)
        self.rejected: dict[str, int] = {}
        self.bound: list[tuple[str, int]] = []
        self._lock = threading.Lock()  # guards the history, the counters and _lt
        self._history: deque[tuple[int, str]] = deque(maxlen=history)
        self._last_seq = 0
        self._evicted_seq = 0  # the newest sequence number that has left the history
        self._published = 0
        self._overflows = 0
        self.flat_taken_s = 0
        """When the worker's scanner calibration took its flat field (s since 1970, UTC; 0: not recorded): sent
        to every client first, and again when it changes, so the controller can raise the alarm for a stale
        one."""
        self.lines_lost = 0
        """Scanner lines the worker never got (gaps in its line stream): sent to every client first, and again
        when it grows, so the controller can raise the "lines lost" alarm."""
        self._clients: set[ServerConnection] = set()
        self._lt: LoopThread | None = None  # while serving
        self._server: Server | None = None
        self._tick: asyncio.Event | None = None

    # --- for the vision worker ----------------------------------------------------------------------------
    def publish(self, seq: int, job: Job) -> None:
        """Queue ``job`` as number ``seq`` for every client, now and on resume; returns at once.

        ``seq`` must be greater than the last one published (:class:`ValueError` if not), and a job the
        worker drops must not use up a number (it is reported with :meth:`report_overflows`; a skipped
        number counts as a gap on the client, so it would count twice). A job that breaks the schema
        raises :class:`ProtocolError` and is not published.
        """
        if type(seq) is not int or not 1 <= seq <= _INT64_MAX:
            raise ValueError(f"a sequence number is an integer ≥ 1, not {seq!r}")
        text = _dumps({"v": VERSION, "type": "job", "seq": seq, "job": job_to_dict(job)})
        if len(text.encode()) > self.max_message_bytes:
            raise ValueError(f"job {job.job_id} needs more than {self.max_message_bytes} bytes")
        with self._lock:
            if seq <= self._last_seq:
                raise ValueError(f"sequence number {seq} does not follow {self._last_seq}")
            if len(self._history) == self._history.maxlen:
                self._evicted_seq = self._history[0][0]
            self._history.append((seq, text))
            self._last_seq = seq
            self._published += 1
            lt = self._lt
        self._wake(lt)

    def report_overflows(self, n: int) -> None:
        """Add ``n`` jobs the worker could not queue to the count every client is told (at once)."""
        if type(n) is not int or n < 0:
            raise ValueError(f"an overflow count is an integer ≥ 0, not {n!r}")
        with self._lock:
            self._overflows += n
            lt = self._lt
        if n:
            log.warning("job link: the vision worker reports %d jobs it could not queue (%d in all)",
                        n, self._overflows)
        self._wake(lt)

    def report_lines_lost(self, n: int) -> None:
        """Add ``n`` scanner lines the worker never got to the count every client is told (at once)."""
        if type(n) is not int or n < 0:
            raise ValueError(f"a line count is an integer ≥ 0, not {n!r}")
        with self._lock:
            self.lines_lost += n
            lt = self._lt
        self._wake(lt)

    @property
    def last_seq(self) -> int:
        """The last sequence number published (0 before the first)."""
        return self._last_seq

    @property
    def overflows(self) -> int:
        """The overflows reported so far."""
        return self._overflows

    @property
    def clients(self) -> int:
        """Authenticated clients connected now."""
        return len(self._clients)

    # --- lifecycle -------------------------------------------------------------------------------------------
    def start(self) -> int:
        """Serve in a background thread; returns the port (the chosen one with port 0, kept for a restart).
        :class:`OSError` if the address is taken."""
        if self._lt is not None:
            raise RuntimeError("the job link server is already running")
        lt = LoopThread("cell-joblink-server")
        lt.start()
        try:
            self.port = lt.run(self._open())
        except BaseException:
            lt.stop()
            raise
        with self._lock:
            self._lt = lt
        log.info("job link serving on %s", self.url)
        return self.port

    def stop(self) -> None:
        """Close every connection (code 1001) and the server; the history stays for the next start."""
        with self._lock:
            lt, self._lt = self._lt, None
        if lt is None:
            return
        with contextlib.suppress(RuntimeError):
            lt.run(self._close())
        lt.stop()

    def disconnect_all(self) -> None:
        """Abort every client's connection without a closing handshake, as a broken network would.

        The clients reconnect and resume; tests use it, and an operator may to force a resynchronisation.
        """
        lt = self._lt
        if lt is not None:
            lt.call(self._abort_all)

    @property
    def url(self) -> str:
        """Where clients connect."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    # --- inside the server's loop ---------------------------------------------------------------------------
    async def _open(self) -> int:
        self._tick = asyncio.Event()
        server = await serve(self._handle, self.host, self.port, max_size=4 * self.max_message_bytes,
                             close_timeout=1.0)
        self._server = server
        self.bound = [s.getsockname()[:2] for s in server.sockets]
        return int(self.bound[0][1])

    async def _close(self) -> None:
        server, self._server = self._server, None
        if server is not None:
            server.close()  # every connection with 1001 (going away)
            await server.wait_closed()
        self._clients.clear()

    def _wake(self, lt: LoopThread | None) -> None:
        if lt is not None:
            lt.call(self._notify)

    def _notify(self) -> None:
        old = self._tick
        self._tick = asyncio.Event()
        if old is not None:
            old.set()

    def _abort_all(self) -> None:
        for conn in list(self._clients):
            conn.transport.abort()

    def _reject(self, peer: str, kind: str, detail: str) -> None:
        _count(self.rejected, kind)
        log.warning("job link: rejected a message from %s: %s", peer, detail)

    async def _refuse(self, conn: ServerConnection, peer: str, exc: LinkProtocolError, code: int) -> None:
        self._reject(peer, exc.kind, f"{exc} (connection refused)")
        with contextlib.suppress(websockets.ConnectionClosed):
            await conn.send(_dumps({"v": VERSION, "type": "error", "reason": str(exc)[:_MAX_TEXT_CHARS]}))
        await conn.close(code=code, reason=str(exc)[:100])

    def _state(self) -> dict[str, Any]:
        with self._lock:
            oldest = self._history[0][0] if self._history else self._last_seq + 1
            return {"instance": self.instance, "last_seq": self._last_seq, "oldest_seq": oldest,
                    "overflows": self._overflows, "published": self._published}

    async def _handle(self, conn: ServerConnection) -> None:
        peer = _peer(conn)
        try:
            first = await asyncio.wait_for(conn.recv(), self.hello_timeout_s)
        except TimeoutError:
            await self._refuse(conn, peer, LinkProtocolError(
                "no hello", f"no hello within {self.hello_timeout_s:g} s"), 4001)
            return
        except websockets.ConnectionClosed:
            log.info("job link: %s left before its hello", peer)
            return
        try:
            hello = parse_link_message(first, ("hello",), self.max_message_bytes)
        except LinkProtocolError as exc:
            if exc.kind == "wrong type":  # a well-formed message, but not the hello that must come first
                await self._refuse(conn, peer, LinkProtocolError("no hello", str(exc)), 4001)
            else:
                await self._refuse(conn, peer, exc, 4000)
            return
        if not hmac.compare_digest(hello["token"].encode(), self.token.encode()):
            await self._refuse(conn, peer, LinkProtocolError("wrong token", "wrong token"), 4001)
            return
        resume_after = int(hello["resume_after"])
        state = self._state()
        await conn.send(_dumps({"v": VERSION, "type": "welcome", "server": "cell-vision",
                                "instance": state["instance"], "last_seq": state["last_seq"],
                                "oldest_seq": state["oldest_seq"], "overflows": state["overflows"],
                                "heartbeat_s": self.heartbeat_s}))
        log.info("job link: %s connected, resuming after %d (newest %d)", peer, resume_after, state["last_seq"])
        self._clients.add(conn)
        feeder = asyncio.create_task(self._feed(conn, peer, resume_after, state["overflows"]))
        try:
            async for raw in conn:
                try:
                    parse_link_message(raw, (), self.max_message_bytes)  # after hello there is nothing to send
                except LinkProtocolError as exc:
                    self._reject(peer, exc.kind, str(exc))
                    with contextlib.suppress(websockets.ConnectionClosed):
                        await conn.send(_dumps({"v": VERSION, "type": "error", "reason": str(exc)[:_MAX_TEXT_CHARS]}))
        except websockets.ConnectionClosed as exc:
            if exc.sent is not None and exc.sent.code == 1009:
                self._reject(peer, "oversized", f"message beyond the transport's {4 * self.max_message_bytes} "
                                                f"bytes: connection closed")
        finally:
            self._clients.discard(conn)
            feeder.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await feeder
            log.info("job link: %s disconnected", peer)

    def _next_after(self, cursor: int) -> tuple[int, str] | None:
        with self._lock:
            h = self._history
            if not h or h[-1][0] <= cursor:
                return None
            return h[bisect.bisect_right(h, cursor, key=lambda e: e[0])]

    async def _feed(self, conn: ServerConnection, peer: str, cursor: int, told_overflows: int) -> None:
        """The only writer of jobs and stats to ``conn``: history after ``cursor``, then live jobs."""
        loop = asyncio.get_running_loop()
        next_beat = loop.time() + self.heartbeat_s
        told_flat: int | None = None
        told_lines: int | None = None
        try:
            while True:
                tick = self._tick
                now = loop.time()
                if told_flat != self.flat_taken_s:
                    told_flat = int(self.flat_taken_s)
                    await conn.send(_dumps({"v": VERSION, "type": "calibration", "flat_taken_s": told_flat}))
                    continue
                if told_lines != self.lines_lost:
                    told_lines = int(self.lines_lost)
                    await conn.send(_dumps({"v": VERSION, "type": "acquisition", "instance": self.instance,
                                            "lines_lost": told_lines}))
                    continue
                if now >= next_beat or self._overflows != told_overflows:
                    state = self._state()
                    told_overflows = state["overflows"]
                    await conn.send(_dumps({"v": VERSION, "type": "stats", **state, "clients": len(self._clients)}))
                    next_beat = now + self.heartbeat_s
                    continue
                item = self._next_after(cursor)
                if item is not None:
                    seq, text = item
                    if seq > cursor + 1 and cursor < self._evicted_seq:
                        log.warning("job link: jobs %d..%d had left the history before %s got them",
                                    cursor + 1, seq - 1, peer)
                    await conn.send(text)
                    cursor = seq
                    continue
                if tick is not None:
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(tick.wait(), max(0.0, next_beat - now))
        except websockets.ConnectionClosed:
            pass


# --- the client (controller side) ------------------------------------------------------------------------------
class JobLinkClient:
    """A :class:`~cell.io.links.jobs.JobSource` fed by a :class:`JobLinkServer` on another host.

    A background thread keeps a connection up (reconnecting with exponential back-off between
    ``backoff_s[0]`` and ``backoff_s[1]``), resumes after the last sequence number it holds and fills a
    deque that :meth:`pop` drains without waiting. When ``max_pending`` jobs wait unpopped it stops
    reading, so the server holds the rest (and a gap is counted if they leave its history).
    """

    def __init__(self, url: str, token: str, resume_after_seq: int = 0, max_message_bytes: int = 65536, *,
                 max_pending: int = 4096, backoff_s: tuple[float, float] = (0.05, 2.0),
                 open_timeout_s: float = 3.0) -> None:
        if not token:
            raise ValueError("the job link needs a token")
        if type(resume_after_seq) is not int or resume_after_seq < 0:
            raise ValueError("resume_after_seq is an integer ≥ 0")
        if not 0 < backoff_s[0] <= backoff_s[1]:
            raise ValueError("backoff_s is (first, longest) with 0 < first ≤ longest")
        self.url = url
        self.token = token
        self.max_message_bytes = max_message_bytes
        self.max_pending = max_pending
        self.backoff_s = backoff_s
        self.open_timeout_s = open_timeout_s
        self.rejected: dict[str, int] = {}
        self.gaps = 0  # sequence numbers never received
        self.doubled = 0  # jobs received twice and dropped
        self.refusals = 0  # connections the server refused (wrong token, …)
        self.connections = 0  # successful handshakes
        self.last_refusal = ""
        self.server_stats: dict[str, Any] | None = None
        self._flat_taken_s = 0
        self._lines_lost: dict[str, int] = {}  # server instance → the lines it said it lost
        self._jobs: deque[Job] = deque()
        self._last_seq = resume_after_seq
        self._instance: str | None = None
        self._instance_overflows = 0
        self._earlier_overflows = 0  # reported by server instances before the current one
        self._connected = False
        self._lt: LoopThread | None = None

    # --- JobSource ------------------------------------------------------------------------------------------
    def pop(self) -> Job | None:
        """The oldest job received and not yet popped, or None (never blocks)."""
        try:
            return self._jobs.popleft()
        except IndexError:
            return None

    @property
    def overflows(self) -> int:
        """Jobs lost before they reached this client: the worker's reported overflows plus the gaps."""
        return self._earlier_overflows + self._instance_overflows + self.gaps

    @property
    def server_overflows(self) -> int:
        """The overflows the worker reported, over every server instance seen."""
        return self._earlier_overflows + self._instance_overflows

    @property
    def last_seq(self) -> int:
        """The newest sequence number received or counted as lost; a reconnect resumes after it."""
        return self._last_seq

    @property
    def flat_taken_s(self) -> int:
        """The server's latest word on when its calibration took the flat field (0: not recorded, or no word
        yet: a server older than the ``calibration`` message)."""
        return self._flat_taken_s

    @property
    def lines_lost(self) -> int:
        """Scanner lines the vision worker never got, over every server instance seen (0: none, or no word: a
        server older than the ``acquisition`` message)."""
        return sum(self._lines_lost.values())

    @property
    def connected(self) -> bool:
        """Whether a connection is up and welcomed now."""
        return self._connected

    def __len__(self) -> int:
        return len(self._jobs)

    # --- lifecycle -------------------------------------------------------------------------------------------
    def start(self) -> None:
        """Start the background thread; it connects (and reconnects) on its own, so this returns at once."""
        if self._lt is not None and self._lt.running:
            raise RuntimeError("the job link client is already running")
        lt = LoopThread("cell-joblink-client")
        lt.start()
        lt.submit(self._main())
        self._lt = lt

    def stop(self) -> None:
        """Close the connection and end the thread; jobs not yet popped stay poppable."""
        lt, self._lt = self._lt, None
        if lt is not None:
            lt.stop()

    # --- inside the client's loop ---------------------------------------------------------------------------
    async def _main(self) -> None:
        delay = self.backoff_s[0]
        failures = 0
        try:
            while True:
                welcomed_before = self.connections
                try:
                    await self._session()
                except (OSError, TimeoutError, websockets.InvalidHandshake, websockets.InvalidURI) as exc:
                    failures += 1
                    (log.warning if failures == 1 else log.debug)(
                        "job link: cannot reach %s (%s); retrying", self.url, exc or type(exc).__name__)
                except websockets.ConnectionClosed as exc:
                    if exc.sent is not None and exc.sent.code == 1009:
                        self._reject("oversized", f"message beyond the transport's {4 * self.max_message_bytes} "
                                                  f"bytes: connection closed")
                    log.warning("job link: connection to %s lost (%s); reconnecting", self.url, exc)
                except Exception:  # a bug must not end the link: log it and reconnect
                    log.exception("job link: unexpected error on the connection to %s; reconnecting", self.url)
                finally:
                    self._connected = False
                if self.connections > welcomed_before:
                    delay, failures = self.backoff_s[0], 0
                await asyncio.sleep(delay)
                delay = min(2 * delay, self.backoff_s[1])
        finally:
            self._connected = False

    def _reject(self, kind: str, detail: str) -> None:
        _count(self.rejected, kind)
        log.warning("job link: rejected a message from %s: %s", self.url, detail)

    async def _session(self) -> None:
        async with connect(self.url, max_size=4 * self.max_message_bytes, open_timeout=self.open_timeout_s,
                           close_timeout=1.0, **_NO_PROXY) as conn:
            await conn.send(_dumps({"v": VERSION, "type": "hello", "token": self.token,
                                    "resume_after": self._last_seq}))
            raw = await asyncio.wait_for(conn.recv(), self.open_timeout_s)
            try:
                msg = parse_link_message(raw, ("welcome", "error"), self.max_message_bytes)
            except LinkProtocolError as exc:
                self._reject(exc.kind, str(exc))
                return
            if msg["type"] == "error":
                self.refusals += 1
                self.last_refusal = msg["reason"]
                log.warning("job link: %s refused the connection: %s", self.url, msg["reason"])
                return
            self._on_counts(msg["instance"], msg["overflows"])
            self.server_stats = msg
            self.connections += 1
            self._connected = True
            log.info("job link: connected to %s, resuming after %d (server's newest %d, oldest held %d)",
                     self.url, self._last_seq, msg["last_seq"], msg["oldest_seq"])
            if msg["last_seq"] < self._last_seq:
                log.warning("job link: the server's newest job is %d but this client holds up to %d: jobs up to "
                            "%d will be dropped as doubled (a restarted worker must continue its numbers)",
                            msg["last_seq"], self._last_seq, self._last_seq)
            silence_s = max(1.0, 3 * float(msg["heartbeat_s"]))
            while True:
                try:
                    raw = await asyncio.wait_for(conn.recv(), silence_s)
                except TimeoutError:
                    log.warning("job link: %s silent for %.1f s; reconnecting", self.url, silence_s)
                    return
                try:
                    msg = parse_link_message(raw, ("job", "stats", "calibration", "acquisition", "error"),
                                             self.max_message_bytes)
                    if msg["type"] == "job":
                        await self._on_job(msg["seq"], job_from_dict(msg["job"]))
                    elif msg["type"] == "calibration":
                        self._flat_taken_s = int(msg["flat_taken_s"])
                    elif msg["type"] == "acquisition":
                        self._on_lines_lost(msg["instance"], int(msg["lines_lost"]))
                    elif msg["type"] == "stats":
                        if msg["instance"] == self._instance:
                            self._on_counts(msg["instance"], msg["overflows"])
                        self.server_stats = msg
                    else:
                        log.warning("job link: %s says: %s", self.url, msg["reason"])
                except LinkProtocolError as exc:
                    self._reject(exc.kind, str(exc))

    def _on_counts(self, instance: str, overflows: int) -> None:
        if instance != self._instance:
            if self._instance is not None:
                log.info("job link: a new server instance %s (was %s)", instance, self._instance)
            self._earlier_overflows += self._instance_overflows
            self._instance, self._instance_overflows = instance, 0
        if overflows > self._instance_overflows:
            more = overflows - self._instance_overflows
            self._instance_overflows = overflows
            log.warning("job link: the vision worker could not queue %d more jobs (%d in all)",
                        more, self.server_overflows)

    def _on_lines_lost(self, instance: str, lost: int) -> None:
        before = self._lines_lost.get(instance, 0)
        if lost > before:
            self._lines_lost[instance] = lost
            log.warning("job link: the vision worker lost %d more scanner lines (%d in all)", lost - before,
                        self.lines_lost)

    async def _on_job(self, seq: int, job: Job) -> None:
        if seq <= self._last_seq:
            self.doubled += 1
            log.warning("job link: dropped job seq %d, already held (last %d)", seq, self._last_seq)
            return
        if seq > self._last_seq + 1:
            missed = seq - self._last_seq - 1
            self.gaps += missed
            log.warning("job link: jobs %d..%d never arrived (%d lost, %d in all)",
                        self._last_seq + 1, seq - 1, missed, self.gaps)
        while len(self._jobs) >= self.max_pending:  # the controller is behind: let the server hold the rest
            await asyncio.sleep(0.005)
        self._jobs.append(job)
        self._last_seq = seq
