"""Mocap poses to every Crazyflie's onboard estimator, at every mocap frame.

Each agent that the frame gave a valid pose (tracked by the mocap, not an outlier: the tracker
decides) gets it through `VehicleLink.send_pose`: extpose with the orientation, or extpos where
orientation is not trusted (configured off, or a quaternion that is not a unit quaternion). An agent
the frame did not give a valid pose gets nothing: an estimator fed stale poses believes it knows
where it is, one fed nothing knows it does not (its variance grows and the safety layer lands it).

With `[radio] positions = "broadcast"` the Crazyflies get them instead as the firmware's packed positions,
several per packet, one burst per radio and frame (`BroadcastPoseForwarder`, docs/radio-model.md §5);
vehicles of other backends keep their own unicast poses. `make_pose_forwarder` picks from the config.

Forwarding runs off the tick, as each frame arrives (docs/radio-model.md §10): the flight hands the forwarder to
the mocap source (`LibMotionCaptureSource.listen`), whose pipe reader calls `forward_frame` with every frame the
mocap delivers. The forwarder's own tracker applies the station tracker's rule to each one (the same `Tracker`
class, agents and limits: `Tracker.twin`), so a late tick neither delays nor skips a frame's poses, and a pose
the rule rejects is never sent. The links in radio workers get a frame's poses as one message per worker.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from cfswarm.deploy.config import FlightConfig
from cfswarm.deploy.radio.base import LinkError, VehicleLink
from cfswarm.deploy.radio.broadcast import Broadcaster, can_carry, encode_poses, encode_positions, open_broadcasters
from cfswarm.deploy.radio.crazyradio import address_byte, broadcast_problems, radio_groups
from cfswarm.deploy.radio.radio_worker import WorkerLink, held_casts
from cfswarm.mocap.frame import MocapFrame
from cfswarm.mocap.tracker import Tracker

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ForwardingConfig:
    enabled: bool = True
    # extpose (position + orientation) where True; extpos (position only) for agents listed as False,
    # e.g. a marker layout whose orientation the mocap confuses.
    send_orientation: bool = True
    orientation_per_agent: Mapping[str, bool] = field(default_factory=dict)

    def orientation_for(self, agent: str) -> bool:
        return self.orientation_per_agent.get(agent, self.send_orientation)


@dataclass
class ForwardingStats:
    frames: int = 0
    sent: dict[str, int] = field(default_factory=dict)
    withheld: dict[str, int] = field(default_factory=dict)  # frames in which the agent had no valid pose
    link_errors: dict[str, int] = field(default_factory=dict)
    packets: int = 0  # broadcast packets sent (BroadcastPoseForwarder)

    def per_vehicle(self) -> list[str]:
        """'NAME SENT', with '(withheld W, failed F)' where either is not 0."""
        lines = []
        for name, sent in self.sent.items():
            notes = [
                f"{what} {count}"
                for what, count in (("withheld", self.withheld[name]), ("failed", self.link_errors[name]))
                if count
            ]
            lines.append(f"{name} {sent}" + (f" ({', '.join(notes)})" if notes else ""))
        return lines


class PoseForwarder:
    """Sends each frame's valid poses to the agents' links; `links` maps agent name -> link."""

    def __init__(self, links: Mapping[str, VehicleLink], tracker: Tracker, config: ForwardingConfig | None = None):
        unknown = set(links) - set(tracker.agents)
        if unknown:
            raise ValueError(f"links given for agents {sorted(unknown)} that the tracker does not track")
        self.links = dict(links)
        self.tracker = tracker
        self.config = config or ForwardingConfig()
        self.stats = ForwardingStats(
            sent=dict.fromkeys(links, 0), withheld=dict.fromkeys(links, 0), link_errors=dict.fromkeys(links, 0)
        )

    def forward_frame(self, frame: MocapFrame) -> None:
        """One frame, as the mocap delivered it: through this forwarder's tracker, then to the links."""
        self.forward(self.tracker.update(frame))

    def forward(self, updated_agents: Iterable[str]) -> None:
        """`updated_agents`: what `Tracker.update` returned for this frame."""
        self.stats.frames += 1
        fresh = set(updated_agents)
        with held_casts(self.links.values()) as unsent:
            self._send(fresh)
        if unsent:
            logger.warning("pose forwarding: %s", "; ".join(unsent))

    def _send(self, fresh: set[str]) -> None:
        for agent, link in self.links.items():
            if agent not in fresh or not self.config.enabled:
                self.stats.withheld[agent] += 1
                continue
            position, quaternion = self.tracker.latest_pose(agent)
            if not self.config.orientation_for(agent):
                quaternion = None
            try:
                link.send_pose(position, quaternion)
            except LinkError as error:  # one dead link must not starve the others of poses
                self.stats.link_errors[agent] += 1
                if self.stats.link_errors[agent] == 1:
                    logger.warning("pose forwarding to %s failed: %s", agent, error)
                continue
            self.stats.sent[agent] += 1

    def describe(self) -> str:
        """What was forwarded, for the log: the frames seen, and per vehicle the poses sent, withheld, failed."""
        return f"poses forwarded from {self.stats.frames} frames: {', '.join(self.stats.per_vehicle())}"

    def close(self) -> None:
        """Nothing of its own to release: the poses went through the links."""


class BroadcastPoseForwarder:
    """Each frame's valid poses as packed broadcasts, one burst per radio; `groups` maps radio -> [(agent, id)],
    id being the last byte of the agent's radio address. `unicast` serves the agents on no broadcast radio."""

    def __init__(
        self,
        groups: Mapping[str, Sequence[tuple[str, int]]],
        broadcasters: Mapping[str, Broadcaster],
        tracker: Tracker,
        unicast: PoseForwarder | None = None,
        config: ForwardingConfig | None = None,
    ):
        self.groups = {radio: list(members) for radio, members in groups.items()}
        self.broadcasters = dict(broadcasters)
        self.tracker = tracker
        self.unicast = unicast
        self.config = config or ForwardingConfig()
        agents = [agent for members in self.groups.values() for agent, _ in members]
        self.stats = ForwardingStats(
            sent=dict.fromkeys(agents, 0), withheld=dict.fromkeys(agents, 0), link_errors=dict.fromkeys(agents, 0)
        )
        self._warned: set[str] = set()  # radios whose failure was logged (once each)

    def forward_frame(self, frame: MocapFrame) -> None:
        """One frame, as the mocap delivered it: through this forwarder's tracker, then to the radios."""
        self.forward(self.tracker.update(frame))

    def forward(self, updated_agents: Iterable[str]) -> None:
        fresh = set(updated_agents)
        stats = self.stats
        stats.frames += 1
        for radio, members in self.groups.items():
            poses, positions, carried = [], [], []
            for agent, ident in members:
                if agent not in fresh or not self.config.enabled:
                    stats.withheld[agent] += 1
                    continue
                position, quaternion = self.tracker.latest_pose(agent)
                if not can_carry(position):
                    stats.withheld[agent] += 1
                    continue
                if self.config.orientation_for(agent) and can_carry(position, quaternion):
                    poses.append((ident, position, quaternion))
                else:
                    positions.append((ident, position))
                carried.append(agent)
            if not carried:
                continue
            packets = encode_poses(poses) + encode_positions(positions)
            try:
                self.broadcasters[radio].send(packets)
            except LinkError as error:  # this radio's Crazyflies miss one frame; the other radios carry on
                for agent in carried:
                    stats.link_errors[agent] += 1
                if radio not in self._warned:
                    self._warned.add(radio)
                    logger.warning("broadcast positions on %s failed: %s", radio, error)
                continue
            stats.packets += len(packets)
            for agent in carried:
                stats.sent[agent] += 1
        if self.unicast is not None:
            self.unicast.forward(fresh)

    def describe(self) -> str:
        """What was forwarded, for the log: the frames seen, the packets, per vehicle the poses sent, withheld,
        failed (the unicast vehicles' with them)."""
        vehicles = self.stats.per_vehicle() + (self.unicast.stats.per_vehicle() if self.unicast is not None else [])
        return f"poses forwarded from {self.stats.frames} frames, {self.stats.packets} broadcast packets: " + ", ".join(
            vehicles
        )

    def close(self) -> None:
        for broadcaster in self.broadcasters.values():
            broadcaster.close()
        if self.unicast is not None:
            self.unicast.close()


def make_pose_forwarder(
    cfg: FlightConfig, links: Mapping[str, VehicleLink], tracker: Tracker
) -> PoseForwarder | BroadcastPoseForwarder:
    """The forwarder `[radio] positions` asks for; raises LinkError (naming the fix) when broadcast cannot
    address the Crazyflies or a broadcaster cannot be opened."""
    # extpose or extpos per vehicle, as its configuration says (docs/lab-config.md §3)
    orientation = ForwardingConfig(orientation_per_agent={v.name: v.send_orientation for v in cfg.vehicles})
    if cfg.radio.positions == "unicast":
        return PoseForwarder(links, tracker, orientation)
    problems = broadcast_problems(cfg)
    if problems:
        raise LinkError('[radio] positions = "broadcast": ' + "; ".join(problems))
    groups = {
        radio: [(cfg.vehicles[k].name, address_byte(cfg.vehicles[k])) for k in members]
        for radio, members in radio_groups(cfg).items()
    }
    broadcast_agents = {agent for members in groups.values() for agent, _ in members}
    rest = {name: link for name, link in links.items() if name not in broadcast_agents}
    # a radio whose links a worker runs: that worker holds the dongle, so it sends the broadcasts too
    workers = {
        radio: link.worker
        for radio, members in groups.items()
        if isinstance(link := links.get(members[0][0]), WorkerLink)
    }
    return BroadcastPoseForwarder(
        groups,
        open_broadcasters(cfg, groups, workers),
        tracker,
        PoseForwarder(rest, tracker, orientation) if rest else None,
        orientation,
    )
