"""`cell gateway opcua`: the cell on the plant network over OPC UA, with the PackML state model.

A process of its own beside the controller: it follows the controller's status endpoint (the same typed
snapshots `cell hmi` reads, :class:`~cell.io.links.endpoint.StatusClient`) and serves them with asyncua
under ``Objects/Cell`` (namespace :data:`NAMESPACE`):

- ``PackML``: ``StateCurrent`` (Int32, :class:`~cell.gateway.packml.PackMLState`), ``StateName``,
  ``UnitMode`` ("Production"); the method ``Command(CntrlCmd)`` (Int32, :class:`PackMLCommand`) and one
  method per command (``Start``, ``Stop``, ``Hold``, ``Unhold``, ``Reset``, ``Clear``, ``Abort``), each
  answering "" when the controller accepted it, else its reason;
- ``Status``: ``CellState``, ``Fault``, ``BeltSpeed_mm_s``, ``Vacuum``, ``Connected`` (False while the
  controller cannot be reached: then ``StateCurrent`` is 0, Undefined);
- ``Counters``: ``JobsSeen``, ``Picked``, ``Missed``, ``QueueOverflows`` (UInt64), ``MissedByReason`` (JSON);
- ``Vision``: ``Watched`` (whether the controller watches a vision worker), ``Alive``, ``Restarts``
  (UInt32), ``FlatFieldAge_h`` (Double: how old the worker's flat field is, −1 where it does not say),
  ``LinesLost`` (UInt64: scanner lines the worker never got);
- ``Alarms``: ``Active`` (one text per listed alarm), ``Unacknowledged``; the method ``AcknowledgeAlarms``;
- ``LastDevices``: the last jobs' ends as texts;
- ``Robots``: one object per robot of the line (``Robot1`` upstream …), each with ``State``, ``Fault``,
  ``JobsSeen``, ``Picked``, ``Passed`` (left to the robots downstream) and ``Missed``.

Anyone may read and subscribe; calling a method needs the user and password of the configuration (the
password from the environment variable ``[gateway] opcua_password_env`` names; without it every session is
anonymous and read-only). Commands reach the controller over the status endpoint on behalf of
``opcua:USER``, which the controller's audit records. The server binds to ``[gateway] opcua_host``
(loopback unless told otherwise). Only the None security policy is offered: the password crosses the
network in the clear, so a gateway bound off loopback belongs on the plant's protected control network
(decision 0026).
"""

from __future__ import annotations

import asyncio
import hmac
import json
import logging
import os
import signal
import sys
from dataclasses import dataclass
from typing import Any

from cell.config.schema import CellConfig
from cell.gateway.packml import PackMLCommand, PackMLState, cell_command, packml_state
from cell.io.links.endpoint import StatusClient
from cell.io.links.status import StatusSnapshot

log = logging.getLogger("cell.gateway")

NAMESPACE = "urn:weee-cell:cell"
RETRY_S = 1.0


@dataclass(frozen=True)
class GatewayOptions:
    """What `cell gateway opcua` serves and follows."""

    url: str | None = None  # the controller's status endpoint (None: from the configuration)
    token: str | None = None  # its token (None: the environment variable [endpoint] token_env names)
    endpoint: str | None = None  # opc.tcp://HOST:PORT to serve (None: from the configuration)


def _users(user: str, secret: str | None) -> Any:
    from asyncua.crypto.permission_rules import User, UserRole
    from asyncua.server.user_managers import UserManager

    class Users(UserManager):  # type: ignore[misc]
        """One user may command; anonymous sessions may read."""

        def get_user(self, iserver: Any, username: str | None = None, password: str | None = None,
                     certificate: Any = None) -> User | None:
            if username is None:
                return User(role=UserRole.Anonymous)
            if secret is not None and username == user and hmac.compare_digest(
                    (password or "").encode(), secret.encode()):
                return User(role=UserRole.User, name=username)
            return None  # a wrong user or password: the session is refused

    return Users()


def _rules() -> Any:
    from asyncua import ua
    from asyncua.crypto.permission_rules import USER_TYPES, PermissionRuleset, UserRole

    user_ids = {ua.NodeId(t) for t in USER_TYPES}
    anonymous_ids = user_ids - {ua.NodeId(ua.ObjectIds.WriteRequest_Encoding_DefaultBinary),
                                ua.NodeId(ua.ObjectIds.CallRequest_Encoding_DefaultBinary)}

    class Rules(PermissionRuleset):  # type: ignore[misc]
        """Anonymous sessions read, browse and subscribe; the configured user also calls methods."""

        def check_validity(self, user: Any, action_type_id: Any, body: Any) -> bool:
            if user is None or user.role is UserRole.Anonymous:
                return action_type_id in anonymous_ids
            return action_type_id in user_ids

    return Rules()


class Gateway:
    """The OPC UA server and the status client (see the module docstring)."""

    def __init__(self, cfg: CellConfig, status_url: str, token: str, endpoint: str, password: str | None) -> None:
        self.cfg = cfg
        self.status_url = status_url
        self.token = token
        self.endpoint = endpoint
        self.user = cfg.gateway.opcua_user
        self.password = password
        self.client: StatusClient | None = None
        self.snapshots = 0
        self._nodes: dict[str, Any] = {}
        self._server: Any = None

    async def start(self) -> None:
        """Build the address space and start serving (raises OSError when the address is taken)."""
        from asyncua import Server, ua

        server = Server(user_manager=_users(self.user, self.password))
        await server.init()
        server.set_endpoint(self.endpoint)
        server.set_server_name("cell: WEEE battery-sorting cell")
        server.set_security_policy([ua.SecurityPolicyType.NoSecurity], permission_ruleset=_rules())
        server.set_security_IDs(["Anonymous", "Username"])
        idx = await server.register_namespace(NAMESPACE)
        cell = await server.nodes.objects.add_object(idx, "Cell")
        n = self._nodes

        async def var(parent: Any, name: str, value: Any, vtype: Any) -> None:
            n[name] = await parent.add_variable(idx, name, ua.Variant(value, vtype))

        packml = await cell.add_object(idx, "PackML")
        await var(packml, "StateCurrent", int(PackMLState.UNDEFINED), ua.VariantType.Int32)
        await var(packml, "StateName", "Undefined", ua.VariantType.String)
        await var(packml, "UnitMode", "Production", ua.VariantType.String)
        await packml.add_method(idx, "Command", self._packml_command, [ua.VariantType.Int32],
                                [ua.VariantType.String])
        for cmd in (PackMLCommand.START, PackMLCommand.STOP, PackMLCommand.HOLD, PackMLCommand.UNHOLD,
                    PackMLCommand.RESET, PackMLCommand.CLEAR, PackMLCommand.ABORT):
            await packml.add_method(idx, cmd.name.capitalize(), self._method(cmd), [], [ua.VariantType.String])
        status = await cell.add_object(idx, "Status")
        await var(status, "CellState", "", ua.VariantType.String)
        await var(status, "Fault", "", ua.VariantType.String)
        await var(status, "BeltSpeed_mm_s", 0.0, ua.VariantType.Double)
        await var(status, "Vacuum", False, ua.VariantType.Boolean)
        await var(status, "Connected", False, ua.VariantType.Boolean)
        vision = await cell.add_object(idx, "Vision")
        await var(vision, "Watched", False, ua.VariantType.Boolean)
        await var(vision, "Alive", False, ua.VariantType.Boolean)
        await var(vision, "Restarts", 0, ua.VariantType.UInt32)
        await var(vision, "FlatFieldAge_h", -1.0, ua.VariantType.Double)
        await var(vision, "LinesLost", 0, ua.VariantType.UInt64)
        counters = await cell.add_object(idx, "Counters")
        for name in ("JobsSeen", "Picked", "Missed", "QueueOverflows"):
            await var(counters, name, 0, ua.VariantType.UInt64)
        await var(counters, "MissedByReason", "{}", ua.VariantType.String)
        alarms = await cell.add_object(idx, "Alarms")
        await var(alarms, "Active", [], ua.VariantType.String)
        await var(alarms, "Unacknowledged", 0, ua.VariantType.UInt32)
        await alarms.add_method(idx, "AcknowledgeAlarms", self._acknowledge, [], [ua.VariantType.String])
        await var(cell, "LastDevices", [], ua.VariantType.String)
        robots = await cell.add_object(idx, "Robots")
        for k in range(self.cfg.robot_count):
            robot = await robots.add_object(idx, f"Robot{k + 1}")
            for name in ("State", "Fault"):
                n[f"Robot{k + 1}.{name}"] = await robot.add_variable(idx, name, ua.Variant("", ua.VariantType.String))
            for name in ("JobsSeen", "Picked", "Passed", "Missed"):
                n[f"Robot{k + 1}.{name}"] = await robot.add_variable(idx, name, ua.Variant(0, ua.VariantType.UInt64))
        await server.start()
        self._server = server
        log.info("OPC UA on %s (namespace %s), following %s", self.endpoint, NAMESPACE, self.status_url)

    async def stop(self) -> None:
        """Stop serving and close the status connection."""
        if self.client is not None:
            await self.client.close()
        if self._server is not None:
            await self._server.stop()
            self._server = None

    async def follow(self, stop: asyncio.Event) -> None:
        """Follow the status endpoint until ``stop``, reconnecting every :data:`RETRY_S`; raises
        PermissionError when the endpoint refuses the token."""
        while not stop.is_set():
            client = StatusClient(self.status_url, self.token)
            try:
                await client.connect(timeout_s=2.0)
            except PermissionError:
                raise
            except Exception as exc:  # not there (yet): the server says Undefined meanwhile
                log.debug("status endpoint %s: %s", self.status_url, exc)
                await self._disconnected()
                await asyncio.sleep(RETRY_S)
                continue
            self.client = client
            try:
                async for s in client.messages():
                    await self._show(s)
                    if stop.is_set():
                        break
            except Exception as exc:  # the connection dropped, or a malformed push: reconnect
                log.warning("status endpoint %s: %s", self.status_url, exc)
            finally:
                self.client = None
                await client.close()
                await self._disconnected()

    async def _disconnected(self) -> None:
        from asyncua import ua

        await self._nodes["Connected"].write_value(ua.Variant(False, ua.VariantType.Boolean))
        await self._nodes["StateCurrent"].write_value(ua.Variant(int(PackMLState.UNDEFINED), ua.VariantType.Int32))
        await self._nodes["StateName"].write_value(ua.Variant("Undefined", ua.VariantType.String))

    async def _show(self, s: StatusSnapshot) -> None:
        from asyncua import ua

        n = self._nodes
        state = packml_state(s.state)
        c = s.counters
        values: dict[str, tuple[Any, Any]] = {
            "StateCurrent": (int(state), ua.VariantType.Int32),
            "StateName": (state.name.capitalize(), ua.VariantType.String),
            "CellState": (s.state, ua.VariantType.String), "Fault": (s.fault, ua.VariantType.String),
            "BeltSpeed_mm_s": (float(s.belt_speed_mm_s), ua.VariantType.Double),
            "Vacuum": (bool(s.vacuum), ua.VariantType.Boolean), "Connected": (True, ua.VariantType.Boolean),
            "JobsSeen": (c.jobs, ua.VariantType.UInt64), "Picked": (c.picked, ua.VariantType.UInt64),
            "Missed": (sum(c.missed.values()), ua.VariantType.UInt64),
            "QueueOverflows": (c.queue_overflows, ua.VariantType.UInt64),
            "MissedByReason": (json.dumps(dict(c.missed), sort_keys=True), ua.VariantType.String),
            "Active": ([f"{a.code}: {a.detail} ({'active' if a.active else 'cleared'}"
                        f"{'' if a.acked else ', unacknowledged'})" for a in s.alarms], ua.VariantType.String),
            "Unacknowledged": (sum(1 for a in s.alarms if not a.acked), ua.VariantType.UInt32),
            "LastDevices": ([f"job {e.job} device {e.device} {e.outcome}" + (f": {e.reason}" if e.reason else "")
                             for e in s.recent], ua.VariantType.String),
        }
        v = s.vision
        values.update({"Watched": (v is not None, ua.VariantType.Boolean),
                       "Alive": (v is not None and v.alive, ua.VariantType.Boolean),
                       "Restarts": (v.restarts if v is not None else 0, ua.VariantType.UInt32),
                       "FlatFieldAge_h": (float(v.flat_age_h) if v is not None and v.flat_age_h is not None else -1.0,
                                          ua.VariantType.Double),
                       "LinesLost": (v.lines_lost if v is not None else 0, ua.VariantType.UInt64)})
        for k, r in enumerate(s.robots):
            key = f"Robot{k + 1}."
            if key + "State" not in n:
                continue  # more robots than this gateway's configuration names
            values.update({key + "State": (r.state, ua.VariantType.String),
                           key + "Fault": (r.fault, ua.VariantType.String),
                           key + "JobsSeen": (r.jobs, ua.VariantType.UInt64),
                           key + "Picked": (r.picked, ua.VariantType.UInt64),
                           key + "Passed": (r.passed, ua.VariantType.UInt64),
                           key + "Missed": (r.missed, ua.VariantType.UInt64)})
        for name, (value, vtype) in values.items():
            await n[name].write_value(ua.Variant(value, vtype))
        self.snapshots += 1

    def _method(self, cmd: PackMLCommand) -> Any:
        async def call(parent: Any) -> list[Any]:
            return await self._send(cell_command(cmd))
        return call

    async def _packml_command(self, parent: Any, cntrl_cmd: Any) -> list[Any]:
        from asyncua import ua

        value = cntrl_cmd.Value if isinstance(cntrl_cmd, ua.Variant) else cntrl_cmd
        try:
            cmd = PackMLCommand(int(value))
        except (TypeError, ValueError):
            raise ua.uaerrors.BadOutOfRange() from None
        return await self._send(cell_command(cmd))

    async def _acknowledge(self, parent: Any) -> list[Any]:
        return await self._send("acknowledge")

    async def _send(self, command: str) -> list[Any]:
        """Send ``command`` on behalf of the configured user; [""] when accepted, [reason] when refused;
        BadNotConnected while the controller cannot be reached."""
        from asyncua import ua

        client = self.client
        if client is None:
            raise ua.uaerrors.BadNotConnected()
        try:
            reply = await client.command(command, on_behalf_of=f"opcua:{self.user}")
        except Exception as exc:  # no reply in time, the connection dropped
            log.warning("%s: %s", command, exc)
            raise ua.uaerrors.BadNotConnected() from None
        return [ua.Variant("" if reply.ok else reply.reason, ua.VariantType.String)]


def gateway_endpoint(cfg: CellConfig) -> str:
    """The opc.tcp address the configuration names."""
    g = cfg.gateway
    return f"opc.tcp://{g.opcua_host}:{g.opcua_port}/cell"


async def serve(cfg: CellConfig, opts: GatewayOptions, stop: asyncio.Event, *,
                ready: Any = None) -> Gateway:
    """Run the gateway until ``stop`` is set; ``ready(gateway)`` is called once it serves. Raises
    PermissionError for a refused token, OSError when the address is taken."""
    ep = cfg.endpoint
    token = opts.token or os.environ.get(ep.token_env, "")
    if not token:
        raise PermissionError(f"no token for the status endpoint: set {ep.token_env} or give --token")
    password = os.environ.get(cfg.gateway.opcua_password_env) or None
    if password is None:
        log.warning("no %s: OPC UA sessions are read-only (no commands)", cfg.gateway.opcua_password_env)
    gw = Gateway(cfg, opts.url or f"ws://{ep.host}:{ep.port}", token, opts.endpoint or gateway_endpoint(cfg),
                 password)
    await gw.start()
    try:
        if ready is not None:
            ready(gw)
        follower = asyncio.ensure_future(gw.follow(stop))
        stopper = asyncio.ensure_future(stop.wait())
        done, _ = await asyncio.wait({follower, stopper}, return_when=asyncio.FIRST_COMPLETED)
        for t in (follower, stopper):
            if t not in done:
                t.cancel()
        if follower in done:
            follower.result()  # a refused token
    finally:
        await gw.stop()
    return gw


def gateway_process(cfg: CellConfig, opts: GatewayOptions) -> int:
    """`cell gateway opcua`: :func:`serve` until SIGINT or SIGTERM; 2 (the reason on stderr) when it cannot."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    for noisy in ("asyncua", "websockets"):
        logging.getLogger(noisy).setLevel(logging.WARNING)

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await serve(cfg, opts, stop, ready=lambda gw: print(f"cell gateway: OPC UA on {gw.endpoint}, following "
                                                            f"{gw.status_url}", file=sys.stderr, flush=True))

    try:
        asyncio.run(main())
    except (PermissionError, OSError) as exc:
        print(f"cell gateway: {exc}", file=sys.stderr)
        return 2
    return 0
