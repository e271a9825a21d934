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

    from cfswarm.deploy.commands._flight import FLIGHT_ERRORS, load_flight_config, mocap_and_vehicles, print_preflight
    from cfswarm.deploy.station.runner import fly
    from cfswarm.deploy.station.virtual_lab import VirtualLab

    cfg = load_flight_config(args.config)
    if cfg is None:
        return 2
    print(f"{args.config}: configuration valid ({len(cfg.vehicles)} vehicles, {cfg.mocap.type} at {cfg.mocap.host})")
    with contextlib.ExitStack() as stack:
        if args.dry_run:
            cfg = stack.enter_context(VirtualLab(cfg)).cfg
        try:
            source, swarm = stack.enter_context(mocap_and_vehicles(cfg))
            summary = fly(cfg, swarm, source, "check", check_only=True, show_view=False)
        except FLIGHT_ERRORS as error:
            print(f"check: {error}", file=sys.stderr)
            return 1
    print_preflight(summary.preflight)
    print("preflight passed: ready to fly" if summary.preflight.passed else "preflight FAILED: do not fly")
    return 0 if summary.preflight.passed else 1
