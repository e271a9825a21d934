"""`cfswarm agent CONFIG --name cf3 [--name cf4 ...]`: the brains of one or more vehicles as one process, a team of
agents on one Zenoh session (docs/distribution.md §5, §9).

It joins the flight named by CONFIG's `[distribution]` section (mode = "zenoh"), answers every policy step
the station publishes with each member's action, and runs until SIGINT, SIGTERM or SIGHUP, or --duration.
"""

from __future__ import annotations

import argparse
import gc
import logging
import os
import sys
import threading
from pathlib import Path

from cfswarm.deploy.commands._arguments import integer

NAME = "agent"
HELP = "run the agents (GP node, consensus rounds, policy) of one or more vehicles of a distributed flight over Zenoh"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", type=Path, help="the flight configuration ([distribution] mode = 'zenoh')")
    parser.add_argument(
        "--name",
        required=True,
        action="append",
        help="a vehicle this process flies (a [[vehicles]] name); repeat it for a team of agents in one process",
    )
    parser.add_argument(
        "--seed", type=integer(0), default=None, help="the flight's mission seed (default: the config's)"
    )
    parser.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    parser.add_argument(
        "--nice",
        type=integer(0, 19),
        default=0,
        metavar="N",
        help="lower this process's CPU priority by N (os.nice) before it starts: agents sharing a machine with the "
        "station yield to it (cfswarm dry-run --distributed uses 5)",
    )


def run(args: argparse.Namespace) -> int:
    os.nice(args.nice)  # first: the imports and the policy's loading below are most of an agent's start-up CPU
    from cfswarm.deploy.commands._signals import stop_on_signals

    # Installed before the set-up, whatever the process inherited (docs/flight-operations.md §7): a signal during
    # the policy's loading or the wait for the other members ends the agent as soon as the set-up is done.
    with stop_on_signals() as stop:
        return _serve(args, stop)


def _serve(args: argparse.Namespace, stop: threading.Event) -> int:
    from threadpoolctl import threadpool_limits

    from cfswarm.consensus.zenoh_transport import DistributionError
    from cfswarm.deploy.agent.process import AgentTeam
    from cfswarm.deploy.agent.settings import participant_settings
    from cfswarm.deploy.config import ConfigError, load_config
    from cfswarm.deploy.station.loop import Seeds
    from cfswarm.deploy.station.runner import make_policy

    try:
        cfg = load_config(args.config)
    except ConfigError as error:
        print(f"cfswarm agent: {error}", file=sys.stderr)
        return 2
    names = [v.name for v in cfg.vehicles]
    for name in args.name:
        if name not in names:
            print(
                f"cfswarm agent: --name {name!r} is not a vehicle of {args.config} ({', '.join(names)})",
                file=sys.stderr,
            )
            return 2
    if len(set(args.name)) != len(args.name):
        print(f"cfswarm agent: --name {sorted(args.name)}: name each vehicle once", file=sys.stderr)
        return 2
    if cfg.distribution.mode != "zenoh":
        print(
            f"cfswarm agent: {args.config} has [distribution] mode = {cfg.distribution.mode!r}: set mode = 'zenoh'",
            file=sys.stderr,
        )
        return 2
    seeds = Seeds.from_mission_seed(cfg.mission.seed if args.seed is None else args.seed)
    try:
        settings = participant_settings(cfg, station=False)
        policy, environment = make_policy(cfg, seeds.policy)
    except (DistributionError, ValueError) as error:
        print(f"cfswarm agent: {error}", file=sys.stderr)
        return 2
    if "torch" in sys.modules:  # an exported actor: its own row's forward pass, on one thread (docs/distribution.md §8)
        import torch

        torch.set_num_threads(1)
    team = ",".join(args.name)
    logging.basicConfig(level=logging.WARNING, format=f"{team}: %(levelname)s %(message)s")
    if args.duration is not None:
        timer = threading.Timer(args.duration, stop.set)
        timer.daemon = True
        timer.start()
    agents = AgentTeam(cfg, [names.index(name) for name in args.name], policy, environment, settings, seeds.policy)
    # An agent process answers steps and nothing else: its set-up's objects (numpy, scipy, torch, the policy, Zenoh)
    # are frozen out of the cyclic collector. A full collection over them took 180-270 ms in each team process of a
    # 49-agent flight (measured in their set-up, load 10): one in a step would hold the team past its round's
    # deadline (docs/distribution.md §9; the station does the same, docs/radio-model.md §12). What the steps allocate
    # is still collected.
    gc.freeze()
    # BLAS on one thread, as in the station's flight (docs/flight-operations.md §8): an agent's products are of 40 x 40
    # states and its team's rows, too small to share out, and a pool's helper thread per core, busy-waiting after each
    # product, competes with the other agent processes (7 team processes at 49 agents: a first step's belief maps took
    # 144-190 ms of wall time for 6.6 ms of CPU).
    try:
        print(f"agent {team} joined {settings.prefix} (listening on {settings.listen[0]})", flush=True)
        with threadpool_limits(limits=1, user_api="blas"):
            stats = agents.run(stop)
    finally:
        agents.close()
    print(
        f"agent {team}: {stats.steps} steps answered, {stats.skipped} skipped, refused {stats.rejected or 'none'}",
        flush=True,
    )
    return 0
