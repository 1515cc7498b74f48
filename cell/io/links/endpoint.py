"""The controller's status and command endpoint, and the client the HMI uses.

A WebSocket server (``websockets``) in a thread of its own, bound to loopback unless told otherwise.
Messages are JSON objects with ``"v": 1``; every client first sends ``hello`` with the shared token and is
closed if it is wrong. Then the server pushes ``status`` snapshots (at ``rate_hz``, 10 by default) and
answers each ``command`` with a ``reply`` that says whether it was carried out and, if not, why.

The cycle never waits on the endpoint: it hands in a snapshot now and then (:meth:`StatusEndpoint.publish`,
a reference swap), takes at most one command per tick (:meth:`StatusEndpoint.take_command`, a deque pop)
and posts the outcome (:meth:`StatusEndpoint.reply`). Protocol::

    → {"v": 1, "type": "hello", "token": "…"}
    ← {"v": 1, "type": "welcome", "server": "cell"}      or {"v": 1, "type": "error", "reason": "…"} and close
    ← {"v": 1, "type": "status", "seq": 17, "data": SNAPSHOT}
    → {"v": 1, "type": "command", "id": 3, "command": "pause", "args": {}}
    ← {"v": 1, "type": "reply", "id": 3, "ok": false, "reason": "…"}

``SNAPSHOT`` is a :class:`cell.io.links.status.StatusSnapshot` as JSON. Both sides check every field of what
they receive (:mod:`cell.io.links.validate`); the server answers a malformed message with an ``error`` naming
the field, the client raises :class:`ProtocolError`. The server's loop is a
:class:`~cell.io.links.loopthread.LoopThread`.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import logging
from collections import deque
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any

import websockets
from websockets.asyncio.client import ClientConnection, connect
from websockets.asyncio.server import Server, ServerConnection, serve

from cell.io.links import validate as v
from cell.io.links.loopthread import LoopThread
from cell.io.links.status import JobRow, StatusSnapshot
from cell.io.links.validate import ProtocolError

# The HMI's whole view of cell: this module, with the snapshot's types re-exported for it.
__all__ = ["COMMANDS", "VERSION", "Command", "JobRow", "ProtocolError", "Reply", "StatusClient", "StatusEndpoint",
           "StatusSnapshot", "parse_message", "parse_server_message"]

log = logging.getLogger("cell.io.links.endpoint")

VERSION = 1
COMMANDS = ("start", "stop", "pause", "resume", "estop", "reset", "home", "belt_speed", "acknowledge")
_MAX_TOKEN_CHARS = 1024


def parse_message(raw: str | bytes, allowed: tuple[str, ...]) -> dict[str, Any]:
    """A message a client may send (``hello``, ``command``) of one of the ``allowed`` types, every field
    checked (:mod:`cell.io.links.validate`), or :class:`ProtocolError` naming the field."""
    msg = v.envelope(raw, VERSION, allowed)
    kind = msg["type"]
    if kind == "hello":
        v.fields(msg, "hello", ("v", "type", "token"))
        v.text(msg["token"], "hello.token", _MAX_TOKEN_CHARS)
    elif kind == "command":
        v.fields(msg, "command", ("v", "type", "id", "command"), ("args",))
        v.integer(msg["id"], "command.id")
        v.choice(msg["command"], "command.command", COMMANDS, "command")
        v.obj(msg.get("args", {}), "command.args")
    return msg


def parse_server_message(raw: str | bytes) -> dict[str, Any]:
    """A message the server sends (``welcome``, ``error``, ``reply``, ``status``), its fields checked except a
    status's ``data`` (:meth:`StatusSnapshot.from_data` checks that), or :class:`ProtocolError`."""
    msg = v.envelope(raw, VERSION, ("welcome", "error", "reply", "status"))
    kind = msg["type"]
    if kind == "welcome":
        v.fields(msg, "welcome", ("v", "type", "server"))
    elif kind == "error":
        v.fields(msg, "error", ("v", "type", "reason"))
        v.text(msg["reason"], "error.reason")
    elif kind == "reply":
        v.fields(msg, "reply", ("v", "type", "id", "ok", "reason"))
        v.integer(msg["id"], "reply.id")
        v.boolean(msg["ok"], "reply.ok")
        v.text(msg["reason"], "reply.reason")
    else:
        v.fields(msg, "status", ("v", "type", "seq", "data"))
        v.integer(msg["seq"], "status.seq", 0)
    return msg


def token_fingerprint(kind: str, token: str) -> str:
    """How the audit names a client that authenticated with ``token``: ``kind:`` and the first 8 hex digits of
    the token's SHA-256 (the token itself is never written down)."""
    import hashlib

    return f"{kind}:{hashlib.sha256(token.encode()).hexdigest()[:8]}"


@dataclass
class Command:
    """A command from a client, waiting for the cycle."""

    command: str
    args: dict[str, Any]
    id: int
    client: str = ""  # who sent it, for the audit: "hmi:" and the first 8 hex digits of its token's SHA-256
    _reply: Any = field(default=None, repr=False)  # (loop thread, connection) to answer on


@dataclass(frozen=True)
class Reply:
    """The controller's answer to a command: whether it was carried out and, if not, why."""

    id: int
    ok: bool
    reason: str = ""


class StatusEndpoint:
    """The server side (see the module docstring)."""

    def __init__(self, token: str, host: str = "127.0.0.1", port: int = 0, rate_hz: float = 10.0) -> None:
        if not token:
            raise ValueError("the endpoint needs a token")
        self.token = token
        self.host = host
        self.port = port
        self.rate_hz = rate_hz
        self._snapshot: StatusSnapshot | None = None
        self._seq = 0
        self._commands: deque[Command] = deque(maxlen=64)
        self._clients: set[ServerConnection] = set()
        self._lt: LoopThread | None = None
        self._server: Server | None = None
        self.refused_clients = 0
        self.client_name = token_fingerprint("hmi", token)

    # --- for the cycle ---------------------------------------------------------------------------
    def publish(self, snapshot: StatusSnapshot) -> None:
        """The latest status (the next push sends it; nothing is pushed before the first)."""
        self._snapshot = snapshot

    def take_command(self, now_ns: int = 0, state: str = "", fault: str = "") -> Command | None:
        """The oldest waiting command, or None (a :class:`cell.io.commands.CommandSource`; the cycle's time
        and state are not needed here: the operator at the HMI decides)."""
        try:
            return self._commands.popleft()
        except IndexError:
            return None

    def reply(self, command: Command, ok: bool, reason: str = "") -> None:
        """Send the outcome of ``command`` to the client that sent it (never waits; nothing if the endpoint
        has stopped)."""
        lt, conn = command._reply
        msg = json.dumps({"v": VERSION, "type": "reply", "id": command.id, "ok": ok, "reason": reason})
        if lt is not None:
            lt.submit(self._send(conn, msg))

    # --- lifecycle -------------------------------------------------------------------------------
    def start(self) -> int:
        """Serve in a background thread; returns the port (useful with port 0). :class:`OSError` if the
        address is taken, :class:`RuntimeError` if the thread did not start."""
        lt = LoopThread("cell-endpoint")
        lt.start()
        self._lt = lt  # before the first client: its commands are answered on it
        try:
            self.port = lt.run(self._open())
        except BaseException:
            self._lt = None
            lt.stop()
            raise
        return self.port

    def stop(self) -> None:
        """Close every connection and the server."""
        lt, self._lt = self._lt, None
        if lt is None:
            return
        with contextlib.suppress(RuntimeError):
            lt.run(self._close())
        lt.stop()

    @property
    def url(self) -> str:
        """Where clients connect."""
        return f"ws://{self.host}:{self.port}"

    async def _open(self) -> int:
        server = await serve(self._handle, self.host, self.port)
        self._server = server
        asyncio.create_task(self._push())  # noqa: RUF006 - the loop thread's stop() cancels it
        return int(next(iter(server.sockets)).getsockname()[1])

    async def _close(self) -> None:
        for c in list(self._clients):
            await c.close()
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
            self._server = None

    async def _send(self, conn: ServerConnection, msg: str) -> None:
        with contextlib.suppress(websockets.ConnectionClosed):
            await conn.send(msg)

    async def _push(self) -> None:
        period = 1.0 / self.rate_hz
        while True:
            await asyncio.sleep(period)
            snapshot = self._snapshot
            if not self._clients or snapshot is None:
                continue
            try:
                data = snapshot.to_json()
            except ValueError as exc:  # a NaN in it: said, not sent
                log.warning("status snapshot not sent: %s", exc)
                continue
            self._seq += 1
            msg = f'{{"v":{VERSION},"type":"status","seq":{self._seq},"data":{data}}}'
            for c in list(self._clients):
                await self._send(c, msg)

    async def _handle(self, conn: ServerConnection) -> None:
        try:
            first = await asyncio.wait_for(conn.recv(), timeout=5.0)
            hello = parse_message(first, ("hello",))
            if not hmac.compare_digest(str(hello["token"]).encode(), self.token.encode()):
                raise ProtocolError("wrong token")
        except (ProtocolError, TimeoutError, websockets.ConnectionClosed) as exc:
            self.refused_clients += 1
            reason = str(exc) if isinstance(exc, ProtocolError) else "no hello"
            await self._send(conn, json.dumps({"v": VERSION, "type": "error", "reason": reason}))
            await conn.close(code=4001 if "token" in reason else 4000, reason=reason[:100])
            return
        await conn.send(json.dumps({"v": VERSION, "type": "welcome", "server": "cell"}))
        self._clients.add(conn)
        try:
            async for raw in conn:
                try:
                    msg = parse_message(raw, ("command",))
                except ProtocolError as exc:
                    await self._send(conn, json.dumps({"v": VERSION, "type": "error", "reason": str(exc)}))
                    continue
                args = dict(msg.get("args", {}))
                who = self.client_name
                if "on_behalf_of" in args:  # a gateway names its own user, which the audit records
                    who = f"{who} for {v.text(args.pop('on_behalf_of'), 'command.args.on_behalf_of', 64)}"
                cmd = Command(msg["command"], args, msg["id"], who, (self._lt, conn))
                if len(self._commands) == self._commands.maxlen:
                    await self._send(conn, json.dumps({"v": VERSION, "type": "reply", "id": cmd.id, "ok": False,
                                                       "reason": "too many commands waiting"}))
                    continue
                self._commands.append(cmd)
        except websockets.ConnectionClosed:
            pass
        finally:
            self._clients.discard(conn)


class StatusClient:
    """The HMI's side: connect with the token, read status pushes, send commands and await replies.

    Every message from the server is checked (:func:`parse_server_message`); a status push arrives as a
    :class:`~cell.io.links.status.StatusSnapshot`, a reply as a :class:`Reply`.
    """

    def __init__(self, url: str, token: str) -> None:
        self.url = url
        self.token = token
        self._conn: ClientConnection | None = None
        self._next_id = 1
        self._waiting: dict[int, asyncio.Future[Reply]] = {}
        self.last_status: StatusSnapshot | None = None
        """The latest status push (None before the first)."""
        self.last_seq = 0
        """Its sequence number."""

    async def connect(self, timeout_s: float = 3.0) -> None:
        """Open the connection and say hello; raises PermissionError for a refused token."""
        self._conn = await asyncio.wait_for(connect(self.url), timeout_s)
        await self._conn.send(json.dumps({"v": VERSION, "type": "hello", "token": self.token}))
        answer = json.loads(await asyncio.wait_for(self._conn.recv(), timeout_s))
        if not isinstance(answer, dict) or answer.get("type") != "welcome":
            await self._conn.close()
            self._conn = None
            raise PermissionError(answer.get("reason", "refused") if isinstance(answer, dict) else "refused")

    async def messages(self) -> AsyncIterator[StatusSnapshot]:
        """Status pushes as they arrive (replies resolve their commands; an ``error`` from the server is
        logged); :class:`ProtocolError` naming the field when the server sends something malformed."""
        assert self._conn is not None
        async for raw in self._conn:
            msg = parse_server_message(raw)
            kind = msg["type"]
            if kind == "reply":
                fut = self._waiting.pop(msg["id"], None)
                if fut is not None and not fut.done():
                    fut.set_result(Reply(msg["id"], msg["ok"], msg["reason"]))
            elif kind == "status":
                snapshot = StatusSnapshot.from_data(msg["data"], "status.data")
                self.last_status, self.last_seq = snapshot, msg["seq"]
                yield snapshot
            elif kind == "error":
                log.warning("status endpoint %s says: %s", self.url, msg["reason"])

    async def command(self, name: str, timeout_s: float = 3.0, **args: Any) -> Reply:
        """Send a command; the server's reply. ``messages()`` must be running."""
        assert self._conn is not None
        cid = self._next_id
        self._next_id += 1
        fut: asyncio.Future[Reply] = asyncio.get_running_loop().create_future()
        self._waiting[cid] = fut
        await self._conn.send(json.dumps({"v": VERSION, "type": "command", "id": cid, "command": name, "args": args}))
        return await asyncio.wait_for(fut, timeout_s)

    async def close(self) -> None:
        """Close the connection: the closing handshake, and the socket in any case (also when this task is
        cancelled or the server does not answer within a second), so nothing is left open."""
        conn, self._conn = self._conn, None
        if conn is None:
            return
        try:
            await asyncio.wait_for(conn.close(), timeout=1.0)
        finally:
            conn.transport.abort()
