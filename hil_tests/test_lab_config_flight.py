"""A lab's per-vehicle configuration in flight, through the real stack: firmware parameters reach each
Crazyflie, each flies at its own takeoff height, a waypoints mission visits its waypoints, and the log
replays bit for bit (docs/lab-config.md §2, §4)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cfswarm.deploy.config import config_to_dict, parse_config
from cfswarm.deploy.radio.factory import VehicleSwarm
from cfswarm.deploy.station.replay import replay
from cfswarm.deploy.station.runner import fly, mocap_source
from cfswarm.deploy.station.virtual_lab import VirtualLab
from hil_tests.virtual_flight import short_config

pytestmark = pytest.mark.slow

# The policy frame's top speed is 0.1 m/s in this workspace: short legs, clear of the obstacles.
STARTS = [(1.0, 1.0, 0.0), (-1.0, 0.8, 0.0), (1.0, -1.0, 0.0)]
ROUTES = {"cf1": ((1.3, 1.0), (1.3, 0.7)), "cf2": ((-1.3, 0.8),), "cf3": ((1.0, -1.3),)}


def waypoint_config():
    base = short_config(duration_s=9.0)
    vehicles = tuple(
        dataclasses.replace(
            v,
            waypoints_m=ROUTES[v.name],
            firmware_params={"locSrv.extQuatStdDev": 0.06, "stabilizer.controller": 2 if v.name == "cf1" else 1},
            takeoff_height_m=0.6 if v.name == "cf1" else None,
        )
        for v in base.vehicles
    )
    cfg = dataclasses.replace(base, vehicles=vehicles, mission=dataclasses.replace(base.mission, kind="waypoints"))
    return parse_config(config_to_dict(cfg))  # validated as a file would be


def test_waypoints_heights_and_firmware_params_fly_as_configured(tmp_path, toc_cache):
    cfg = waypoint_config()
    log = tmp_path / "waypoints.mcap"
    heights: dict[str, list[float]] = {v.name: [] for v in cfg.vehicles}
    with VirtualLab(cfg, start_positions=STARTS) as lab:
        crazyflies = dict(zip([v.name for v in cfg.vehicles], lab.swarm.crazyflies))

        def sample(output) -> None:
            if output.phase.value == "mission":
                for name, cf in crazyflies.items():
                    heights[name].append(cf.true_position[2])

        source = mocap_source(lab.cfg)
        try:
            with VehicleSwarm(lab.cfg.vehicles, toc_cache) as swarm:
                summary = fly(lab.cfg, swarm, source, "test", log, show_view=False, on_tick=sample)
                params = {
                    name: (cf.params.get("locSrv.extQuatStdDev"), cf.params.get("stabilizer.controller"))
                    for name, cf in crazyflies.items()
                }
        finally:
            source.close()
        final = {name: cf.true_position for name, cf in crazyflies.items()}
    assert summary.ok, summary.events
    assert params["cf1"][1] == 2 and params["cf2"][1] == 1 and abs(params["cf3"][0] - 0.06) < 1e-6
    # cf1 flies at its own 0.6 m, the others at the workspace's altitude
    assert abs(np.median(heights["cf1"][-50:]) - 0.6) < 0.1 and abs(np.median(heights["cf2"][-50:]) - 1.0) < 0.1
    for name, route in ROUTES.items():  # landed at (near) the last waypoint, after visiting the others
        assert np.hypot(final[name][0] - route[-1][0], final[name][1] - route[-1][1]) < 0.25, (name, final[name])
    report = replay(log)
    assert report.identical, report.divergence
