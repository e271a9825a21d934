"""One Crazyradio shared by the virtual Crazyflies of one `radio://K/CHANNEL/RATE` (docs/radio-model.md §1).

The radio carries one transaction at a time: at most one uplink packet of one Crazyflie and, on its
acknowledgement, at most one downlink packet of the same Crazyflie; broadcasts go first and carry no
downlink. A transaction costs the profile's packet time, one more for a retry, plus an address switch when it
goes to another Crazyflie than the one before (§2, §3). Crazyflies are served in turn, as cflib's shared radio
thread serves its links.

Over budget the queues grow: stream packets (setpoints, poses, log data, pings) beyond `stream_queue` per
Crazyflie and direction push out the oldest, which is counted as dropped; requests and replies are queued
without limit, delayed but never lost (§4). Everything runs on the swarm's event-loop thread; `snapshot()`
may be read from any thread.
"""

from __future__ import annotations

import collections
import logging
import math
import random
import socket
from dataclasses import asdict, dataclass, field, replace

from cfswarm.deploy.radio.crazyradio import RadioProfile
from cfswarm.deploy.virtual.crazyflie import MAX_DATAGRAM, READS_PER_TURN, Broadcast, receive_stamped
from cfswarm.deploy.virtual.crtp import Port

logger = logging.getLogger(__name__)

DELAY_WINDOW = 4096  # queue delays kept for the percentiles of a snapshot


def is_stream(data: bytes) -> bool:
    """Traffic the radio may drop when saturated (docs/radio-model.md §4): setpoints, external poses, log data
    and pings, each soon superseded by the next. High-level commands, the notify-setpoint-stop that hands a
    takeoff or land to the planner (p7/c1, docs/crtp.md §4.2), the e-stop keep-alive and everything with a
    reply are delayed instead: a lost takeoff or keep-alive is not what a saturated radio does (the link layer
    retransmits them until acknowledged; cflib makes the sender wait)."""
    if len(data) < 2:
        return False
    port, channel = data[0] >> 4, data[0] & 3
    return (
        port in (Port.COMMANDER, Port.LOCALIZATION)
        or (port == Port.GENERIC_SETPOINT and channel == 0)
        or (port == Port.LOG and channel == 2)
        or (port == Port.LINK and channel == 0)
    )


@dataclass
class RadioStats:
    """Cumulative counters of one radio."""

    transactions: int = 0
    busy_s: float = 0.0
    uplink: int = 0
    downlink: int = 0
    broadcasts: int = 0
    command_broadcasts: int = 0  # of them, all-vehicle commands (not localization), each repeat counted
    retries: int = 0
    address_switches: int = 0
    dropped_uplink: int = 0  # stream packets pushed out of a full queue
    dropped_downlink: int = 0
    dropped_broadcasts: int = 0
    garbled_broadcasts: int = 0  # empty or longer than one CRTP packet
    late: int = 0  # stream packets delivered more than late_s after they reached the radio
    requests: int = 0
    requests_delayed: int = 0  # requests and replies delivered more than late_s after they reached the radio
    max_request_delay_s: float = 0.0
    delays_s: collections.deque = field(default_factory=lambda: collections.deque(maxlen=DELAY_WINDOW))


@dataclass
class _Member:
    crazyflie: object
    uplink: collections.deque = field(default_factory=collections.deque)  # (t_arrived, data, address, stream)
    downlink: collections.deque = field(default_factory=collections.deque)


class VirtualRadio:
    """The shared radio of some virtual Crazyflies; `name` is the config's radio (e.g. radio://0/80/2M)."""

    def __init__(self, name: str, profile: RadioProfile, seed: int = 0):
        self.name = name
        self.profile = profile
        self.stats = RadioStats()
        self._members: list[_Member] = []
        self._index: dict[int, int] = {}  # id(crazyflie) -> member index
        self._broadcasts: collections.deque = collections.deque()  # (t_arrived, data, stream)
        self._turn = 0
        self._last_target: int | None = None
        self._busy_until = 0.0
        self._pending = 0
        self._rng = random.Random(seed)
        self.sock: socket.socket | None = None  # where the station's broadcasts arrive (udp://host:port)

    def add(self, crazyflie) -> None:
        self._index[id(crazyflie)] = len(self._members)
        self._members.append(_Member(crazyflie))

    @property
    def crazyflies(self) -> list:
        return [m.crazyflie for m in self._members]

    @property
    def broadcast_uri(self) -> str | None:
        if self.sock is None:
            return None
        host, port = self.sock.getsockname()[:2]
        return f"udp://{host}:{port}"

    def on_readable(self, now: float) -> None:
        """Broadcast datagrams from the station: one CRTP packet each, as the dongle sends them."""
        for _ in range(READS_PER_TURN):
            try:
                data, _address, arrived = receive_stamped(self.sock, now)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                logger.debug("%s: broadcast recvfrom: %s", self.name, exc)
                continue
            if not data or len(data) > MAX_DATAGRAM:
                self.stats.garbled_broadcasts += 1
                continue
            self.broadcast(data, arrived)

    # packets in ---------------------------------------------------------------------------
    def uplink(self, crazyflie, data: bytes, address, now: float) -> None:
        """A datagram from the station to `crazyflie`, waiting for its transaction."""
        member = self._members[self._index[id(crazyflie)]]
        stream = is_stream(data)
        if self._enqueue(member.uplink, (now, data, address, stream), stream):
            self.stats.dropped_uplink += 1

    def downlink(self, crazyflie, data: bytes, address, now: float) -> None:
        """A packet from `crazyflie` to the station, waiting for an acknowledgement to ride on."""
        member = self._members[self._index[id(crazyflie)]]
        stream = is_stream(data)
        if self._enqueue(member.downlink, (now, data, address, stream), stream):
            self.stats.dropped_downlink += 1

    def broadcast(self, data: bytes, now: float) -> None:
        """A broadcast packet for every Crazyflie of the radio (never acknowledged). Over budget the oldest stream
        broadcast (poses, a stop setpoint) is pushed out; a command (takeoff, land, the keep-alive) waits, as the
        station's sender waits for the dongle (docs/radio-model.md §11)."""
        stream = is_stream(data)
        if self._enqueue(
            self._broadcasts, (now, data, None, stream), stream, self.profile.stream_queue * max(1, len(self._members))
        ):
            self.stats.dropped_broadcasts += 1

    def _enqueue(self, queue: collections.deque, item: tuple, stream: bool, limit: int | None = None) -> bool:
        """Append; True when a stream packet had to be pushed out to make room (more than `limit`, by default
        `stream_queue`, stream packets queued)."""
        dropped = False
        limit = self.profile.stream_queue if limit is None else limit
        if stream and sum(1 for entry in queue if entry[3]) >= limit:
            for k, entry in enumerate(queue):
                if entry[3]:
                    del queue[k]
                    self._pending -= 1
                    dropped = True
                    break
        queue.append(item)
        self._pending += 1
        return dropped

    # transactions -------------------------------------------------------------------------
    def next_due(self) -> float:
        """When `service` has work, or inf."""
        return self._busy_until if self._pending else math.inf

    def service(self, now: float) -> None:
        """Run every transaction that can start by `now`."""
        profile, stats = self.profile, self.stats
        while self._pending and self._busy_until <= now:
            if self._broadcasts:
                arrived, data, _address, stream = self._broadcasts.popleft()
                self._pending -= 1
                cost = profile.packet_s + self._switch(-1)
                self._account(arrived, now, cost, stream)
                stats.broadcasts += 1
                stats.command_broadcasts += data[0] >> 4 != Port.LOCALIZATION
                heard = Broadcast(data)  # decoded once: every Crazyflie of the radio hears the same packet
                for member in self._members:
                    member.crazyflie.on_broadcast(heard, now)
                continue
            member_index = self._next_member()
            member = self._members[member_index]
            cost = profile.packet_s + self._switch(member_index)
            if profile.retry_fraction and self._rng.random() < profile.retry_fraction:
                cost += profile.packet_s
                stats.retries += 1
            up = member.uplink.popleft() if member.uplink else None
            down = member.downlink.popleft() if member.downlink else None
            stats.transactions += 1
            if up is not None:
                self._pending -= 1
                stats.uplink += 1
                self._account(up[0], now, cost, up[3])
                member.crazyflie.receive_over_radio(up[1], up[2], now)
                cost = 0.0  # the downlink rides on the same transaction
            if down is not None:
                self._pending -= 1
                stats.downlink += 1
                self._account(down[0], now, cost, down[3])
                member.crazyflie.transmit_over_radio(down[1], down[2])

    def _next_member(self) -> int:
        count = len(self._members)
        for step in range(count):
            k = (self._turn + step) % count
            member = self._members[k]
            if member.uplink or member.downlink:
                self._turn = k + 1
                return k
        raise AssertionError("pending packets counted but none queued")

    def _switch(self, target: int) -> float:
        if self._last_target == target or self._last_target is None:
            self._last_target = target
            return 0.0
        self._last_target = target
        self.stats.address_switches += 1
        return self.profile.address_switch_s

    def _account(self, arrived: float, now: float, cost: float, stream: bool) -> None:
        """One packet's transaction starts when the radio is free and the packet is there."""
        stats = self.stats
        start = max(self._busy_until, arrived)
        self._busy_until = start + cost
        stats.busy_s += cost
        delay = start - arrived  # the radio's own queueing, not the lateness of this event loop
        stats.delays_s.append(delay)
        if stream:
            if delay > self.profile.late_s:
                stats.late += 1
        else:
            stats.requests += 1
            stats.max_request_delay_s = max(stats.max_request_delay_s, delay)
            if delay > self.profile.late_s:
                stats.requests_delayed += 1

    def snapshot(self) -> dict:
        """Cumulative counters, queue lengths and recent queue-delay percentiles (JSON-ready)."""
        stats = replace(self.stats, delays_s=collections.deque())
        out = asdict(stats)
        del out["delays_s"]
        delays = sorted(_copy(self.stats.delays_s))
        out["delay_p50_ms"] = 1e3 * delays[len(delays) // 2] if delays else 0.0
        out["delay_p99_ms"] = 1e3 * delays[min(len(delays) - 1, int(0.99 * len(delays)))] if delays else 0.0
        out["queued"] = self._pending
        out["radio"] = self.name
        out["dongle"] = self.profile.name
        out["budget_per_s"] = self.profile.packets_per_s
        out["crazyflies"] = len(self._members)
        return out


def _copy(values: collections.deque) -> list:
    """A copy of a deque the loop thread may be appending to (iteration raises if it changes meanwhile)."""
    for _ in range(10):
        try:
            return list(values)
        except RuntimeError:
            continue
    return []


__all__ = ["RadioStats", "VirtualRadio"]
