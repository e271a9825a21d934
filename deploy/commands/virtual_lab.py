"""`cfswarm virtual-lab CONFIG --write-config OUT.toml`: serve CONFIG's whole lab on loopback until stopped.

The lab is the dry-run's (deploy/station/virtual_lab.py): its Crazyflies as virtual Crazyflies that
unmodified cflib reaches over udp://, its MAVLink vehicles on the PX4-style emulator, and the NatNet
emulator on the same truth board. OUT.toml is CONFIG with only the addresses changed; `cfswarm check`,
`fly`, `reboot` and any cflib program use it as often as they like while the lab runs, so a whole
session (check, fly, reboot, fly again) is rehearsed against vehicles that keep their state.

Faults for a rehearsal are options (a vehicle that needs arming, swapped or misaligned rigid bodies,
link faults), and lines on standard input change them while the lab runs: `VEHICLE key=value,...`
(FaultConfig fields, e.g. `cf2 outage=1`), `VEHICLE reboot` (a power cycle by hand) or `swap A B`
(the mocap reports A's and B's rigid bodies under each other's names; again to undo).
"""

from __future__ import annotations

import argparse

NAME = "virtual-lab"
HELP = (
    "serve CONFIG's lab on loopback (virtual Crazyflies, MAVLink vehicles, NatNet emulator on one truth "
    "board) until stopped, and write the re-addressed config that check, fly and cflib programs use"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", help="the lab's flight configuration (TOML)")
    parser.add_argument(
        "--write-config",
        required=True,
        metavar="OUT.toml",
        help="where to write CONFIG re-addressed onto this virtual lab",
    )
    faults = parser.add_argument_group("faults of the rehearsal")
    faults.add_argument(
        "--require-arming",
        default="",
        metavar="NAMES",
        help="comma-separated vehicle names (or 'all') whose firmware needs an arming request",
    )
    faults.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="VEHICLE:FAULTS",
        help="link or vehicle faults of one Crazyflie from the start, e.g. cf2:downlink_loss=0.1",
    )
    faults.add_argument(
        "--swap-bodies",
        action="append",
        default=[],
        metavar="A,B",
        help="the mocap reports vehicle A's rigid body under B's name and B's under A's",
    )
    faults.add_argument(
        "--misalign",
        action="append",
        default=[],
        metavar="VEHICLE:DEG",
        help="the mocap reports VEHICLE's body frame turned DEG degrees in yaw from its Crazyflie",
    )
    faults.add_argument(
        "--deck",
        action="append",
        default=[],
        metavar="VEHICLE:DECK[,DECK]",
        help="decks seated on a virtual Crazyflie (deck.* driver names, e.g. cf1:bcLighthouse4)",
    )


def run(args: argparse.Namespace) -> int:
    import gc
    import sys
    import threading
    from pathlib import Path

    from cfswarm.deploy.commands._flight import load_flight_config
    from cfswarm.deploy.commands._signals import stop_on_signals
    from cfswarm.deploy.station.virtual_lab import LabFaults, VirtualLab

    cfg = load_flight_config(args.config)
    if cfg is None:
        return 2
    try:
        lab_faults = LabFaults.parse(cfg, args.require_arming, args.fault, args.swap_bodies, args.misalign, args.deck)
    except ValueError as error:
        print(f"virtual-lab: {error}", file=sys.stderr)
        return 2
    out = Path(args.write_config)
    with stop_on_signals() as stop:
        try:
            with VirtualLab(cfg, lab_faults=lab_faults) as lab:
                lab.write_config(Path(args.config), out)
                gc.freeze()  # a lab process: no full collection may stop its vehicles at once (docs/radio-model.md §12)
                for vehicle in lab.cfg.vehicles:
                    print(f"{vehicle.name} {vehicle.uri} rigid body {vehicle.rigid_body!r}", flush=True)
                print(
                    f"mocap optitrack at {lab.cfg.mocap.host} (NatNet emulator, command port "
                    f"{lab.cfg.mocap.options['port_command']}; truth board {lab.board.block_name})",
                    flush=True,
                )
                print(
                    f"ready: wrote {out}; `cfswarm check {out}` and `cfswarm fly {out}` use this lab; Ctrl-C stops it",
                    flush=True,
                )
                commands = threading.Thread(target=_obey_stdin, args=(lab, stop), name="virtual-lab-stdin", daemon=True)
                commands.start()
                while not stop.wait(0.2):
                    if not lab.alive():
                        print("virtual-lab: the NatNet emulator process died; stopping the lab", file=sys.stderr)
                        return 1
        except (OSError, RuntimeError, ValueError) as error:
            print(f"virtual-lab: {error}", file=sys.stderr)
            return 1
    print("virtual-lab stopped", flush=True)
    return 0


def _obey_stdin(lab, stop) -> None:
    """One command per line until end of input (a lab started without a terminal just keeps running)."""
    import sys

    for line in sys.stdin:
        if stop.is_set():
            return
        line = line.strip()
        if not line:
            continue
        try:
            print(lab.command(line), flush=True)
        except ValueError as error:
            print(f"virtual-lab: {error}", file=sys.stderr, flush=True)
