"""`cfswarm mavlink-emulator`: serve N emulated PX4 vehicles on loopback UDP until Ctrl-C."""

from __future__ import annotations

import argparse
import sys
import threading

NAME = "mavlink-emulator"
HELP = (
    "Serve N emulated PX4 vehicles on loopback UDP (system ids 1..N, ports base..base+N-1) that a "
    "MAVLink ground station, cfswarm or MAVSDK connects to with udpout:127.0.0.1:PORT."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--count", type=int, required=True, help="number of vehicles")
    parser.add_argument(
        "--base-port",
        type=int,
        default=14540,
        help="UDP port of system id 1; the others follow (default 14540; 0 picks free ports)",
    )
    parser.add_argument("--host", default="127.0.0.1", help="loopback address to bind (default 127.0.0.1)")
    parser.add_argument(
        "--gcs-port",
        type=int,
        default=None,
        help="also stream to this local UDP port from the start, as PX4 SITL does "
        "(14550 for QGroundControl); without it a vehicle answers whoever speaks first",
    )
    parser.add_argument(
        "--signing-key-file",
        default=None,
        help="file of 64-hex-digit keys, one per vehicle (or one for all): accept only signed traffic",
    )
    parser.add_argument(
        "--faults",
        default="",
        help="link faults for every vehicle, key=value,... e.g. "
        "uplink_latency_ms=20,downlink_loss=0.05,outage=0 (FaultConfig field names)",
    )
    parser.add_argument(
        "--truth-block",
        default=None,
        help="shared-memory truth board to write true ENU poses to (for the NatNet emulator)",
    )
    parser.add_argument(
        "--bodies",
        default=None,
        help="comma-separated rigid-body names on the truth board, one per vehicle (default mav1..)",
    )
    parser.add_argument("--duration", type=float, default=0.0, help="seconds to run (default: until Ctrl-C)")
    parser.add_argument(
        "--flavour",
        choices=("px4", "ardupilot"),
        default="px4",
        help="autopilot behaviour: PX4 OFFBOARD rules (default) or ArduCopter GUIDED",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of estimator drift and link faults")


def run(args: argparse.Namespace) -> int:
    from cfswarm.deploy.commands._signals import stop_on_signals

    with stop_on_signals() as stop:  # before the set-up, whatever the process inherited (docs/flight-operations.md §7)
        return _serve(args, stop)


def _serve(args: argparse.Namespace, stop: threading.Event) -> int:
    from cfswarm.deploy.mavlink_emulator import FaultConfig, MavlinkEmulator
    from cfswarm.deploy.radio.mavlink_signing import load_signing_keys

    board = None
    try:
        faults = FaultConfig.parse(args.faults)
        keys = None
        if args.signing_key_file:
            loaded = [k.secret for k in load_signing_keys(args.signing_key_file)]
            if len(loaded) not in (1, args.count):
                raise ValueError(
                    f"{args.signing_key_file} holds {len(loaded)} keys for {args.count} vehicles; "
                    "write one key per vehicle or a single key for all"
                )
            keys = loaded * args.count if len(loaded) == 1 else loaded
        if args.truth_block:
            from cfswarm.mocap.truth import TruthBoard

            try:
                board = TruthBoard.attach(args.truth_block)
            except FileNotFoundError:
                raise ValueError(f"no truth board {args.truth_block!r}; is the virtual swarm running?") from None
        bodies = args.bodies.split(",") if args.bodies else None
        emulator = MavlinkEmulator(
            args.count,
            args.base_port,
            args.host,
            signing_keys=keys,
            truth_board=board,
            body_names=bodies,
            faults=faults,
            seed=args.seed,
            flavour=args.flavour,
            gcs_ports=args.gcs_port,
        )
        emulator.start()
    except (ValueError, OSError) as exc:
        if board is not None:
            board.close()
        print(f"mavlink-emulator: {exc}", file=sys.stderr)
        return 2
    signed = "signed" if keys else "unsigned"
    for vehicle, url in zip(emulator.vehicles, emulator.urls):
        print(f"system {vehicle.system_id}: {url} ({signed})", flush=True)
    try:
        stop.wait(args.duration if args.duration > 0 else None)
    finally:
        emulator.stop()
        if board is not None:
            board.close()
    for vehicle in emulator.vehicles:
        c, s = vehicle.counters, vehicle.signing_counts()
        print(
            f"system {vehicle.system_id}: {vehicle.mode}, armed={vehicle.armed}, setpoints={c.setpoints}, "
            f"poses fused={c.poses_fused}, commands={c.commands}, malformed={vehicle.dropped.malformed}, "
            f"unknown message ids={vehicle.dropped.unknown_id}, "
            f"rejected unsigned={s.unsigned} bad signature={s.bad_signature}"
        )
    return 0
