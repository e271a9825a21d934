"""GP-state messages between agent processes over Zenoh: a loopback-safe session, authenticated channels
under one per-flight prefix, liveliness tokens for membership, and the consensus Transport on top.

Key layout (docs/distribution.md §2), P the flight's prefix, S a sender id (an agent's index, or STATION):
    P/gp/S           an agent's GP state of (step, round)           P/exclusion/S  whom it excluded in a round
    P/pose/STATION   the station's poses and graph of a step         P/action/S     an agent's action of a step
    P/members/S      liveliness token of every live participant   P/ready/S      ... that sees its peers
Every payload is sealed (docs/distribution.md §3): a header (sender, step, round), the body, and an HMAC-SHA256
with the flight's key over the key expression, the header and the body. A receiver accepts a sender's
(step, round) on a channel only if it is newer than the last one it accepted there: replays are refused.

One session may host a team of agents (docs/distribution.md §9): each keeps its own keys and tokens, a remote
message is checked once for the whole team, and the members' states reach each other in memory.
"""

from __future__ import annotations

import functools
import hashlib
import hmac
import ipaddress
import json
import logging
import os
import re
import secrets
import stat
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

import zenoh

from .message import GPStateMessage, MessageError
from .node import GPNode, merge_team

_log = logging.getLogger(__name__)

#: liveliness channels: "members" (the session is there), "ready" (it sees the members it talks to)
PRESENCE = ("members", "ready")

#: the sender id of the ground station (agents are 0 .. N-1)
STATION = 0xFFFF_FFFF

SEAL_VERSION = 1
_SEAL_MAGIC = b"CFSZ"
_SEAL_HEADER = struct.Struct("<4sHIQI")  # magic, version, sender, step, round
_MAC_SIZE = hashlib.sha256().digest_size
KEY_SIZE = 32  # bytes of the per-flight key

#: why a sealed message was refused; FlightBus.rejected counts them under these names
SEAL_REJECT_REASONS = (
    "malformed",  # too short, bad magic, or a key expression that names no sender
    "version",  # a seal version this process does not speak
    "bad_mac",  # not sealed with this flight's key (an outsider, another flight, or altered on the way)
    "sender_mismatch",  # the header's sender is not the one its key expression names
    "unknown_sender",  # not a participant of this flight
    "replay",  # a (step, round) not newer than the last accepted from that sender on that channel
    "late",  # a GP state of a round this agent has already closed
    "hosted_sender",  # a remote message on the key of a participant this session hosts: an impostor, or a twin
)

_ENDPOINT = re.compile(r"^(tcp|tls|quic)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(\d{1,5})$")
_PREFIX = re.compile(r"^[A-Za-z0-9_-]+(/[A-Za-z0-9_-]+)*$")


class DistributionError(ValueError):
    """A Zenoh setting that would expose the flight (an unspecified address, a malformed endpoint, no key)."""


def check_endpoint(endpoint: str, listen: bool) -> str:
    """Refuse an endpoint that is malformed or, to listen on, not one literal, specified address: Zenoh's
    default peer listens on every interface (docs/distribution.md §1)."""
    match = _ENDPOINT.match(endpoint)
    if match is None:
        raise DistributionError(f"endpoint {endpoint!r} is not PROTOCOL/HOST:PORT (e.g. tcp/127.0.0.1:7450)")
    host, port = match.group(2).strip("[]"), int(match.group(3))
    if port > 65535:
        raise DistributionError(f"endpoint {endpoint!r}: port {port} is beyond 65535")
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        if listen:
            raise DistributionError(
                f"listen endpoint {endpoint!r}: name an IP address (a host name may resolve to every interface)"
            ) from None
        return endpoint
    if address.is_unspecified or address.is_multicast:
        raise DistributionError(
            f"endpoint {endpoint!r} would {'listen on every interface' if listen else 'reach no one host'}: "
            "name one address, e.g. tcp/127.0.0.1:7450"
        )
    return endpoint


@dataclass(frozen=True)
class ZenohSettings:
    """Where a participant listens and whom it connects to, the flight's prefix and key, the round deadline.

    gossip lets peers learn each other's listen locators through a common peer, so that agents that all
    connect to the station also reach each other (Zenoh peers do not forward: docs/distribution.md §1).
    """

    prefix: str
    key: bytes = field(repr=False)
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    round_deadline_s: float = 0.05
    gossip: bool = True

    def __post_init__(self) -> None:
        if not _PREFIX.match(self.prefix):
            raise DistributionError(f"prefix {self.prefix!r}: use letters, digits, '_', '-' in '/'-separated parts")
        if len(self.key) < 16:
            raise DistributionError(f"the flight key has {len(self.key)} bytes, at least 16 are needed")
        for endpoint in self.listen:
            check_endpoint(endpoint, listen=True)
        for endpoint in self.connect:
            check_endpoint(endpoint, listen=False)
        if not (0.0 < self.round_deadline_s <= 10.0):
            raise DistributionError(f"round_deadline_s = {self.round_deadline_s}: use a value in (0, 10] s")


_MAX_KEY_FILE_BYTES = 1024  # one line of hex: 64 digits from write_flight_key


def write_flight_key(path: Path) -> None:
    """A new random flight key, hex on one line, readable by its owner only (docs/distribution.md §3)."""
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(descriptor, "w") as out:
        out.write(secrets.token_hex(KEY_SIZE) + "\n")


def read_flight_key(path: Path) -> bytes:
    """The key of a key file; DistributionError naming the file (never its content) on anything else."""
    try:
        info = path.stat()
        key_file = stat.S_ISREG(info.st_mode) and info.st_size <= _MAX_KEY_FILE_BYTES  # a device is read forever
        key = bytes.fromhex(path.read_text(encoding="ascii").strip()) if key_file else b""
    except (OSError, UnicodeDecodeError, ValueError) as error:
        raise DistributionError(
            f"flight key {path}: cannot be read as one line of hex ({type(error).__name__})"
        ) from None
    if not key_file:
        raise DistributionError(
            f"flight key {path} is not a key file (a directory, a device or over "
            f"{_MAX_KEY_FILE_BYTES} bytes): give the file `cfswarm flight-key` wrote"
        )
    if info.st_mode & 0o077:
        raise DistributionError(f"flight key {path} is readable by others: chmod 600 {path}")
    if len(key) < 16:
        raise DistributionError(f"flight key {path} holds {len(key)} bytes, at least 16 are needed")
    return key


def zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    """A peer with exactly the given endpoints, multicast scouting off; the effective values are read back."""
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))  # [] = no listener at all
    config.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    config.insert_json5("scouting/multicast/enabled", "false")  # default on: UDP multicast on the LAN
    config.insert_json5("scouting/gossip/enabled", json.dumps(settings.gossip))
    config.insert_json5("scouting/gossip/multihop", "false")
    # Default on: peers on one host move messages over 3 KiB (every GP state) through shared memory, whose pool
    # each process sets up (mmap, mlock, page faults) on its first such message: at 30 agents that burst starved
    # the second step's rounds past their deadline (docs/distribution.md §2). Sealed bytes gain nothing from it.
    config.insert_json5("transport/shared_memory/enabled", "false")
    # get_json answers JSON text
    if (
        json.loads(config.get_json("scouting/multicast/enabled")) is not False
        or json.loads(config.get_json("listen/endpoints")) != list(settings.listen)
        or json.loads(config.get_json("transport/shared_memory/enabled")) is not False
    ):
        raise DistributionError(
            "zenoh did not take the settings cfswarm needs (multicast scouting, listen endpoints, shared memory)"
        )
    return config


def seal(key: bytes, key_expr: str, sender: int, step: int, round_index: int, body: bytes) -> bytes:
    signed = _SEAL_HEADER.pack(_SEAL_MAGIC, SEAL_VERSION, sender, step, round_index) + body
    return signed + _mac(key, key_expr, signed)


def _mac(key: bytes, key_expr: str, signed: bytes | memoryview) -> bytes:
    """HMAC-SHA256 over the key expression and the signed bytes, in one pass without joining them (a GP state
    is ~7 KB, and every receiver checks every neighbour's)."""
    mac = hmac.new(key, key_expr.encode(), hashlib.sha256)
    mac.update(signed)
    return mac.digest()


@dataclass(frozen=True)
class Sealed:
    """A payload whose seal checked out: who sent it, for which step and round, and its body."""

    channel: str
    sender: int
    step: int
    round_index: int
    body: bytes

    @property
    def order(self) -> tuple[int, int]:
        return self.step, self.round_index


def unseal(key: bytes, key_expr: str, payload: bytes) -> tuple[int, int, int, bytes]:
    """(sender, step, round, body) of a sealed payload; MessageError with a SEAL_REJECT_REASONS reason."""
    if len(payload) < _SEAL_HEADER.size + _MAC_SIZE:
        raise MessageError("malformed", f"{len(payload)} bytes is shorter than a seal")
    magic, version, sender, step, round_index = _SEAL_HEADER.unpack_from(payload)
    if magic != _SEAL_MAGIC:
        raise MessageError("malformed", f"bad magic {magic!r}")
    if version != SEAL_VERSION:
        raise MessageError("version", f"seal version {version}, this process speaks {SEAL_VERSION}")
    view = memoryview(payload)
    if not hmac.compare_digest(view[-_MAC_SIZE:], _mac(key, key_expr, view[:-_MAC_SIZE])):
        raise MessageError("bad_mac", f"a message on {key_expr} is not sealed with this flight's key")
    return sender, step, round_index, payload[_SEAL_HEADER.size : -_MAC_SIZE]


def _close(session: zenoh.Session) -> None:
    session.close()  # type: ignore[no-untyped-call]  # zenoh's stub leaves close() unannotated


class FlightBus:
    """One process's Zenoh session of a flight: sealed puts, checked subscriptions, membership.

    `hosted` are the participants this session speaks for (one agent, a team of agents, or STATION), each on its
    own keys and tokens; `participants` the sender ids accepted (the agents and STATION). Close it (or use `with`):
    an open session keeps the interpreter from exiting.
    """

    def __init__(self, settings: ZenohSettings, hosted: Iterable[int], participants: Iterable[int]) -> None:
        self.settings = settings
        self.hosted = tuple(sorted({int(h) for h in hosted}))
        if not self.hosted:
            raise ValueError("a FlightBus hosts at least one participant")
        self.participants = frozenset(int(p) for p in participants) | set(self.hosted)
        self.rejected: Counter[str] = Counter()
        self._last: dict[tuple[str, int], tuple[int, int]] = {}
        self._lock = threading.Lock()
        self._present: dict[str, set[int]] = {channel: set() for channel in PRESENCE}
        self._presence_change = threading.Condition(self._lock)
        self._subscribers: list[zenoh.Subscriber[None]] = []
        self._tokens: dict[tuple[str, int], zenoh.LivelinessToken] = {}
        # (channel, sender): (its key, its publisher, declared once)
        self._publishers: dict[tuple[str, int], tuple[str, zenoh.Publisher]] = {}
        self.session = zenoh.open(zenoh_config(settings))
        try:
            for channel in PRESENCE:
                self._subscribers.append(
                    self.session.liveliness().declare_subscriber(
                        self.key(channel, "*"), functools.partial(self._on_presence, channel), history=True
                    )
                )
        except BaseException:
            _close(self.session)
            raise

    def join(self) -> None:
        """Declare every hosted participant's membership token. Call it after subscribing: a session's declarations
        reach a peer in order, so whoever sees the token also sees the subscriptions (docs/distribution.md §2)."""
        self._declare("members")

    def announce_ready(self) -> None:
        """Declare the ready tokens: the hosted participants see the members they must talk to
        (docs/distribution.md §2)."""
        self._declare("ready")

    def _declare(self, channel: str) -> None:
        for sender in self.hosted:
            if (channel, sender) not in self._tokens:
                self._tokens[(channel, sender)] = self.session.liveliness().declare_token(self.key(channel, sender))

    def key(self, channel: str, sender: int | str) -> str:
        return f"{self.settings.prefix}/{channel}/{sender}"

    def put(self, channel: str, sender: int, step: int, round_index: int, body: bytes) -> int:
        """Seal and publish `body` on hosted participant `sender`'s key of `channel`; returns the bytes sent."""
        if (channel, sender) not in self._publishers:
            if sender not in self.hosted:
                raise ValueError(f"this session hosts {list(self.hosted)}, it cannot speak for {sender}")
            # Declared once per key: Zenoh resolves the key and its routes then, not on every message. BLOCK:
            # a round's state must not be dropped on a full queue; express: sent at once, not held for a batch.
            key_expr = self.key(channel, sender)
            self._publishers[(channel, sender)] = (
                key_expr,
                self.session.declare_publisher(
                    key_expr, congestion_control=zenoh.CongestionControl.BLOCK, express=True
                ),
            )
        key_expr, publisher = self._publishers[(channel, sender)]
        payload = seal(self.settings.key, key_expr, sender, step, round_index, body)
        publisher.put(payload)
        return len(payload)

    def subscribe(self, channel: str, handler: Callable[[Sealed], None]) -> None:
        """Call handler (on a Zenoh thread) with every sealed message of another process's participant on
        `channel` that checks out and is newer than the last one accepted from its sender there: once per sample
        for the whole session, whatever team it hosts."""

        def on_sample(sample: zenoh.Sample) -> None:
            message = self.check(channel, str(sample.key_expr), sample.payload.to_bytes())
            if message is not None:
                handler(message)

        self._subscribers.append(
            self.session.declare_subscriber(self.key(channel, "*"), on_sample, allowed_origin=zenoh.Locality.REMOTE)
        )

    def check(self, channel: str, key_expr: str, payload: bytes) -> Sealed | None:
        """The Sealed message, or None after counting why it was refused."""
        try:
            named = key_expr.rpartition("/")[2]
            if not named.isdigit():
                raise MessageError("malformed", f"key expression {key_expr} names no sender")
            sender, step, round_index, body = unseal(self.settings.key, key_expr, payload)
            if sender != int(named):
                raise MessageError("sender_mismatch", f"sender {sender} published on {key_expr}")
            if sender not in self.participants:
                raise MessageError("unknown_sender", f"sender {sender} is not a participant of this flight")
            if sender in self.hosted:  # remote samples only reach a subscriber: not the hosted one's own
                raise MessageError("hosted_sender", f"another process speaks as {sender}, which this one hosts")
            with self._lock:
                last = self._last.get((channel, sender))
                if last is not None and (step, round_index) <= last:
                    raise MessageError("replay", f"{key_expr} step {step} round {round_index}, already had {last}")
                self._last[(channel, sender)] = (step, round_index)
        except MessageError as error:
            self.count_rejection(error.reason)
            return None
        return Sealed(channel, sender, step, round_index, body)

    def count_rejection(self, reason: str) -> None:
        with self._lock:
            self.rejected[reason] += 1

    # -- membership -------------------------------------------------------------------------
    def _on_presence(self, channel: str, sample: zenoh.Sample) -> None:
        named = str(sample.key_expr).rpartition("/")[2]
        if not named.isdigit() or int(named) not in self.participants:
            return
        with self._presence_change:
            if sample.kind == zenoh.SampleKind.PUT:
                self._present[channel].add(int(named))
            else:
                self._present[channel].discard(int(named))
            self._presence_change.notify_all()

    def members(self, channel: str = "members") -> frozenset[int]:
        """The participants whose token of `channel` (members, ready) is alive now, this one included."""
        with self._lock:
            return frozenset(self._present[channel])

    def wait_for_members(self, wanted: Iterable[int], timeout_s: float, channel: str = "members") -> bool:
        wanted_set = frozenset(wanted)
        with self._presence_change:
            return self._presence_change.wait_for(lambda: wanted_set <= self._present[channel], timeout_s)

    # -- lifetime -------------------------------------------------------------------------
    def close(self) -> None:
        if not self.session.is_closed():
            _close(self.session)

    def __enter__(self) -> "FlightBus":
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


class ZenohTransport:
    """The consensus endpoint of the agents a FlightBus hosts (one, or a team; docs/distribution.md §9).

    A member's state is published for (step, round) and handed to the co-located members as the message itself
    (no wire, no Zenoh round trip); a remote state is decoded once for the team, and every member merges that one
    object, so its validation (cached in the message) runs once per process. receive() offers the states of the
    round the team is in (start_round), co-located and remote alike.
    """

    def __init__(self, bus: FlightBus) -> None:
        self.bus = bus
        self.members = tuple(m for m in bus.hosted if m != STATION)
        self.round: tuple[int, int] = (-1, -1)
        self._states: dict[tuple[int, int], dict[int, GPStateMessage]] = {}
        self._arrived = threading.Condition()
        self._awaited: frozenset[int] | None = None  # whom wait() waits for; None while nobody waits
        bus.subscribe("gp", self._on_state)

    def start_round(self, step: int, round_index: int) -> None:
        """Enter (step, round): states of earlier rounds still buffered are dropped, later ones are kept."""
        with self._arrived:
            self.round = (int(step), int(round_index))
            self._states = {order: states for order, states in self._states.items() if order >= self.round}

    def publish(self, message: GPStateMessage) -> None:
        """A member's state of this round: to its co-located team mates in memory, to the others over Zenoh."""
        if message.sender not in self.members:
            raise ValueError(
                f"the transport of agents {list(self.members)} cannot publish agent {message.sender}'s state"
            )
        step, round_index = self.round
        if step < 0:
            raise RuntimeError("call start_round(step, round) before publishing a state")
        with self._arrived:
            self._states.setdefault(self.round, {})[message.sender] = message
        self.bus.put("gp", message.sender, step, round_index, message.encode())

    def receive(self, senders: Iterable[int]) -> list[GPStateMessage]:
        """The states of this round from those of `senders` that have sent one, in the order of `senders`."""
        with self._arrived:
            states = self._states.get(self.round, {})
            return [states[s] for s in senders if s in states]

    def wait(self, senders: Iterable[int], deadline: float) -> frozenset[int]:
        """Block until every one of `senders` has sent its state of this round or time.monotonic() passes
        `deadline`; returns the senders heard."""
        wanted = frozenset(senders)
        with self._arrived:
            self._awaited = wanted
            try:
                while not self._all_arrived():
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    self._arrived.wait(left)
            finally:
                self._awaited = None
            return wanted & self._states.get(self.round, {}).keys()

    def _all_arrived(self) -> bool:
        """Whether every awaited sender's state of this round is in (called holding the condition's lock)."""
        return self._awaited is not None and self._awaited <= self._states.get(self.round, {}).keys()

    def _on_state(self, sealed: Sealed) -> None:
        try:
            message = GPStateMessage.decode(sealed.body)
        except MessageError as error:
            self.bus.count_rejection(error.reason)  # sealed by a member, yet no GP state
            return
        if message.sender != sealed.sender:
            self.bus.count_rejection("sender_mismatch")  # a member speaking for another
            return
        with self._arrived:
            if sealed.order < self.round:
                self.bus.count_rejection("late")
                return
            self._states.setdefault(sealed.order, {})[sealed.sender] = message
            if self._all_arrived():  # wake the round once, when it is complete, not at every neighbour's state
                self._arrived.notify_all()


@dataclass(frozen=True)
class RoundRecord:
    """What one agent merged in one consensus round: the log keeps it, and the in-process pipeline given the
    same `heard` sets computes the same states bit for bit (docs/distribution.md §4)."""

    step: int
    round_index: int
    agent: int
    heard: tuple[int, ...]  # neighbours whose state of this round arrived by the deadline, ascending
    excluded: tuple[int, ...]  # neighbours with a weight this round that did not, ascending

    def as_dict(self) -> dict[str, object]:
        return {
            "step": self.step,
            "round": self.round_index,
            "agent": self.agent,
            "heard": list(self.heard),
            "excluded": list(self.excluded),
        }


def consensus_rounds(
    nodes: Sequence[GPNode],
    transport: ZenohTransport,
    step: int,
    t_ns: int,
    weights: Mapping[int, Mapping[int, float]],
    rounds: int,
    deadline_s: float,
) -> list[RoundRecord]:
    """`rounds` consensus rounds of policy step `step` for a team's `nodes` (one or more, `weights[agent]` each
    one's row of W): every node publishes its state, the team waits for its neighbours' states of the round up to
    deadline_s, then each node merges those of its neighbours that came, in ascending sender order (the in-process
    order; the team's nodes in one merge_team call), and the exclusion of the others is published and logged, agent
    by agent. The nodes publish before any merges, so a co-located neighbour's state is that of the round, as a
    remote one's."""
    records = []
    awaited = {j for node in nodes for j in weights[node.agent_id]}
    for round_index in range(rounds):
        transport.start_round(step, round_index)
        for node in nodes:
            transport.publish(node.to_message(t_ns))
        arrived = transport.wait(awaited, time.monotonic() + deadline_s)
        heard_states = []
        for node in nodes:
            row = weights[node.agent_id]
            heard = tuple(sorted(arrived & row.keys()))
            excluded = tuple(sorted(row.keys() - arrived))
            record = RoundRecord(step, round_index, node.agent_id, heard, excluded)
            if excluded:
                transport.bus.put("exclusion", node.agent_id, step, round_index, json.dumps(record.as_dict()).encode())
                _log.warning(
                    "agent %d, step %d round %d: no state from %s within %.0f ms: excluded this round",
                    node.agent_id,
                    step,
                    round_index,
                    list(excluded),
                    deadline_s * 1e3,
                )
            heard_states.append(transport.receive(heard))
            records.append(record)
        merge_team(nodes, heard_states, [weights[node.agent_id] for node in nodes])
    return records
