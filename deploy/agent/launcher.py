"""`cfswarm dry-run --distributed`: `cfswarm agent` processes on loopback, one per team of `[distribution]
agents_per_process` vehicles (one each by default; docs/distribution.md §5, §9).

The launcher writes, in a private temporary folder, a new flight key and the flight configuration with a loopback
`[distribution]` section (mode zenoh, the station on a free loopback port, a fresh prefix), starts the agents,
and on exit stops them (SIGTERM, then SIGKILL) and removes the folder, key included. The dry-run (`JoinedAgents`)
then opens the station's end of the flight and waits until every agent is ready, all before its virtual lab
starts: the agents' mesh forms when the station joins, and at 49 agents that took 97-118 s and 38 s of their CPU
on the loaded 2-core machine, which starved a lab's connected radios into losing their links. The agents run at a
lower CPU priority than the lab and the station: on a loaded machine an agent that misses a step hovers its
vehicle for that step (and the log keeps its late answer), a starved virtual radio or mocap emulator loses
vehicles.
"""

from __future__ import annotations

import contextlib
import dataclasses
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import tomli_w

from cfswarm.consensus.zenoh_transport import write_flight_key
from cfswarm.deploy.config import DistributionConfig, FlightConfig, config_to_dict

STOP_WAIT_S = 10.0
MESH_WAIT_S = 240.0  # every local agent ready: 97-118 s at 49 on the loaded 2-core machine (BENCHMARKS.md)
AGENT_NICENESS = 5  # `cfswarm agent --nice`: below the station and the virtual lab, well above a nice-19 batch job


def free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def agent_command(config: Path, names: Sequence[str]) -> list[str]:
    cfswarm = str(Path(sys.executable).with_name("cfswarm"))
    named = [argument for name in names for argument in ("--name", name)]
    return [cfswarm, "agent", str(config), *named, "--nice", str(AGENT_NICENESS)]


def agent_teams(cfg: FlightConfig) -> list[tuple[str, ...]]:
    """The vehicles' names in order, in teams of [distribution] agents_per_process (the last one may be smaller)."""
    names = [vehicle.name for vehicle in cfg.vehicles]
    size = cfg.distribution.agents_per_process
    return [tuple(names[k : k + size]) for k in range(0, len(names), size)]


@contextlib.contextmanager
def local_agents(cfg: FlightConfig, cwd: Path) -> Iterator[tuple[FlightConfig, dict[str, subprocess.Popen]]]:
    """(the flight's config with its loopback [distribution] section, the agent processes by their vehicles'
    names, comma-separated)."""
    folder = Path(tempfile.mkdtemp(prefix="cfswarm-agents-"))  # mode 0700
    processes: dict[str, subprocess.Popen] = {}
    try:
        key = folder / "flight.key"
        write_flight_key(key)
        distribution = DistributionConfig(
            mode="zenoh",
            key_file=str(key),
            station=f"tcp/127.0.0.1:{free_loopback_port()}",
            listen="tcp/127.0.0.1:0",
            prefix=f"cfswarm/dry-run-{secrets.token_hex(4)}",
            round_deadline_s=cfg.distribution.round_deadline_s,
            reply_deadline_s=cfg.distribution.reply_deadline_s,
            agents_per_process=cfg.distribution.agents_per_process,
        )
        flight = dataclasses.replace(cfg, distribution=distribution)
        config = folder / "flight.toml"  # its paths are absolute (config_to_dict keeps them resolved)
        config.write_text(tomli_w.dumps(config_to_dict(flight)))
        for team in agent_teams(cfg):
            processes[",".join(team)] = subprocess.Popen(
                agent_command(config, team), cwd=cwd, stdout=subprocess.DEVNULL, stderr=None
            )
        yield flight, processes
    finally:
        for process in processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)
        for process in processes.values():
            try:
                process.wait(STOP_WAIT_S)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        shutil.rmtree(folder, ignore_errors=True)


class JoinedAgents:
    """`local_agents` and the station's end of their flight (`distributed_pipeline`), every agent ready, as a context
    for before the virtual lab and the radios start (docs/distribution.md §5). Inside: `cfg`, the flight's config
    with its loopback [distribution]; `processes`, the agent processes by their vehicles' names (comma-separated);
    `pipeline`, for `fly(pipeline=...)`. Entering raises FlightAborted naming the agents not ready within
    MESH_WAIT_S, or a policy that cannot fly."""

    def __init__(self, cfg: FlightConfig, cwd: Path):
        self.cfg = cfg
        self._cwd = cwd
        self.processes: dict[str, subprocess.Popen] = {}
        self.pipeline: Any = None
        self._stack = contextlib.ExitStack()

    def __enter__(self) -> JoinedAgents:
        from cfswarm.deploy.station.loop import Seeds
        from cfswarm.deploy.station.runner import FlightAborted, distributed_pipeline, make_policy

        with contextlib.ExitStack() as stack:
            self.cfg, self.processes = stack.enter_context(local_agents(self.cfg, self._cwd))
            seeds = Seeds.from_mission_seed(self.cfg.mission.seed)  # fly's, from the same mission
            try:
                policy, environment = make_policy(self.cfg, seeds.policy)
            except ValueError as error:  # PolicyFileError, PolicyMismatchError
                raise FlightAborted(f"mission.policy = {self.cfg.mission.policy!r} cannot fly: {error}") from None
            self.pipeline = distributed_pipeline(self.cfg, policy, environment, seeds, MESH_WAIT_S)
            stack.callback(self.pipeline.close)
            self._stack = stack.pop_all()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stack.close()
