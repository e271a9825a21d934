"""The flight's phases and each agent's mode: connect, preflight, takeoff, mission, land.

Connect and preflight run before the loop (they block, with timeouts, and never take off). Takeoff,
mission and land run inside the loop's tick on its own clock: `FlightSchedule` says which phase a tick
time falls in, and `ModeSupervisor` moves each agent between modes on the schedule, on the health
verdicts of the safety layer, and on the operator's Ctrl-C. Both are pure functions of their inputs,
so a replay makes the same decisions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from typing import Sequence

from cfswarm.deploy.config import FlightConfig
from cfswarm.deploy.radio.base import VehicleLink
from cfswarm.deploy.radio.cflib_telemetry import CRASHED_BIT, TUMBLED_BIT, supervisor_bit
from cfswarm.deploy.station.inputs import Operator
from cfswarm.deploy.station.safety import Verdict

SETTLE_S = 0.5  # after a takeoff or landing command's duration, before the next phase
MISSION_COMPLETE = "mission complete"  # the reason of the one landing that is not an early end
LOCKED_CHECK = "not locked"  # the preflight check a reboot can clear
# Touchdown (docs/lab-path.md §9): a landed vehicle's mocap height is at most this, and it does not report flying.
TOUCHDOWN_HEIGHT_M = 0.10
# How long past a landing's end a vehicle may take to be seen down: the firmware's flying state stays set for
# 2 s after its motors went idle (docs/lab-path.md §4), so waiting less would call every real landing a failure;
# past that, a landing command repeated late and the status telemetry's delay at 49 on 3 radios, which left 3 s
# only 0.3-1.0 s to spare in the lab that now holds the flag as F does (docs/lab-path.md §11).
TOUCHDOWN_WAIT_S = 4.0


class Phase(str, Enum):
    TAKEOFF = "takeoff"
    MISSION = "mission"
    LAND = "land"


class AgentMode(str, Enum):
    GROUNDED = "grounded"
    TAKING_OFF = "taking off"
    MISSION = "mission"
    LANDING = "landing"
    LANDED = "landed"
    LINK_LOST = "link lost"  # in the air, not heard from: waits for its link to come back (docs/lab-path.md §3)
    DROPPED = "dropped"  # its link stayed lost (or was lost on the ground): given up; its firmware's watchdogs act
    STOPPED = "stopped"  # motors off (second Ctrl-C, or its firmware locked)

    @property
    def airborne(self) -> bool:
        return self in (AgentMode.TAKING_OFF, AgentMode.MISSION, AgentMode.LANDING, AgentMode.LINK_LOST)

    @property
    def finished(self) -> bool:
        return self in (AgentMode.LANDED, AgentMode.DROPPED, AgentMode.STOPPED)


@dataclass(frozen=True)
class FlightSchedule:
    """Phase boundaries relative to the first tick, from the configuration."""

    start_ns: int
    takeoff_ns: int
    step_ns: int
    steps: int

    @classmethod
    def from_config(cls, cfg: FlightConfig, start_ns: int) -> "FlightSchedule":
        return cls(
            start_ns,
            round((cfg.mission.takeoff_duration_s + SETTLE_S) * 1e9),
            round(cfg.workspace.policy_step_s * 1e9),
            cfg.policy_steps,
        )

    @property
    def mission_start_ns(self) -> int:
        return self.start_ns + self.takeoff_ns

    @property
    def mission_end_ns(self) -> int:
        return self.mission_start_ns + self.steps * self.step_ns

    def phase(self, t_ns: int) -> Phase:
        if t_ns < self.mission_start_ns:
            return Phase.TAKEOFF
        return Phase.MISSION if t_ns < self.mission_end_ns else Phase.LAND

    def step_time_ns(self, step: int) -> int:
        return self.mission_start_ns + step * self.step_ns


class Manoeuvre(str, Enum):
    """A one-off command for one agent, sent once when its mode changes."""

    TAKEOFF = "takeoff"
    LAND = "land"
    STOP = "stop"


@dataclass(frozen=True)
class Touchdown:
    """What tells whether an agent is down: its mocap height (None: not tracked now) and its own flying
    state (None: its backend does not report one)."""

    height_m: float | None
    flying: bool | None

    @property
    def at_floor(self) -> bool:
        return self.height_m is not None and self.height_m <= TOUCHDOWN_HEIGHT_M

    @property
    def down(self) -> bool:
        return self.at_floor and self.flying is not True

    def describe(self) -> str:
        height = "unknown" if self.height_m is None else f"{self.height_m:.2f} m"
        flying = {True: ", reports flying", False: ", reports not flying", None: ""}[self.flying]
        return f"mocap height {height}{flying}"


UNSEEN = Touchdown(None, None)


@dataclass(frozen=True)
class ModeChange:
    agent: int
    old: AgentMode
    new: AgentMode
    reason: str
    manoeuvre: Manoeuvre | None
    # What forced it, when not the schedule: the safety layer's verdict or the operator's request.
    cause: Verdict | Operator | None = None


@dataclass
class ModeSupervisor:
    """Each agent's mode; `update` applies one tick's schedule, verdicts and operator request."""

    n_agents: int
    land_ns: int  # from the landing command to motors off
    link_recovery: str = "land"  # safety.link_recovery: "land" or "rejoin" when a lost link comes back
    link_give_up_ns: int = 5_000_000_000  # safety.link_give_up_s: a link lost this long drops its agent
    touchdown_wait_ns: int = round(TOUCHDOWN_WAIT_S * 1e9)  # past land_ns, before a landing counts as failed
    modes: list[AgentMode] = field(init=False)
    since_ns: list[int] = field(init=False)
    before_loss: list[AgentMode] = field(init=False)  # the mode an agent was in when its link was lost
    landed_again: list[bool] = field(init=False)  # its first landing did not bring it down: landed a second time

    def __post_init__(self) -> None:
        self.modes = [AgentMode.GROUNDED] * self.n_agents
        self.since_ns = [0] * self.n_agents
        self.before_loss = [AgentMode.GROUNDED] * self.n_agents
        self.landed_again = [False] * self.n_agents

    def update(
        self,
        t_ns: int,
        phase: Phase,
        verdicts: Sequence[Verdict],
        operator: Operator | Sequence[Operator],
        liftoff: Sequence[str | None] | None = None,
        touchdown: Sequence[Touchdown] | None = None,
    ) -> list[ModeChange]:
        """`operator`: one request for all, or one per agent (TickInput.operator_for); `liftoff[i]`: why agent i
        is not seen in the air (None when it is), read when its takeoff ends; `touchdown[i]`: what tells whether
        it is down, read when its landing ends (None: nothing is seen of any agent)."""
        liftoff = liftoff if liftoff is not None else [None] * self.n_agents
        touchdown = touchdown if touchdown is not None else [UNSEEN] * self.n_agents
        operators = [operator] * self.n_agents if isinstance(operator, Operator) else operator
        changes = []
        for i, mode in enumerate(self.modes):
            change = self._next(i, mode, t_ns, phase, verdicts[i], operators[i], liftoff[i], touchdown[i])
            if change is not None:
                if change.new is AgentMode.LINK_LOST:
                    self.before_loss[i] = mode
                if change.old is AgentMode.LANDING and change.new is AgentMode.LANDING:
                    self.landed_again[i] = True
                self.modes[i], self.since_ns[i] = change.new, t_ns
                changes.append(change)
        return changes

    def _next(
        self,
        i: int,
        mode: AgentMode,
        t_ns: int,
        phase: Phase,
        verdict: Verdict,
        operator: Operator,
        not_airborne: str | None,
        touchdown: Touchdown,
    ) -> ModeChange | None:
        def to(
            new: AgentMode, reason: str, manoeuvre: Manoeuvre | None, cause: Verdict | Operator | None = None
        ) -> ModeChange:
            return ModeChange(i, mode, new, reason, manoeuvre, cause)

        if mode.finished:
            return None
        if mode is AgentMode.LINK_LOST:
            return self._link_lost(i, t_ns, phase, verdict, operator, to)
        if verdict is Verdict.LINK_LOST:
            if mode is AgentMode.GROUNDED:
                return to(AgentMode.DROPPED, verdict.value + " before takeoff", None, verdict)
            if mode is not AgentMode.LANDING:  # a landing one is landed by its own planner, link or not
                return to(AgentMode.LINK_LOST, verdict.value, None, verdict)
        if operator.stops or verdict is Verdict.LOCKED:
            return to(
                AgentMode.STOPPED,
                operator.value if operator.stops else verdict.value,
                Manoeuvre.STOP,
                operator if operator.stops else verdict,
            )
        if mode is AgentMode.GROUNDED:
            if operator.lands:
                return to(AgentMode.LANDED, "operator: " + operator.value + " before takeoff", None, operator)
            return to(AgentMode.TAKING_OFF, "takeoff", Manoeuvre.TAKEOFF)
        if mode is AgentMode.LANDING:
            return self._landing(i, t_ns, touchdown, to)
        if operator.lands:
            return to(AgentMode.LANDING, "operator: " + operator.value, Manoeuvre.LAND, operator)
        if verdict.lands:
            return to(AgentMode.LANDING, verdict.value, Manoeuvre.LAND, verdict)
        if phase is Phase.LAND:
            return to(AgentMode.LANDING, MISSION_COMPLETE, Manoeuvre.LAND)
        if mode is AgentMode.TAKING_OFF and phase is Phase.MISSION:
            if not_airborne is not None:  # e.g. firmware that needs arming and was not armed
                return to(
                    AgentMode.LANDING, f"{Verdict.NO_LIFTOFF.value}: {not_airborne}", Manoeuvre.LAND, Verdict.NO_LIFTOFF
                )
            return to(AgentMode.MISSION, "mission start", None)
        return None

    def _link_lost(self, i: int, t_ns: int, phase: Phase, verdict: Verdict, operator: Operator, to):
        """An agent whose link is lost: given up after link_give_up_ns; when it is heard again, landed or
        (link_recovery "rejoin") back where it was, if the schedule still has it there."""
        lost_s = (t_ns - self.since_ns[i]) / 1e9
        if operator.stops:  # sent at once: a stop that gets through beats waiting for the link
            return to(AgentMode.STOPPED, operator.value, Manoeuvre.STOP, operator)
        if verdict is Verdict.LINK_LOST:
            if t_ns - self.since_ns[i] >= self.link_give_up_ns:
                return to(AgentMode.DROPPED, f"link lost for {lost_s:.1f} s: given up", None, verdict)
            return None
        back = f"link back after {lost_s:.1f} s"
        if verdict is Verdict.LOCKED:
            return to(AgentMode.STOPPED, f"{back}, {verdict.value}", Manoeuvre.STOP, verdict)
        resume = self.before_loss[i]
        if (
            self.link_recovery == "rejoin"
            and operator is Operator.NONE
            and verdict is Verdict.OK
            and (resume, phase) in ((AgentMode.MISSION, Phase.MISSION), (AgentMode.TAKING_OFF, Phase.TAKEOFF))
        ):
            return to(resume, f"{back}: rejoins", None)
        return to(
            AgentMode.LANDING,
            f"{back}: landing",
            Manoeuvre.LAND,
            operator if operator is not Operator.NONE else Verdict.LINK_LOST,
        )

    def _landing(self, i: int, t_ns: int, touchdown: Touchdown, to) -> ModeChange | None:
        """A landing agent is landed once it is seen down after its landing's duration; one not down by
        touchdown_wait_ns later is stopped where it is at the floor, else landed again, then stopped."""
        elapsed = t_ns - self.since_ns[i]
        if elapsed < self.land_ns:
            return None
        if touchdown.down:
            return to(AgentMode.LANDED, "landed", Manoeuvre.STOP)
        if elapsed < self.land_ns + self.touchdown_wait_ns:
            return None
        late = f"{elapsed / 1e9:.1f} s after its landing command, {touchdown.describe()}"
        if touchdown.height_m is None and touchdown.flying is False:  # no mocap height to check against
            return to(AgentMode.LANDED, f"landed ({late}; not confirmed by the mocap)", Manoeuvre.STOP)
        if touchdown.at_floor:
            return to(
                AgentMode.STOPPED,
                f"{Verdict.NO_TOUCHDOWN.value}: at the floor but {late}: motors stopped",
                Manoeuvre.STOP,
                Verdict.NO_TOUCHDOWN,
            )
        if not self.landed_again[i]:
            return to(
                AgentMode.LANDING,
                f"{Verdict.NO_TOUCHDOWN.value}: {late}: landing again",
                Manoeuvre.LAND,
                Verdict.NO_TOUCHDOWN,
            )
        return to(
            AgentMode.STOPPED,
            f"{Verdict.NO_TOUCHDOWN.value} after a second landing: {late}: motors stopped",
            Manoeuvre.STOP,
            Verdict.NO_TOUCHDOWN,
        )

    @property
    def done(self) -> bool:
        return all(mode.finished for mode in self.modes)


# ---------------------------------------------------------------------------------------------------
# Before the loop: connect and preflight


@dataclass(frozen=True)
class Check:
    vehicle: str
    name: str
    passed: bool
    detail: str
    # Whether waiting cannot change the result: a final refusal (a lock, a low battery, a missing deck:
    # docs/lab-path.md §10) ends the preflight before its timeout; one that can still clear (estimator
    # converging, body not yet tracked, link connecting) is not final.
    final: bool = False


@dataclass(frozen=True)
class PreflightReport:
    checks: tuple[Check, ...]

    @property
    def passed(self) -> bool:
        return all(check.passed for check in self.checks)

    @property
    def settled(self) -> bool:
        """Refused for good: a check failed that no wait can clear (docs/lab-path.md §10)."""
        return any(check.final and not check.passed for check in self.checks)

    def failures(self) -> list[Check]:
        return [check for check in self.checks if not check.passed]

    def locked_vehicles(self) -> list[str]:
        """The vehicles whose firmware is locked: only a reboot clears that (docs/lab-path.md §2)."""
        return [check.vehicle for check in self.failures() if check.name == LOCKED_CHECK]


def preflight_checks(
    cfg: FlightConfig,
    links: Sequence[VehicleLink],
    tracks: dict,
    now_ns: int,
    estimator_errors: Sequence[str] = (),
    prior_estimates: dict | None = None,
    identities: dict | None = None,
) -> PreflightReport:
    """Every vehicle connected, tracked, battery above warning, estimator converged, inside the geofence,
    its body's yaw and its own identity as the vehicle itself sees them (docs/lab-config.md §3).

    `tracks` maps vehicle name -> the mocap tracker's AgentTrack at `now_ns`; `estimator_errors`, what
    the estimator reset reported (it names the vehicles that did not converge); `prior_estimates`, each
    vehicle's onboard position estimate before this preflight sent it any pose (None: it holds none);
    `identities`, each Crazyflie's VehicleIdentity (or the error reading it) for the firmware check (§5).
    """
    safety = cfg.safety
    checks: list[Check] = []
    for vehicle, link in zip(cfg.vehicles, links):
        telemetry = link.telemetry()
        track = tracks.get(vehicle.name)
        checks.append(
            Check(
                vehicle.name,
                "connected",
                telemetry.connected,
                "link up" if telemetry.connected else f"no link to {vehicle.uri}",
            )
        )
        position = track.position if track is not None and track.tracked else None
        tracked = position is not None
        checks.append(
            Check(
                vehicle.name,
                "tracked",
                tracked,
                f"rigid body {vehicle.rigid_body!r} at {_fmt(position)}"
                if tracked
                else f"mocap does not track rigid body {vehicle.rigid_body!r}; check its name and markers",
            )
        )
        battery, warning_v = telemetry.battery_v, cfg.battery_limits(vehicle)[0]
        checks.append(
            Check(
                vehicle.name,
                "battery",
                battery is not None and battery >= warning_v,
                "no battery reading yet" if battery is None else f"{battery:.2f} V (warning below {warning_v:.2f} V)",
                final=battery is not None,  # a battery at rest does not charge itself
            )
        )
        if position is not None and telemetry.position is not None:
            error = sum((a - b) ** 2 for a, b in zip(telemetry.position, position)) ** 0.5
            converged = error <= safety.estimator_tolerance_m
            detail = (
                f"onboard estimate {error * 100:.1f} cm from mocap "
                f"(tolerance {safety.estimator_tolerance_m * 100:.0f} cm)"
            )
        else:
            converged, detail = False, "no onboard position estimate or no mocap pose to compare with"
        failed_reset = [e for e in estimator_errors if vehicle.name in e]
        if failed_reset:
            converged, detail = False, failed_reset[0]
        checks.append(Check(vehicle.name, "estimator converged", converged, detail))
        # Crazyflies only: their Kalman filter takes the body's pose as its own (docs/lab-config.md §3); an
        # autopilot fuses vision in its own EKF, from its own origin and heading.
        crazyflie = tracked and vehicle.backend == "crazyflie"
        if crazyflie:
            checks.append(_yaw_check(vehicle, track, telemetry.yaw_deg, safety.yaw_tolerance_deg))
        if crazyflie and prior_estimates is not None:
            checks.append(_identity_check(vehicle, prior_estimates.get(vehicle.name), tracks, cfg))
        if identities is not None and vehicle.name in identities:
            checks.extend(_firmware_checks(vehicle, identities[vehicle.name]))
        inside = position is not None and safety.inside_geofence(position)
        checks.append(
            Check(
                vehicle.name,
                "inside geofence",
                inside,
                "inside"
                if inside
                else f"at {_fmt(track.position if track else None)}, fence "
                f"{list(safety.geofence_min_m)} .. {list(safety.geofence_max_m)}",
                final=position is not None,  # a vehicle on the floor outside the fence stays there
            )
        )
        if telemetry.supervisor is not None and (
            supervisor_bit(telemetry.supervisor, CRASHED_BIT) or supervisor_bit(telemetry.supervisor, TUMBLED_BIT)
        ):
            # The firmware lets a crashed or tumbled Crazyflie arm no motor: it would sit out the flight.
            checks.append(
                Check(
                    vehicle.name,
                    "not crashed",
                    False,
                    "its supervisor reports a crash or a tumble: set it upright and reboot it "
                    "(cfswarm reboot CONFIG --vehicle NAME)",
                    final=True,
                )
            )
        if telemetry.locked:
            checks.append(
                Check(
                    vehicle.name,
                    LOCKED_CHECK,
                    False,
                    "the supervisor is locked: reboot the Crazyflie (cfswarm reboot CONFIG --vehicle NAME)",
                    final=True,
                )
            )
    return PreflightReport(tuple(checks))


def _yaw_check(vehicle, track, estimated_yaw_deg: float | None, tolerance_deg: float) -> Check:
    """The body's mocap yaw against the heading the vehicle stands at (its yaw_deg): a rigid body whose
    frame is turned from its Crazyflie's fails here; then the onboard yaw against the mocap's."""
    if track.quaternion is None:  # the tracker does not trust this body's orientation
        return Check(vehicle.name, "yaw", True, "not checked: the mocap gives this body no trusted orientation")
    x, y, z, w = track.quaternion
    body_yaw = math.degrees(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))
    off = _angle_deg(body_yaw - vehicle.yaw_deg)
    if abs(off) > tolerance_deg:
        return Check(
            vehicle.name,
            "yaw",
            False,
            f"rigid body {vehicle.rigid_body!r} has yaw {body_yaw:.0f} deg, the vehicle stands at "
            f"{vehicle.yaw_deg:.0f} deg (tolerance {tolerance_deg:.0f}): turn the Crazyflie to face "
            f"{vehicle.yaw_deg:.0f} deg, or redefine the rigid body so its x axis is the Crazyflie's front",
            final=True,  # nobody turns it while preflight waits
        )
    if estimated_yaw_deg is None:
        return Check(vehicle.name, "yaw", True, f"body yaw {body_yaw:.0f} deg; no onboard yaw reported")
    drift = _angle_deg(estimated_yaw_deg - body_yaw)
    return Check(
        vehicle.name,
        "yaw",
        abs(drift) <= tolerance_deg,
        f"body {body_yaw:.0f} deg, onboard estimate {estimated_yaw_deg:.0f} deg"
        + (
            ""
            if abs(drift) <= tolerance_deg
            else f": {drift:.0f} deg apart (tolerance {tolerance_deg:.0f}); is orientation sent (send_orientation)?"
        ),
    )


IDENTITY_CHECK = "identity"
IDENTITY_MATCH_M = 0.25  # an estimate this close to a body is taken to be at it (vehicles stand >= 0.5 m apart)


def _identity_check(vehicle, prior, tracks: dict, cfg: FlightConfig) -> Check:
    """Where the vehicle itself believed it was, before this preflight sent it a pose, against the bodies:
    at another vehicle's body and away from its own means the two bodies' names are swapped in the mocap."""
    if prior is None:
        return Check(
            vehicle.name,
            IDENTITY_CHECK,
            True,
            "not verified: no onboard estimate of its own yet (just booted); its body is taken on trust",
        )
    bodies = {
        v.name: tracks[v.name].position
        for v in cfg.vehicles
        if tracks.get(v.name) is not None and tracks[v.name].position is not None
    }
    distance = {name: math.dist(prior, position) for name, position in bodies.items()}
    own = distance.get(vehicle.name, math.inf)
    nearest = min(distance, key=lambda name: distance[name])
    if nearest != vehicle.name and distance[nearest] <= IDENTITY_MATCH_M < own:
        other = next(v for v in cfg.vehicles if v.name == nearest)
        return Check(
            vehicle.name,
            IDENTITY_CHECK,
            False,
            f"its own estimate {_fmt(prior)} is at {other.name}'s rigid body {other.rigid_body!r} "
            f"({distance[nearest] * 100:.0f} cm), {own:.2f} m from its own {vehicle.rigid_body!r}: the "
            f"mocap's names for these bodies are swapped, or the two Crazyflies are; fix the names in "
            f"the mocap or swap the vehicles' rigid_body",
            final=True,
        )
    if own <= IDENTITY_MATCH_M:
        return Check(vehicle.name, IDENTITY_CHECK, True, f"its own estimate is at its rigid body ({own * 100:.0f} cm)")
    return Check(
        vehicle.name,
        IDENTITY_CHECK,
        True,
        f"not verified: its own estimate {_fmt(prior)} is near no body (moved by hand, or drifted)",
    )


def _firmware_checks(vehicle, identity) -> list[Check]:
    """The firmware as read (shown, and logged with the preflight), against what the config needs of it."""
    if isinstance(identity, str):
        # Read once, before the checks: waiting does not read it again.
        return [Check(vehicle.name, "firmware", False, f"could not read its identity: {identity}", final=True)]
    old = vehicle.min_protocol_version is not None and identity.protocol_version < vehicle.min_protocol_version
    checks = [
        Check(
            vehicle.name,
            "firmware",
            not old,
            identity.summary()
            + (
                f": protocol {identity.protocol_version} is older than the {vehicle.min_protocol_version} its "
                f"configuration needs; flash a newer firmware (cfclient, or cfloader)"
                if old
                else ""
            ),
            final=True,
        )
    ]
    if vehicle.required_decks:
        missing = [deck for deck in vehicle.required_decks if deck not in identity.decks]
        checks.append(
            Check(
                vehicle.name,
                "decks",
                not missing,
                f"{', '.join(vehicle.required_decks)} detected"
                if not missing
                else f"{', '.join(missing)} not detected (it has {', '.join(identity.decks) or 'none'}): "
                f"seat the deck and power-cycle, or remove it from required_decks",
                final=True,  # decks are detected at boot only
            )
        )
    return checks


def _angle_deg(degrees: float) -> float:
    return (degrees + 180.0) % 360.0 - 180.0


def _fmt(position) -> str:
    return "unknown" if position is None else "(" + ", ".join(f"{v:.2f}" for v in position) + ") m"
