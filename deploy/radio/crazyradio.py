"""The Crazyradio as a shared resource: the dongles' published costs, which Crazyflies of a flight share a radio,
and the load a configuration puts on each (docs/radio-model.md §1-3, §7).

A radio is one dongle on one channel and data rate, `radio://K/CHANNEL/RATE`; a udp:// vehicle names its radio
in the config (`radio = "..."`) or is alone on its own. The firmware addresses packed broadcasts by the last
byte of a Crazyflie's radio address (§5), so that byte must be unique within a radio.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from urllib.parse import urlparse

from cfswarm.deploy.config import FlightConfig, RadioConfig, VehicleConfig

DEFAULT_ADDRESS = "E7E7E7E7E7"  # cflib's default radio address (cflib/crtp/radiodriver.py)
PING_HZ = 10.0  # cflib's latency ping (cflib/crazyflie/link_statistics.py)
KEEP_ALIVE_HZ = 4.0  # the station's e-stop keep-alive (deploy/station/loop.py KEEP_ALIVE_PERIOD_NS)
STATUS_HZ = 10.0  # the status log block (deploy/radio/cflib_link.py)
POSITIONS_PER_PACKET, POSES_PER_PACKET = 4, 2  # docs/radio-model.md §5


@dataclass(frozen=True)
class RadioProfile:
    """A dongle's costs (docs/radio-model.md §2, §3) and the model's queue limits (§4)."""

    name: str
    packet_s: float
    address_switch_s: float = 0.0
    retry_fraction: float = 0.0
    stream_queue: int = 8
    late_s: float = 0.020  # the pose-age goal at 49 Crazyflies (docs/radio-model.md §4)

    def __post_init__(self) -> None:
        if not self.packet_s > 0 or self.address_switch_s < 0 or not 0 <= self.retry_fraction < 1:
            raise ValueError(
                f"radio profile {self.name!r}: packet_s must be > 0, address_switch_s >= 0 and "
                f"retry_fraction in [0, 1); got {self.packet_s}, {self.address_switch_s}, "
                f"{self.retry_fraction}"
            )
        if self.stream_queue < 1:
            raise ValueError(f"radio profile {self.name!r}: stream_queue must be at least 1")

    @property
    def packets_per_s(self) -> float:
        """Transactions per second to one Crazyflie, without retries or switches."""
        return 1.0 / self.packet_s

    def transaction_s(self, switching: bool) -> float:
        """Mean cost of one unicast transaction."""
        return self.packet_s * (1.0 + self.retry_fraction) + (self.address_switch_s if switching else 0.0)


DONGLES = {
    "crazyradio-pa": RadioProfile("crazyradio-pa", packet_s=1.0e-3),
    "crazyradio2": RadioProfile("crazyradio2", packet_s=0.7e-3, address_switch_s=2.5e-3),
    "crazyradio2-inline": RadioProfile("crazyradio2-inline", packet_s=0.73e-3),
}


def profile_for(radio: RadioConfig) -> RadioProfile:
    """The configured dongle, with the config's overrides."""
    base = DONGLES[radio.dongle]
    packet_s = 1.0 / radio.packets_per_s if radio.packets_per_s else base.packet_s
    switch_s = radio.address_switch_ms / 1e3 if radio.address_switch_ms is not None else base.address_switch_s
    return RadioProfile(base.name, packet_s, switch_s, radio.retry_fraction, base.stream_queue, base.late_s)


def radio_of(vehicle: VehicleConfig) -> str:
    """The radio a vehicle's link uses: `radio://K/CHANNEL/RATE`, a udp vehicle's named radio, or its URI."""
    if vehicle.uri.startswith("radio://"):
        parsed = urlparse(vehicle.uri)
        path = parsed.path.strip("/").split("/") if parsed.path.strip("/") else []
        channel = path[0] if path else "2"
        rate = path[1] if len(path) > 1 else "2M"
        return f"radio://{parsed.netloc}/{channel}/{rate}"
    return vehicle.radio or vehicle.uri


def address_byte(vehicle: VehicleConfig) -> int | None:
    """The last byte of the vehicle's radio address (its id in packed broadcasts), None where unknown."""
    if vehicle.uri.startswith("radio://"):
        path = urlparse(vehicle.uri).path.strip("/").split("/")
        address = path[2] if len(path) > 2 and path[2] else DEFAULT_ADDRESS
        return int(address[-2:], 16)
    return vehicle.radio_id


def radio_groups(cfg: FlightConfig) -> dict[str, list[int]]:
    """Radio name -> indices of the Crazyflies that share it, in config order."""
    groups: dict[str, list[int]] = {}
    for k, vehicle in enumerate(cfg.vehicles):
        if vehicle.backend == "crazyflie":
            groups.setdefault(radio_of(vehicle), []).append(k)
    return groups


def broadcast_problems(cfg: FlightConfig, virtual: bool = False) -> list[str]:
    """Why the config's Crazyflies cannot take broadcast positions (empty when they can). `virtual`: for a
    rehearsal, whose virtual lab gives udp vehicles their address bytes and radios their broadcast ports."""
    problems = []
    for radio, members in radio_groups(cfg).items():
        seen: dict[int, int] = {}
        for k in members:
            ident = address_byte(cfg.vehicles[k])
            if ident is None and virtual:
                continue
            if ident is None:
                problems.append(
                    f"vehicles[{k}] ({cfg.vehicles[k].name}): a udp:// vehicle needs radio and radio_id "
                    "(the last byte of its radio address) for broadcast positions"
                )
            elif ident in seen:
                problems.append(
                    f"vehicles[{k}] ({cfg.vehicles[k].name}) and vehicles[{seen[ident]}] share radio "
                    f"{radio} and the address byte {ident:#04x}: a broadcast cannot tell them apart; "
                    "give one another address"
                )
            else:
                seen[ident] = k
        over_udp = any(cfg.vehicles[k].uri.startswith("udp://") for k in members)
        if over_udp and radio not in cfg.radio.broadcast and not virtual:
            problems.append(
                f"radio {radio!r}: no broadcast address; add it to [radio.broadcast] "
                f'({radio!r} = "udp://HOST:PORT") or set [radio] positions = "unicast"'
            )
    return problems


@dataclass(frozen=True)
class RadioLoad:
    """The expected transactions per second on one radio, against its budget (docs/radio-model.md §7)."""

    radio: str
    crazyflies: int
    positions_per_s: float
    setpoints_per_s: float
    other_per_s: float  # keep-alive and pings
    polls_per_s: float  # downlink that finds no uplink to ride on
    busy_fraction: float  # share of the radio's time these take

    @property
    def total_per_s(self) -> float:
        return self.positions_per_s + self.setpoints_per_s + self.other_per_s + self.polls_per_s


def expected_load(cfg: FlightConfig) -> list[RadioLoad]:
    """One RadioLoad per radio of the config's Crazyflies."""
    radio_cfg, profile = cfg.radio, profile_for(cfg.radio)
    loads = []
    for radio, members in radio_groups(cfg).items():
        n = len(members)
        if radio_cfg.positions == "broadcast":  # packed poses for vehicles that send orientation, else positions
            with_quaternion = sum(cfg.vehicles[k].send_orientation for k in members)
            packets = math.ceil(with_quaternion / POSES_PER_PACKET) + math.ceil(
                (n - with_quaternion) / POSITIONS_PER_PACKET
            )
            positions = packets * radio_cfg.mocap_rate_hz
        else:
            positions = n * radio_cfg.mocap_rate_hz
        setpoints = n * cfg.mission.setpoint_rate_hz
        # an armed watchdog's keep-alive: one broadcast per radio, repeated, with [radio.commands] (§11), else per CF
        keep_alive_broadcast = radio_cfg.commands.mode == "broadcast" and cfg.safety.estop_watchdog
        unicast_other = n * (PING_HZ + (0.0 if keep_alive_broadcast else KEEP_ALIVE_HZ))
        broadcast_other = radio_cfg.commands.repeats * KEEP_ALIVE_HZ if keep_alive_broadcast else 0.0
        other = unicast_other + broadcast_other
        unicast_per_cf = (setpoints + unicast_other) / n + (
            0.0 if radio_cfg.positions == "broadcast" else radio_cfg.mocap_rate_hz
        )
        downlink_per_cf = radio_cfg.telemetry_hz + STATUS_HZ + PING_HZ
        polls = n * max(0.0, downlink_per_cf - unicast_per_cf)
        unicast = n * unicast_per_cf + polls
        broadcasts = (positions if radio_cfg.positions == "broadcast" else 0.0) + broadcast_other
        busy = unicast * profile.transaction_s(n > 1) + broadcasts * (profile.packet_s + profile.address_switch_s)
        loads.append(RadioLoad(radio, n, positions, setpoints, other, polls, busy))
    return loads


def load_report(cfg: FlightConfig, virtual: bool = False) -> tuple[list[str], list[str]]:
    """What `cfswarm check` prints about the radios: one line per radio, and the problems that refuse the
    config, each with its fix (`virtual`: checked for a rehearsal, see broadcast_problems)."""
    lines, problems = [], []
    limit = cfg.radio.max_load
    for load in expected_load(cfg):
        lines.append(
            f"radio {load.radio}: {load.crazyflies} Crazyflies, expected {load.total_per_s:.0f} packets/s "
            f"(positions {load.positions_per_s:.0f} {cfg.radio.positions}, setpoints {load.setpoints_per_s:.0f}, "
            f"keep-alive and pings {load.other_per_s:.0f}, downlink polls {load.polls_per_s:.0f}): "
            f"{load.busy_fraction:.0%} of a {cfg.radio.dongle}"
        )
        if load.busy_fraction > limit:
            fixes = ["put some of its Crazyflies on another radio (another dongle or channel)"]
            if cfg.radio.positions == "unicast":
                fixes.append('set [radio] positions = "broadcast"')
            fixes.append("lower mission.setpoint_rate_hz or [radio] telemetry_hz")
            problems.append(
                f"radio {load.radio} is expected {load.busy_fraction:.0%} busy, above [radio] max_load = "
                f"{limit:g}: it would drop setpoints and poses; fix: {'; or '.join(fixes)}"
            )
    if cfg.radio.positions == "broadcast":
        problems += broadcast_problems(cfg, virtual)
    elif cfg.radio.commands.mode == "broadcast" and not virtual:  # a rehearsal's virtual lab gives every radio one
        problems += [
            f"radio {radio!r}: no broadcast address for [radio.commands]; add it to [radio.broadcast] ({radio!r} = "
            f'"udp://HOST:PORT") or set [radio.commands] mode = "unicast"'
            for radio, members in radio_groups(cfg).items()
            if radio not in cfg.radio.broadcast and any(cfg.vehicles[k].uri.startswith("udp://") for k in members)
        ]
    return lines, problems


__all__ = [
    "load_report",
    "DONGLES",
    "RadioLoad",
    "RadioProfile",
    "address_byte",
    "broadcast_problems",
    "expected_load",
    "profile_for",
    "radio_groups",
    "radio_of",
]
