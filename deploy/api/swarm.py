"""`from cfswarm import Swarm`: a Python script flies the swarm through the ground station (docs/script-api.md).

    with Swarm.open("deploy/configs/dry_run_a3t3o2.toml", dry_run=True) as swarm:
        swarm.takeoff(0.5, duration=2)
        swarm.vehicles["cf1"].go_to(0.5, 0.0)
        swarm.sleep(3)
        swarm.land()

Nothing here sends to a vehicle. `open` sets up what `cfswarm fly` (or `dry-run`) sets up: the stop
signals' handler, the virtual lab for a dry run, the mocap and the links. `takeoff` runs the station's
own flight (`deploy/station/runner.py` `fly`: preflight, takeoff, the tick loop with the safety layer, the
recorder) on a thread, with a ScriptPolicy as its policy: the script's commands become that policy's
actions at each policy step, and each call is an event in the flight log.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from pathlib import Path
from typing import Callable

from cfswarm.deploy.station.script_policy import ScriptCommands, ScriptPolicy, script_policy
from cfswarm.deploy.commands._flight import mocap_and_vehicles, summarise
from cfswarm.deploy.config import ConfigError, FlightConfig, config_to_dict, load_config, parse_config
from cfswarm.deploy.operator import Operator, OperatorCall, OperatorCalls
from cfswarm.deploy.recording.live import LiveViewOptions
from cfswarm.deploy.recording.messages import ScriptCommand, ScriptCommandKind
from cfswarm.deploy.station.exit_codes import ExitCode
from cfswarm.deploy.station.loop import TickOutput
from cfswarm.deploy.station.phases import AgentMode
from cfswarm.deploy.station.runner import FlightSummary, OperatorSignals, fly
from cfswarm.policy.env import EnvConfig

SCRIPT_SOURCE = "script"  # the source of the events a script's calls become
TAKEOFF_MARGIN_S = 30.0  # connect, preflight and the takeoff itself must be done within the takeoff's duration + this
LAND_MARGIN_S = 30.0
POLL_S = 0.02

Position = tuple[float, float]


class FlightEnded(RuntimeError):
    """The flight ended before the script did (the safety layer, a stop signal, the time limit): the message
    says how; `code` is its exit status."""

    def __init__(self, message: str, code: ExitCode):
        super().__init__(message)
        self.code = code


def run_script(main: Callable[[], int]) -> int:
    """A script's exit status: its `main`'s, or, when the flight ended before the script did (FlightEnded),
    the flight's, with how it ended printed instead of a traceback. `raise SystemExit(run_script(main))`."""
    try:
        return main()
    except FlightEnded as ended:
        print(f"the flight ended before the script did: {ended}", file=sys.stderr)
        return int(ended.code)


class Vehicle:
    """One vehicle of the swarm, by its configured name. Positions are lab metres (x, y) at the flight's
    altitude; velocities lab m/s. Each call replaces the vehicle's previous command."""

    def __init__(self, swarm: Swarm, index: int, name: str, commands: ScriptCommands, calls: OperatorCalls) -> None:
        self._swarm = swarm
        self.index = index
        self.name = name
        self._commands = commands
        self._calls = calls

    def _set(self, command: ScriptCommand, text: str) -> None:
        previous = self._commands.set(self.index, command)
        streaming = command.kind in (ScriptCommandKind.VELOCITY, ScriptCommandKind.POSITION)
        if not streaming or previous.kind is not command.kind:  # a stream's samples are not each an event
            self._calls.push(OperatorCall(f"{self.name}: {text}", SCRIPT_SOURCE))

    def go_to(self, x: float, y: float) -> None:
        """Fly to (x, y) and hover there, steering around the others and the obstacles."""
        self._set(ScriptCommand(ScriptCommandKind.GO_TO, (float(x), float(y))), f"go_to({x:.3f}, {y:.3f})")

    def velocity(self, vx: float, vy: float) -> None:
        """Stream a velocity (held until the next command); only a change of the kind of command is logged."""
        self._set(ScriptCommand(ScriptCommandKind.VELOCITY, velocity_mps=(float(vx), float(vy))), "velocity streaming")

    def position(self, x: float, y: float, vx: float = 0.0, vy: float = 0.0) -> None:
        """Stream a position with its feed-forward velocity (a trajectory sample); only a change of the kind
        of command is logged."""
        self._set(
            ScriptCommand(ScriptCommandKind.POSITION, (float(x), float(y)), (float(vx), float(vy))),
            "position streaming",
        )

    def hover(self) -> None:
        """Stop where it is."""
        self._set(ScriptCommand(), "hover")

    @property
    def pose(self) -> tuple[float, float, float] | None:
        """Its latest tracked position (lab metres), or None while the mocap does not track it."""
        return self._swarm.poses()[self.name]


class Swarm:
    """The vehicles of one configuration, flown by a script through the station. Use `Swarm.open` in a
    `with` block: leaving it lands whatever still flies and closes the links (also on an exception)."""

    def __init__(
        self,
        cfg: FlightConfig,
        *,
        dry_run: bool,
        log: Path | None,
        live: LiveViewOptions | None,
        config_text: str | None,
        name: str,
    ) -> None:
        self.cfg = cfg
        self.dry_run = dry_run
        self.log_path = log
        self.live = live
        self.name = name
        self._config_text = config_text
        self._commands = ScriptCommands(len(cfg.vehicles))
        self._calls = OperatorCalls()
        self.vehicles = {
            v.name: Vehicle(self, i, v.name, self._commands, self._calls) for i, v in enumerate(cfg.vehicles)
        }
        self._stack = contextlib.ExitStack()
        self._thread: threading.Thread | None = None
        self._airborne = threading.Event()
        self._cancelled = threading.Event()  # the script ended before the takeoff: nothing may take off
        self._latest: TickOutput | None = None
        self.summary: FlightSummary | None = None
        self._error: BaseException | None = None

    @classmethod
    def open(
        cls,
        config: str | Path | FlightConfig,
        *,
        dry_run: bool = True,
        log: str | Path | None = None,
        live: LiveViewOptions | None = None,
        name: str = "script",
    ) -> Swarm:
        """The swarm of `config` (a TOML path or a FlightConfig). `dry_run`: fly the virtual lab (real cflib
        and mocap clients on loopback) instead of the configured lab. `log`: the flight log's path (default
        <logging.folder>/<UTC time>-<name>.mcap); `live`: also serve it to Foxglove live. ConfigError names
        every problem of the configuration."""
        text = None
        if not isinstance(config, FlightConfig):
            config, text = load_config(config), Path(config).read_text()  # load_config checks the file first
        if config.distribution.mode != "in-process":  # the agents' processes would fly their policy, not the script
            raise ConfigError(
                "Swarm.open",
                [
                    f"distribution.mode = {config.distribution.mode!r}: a script flies "
                    'through the station\'s own policy step; set it to "in-process"'
                ],
            )
        return cls(
            config, dry_run=dry_run, log=Path(log) if log is not None else None, live=live, config_text=text, name=name
        )

    def __enter__(self) -> Swarm:
        from cfswarm.deploy.station.virtual_lab import VirtualLab

        try:
            self._signals = self._stack.enter_context(OperatorSignals())
            if self.dry_run:
                self.cfg = self._stack.enter_context(VirtualLab(self.cfg)).cfg
            self._source, self._swarm = self._stack.enter_context(mocap_and_vehicles(self.cfg))
        except BaseException:
            self._stack.close()
            raise
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        try:
            if self._thread is not None and self._thread.is_alive():
                self._cancelled.set()  # still in preflight: the go/no-go answers no
                # A script that ends its block flying has finished its flight; one that raised aborts it.
                if exc_type is None:
                    self._calls.push(OperatorCall("script ended while flying: finish", SCRIPT_SOURCE, Operator.FINISH))
                else:
                    self._calls.push(
                        OperatorCall(
                            f"script raised {exc_type.__name__} while flying: land all",
                            SCRIPT_SOURCE,
                            Operator.LAND_ALL,
                        )
                    )
                self._thread.join(self.cfg.mission.land_duration_s + LAND_MARGIN_S)
        finally:
            self._stack.close()

    # -- the flight ------------------------------------------------------------------------------------
    def takeoff(self, height: float, duration: float = 2.5) -> None:
        """Preflight, then every vehicle takes off to `height` m in `duration` s; returns once none is still
        on its way up and at least one flies the mission. FlightEnded when the preflight refused or none got
        up. The configuration's mission.duration_s is the script's time limit from here: the station lands
        everyone after it."""
        if self._thread is not None:
            raise RuntimeError("takeoff: the swarm has taken off already (one flight per Swarm.open)")
        data = config_to_dict(self.cfg)
        data["workspace"]["altitude_m"] = height
        data["mission"]["takeoff_duration_s"] = duration
        cfg = parse_config(data, f"takeoff({height}, duration={duration})")  # ConfigError: out of the geofence...
        policy, environment = script_policy(cfg, self._commands)
        self._calls.push(OperatorCall(f"takeoff({height:g}, duration={duration:g})", SCRIPT_SOURCE))
        self._thread = threading.Thread(
            target=self._fly, args=(cfg, policy, environment), name="cfswarm-script-flight", daemon=True
        )
        self._thread.start()
        deadline = time.monotonic() + duration + TAKEOFF_MARGIN_S
        while not self._airborne.wait(POLL_S):
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise self._ended("takeoff")

    def land(self) -> ExitCode:
        """Every vehicle lands and the flight ends as the script meant it to: COMPLETED (0) unless something else
        happened (a safety landing, a stop signal); returns once the flight has ended, with its exit status."""
        if self._thread is None:
            raise RuntimeError("land: the swarm has not taken off")
        self._calls.push(OperatorCall("land()", SCRIPT_SOURCE, Operator.FINISH))
        self._thread.join(self.cfg.mission.land_duration_s + LAND_MARGIN_S)
        return self.exit_code

    def sleep(self, seconds: float) -> None:
        """Wait `seconds` while the station flies; FlightEnded if the flight ends meanwhile (no vehicle is
        left in the mission)."""
        end = time.monotonic() + seconds
        while (remaining := end - time.monotonic()) > 0:
            if self._thread is None or not self._flying():
                raise self._ended("sleep")
            time.sleep(min(POLL_S, remaining))

    def poses(self) -> dict[str, tuple[float, float, float] | None]:
        """Each vehicle's latest tracked position (lab metres), None where the mocap does not track it."""
        latest = self._latest
        if latest is None:
            return {name: None for name in self.vehicles}
        return {
            name: (tuple(track.position) if track.tracked and track.position is not None else None)
            for name, track in latest.tracks.items()
        }

    def go_to(self, positions: dict[str, Position]) -> None:
        """Several vehicles' go_to at once."""
        for name, (x, y) in positions.items():
            self.vehicles[name].go_to(x, y)

    def hover(self) -> None:
        for vehicle in self.vehicles.values():
            vehicle.hover()

    @property
    def exit_code(self) -> ExitCode:
        """How the flight ended, as `cfswarm fly` would exit (ExitCode.ERROR while it has not)."""
        if self.summary is None:
            return ExitCode.ERROR
        return summarise(self.summary)[0]

    # -- internals ------------------------------------------------------------------------------------
    def _fly(self, cfg: FlightConfig, policy: ScriptPolicy, environment: EnvConfig) -> None:
        try:
            self.summary = fly(
                cfg,
                self._swarm,
                self._source,
                "dry-run" if self.dry_run else "fly",
                self.log_path,
                config_text=self._config_text,
                show_view=False,
                policy=(policy, environment),
                signals=self._signals,
                on_tick=self._on_tick,
                name=self.name,
                live=self.live,
                calls=self._calls,
                confirm_takeoff=lambda _report: not self._cancelled.is_set(),
                script_steps=policy.step_message,
            )
        except BaseException as error:  # noqa: BLE001 - handed to the script's thread by _ended
            self._error = error

    def _on_tick(self, output: TickOutput) -> None:
        self._latest = output
        # The takeoff is over when no vehicle is still on its way up; the script goes on with those that made
        # it (one the safety layer landed, e.g. it did not lift off, is an event and leaves the mission).
        if not any(mode in (AgentMode.GROUNDED, AgentMode.TAKING_OFF) for mode in output.modes) and any(
            mode is AgentMode.MISSION for mode in output.modes
        ):
            self._airborne.set()

    def _flying(self) -> bool:
        latest = self._latest
        return (
            self._thread is not None
            and self._thread.is_alive()
            and latest is not None
            and any(mode is AgentMode.MISSION for mode in latest.modes)
        )

    def _ended(self, during: str) -> FlightEnded:
        if self._thread is not None:
            self._thread.join(self.cfg.mission.land_duration_s + LAND_MARGIN_S)
        if self._error is not None:
            return FlightEnded(f"{during}: the station failed: {self._error}", ExitCode.ERROR)
        if self.summary is None:
            return FlightEnded(f"{during}: the flight did not end in time", ExitCode.ERROR)
        code, lines = summarise(self.summary)
        return FlightEnded(f"{during}: the flight ended: " + "\n".join(lines), code)
