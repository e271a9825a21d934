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


class SetpointStreamer:
    """Sends one tick's setpoints, and tells every vehicle's link that the station is alive (each backend
    feeds its vehicle's dead-man from a thread of its own, also across a dropout: docs/lab-path.md §3)."""

    def __init__(self, links: Sequence[VehicleLink]):
        self.links = list(links)

    def send(self, setpoints: Sequence[Setpoint], keep_alive: bool) -> list[str]:
        """Returns one problem line per failed send (the caller logs them as events). The links in a radio worker
        get the tick's sends as one message per worker (docs/radio-model.md §9)."""
        with held_casts(self.links) as unsent:
            problems = self._send(setpoints, keep_alive)
        return problems + unsent

    def _send(self, setpoints: Sequence[Setpoint], keep_alive: bool) -> list[str]:
        problems = []
        for setpoint in setpoints:
            link = self.links[setpoint.agent]
            try:
                if setpoint.kind is SetpointKind.VELOCITY:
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
                problems.append(f"{link.name}: {setpoint.kind.value} not sent: {error}")
        if keep_alive:
            for link in self.links:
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
