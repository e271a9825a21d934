"""A foxglove.sdk.v1 WebSocket client (the `websockets` package) that watches a live flight from its own thread,
and a short dry-run flight on the virtual lab with the live view on: what the tests of tests/live share."""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import websockets

from cfswarm.deploy.recording.live import LiveViewOptions
from hil_tests.virtual_flight import fly_virtual, short_config

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 1  # binary opcode: u8 op, u32 subscription id, u64 log time, payload
SERVICE_CALL_REQUEST = 2  # client -> server: u8 op, u32 service id, u32 call id, u32 encoding length, encoding, payload
SERVICE_CALL_RESPONSE = 3  # server -> client, the same layout


def free_tcp_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@dataclass
class Received:
    topic: str
    log_time: int
    payload: bytes
    at: float  # time.monotonic() at receipt


@dataclass
class Watcher:
    """One client: subscribes to every channel as it is advertised.

    `read`: False for a slow client that stops reading after subscribing (a tiny receive buffer, so the
    server's queue for it fills); `abort_after`: messages after which it drops its TCP connection without a
    closing handshake. Runs until stop() or until the server goes away."""

    port: int
    read: bool = True
    abort_after: int | None = None
    call: str | None = None  # a service to call once the first message of `call_on` arrives
    call_on: str = "/action"
    services: dict[str, dict] = field(default_factory=dict)
    replies: list[tuple[str, bytes | str]] = field(default_factory=list)  # (service, payload or failure text)
    called_at_log_time: int | None = None
    channels: dict[int, dict] = field(default_factory=dict)
    messages: list[Received] = field(default_factory=list)
    server_info: dict | None = None
    error: BaseException | None = None
    connected: threading.Event = field(default_factory=threading.Event)
    _stop: threading.Event = field(default_factory=threading.Event)

    def start(self) -> "Watcher":
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 10.0) -> None:
        self._stop.set()
        self._thread.join(timeout_s)

    async def _connect(self):
        deadline = time.monotonic() + 120.0  # the server starts after preflight
        while True:
            sock = socket.socket()
            if not self.read:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            try:
                sock.connect(("127.0.0.1", self.port))
                return await websockets.connect(
                    f"ws://127.0.0.1:{self.port}",
                    sock=sock,
                    subprotocols=[SUBPROTOCOL],
                    max_queue=4 if not self.read else 4096,
                    max_size=None,
                )
            except OSError:
                sock.close()
                if time.monotonic() > deadline or self._stop.is_set():
                    raise
                await asyncio.sleep(0.05)

    async def _main(self) -> None:
        try:
            ws = await self._connect()
            self.connected.set()
            subscriptions: dict[int, str] = {}
            while not self._stop.is_set():
                if not self.read and subscriptions:
                    await asyncio.sleep(0.05)  # stop reading: the server's queue for this client fills
                    continue
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.2)
                except asyncio.TimeoutError:
                    continue
                if isinstance(frame, str):
                    message = json.loads(frame)
                    if message["op"] == "serverInfo":
                        self.server_info = message
                    elif message["op"] == "advertiseServices":
                        self.services.update({service["name"]: service for service in message["services"]})
                    elif message["op"] == "serviceCallFailure":
                        self.replies.append((self.call or "", message["message"]))
                    elif message["op"] == "advertise":
                        new = [c for c in message["channels"] if c["id"] not in self.channels]
                        self.channels.update({c["id"]: c for c in new})
                        requests = [{"id": c["id"], "channelId": c["id"]} for c in new]
                        subscriptions.update({c["id"]: c["topic"] for c in new})
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": requests}))
                elif frame[0] == SERVICE_CALL_RESPONSE:
                    _service, _call, length = struct.unpack_from("<III", frame, 1)
                    self.replies.append((self.call or "", frame[13 + length :]))
                elif frame[0] == MESSAGE_DATA:
                    subscription, log_time = struct.unpack_from("<IQ", frame, 1)
                    self.messages.append(Received(subscriptions[subscription], log_time, frame[13:], time.monotonic()))
                    if (
                        self.call is not None
                        and self.called_at_log_time is None
                        and subscriptions[subscription] == self.call_on
                    ):
                        self.called_at_log_time = log_time
                        await ws.send(service_call(self.services[self.call]["id"], 1, b"{}"))
                    if self.abort_after is not None and len(self.messages) >= self.abort_after:
                        ws.transport.abort()  # gone without a goodbye, as a crashed app or a cut cable
                        return
            if not self.read:  # what reached this client in the end, after its queue overflowed
                with contextlib.suppress(asyncio.TimeoutError, websockets.ConnectionClosed):
                    while True:
                        frame = await asyncio.wait_for(ws.recv(), 0.5)
                        if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                            subscription, log_time = struct.unpack_from("<IQ", frame, 1)
                            self.messages.append(
                                Received(subscriptions[subscription], log_time, frame[13:], time.monotonic())
                            )
            await ws.close()
        except websockets.ConnectionClosed:
            pass
        except BaseException as error:  # noqa: BLE001 - reported by the test
            self.error = error


def service_call(service_id: int, call_id: int, payload: bytes, encoding: bytes = b"json") -> bytes:
    return struct.pack("<BIII", SERVICE_CALL_REQUEST, service_id, call_id, len(encoding)) + encoding + payload


@dataclass
class LiveFlight:
    log_path: Path
    summary: object
    tick_gaps_s: list[float]
    ended_at: float  # time.monotonic() when fly() returned
    watchers: dict[str, Watcher]


def fly_with_live_view(
    path: Path,
    toc_cache: Path,
    watchers: dict[str, Watcher],
    live: LiveViewOptions,
    duration_s: float = 3.0,
    **fly_options,
) -> LiveFlight:
    """A short dry-run mission with the live view `live`, the `watchers` started before it."""
    for watcher in watchers.values():
        watcher.start()
    tick_times: list[int] = []
    summary, _ = fly_virtual(
        short_config(duration_s),
        toc_cache,
        path,
        on_tick=lambda _lab, output: tick_times.append(output.t_ns),
        live=live,
        **fly_options,
    )
    ended = time.monotonic()
    for watcher in watchers.values():
        watcher.stop()
    gaps = [(b - a) / 1e9 for a, b in zip(tick_times, tick_times[1:])]
    return LiveFlight(path, summary, gaps, ended, watchers)
