"""`cfswarm dry-run [CONFIG]`: fly a mission on a virtual swarm through the whole stack, on loopback."""

from __future__ import annotations

import argparse

from cfswarm.deploy.commands._arguments import add_flight_output_arguments, add_live_view_arguments, live_view_options
from cfswarm.deploy.station.exit_codes import EXIT_CODES_HELP

NAME = "dry-run"
HELP = (
    "fly a mission on virtual Crazyflies (real cflib over udp://) tracked by a NatNet emulator (real "
    "libmotioncapture client), in real time; with no CONFIG the paper's A3T3O2; writes logs/<time>.mcap"
)
EPILOG = EXIT_CODES_HELP


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", nargs="?", help="flight configuration (TOML); default: the embedded A3T3O2")
    parser.add_argument(
        "--duration",
        type=float,
        metavar="SECONDS",
        help="mission duration in (0, 3600] seconds (overrides mission.duration_s, same check)",
    )
    add_flight_output_arguments(parser)
    add_live_view_arguments(parser)
    parser.add_argument(
        "--yes",
        action="store_true",
        help="take off after a passed preflight without asking (it also does without a terminal "
        "on stdin, as in CI); on a terminal it shows the preflight and asks, as fly does",
    )
    parser.add_argument(
        "--distributed",
        action="store_true",
        help="the agents in `cfswarm agent` processes (one per vehicle, or per team of [distribution] "
        "agents_per_process), talking over Zenoh on loopback (docs/distribution.md §5); default: every agent inside "
        "the station",
    )


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import logging
    import sys
    from pathlib import Path

    from cfswarm.deploy.commands._flight import go_no_go, load_flight_config, print_summary, run_session
    from cfswarm.deploy.config import default_dry_run_config_path
    from cfswarm.deploy.station.exit_codes import ExitCode
    from cfswarm.deploy.station.runner import fly

    path = Path(args.config) if args.config else default_dry_run_config_path()
    cfg = load_flight_config(path, args.duration)
    if cfg is None:
        return ExitCode.USAGE
    try:
        live = live_view_options(args)
    except ValueError as error:
        print(f"dry-run: {error}", file=sys.stderr)
        return ExitCode.USAGE
    kinds = {"crazyflie": "Crazyflie", "mavlink": "MAVLink vehicle"}
    counts = ", ".join(
        f"{sum(v.backend == b for v in cfg.vehicles)} virtual {kinds[b]}"
        f"{'s' if sum(v.backend == b for v in cfg.vehicles) > 1 else ''}"
        for b in kinds
        if any(v.backend == b for v in cfg.vehicles)
    )
    print(
        f"dry-run of {path} ({cfg.name}): {counts}, "
        f"{len(cfg.mission.targets)} targets, {len(cfg.mission.obstacles)} obstacles, "
        f"{cfg.policy_steps} policy steps of {cfg.workspace.policy_step_s:g} s, policy {cfg.mission.policy}"
    )

    def flight(lab_cfg, source, swarm, signals, lab):
        # A distributed dry-run's agents started, and every one ready (their mesh formed), before the virtual lab
        # (launcher.JoinedAgents): 49 agents starting or meshing beside it starved its NatNet emulator and radios.
        if agents is not None:
            team = agents.cfg.distribution.agents_per_process
            print(
                f"{len(agents.processes)} agent processes over Zenoh on loopback ({agents.cfg.distribution.station})"
                + (f", teams of up to {team} agents" if team > 1 else "")
            )
        summary = fly(
            lab_cfg if agents is None else dataclasses.replace(lab_cfg, distribution=agents.cfg.distribution),
            swarm,
            source,
            "dry-run",
            Path(args.log) if args.log else None,
            config_text=path.read_text(),
            show_view=not args.no_view and sys.stdout.isatty(),
            signals=signals,
            confirm_takeoff=go_no_go("dry-run", args.yes),
            keys=True,
            name=args.name or "",
            note=args.note or "",
            live=live,
            radio_stats=lab.swarm.radio_stats if lab.swarm is not None else None,
            pipeline=None if agents is None else agents.pipeline,
        )
        # With safety.estop_watchdog armed, closing the links ends the keep-alives, so every landed virtual
        # Crazyflie's e-stop watchdog fires (the firmware cannot disarm it): expected, not worth a warning.
        logging.getLogger("cfswarm.deploy.virtual").setLevel(logging.ERROR)
        return summary

    agents = None
    if args.distributed:
        from cfswarm.deploy.agent.launcher import JoinedAgents

        agents = JoinedAgents(cfg, Path.cwd())
    summary = run_session("dry-run", cfg, flight, virtual=True, before_lab=agents)
    return summary if isinstance(summary, ExitCode) else print_summary(summary)
