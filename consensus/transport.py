"""How GP-state messages travel between nodes: publish my latest state, read my neighbours' latest.

Transports carry the encoded bytes, so a node validates the same wire form whether its neighbours
run in this process or on another host; a network transport implements the same two methods.
"""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from collections.abc import Iterable

from .message import GPStateMessage


class Transport(ABC):
    """One agent's endpoint."""

    @abstractmethod
    def publish(self, message: GPStateMessage) -> None:
        """Make `message` this agent's latest state for its neighbours."""

    @abstractmethod
    def receive(self, senders: Iterable[int]) -> list[bytes]:
        """The latest payload of each of `senders` that has published one (unvalidated bytes)."""


class InProcessBus:
    """The latest payload of every sender, shared by the transports of one process."""

    def __init__(self) -> None:
        self._latest: dict[int, bytes] = {}
        self._lock = threading.Lock()

    def put(self, sender: int, payload: bytes) -> None:
        with self._lock:
            self._latest[sender] = payload

    def get(self, sender: int) -> bytes | None:
        with self._lock:
            return self._latest.get(sender)


class InProcessTransport(Transport):
    """Agent `agent_id`'s endpoint on an InProcessBus."""

    def __init__(self, bus: InProcessBus, agent_id: int) -> None:
        self.bus = bus
        self.agent_id = agent_id

    def publish(self, message: GPStateMessage) -> None:
        if message.sender != self.agent_id:
            raise ValueError(f"transport of agent {self.agent_id} cannot publish a message from agent {message.sender}")
        self.bus.put(self.agent_id, message.encode())

    def receive(self, senders: Iterable[int]) -> list[bytes]:
        payloads = (self.bus.get(sender) for sender in senders if sender != self.agent_id)
        return [payload for payload in payloads if payload is not None]
