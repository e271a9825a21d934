"""What fly, dry-run and check share: loading the configuration, opening the mocap and the links, and
what they print at the end of a flight."""

from __future__ import annotations

import contextlib
import dataclasses
import sys
from collections.abc import Iterator
from pathlib import Path

from cfswarm.deploy.config import ConfigError, FlightConfig, load_config
from cfswarm.deploy.radio.base import LinkError
from cfswarm.deploy.radio.factory import VehicleSwarm
from cfswarm.deploy.station.runner import FlightAborted, mocap_source
from cfswarm.mocap.source import MocapError, MocapSource

# What ends a flight (or a check) with a message instead of a traceback: exit status 1.
FLIGHT_ERRORS = (FlightAborted, LinkError, MocapError)


def load_flight_config(path: str | Path, duration_s: float | None = None) -> FlightConfig | None:
    """The validated configuration (mission duration overridden when given), or None after printing
    every problem found; the command then exits with status 2."""
    try:
        cfg = load_config(path)
    except ConfigError as error:
        print(error, file=sys.stderr)
        return None
    if duration_s is not None:
        cfg = dataclasses.replace(cfg, mission=dataclasses.replace(cfg.mission, duration_s=duration_s))
    return cfg


@contextlib.contextmanager
def mocap_and_vehicles(cfg: FlightConfig) -> Iterator[tuple[MocapSource, VehicleSwarm]]:
    """The mocap source and the connected vehicles of `cfg`, both closed on the way out."""
    source = mocap_source(cfg)
    try:
        with VehicleSwarm(cfg.vehicles) as swarm:
            yield source, swarm
    finally:
        source.close()


def print_preflight(report) -> None:
    for check in report.checks:
        mark = "ok  " if check.passed else "FAIL"
        print(f"  [{mark}] {check.vehicle:>8}  {check.name:<20} {check.detail}")


def print_summary(summary) -> int:
    """Prints the flight's summary; returns the command's exit status."""
    if not summary.preflight.passed:
        print("preflight failed, nothing took off:")
        print_preflight(summary.preflight)
        return 1
    print(f"flight finished in {summary.duration_s:.1f} s: {summary.policy_steps} policy steps, {summary.ticks} ticks")
    for name, mode in summary.final_modes.items():
        print(f"  {name}: {mode}")
    stats = summary.recorder_stats
    if stats is not None:
        print(f"log: {summary.log_path} ({stats.written} messages, {stats.dropped} dropped, {stats.errors} errors)")
    warnings = [line for line in summary.events if "->" not in line]
    if warnings:
        print(f"{len(warnings)} event(s) besides mode changes, first ones:")
        for line in warnings[:10]:
            print("  " + line)
    print(f"replay it: cfswarm replay {summary.log_path} --verify")
    return 0 if summary.ok else 1
