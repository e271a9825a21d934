"""Participants of a flight over real Zenoh sessions on loopback, closed after each test; and the pieces of a
distributed flight that the agent tests share (a config, step inputs, teams in this process, the replay check)."""

from __future__ import annotations

import secrets
import socket
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import pytest
import zenoh

from cfswarm.consensus.zenoh_transport import FlightBus, ZenohSettings, write_flight_key, zenoh_config
from cfswarm.deploy.agent.process import AgentTeam
from cfswarm.deploy.agent.settings import participant_settings
from cfswarm.deploy.config import FlightConfig, default_dry_run_config_path
from cfswarm.deploy.station.loop import Seeds
from cfswarm.deploy.station.planner import PolicyPipeline, StepInputs
from cfswarm.deploy.station.runner import make_policy


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


class Flight:
    """Participants of one test flight: the first listens on a loopback port, the others connect to it
    (gossip introduces them to each other); outsiders are plain Zenoh sessions on the same port."""

    def __init__(self) -> None:
        self.key = secrets.token_bytes(32)
        self.prefix = f"cfswarm/test-{secrets.token_hex(4)}"
        self.hub = f"tcp/127.0.0.1:{free_tcp_port()}"
        self.opened: list[FlightBus] = []
        self.outsiders: list[zenoh.Session] = []

    def settings(self, first: bool, key: bytes | None = None) -> ZenohSettings:
        return ZenohSettings(
            prefix=self.prefix,
            key=key or self.key,
            listen=(self.hub,) if first else (f"tcp/127.0.0.1:{free_tcp_port()}",),
            connect=() if first else (self.hub,),
        )

    def participant(self, hosted: int | tuple[int, ...], participants) -> FlightBus:
        """A session hosting one participant, or a team (a tuple of them)."""
        bus = FlightBus(
            self.settings(not self.opened), hosted if isinstance(hosted, tuple) else (hosted,), participants
        )
        self.opened.append(bus)
        return bus

    def isolated(self, me: int, participants) -> FlightBus:
        """A participant of this flight on a network of its own: it listens, nobody connects (a partition)."""
        settings = ZenohSettings(prefix=self.prefix, key=self.key, listen=(f"tcp/127.0.0.1:{free_tcp_port()}",))
        bus = FlightBus(settings, (me,), participants)
        self.opened.append(bus)
        return bus

    def outsider(self) -> zenoh.Session:
        session = zenoh.open(
            zenoh_config(ZenohSettings(prefix=self.prefix, key=secrets.token_bytes(32), connect=(self.hub,)))
        )
        self.outsiders.append(session)
        return session

    def close(self) -> None:
        for session in self.outsiders:
            session.close()
        for bus in self.opened:
            bus.close()


@pytest.fixture
def flight() -> Iterator[Flight]:
    opened = Flight()
    yield opened
    opened.close()


class DistributedFlight:
    """What the agent tests share: the dry-run's configuration flown over Zenoh on loopback, random step inputs,
    teams of agents started in this process, and the check that the in-process pipeline replays a flight."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory

    def config(self, name: str, round_deadline_s: float, reply_deadline_s: float, extra: str = "") -> Path:
        """The dry-run's config with a Zenoh [distribution] section on a free loopback port and a fresh key."""
        port = free_tcp_port()
        key = self.directory / "flight.key"
        write_flight_key(key)
        path = self.directory / f"{name}.toml"
        path.write_text(
            default_dry_run_config_path().read_text()
            + f'\n[distribution]\nmode = "zenoh"\nkey_file = "{key}"\nstation = "tcp/127.0.0.1:{port}"\n'
            + f'prefix = "cfswarm/test-{name}-{port}"\nround_deadline_s = {round_deadline_s}\n'
            + f"reply_deadline_s = {reply_deadline_s}\n{extra}"
        )
        return path

    @staticmethod
    def step_inputs(step: int, n: int, seed: int, spread: float = 0.4) -> StepInputs:
        """Step `step`'s inputs: positions within +-spread (0.4 keeps every agent in range of the others)."""
        rng = np.random.default_rng(seed + step)
        return StepInputs(
            step,
            1_000_000_000 + step * 200_000_000,
            rng.uniform(-spread, spread, (n, 2)),
            np.ones(n, dtype=bool),
            rng.uniform(-0.05, 0.05, (n, 2)),
        )

    @staticmethod
    def start_teams(
        cfg: FlightConfig, seeds: Seeds, teams: Sequence[Sequence[int]], kind=lambda members: AgentTeam
    ) -> list[AgentTeam]:
        """Each team on its own Zenoh session in this process, built in parallel (each waits for the others);
        `kind(members)` is the class a team is made of."""
        built: list[AgentTeam | BaseException | None] = [None] * len(teams)

        def build(k: int) -> None:
            try:
                policy, environment = make_policy(cfg, seeds.policy)
                settings = participant_settings(cfg, station=False)
                built[k] = kind(teams[k])(cfg, list(teams[k]), policy, environment, settings, seeds.policy)
            except BaseException as error:  # noqa: BLE001 - reported below, on the test's thread
                built[k] = error

        builders = [threading.Thread(target=build, args=(k,)) for k in range(len(teams))]
        for builder in builders:
            builder.start()
        for builder in builders:
            builder.join(60.0)
        started = [team for team in built if isinstance(team, AgentTeam)]
        if len(started) != len(teams):
            for team in started:
                team.close()
            raise AssertionError(f"teams did not start: {built}")
        return started

    @staticmethod
    def assert_replays_bit_for_bit(flown: Sequence, replayed: Sequence) -> None:
        """The in-process pipeline's plans `replayed` have the flown plans' GP states, actions and images."""
        assert len(replayed) == len(flown)
        for step, (plan, again) in enumerate(zip(flown, replayed)):
            for field in ("matrices", "vectors", "mean", "std", "samples"):
                assert np.array_equal(getattr(again.beliefs, field), getattr(plan.beliefs, field), equal_nan=True), (
                    step,
                    field,
                )
            assert np.array_equal(again.actions, plan.actions, equal_nan=True), (step, again.actions, plan.actions)
            assert np.array_equal(again.observation.images, plan.observation.images, equal_nan=True), step

    @staticmethod
    def replay(cfg: FlightConfig, seeds: Seeds, station, inputs: Sequence[StepInputs]) -> list:
        """The in-process pipeline's plans of `inputs`, given what the station recorded of the rounds."""
        policy, environment = make_policy(cfg, seeds.policy)
        replay = PolicyPipeline(cfg, policy, environment, seeds.sensor)
        replay.heard, replay.missing, replay.fresh = station.heard, station.missing, station.fresh
        return [replay.plan(step) for step in inputs]


@pytest.fixture
def distributed(tmp_path) -> DistributedFlight:
    return DistributedFlight(tmp_path)
