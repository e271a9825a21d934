"""The cflib backend of VehicleLink: real Crazyflies over radio://, virtual ones over udp://.

`CflibSwarm` connects many Crazyflies in parallel without a thread of its own per vehicle: it calls
`Crazyflie.open_link()` on every one (which only sends the first request) and then waits on the
callbacks cflib fires from each link's own receive thread, against one deadline. (cflib's `Swarm`
opens each link from a thread of its own through the blocking `SyncCrazyflie`, which waits for ever
when a Crazyflie never answers.) TOCs are cached by CRC in a directory shared by all links, as
cflib's `CachedCfFactory` does, so a second connection skips the TOC download.

Every multi-vehicle step (connect, estimator reset, arming) is split into "begin" on every link and
"wait" against a shared deadline (see cflib_pending), so a swarm takes as long as its slowest member.
"""

from __future__ import annotations

import logging
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Sequence

import cflib.crtp
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.param import PersistentParamState

from cfswarm.deploy.radio.base import LinkError, ManoeuvreReport, Quaternion, Telemetry, Vector3, require_finite
from cfswarm.deploy.radio.cflib_connection import Stage, check_uri, explain_failure, explain_timeout
from cfswarm.deploy.radio.cflib_estimator import ConvergenceCriterion, VarianceWatch
from cfswarm.deploy.radio.cflib_identity import VehicleIdentity, read_identity
from cfswarm.deploy.radio.cflib_keeper import LinkKeeper
from cfswarm.deploy.radio.cflib_logging import LogStream, SampleCallback
from cfswarm.deploy.radio.cflib_manoeuvre import (
    STOP_PERIOD_S,
    STOP_REPEATS,
    ManoeuvreRepeater,
    Repeated,
    land_confirmed,
    takeoff_confirmed,
)
from cfswarm.deploy.radio.cflib_pending import Pending, wait_all
from cfswarm.deploy.radio.cflib_power import Target, power_cycle
from cfswarm.deploy.radio.cflib_telemetry import ARMED_BIT, TelemetryLog, supervisor_bit
from cfswarm.deploy.radio.cflib_trajectory import TrajectoryPiece, begin_upload

KALMAN_ESTIMATOR = 2  # stabilizer.estimator: 0 auto, 1 complementary, 2 Kalman, 3 UKF
RESET_HOLD_S = 0.1  # kalman.resetEstimation stays 1 this long, as cflib's reset_estimator does


def default_toc_cache_dir() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "cfswarm" / "cflib-toc"


@dataclass(frozen=True)
class CflibLinkConfig:
    toc_cache_dir: Path | None = field(default_factory=default_toc_cache_dir)  # None: download TOCs every time
    pose_log_period_ms: int = 10  # stateEstimate.{x,y,z,vx,vy,vz}: 100 Hz
    status_log_period_ms: int = 100  # battery and supervisor state: 10 Hz
    estimator: int | None = KALMAN_ESTIMATOR  # set on connect; None leaves the Crazyflie's choice
    # the lab's firmware parameters of this vehicle ("group.name", value), set on connect after the estimator
    params: tuple[tuple[str, float], ...] = ()
    # Arm the firmware's e-stop watchdog and feed it from the swarm's LinkKeeper (docs/lab-path.md §2-3).
    estop_watchdog: bool = False
    convergence: ConvergenceCriterion = ConvergenceCriterion()


class _LinkErrorEcho(logging.Filter):
    """cflib logs every link error as a warning carrying the driver's traceback, then reports the same error
    through connection_failed / connection_lost, which this backend turns into one line naming the vehicle
    and the fix; the warning would print three tracebacks before that line. The same holds for the error it
    logs when no Crazyradio is plugged in ("Couldn't load link driver")."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith(("Got link error callback", "Couldn't load link driver"))


def init_cflib_drivers() -> None:
    # init_drivers() appends to cflib's driver list on every call, so call it once per process.
    if not cflib.crtp.CLASSES:
        cflib.crtp.init_drivers()
        logging.getLogger("cflib.crazyflie").addFilter(_LinkErrorEcho())


class CflibLink:
    """One Crazyflie through cflib. Sends are fire-and-forget; methods that wait say so and take a timeout."""

    def __init__(self, name: str, uri: str, config: CflibLinkConfig | None = None):
        check_uri(name, uri)
        init_cflib_drivers()
        self.name = name
        self.uri = uri
        self.config = config or CflibLinkConfig()
        self._cf: Crazyflie | None = None
        self._stage = Stage.REQUESTED
        self._connection: Pending | None = None
        self._telemetry: TelemetryLog | None = None
        self._lost_reason: str | None = None
        self._low_level_streaming = False  # a setpoint was streamed since the last high-level command
        self._station_heartbeat: float | None = None  # time.monotonic() of the last keep_alive()
        self.non_finite_refused = 0  # poses and commands refused for a NaN or an infinity
        # takeoff, land and stop, repeated until they got through (docs/lab-path.md §8)
        self._manoeuvres = ManoeuvreRepeater(name, self.telemetry)

    # ----- connection -------------------------------------------------------------------------

    @property
    def crazyflie(self) -> Crazyflie:
        """The underlying cflib Crazyflie, for what this class does not wrap."""
        if self._cf is None or self._stage < Stage.CONNECTED:
            raise LinkError(f"{self.name} ({self.uri}) is not connected; call connect() first.")
        return self._cf

    @property
    def stage(self) -> Stage:
        return self._stage

    @property
    def is_open(self) -> bool:
        """open_link() was called and close() was not (whether or not the connection finished)."""
        return self._cf is not None

    @property
    def is_connected(self) -> bool:
        return self._stage >= Stage.READY and self._lost_reason is None

    @property
    def lost_reason(self) -> str | None:
        """Why an established link went down (cflib's connection_lost), or None."""
        return self._lost_reason

    def begin_connect(self, timeout_s: float) -> Pending:
        """Starts cflib's connection sequence; the Pending finishes at `fully_connected`."""
        if self._cf is not None:
            raise LinkError(f"{self.name}: connect() called twice; close() the link first.")
        cache = str(self.config.toc_cache_dir) if self.config.toc_cache_dir is not None else None
        self._cf = Crazyflie(rw_cache=cache)
        self._stage = Stage.REQUESTED
        self._lost_reason = None
        self._connection = Pending(
            f"{self.name} ({self.uri})", "connection", lambda: explain_timeout(self.uri, self._stage, timeout_s)
        )
        self._cf.link_established.add_callback(lambda _uri: self._reach(Stage.LINK_ESTABLISHED))
        self._cf.connected.add_callback(lambda _uri: self._reach(Stage.CONNECTED))
        self._cf.fully_connected.add_callback(self._fully_connected)
        self._cf.connection_failed.add_callback(self._failed)
        self._cf.connection_lost.add_callback(self._lost)
        self._cf.open_link(self.uri)
        return self._connection

    def begin_setup(self) -> list[Pending]:
        """After `fully_connected`: starts the telemetry log blocks and sets the estimator."""
        cf = self._cf_connected()
        self._telemetry = TelemetryLog(
            self.name, self.config.pose_log_period_ms, self.config.status_log_period_ms, on_revive=self._apply_settings
        )
        pendings = self._telemetry.start(cf)
        return pendings + self._apply_settings()

    def _apply_settings(self) -> list[Pending]:
        """The parameters the backend sets on connect, and again after the Crazyflie lost them (a reboot)."""
        settings = () if self.config.estimator is None else (("stabilizer.estimator", self.config.estimator),)
        return [self.begin_param_write(name, value) for name, value in settings + self.config.params]

    def finish_setup(self) -> None:
        self._stage = Stage.READY

    def connect(self, timeout_s: float = 10.0) -> None:
        """Blocks until connected, every parameter read, telemetry flowing; raises LinkError naming the fix."""
        _connect([self], timeout_s)

    def close(self) -> None:
        """Closes the link (cflib sends a zero setpoint first: motors off). Takes up to about 1 s."""
        self._manoeuvres.cancel()
        cf, self._cf = self._cf, None
        if cf is not None:
            # cflib closes the socket before it stops its ping thread; a ping sent in between fails, and its
            # error handler then tries to join the ping thread from itself. Stop the pings first.
            cf.link_statistics.stop()
            cf.close_link()
        self._stage = Stage.REQUESTED
        self._telemetry = None

    def _reach(self, stage: Stage) -> None:
        self._stage = max(self._stage, stage)

    def _fully_connected(self, _uri: str) -> None:
        self._reach(Stage.FULLY_CONNECTED)
        if self._connection is not None:
            self._connection.finish()

    def _failed(self, _uri: str, message: str) -> None:
        if self._connection is not None:
            self._connection.fail(explain_failure(self.uri, message))

    def _lost(self, _uri: str, message: str) -> None:
        self.mark_lost(explain_failure(self.uri, message))

    def mark_lost(self, reason: str) -> None:
        """The link is down for `reason`; the swarm's LinkKeeper connects it again."""
        self._lost_reason = reason
        if self._connection is not None:
            self._connection.fail(reason)

    def _cf_connected(self) -> Crazyflie:
        if self._cf is None or self._stage < Stage.FULLY_CONNECTED:
            raise LinkError(f"{self.name} ({self.uri}) is not connected; call connect() first.")
        return self._cf

    # ----- parameters -------------------------------------------------------------------------

    def param_value(self, name: str) -> str:
        """The value read at connection (or since updated by a write or the Crazyflie), as cflib's string."""
        group, _, short = name.partition(".")
        try:
            return self._cf_connected().param.values[group][short]
        except KeyError:
            raise LinkError(f"{self.name}: parameter {name!r} is not in the Crazyflie's parameter TOC.") from None

    def identity(self, timeout_s: float = 2.0) -> VehicleIdentity:
        """Protocol, firmware revision, decks and stored parameters (docs/lab-config.md §5); LinkError if unread."""
        return read_identity(self, timeout_s)

    def param_names(self) -> list[str]:
        toc = self._cf_connected().param.toc.toc
        return sorted(f"{group}.{name}" for group in toc for name in toc[group])

    def log_variable_names(self) -> list[str]:
        toc = self._cf_connected().log.toc.toc
        return sorted(f"{group}.{name}" for group in toc for name in toc[group])

    def begin_param_write(self, name: str, value: float) -> Pending:
        """Writes a parameter; the Pending finishes when the Crazyflie echoes the new value."""
        cf = self._cf_connected()
        pending = self._param_update_pending(cf, name, f"writing parameter {name} = {value}", expected=value)
        try:
            cf.param.set_value(name, value)
        except KeyError:
            raise LinkError(
                f"{self.name}: parameter {name!r} is not in the Crazyflie's parameter TOC; check the "
                f"name (group.name) and the firmware build."
            ) from None
        except AttributeError:
            raise LinkError(f"{self.name}: parameter {name!r} is read-only on the Crazyflie.") from None
        return pending

    def set_param(self, name: str, value: float, timeout_s: float = 2.0) -> None:
        """Writes a parameter and blocks until the Crazyflie confirms it."""
        self.begin_param_write(name, value).wait(time.monotonic() + timeout_s)

    def read_param(self, name: str, timeout_s: float = 2.0) -> str:
        """Reads a parameter from the Crazyflie now (not from the connection-time cache); blocks."""
        cf = self._cf_connected()
        self.param_value(name)  # raises LinkError for an unknown name
        pending = self._param_update_pending(cf, name, f"reading parameter {name}", expected=None)
        cf.param.request_param_update(name)
        pending.wait(time.monotonic() + timeout_s)
        return self.param_value(name)

    def store_persistent(self, name: str, timeout_s: float = 2.0) -> None:
        """Stores the parameter's current value in the Crazyflie's flash; blocks."""
        cf = self._cf_connected()
        self._persistent_command(cf.param.persistent_store, "storing", "store", name, timeout_s)

    def clear_persistent(self, name: str, timeout_s: float = 2.0) -> None:
        """Clears the parameter's stored value, so it boots with its default again; blocks."""
        cf = self._cf_connected()
        self._persistent_command(cf.param.persistent_clear, "clearing", "clear", name, timeout_s)

    def _persistent_command(self, send, doing: str, verb: str, name: str, timeout_s: float) -> None:
        pending = Pending(self.name, f"{doing} persistent parameter {name}", "No answer: check the link.")
        send(
            name,
            lambda _n, ok: (
                pending.finish()
                if ok
                else pending.fail(f"the Crazyflie refused to {verb} {name}: is it a persistent parameter?")
            ),
        )
        pending.wait(time.monotonic() + timeout_s)

    def persistent_state(self, name: str, timeout_s: float = 2.0) -> PersistentParamState:
        """(is_stored, default_value, stored_value) of a persistent parameter; blocks."""
        cf = self._cf_connected()
        pending = Pending(self.name, f"reading the persistent state of {name}", "No answer: check the link.")
        result: list[PersistentParamState] = []

        def answered(_name: str, state: PersistentParamState | None) -> None:
            if state is None:
                pending.fail(f"{name} is not a persistent parameter")
            else:
                result.append(state)
                pending.finish()

        try:
            cf.param.persistent_get_state(name, answered)
        except AttributeError:
            raise LinkError(f"{self.name}: parameter {name!r} is not persistent on this Crazyflie.") from None
        pending.wait(time.monotonic() + timeout_s)
        return result[0]

    def _param_update_pending(self, cf: Crazyflie, name: str, what: str, expected: float | None) -> Pending:
        group, _, short = name.partition(".")
        pending = Pending(
            self.name,
            what,
            "The Crazyflie did not answer: check the link (a lost reply over UDP "
            "is never resent, so a stalled parameter queue needs a reconnect).",
        )

        def updated(_name: str, value: str) -> None:
            if expected is None or abs(float(value) - float(expected)) <= 1e-6 * max(1.0, abs(float(expected))):
                cf.param.remove_update_callback(group, short, updated)
                pending.finish()

        cf.param.add_update_callback(group, short, updated)
        return pending

    # ----- logging and telemetry --------------------------------------------------------------

    def stream_log(self, name: str, variables: Sequence[str], period_ms: int, on_sample: SampleCallback) -> LogStream:
        """Starts an extra log block; `on_sample(cf_ms, values)` runs on cflib's receive thread."""
        return LogStream(self.name, name, variables, period_ms, on_sample).start(self._cf_connected())

    def telemetry(self) -> Telemetry:
        if self._telemetry is None:
            return Telemetry(t_ns=0, connected=False)
        return self._telemetry.snapshot(self.is_connected)

    @property
    def telemetry_log(self) -> TelemetryLog:
        if self._telemetry is None:
            raise LinkError(f"{self.name} ({self.uri}) is not connected; call connect() first.")
        return self._telemetry

    # ----- estimator and arming ---------------------------------------------------------------

    def begin_estimator_reset(self) -> Pending:
        """First half of a reset: kalman.resetEstimation = 1 (finishes on the echo)."""
        return self.begin_param_write("kalman.resetEstimation", 1)

    def begin_estimator_release(self) -> tuple[Pending, VarianceWatch]:
        """Second half: kalman.resetEstimation = 0, and a watch that finishes when the variances settle."""
        release = self.begin_param_write("kalman.resetEstimation", 0)
        watch = VarianceWatch(self.name, self.config.convergence)
        watch.start(self._cf_connected())
        return release, watch

    def reset_estimator(self, timeout_s: float = 10.0) -> None:
        """Resets the Kalman estimator and blocks until its variances settle (needs external poses)."""
        _reset_estimators([self], timeout_s)

    def begin_arm(self) -> Pending:
        """Asks the supervisor to arm; finishes when supervisor.info shows the armed bit."""
        self._cf_connected().supervisor.send_arming_request(True)
        return self.telemetry_log.wait_for_supervisor(
            "arming",
            "The supervisor did not arm: check the battery, that the Crazyflie is level and not "
            "locked (a locked Crazyflie needs a reboot).",
            lambda bits: supervisor_bit(bits, ARMED_BIT),
        )

    def arm(self, timeout_s: float = 3.0) -> None:
        self.begin_arm().wait(time.monotonic() + timeout_s)

    def disarm(self) -> None:
        self._cf_connected().supervisor.send_arming_request(False)

    # ----- streaming and commands (fire-and-forget) -------------------------------------------

    def _require_finite(self, what: str, *values: float) -> None:
        """Nothing on the Crazyflie checks for NaN (docs/virtual-firmware.md §1), so nothing leaves with one."""
        try:
            require_finite(self.name, what, values)
        except LinkError:
            self.non_finite_refused += 1
            raise

    def send_pose(self, position: Vector3, quaternion: Quaternion | None) -> None:
        cf = self._cf_connected()
        if quaternion is None:
            self._require_finite("extpos", *position)
            cf.extpos.send_extpos(*position)
        else:
            self._require_finite("extpose", *position, *quaternion)
            cf.extpos.send_extpose(*position, *quaternion)

    def send_velocity(self, velocity: Vector3, yaw_rate_deg_s: float = 0.0) -> None:
        self._require_finite("velocity setpoint", *velocity, yaw_rate_deg_s)
        self._streaming_takes_over()
        self._cf_connected().commander.send_velocity_world_setpoint(*velocity, yaw_rate_deg_s)

    def send_position(self, position: Vector3, yaw_deg: float = 0.0) -> None:
        self._require_finite("position setpoint", *position, yaw_deg)
        self._streaming_takes_over()
        self._cf_connected().commander.send_position_setpoint(*position, yaw_deg)

    def takeoff(self, height_m: float, duration_s: float, broadcast: bool = False) -> None:
        """Sent until the telemetry shows the planner climbing, for up to 2 s (docs/lab-path.md §8). `broadcast`:
        the radio's broadcast sent it first (docs/radio-model.md §11), this link only repeats it if unconfirmed."""
        self._require_finite("take-off (height, duration)", height_m, duration_s)
        self._planner_manoeuvre("takeoff", lambda hl: hl.takeoff(height_m, duration_s), takeoff_confirmed, broadcast)

    def land(self, duration_s: float, height_m: float = 0.0, broadcast: bool = False) -> None:
        """Sent until the telemetry shows the planner descending (or not flying), for up to 2 s (§8); `broadcast`
        as for takeoff."""
        self._require_finite("landing (height, duration)", height_m, duration_s)
        self._planner_manoeuvre("land", lambda hl: hl.land(height_m, duration_s), land_confirmed, broadcast)

    def manoeuvre_reports(self) -> list[ManoeuvreReport]:
        return self._manoeuvres.take_reports()

    @property
    def manoeuvre_sends(self) -> int:
        """Every send of a takeoff, land or stop, repeats included."""
        return self._manoeuvres.sends

    def go_to(self, position: Vector3, duration_s: float, yaw_rad: float = 0.0, relative: bool = False) -> None:
        self._require_finite("go-to (position, yaw, duration)", *position, yaw_rad, duration_s)
        self._high_level().go_to(*position, yaw_rad, duration_s, relative=relative)

    def upload_trajectory(
        self, pieces: Sequence[TrajectoryPiece], trajectory_id: int = 1, offset: int = 0, timeout_s: float = 5.0
    ) -> None:
        """Writes the pieces to the trajectory memory and defines them as `trajectory_id`; blocks."""
        cf = self._cf_connected()
        begin_upload(self.name, cf, pieces, offset).wait(time.monotonic() + timeout_s)
        cf.high_level_commander.define_trajectory(trajectory_id, offset, len(pieces))

    def start_trajectory(self, trajectory_id: int = 1, time_scale: float = 1.0, relative: bool = False) -> None:
        self._high_level().start_trajectory(trajectory_id, time_scale, relative_position=relative)

    def stop(self, broadcast: bool = False) -> None:
        """Motors off now: stops the planner, sends the stop setpoint (no latch) and hands the commander back to the
        stopped planner, 10 times in 0.5 s, since a stop that is lost leaves the motors running (docs/lab-path.md
        §8). The hand-over is cflib's own idiom after a stop: the stopped planner's null setpoint keeps the motors
        off, where a bare stop setpoint, with nothing after it, trips the commander watchdog of a Crazyflie that is
        still flying and locks it 2.5 s later (docs/lab-path.md §11). `broadcast`: the radio's broadcast carried
        it, with its own repeats (docs/radio-model.md §11); this link only ends its manoeuvre."""
        self._low_level_streaming = False  # the planner holds the commander: a takeoff needs no hand-over first
        if broadcast:
            self._manoeuvres.cancel()
            return
        cf = self._cf_connected()

        def send() -> None:
            cf.high_level_commander.stop()
            cf.commander.send_stop_setpoint()
            cf.commander.send_notify_setpoint_stop()

        self._manoeuvres.start(Repeated("stop", send, None, period_s=STOP_PERIOD_S, repeats=STOP_REPEATS))

    def emergency_stop(self) -> None:
        """Motors off and locked until a reboot (supervisor emergency stop)."""
        self._manoeuvres.cancel()
        self._cf_connected().supervisor.send_emergency_stop()

    def keep_alive(self) -> None:
        """The ground station is alive: from now for STATION_SILENCE_S the swarm's LinkKeeper feeds this
        Crazyflie's e-stop watchdog (when the configuration arms it, docs/lab-path.md §3)."""
        self._station_heartbeat = time.monotonic()

    def feed_watchdog(self, now: float, silence_s: float) -> bool:
        """Sends the e-stop keep-alive if the station spoke within `silence_s` and the link is up. The first
        one arms the watchdog, and the firmware cannot disarm it: from then on a gap of 1000 ms stops the
        motors and locks the Crazyflie until a reboot, after a normal landing too (docs/lab-path.md §2)."""
        cf = self._cf
        heartbeat = self._station_heartbeat
        if cf is None or self._stage < Stage.FULLY_CONNECTED or heartbeat is None or now - heartbeat > silence_s:
            return False
        cf.supervisor.send_emergency_stop_watchdog()
        return True

    def _planner_manoeuvre(self, name: str, command, confirm, broadcast: bool = False) -> None:
        cf = self._cf_connected()
        self._low_level_streaming = False

        def send() -> None:
            # Both packets every time: either may be the one that was lost (docs/lab-path.md §7).
            cf.commander.send_notify_setpoint_stop()
            command(cf.high_level_commander)

        self._manoeuvres.start(Repeated(name, send, confirm), broadcast)

    def _streaming_takes_over(self) -> None:
        """A streamed setpoint outranks the planner: a manoeuvre still repeating would fight it."""
        self._manoeuvres.cancel()
        self._low_level_streaming = True

    def _high_level(self):
        self._manoeuvres.cancel()
        cf = self._cf_connected()
        if self._low_level_streaming:
            # Streamed setpoints hold the commander at CRTP priority; release it so the planner's commands count.
            cf.commander.send_notify_setpoint_stop()
            self._low_level_streaming = False
        return cf.high_level_commander


def _connect(links: Sequence[CflibLink], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    try:
        wait_all([link.begin_connect(timeout_s) for link in links], deadline)
        setups = [pending for link in links for pending in link.begin_setup()]
        wait_all(setups, deadline)
    except LinkError:
        _close(links)
        raise
    for link in links:
        link.finish_setup()


def _reset_estimators(links: Sequence[CflibLink], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    wait_all([link.begin_estimator_reset() for link in links], deadline)
    time.sleep(RESET_HOLD_S)
    releases, watches = zip(*(link.begin_estimator_release() for link in links))
    try:
        wait_all([*releases, *(watch.converged for watch in watches)], deadline)
    finally:
        for watch in watches:
            watch.stop()


def _close(links: Sequence[CflibLink]) -> None:
    # cflib's close_link() joins two threads that poll with 1 s timeouts; closing links side by side
    # keeps a swarm's shutdown at about one second instead of one second per vehicle.
    open_links = [link for link in links if link.is_open]
    if len(open_links) <= 1:
        for link in open_links:
            link.close()
        return
    with ThreadPoolExecutor(max_workers=min(16, len(open_links)), thread_name_prefix="cflib-close") as pool:
        list(pool.map(CflibLink.close, open_links))


class CflibSwarm:
    """Many Crazyflies through cflib, connected in parallel; a context manager that closes them all."""

    def __init__(self, uris: Sequence[str], names: Sequence[str] | None = None, config: CflibLinkConfig | None = None):
        names = list(names) if names is not None else [f"cf{i}" for i in range(len(uris))]
        if len(names) != len(uris):
            raise ValueError(f"{len(uris)} URIs but {len(names)} names")
        if len(set(uris)) != len(uris):
            raise ValueError(f"the same URI is listed twice in {list(uris)}")
        self.config = config or CflibLinkConfig()
        self.links: list[CflibLink] = [CflibLink(name, uri, self.config) for name, uri in zip(names, uris)]
        self._keeper: LinkKeeper | None = None

    def connect_all(self, timeout_s: float = 10.0) -> None:
        """Connects every link in parallel; raises one LinkError naming every vehicle that failed, and closes all.
        Then starts the swarm's LinkKeeper (keep-alives, reconnects)."""
        _connect(self.links, timeout_s)
        if self._keeper is None:
            self._keeper = LinkKeeper(self.links, keep_alive=self.config.estop_watchdog).start()

    @property
    def keeper(self) -> LinkKeeper | None:
        return self._keeper

    def close_all(self) -> None:
        if self._keeper is not None:  # first, so that it reconnects nothing that is being closed
            self._keeper.stop()
            self._keeper = None
        _close(self.links)

    def reset_estimators(self, timeout_s: float = 10.0) -> None:
        _reset_estimators(self.links, timeout_s)

    def arm_all(self, timeout_s: float = 3.0) -> None:
        wait_all([link.begin_arm() for link in self.links], time.monotonic() + timeout_s)

    def keep_alive_all(self) -> None:
        """The station is alive: the keeper feeds every link's watchdog (when armed) for the next second."""
        for link in self.links:
            link.keep_alive()

    def reboot(self, names: Sequence[str], timeout_s: float = 10.0) -> None:
        """Power-cycles the named Crazyflies (which clears a locked supervisor, docs/lab-path.md §2) and
        connects them again; blocks. Their links are closed first: the firmware's session dies with it."""
        chosen = [link for link in self.links if link.name in set(names)]
        _close(chosen)
        power_cycle([Target(link.name, link.uri) for link in chosen])
        _connect(chosen, timeout_s)

    def telemetry(self) -> list[Telemetry]:
        return [link.telemetry() for link in self.links]

    def __len__(self) -> int:
        return len(self.links)

    def __iter__(self) -> Iterator[CflibLink]:
        return iter(self.links)

    def __getitem__(self, index: int) -> CflibLink:
        return self.links[index]

    def __enter__(self) -> "CflibSwarm":
        return self

    def __exit__(self, *_exc) -> None:
        self.close_all()
