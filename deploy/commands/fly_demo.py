"""`cfswarm fly-demo`: fly a virtual swarm through cflib (take off, square, velocity streaming, land)."""

from __future__ import annotations

import argparse

NAME = "fly-demo"
HELP = ("bring up virtual Crazyflies on loopback and fly them through cflib: take off, a high-level square, "
        "velocity streaming, landing; print what their logs reported")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--count", type=int, default=3, help="number of virtual Crazyflies (default 3)")
    parser.add_argument("--base-port", type=int, default=19850,
                        help="UDP port of the first one (default 19850; 0: free ports chosen by the OS)")
    parser.add_argument("--height", type=float, default=0.5, help="flight height above the start, m (default 0.5)")
    parser.add_argument("--side", type=float, default=0.5, help="side of the square, m (default 0.5)")
    parser.add_argument("--toc-cache", default=None,
                        help="directory for cflib's TOC cache (default: none, TOCs downloaded every run)")


def run(args: argparse.Namespace) -> int:
    from cfswarm.deploy.fly_demo import DemoPlan, print_report, run_demo
    from cfswarm.deploy.radio.base import LinkError

    if not 1 <= args.count <= 64:
        print(f"fly-demo: --count must be between 1 and 64, got {args.count}")
        return 2
    plan = DemoPlan(count=args.count, base_port=args.base_port, height_m=args.height, square_side_m=args.side,
                    toc_cache_dir=args.toc_cache)
    try:
        report = run_demo(plan)
    except (LinkError, RuntimeError, OSError) as error:  # OSError: a virtual Crazyflie's port is taken
        print(f"fly-demo failed: {error}")
        return 1
    print_report(report)
    return 0 if report.ok else 1
