"""One flight from start to finish: connect, preflight, then the loop (takeoff, mission, land), then close.

The same function serves `cfswarm fly`, `cfswarm dry-run` (vehicles and mocap on loopback) and
`cfswarm check` (stops after preflight). A stop signal (Ctrl-C, SIGTERM, SIGHUP) during the loop lands
everyone; a second one stops the motors; before takeoff one closes what was set up. If this process dies
instead, the Crazyflies' e-stop watchdog (when safety.estop_watchdog arms it, docs/lab-path.md §3) stops them
within about 2 s, and the commander watchdog stops a streaming one 2 s after its last setpoint.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import functools
import gc
import hashlib
import inspect
import json
import math
import re
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, Callable, Sequence

from threadpoolctl import threadpool_limits

from cfswarm.deploy.config import FlightConfig, config_to_dict, landing_warnings
from cfswarm.deploy.operator import OperatorCalls
from cfswarm.deploy.pose_forwarding import make_pose_forwarder
from cfswarm.deploy.radio.base import LinkError
from cfswarm.deploy.radio.broadcast import open_radio_commands
from cfswarm.deploy.radio.radio_worker import held_casts
from cfswarm.deploy.recording.live import (
    LIVE_SOURCE,
    SERVICE_NAMES,
    LiveView,
    LiveViewOptions,
    exposure_warning,
)
from cfswarm.deploy.recording.topics import (
    JSON_TOPICS,
    RADIO_STATS,
    SCRIPT_COMMANDS,
    TYPED_TOPICS,
    gp_mean_topic,
    gp_std_topic,
)
from cfswarm.deploy.station.contract import check_contract
from cfswarm.deploy.station.flight_log import POLICY_SOURCE
from cfswarm.deploy.station.inputs import Operator, TickInput, VehicleStatus
from cfswarm.deploy.station.events import Severity, StationEvent
from cfswarm.deploy.station.link_watch import LinkWatch
from cfswarm.deploy.station.loop import Seeds, Station, TickOutput
from cfswarm.deploy.station.planner import warm_up
from cfswarm.deploy.station.radio_monitor import RadioMonitor
from cfswarm.deploy.station.outcome import FlightOutcome
from cfswarm.deploy.station.phases import IDENTITY_CHECK, PreflightReport, preflight_checks
from cfswarm.mocap.tracker import Tracker

if TYPE_CHECKING:
    from cfswarm.deploy.station.status_view import OperatorKeys

CONNECT_TIMEOUT_S = 20.0
MOCAP_READY_TIMEOUT_S = 10.0
PREFLIGHT_TIMEOUT_S = 10.0
PREFLIGHT_STALE_S = 1.0  # a go/no-go answered later than this reruns the preflight before takeoff
ARM_TIMEOUT_S = 1.0  # from the arming request to the armed bit (the status log block runs at 10 Hz)
ARMING_SOURCE = "arming"
PREFLIGHT_SOURCE = "preflight"  # one event per preflight check of the flight, at its start
TRAJECTORY_SOURCE = "trajectory"  # one event per uploaded trajectory, every coefficient in it
# The loop never waits longer than this for a frame: stale mocap must still be noticed and streamed around.
FRAME_WAIT_S = 0.02
# After the last agent landed nothing more can happen; a flight that never gets there is ended by this.
OVERRUN_S = 30.0
SWITCH_INTERVAL_S = 0.0005
FIRST_TELEMETRY_WAIT_S = 1.0
AGENTS_JOIN_TIMEOUT_S = 60.0  # a distributed flight's agent processes all joined, or nothing takes off
AGENT_SOURCE = "agent"  # events about a distributed flight's agent processes
POSE_SOURCE = "poses"  # the event saying what the pose forwarder sent, at the end of the loop
CONFIG_SOURCE = "config"  # a warning about the flight configuration (a landing faster than the firmware follows)
WARM_UP_SOURCE = "warm-up"  # the throwaway policy step before takeoff (docs/flight-operations.md §8)
BOOT_POSITION_M = 0.02  # an estimate this close to the filter's boot position has not been fed since a boot


class FlightAborted(RuntimeError):
    """The flight could not start (connect or preflight failed); the message says what to fix."""


# Every signal that asks this process to end: Ctrl-C (SIGINT), a service manager or `timeout` (SIGTERM),
# a closed terminal (SIGHUP). None of them may end a flight with vehicles in the air.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Interrupted(KeyboardInterrupt):
    """A stop signal arrived before takeoff: the set-up unwinds (links, mocap and virtual lab closed)."""

    def __init__(self, signum: int):
        self.signal = signal.Signals(signum)
        super().__init__(self.signal.name)


class OperatorSignals:
    """The handler of STOP_SIGNALS for a command's whole life; restores the old handlers on exit.

    Until `defer()` a signal raises Interrupted, so that whatever was set up is closed on the way out.
    From `defer()` on (takeoff) signals are counted instead: the first lands everyone, the second stops
    the motors, and a signal during the teardown after the loop cannot cut the log's index short.
    """

    def __init__(self) -> None:
        self.received: list[signal.Signals] = []  # in flight, in order
        self._deferred = False
        self._previous: dict[int, Callable[[int, FrameType | None], Any] | int | None] = {}

    def __enter__(self) -> "OperatorSignals":
        if threading.current_thread() is threading.main_thread():
            for signum in STOP_SIGNALS:
                self._previous[signum] = signal.signal(signum, self._on_signal)
        return self

    def _on_signal(self, signum, _frame) -> None:
        if not self._deferred:
            raise Interrupted(signum)
        self.received.append(signal.Signals(signum))

    def defer(self) -> None:
        self._deferred = True

    @property
    def request(self) -> Operator:
        return (Operator.NONE, Operator.LAND_ALL, Operator.STOP_ALL)[min(len(self.received), 2)]

    def __exit__(self, *exc) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous.clear()


@dataclass
class FlightSummary:
    log_path: Path | None
    preflight: PreflightReport | None
    ticks: int = 0
    policy_steps: int = 0
    final_modes: dict[str, str] = field(default_factory=dict)
    events: list[StationEvent] = field(default_factory=list)
    start_ns: int = 0  # the first tick's clock: events' times in the summary count from it
    declined: bool = False  # preflight passed, and the operator said no at the go/no-go
    recorder_stats: object = None
    duration_s: float = 0.0
    outcome: FlightOutcome | None = None  # how each vehicle's flight ended; None when nothing took off
    radio_lines: list[str] = field(default_factory=list)  # per-radio load over the flight (virtual radios)

    @property
    def ok(self) -> bool:
        return (
            self.preflight is not None
            and self.preflight.passed
            and all(mode == "landed" for mode in self.final_modes.values())
        )


def default_log_path(cfg: FlightConfig, name: str = "") -> Path:
    """<logging.folder>/<UTC time>[-<name>].mcap, the name reduced to letters, digits, '.', '_' and '-'."""
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%S")
    slug = re.sub(r"[^A-Za-z0-9._-]+", "-", name).strip("-.")
    stem = f"{stamp}-{slug}" if slug else stamp
    folder = Path(cfg.logging.folder)
    path = folder / f"{stem}.mcap"
    n = 1
    while path.exists():  # two flights in one second: never overwrite
        path, n = folder / f"{stem}-{n}.mcap", n + 1
    return path


def make_policy(cfg: FlightConfig, seed: int):
    """The mission's policy and the environment it was trained under (docs/policy.md §2): a baseline by
    name with the default training environment, or an exported file with its metadata's."""
    from cfswarm.policy.baselines import ClassicalSearchTrackPolicy, HoverPolicy, RandomPolicy
    from cfswarm.policy.env import EnvConfig

    environment = EnvConfig()
    baselines = {
        # the classical controller's matched filter is tuned to the sensor's noise
        "classical": lambda: ClassicalSearchTrackPolicy.for_environment(cfg.mission.sigma_n, environment.physics),
        "hover": HoverPolicy,
        "random": lambda: RandomPolicy(seed),
    }
    if cfg.mission.kind != "search":  # a hover or waypoints mission flies itself (docs/lab-config.md §4)
        from cfswarm.deploy.station.missions import mission_policy

        return mission_policy(cfg, environment.physics), environment
    if cfg.mission.policy in baselines:
        return baselines[cfg.mission.policy](), environment
    from cfswarm.policy.runtime import load_policy  # imports torch: only for an exported policy

    # PolicyFileError / PolicyMismatchError name the problem; a residual policy's base controller is tuned to the
    # flight's sensor noise, as the classical baseline above is (docs/policy.md §5). A distributed flight's actor runs
    # one agent at a time, in its agents and in its replay: the bits an agent computes for its own row alone
    # (docs/distribution.md §8)
    policy = load_policy(
        cfg.mission.policy, sensor_sigma_n=cfg.mission.sigma_n, row_by_row=cfg.distribution.mode == "zenoh"
    )
    return policy, policy.environment


def warm_up_policy(cfg: FlightConfig, seeds: Seeds) -> str | None:
    """One throwaway policy step before the go/no-go, so that the mission's first step does not pay what only a
    process's first step does (docs/flight-operations.md §8); the event saying so, or None for a distributed flight
    (its agents plan). The step runs on a policy instance and a pipeline of its own, from the configuration: the
    flight's policy, pipeline and seeds are untouched, so the flight and its replay are as they would be without."""
    if cfg.distribution.mode == "zenoh":
        return None
    started = time.perf_counter()
    try:
        policy, environment = make_policy(cfg, seeds.policy)
    except ValueError as error:  # a flight given its own policy (a test's, a script's) may not fly the configured one
        return f"policy warm-up skipped: mission.policy = {cfg.mission.policy!r}: {error}"
    warm_up(cfg, policy, environment, seeds.sensor)
    return (
        f"policy warm-up: one throwaway step of {len(cfg.vehicles)} agents ({policy.name}) in "
        f"{1e3 * (time.perf_counter() - started):.0f} ms before takeoff"
    )


def policy_fingerprint(policy) -> str:
    """What pins down a policy's behaviour: an exported policy's metadata (which carries its files'
    hashes), or a baseline's source code. Logged, so a replay can tell a changed policy from a bug."""
    metadata = getattr(policy, "metadata", None)
    if metadata:
        text = json.dumps(metadata, sort_keys=True, default=str)
    else:
        text = inspect.getsource(sys.modules[type(policy).__module__])
    return f"{policy.name} sha256:{hashlib.sha256(text.encode()).hexdigest()[:16]}"


def mocap_source(cfg: FlightConfig):
    """The configured mocap behind the non-blocking MocapSource interface (libmotioncapture in a worker)."""
    from cfswarm.mocap.libmotioncapture_source import LibMotionCaptureSource, MocapConfig

    bodies = tuple(v.rigid_body for v in cfg.vehicles)
    return LibMotionCaptureSource(MocapConfig(cfg.mocap.type, cfg.mocap.host, dict(cfg.mocap.options), bodies))


def connect(swarm, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """Phase 1: every vehicle connected in parallel, or LinkError naming each one that failed."""
    swarm.connect_all(timeout_s)


def preflight(cfg: FlightConfig, swarm, mocap, timeout_s: float = PREFLIGHT_TIMEOUT_S) -> PreflightReport:
    """Phase 2: reset the onboard estimators while forwarding mocap poses, until every check passes
    (the estimators converged onto the mocap), a check fails that waiting cannot clear, or time runs out."""
    mocap.wait_ready(MOCAP_READY_TIMEOUT_S)  # MocapError names what the mocap lacks
    links = swarm.links
    tracker = Tracker({v.name: v.rigid_body for v in cfg.vehicles})
    reset_errors: list[str] = []
    first_telemetry(links, FIRST_TELEMETRY_WAIT_S)
    prior = prior_estimates(links)
    identities = vehicle_identities(links)
    # Identity first, before any pose reaches an estimator: a vehicle fed another's body would believe it
    # and fail the next check too, after the names were fixed (docs/lab-config.md §3).
    identity_by = time.monotonic() + FIRST_TELEMETRY_WAIT_S
    while time.monotonic() < identity_by and not all(
        track.tracked for track in tracker.tracks(time.monotonic_ns()).values()
    ):
        frame = mocap.wait(0.05)
        if frame is not None:
            tracker.update(frame)
    now = time.monotonic_ns()
    early = preflight_checks(cfg, links, tracker.tracks(now), now, (), prior, identities)
    if any(check.name == IDENTITY_CHECK and not check.passed for check in early.checks):
        return early

    def reset() -> None:
        try:
            swarm.reset_estimators(timeout_s)
        except LinkError as error:
            reset_errors.append(str(error))

    resetting = threading.Thread(target=reset, name="estimator-reset", daemon=True)
    resetting.start()
    deadline = time.monotonic() + timeout_s
    while True:
        frame = mocap.wait(0.05)
        now = time.monotonic_ns()
        if frame is not None:
            tracker.update(frame)
            with held_casts(links):  # one message per radio worker (docs/radio-model.md §9)
                for link, vehicle in zip(links, cfg.vehicles):
                    track = tracker.track(vehicle.name, now)
                    if track.tracked:
                        try:
                            link.send_pose(track.position, track.quaternion if vehicle.send_orientation else None)
                        except LinkError:
                            pass  # reported by the "connected" check
        if resetting.is_alive() and time.monotonic() <= deadline:
            continue
        report = preflight_checks(cfg, links, tracker.tracks(now), now, reset_errors, prior, identities)
        # A final refusal (a lock, a low battery, ...) ends it once the estimators are reset, so that each
        # vehicle's rows say where it stands: waiting on cannot pass it (docs/lab-path.md §10).
        if report.passed or report.settled or time.monotonic() > deadline:
            return report


def upload_mission_trajectories(cfg: FlightConfig, links, mocap) -> list[str]:
    """A trajectory mission's uploads, before the go/no-go (docs/lab-config.md §6): what was uploaded, one
    line a vehicle; a file, geofence or link problem aborts the flight before anything takes off."""
    if cfg.mission.kind != "trajectory":
        return []
    from cfswarm.deploy.station.trajectory import upload_trajectories
    from cfswarm.deploy.trajectory_file import TrajectoryFileError

    try:
        return upload_trajectories(cfg, links, mocap)
    except (TrajectoryFileError, LinkError) as error:
        raise FlightAborted(f"trajectory upload: {error}") from None


def vehicle_identities(links) -> dict:
    """Each Crazyflie's protocol, firmware revision, decks and stored parameters (docs/lab-config.md §5), or
    the error that kept it from being read; MAVLink vehicles are not asked."""
    identities: dict = {}
    for link in links:
        if hasattr(link, "identity"):  # a Crazyflie's link, in this process or a radio worker
            try:
                identities[link.name] = link.identity()
            except LinkError as error:
                identities[link.name] = str(error)
    return identities


def first_telemetry(links, timeout_s: float) -> None:
    """Until every connected link has reported its pose and its status once (their log blocks run at 100 and
    10 Hz from the connection on), or `timeout_s`: the checks read them."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and any(
        t.connected and (t.position is None or t.battery_v is None) for t in (link.telemetry() for link in links)
    ):
        time.sleep(0.01)


def prior_estimates(links) -> dict:
    """Each vehicle's onboard position estimate before preflight forwards it a pose: what it believes by
    itself (the identity check compares it with the bodies). None where it has no belief of its own: no
    estimate reported, or a Crazyflie's Kalman filter still where it boots when kalman.initialX/Y/Z keep
    their default, the origin (a lab that stores each vehicle's start position there boots informed)."""
    estimates = {}
    for link in links:
        position = link.telemetry().position
        start = None
        if hasattr(link, "param_value"):
            try:
                start = tuple(float(link.param_value(f"kalman.initial{axis}")) for axis in "XYZ")
            except (LinkError, ValueError):
                start = None
        uninformed = position is not None and start == (0.0, 0.0, 0.0) and math.dist(position, start) < BOOT_POSITION_M
        estimates[link.name] = None if position is None or uninformed else position
    return estimates


def run_loop(
    station: Station,
    links,
    mocap,
    view=None,
    signals: OperatorSignals | None = None,
    on_tick: Callable[[TickOutput], None] | None = None,
    keys: OperatorKeys | None = None,
    calls: Sequence[OperatorCalls] = (),
    lost: set[int] | None = None,
) -> int:
    """Phases 3-5 inside the tick: returns the number of ticks run. The operator's requests come from the
    stop signals, (on a terminal) the keys and `calls` (Foxglove's service calls, a script's); each key
    action and each call is an event. `lost` collects the agents whose process left a distributed flight
    (their vehicles are landed), before the tick that lands them."""
    ticks = last_t_ns = heard = 0
    remote = Operator.NONE  # the strongest request the calls made so far: held, as a key's is
    lost = set() if lost is None else lost  # agents whose process left a distributed flight, announced once
    signals = signals or OperatorSignals()
    watch = LinkWatch(station.cfg)
    end_by = None
    while not station.done:
        frame = mocap.wait(FRAME_WAIT_S)
        # A frame received just before a frameless tick can be read just after it: tick times must still
        # increase (the log orders ticks by them, and replay runs them in that order).
        t_ns = max(frame.t_ns if frame is not None else time.monotonic_ns(), last_t_ns + 1)
        last_t_ns = t_ns
        telemetry = tuple(link.telemetry() for link in links)
        now_ns = time.monotonic_ns()
        vehicles = tuple(VehicleStatus.capture(t, now_ns, station.cfg.safety.link_timeout_s) for t in telemetry)
        for action in keys.poll() if keys is not None else ():
            record_event(StationEvent(t_ns, Severity.WARNING, action, "keys"), station.recorder, view)
        for call in (call for queue in calls for call in queue.take()):
            if call.action is not None:
                remote = remote.over(call.action)
            record_event(
                StationEvent(
                    t_ns, Severity.WARNING if call.action is not None else Severity.INFO, call.text, call.source
                ),
                station.recorder,
                view,
            )
        received, heard = signals.received[heard:], len(signals.received)  # before the request is read
        operator = (signals.request.over(keys.everyone) if keys is not None else signals.request).over(remote)
        for signum in received:
            record_event(
                StationEvent(t_ns, Severity.WARNING, f"{signum.name} received: {operator.value}", "signal"),
                station.recorder,
                view,
            )
        requests = tuple(keys.requests) if keys is not None else ()
        requests = land_lost_agents(station, requests, lost, t_ns, view)
        inputs = TickInput(t_ns, frame, vehicles, operator, telemetry, requests)
        for event in watch.update(inputs):
            record_event(event, station.recorder, view)
        if view is not None:
            view.link_figures = watch.figures
        output = station.tick(inputs)
        ticks += 1
        if on_tick is not None:
            on_tick(output)
        if view is not None:
            view.update(station, inputs, output)
        schedule = station.schedule
        assert schedule is not None  # set by the first tick
        end_by = end_by or schedule.mission_end_ns + round((OVERRUN_S + station.cfg.mission.land_duration_s) * 1e9)
        if t_ns > end_by:
            break
    return ticks


def forward_poses(station: Station, links, mocap, stack: contextlib.ExitStack):
    """From now until the stack closes, each mocap frame's poses go to the vehicles as the frame arrives, off the
    tick (deploy/pose_forwarding.py, docs/radio-model.md §10), through a tracker with the station's rule; at the
    end the log gets what was forwarded. Returns the forwarder; LinkError (naming the fix) when broadcast cannot
    reach the radios."""
    forwarder = make_pose_forwarder(station.cfg, dict(zip(station.names, links)), station.tracker.twin())
    stack.callback(forwarder.close)

    def stop() -> None:
        mocap.listen(None)  # returns once no frame is being forwarded
        record_event(
            StationEvent(time.monotonic_ns(), Severity.INFO, forwarder.describe(), POSE_SOURCE),
            station.recorder,
            None,
        )

    mocap.listen(forwarder.forward_frame)
    stack.callback(stop)
    return forwarder


def broadcast_commands(station: Station, links, forwarder, stack: contextlib.ExitStack) -> None:
    """`[radio.commands] mode = "broadcast"`: from now until the stack closes, all-vehicle takeoffs, landings, stops and
    keep-alives go out as each radio's broadcasts (docs/radio-model.md §11), through the pose forwarder's broadcasters
    where it has them; LinkError (naming the fix) when a radio cannot broadcast."""
    if station.streamer is None:  # nothing is sent without links
        return
    commands = open_radio_commands(station.cfg, links, getattr(forwarder, "broadcasters", None))
    if commands is None:
        return
    station.streamer.commands = commands
    stack.callback(commands.close)


def land_lost_agents(
    station: Station, requests: tuple[Operator, ...], lost: set[int], t_ns: int, view
) -> tuple[Operator, ...]:
    """A distributed flight's agent process is the vehicle's brain: when it leaves the flight, the station lands
    its vehicle, as an operator request for that vehicle (recorded, so a replay lands it on the same tick)."""
    gone = station.lost_agents()
    if not gone:
        return requests
    for agent in sorted(gone - lost):
        lost.add(agent)
        record_event(
            StationEvent(
                t_ns,
                Severity.WARNING,
                f"{station.names[agent]}: its agent process left the flight: landing it",
                AGENT_SOURCE,
            ),
            station.recorder,
            view,
        )
    requests = requests or (Operator.NONE,) * len(station.names)
    return tuple(r.over(Operator.LAND) if i in lost else r for i, r in enumerate(requests))


def distributed_pipeline(
    cfg: FlightConfig, policy, environment, seeds: Seeds, join_timeout_s: float = AGENTS_JOIN_TIMEOUT_S
):
    """The station's end of a distributed flight, once every agent process has joined, within `join_timeout_s`
    (docs/distribution.md §5); FlightAborted naming the missing ones."""
    from cfswarm.consensus.zenoh_transport import DistributionError
    from cfswarm.deploy.agent.settings import participant_settings
    from cfswarm.deploy.agent.station_side import DistributedPipeline

    try:
        pipeline = DistributedPipeline(cfg, policy, environment, seeds.sensor, participant_settings(cfg, station=True))
    except DistributionError as error:
        raise FlightAborted(f"[distribution]: {error}") from None
    try:
        joined = pipeline.wait_for_agents(join_timeout_s)
    except BaseException:  # a stop signal while waiting
        pipeline.close()
        raise
    if not joined:
        missing = [cfg.vehicles[i].name for i in range(len(cfg.vehicles)) if i not in pipeline.bus.members("ready")]
        pipeline.close()
        raise FlightAborted(
            f"no agent process joined for {', '.join(missing)} within {join_timeout_s:.0f} s: "
            f"start `cfswarm agent CONFIG --name NAME` for each (docs/distribution.md §5)"
        )
    return pipeline


def land_airborne(station: Station, links) -> None:
    """The loop itself failed: send every airborne vehicle a landing, best effort, before the error propagates."""
    for link, mode in zip(links, station.modes):
        if mode.airborne:
            try:
                link.land(station.cfg.mission.land_duration_s)
            except Exception:  # noqa: BLE001 - the others must still get theirs
                pass


def record_event(event: StationEvent, recorder, view) -> None:
    """An event from outside the tick: to the log (when there is one) and the live view."""
    if recorder is not None:
        recorder.event(event)
    if view is not None:
        view.note(event)


def watch_radios(monitor: RadioMonitor, t_ns: int, recorder, view) -> None:
    """Once a second: each radio's load to /radio/stats and the live view, trouble as an event."""
    messages, events = monitor.sample(t_ns)
    if not messages:
        return
    if recorder is not None and recorder.cfg.records("telemetry"):
        for message in messages:
            recorder.write(RADIO_STATS, t_ns, message)
    for text in events:
        record_event(StationEvent(t_ns, Severity.WARNING, text, "radio"), recorder, view)
    view.radio_lines = monitor.lines()


def flight_topics(vehicles) -> list[str]:
    """Every topic a flight of `vehicles` can write: the catalogue's, and each agent's two maps."""
    maps = [topic for v in vehicles for topic in (gp_mean_topic(v.name), gp_std_topic(v.name))]
    return [*JSON_TOPICS, *TYPED_TOPICS, *maps]


def announce_live_view(live: LiveView, station_recorder) -> None:
    """Where Foxglove connects, printed and logged; a warning when other machines can reach it."""
    print(
        f"live view: {live.url} (Foxglove: Open connection, Foxglove WebSocket; layout "
        f"docs/foxglove/cfswarm-layout.json)",
        flush=True,
    )
    station_recorder.event(StationEvent(time.monotonic_ns(), Severity.INFO, f"live view on {live.url}", LIVE_SOURCE))
    if live.actions is not None:
        print(f"live view: Foxglove may call {', '.join(SERVICE_NAMES.values())} (land or stop every vehicle)")
    elif not live.options.loopback:
        print("live view: no operator actions off loopback ([logging] remote_foxglove_actions = true allows them)")
    warning = exposure_warning(live.options)
    if warning is not None:
        print(f"warning: {warning}", file=sys.stderr, flush=True)
        station_recorder.event(StationEvent(time.monotonic_ns(), Severity.WARNING, warning, LIVE_SOURCE))


def reboot_locked(
    cfg: FlightConfig, swarm, mocap, report: PreflightReport, confirm: Callable[[list[str]], bool] | None
) -> PreflightReport:
    """Preflight found locked Crazyflies (only a reboot clears a lock, docs/lab-path.md §2): when `confirm`
    agrees, power-cycle them, connect them again and run preflight again; else the report as it was."""
    locked = report.locked_vehicles()
    if not locked or confirm is None or not confirm(locked):
        return report
    swarm.reboot(locked, CONNECT_TIMEOUT_S)
    return preflight(cfg, swarm, mocap)


def one_blas_thread(function: Callable[..., Any]) -> Callable[..., Any]:
    """`function` with the BLAS libraries (numpy's and scipy's OpenBLAS) on one thread while it runs, then as before.
    The GP's matrices are small (E = 40): a helper thread only adds its start-up and its busy wait to the step it
    runs in, on the cores the radios, the mocap and the virtual lab need (docs/flight-operations.md §8)."""

    @functools.wraps(function)
    def on_one_thread(*args: Any, **kwargs: Any) -> Any:
        with threadpool_limits(limits=1, user_api="blas"):
            return function(*args, **kwargs)

    return on_one_thread


@one_blas_thread
def fly(
    cfg: FlightConfig,
    swarm,
    mocap,
    mode: str,
    log_path: Path | None = None,
    *,
    config_text: str | None = None,
    show_view: bool = True,
    check_only: bool = False,
    on_tick=None,
    policy=None,
    record: bool = True,
    signals: OperatorSignals | None = None,
    confirm_reboot: Callable[[list[str]], bool] | None = None,
    confirm_takeoff: Callable[[PreflightReport], bool] | None = None,
    radio_stats: Callable[[], list[dict]] | None = None,
    keys: bool = False,
    name: str = "",
    note: str = "",
    live: LiveViewOptions | None = None,
    calls: OperatorCalls | None = None,
    script_steps: Callable[[int, int, Sequence[str]], dict] | None = None,
    pipeline=None,
) -> FlightSummary:
    """Connect, preflight and (unless check_only) fly the mission; the flight log goes to `log_path`.

    `policy` (a Policy, with the EnvConfig it was trained under) replaces the configured one: a test's policy.
    `record` False flies without a log (only the loop benchmark does, to measure what recording costs).
    `signals`, the command's OperatorSignals (installed before the set-up); without, fly installs its own
    for the loop. `confirm_reboot(names)` is asked whether to power-cycle the Crazyflies preflight found locked.
    `confirm_takeoff(report)`, the go/no-go, is asked after a passed preflight; False: nothing takes off.
    `keys`: read the operator's keys from stdin when it is a terminal (status_view.OperatorKeys).
    `name` and `note` (the operator's) go into the log's metadata, the name into its default file name.
    `radio_stats()`, the radios' counters (a virtual lab's), go to /radio/stats, the view, events and summary.
    `live`: also serve the log's messages to Foxglove over a WebSocket as they are recorded (docs/live-view.md §1).
    `calls`: a script's calls (docs/script-api.md §2), each an event, a land or stop one a request for all.
    `script_steps(t_ns, step, names)`: a script's flight's record of the commands each applied step flew, written
    to /script/commands: the input its replay flies again (docs/script-api.md §3).
    `pipeline`: a distributed flight's station end (`distributed_pipeline`) made, with every agent ready, before
    the radios connected (the agents' mesh forms when the station joins: docs/distribution.md §5); its maker closes
    it. By default fly makes one after the arming.
    """
    from cfswarm.deploy.recording.recorder import Recorder, RunInfo
    from cfswarm.deploy.station.flight_log import StationRecorder
    from cfswarm.deploy.station.status_view import OperatorKeys, StatusView

    seeds = Seeds.from_mission_seed(cfg.mission.seed)
    try:
        policy, environment = policy or make_policy(cfg, seeds.policy)
    except ValueError as error:  # PolicyFileError, PolicyMismatchError: the file does not fit this flight
        raise FlightAborted(f"mission.policy = {cfg.mission.policy!r} cannot fly: {error}") from None
    contract = check_contract(cfg, environment)
    if contract.refusals:
        raise FlightAborted(
            f"mission.policy = {cfg.mission.policy!r} was trained under other settings:\n  - "
            + "\n  - ".join(contract.refusals)
        )
    for line in contract.overrides:
        print(f"override: {line}")
    landing = landing_warnings(cfg)
    for line in landing:
        print(f"warning: {line}", file=sys.stderr)
    mocap.start()
    connect(swarm)
    links = swarm.links
    report = reboot_locked(cfg, swarm, mocap, preflight(cfg, swarm, mocap), confirm_reboot)
    summary = FlightSummary(None, report)
    if check_only or not report.passed:
        return summary
    passed_at = time.monotonic()
    warmed_up = warm_up_policy(cfg, seeds)
    uploaded = upload_mission_trajectories(cfg, links, mocap)
    if time.monotonic() - passed_at > PREFLIGHT_STALE_S:  # no pose reached the estimators meanwhile
        report = summary.preflight = preflight(cfg, swarm, mocap)
        if not report.passed:
            return summary
    if confirm_takeoff is not None:
        asked_at = time.monotonic()
        if not confirm_takeoff(report):
            summary.declined = True
            return summary
        if time.monotonic() - asked_at > PREFLIGHT_STALE_S:
            # No mocap pose reached the estimators while the operator read the table: they drift, so the
            # preflight (estimator reset included) runs again, and only a pass takes off.
            report = summary.preflight = preflight(cfg, swarm, mocap)
            if not report.passed:
                return summary
    started = time.monotonic()
    with contextlib.ExitStack() as stack:
        station_recorder = None
        if record:
            log_path = log_path or default_log_path(cfg, name)
            run = RunInfo(
                config=config_to_dict(cfg),
                seeds=seeds.as_dict(),
                mode=mode,
                config_text=config_text,
                name=name,
                note=note,
            )
            if live is not None:
                live = dataclasses.replace(live, allow_remote_actions=cfg.logging.remote_foxglove_actions)
            recorder = stack.enter_context(Recorder(log_path, run, live=live))
            station_recorder = StationRecorder(recorder, cfg)
            if recorder.live is not None:
                recorder.open_channels(flight_topics(cfg.vehicles))
                announce_live_view(recorder.live, station_recorder)
            # The preflight that let the flight start, identity and firmware included: the log says what flew.
            for check in report.checks:
                station_recorder.event(
                    StationEvent(
                        time.monotonic_ns(),
                        Severity.INFO,
                        f"{check.vehicle} {check.name}: {check.detail}",
                        PREFLIGHT_SOURCE,
                    )
                )
            station_recorder.event(
                StationEvent(time.monotonic_ns(), Severity.INFO, policy_fingerprint(policy), POLICY_SOURCE)
            )
            if warmed_up is not None:
                station_recorder.event(StationEvent(time.monotonic_ns(), Severity.INFO, warmed_up, WARM_UP_SOURCE))
            for line in uploaded:
                station_recorder.event(StationEvent(time.monotonic_ns(), Severity.INFO, line, TRAJECTORY_SOURCE))
            for line in contract.overrides:
                station_recorder.event(
                    StationEvent(time.monotonic_ns(), Severity.INFO, f"override: {line}", POLICY_SOURCE)
                )
            for line in landing:
                station_recorder.event(StationEvent(time.monotonic_ns(), Severity.WARNING, line, CONFIG_SOURCE))
        # Firmware that requires arming spins no motor without it; auto-arming firmware is armed already
        # (docs/lab-path.md §4). A vehicle that did not arm is reported here and landed by the takeoff check.
        for line in swarm.arm(ARM_TIMEOUT_S):
            print(f"arming: {line}", file=sys.stderr)
            if station_recorder is not None:
                station_recorder.event(
                    StationEvent(time.monotonic_ns(), Severity.WARNING, f"arming: {line}", ARMING_SOURCE)
                )
        if pipeline is None and cfg.distribution.mode == "zenoh":
            pipeline = distributed_pipeline(cfg, policy, environment, seeds)
            stack.callback(pipeline.close)
        station = Station(cfg, policy, seeds, environment, links, station_recorder, pipeline=pipeline)
        stack.callback(station.close)
        forwarder = forward_poses(station, links, mocap, stack)
        broadcast_commands(station, links, forwarder, stack)
        # The policy worker holds the GIL in its Python-level stretches; a short switch interval keeps the
        # loop thread from waiting the default 5 ms each time it needs the GIL back.
        stack.callback(sys.setswitchinterval, sys.getswitchinterval())
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        # A full collection of the cyclic garbage collector walks every object the set-up made (torch, cflib, the
        # policy) and stops every thread of the station, the mocap pipe's reader with it, for 100-250 ms (under
        # load): the pose-age tail of the 49-vehicle benchmark (docs/radio-model.md §12). The set-up's objects are
        # frozen out of it for the flight (instant: no collection); what the loop allocates is still collected.
        gc.freeze()
        stack.callback(gc.unfreeze)
        outcome = summary.outcome = FlightOutcome.for_names(station.names)

        monitor = RadioMonitor(radio_stats) if radio_stats is not None else None

        def observe(output: TickOutput) -> None:
            assert station.schedule is not None  # set by the tick that made this output
            outcome.observe(output, station.schedule.start_ns)
            if script_steps is not None and station_recorder is not None and output.policy_step is not None:
                station_recorder.write(
                    SCRIPT_COMMANDS, output.t_ns, script_steps(output.t_ns, output.policy_step.step, station.names)
                )
            if monitor is not None:
                watch_radios(monitor, output.t_ns, station_recorder, view)
            if on_tick is not None:
                on_tick(output)

        handler = contextlib.nullcontext(signals) if signals is not None else OperatorSignals()
        operator_keys = OperatorKeys(station.names, enabled=keys)
        with handler as signals, operator_keys, StatusView(cfg, enabled=show_view, keys=operator_keys) as view:
            signals.defer()
            try:
                live_calls = recorder.live.actions if record and recorder.live is not None else None
                summary.ticks = run_loop(
                    station,
                    links,
                    mocap,
                    view,
                    signals,
                    observe,
                    operator_keys,
                    [queue for queue in (calls, live_calls) if queue is not None],
                    outcome.lost_agents,
                )
            except BaseException:
                land_airborne(station, links)
                raise
        if pipeline is not None and pipeline.bus.rejected:  # by reason, never their content (docs/distribution.md §3)
            record_event(
                StationEvent(
                    time.monotonic_ns(),
                    Severity.WARNING,
                    "refused Zenoh messages: "
                    + ", ".join(f"{reason} {count}" for reason, count in sorted(pipeline.bus.rejected.items())),
                    AGENT_SOURCE,
                ),
                station_recorder,
                view,
            )
        summary.policy_steps = station.steps.next_step
        summary.final_modes = {name: mode.value for name, mode in zip(station.names, station.modes)}
        summary.events = view.events
        summary.start_ns = station.schedule.start_ns if station.schedule else 0
        summary.radio_lines = monitor.summary_lines() if monitor is not None else []
        outcome.signals = [s.name for s in signals.received]
    if record:
        summary.recorder_stats = recorder.stats()
        summary.log_path = log_path
    summary.duration_s = time.monotonic() - started
    return summary
