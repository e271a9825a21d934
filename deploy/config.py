"""The flight configuration: one TOML file per flight, validated on load into frozen dataclasses.

Every key that carries a unit says so in its name (`half_size_m`, `max_speed_m_s`, `battery_warning_v`),
so a value is always a plain number. Everything is in the lab frame (ENU metres) except what the names
say otherwise; the workspace section maps the lab onto the policy's `[-1, 1]^2`.

Validation collects every problem before it raises, and each one names the key, the value it found and
what is allowed, so that one run of `cfswarm check` shows everything to fix.
"""

from __future__ import annotations

import dataclasses
import difflib
import ipaddress
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cfswarm.deploy.user_files import UserFileError, read_text
from cfswarm.mocap.libmotioncapture_source import CLIENT_OPTIONS

BACKENDS = ("crazyflie", "mavlink")
MOCAP_TYPES = ("vicon", "optitrack", "qualisys", "vrpn")
TARGET_MOTIONS = ("static", "linear", "circle")
BASELINE_POLICIES = ("classical", "hover", "random")
MISSION_KINDS = ("search", "hover", "waypoints", "trajectory")  # docs/lab-config.md §4, §6
RECORD_GROUPS = (
    "mocap",
    "telemetry",
    "sensor",
    "consensus",
    "maps",
    "observations",
    "actions",
    "setpoints",
    "scene",
    "events",
)
CRAZYFLIE_URI_SCHEMES = ("radio://", "udp://", "usb://", "debug://")
POSITION_MODES = ("broadcast", "unicast")
COMMAND_MODES = ("broadcast", "unicast")  # [radio.commands] mode (docs/radio-model.md §11)
RADIO_WORKER_MODES = ("in-process", "per-radio")  # docs/radio-model.md §9
LINK_RECOVERIES = ("land", "rejoin")  # what a vehicle does when its lost link comes back (docs/lab-path.md §3)
DONGLE_NAMES = ("crazyradio-pa", "crazyradio2", "crazyradio2-inline")  # docs/radio-model.md §2
MAVLINK_URL_PREFIXES = ("udp:", "udpin:", "udpout:", "tcp:", "tcpin:", "serial:", "/dev/")
MAX_VEHICLES = 64  # per ground station; each radio's load is checked on its own (docs/limits.md §1)
MAX_CONFIG_BYTES = 1 << 20  # a flight configuration is a few kB; more is the wrong file
# A landing's plan (the firmware planner's 7th-order polynomial) peaks at 35/16 of its mean speed, and the default PID
# controller descends at most 1.1 m/s; a faster plan ends with the vehicle above the floor and its motors off
# (docs/lab-path.md §6.1).
LANDING_PEAK_PER_MEAN_SPEED = 35 / 16
FIRMWARE_DESCENT_LIMIT_M_S = 1.1


class ConfigError(ValueError):
    """A flight configuration that cannot fly; `problems` lists every finding, one line each."""

    def __init__(self, source: str, problems: list[str]):
        self.source = source
        self.problems = problems
        lines = "\n".join(f"  - {p}" for p in problems)
        super().__init__(f"{source}: {len(problems)} problem(s) in the flight configuration:\n{lines}")


@dataclass(frozen=True)
class VehicleConfig:
    name: str
    uri: str
    rigid_body: str
    backend: str = "crazyflie"
    mavlink_system_id: int | None = None
    signing_key_file: str | None = None
    # udp:// only (a radio:// URI says both): the radio it shares, and the last byte of its radio address
    radio: str | None = None
    radio_id: int | None = None
    # What a lab sets per vehicle, resolved vehicle > its [vehicle_types.T] > the flight's defaults
    # (docs/lab-config.md §2); None falls back to the flight's value (FlightConfig.battery_limits, .takeoff_height_m).
    type: str | None = None
    groups: tuple[str, ...] = ()
    firmware_params: dict[str, float] = field(default_factory=dict)  # "group.name" -> value, set on connect
    battery_warning_v: float | None = None
    battery_critical_v: float | None = None
    takeoff_height_m: float | None = None
    yaw_deg: float = 0.0  # the heading it stands at before takeoff, and keeps (velocity setpoints hold yaw)
    send_orientation: bool = True  # extpose (position + quaternion) or extpos (position only) to its estimator
    waypoints_m: tuple[tuple[float, float], ...] = ()  # mission kind "waypoints": visited in order
    trajectory: str | None = None  # mission kind "trajectory": its CSV file, resolved (docs/lab-config.md §6)
    # what its firmware must offer (docs/lab-config.md §5): preflight refuses a missing deck or an older protocol
    required_decks: tuple[str, ...] = ()  # deck driver names as in the deck.* parameters, e.g. "bcLighthouse4"
    min_protocol_version: int | None = None


@dataclass(frozen=True)
class MocapConfig:
    type: str
    host: str
    # libmotioncapture takes string values only; numbers and booleans in the file are converted.
    options: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class WorkspaceConfig:
    """The square `centre_m +- half_size_m` of the lab is the policy's `[-1, 1]^2`."""

    centre_m: tuple[float, float]
    half_size_m: float
    altitude_m: float
    # Lab seconds per policy step: the policy was trained with a step of MPE_DT policy-time units.
    policy_step_s: float

    def to_policy(self, xy_m: tuple[float, float]) -> tuple[float, float]:
        return ((xy_m[0] - self.centre_m[0]) / self.half_size_m, (xy_m[1] - self.centre_m[1]) / self.half_size_m)

    def to_lab(self, xy_p: tuple[float, float]) -> tuple[float, float]:
        return (self.centre_m[0] + xy_p[0] * self.half_size_m, self.centre_m[1] + xy_p[1] * self.half_size_m)

    def contains(self, xy_m: tuple[float, float]) -> bool:
        return all(abs(xy_m[k] - self.centre_m[k]) <= self.half_size_m for k in range(2))


@dataclass(frozen=True)
class TargetConfig:
    position_m: tuple[float, float]
    amplitude: float = 1.0
    motion: str = "static"
    velocity_m_s: tuple[float, float] = (0.0, 0.0)  # motion "linear": reflects off the workspace edges
    radius_m: float = 0.0  # motion "circle": about position_m
    period_s: float = 0.0  # motion "circle"


@dataclass(frozen=True)
class ObstacleConfig:
    position_m: tuple[float, float]
    radius_m: float = 0.2


@dataclass(frozen=True)
class MissionConfig:
    targets: tuple[TargetConfig, ...]
    obstacles: tuple[ObstacleConfig, ...] = ()
    d_comm_m: float = 4.0
    policy: str = "classical"
    duration_s: float = 20.0
    sigma_n: float = 0.1
    seed: int = 0
    consensus_rounds: int = 1
    takeoff_duration_s: float = 2.5
    land_duration_s: float = 2.5
    setpoint_rate_hz: float = 20.0
    kind: str = "search"  # MISSION_KINDS: the paper's search, a hover in place, or each vehicle's waypoints
    groups: tuple[str, ...] = ()  # fly only the vehicles of these groups; () all enabled ones

    @property
    def baseline(self) -> bool:
        return self.policy in BASELINE_POLICIES


@dataclass(frozen=True)
class SafetyConfig:
    geofence_min_m: tuple[float, float, float]
    geofence_max_m: tuple[float, float, float]
    min_separation_m: float = 0.3
    max_speed_m_s: float = 0.5
    max_accel_m_s2: float = 1.0
    # Crazyswarm2's levels; why, and what they cost a long mission: docs/flight-operations.md §4
    battery_warning_v: float = 3.8
    battery_critical_v: float = 3.7
    mocap_stale_s: float = 0.25
    link_timeout_s: float = 0.5
    estimator_tolerance_m: float = 0.1
    # preflight: each mocap body's yaw against its vehicle's yaw_deg, and the onboard yaw against the mocap's
    yaw_tolerance_deg: float = 15.0
    # A lost link (docs/lab-path.md §3): when it comes back the vehicle lands ("land") or flies on
    # ("rejoin"); one still unheard after link_give_up_s is dropped for good.
    link_recovery: str = "land"
    link_give_up_s: float = 5.0
    # Arm the firmware's emergency-stop watchdog (docs/lab-path.md §2-3): a dead ground station then stops
    # every Crazyflie within about 2 s, but so does any link dropout of 1 s, and every Crazyflie is left
    # locked (to be rebooted) after the flight. Off, the firmware's commander watchdog still levels a
    # streaming Crazyflie out after 0.5 s without setpoints and stops it after 2 s.
    estop_watchdog: bool = False

    def inside_geofence(self, xyz: tuple[float, float, float]) -> bool:
        return all(self.geofence_min_m[k] <= xyz[k] <= self.geofence_max_m[k] for k in range(3))


@dataclass(frozen=True)
class LoggingConfig:
    folder: str = "logs"
    record: tuple[str, ...] = RECORD_GROUPS
    # Land-all and e-stop-all from Foxglove through a live view on another address than loopback
    # (docs/live-view.md §4); on loopback they are always offered.
    remote_foxglove_actions: bool = False


@dataclass(frozen=True)
class CommandsConfig:
    """[radio.commands]: how takeoff, land, stop and the e-stop keep-alive of every Crazyflie of a radio go out
    (docs/radio-model.md §11): "unicast", one link at a time, or "broadcast", one packet for the radio, sent
    `repeats` times `interval_ms` apart (Crazyswarm2's 15 and 1 ms)."""

    mode: str = "unicast"
    repeats: int = 15
    interval_ms: float = 1.0


@dataclass(frozen=True)
class RadioConfig:
    """How the Crazyflies' radios are used and what each can carry (docs/radio-model.md)."""

    positions: str = "unicast"  # "broadcast": packed positions, once per frame per radio (§5)
    dongle: str = "crazyradio-pa"
    packets_per_s: float | None = None  # overrides the dongle's figure
    address_switch_ms: float | None = None  # overrides the dongle's figure
    retry_fraction: float = 0.0
    max_load: float = 0.8  # check refuses a radio expected above this share of its budget
    mocap_rate_hz: float = 100.0  # the rate poses are forwarded at, for the load estimate
    # The pose log block of each Crazyflie: 10 Hz with the 10 Hz status block and cflib's 10 Hz ping stays
    # within what a Crazyflie's own uplink acknowledges at a 20 Hz setpoint rate (docs/radio-model.md §7).
    telemetry_hz: float = 10.0
    broadcast: dict[str, str] = field(default_factory=dict)  # udp radio name -> its udp:// broadcast address
    # "per-radio": each dongle's cflib links in a worker process of their own (docs/radio-model.md §9), the default
    # since they measured better at every swarm size tried; "in-process": all links in the station's process
    workers: str = "per-radio"
    commands: CommandsConfig = CommandsConfig()  # all-vehicle commands: unicast or broadcast (§11)


DISTRIBUTION_MODES = ("in-process", "zenoh")


@dataclass(frozen=True)
class DistributionConfig:
    """[distribution]: where the agents' GP nodes and policy copies run (docs/distribution.md §5)."""

    mode: str = "in-process"  # or "zenoh": one `cfswarm agent` process per vehicle
    key_file: str | None = (
        None  # the flight key (`write_flight_key`), required for zenoh; beside the config if relative
    )
    station: str = "tcp/127.0.0.1:7450"  # where the station listens; every agent connects to it
    listen: str = "tcp/127.0.0.1:0"  # where an agent of this host listens (port 0: any), its neighbours connect there
    prefix: str | None = None  # key-expression prefix; default cfswarm/<config name>
    round_deadline_s: float = 0.05  # a consensus round waits this long for the neighbours' states
    reply_deadline_s: float = 0.5  # the station waits this long past the rounds for the agents' actions
    # `cfswarm dry-run --distributed` groups the vehicles, in order, into teams of this many per agent process
    agents_per_process: int = 1


@dataclass(frozen=True)
class FlightConfig:
    vehicles: tuple[VehicleConfig, ...]
    mocap: MocapConfig
    workspace: WorkspaceConfig
    mission: MissionConfig
    safety: SafetyConfig
    logging: LoggingConfig = LoggingConfig()
    name: str = "flight"
    radio: RadioConfig = RadioConfig()
    # [vehicle_types.NAME] as read (its vehicles already carry what they inherit; kept so a logged config reads back)
    vehicle_types: dict[str, dict] = field(default_factory=dict)
    distribution: DistributionConfig = DistributionConfig()

    @property
    def policy_steps(self) -> int:
        return max(1, round(self.mission.duration_s / self.workspace.policy_step_s))

    def records(self, group: str) -> bool:
        return group in self.logging.record

    def battery_limits(self, vehicle: VehicleConfig) -> tuple[float, float]:
        """(warning, critical) volts of this vehicle: its own or its type's, else the flight's."""
        return (
            self.safety.battery_warning_v if vehicle.battery_warning_v is None else vehicle.battery_warning_v,
            self.safety.battery_critical_v if vehicle.battery_critical_v is None else vehicle.battery_critical_v,
        )

    def takeoff_height_m(self, vehicle: VehicleConfig) -> float:
        """The altitude this vehicle takes off to and flies the mission at."""
        return self.workspace.altitude_m if vehicle.takeoff_height_m is None else vehicle.takeoff_height_m


# ---------------------------------------------------------------------------------------------------
# Reading and checking tables


_MISSING = object()
_UNIT_WORDS = {"m": "metres", "s": "seconds", "v": "volts", "m_s": "m/s", "m_s2": "m/s^2", "hz": "Hz"}


def _unit_of(key: str) -> str:
    for suffix in sorted(_UNIT_WORDS, key=len, reverse=True):
        if key.endswith("_" + suffix):
            return _UNIT_WORDS[suffix]
    return ""


def _allowed_range(low: float, high: float, low_open: bool, unit: str) -> str:
    """'a number in [0, 10] metres', or without the infinite ends (TOML's inf is never allowed)."""
    if low == -math.inf and high == math.inf:
        return "a finite number" + (f" ({unit})" if unit else "")
    if high == math.inf:
        allowed = f"a finite number {'>' if low_open else '>='} {low:g}"
    elif low == -math.inf:
        allowed = f"a finite number <= {high:g}"
    else:
        allowed = f"a number in {'(' if low_open else '['}{low:g}, {high:g}]"
    return allowed + (f" {unit}" if unit else "")


class _Table:
    """One TOML table: typed getters that record a problem (and return None) instead of raising."""

    def __init__(self, data: Any, path: str, problems: list[str]):
        self.path = path
        self.problems = problems
        self.ok = isinstance(data, dict)
        if not self.ok:
            self.problem(path, data, "a table")
        self.data = data if self.ok else {}
        self._used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def problem(self, key: str, value: Any, allowed: str) -> None:
        shown = "missing" if value is _MISSING else f"= {value!r}"
        self.problems.append(f"{key} {shown}: expected {allowed}")

    def _get(self, name: str, default: Any) -> Any:
        self._used.add(name)
        value = self.data.get(name, _MISSING)
        if value is _MISSING and default is _MISSING:
            self.problem(self.key(name), value, "a value (this key is required)")
        return value

    def number(
        self, name: str, default: Any = _MISSING, low: float = -math.inf, high: float = math.inf, low_open: bool = False
    ) -> float | None:
        value = self._get(name, default)
        if value is _MISSING:
            return default if default is not _MISSING else None
        number = self._as_number(name, value, low, high, low_open)
        return number

    def _as_number(
        self, key_name: str, value: Any, low: float, high: float, low_open: bool, shown_key: str | None = None
    ) -> float | None:
        shown_key = shown_key or self.key(key_name)
        unit = _unit_of(key_name)
        allowed = _allowed_range(low, high, low_open, unit)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            hint = (
                f" (the unit, {unit}, is in the key's name: write a plain number)"
                if isinstance(value, str) and unit
                else ""
            )
            self.problem(shown_key, value, allowed + hint)
            return None
        value = float(value)
        if not math.isfinite(value) or value < low or value > high or (low_open and value == low):
            self.problem(shown_key, value, allowed)
            return None
        return value

    def integer(self, name: str, default: Any = _MISSING, low: int = 0, high: int = 2**63 - 1) -> int | None:
        value = self._get(name, default)
        if value is _MISSING:
            return default if default is not _MISSING else None
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
            self.problem(self.key(name), value, f"an integer in [{low}, {high}]")
            return None
        return value

    def string(self, name: str, default: Any = _MISSING, choices: tuple[str, ...] | None = None) -> str | None:
        value = self._get(name, default)
        if value is _MISSING:
            return default if default is not _MISSING else None
        if not isinstance(value, str) or not value or (choices and value not in choices):
            self.problem(self.key(name), value, f"one of {', '.join(choices)}" if choices else "a non-empty string")
            return None
        return value

    def vector(
        self, name: str, length: int, default: Any = _MISSING, low: float = -math.inf, high: float = math.inf
    ) -> tuple[float, ...] | None:
        value = self._get(name, default)
        if value is _MISSING:
            return default if default is not _MISSING else None
        unit = _unit_of(name)
        if not isinstance(value, list) or len(value) != length:
            self.problem(self.key(name), value, f"a list of {length} numbers" + (f" in {unit}" if unit else ""))
            return None
        numbers = [self._as_number(name, v, low, high, False, f"{self.key(name)}[{k}]") for k, v in enumerate(value)]
        return None if any(n is None for n in numbers) else tuple(numbers)

    def table(self, name: str, required: bool = True) -> "_Table":
        value = self._get(name, _MISSING if required else {})
        return _Table({} if value is _MISSING else value, self.key(name), self.problems)

    def tables(self, name: str, required: bool = True) -> list["_Table"]:
        value = self._get(name, _MISSING if required else [])
        if value is _MISSING:
            return []
        if not isinstance(value, list):
            self.problem(self.key(name), value, f"an array of tables ([[{self.key(name)}]])")
            return []
        return [_Table(item, f"{self.key(name)}[{k}]", self.problems) for k, item in enumerate(value)]

    def boolean(self, name: str, default: Any = _MISSING) -> bool | None:
        value = self._get(name, default)
        if value is _MISSING:
            return default if default is not _MISSING else None
        if not isinstance(value, bool):
            self.problem(self.key(name), value, "true or false")
            return None
        return value

    def names(self, name: str) -> tuple[str, ...] | None:
        value = self._get(name, ())
        if value is _MISSING:
            return ()
        if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
            self.problem(self.key(name), value, 'a list of names, e.g. ["a", "b"]')
            return None
        return tuple(value)

    def firmware_params(self, name: str = "firmware_params") -> dict[str, float] | None:
        """Crazyswarm2's layout (`group.name = value`, or a table per group) flattened to "group.name" -> value."""
        raw = self._get(name, {})
        if raw is _MISSING:
            return {}
        if not isinstance(raw, dict):
            self.problem(self.key(name), raw, "a table of firmware parameters, e.g. { stabilizer.controller = 2 }")
            return None
        flat, ok = {}, True
        for group, value in raw.items():
            items = [(f"{group}.{n}", v) for n, v in value.items()] if isinstance(value, dict) else [(group, value)]
            for full, v in items:
                shown = f"{self.key(name)}.{full}"
                if full.count(".") != 1 or not all(full.split(".")):
                    self.problem(shown, v, "a parameter named group.name, e.g. stabilizer.controller = 2")
                    ok = False
                elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    self.problem(shown, v, "a finite number (the parameter's value)")
                    ok = False
                else:
                    flat[full] = v
        return flat if ok else None

    def raw(self, name: str, default: Any) -> Any:
        value = self._get(name, default)
        return default if value is _MISSING else value

    def done(self) -> None:
        """Unknown keys are problems: a typo must not silently fall back to a default."""
        for name in self.data:
            if name not in self._used:
                close = difflib.get_close_matches(name, self._used, n=1)
                hint = f"did you mean {close[0]!r}?" if close else f"known keys: {', '.join(sorted(self._used))}"
                self.problems.append(f"{self.key(name)}: unknown key ({hint})")


# ---------------------------------------------------------------------------------------------------
# Sections


def _vehicle_type(t: _Table) -> dict | None:
    """One [vehicle_types.NAME] table: what its vehicles inherit unless they set it themselves."""
    values = dict(
        battery_warning_v=t.number("battery_warning_v", default=None, low=2.5, high=30.0),
        battery_critical_v=t.number("battery_critical_v", default=None, low=2.5, high=30.0),
        send_orientation=t.boolean("send_orientation", default=None),
        firmware_params=t.firmware_params(),
        required_decks=t.names("required_decks"),
        min_protocol_version=t.integer("min_protocol_version", default=None, low=0, high=255),
    )
    t.done()
    if values["required_decks"] is None:
        return None
    if values["firmware_params"] is None:
        return None
    return {k: v for k, v in values.items() if v is not None}


def _lab_fields(t: _Table, types: dict[str, dict]) -> dict | None:
    """The lab's per-vehicle keys, each from the vehicle's table, else its type's (docs/lab-config.md §2)."""
    type_name = t.string("type", default=None)
    inherited = {}
    if type_name is not None:
        if type_name in types:
            inherited = types[type_name] or {}  # a broken type reports its own problems
        else:
            t.problem(t.key("type"), type_name, f"one of the [vehicle_types.*] tables ({', '.join(types) or 'none'})")
    own = dict(
        battery_warning_v=t.number("battery_warning_v", default=None, low=2.5, high=30.0),
        battery_critical_v=t.number("battery_critical_v", default=None, low=2.5, high=30.0),
        send_orientation=t.boolean("send_orientation", default=None),
        required_decks=t.names("required_decks") if "required_decks" in t.data else None,
        min_protocol_version=t.integer("min_protocol_version", default=None, low=0, high=255),
    )
    fields: dict = {k: (inherited.get(k) if k not in t.data else v) for k, v in own.items()}
    fields["required_decks"] = tuple(fields["required_decks"] or ())
    if fields["send_orientation"] is None:
        fields["send_orientation"] = True
    params = t.firmware_params()
    fields["firmware_params"] = None if params is None else {**inherited.get("firmware_params", {}), **params}
    fields["type"] = type_name
    fields["groups"] = t.names("groups")
    fields["takeoff_height_m"] = t.number("takeoff_height_m", default=None, low=0.1, high=10.0)
    fields["yaw_deg"] = t.number("yaw_deg", default=0.0, low=-180.0, high=180.0)
    waypoints = t.raw("waypoints_m", [])
    if not isinstance(waypoints, list) or not all(
        isinstance(p, list)
        and len(p) == 2
        and all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in p)
        for p in waypoints
    ):
        t.problem(t.key("waypoints_m"), waypoints, "a list of [x, y] lab positions in metres, e.g. [[0, 0], [1, 0.5]]")
        fields["waypoints_m"] = None
    else:
        fields["waypoints_m"] = tuple((float(p[0]), float(p[1])) for p in waypoints)
    bad = [k for k in ("firmware_params", "groups", "yaw_deg", "waypoints_m") if fields[k] is None]
    bad += [k for k in own if k in t.data and own[k] is None]
    return None if bad or (type_name is not None and type_name not in types) else fields


def _vehicle(t: _Table, base_dir: Path, types: dict[str, dict]) -> tuple[VehicleConfig | None, bool]:
    """The vehicle of one [[vehicles]] table, and whether it is enabled (a disabled one is checked, not flown)."""
    enabled = t.boolean("enabled", default=True)
    lab = _lab_fields(t, types)
    name = t.string("name")
    uri = t.string("uri")
    rigid_body = t.string("rigid_body", default=name)
    backend = t.string("backend", default="crazyflie", choices=BACKENDS)
    system_id = t.integer("mavlink_system_id", default=None, low=1, high=255)
    key_file = t.string("signing_key_file", default=None)
    radio = t.string("radio", default=None)
    radio_id = t.integer("radio_id", default=None, low=0, high=255)
    trajectory = t.string("trajectory", default=None)
    t.done()
    if (radio is not None or radio_id is not None) and uri and not uri.startswith("udp://"):
        t.problems.append(
            f"{t.key('radio')}, {t.key('radio_id')}: only for udp:// URIs (a radio:// URI names "
            "its radio and address itself); remove them"
        )
    if uri and backend == "crazyflie" and not uri.startswith(CRAZYFLIE_URI_SCHEMES):
        t.problem(t.key("uri"), uri, f"a cflib URI starting with one of {', '.join(CRAZYFLIE_URI_SCHEMES)}")
    if backend == "mavlink":
        if uri and not uri.startswith(MAVLINK_URL_PREFIXES):
            t.problem(t.key("uri"), uri, f"a pymavlink URL starting with one of {', '.join(MAVLINK_URL_PREFIXES)}")
        if system_id is None and "mavlink_system_id" not in t.data:
            t.problem(t.key("mavlink_system_id"), _MISSING, "the vehicle's MAVLink system id (1-255)")
    elif system_id is not None or key_file is not None:
        t.problems.append(
            f'{t.key("backend")} = {backend!r}: mavlink_system_id and signing_key_file need backend = "mavlink"'
        )
    if key_file is not None:
        resolved = (base_dir / key_file).resolve()
        if not resolved.is_file():
            t.problem(t.key("signing_key_file"), key_file, f"an existing file (looked for {resolved})")
        key_file = str(resolved)
    if trajectory is not None:
        from cfswarm.deploy.trajectory_file import TrajectoryFileError, load_trajectory

        trajectory = str((base_dir / trajectory).resolve())
        try:
            load_trajectory(trajectory)
        except TrajectoryFileError as error:
            t.problems.append(f"{t.key('trajectory')}: {error}")
    if None in (name, uri, rigid_body, backend, lab):
        return None, bool(enabled)
    return (
        VehicleConfig(
            name, uri, rigid_body, backend, system_id, key_file, radio, radio_id, **lab, trajectory=trajectory
        ),
        bool(enabled),
    )


def _mocap(t: _Table) -> MocapConfig | None:
    kind = t.string("type", choices=MOCAP_TYPES)
    host = t.string("host")
    options_table = t.raw("options", {})
    t.done()
    options: dict[str, str] = {}
    if not isinstance(options_table, dict):
        t.problem(t.key("options"), options_table, "a table of name = value options for libmotioncapture")
    else:
        for name, value in options_table.items():
            if isinstance(value, (dict, list)):
                t.problem(f"{t.key('options')}.{name}", value, "a string, number or boolean")
            else:
                options[name] = str(value).lower() if isinstance(value, bool) else str(value)
    if kind is not None:
        allowed = CLIENT_OPTIONS.get(kind, frozenset())
        for name in sorted(set(options) - allowed):
            t.problems.append(
                f"{t.key('options')}.{name}: libmotioncapture's {kind} client has no such option "
                f"(it reads {', '.join(sorted(allowed)) or 'none'}; the host is mocap.host)"
            )
    if kind == "optitrack" and host:
        # libmotioncapture passes the host to boost make_address, which accepts only IP literals.
        try:
            ipaddress.ip_address(host)
        except ValueError:
            t.problem(t.key("host"), host, "an IP address for optitrack (libmotioncapture does not resolve names)")
    if kind is None or host is None:
        return None
    return MocapConfig(kind, host, options)


def _workspace(t: _Table) -> WorkspaceConfig | None:
    centre = t.vector("centre_m", 2, default=(0.0, 0.0))
    half = t.number("half_size_m", low=0.0, high=50.0, low_open=True)
    altitude = t.number("altitude_m", low=0.0, high=10.0, low_open=True)
    step = t.number("policy_step_s", low=0.01, high=5.0)
    t.done()
    if None in (centre, half, altitude, step):
        return None
    return WorkspaceConfig(centre, half, altitude, step)


def _target(t: _Table) -> TargetConfig | None:
    position = t.vector("position_m", 2)
    amplitude = t.number("amplitude", default=1.0, low=0.0, high=100.0, low_open=True)
    motion = t.string("motion", default="static", choices=TARGET_MOTIONS)
    velocity = t.vector("velocity_m_s", 2, default=(0.0, 0.0), low=-5.0, high=5.0)
    radius = t.number("radius_m", default=0.0, low=0.0, high=50.0)
    period = t.number("period_s", default=0.0, low=0.0, high=1e5)
    t.done()
    if motion == "circle" and (not radius or not period):
        t.problems.append(f"{t.key('motion')} = 'circle': needs radius_m > 0 and period_s > 0")
    if motion == "linear" and velocity == (0.0, 0.0):
        t.problems.append(f"{t.key('motion')} = 'linear': needs a non-zero velocity_m_s")
    if None in (position, amplitude, motion, velocity, radius, period):
        return None
    return TargetConfig(position, amplitude, motion, velocity, radius, period)


def _obstacle(t: _Table) -> ObstacleConfig | None:
    position = t.vector("position_m", 2)
    radius = t.number("radius_m", default=0.2, low=0.0, high=50.0, low_open=True)
    t.done()
    return None if None in (position, radius) else ObstacleConfig(position, radius)


def _mission(t: _Table, base_dir: Path) -> MissionConfig | None:
    targets = [_target(x) for x in t.tables("targets")]
    if "targets" in t.data and not targets:
        t.problem(t.key("targets"), [], "at least one [[mission.targets]]")
    obstacles = [_obstacle(x) for x in t.tables("obstacles", required=False)]
    values = dict(
        d_comm_m=t.number("d_comm_m", default=4.0, low=0.0, high=1e4, low_open=True),
        policy=t.string("policy", default="classical"),
        duration_s=t.number("duration_s", default=20.0, low=0.0, high=3600.0, low_open=True),
        sigma_n=t.number("sigma_n", default=0.1, low=0.0, high=10.0, low_open=True),
        seed=t.integer("seed", default=0, low=0, high=2**63 - 1),
        consensus_rounds=t.integer("consensus_rounds", default=1, low=1, high=100),
        takeoff_duration_s=t.number("takeoff_duration_s", default=2.5, low=0.5, high=30.0),
        land_duration_s=t.number("land_duration_s", default=2.5, low=0.5, high=30.0),
        # The firmware levels a Crazyflie whose setpoints are 500 ms old; 20 Hz keeps a wide margin.
        setpoint_rate_hz=t.number("setpoint_rate_hz", default=20.0, low=20.0, high=200.0),
        kind=t.string("kind", default="search", choices=MISSION_KINDS),
        groups=t.names("groups"),
    )
    t.done()
    if values["kind"] not in (None, "search") and values["policy"] not in (None, "classical"):
        t.problems.append(
            f"{t.key('policy')} = {values['policy']!r}: a policy flies mission.kind = 'search' only; "
            f"kind {values['kind']!r} flies itself (docs/lab-config.md §4): remove mission.policy"
        )
    if values["policy"] is not None and values["policy"] not in BASELINE_POLICIES:
        # An exported policy file, relative to the configuration's folder (its loader checks the rest).
        resolved = (base_dir / values["policy"]).resolve()
        if not (resolved.exists() or resolved.with_suffix(".json").exists()):
            t.problem(
                t.key("policy"),
                values["policy"],
                f"one of {', '.join(BASELINE_POLICIES)} or an exported policy file (looked for {resolved})",
            )
        values["policy"] = str(resolved)
    if None in targets or None in obstacles or None in values.values():
        return None
    return MissionConfig(tuple(targets), tuple(obstacles), **values)


def _safety(t: _Table) -> SafetyConfig | None:
    values = dict(
        geofence_min_m=t.vector("geofence_min_m", 3),
        geofence_max_m=t.vector("geofence_max_m", 3),
        min_separation_m=t.number("min_separation_m", default=0.3, low=0.0, high=10.0),
        max_speed_m_s=t.number("max_speed_m_s", default=0.5, low=0.0, high=5.0, low_open=True),
        max_accel_m_s2=t.number("max_accel_m_s2", default=1.0, low=0.0, high=20.0, low_open=True),
        battery_warning_v=t.number("battery_warning_v", default=SafetyConfig.battery_warning_v, low=2.5, high=30.0),
        battery_critical_v=t.number("battery_critical_v", default=SafetyConfig.battery_critical_v, low=2.5, high=30.0),
        mocap_stale_s=t.number("mocap_stale_s", default=0.25, low=0.01, high=5.0),
        link_timeout_s=t.number("link_timeout_s", default=0.5, low=0.05, high=10.0),
        estimator_tolerance_m=t.number("estimator_tolerance_m", default=0.1, low=0.0, high=2.0, low_open=True),
        yaw_tolerance_deg=t.number("yaw_tolerance_deg", default=15.0, low=1.0, high=90.0),
        link_recovery=t.string("link_recovery", default="land", choices=LINK_RECOVERIES),
        link_give_up_s=t.number("link_give_up_s", default=5.0, low=0.1, high=60.0),
        estop_watchdog=t.boolean("estop_watchdog", default=False),
    )
    t.done()
    if None in values.values():
        return None
    return SafetyConfig(**values)


def _logging(t: _Table) -> LoggingConfig | None:
    folder = t.string("folder", default="logs")
    record = t.raw("record", list(RECORD_GROUPS))
    remote_actions = t.boolean("remote_foxglove_actions", default=False)
    t.done()
    if not isinstance(record, list) or any(r not in RECORD_GROUPS for r in record):
        t.problem(t.key("record"), record, f"a list drawn from {', '.join(RECORD_GROUPS)}")
        return None
    if folder is None or remote_actions is None:
        return None
    return LoggingConfig(folder, tuple(record), remote_actions)


def _distribution(t: _Table, base_dir: Path) -> DistributionConfig | None:
    values = dict(
        mode=t.string("mode", default="in-process", choices=DISTRIBUTION_MODES),
        key_file=t.string("key_file", default=None),
        station=t.string("station", default="tcp/127.0.0.1:7450"),
        listen=t.string("listen", default="tcp/127.0.0.1:0"),
        prefix=t.string("prefix", default=None),
        round_deadline_s=t.number("round_deadline_s", default=0.05, low=0.001, high=10.0),
        reply_deadline_s=t.number("reply_deadline_s", default=0.5, low=0.01, high=10.0),
        agents_per_process=t.integer("agents_per_process", default=1, low=1, high=10_000),
    )
    t.done()
    if values["mode"] == "zenoh":
        try:
            from cfswarm.consensus.zenoh_transport import DistributionError, check_endpoint
        except ImportError:
            t.problems.append(
                f"{t.key('mode')} = 'zenoh' needs the eclipse-zenoh package: install cfswarm's zenoh extra (.[zenoh])"
            )
            return None
        if values["key_file"] is None:
            t.problem(
                t.key("key_file"),
                _MISSING,
                "the flight key's file with mode = 'zenoh' (cfswarm writes one: docs/distribution.md §3)",
            )
        for name, listen in (("station", True), ("listen", True)):
            try:
                check_endpoint(values[name] or "", listen)
            except DistributionError as error:
                t.problems.append(f"{t.key(name)}: {error}")
                values[name] = None
    if values["key_file"] is not None:
        values["key_file"] = str(base_dir / values["key_file"])
    required = ("mode", "station", "listen", "round_deadline_s", "reply_deadline_s", "agents_per_process")
    if any(values[k] is None for k in required):
        return None
    return DistributionConfig(**values)


def _radio(t: _Table) -> RadioConfig | None:
    values = dict(
        positions=t.string("positions", default="unicast", choices=POSITION_MODES),
        dongle=t.string("dongle", default="crazyradio-pa", choices=DONGLE_NAMES),
        packets_per_s=t.number("packets_per_s", default=None, low=1.0, high=100_000.0),
        address_switch_ms=t.number("address_switch_ms", default=None, low=0.0, high=100.0),
        retry_fraction=t.number("retry_fraction", default=0.0, low=0.0, high=0.9),
        max_load=t.number("max_load", default=0.8, low=0.0, high=1.0, low_open=True),
        mocap_rate_hz=t.number("mocap_rate_hz", default=100.0, low=1.0, high=1000.0),
        telemetry_hz=t.number("telemetry_hz", default=10.0, low=1.0, high=100.0),
        workers=t.string("workers", default=RadioConfig.workers, choices=RADIO_WORKER_MODES),
    )
    broadcast = t.raw("broadcast", {})
    commands = _commands(t.table("commands", required=False))
    t.done()
    if not isinstance(broadcast, dict) or not all(
        isinstance(v, str) and v.startswith("udp://") for v in broadcast.values()
    ):
        t.problem(t.key("broadcast"), broadcast, 'a table of radio name = "udp://HOST:PORT"')
        return None
    if None in (
        values["positions"],
        values["dongle"],
        values["retry_fraction"],
        values["max_load"],
        values["mocap_rate_hz"],
        values["telemetry_hz"],
        values["workers"],
        commands,
    ):
        return None
    return RadioConfig(**values, broadcast=dict(broadcast), commands=commands)


def _commands(t: _Table) -> CommandsConfig | None:
    values = dict(
        mode=t.string("mode", default=CommandsConfig.mode, choices=COMMAND_MODES),
        repeats=t.integer("repeats", default=CommandsConfig.repeats, low=1, high=100),
        # a burst longer than a few tens of ms would hold the radio's pose broadcasts back (docs/radio-model.md §11)
        interval_ms=t.number("interval_ms", default=CommandsConfig.interval_ms, low=0.0, high=20.0),
    )
    t.done()
    if None in values.values():
        return None
    return CommandsConfig(**values)


def _cross_checks(cfg: FlightConfig, problems: list[str]) -> None:
    """What no single key can show: collisions between vehicles, the mission against the workspace."""
    for attribute in ("name", "rigid_body", "uri"):
        seen: dict[str, int] = {}
        for k, vehicle in enumerate(cfg.vehicles):
            value = getattr(vehicle, attribute)
            if value in seen:
                problems.append(
                    f"vehicles[{k}].{attribute} = {value!r}: already used by vehicles[{seen[value]}]; "
                    f"each vehicle needs its own {attribute}"
                )
            seen.setdefault(value, k)
    if cfg.distribution.agents_per_process > len(cfg.vehicles):
        problems.append(
            f"distribution.agents_per_process = {cfg.distribution.agents_per_process}: more than the flight's "
            f"{len(cfg.vehicles)} vehicles; use at most {len(cfg.vehicles)} (then one process hosts every agent)"
        )
    ws, safety = cfg.workspace, cfg.safety
    low = (ws.centre_m[0] - ws.half_size_m, ws.centre_m[1] - ws.half_size_m)
    high = (ws.centre_m[0] + ws.half_size_m, ws.centre_m[1] + ws.half_size_m)
    box = f"x in [{low[0]:g}, {high[0]:g}], y in [{low[1]:g}, {high[1]:g}] m (workspace.centre_m +- half_size_m)"
    for kind, items in (("targets", cfg.mission.targets), ("obstacles", cfg.mission.obstacles)):
        for k, item in enumerate(items):
            if not ws.contains(item.position_m):
                problems.append(
                    f"mission.{kind}[{k}].position_m = {list(item.position_m)}: outside the workspace; expected {box}"
                )
    motions = {t.motion for t in cfg.mission.targets}
    if {"linear", "circle"} <= motions:
        problems.append(
            "mission.targets: 'linear' and 'circle' motions cannot be mixed in one mission; "
            "make the linear targets circle (or stay static), or the circling ones linear"
        )
    if any(safety.geofence_min_m[k] >= safety.geofence_max_m[k] for k in range(3)):
        problems.append(
            f"safety.geofence_min_m = {list(safety.geofence_min_m)}: must be below geofence_max_m = "
            f"{list(safety.geofence_max_m)} on every axis"
        )
    elif not (
        all(safety.geofence_min_m[k] <= low[k] and high[k] <= safety.geofence_max_m[k] for k in range(2))
        and safety.geofence_min_m[2] < ws.altitude_m < safety.geofence_max_m[2]
    ):
        problems.append(
            f"safety.geofence = {list(safety.geofence_min_m)} .. {list(safety.geofence_max_m)}: must "
            f"contain the workspace ({box}) at workspace.altitude_m = {ws.altitude_m:g}"
        )
    if safety.battery_critical_v >= safety.battery_warning_v:
        problems.append(
            f"safety.battery_critical_v = {safety.battery_critical_v:g}: must be below "
            f"battery_warning_v = {safety.battery_warning_v:g}"
        )
    _lab_cross_checks(cfg, problems)
    if len(cfg.vehicles) > 1 and safety.min_separation_m * 2 > ws.half_size_m * 2:
        problems.append(
            f"safety.min_separation_m = {safety.min_separation_m:g}: leaves no room in a "
            f"{2 * ws.half_size_m:g} m workspace"
        )


def landing_warnings(cfg: FlightConfig) -> list[str]:
    """One line per takeoff height at which the Crazyflies' landing plan descends faster than their controller
    follows (docs/lab-path.md §6.1): they would reach the floor late, or drop from above it when the plan ends."""
    by_height: dict[float, list[str]] = {}
    for v in cfg.vehicles:
        if v.backend == "crazyflie":
            by_height.setdefault(cfg.takeoff_height_m(v), []).append(v.name)
    lines = []
    for height, names in sorted(by_height.items()):
        peak = LANDING_PEAK_PER_MEAN_SPEED * height / cfg.mission.land_duration_s
        if peak > FIRMWARE_DESCENT_LIMIT_M_S:
            needed = math.ceil(LANDING_PEAK_PER_MEAN_SPEED * height / FIRMWARE_DESCENT_LIMIT_M_S * 10) / 10
            who = f"vehicle {names[0]!r}" if len(names) == 1 else f"{len(names)} vehicles ({', '.join(names)})"
            lines.append(
                f"{who}: mission.land_duration_s = {cfg.mission.land_duration_s:g} from {height:g} m plans a "
                f"{peak:.2f} m/s descent, above the {FIRMWARE_DESCENT_LIMIT_M_S:g} m/s the controller follows: "
                f"it may drop when the plan ends (docs/lab-path.md §6.1); set land_duration_s >= {needed:g}"
            )
    return lines


def _lab_cross_checks(cfg: FlightConfig, problems: list[str]) -> None:
    """Each vehicle's resolved lab settings against the flight: battery levels, heights, waypoints."""
    safety, ws = cfg.safety, cfg.workspace
    for v in cfg.vehicles:
        warning, critical = cfg.battery_limits(v)
        own_limits = (
            v.battery_warning_v is not None or v.battery_critical_v is not None
        )  # else [safety]'s, checked there
        if own_limits and critical >= warning:
            problems.append(
                f"vehicle {v.name!r}: battery_critical_v = {critical:g} must be below battery_warning_v = "
                f"{warning:g} (from the vehicle, its type or [safety])"
            )
        height = cfg.takeoff_height_m(v)
        if not safety.geofence_min_m[2] < height < safety.geofence_max_m[2]:
            problems.append(
                f"vehicle {v.name!r}: takeoff_height_m = {height:g} is outside the geofence's heights "
                f"{safety.geofence_min_m[2]:g} .. {safety.geofence_max_m[2]:g} m"
            )
        if cfg.mission.kind == "waypoints" and not v.waypoints_m:
            problems.append(f"vehicle {v.name!r}: mission.kind = 'waypoints' needs its waypoints_m = [[x, y], ...]")
        if cfg.mission.kind != "waypoints" and v.waypoints_m:
            problems.append(
                f"vehicle {v.name!r}: waypoints_m are flown only with mission.kind = 'waypoints' "
                f"(it is {cfg.mission.kind!r}); set the kind or remove them"
            )
        _trajectory_checks(cfg, v, problems)
        for k, point in enumerate(v.waypoints_m):
            if not ws.contains(point):
                problems.append(
                    f"vehicle {v.name!r}: waypoints_m[{k}] = {list(point)} is outside the workspace "
                    f"(workspace.centre_m +- half_size_m)"
                )


def _trajectory_checks(cfg: FlightConfig, v: VehicleConfig, problems: list[str]) -> None:
    """A trajectory mission's vehicle: a Crazyflie with a file whose path fits the flight (docs/lab-config.md §6);
    where it starts is known only before the upload, which samples the path against the geofence again."""
    flies = cfg.mission.kind == "trajectory"
    if not flies:
        if v.trajectory is not None:
            problems.append(
                f"vehicle {v.name!r}: a trajectory is flown only with mission.kind = 'trajectory' "
                f"(it is {cfg.mission.kind!r}); set the kind or remove it"
            )
        return
    if v.trajectory is None:
        problems.append(f"vehicle {v.name!r}: mission.kind = 'trajectory' needs its trajectory = \"FILE.csv\"")
        return
    if v.backend != "crazyflie":
        problems.append(
            f"vehicle {v.name!r}: mission.kind = 'trajectory' is flown by the Crazyflie's high-level "
            f"commander; a {v.backend} vehicle cannot fly it: disable it or choose another kind"
        )
        return
    from cfswarm.deploy.trajectory_file import TrajectoryFileError, extent_problem, load_trajectory

    try:
        trajectory = load_trajectory(v.trajectory)
    except TrajectoryFileError:
        return  # reported with the vehicle's keys
    if trajectory.duration_s > cfg.mission.duration_s:
        problems.append(
            f"vehicle {v.name!r}: its trajectory lasts {trajectory.duration_s:.2f} s, longer than "
            f"mission.duration_s = {cfg.mission.duration_s:g}: raise the duration (the landing would "
            f"cut the path short)"
        )
    problem = extent_problem(trajectory, cfg.takeoff_height_m(v), cfg.safety.geofence_min_m, cfg.safety.geofence_max_m)
    if problem is not None:
        problems.append(f"vehicle {v.name!r}: {problem}")
    # the firmware shifts the path's position to the start, never its yaw: a yaw far from the vehicle's would
    # spin it round the moment the trajectory starts
    start_yaw_deg = math.degrees(trajectory.coefficients[0, 3, 0])
    if abs((start_yaw_deg - v.yaw_deg + 180.0) % 360.0 - 180.0) > cfg.safety.yaw_tolerance_deg:
        problems.append(
            f"vehicle {v.name!r}: its trajectory starts at yaw {start_yaw_deg:.0f} deg ({v.trajectory}, "
            f"row {trajectory.rows[0]}, yaw^0), the vehicle stands at yaw_deg = {v.yaw_deg:g}: the yaw is "
            f"flown as written, so make them agree"
        )


def parse_config(data: dict, source: str = "<config>", base_dir: Path | None = None) -> FlightConfig:
    """A validated FlightConfig from a TOML document already parsed to a dict; raises ConfigError."""
    problems: list[str] = []
    root = _Table(data, "", problems)
    base_dir = base_dir or Path.cwd()
    name = root.string("name", default="flight")
    types_table = root.table("vehicle_types", required=False)
    types = {
        name: _vehicle_type(_Table(value, types_table.key(name), problems)) for name, value in types_table.data.items()
    }
    parsed = [_vehicle(t, base_dir, types) for t in root.tables("vehicles")]
    vehicles = [vehicle for vehicle, enabled in parsed if enabled]
    if parsed and not vehicles:
        root.problem("vehicles", "every one has enabled = false", "at least one enabled vehicle")
    if "vehicles" in root.data and not vehicles:
        root.problem("vehicles", [], "at least one [[vehicles]] table")
    if len(vehicles) > MAX_VEHICLES:
        root.problems.append(
            f"vehicles: {len(vehicles)} [[vehicles]] tables: one ground station flies at most "
            f"{MAX_VEHICLES} (docs/limits.md §1); fly fewer, or split the swarm between ground "
            f"stations with their own radios"
        )
    mocap = _mocap(root.table("mocap"))
    workspace = _workspace(root.table("workspace"))
    mission = _mission(root.table("mission"), base_dir)
    if mission is not None and mission.groups and None not in vehicles:
        known = {g for v in vehicles for g in v.groups}
        for group in mission.groups:
            if group not in known:
                problems.append(
                    f"mission.groups: {group!r} is no enabled vehicle's group (they have "
                    f"{', '.join(sorted(known)) or 'none'}); add it to their groups or remove it"
                )
        vehicles = [v for v in vehicles if set(v.groups) & set(mission.groups)]
        if not vehicles:
            problems.append(f"mission.groups = {list(mission.groups)}: no enabled vehicle is in these groups")
    safety = _safety(root.table("safety"))
    logging = _logging(root.table("logging", required=False))
    radio = _radio(root.table("radio", required=False))
    distribution = _distribution(root.table("distribution", required=False), base_dir)
    root.done()
    parts = (vehicles, mocap, workspace, mission, safety, logging, name, radio, distribution)
    if not problems and None not in vehicles and None not in parts:
        cfg = FlightConfig(
            tuple(vehicles),
            mocap,
            workspace,
            mission,
            safety,
            logging,
            name,
            radio,
            vehicle_types=types,
            distribution=distribution,
        )
        _cross_checks(cfg, problems)
        if not problems:
            return cfg
    raise ConfigError(source, problems)


def load_config(path: str | Path) -> FlightConfig:
    """Read and validate a flight configuration file; raises ConfigError naming every problem."""
    path = Path(path)
    try:
        text = read_text(path, "flight configuration", MAX_CONFIG_BYTES)
    except UserFileError as error:
        raise ConfigError(str(path), [str(error)]) from None
    return loads_config(text, str(path), path.parent)


def loads_config(text: str, source: str = "<config>", base_dir: Path | None = None) -> FlightConfig:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, [f"not valid TOML: {exc}"]) from None
    return parse_config(data, source, base_dir)


def config_to_dict(cfg: FlightConfig) -> dict:
    """The plain-data form of a config, accepted again by parse_config (what a flight log stores)."""

    def clean(value: Any) -> Any:
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items() if v is not None}
        if isinstance(value, (list, tuple)):
            return [clean(v) for v in value]
        return value

    return clean(dataclasses.asdict(cfg))


def default_dry_run_config_path() -> Path:
    """The embedded default mission of `cfswarm dry-run` (the paper's A3T3O2)."""
    return Path(__file__).parent / "configs" / "dry_run_a3t3o2.toml"
