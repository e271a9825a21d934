"""The streaming stage: setpoints and manoeuvres out to the vehicles, and the e-stop keep-alive.

The tick decides what to send (Setpoint, a plain record); `SetpointStreamer` sends it. A send that fails
(the link went down between two ticks) is reported, never raised: the health check of the next tick
drops that vehicle and the others carry on. A replay has no vehicles, so it decides and does not send.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from cfswarm.deploy.config import FlightConfig
from cfswarm.deploy.radio.base import LinkError, VehicleLink
from cfswarm.deploy.radio.broadcast import RadioCommands, encode_land, encode_stop, encode_takeoff
from cfswarm.deploy.radio.radio_worker import held_casts
from cfswarm.deploy.station.events import Severity, StationEvent
from cfswarm.deploy.trajectory_file import TRAJECTORY_ID
from cfswarm.deploy.recording.messages import SetpointKind as SetpointKind  # re-exported: what /setpoint records


@dataclass(frozen=True)
class Setpoint:
    """One command for one agent, lab frame."""

    agent: int
    kind: SetpointKind
    velocity: tuple[float, float, float] | None = None  # VELOCITY, m/s
    height_m: float | None = None  # TAKEOFF
    duration_s: float | None = None  # TAKEOFF, LAND
    limited_by: tuple[str, ...] = ()  # which safety filters changed a VELOCITY


def stream_period_ns(cfg: FlightConfig) -> int:
    """The setpoint stream's period: velocity setpoints (and the recorded scene poses) go out at this rate."""
    return round(1e9 / cfg.mission.setpoint_rate_hz)


MANOEUVRE_SOURCE = "radio"  # the source of a repeated manoeuvre's event


BROADCAST_KINDS = (SetpointKind.TAKEOFF, SetpointKind.LAND, SetpointKind.STOP)  # what a radio may broadcast (§11)


class SetpointStreamer:
    """Sends one tick's setpoints, and tells every vehicle's link that the station is alive (each backend
    feeds its vehicle's dead-man from a thread of its own, also across a dropout: docs/lab-path.md §3).
    With `commands` (`[radio.commands] mode = "broadcast"`, docs/radio-model.md §11) a takeoff, land or stop that
    every Crazyflie of a radio gets alike in one tick goes out as that radio's broadcast, and so does the keep-alive;
    a manoeuvre for only some of them stays unicast."""

    def __init__(self, links: Sequence[VehicleLink], commands: RadioCommands | None = None):
        self.links = list(links)
        self.commands = commands

    def send(self, setpoints: Sequence[Setpoint], keep_alive: bool) -> list[str]:
        """Returns one problem line per failed send (the caller logs them as events). The links in a radio worker
        get the tick's sends as one message per worker (docs/radio-model.md §9)."""
        with held_casts(self.links) as unsent:
            problems = self._send(setpoints, keep_alive)
        return problems + unsent

    def _broadcast(self, setpoints: Sequence[Setpoint], problems: list[str]) -> set[int]:
        """Broadcasts the manoeuvres each radio's Crazyflies all get alike; returns the agents they reached."""
        if self.commands is None:
            return set()
        manoeuvres = {s.agent: s for s in setpoints if s.kind in BROADCAST_KINDS}
        reached: set[int] = set()
        for radio, members in self.commands.groups.items():
            alike = {
                (manoeuvres[k].kind, manoeuvres[k].height_m, manoeuvres[k].duration_s)
                for k in members
                if k in manoeuvres
            }
            if len(alike) != 1 or not all(k in manoeuvres for k in members):
                continue
            kind, height_m, duration_s = alike.pop()
            try:
                if kind is SetpointKind.TAKEOFF:
                    self.commands.send(radio, encode_takeoff(height_m, duration_s))
                elif kind is SetpointKind.LAND:
                    self.commands.send(radio, encode_land(duration_s))
                else:
                    self.commands.send(radio, encode_stop())
            except LinkError as error:
                problems.append(f"radio {radio}: {kind.value} broadcast not sent: {error}; sent to each instead")
                continue
            reached.update(members)
        return reached

    def _send(self, setpoints: Sequence[Setpoint], keep_alive: bool) -> list[str]:
        problems: list[str] = []
        broadcast = self._broadcast(setpoints, problems)
        for setpoint in setpoints:
            link = self.links[setpoint.agent]
            try:
                if setpoint.agent in broadcast:  # the radio sent it; the link watches it and repeats if unconfirmed
                    if setpoint.kind is SetpointKind.TAKEOFF:
                        link.takeoff(setpoint.height_m, setpoint.duration_s, broadcast=True)
                    elif setpoint.kind is SetpointKind.LAND:
                        link.land(setpoint.duration_s, broadcast=True)
                    else:
                        link.stop(broadcast=True)
                elif setpoint.kind is SetpointKind.VELOCITY:
                    link.send_velocity(setpoint.velocity)
                elif setpoint.kind is SetpointKind.TAKEOFF:
                    link.takeoff(setpoint.height_m, setpoint.duration_s)
                elif setpoint.kind is SetpointKind.LAND:
                    link.land(setpoint.duration_s)
                elif setpoint.kind is SetpointKind.TRAJECTORY:
                    link.start_trajectory(TRAJECTORY_ID, relative=True)
                else:
                    link.stop()
            except (LinkError, OSError) as error:
                if setpoint.agent in broadcast:
                    problems.append(
                        f"{link.name}: {setpoint.kind.value} broadcast, but its link cannot repeat it: {error}"
                    )
                else:
                    problems.append(f"{link.name}: {setpoint.kind.value} not sent: {error}")
        if keep_alive:
            fed_by_radio = set()
            if self.commands is not None and self.commands.keep_alive:
                self.commands.heartbeat()
                fed_by_radio = self.commands.members
            for index, link in enumerate(self.links):
                if index in fed_by_radio:
                    continue
                try:
                    link.keep_alive()
                except (LinkError, OSError) as error:
                    problems.append(f"{link.name}: keep-alive not sent: {error}")
        return problems

    def manoeuvre_events(self, t_ns: int) -> list[StationEvent]:
        """How the backends got the manoeuvres through, where it took repeats (docs/lab-path.md §8): info for
        one that got through or a repeated stop, an error for one that nothing confirmed."""
        events = []
        for link in self.links:
            for report in link.manoeuvre_reports():
                severity = Severity.ERROR if report.confirmed is False else Severity.INFO
                events.append(StationEvent(t_ns, severity, report.describe(), MANOEUVRE_SOURCE))
        return events
