"""`cfswarm replay LOG [--verify] [--foxglove]`: re-run a flight's pipeline from its recorded inputs."""

from __future__ import annotations

import argparse

from cfswarm.deploy.commands._arguments import integer

NAME = "replay"
HELP = (
    "re-run a flight log's pipeline from its recorded inputs; --verify checks that GP states, actions and "
    "setpoints are bit-identical and names the first divergence; --foxglove plays the log to Foxglove"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from cfswarm.deploy.recording.live import DEFAULT_PORT

    parser.add_argument("log", help="a flight log (.mcap) written by cfswarm fly or dry-run")
    parser.add_argument("--verify", action="store_true", help="compare every recorded output with the re-run")
    parser.add_argument(
        "--foxglove",
        action="store_true",
        help="then play the log to a Foxglove WebSocket on 127.0.0.1 at real-time speed",
    )
    parser.add_argument(
        "--port",
        type=integer(0, 65535),
        default=DEFAULT_PORT,
        help=f"Foxglove WebSocket port (default {DEFAULT_PORT}; 0: a free one, printed)",
    )


def run(args: argparse.Namespace) -> int:
    import sys

    from cfswarm.deploy.station.replay import ReplayError, replay

    try:
        report = replay(args.log, verify=args.verify)
    except ReplayError as error:
        print(f"cfswarm replay: {error}", file=sys.stderr)
        return 2
    print(
        f"replayed {report.ticks} ticks, {report.steps} policy steps of {report.log_span_s:.1f} s in "
        f"{report.wall_s:.2f} s ({report.speed:.0f}x real time)"
    )
    status = 0
    if args.verify:
        if report.divergence is not None:
            print(f"NOT identical: {report.divergence}")
            if report.policy_changed:
                print(f"note: the policy's code changed since the flight ({report.policy_changed})")
            if report.software_changed:
                print(f"note: {report.software_changed}; bit-exactness holds within one version")
            status = 1
        elif not report.identical:
            print(f"nothing to compare: the log holds no {[t for t, n in report.compared.items() if not n]}")
            status = 1
        else:
            counts = ", ".join(f"{n} {topic}" for topic, n in report.compared.items())
            print(f"bit-identical: {counts}")
        if report.truncated_tail:
            print("note: the log's last tick was cut short (its writer died mid-tick): that tick was not compared")
    if args.foxglove and status == 0:
        from cfswarm.deploy.recording.playback import play_to_foxglove
        from cfswarm.deploy.recording.reader import FlightLog

        with FlightLog.open(args.log) as log:
            try:
                played = play_to_foxglove(
                    log,
                    port=args.port,
                    on_ready=lambda port: print(
                        f"Foxglove: open ws://127.0.0.1:{port} (waiting for a client; Ctrl-C to stop)"
                    ),
                )
            except RuntimeError as error:  # foxglove-sdk's FoxgloveError, e.g. the port is taken
                print(
                    f"cfswarm replay: cannot serve Foxglove on ws://127.0.0.1:{args.port}: {error}; is another "
                    f"Foxglove bridge running? Pass --port with a free port (or 0)",
                    file=sys.stderr,
                )
                return 2
        print(f"played {played.messages} messages in {played.wall_s:.1f} s")
    return status
