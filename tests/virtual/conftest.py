"""Fixtures for the virtual Crazyflie tests: swarms on free ports, real cflib links, raw UDP links."""

from __future__ import annotations

import contextlib
import socket
import struct
import threading
import time

import cflib.crtp
import pytest
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

from cfswarm.deploy.virtual import VirtualSwarm


class RawLink:
    """A bare UDP peer of one virtual Crazyflie, for what cflib would never send."""

    def __init__(self, uri: str):
        host, port = uri.removeprefix("udp://").split(":")
        self.address = (host, int(port))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.5)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.address)

    def send(self, port: int, channel: int, payload: bytes = b"") -> None:
        self.send_raw(bytes((port << 4 | 0x0C | channel,)) + payload)

    def receive(self, timeout: float = 0.5) -> tuple[int, int, bytes] | None:
        self.sock.settimeout(timeout)
        try:
            data, source = self.sock.recvfrom(2048)
        except socket.timeout:
            return None
        assert source == self.address, "replies must come from the address the client sent to"
        return data[0] >> 4, data[0] & 3, data[1:]

    def drain(self, quiet_s: float = 0.3) -> int:
        """Discard whatever arrives until the link is quiet for quiet_s; returns how many."""
        count = 0
        while self.receive(quiet_s) is not None:
            count += 1
        return count

    def request(self, port: int, channel: int, payload: bytes, timeout: float = 1.0) -> bytes | None:
        """Send and wait for the next reply on the same port/channel, skipping others (log data, ...)."""
        self.send(port, channel, payload)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            reply = self.receive(deadline - time.monotonic())
            if reply is not None and reply[:2] == (port, channel):
                return reply[2]
        return None

    def ping(self, value: float = 1.0) -> float | None:
        """Echo round trip in seconds, or None if no echo came back."""
        t0 = time.perf_counter()
        reply = self.request(15, 0, struct.pack("<Bd", 0, value))
        return None if reply is None else time.perf_counter() - t0

    def close(self) -> None:
        self.sock.close()


@pytest.fixture(scope="session", autouse=True)
def cflib_drivers():
    cflib.crtp.init_drivers()


@pytest.fixture
def swarm():
    with VirtualSwarm(count=2, base_port=0) as running:
        yield running


@pytest.fixture
def raw_link():
    """Factory: raw_link(uri) -> RawLink, closed after the test."""
    links = []

    def make(uri: str) -> RawLink:
        links.append(RawLink(uri))
        return links[-1]

    yield make
    for link in links:
        link.close()


@pytest.fixture
def raw(swarm, raw_link):
    return raw_link(swarm.uris[0])


@pytest.fixture
def connect(tmp_path):
    """connect(uri) -> context manager of a fully connected, unmodified cflib SyncCrazyflie."""
    return lambda uri, cache_dir=tmp_path: connected(uri, cache_dir)


@contextlib.contextmanager
def connected(uri: str, cache_dir) -> SyncCrazyflie:
    """An unmodified cflib SyncCrazyflie, fully connected (all param values read)."""
    scf = SyncCrazyflie(uri, cf=Crazyflie(rw_cache=str(cache_dir)))
    scf.open_link()
    try:
        scf.wait_for_params()
        yield scf
    finally:
        scf.close_link()


class MocapFeed:
    """Streams the virtual Crazyflie's true pose back to it as extpose through cflib, like a mocap."""

    def __init__(self, scf: SyncCrazyflie, vcf, rate_hz: float = 100.0):
        self._scf, self._vcf, self._period = scf, vcf, 1.0 / rate_hz
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self._scf.cf.extpos.send_extpose(*self._vcf.true_position, *self._vcf.true_quaternion)
            self._stop.wait(self._period)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(1.0)


@pytest.fixture
def mocap():
    """mocap(scf, vcf) -> a running MocapFeed, stopped after the test."""
    feeds = []

    def start(scf, vcf, rate_hz: float = 100.0) -> MocapFeed:
        feeds.append(MocapFeed(scf, vcf, rate_hz))
        return feeds[-1]

    yield start
    for feed in feeds:
        feed.stop()
