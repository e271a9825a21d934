"""`cfswarm fly CONFIG`: the lab flight (real Crazyflies, real mocap)."""

from __future__ import annotations

import argparse

NAME = "fly"
HELP = "fly a mission with the vehicles and mocap of CONFIG: connect, preflight, take off, mission, land"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", help="flight configuration (TOML), e.g. deploy/configs/lab_a3t3o2.toml")
    parser.add_argument("--log", help="flight log path (default: <logging.folder>/<UTC time>.mcap)")
    parser.add_argument("--no-view", action="store_true", help="no live table (it is also off without a terminal)")


def run(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    from cfswarm.deploy.commands._flight import print_summary
    from cfswarm.deploy.config import ConfigError, load_config
    from cfswarm.deploy.radio.base import LinkError
    from cfswarm.deploy.radio.factory import VehicleSwarm
    from cfswarm.deploy.station.runner import FlightAborted, fly, mocap_source
    from cfswarm.mocap.source import MocapError

    try:
        cfg = load_config(args.config)
    except ConfigError as error:
        print(error, file=sys.stderr)
        return 2
    try:
        source = mocap_source(cfg)
    except MocapError as error:
        print(f"fly: {error}", file=sys.stderr)
        return 2
    try:
        with VehicleSwarm(cfg.vehicles) as swarm:
            summary = fly(cfg, swarm, source, "fly", Path(args.log) if args.log else None,
                          config_text=Path(args.config).read_text(),
                          show_view=not args.no_view and sys.stdout.isatty())
    except (FlightAborted, LinkError, MocapError) as error:
        print(f"fly: {error}", file=sys.stderr)
        return 1
    finally:
        source.close()
    if summary.preflight.passed:
        print("note: the e-stop watchdog stays armed after landing (the firmware cannot disarm it), so every "
              "Crazyflie locks about a second after the links close: power-cycle them before the next flight")
    return print_summary(summary)
