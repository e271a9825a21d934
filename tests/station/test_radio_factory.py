"""Links from vehicle configurations: one group per backend, links in the configuration's order."""

import dataclasses

import pytest

from cfswarm.deploy.config import VehicleConfig, default_dry_run_config_path, load_config
from cfswarm.deploy.radio.cflib_link import CflibLink
from cfswarm.deploy.radio.factory import VehicleSwarm
from cfswarm.deploy.radio.mavlink_link import MavlinkLink
from cfswarm.deploy.radio.radio_worker import WorkerLink


@pytest.mark.parametrize("workers, crazyflie_link", [("in-process", CflibLink), ("per-radio", WorkerLink)])
def test_a_mixed_swarm_keeps_the_configured_order(tmp_path, workers, crazyflie_link):
    cfg = load_config(default_dry_run_config_path())
    vehicles = (
        cfg.vehicles[0],
        VehicleConfig("px1", "udpin:127.0.0.1:14601", "px1", backend="mavlink", mavlink_system_id=7),
        cfg.vehicles[1],
    )
    swarm = VehicleSwarm(dataclasses.replace(cfg, vehicles=vehicles).vehicles, toc_cache_dir=tmp_path, workers=workers)
    assert [link.name for link in swarm.links] == ["cf1", "px1", "cf2"]
    assert [type(link) for link in swarm.links] == [crazyflie_link, MavlinkLink, crazyflie_link]
    if workers == "per-radio":  # the unnamed udp Crazyflies share one worker
        assert [worker.spec.names for worker in swarm.groups[0].workers] == [("cf1", "cf2")]
    assert swarm.links[1].target_system == 7 and len(swarm.groups) == 2
    swarm.close_all()  # nothing was opened: closing must still be safe
