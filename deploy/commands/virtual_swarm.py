"""`cfswarm virtual-swarm`: serve N virtual Crazyflies over udp:// until interrupted."""

from __future__ import annotations

import argparse

from cfswarm.deploy.commands._arguments import integer

NAME = "virtual-swarm"
HELP = "serve N virtual Crazyflies that unmodified cflib connects to over udp://HOST:BASE_PORT+i"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--count", type=integer(1, 1000), default=3, help="number of Crazyflies (default 3)")
    parser.add_argument(
        "--base-port",
        type=integer(0, 65535),
        default=19850,
        help="UDP port of the first one (default 19850; 0: free ports chosen by the system)",
    )
    parser.add_argument("--host", default="127.0.0.1", help="IPv4 address to serve on (default 127.0.0.1)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the simulated noise")
    parser.add_argument(
        "--require-arming", action="store_true", help="require an explicit arming request (CF2.1 default: auto-arm)"
    )
    parser.add_argument(
        "--protocol-version",
        type=int,
        default=12,
        help="CRTP protocol version to report; below 12 selects cflib's legacy code paths",
    )
    radio = parser.add_argument_group("radios (docs/radio-model.md)")
    radio.add_argument(
        "--radios",
        type=int,
        default=0,
        metavar="K",
        help="share K virtual radios among the Crazyflies, in blocks (i // ceil(N/K)); each prints "
        "its broadcast address; 0 (default): loopback of unlimited capacity",
    )
    radio.add_argument(
        "--dongle",
        default="crazyradio-pa",
        choices=("crazyradio-pa", "crazyradio2", "crazyradio2-inline"),
        help="the budget of each radio (default crazyradio-pa, 1000 packets/s)",
    )
    faults = parser.add_argument_group("faults (for every Crazyflie, or those given by --faulty)")
    faults.add_argument("--latency-ms", type=float, default=0.0, help="one-way latency, both directions")
    faults.add_argument("--jitter-ms", type=float, default=0.0, help="extra random one-way delay, 0..J ms")
    faults.add_argument(
        "--loss", type=float, default=0.0, help="loss probability of fire-and-forget traffic, both directions"
    )
    faults.add_argument("--battery-sag", type=float, default=0.0, help="extra battery voltage drop, V")
    faults.add_argument(
        "--fault",
        default="",
        help="more FaultConfig fields as key=value,... e.g. downlink_latency_ms=30,motor_failure=1",
    )
    faults.add_argument(
        "--faulty",
        default="",
        help="comma-separated indexes (0-based) of the Crazyflies that get the faults; default all",
    )
    faults.add_argument(
        "--at",
        action="append",
        default=[],
        metavar="T:INDEX:FAULTS",
        help="at T seconds, set faults of Crazyflie INDEX (or 'all') to key=value,...; "
        "'reboot' reboots it, e.g. --at 10:1:outage=1 --at 15:1:outage=0 --at 20:2:reboot",
    )


def run(args: argparse.Namespace) -> int:
    import gc
    import sys
    import time

    from cfswarm.deploy.commands._signals import stop_on_signals
    from cfswarm.deploy.radio.crazyradio import DONGLES
    from cfswarm.deploy.virtual import FaultConfig, VirtualSwarm
    from cfswarm.deploy.virtual.schedule import FaultSchedule

    try:
        base = FaultConfig.parse(args.fault).replace(**_link_overrides(args))
        faulty = {int(i) for i in args.faulty.split(",") if i.strip()} or set(range(args.count))
        if not faulty <= set(range(args.count)):
            raise ValueError(f"--faulty {args.faulty!r}: indexes are 0..{args.count - 1}")
        schedule = FaultSchedule.parse(args.at, args.count)
        if args.base_port and args.base_port + args.count - 1 > 65535:
            raise ValueError(
                f"--base-port {args.base_port} with --count {args.count} needs UDP ports up to "
                f"{args.base_port + args.count - 1}, past the last one (65535); pass --base-port "
                f"{65536 - args.count} or lower"
            )
        if not 0 <= args.radios <= args.count:
            raise ValueError(f"--radios {args.radios}: 0 (no radio model) to --count ({args.count})")
    except ValueError as exc:
        print(f"virtual-swarm: {exc}", file=sys.stderr)
        return 2
    faults = [base if i in faulty else FaultConfig() for i in range(args.count)]
    per_radio = -(-args.count // args.radios) if args.radios else 0
    radios = [f"radio{i // per_radio}" for i in range(args.count)] if args.radios else None
    with stop_on_signals() as stop:
        try:
            swarm = VirtualSwarm(
                count=args.count,
                base_port=args.base_port,
                host=args.host,
                faults=faults,
                seed=args.seed,
                require_arming=args.require_arming,
                protocol_version=args.protocol_version,
                radios=radios,
                radio_profile=DONGLES[args.dongle],
            )
            swarm.start()
        except (OSError, ValueError) as exc:
            print(f"virtual-swarm: {exc}", file=sys.stderr)
            return 1
        # the process serves the swarm and nothing else: no full collection may stop every virtual Crazyflie at
        # once (docs/radio-model.md §12); what the set-up made is freed with the process
        gc.freeze()
        try:
            for cf in swarm.crazyflies:
                # what a flight config's [[vehicles]] says of it: its radio and address byte (radio, radio_id)
                shared = f" radio={cf.radio.name} radio_id={cf.radio_id}" if cf.radio is not None else ""
                print(f"{cf.name} {cf.uri}{shared}", flush=True)
            for name, uri in swarm.broadcast_uris.items():
                print(f"broadcast {name} {uri}", flush=True)
            started = time.monotonic()
            while not stop.is_set():
                schedule.apply_due(swarm, time.monotonic() - started)
                stop.wait(0.05)
        finally:
            swarm.stop()
    for cf in swarm.crazyflies:
        counters = {k: v for k, v in cf.stats.as_dict().items() if k != "by_port"}
        print(f"{cf.name}: " + ", ".join(f"{k} {v}" for k, v in counters.items()), file=sys.stderr)
    for stats in swarm.radio_stats():
        print(f"{stats.pop('radio')}: " + ", ".join(f"{k} {v}" for k, v in stats.items()), file=sys.stderr)
    return 0


def _link_overrides(args: argparse.Namespace) -> dict:
    """The shorthand options, applied to both directions where given."""
    overrides = {}
    if args.latency_ms:
        overrides.update(uplink_latency_ms=args.latency_ms, downlink_latency_ms=args.latency_ms)
    if args.jitter_ms:
        overrides.update(uplink_jitter_ms=args.jitter_ms, downlink_jitter_ms=args.jitter_ms)
    if args.loss:
        overrides.update(uplink_loss=args.loss, downlink_loss=args.loss)
    if args.battery_sag:
        overrides["battery_sag_v"] = args.battery_sag
    return overrides
