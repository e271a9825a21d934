"""`cfswarm mocap-emulator`: serve rigid bodies over OptiTrack NatNet 3.0 (unicast, 127.0.0.1).

The bodies are those of a running virtual swarm (`--truth-block`, the shared-memory name its
TruthBoard reports) or fixed ones given with `--body`. Any NatNet client, e.g. libmotioncapture
with type optitrack, hostname 127.0.0.1 and port_command = --command-port, reads them as from Motive.
"""

from __future__ import annotations

import argparse
import sys
import threading

from cfswarm.deploy.commands._arguments import integer

NAME = "mocap-emulator"
HELP = "serve a virtual swarm's (or fixed) rigid bodies as an OptiTrack Motive NatNet 3.0 server on 127.0.0.1"


def _floats(text: str, count: int, what: str) -> tuple[float, ...]:
    values = tuple(float(v) for v in text.split(","))
    if len(values) != count:
        raise argparse.ArgumentTypeError(f"{what} needs {count} comma-separated numbers, got {text!r}")
    return values


def _body(text: str):
    from cfswarm.mocap.frame import BodyPose

    name, _, position = text.partition("=")
    if not name or not position:
        raise argparse.ArgumentTypeError(f"--body wants NAME=X,Y,Z, got {text!r}")
    return name, BodyPose(_floats(position, 3, "--body position"))


def _occlusion(text: str):
    from cfswarm.mocap.emulator import Occlusion

    try:
        body, start, duration = text.split(":")
        return Occlusion(body, float(start), float(duration))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--occlude wants BODY:START_S:DURATION_S, got {text!r}") from None


def _extra(text: str):
    from cfswarm.mocap.emulator import ExtraBody

    name, pose = _body(text)
    return ExtraBody(name, pose.position)


def _pair(text: str) -> tuple[str, str]:
    old, _, new = text.partition("=")
    if not old or not new:
        raise argparse.ArgumentTypeError(f"wants NAME=OTHER_NAME, got {text!r}")
    return old, new


def add_arguments(parser: argparse.ArgumentParser) -> None:
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--truth-block", help="shared-memory block name of a running virtual swarm's TruthBoard")
    source.add_argument(
        "--body", type=_body, action="append", metavar="NAME=X,Y,Z", help="a fixed rigid body (repeat for more)"
    )
    parser.add_argument(
        "--command-port", type=integer(1, 65535), default=1510, help="NatNet command port (Motive: 1510)"
    )
    parser.add_argument(
        "--data-port", type=integer(1, 65535), default=1511, help="unicast data port clients bind (Motive: 1511)"
    )
    parser.add_argument("--rate", type=float, default=100.0, help="frame rate, 100 to 360 Hz")
    parser.add_argument("--position-noise", type=float, default=0.0, metavar="M", help="std of position noise")
    parser.add_argument("--orientation-noise", type=float, default=0.0, metavar="RAD", help="std per axis")
    parser.add_argument("--latency-ms", type=float, default=0.0, help="delay before each frame is sent")
    parser.add_argument("--drop", type=float, default=0.0, metavar="P", help="probability that a frame is dropped")
    parser.add_argument(
        "--occlude",
        type=_occlusion,
        action="append",
        default=[],
        metavar="BODY:START:DURATION",
        help="report BODY untracked from START s for DURATION s",
    )
    parser.add_argument(
        "--extra",
        type=_extra,
        action="append",
        default=[],
        metavar="NAME=X,Y,Z",
        help="an extra static body that is not in the swarm",
    )
    parser.add_argument(
        "--rename",
        type=_pair,
        action="append",
        default=[],
        metavar="NAME=REPORTED",
        help="report body NAME under another name",
    )
    parser.add_argument(
        "--alias",
        type=_pair,
        action="append",
        default=[],
        metavar="NAME=ALIAS",
        help="report body NAME a second time under ALIAS",
    )
    parser.add_argument("--seed", type=integer(0), default=0, help="seed of the noise and drop draws")
    parser.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")


def run(args: argparse.Namespace) -> int:
    from cfswarm.deploy.commands._signals import stop_on_signals

    with stop_on_signals() as stop:  # before the set-up, whatever the process inherited (docs/flight-operations.md §7)
        return _serve(args, stop)


def _serve(args: argparse.Namespace, stop: threading.Event) -> int:
    from cfswarm.mocap.emulator import EmulatorConfig, NatNetEmulator
    from cfswarm.mocap.truth import TruthBoard

    try:
        config = EmulatorConfig(
            command_port=args.command_port,
            data_port=args.data_port,
            rate_hz=args.rate,
            position_noise_m=args.position_noise,
            orientation_noise_rad=args.orientation_noise,
            latency_ms=args.latency_ms,
            drop_probability=args.drop,
            occlusions=tuple(args.occlude),
            extra_bodies=tuple(args.extra),
            renames=dict(args.rename),
            aliases=dict(args.alias),
            seed=args.seed,
        )
    except ValueError as error:
        print(f"cfswarm mocap-emulator: {error}", file=sys.stderr)
        return 2
    if args.truth_block:
        try:
            board = TruthBoard.attach(args.truth_block)
        except FileNotFoundError:
            print(
                f"cfswarm mocap-emulator: no truth board {args.truth_block!r}; is the virtual swarm running?",
                file=sys.stderr,
            )
            return 2
    else:
        board = TruthBoard.create([name for name, _ in args.body])
        board.write(dict(args.body))
    try:
        emulator = NatNetEmulator(config, board)
    except (ValueError, OSError) as error:
        board.close()
        print(f"cfswarm mocap-emulator: {error}", file=sys.stderr)
        return 2
    print(
        f"NatNet 3.0 on 127.0.0.1: command port {config.command_port}, data port {config.data_port}, "
        f"{config.rate_hz:g} Hz, bodies {[b.reported_name for b in emulator.bodies]}",
        flush=True,
    )
    try:
        emulator.run(args.duration, stop)
    finally:
        emulator.close()
        board.close()
    return 0
