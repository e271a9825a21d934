"""What `cfswarm reboot` and `cfswarm off` share: which of a configuration's Crazyflies to switch."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from cfswarm.deploy.commands._question import ask_yes_no
from cfswarm.deploy.station.exit_codes import ExitCode

if TYPE_CHECKING:  # the command line is built without importing the configuration or cflib
    from cfswarm.deploy.config import FlightConfig
    from cfswarm.deploy.radio.cflib_power import Target


def add_vehicle_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", help="flight configuration (TOML): its Crazyflies are switched")
    parser.add_argument(
        "--vehicle",
        action="append",
        default=[],
        metavar="NAME",
        help="only this vehicle (repeat for several); default every Crazyflie of CONFIG",
    )


def chosen_targets(args: argparse.Namespace, command: str) -> list[Target] | ExitCode:
    """The Crazyflies of `args.config` the command switches (all, or those `--vehicle` names), or the exit
    status after printing why not (a bad configuration, an unknown name, a MAVLink vehicle, none at all)."""
    from cfswarm.deploy.commands._flight import load_flight_config

    cfg = load_flight_config(args.config)
    if cfg is None:
        return ExitCode.USAGE
    chosen = _targets(cfg, args.vehicle, command)
    if chosen is None:
        return ExitCode.USAGE
    if not chosen:
        print(f"{command}: {args.config} has no Crazyflie", file=sys.stderr)
        return ExitCode.USAGE
    return chosen


def _targets(cfg: FlightConfig, names: list[str], command: str) -> list[Target] | None:
    from cfswarm.deploy.radio.cflib_power import Target

    by_name = {v.name: v for v in cfg.vehicles}
    unknown = [n for n in names if n not in by_name]
    if unknown:
        print(
            f"{command}: no vehicle named {', '.join(map(repr, unknown))} in the configuration "
            f"(it has {', '.join(by_name)})",
            file=sys.stderr,
        )
        return None
    chosen = [by_name[n] for n in names] if names else list(cfg.vehicles)
    others = [v.name for v in chosen if v.backend != "crazyflie"]
    if others and names:
        print(
            f"{command}: {', '.join(others)} {'is' if len(others) == 1 else 'are'} not a Crazyflie; "
            f"switch MAVLink vehicles at the autopilot",
            file=sys.stderr,
        )
        return None
    return [Target(v.name, v.uri) for v in chosen if v.backend == "crazyflie"]


def ask_to_reboot(names: list[str], assume_yes: bool) -> bool:
    """Preflight found `names` locked: reboot them? Yes with `assume_yes`; else asks on a terminal, and
    without one says how to do it by hand."""
    listed = ", ".join(names)
    if assume_yes:
        print(f"preflight: {listed} locked: rebooting (--yes)")
        return True
    if not sys.stdin.isatty():
        print(f"preflight: {listed} locked; reboot with `cfswarm reboot CONFIG` (or fly with --yes)", file=sys.stderr)
        return False
    return ask_yes_no(f"preflight: {listed} locked (only a reboot clears that). Reboot now? [y/N] ")
