"""The links of one Crazyradio in a worker process of their own (`[radio] workers = "per-radio"`,
docs/radio-model.md §9).

A `RadioWorker` is a SwarmLinks in the station process: its `WorkerLink`s are VehicleLinks whose sends go
down a pipe to a child process, where the real CflibSwarm of that dongle's Crazyflies connects, decodes the
telemetry, streams setpoints and poses and repeats the manoeuvres, on its own interpreter lock. The child
sends back each link's Telemetry when it changes and its manoeuvre reports; a link's `telemetry()` is the
latest one received, so the tick reads (and records) plain values and replay stays exact. A tick's setpoints and
a frame's poses go down as one message per worker (`held_casts`), not one per vehicle. Packed-position broadcasts
on the worker's dongle go through it too (`WorkerBroadcaster`): the worker holds the Crazyradio.

The worker dies with the station: it exits on the pipe's end of file (the station process gone, a SIGKILL
included) and Linux kills it when its parent dies; it ignores SIGINT, SIGTERM and SIGHUP, which reach the
whole process group, so that the station can still land everyone through it. The pipe carries pickles, both
ways between the station and its own child only: nothing from outside the station is unpickled.
"""

from __future__ import annotations

import contextlib
import gc
import itertools
import logging
import multiprocessing as mp
import os
import threading
from collections.abc import Iterable, Iterator
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any, Sequence

from cfswarm.deploy.radio.base import LinkError, ManoeuvreReport, Quaternion, Telemetry, Vector3, require_finite

logger = logging.getLogger(__name__)

PUBLISH_PERIOD_S = 0.005  # how often the worker looks for new telemetry: well inside the 10 ms pose log period
REPLY_MARGIN_S = 10.0  # a call's own timeout plus this, before the station gives up on the worker
EXIT_WAIT_S = 5.0  # close_all: how long the worker has to close its links before it is killed
BROADCASTS = "broadcasts"  # the index of a worker's broadcasters in its casts and calls, where a link's number goes
BROADCAST_OPEN_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class WorkerSpec:
    """What the child builds: one dongle's Crazyflies, each with its own link configuration."""

    dongle: str
    uris: tuple[str, ...]
    names: tuple[str, ...]
    configs: tuple[Any, ...]  # CflibLinkConfig per link (imported in the child only with cflib)


# ----- the child process ---------------------------------------------------------------------------------


def _worker_main(spec: WorkerSpec, conn: Connection, parent_pid: int) -> None:
    from cfswarm.worker_process import die_with_parent, ignore_stop_signals

    die_with_parent(parent_pid)
    ignore_stop_signals()
    _Worker(spec, conn).run()


class _Broadcasts:
    """The packed-position broadcasters of the worker's dongle, by radio name: cflib's RadioManager hands them the
    radio instance this process's links already share (docs/radio-model.md §6)."""

    def __init__(self) -> None:
        self.by_radio: dict[str, Any] = {}

    def open(self, radio: str) -> None:
        from cfswarm.deploy.radio.broadcast import CrazyradioBroadcaster

        if radio not in self.by_radio:
            self.by_radio[radio] = CrazyradioBroadcaster(radio)  # LinkError naming the dongle and the fix

    def send(self, radio: str, packets: list[bytes]) -> None:
        self._opened(radio).send(packets)

    def send_command(self, radio: str, packets: list[bytes], repeat: Any) -> None:
        """An all-vehicle command, repeated by the broadcaster's own thread (docs/radio-model.md §11)."""
        self._opened(radio).send_command(packets, repeat)

    def _opened(self, radio: str) -> Any:
        if radio not in self.by_radio:
            raise LinkError(f"radio {radio!r}: no broadcaster open in this worker")
        return self.by_radio[radio]

    def close(self, radio: str) -> None:
        broadcaster = self.by_radio.pop(radio, None)
        if broadcaster is not None:
            broadcaster.close()

    def close_all(self) -> None:
        for radio in list(self.by_radio):
            self.close(radio)


class _Worker:
    def __init__(self, spec: WorkerSpec, conn: Connection):
        from cfswarm.deploy.radio.cflib_link import CflibSwarm

        self.conn = conn
        self.send_lock = threading.Lock()
        self.swarm = CflibSwarm(spec.uris, spec.names, spec.configs[0] if spec.configs else None)
        for link, config in zip(self.swarm.links, spec.configs):
            link.config = config
        self.broadcasts = _Broadcasts()
        self.calls = ThreadPoolExecutor(max_workers=1, thread_name_prefix="radio-worker-call")
        self.stopping = threading.Event()

    def send(self, message: tuple) -> None:
        with self.send_lock:
            self.conn.send(message)

    def run(self) -> None:
        publisher = threading.Thread(target=self.publish, name="radio-worker-telemetry", daemon=True)
        publisher.start()
        try:
            while True:
                message = self.conn.recv()
                if message[0] == "exit":
                    break
                if message[0] == "casts":  # one tick's setpoints or one frame's poses, in the order sent
                    for cast in message[1]:
                        self.cast(*cast)
                elif message[0] == "cast":
                    self.cast(*message[1:])
                else:  # ("call", id, index or None, method, args): blocking, one at a time, answered
                    self.calls.submit(self.call, *message[1:])
        except (EOFError, OSError):
            pass  # the station is gone: close the links and go
        finally:
            self.stopping.set()
            self.calls.shutdown(wait=True, cancel_futures=True)
            self.broadcasts.close_all()
            self.swarm.close_all()
            os._exit(0)

    def target(self, index: int | str | None) -> Any:
        """A link (its number), the whole swarm (None) or the dongle's broadcasters (BROADCASTS)."""
        if index == BROADCASTS:
            return self.broadcasts
        return self.swarm if index is None else self.swarm.links[index]

    def cast(self, index: int | str, method: str, args: tuple) -> None:
        try:
            getattr(self.target(index), method)(*args)
        except Exception as error:  # noqa: BLE001 - the tick does not wait on a send; one failed send ends no worker
            self.send(("cast_error", index, method, str(error) if isinstance(error, LinkError) else repr(error)))

    def call(self, call_id: int, index: int | str | None, method: str, args: tuple) -> None:
        target = self.target(index)
        try:
            result = getattr(target, method)(*args)
            # What the set-up calls made (cflib, the links, their TOCs and parameters) out of the collector's reach:
            # a full collection over it stops this dongle's links for 60-100 ms (docs/radio-model.md §12).
            gc.freeze()
            self.send(("reply", call_id, result, self.snapshot()))
        except LinkError as error:
            self.send(("error", call_id, str(error)))
        except Exception as error:  # noqa: BLE001 - every failure goes back to the caller, named, not a dead worker
            self.send(
                (
                    "error",
                    call_id,
                    f"{self.swarm.links[index].name if isinstance(index, int) else index or 'swarm'}: "
                    f"{method}: {type(error).__name__}: {error}",
                )
            )

    def snapshot(self) -> list[Telemetry]:
        return [link.telemetry() for link in self.swarm.links]

    def publish(self) -> None:
        """Each link's telemetry when it changed, and its manoeuvre reports, in one message per look."""
        last: list[Telemetry | None] = [None] * len(self.swarm.links)
        while not self.stopping.wait(PUBLISH_PERIOD_S):
            changed, reports = [], []
            for index, link in enumerate(self.swarm.links):
                telemetry = link.telemetry()
                if telemetry != last[index]:
                    last[index] = telemetry
                    changed.append((index, telemetry))
                reports += [(index, report) for report in link.manoeuvre_reports()]
            if changed or reports:
                try:
                    self.send(("telemetry", changed, reports))
                except (OSError, ValueError):
                    return


# ----- the station process -------------------------------------------------------------------------------


class WorkerLink:
    """A VehicleLink whose link lives in a radio worker: sends go down the pipe, telemetry is the latest received."""

    def __init__(self, worker: "RadioWorker", index: int, name: str, uri: str):
        self.worker, self.index, self.name, self.uri = worker, index, name, uri
        self._telemetry = Telemetry(t_ns=0, connected=False)
        self._reports: list[ManoeuvreReport] = []
        self._lock = threading.Lock()

    def _cast(self, method: str, *args) -> None:
        if not self._telemetry.connected:  # as the in-process link raises for a send on a link that is down
            raise LinkError(f"{self.name} ({self.uri}) is not connected; call connect() first.")
        self.worker.cast(self.index, method, args)

    def _call(self, method: str, *args, timeout_s: float) -> Any:
        return self.worker.call(self.index, method, args, timeout_s)

    def connect(self, timeout_s: float) -> None:
        self._call("connect", timeout_s, timeout_s=timeout_s)

    def close(self) -> None:
        self._call("close", timeout_s=EXIT_WAIT_S)

    def send_pose(self, position: Vector3, quaternion: Quaternion | None) -> None:
        require_finite(self.name, "extpos" if quaternion is None else "extpose", (*position, *(quaternion or ())))
        self._cast("send_pose", position, quaternion)

    def send_velocity(self, velocity: Vector3, yaw_rate_deg_s: float = 0.0) -> None:
        require_finite(self.name, "velocity setpoint", (*velocity, yaw_rate_deg_s))
        self._cast("send_velocity", velocity, yaw_rate_deg_s)

    def send_position(self, position: Vector3, yaw_deg: float = 0.0) -> None:
        require_finite(self.name, "position setpoint", (*position, yaw_deg))
        self._cast("send_position", position, yaw_deg)

    def takeoff(self, height_m: float, duration_s: float, broadcast: bool = False) -> None:
        require_finite(self.name, "take-off (height, duration)", (height_m, duration_s))
        self._cast("takeoff", height_m, duration_s, broadcast)

    def land(self, duration_s: float, height_m: float = 0.0, broadcast: bool = False) -> None:
        require_finite(self.name, "landing (height, duration)", (height_m, duration_s))
        self._cast("land", duration_s, height_m, broadcast)

    def stop(self, broadcast: bool = False) -> None:
        self._cast("stop", broadcast)

    def emergency_stop(self) -> None:
        self._cast("emergency_stop")

    def keep_alive(self) -> None:
        self.worker.cast(self.index, "keep_alive", ())  # only a time stamp there: harmless on a link that is down

    def go_to(self, position: Vector3, duration_s: float, yaw_rad: float = 0.0, relative: bool = False) -> None:
        require_finite(self.name, "go-to (position, yaw, duration)", (*position, yaw_rad, duration_s))
        self._cast("go_to", position, duration_s, yaw_rad, relative)

    def start_trajectory(self, trajectory_id: int = 1, time_scale: float = 1.0, relative: bool = False) -> None:
        self._cast("start_trajectory", trajectory_id, time_scale, relative)

    def upload_trajectory(
        self, pieces: Sequence, trajectory_id: int = 1, offset: int = 0, timeout_s: float = 5.0
    ) -> None:
        self._call("upload_trajectory", list(pieces), trajectory_id, offset, timeout_s, timeout_s=timeout_s)

    def param_value(self, name: str) -> str:
        return self._call("param_value", name, timeout_s=0.0)

    def identity(self, timeout_s: float = 2.0):
        return self._call("identity", timeout_s, timeout_s=timeout_s * 64)  # one round trip per stored parameter

    def telemetry(self) -> Telemetry:
        return self._telemetry

    def manoeuvre_reports(self) -> list[ManoeuvreReport]:
        with self._lock:
            reports, self._reports = self._reports, []
        return reports

    def received(self, telemetry: Telemetry) -> None:
        self._telemetry = telemetry

    def reported(self, report: ManoeuvreReport) -> None:
        with self._lock:
            self._reports.append(report)


class RadioWorker:
    """SwarmLinks: one dongle's Crazyflies, connected and flown by a worker process (see the module docstring)."""

    def __init__(self, spec: WorkerSpec):
        self.spec = spec
        self.links: list[WorkerLink] = [
            WorkerLink(self, k, name, uri) for k, (name, uri) in enumerate(zip(spec.names, spec.uris))
        ]
        context = mp.get_context("spawn")
        self._conn, child_end = context.Pipe(duplex=True)
        self.process = context.Process(
            target=_worker_main, args=(spec, child_end, os.getpid()), daemon=True, name=f"radio-worker-{spec.dongle}"
        )
        # A stop signal in the second before the child ignores them ends it; the set-up then fails naming it,
        # which is what the Ctrl-C asked for (no vehicle has taken off before the links connect).
        self.process.start()
        child_end.close()
        self._send_lock = threading.Lock()
        # Only one thread may reap the child: two waitpid()s race, and the loser's Process reads "alive" for an
        # instant after the winner reaped it (the receiver's join in _died against close_all's).
        self._reap_lock = threading.Lock()
        self._held = threading.local()  # a thread's casts while it holds them (held_casts)
        self._pending: dict[int, Future] = {}
        self._ids = itertools.count()
        self._dead: str | None = None
        self._receiver = threading.Thread(
            target=self._receive, name=f"radio-worker-{spec.dongle}-receiver", daemon=True
        )
        self._receiver.start()

    # --- SwarmLinks ---

    def connect_all(self, timeout_s: float) -> None:
        self.call(None, "connect_all", (timeout_s,), timeout_s)

    def reset_estimators(self, timeout_s: float) -> None:
        self.call(None, "reset_estimators", (timeout_s,), timeout_s)

    def arm_all(self, timeout_s: float) -> None:
        self.call(None, "arm_all", (timeout_s,), timeout_s)

    def reboot(self, names: Sequence[str], timeout_s: float) -> None:
        self.call(None, "reboot", (list(names), timeout_s), timeout_s * 3)

    def close_all(self) -> None:
        """Asks the worker to close its links and exit, kills it after EXIT_WAIT_S; returns once it is reaped."""
        if self._dead is None:
            try:
                self._send(("exit",))
            except LinkError:
                pass
        with self._reap_lock:
            self.process.join(EXIT_WAIT_S)
            if self.process.exitcode is None:
                self.process.kill()
                self.process.join(EXIT_WAIT_S)
        self._receiver.join(EXIT_WAIT_S)  # it ends on the pipe's end of file, which the exit just gave it
        self._conn.close()

    @property
    def ended(self) -> str | None:
        """Why the worker is gone (its links are down), or None while it runs."""
        return self._dead

    # --- the pipe ---

    def _send(self, message: tuple) -> None:
        if self._dead is not None:
            raise LinkError(self._dead)
        try:
            with self._send_lock:
                self._conn.send(message)
        except (OSError, ValueError) as error:
            raise LinkError(
                f"radio worker {self.spec.dongle} is gone ({error}); the flight lands what it can"
            ) from None

    def cast(self, index: int | str, method: str, args: tuple) -> None:
        held = getattr(self._held, "casts", None)
        if held is not None:
            held.append((index, method, args))
        else:
            self._send(("cast", index, method, args))

    def hold(self) -> None:
        """From now on this thread's casts wait for `release`, which sends them as one message."""
        self._held.casts = []

    def release(self) -> None:
        """Sends the casts held since `hold`, in order, in one message (LinkError when the worker is gone)."""
        held, self._held.casts = getattr(self._held, "casts", None), None
        if held:
            self._send(("casts", held))

    def call(self, index: int | str | None, method: str, args: tuple, timeout_s: float) -> Any:
        call_id = next(self._ids)
        future: Future = Future()
        self._pending[call_id] = future
        try:
            self._send(("call", call_id, index, method, args))
            return future.result(timeout=timeout_s + REPLY_MARGIN_S)
        except FutureTimeout:
            raise LinkError(
                f"radio worker {self.spec.dongle}: {method} got no answer within {timeout_s + REPLY_MARGIN_S:.0f} s"
            ) from None
        finally:
            self._pending.pop(call_id, None)

    def _receive(self) -> None:
        try:
            while True:
                message = self._conn.recv()
                kind = message[0]
                if kind == "telemetry":
                    for index, telemetry in message[1]:
                        self.links[index].received(telemetry)
                    for index, report in message[2]:
                        self.links[index].reported(report)
                elif kind == "reply":
                    for link, telemetry in zip(self.links, message[3]):
                        link.received(telemetry)
                    self._resolve(message[1], result=message[2])
                elif kind == "error":
                    self._resolve(message[1], error=LinkError(message[2]))
                elif kind == "cast_error":
                    index = message[1]
                    who = self.links[index].name if isinstance(index, int) else f"{self.spec.dongle} {index}"
                    logger.warning("%s: %s refused: %s", who, message[2], message[3])
        except (EOFError, OSError):
            self._died()

    def _resolve(self, call_id: int, result: Any = None, error: Exception | None = None) -> None:
        future = self._pending.get(call_id)
        if future is None:
            return
        if error is not None:
            future.set_exception(error)
        else:
            future.set_result(result)

    def _died(self) -> None:
        """Every link of the dongle is down from now: the tick sees it as lost links and lands the rest."""
        with self._reap_lock:
            self.process.join(0.5)
        self._dead = (
            f"radio worker {self.spec.dongle} ended (exit code {self.process.exitcode}); its "
            f"Crazyflies {', '.join(self.spec.names)} are out of reach"
        )
        for link in self.links:
            link.received(Telemetry(t_ns=link.telemetry().t_ns, connected=False))
        for future in list(self._pending.values()):
            if not future.done():
                future.set_exception(LinkError(self._dead))


def dongle_of(radio: str) -> str:
    """The dongle of a radio name (`radio://K/CHANNEL/RATE` -> `radio://K`): one process may open a Crazyradio,
    so its channels share a worker (docs/radio-model.md §9). The udp vehicles that name no radio share one worker
    (`udp://`); any other radio name is its own."""
    if radio.startswith("radio://"):
        return "radio://" + radio[len("radio://") :].split("/", 1)[0]
    if radio.startswith("udp://"):
        return "udp://"
    return radio


class WorkerBroadcaster:
    """A Broadcaster (deploy/radio/broadcast.py) for a radio whose dongle a worker holds: each frame's packets go
    down the pipe as one message and the worker sends them through cflib's own radio instance, as the station
    would in-process (docs/radio-model.md §6, §9). Opening asks the worker and waits: LinkError naming the
    dongle and the fix when it cannot open it."""

    def __init__(self, worker: RadioWorker, radio: str):
        self.name, self.worker = radio, worker
        worker.call(BROADCASTS, "open", (radio,), BROADCAST_OPEN_TIMEOUT_S)

    def send(self, packets: Sequence[bytes]) -> None:
        self.worker.cast(BROADCASTS, "send", (self.name, list(packets)))

    def send_command(self, packets: Sequence[bytes], repeat: Any) -> None:
        self.worker.cast(BROADCASTS, "send_command", (self.name, list(packets), repeat))

    def close(self) -> None:
        try:
            self.worker.cast(BROADCASTS, "close", (self.name,))
        except LinkError:
            pass  # the worker is gone, and the dongle with it


@contextlib.contextmanager
def held_casts(links: Iterable[object]) -> Iterator[list[str]]:
    """Within the block, the sends of this thread to `links` that live in radio workers are held, and at its end
    each worker's go down as one message; yields a list that then holds one problem line per worker found gone.
    Links of other kinds send at once, as always."""
    workers = list({id(link.worker): link.worker for link in links if isinstance(link, WorkerLink)}.values())
    problems: list[str] = []
    for worker in workers:
        worker.hold()
    try:
        yield problems
    finally:
        for worker in workers:
            try:
                worker.release()
            except LinkError as error:
                problems.append(f"{', '.join(worker.spec.names)}: not sent: {error}")


__all__ = ["RadioWorker", "WorkerBroadcaster", "WorkerLink", "WorkerSpec", "dongle_of", "held_casts"]
