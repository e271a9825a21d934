"""Participants of a flight over real Zenoh sessions on loopback, closed after each test."""

from __future__ import annotations

import secrets
import socket
from collections.abc import Iterator

import pytest
import zenoh

from cfswarm.consensus.zenoh_transport import FlightBus, ZenohSettings, zenoh_config


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


class Flight:
    """Participants of one test flight: the first listens on a loopback port, the others connect to it
    (gossip introduces them to each other); outsiders are plain Zenoh sessions on the same port."""

    def __init__(self) -> None:
        self.key = secrets.token_bytes(32)
        self.prefix = f"cfswarm/test-{secrets.token_hex(4)}"
        self.hub = f"tcp/127.0.0.1:{free_tcp_port()}"
        self.opened: list[FlightBus] = []
        self.outsiders: list[zenoh.Session] = []

    def settings(self, first: bool, key: bytes | None = None) -> ZenohSettings:
        return ZenohSettings(
            prefix=self.prefix,
            key=key or self.key,
            listen=(self.hub,) if first else (f"tcp/127.0.0.1:{free_tcp_port()}",),
            connect=() if first else (self.hub,),
        )

    def participant(self, hosted: int | tuple[int, ...], participants) -> FlightBus:
        """A session hosting one participant, or a team (a tuple of them)."""
        bus = FlightBus(
            self.settings(not self.opened), hosted if isinstance(hosted, tuple) else (hosted,), participants
        )
        self.opened.append(bus)
        return bus

    def isolated(self, me: int, participants) -> FlightBus:
        """A participant of this flight on a network of its own: it listens, nobody connects (a partition)."""
        settings = ZenohSettings(prefix=self.prefix, key=self.key, listen=(f"tcp/127.0.0.1:{free_tcp_port()}",))
        bus = FlightBus(settings, (me,), participants)
        self.opened.append(bus)
        return bus

    def outsider(self) -> zenoh.Session:
        session = zenoh.open(
            zenoh_config(ZenohSettings(prefix=self.prefix, key=secrets.token_bytes(32), connect=(self.hub,)))
        )
        self.outsiders.append(session)
        return session

    def close(self) -> None:
        for session in self.outsiders:
            session.close()
        for bus in self.opened:
            bus.close()


@pytest.fixture
def flight() -> Iterator[Flight]:
    opened = Flight()
    yield opened
    opened.close()
