"""`cfswarm check CONFIG`: connect, run the preflight checks, report; never takes off."""

from __future__ import annotations

import argparse

NAME = "check"
HELP = ("validate CONFIG, connect every vehicle and the mocap, run the preflight checks and report; "
        "never takes off (--dry-run checks against the virtual swarm instead)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", help="flight configuration (TOML)")
    parser.add_argument("--dry-run", action="store_true",
                        help="check against virtual Crazyflies and the NatNet emulator on loopback")


def run(args: argparse.Namespace) -> int:
    import contextlib
    import sys

    from cfswarm.deploy.commands._flight import print_preflight
    from cfswarm.deploy.config import ConfigError, load_config
    from cfswarm.deploy.radio.base import LinkError
    from cfswarm.deploy.radio.factory import VehicleSwarm
    from cfswarm.deploy.station.runner import FlightAborted, fly, mocap_source
    from cfswarm.deploy.station.virtual_lab import VirtualLab
    from cfswarm.mocap.source import MocapError

    try:
        cfg = load_config(args.config)
    except ConfigError as error:
        print(error, file=sys.stderr)
        return 2
    print(f"{args.config}: configuration valid ({len(cfg.vehicles)} vehicles, {cfg.mocap.type} at {cfg.mocap.host})")
    with contextlib.ExitStack() as stack:
        if args.dry_run:
            cfg = stack.enter_context(VirtualLab(cfg)).cfg
        source = mocap_source(cfg)
        stack.callback(source.close)
        try:
            swarm = stack.enter_context(VehicleSwarm(cfg.vehicles))
            summary = fly(cfg, swarm, source, "check", check_only=True, show_view=False)
        except (FlightAborted, LinkError, MocapError) as error:
            print(f"check: {error}", file=sys.stderr)
            return 1
    print_preflight(summary.preflight)
    print("preflight passed: ready to fly" if summary.preflight.passed else "preflight FAILED: do not fly")
    return 0 if summary.preflight.passed else 1
