"""One flight of the ground station on a fresh in-process virtual lab, through the real stack: virtual
Crazyflies over unmodified cflib (udp://), the NatNet emulator read by the real libmotioncapture client, the
real recorder. What the station's hil tests, tests/live and bench/bench_loop.py fly.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable

from cfswarm.deploy.config import FlightConfig, default_dry_run_config_path, load_config
from cfswarm.deploy.radio.factory import VehicleSwarm
from cfswarm.deploy.recording import topics
from cfswarm.deploy.recording.reader import FlightLog
from cfswarm.deploy.station.runner import FlightSummary, fly, mocap_source
from cfswarm.deploy.station.virtual_lab import VirtualLab


def short_config(duration_s: float, land_duration_s: float = 1.0, **safety) -> FlightConfig:
    """The dry-run's A3T3O2 with a `duration_s` mission, a 1 s takeoff, and `safety` overrides: a test's
    flight, as short as what it checks allows."""
    cfg = load_config(default_dry_run_config_path())
    mission = dataclasses.replace(
        cfg.mission, duration_s=duration_s, takeoff_duration_s=1.0, land_duration_s=land_duration_s
    )
    return dataclasses.replace(cfg, mission=mission, safety=dataclasses.replace(cfg.safety, **safety))


def fly_virtual(
    cfg: FlightConfig,
    toc_cache: Path,
    log_path: Path | None = None,
    *,
    on_tick: Callable[[VirtualLab, Any], None] | None = None,
    after: Callable[[VirtualLab], None] | None = None,
    lab_options: dict | None = None,
    mode: str = "test",
    **fly_options,
) -> tuple[FlightSummary, VirtualLab]:
    """Flies `cfg` on `VirtualLab(cfg, **lab_options)`: on_tick(lab, output) after every tick (fault injection,
    sampling the truth), after(lab) once the flight is over, before the lab shuts down; `fly_options` go to
    `fly` (a log is recorded when `log_path` is given, unless `record` says otherwise). Returns the summary
    and the (closed) lab, whose counters stay readable."""
    fly_options.setdefault("record", log_path is not None)
    with VirtualLab(cfg, **(lab_options or {})) as lab:
        source = mocap_source(lab.cfg)
        try:
            with VehicleSwarm(lab.cfg.vehicles, toc_cache, estop_watchdog=cfg.safety.estop_watchdog) as swarm:
                summary = fly(
                    lab.cfg,
                    swarm,
                    source,
                    mode,
                    log_path,
                    show_view=False,
                    on_tick=None if on_tick is None else (lambda output: on_tick(lab, output)),
                    **fly_options,
                )
        finally:
            source.close()
        if after is not None:
            after(lab)
    return summary, lab


def events_of(log_path: Path) -> list[str]:
    """The texts of the events a flight logged, in order."""
    with FlightLog.open(log_path) as log:
        return [m.data.message for m in log.messages([topics.EVENTS])]
