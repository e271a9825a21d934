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

    from cfswarm.deploy.commands._flight import FLIGHT_ERRORS, load_flight_config, mocap_and_vehicles, print_summary
    from cfswarm.deploy.station.runner import fly

    cfg = load_flight_config(args.config)
    if cfg is None:
        return 2
    try:
        with mocap_and_vehicles(cfg) as (source, swarm):
            summary = fly(cfg, swarm, source, "fly", Path(args.log) if args.log else None,
                          config_text=Path(args.config).read_text(),
                          show_view=not args.no_view and sys.stdout.isatty())
    except FLIGHT_ERRORS as error:
        print(f"fly: {error}", file=sys.stderr)
        return 1
    if summary.preflight.passed:
        print("note: the e-stop watchdog stays armed after landing (the firmware cannot disarm it), so every "
              "Crazyflie locks about a second after the links close: power-cycle them before the next flight")
    return print_summary(summary)
