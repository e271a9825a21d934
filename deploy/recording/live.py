"""The live Foxglove view of a flight (`cfswarm fly|dry-run --foxglove`): a foxglove-sdk WebSocket server that
is a second sink of the recorder's own foxglove Context (docs/live-view.md §1).

Every channel of a context logs each message to every sink the context has, so the recorder's writer thread
writes each message once and it reaches the MCAP file and the connected clients with the same channel,
schema, bytes and log time. Nothing here runs on the loop's thread: the server sends from its own threads
and queues, each client's queue holds `message_backlog` messages and drops its oldest when a client reads
too slowly (docs/live-view.md §2), so a slow, greedy or vanished client costs the flight nothing.

Operator actions (docs/live-view.md §4): the server offers the services `/cfswarm/land_all` and
`/cfswarm/estop_all` (the Services capability) on loopback, and on another address only when the
configuration allows it. A call only records the request; the loop reads it at its next tick, as it reads
a key, and logs it as an event.
"""

from __future__ import annotations

import ipaddress
import json
import logging
from dataclasses import dataclass
from enum import Enum
from typing import Any

import foxglove
from foxglove import MessageSchema, Schema, Service, ServiceRequest, ServiceSchema
from foxglove.websocket import Capability

from cfswarm.deploy.operator import Operator, OperatorCall, OperatorCalls

log = logging.getLogger(__name__)

LOOPBACK_HOST = "127.0.0.1"
DEFAULT_PORT = 8765  # Foxglove's own default for a WebSocket connection


@dataclass(frozen=True)
class LiveViewOptions:
    """Where the live view listens. `port` 0 picks a free port (the chosen one is printed and logged)."""

    host: str = LOOPBACK_HOST
    port: int = DEFAULT_PORT
    message_backlog: int = 1024  # per client; the oldest message is dropped beyond it
    # Operator actions from a server on another address than loopback ([logging] remote_foxglove_actions).
    allow_remote_actions: bool = False

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise ValueError(f"live view port {self.port} is not in [0, 65535]")
        if self.message_backlog < 1:
            raise ValueError(f"live view message_backlog must be >= 1, got {self.message_backlog}")

    @property
    def loopback(self) -> bool:
        return is_loopback(self.host)

    @property
    def actions(self) -> bool:
        """Whether Foxglove may land or stop the swarm through this server."""
        return self.loopback or self.allow_remote_actions


def is_loopback(host: str) -> bool:
    """True for a loopback address or `localhost`; a name is not resolved (a lookup could say anything)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def exposure_warning(options: LiveViewOptions) -> str | None:
    """The warning for a live view that other machines can reach, or None on loopback."""
    if options.loopback:
        return None
    return (
        f"the live view listens on {options.host}: anyone who can reach that address can watch this flight "
        f"(positions, maps, events); use it only on the lab's own network"
    )


class LiveAction(str, Enum):
    """What Foxglove may ask of the whole swarm; the values are the station's Operator requests."""

    LAND_ALL = "land all"
    STOP_ALL = "stop all"  # every vehicle's motors off at once, in the air too: the e-stop


SERVICE_NAMES = {LiveAction.LAND_ALL: "/cfswarm/land_all", LiveAction.STOP_ALL: "/cfswarm/estop_all"}
_ACTION_SCHEMA = MessageSchema(
    encoding="json",
    schema=Schema(
        name="cfswarm.OperatorAction",
        encoding="jsonschema",
        data=json.dumps({"type": "object", "description": "no fields: the call is the request"}).encode(),
    ),
)
_REPLY_SCHEMA = MessageSchema(
    encoding="json",
    schema=Schema(
        name="cfswarm.OperatorActionReply",
        encoding="jsonschema",
        data=json.dumps({"type": "object", "properties": {"accepted": {"type": "string"}}}).encode(),
    ),
)


LIVE_SOURCE = "live-view"  # the source of events about the live view: where it listens, what its clients asked


def action_services(calls: OperatorCalls) -> list[Service]:
    """The live view's operator services: each call is pushed to `calls`."""

    def handler(action: LiveAction) -> Any:
        def on_call(request: ServiceRequest) -> bytes:
            calls.push(
                OperatorCall(
                    f"Foxglove client {request.client_id}: {action.value}", LIVE_SOURCE, Operator(action.value)
                )
            )
            log.warning("live view: client %d asked to %s", request.client_id, action.value)
            return json.dumps({"accepted": action.value}).encode()

        return on_call

    return [
        Service(
            name,
            schema=ServiceSchema(f"cfswarm.{action.name}", request=_ACTION_SCHEMA, response=_REPLY_SCHEMA),
            handler=handler(action),
        )
        for action, name in SERVICE_NAMES.items()
    ]


class LiveView:
    """A running WebSocket server on `context` (the recorder's). Stop it with close().

    `actions` holds what its clients asked for when `options.actions` allows them, else None.
    """

    def __init__(self, context: foxglove.Context, options: LiveViewOptions, name: str) -> None:
        self.options = options
        self.actions = OperatorCalls() if options.actions else None
        try:
            self._server: Any = foxglove.start_server(
                name=name,
                host=options.host,
                port=options.port,
                context=context,
                message_backlog_size=options.message_backlog,
                capabilities=[Capability.Services] if self.actions is not None else None,
                supported_encodings=["json"] if self.actions is not None else None,
                services=action_services(self.actions) if self.actions is not None else None,
            )
        except RuntimeError as error:  # foxglove-sdk's FoxgloveError: the port is taken, the host unknown
            raise OSError(
                f"cannot serve the live view on {options.host}:{options.port}: {error}; choose another "
                f"--foxglove-port (0 picks a free one) or --foxglove-host"
            ) from None

    @property
    def port(self) -> int:
        return int(self._server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.options.host}:{self.port}"

    def close(self) -> None:
        self._server.stop()
