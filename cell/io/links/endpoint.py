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
    ← {"v": 1, "type": "status", "seq": 17, "data": {…}}
    → {"v": 1, "type": "command", "id": 3, "command": "pause", "args": {}}
    ← {"v": 1, "type": "reply", "id": 3, "ok": false, "reason": "…"}
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import threading
from collections import deque
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any

import websockets
from websockets.asyncio.client import ClientConnection, connect
from websockets.asyncio.server import Server, ServerConnection, serve

VERSION = 1
COMMANDS = ("start", "stop", "pause", "resume", "estop", "reset", "home", "belt_speed")


class ProtocolError(ValueError):
    """A message that does not follow the protocol; the text says how."""


def parse_message(raw: str | bytes, allowed: tuple[str, ...]) -> dict[str, Any]:
    """A validated message (version, type, fields), or :class:`ProtocolError`."""
    try:
        msg = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ProtocolError(f"not JSON: {exc}") from exc
    if not isinstance(msg, dict):
        raise ProtocolError("a message is a JSON object")
    if msg.get("v") != VERSION:
        raise ProtocolError(f"unsupported protocol version {msg.get('v')!r} (this is {VERSION})")
    kind = msg.get("type")
    if kind not in allowed:
        raise ProtocolError(f"unexpected message type {kind!r} (expected one of {', '.join(allowed)})")
    if kind == "hello" and not isinstance(msg.get("token"), str):
        raise ProtocolError("hello needs a token (a string)")
    if kind == "command":
        if not isinstance(msg.get("id"), int):
            raise ProtocolError("a command needs an integer id")
        if msg.get("command") not in COMMANDS:
            raise ProtocolError(f"unknown command {msg.get('command')!r} (known: {', '.join(COMMANDS)})")
        if not isinstance(msg.get("args", {}), dict):
            raise ProtocolError("args must be an object")
    return msg


@dataclass
class Command:
    """A command from a client, waiting for the cycle."""

    command: str
    args: dict[str, Any]
    id: int
    _reply: Any = field(default=None, repr=False)  # (loop, connection) to answer on


class StatusEndpoint:
    """The server side (see the module docstring)."""

    def __init__(self, token: str, host: str = "127.0.0.1", port: int = 0, rate_hz: float = 10.0) -> None:
        if not token:
            raise ValueError("the endpoint needs a token")
        self.token = token
        self.host = host
        self.port = port
        self.rate_hz = rate_hz
        self._snapshot: dict[str, Any] = {}
        self._seq = 0
        self._commands: deque[Command] = deque(maxlen=64)
        self._clients: set[ServerConnection] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: Server | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._stop: asyncio.Event | None = None
        self.refused_clients = 0

    # --- for the cycle ---------------------------------------------------------------------------
    def publish(self, snapshot: dict[str, Any]) -> None:
        """The latest status (the next push sends it)."""
        self._snapshot = snapshot

    def take_command(self, now_ns: int = 0, state: str = "", fault: str = "") -> Command | None:
        """The oldest waiting command, or None (a :class:`cell.io.commands.CommandSource`; the cycle's time
        and state are not needed here: the operator at the HMI decides)."""
        try:
            return self._commands.popleft()
        except IndexError:
            return None

    def reply(self, command: Command, ok: bool, reason: str = "") -> None:
        """Send the outcome of ``command`` to the client that sent it."""
        loop, conn = command._reply
        msg = json.dumps({"v": VERSION, "type": "reply", "id": command.id, "ok": ok, "reason": reason})
        if loop is not None and not loop.is_closed():
            asyncio.run_coroutine_threadsafe(self._send(conn, msg), loop)

    # --- lifecycle -------------------------------------------------------------------------------
    def start(self) -> int:
        """Serve in a background thread; returns the port (useful with port 0)."""
        self._thread = threading.Thread(target=self._run, name="cell-endpoint", daemon=True)
        self._thread.start()
        if not self._ready.wait(5.0):
            raise RuntimeError("the status endpoint did not start")
        return self.port

    def stop(self) -> None:
        """Close every connection and the server."""
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        if self._thread is not None:
            self._thread.join(5.0)

    @property
    def url(self) -> str:
        """Where clients connect."""
        return f"ws://{self.host}:{self.port}"

    def _run(self) -> None:
        asyncio.run(self._main())

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        async with serve(self._handle, self.host, self.port) as server:
            self._server = server
            self.port = next(iter(server.sockets)).getsockname()[1]
            self._ready.set()
            pusher = asyncio.create_task(self._push())
            await self._stop.wait()
            pusher.cancel()
            for c in list(self._clients):
                await c.close()

    async def _send(self, conn: ServerConnection, msg: str) -> None:
        with contextlib.suppress(websockets.ConnectionClosed):
            await conn.send(msg)

    async def _push(self) -> None:
        period = 1.0 / self.rate_hz
        while True:
            await asyncio.sleep(period)
            if not self._clients:
                continue
            self._seq += 1
            msg = json.dumps({"v": VERSION, "type": "status", "seq": self._seq, "data": self._snapshot})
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
                cmd = Command(msg["command"], dict(msg.get("args", {})), msg["id"], (self._loop, conn))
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
    """The HMI's side: connect with the token, read status pushes, send commands and await replies."""

    def __init__(self, url: str, token: str) -> None:
        self.url = url
        self.token = token
        self._conn: ClientConnection | None = None
        self._next_id = 1
        self._waiting: dict[int, asyncio.Future[dict[str, Any]]] = {}
        self.last_status: dict[str, Any] | None = None

    async def connect(self, timeout_s: float = 3.0) -> None:
        """Open the connection and say hello; raises PermissionError for a refused token."""
        self._conn = await asyncio.wait_for(connect(self.url), timeout_s)
        await self._conn.send(json.dumps({"v": VERSION, "type": "hello", "token": self.token}))
        answer = json.loads(await asyncio.wait_for(self._conn.recv(), timeout_s))
        if answer.get("type") != "welcome":
            await self._conn.close()
            self._conn = None
            raise PermissionError(answer.get("reason", "refused"))

    async def messages(self) -> AsyncIterator[dict[str, Any]]:
        """Status pushes (and other server messages) as they arrive; replies resolve their commands."""
        assert self._conn is not None
        async for raw in self._conn:
            msg = json.loads(raw)
            if msg.get("type") == "reply":
                fut = self._waiting.pop(int(msg.get("id", -1)), None)
                if fut is not None and not fut.done():
                    fut.set_result(msg)
                continue
            if msg.get("type") == "status":
                self.last_status = msg
            yield msg

    async def command(self, name: str, timeout_s: float = 3.0, **args: Any) -> dict[str, Any]:
        """Send a command; the server's reply (``ok``, ``reason``). ``messages()`` must be running."""
        assert self._conn is not None
        cid = self._next_id
        self._next_id += 1
        fut: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
        self._waiting[cid] = fut
        await self._conn.send(json.dumps({"v": VERSION, "type": "command", "id": cid, "command": name, "args": args}))
        return await asyncio.wait_for(fut, timeout_s)

    async def close(self) -> None:
        """Close the connection."""
        if self._conn is not None:
            await self._conn.close()
            self._conn = None
