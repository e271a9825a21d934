"""Mission kind "trajectory" through the real stack (docs/lab-config.md §6): each virtual Crazyflie gets the
shipped 4 s circle uploaded through cflib before takeoff, its high-level commander flies it from where the
takeoff left it, the station streams no velocity meanwhile, the safety layer still lands a vehicle (which ends
its trajectory), the log says what was uploaded and when it started, and the replay is bit-identical."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from cfswarm.deploy.config import config_to_dict, parse_config
from cfswarm.deploy.recording import topics
from cfswarm.deploy.recording.reader import FlightLog
from cfswarm.deploy.station.replay import replay
from cfswarm.deploy.trajectory_file import load_trajectory
from cfswarm.deploy.virtual import FaultConfig
from hil_tests.virtual_flight import events_of, fly_virtual, short_config

pytestmark = pytest.mark.slow

CIRCLE = Path(__file__).resolve().parents[1] / "deploy" / "configs" / "trajectory_circle.csv"
STARTS = [(-1.0, 0.0, 0.0), (1.0, 0.5, 0.0)]
TRACKING_M = 0.15  # Crazyswarm2's system-test bar: at most 5 % of the samples farther than this from the ideal path


def circle_config():
    base = short_config(duration_s=6.0)
    vehicles = tuple(dataclasses.replace(v, trajectory=str(CIRCLE)) for v in base.vehicles[:2])
    cfg = dataclasses.replace(base, vehicles=vehicles, mission=dataclasses.replace(base.mission, kind="trajectory"))
    return parse_config(config_to_dict(cfg))  # validated as a file would be


class PathSampler:
    """Every vehicle's true position from the tick its trajectory started, against the ideal circle."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.trajectory = load_trajectory(CIRCLE)
        self.started: dict[int, int] = {}
        self.samples: dict[int, list[tuple[float, np.ndarray]]] = {i: [] for i in range(len(cfg.vehicles))}

    def __call__(self, lab, output) -> None:
        for setpoint in output.setpoints:
            if setpoint.kind.value == "trajectory":
                self.started[setpoint.agent] = output.t_ns
        for agent, t0 in self.started.items():
            elapsed = (output.t_ns - t0) / 1e9
            if elapsed <= self.trajectory.duration_s:
                self.samples[agent].append((elapsed, np.array(lab.swarm.crazyflies[agent].true_position)))

    def errors(self, agent: int) -> np.ndarray:
        times = np.array([t for t, _ in self.samples[agent]])
        flown = np.array([p for _, p in self.samples[agent]])
        start = np.array([STARTS[agent][0], STARTS[agent][1], self.cfg.takeoff_height_m(self.cfg.vehicles[agent])])
        return np.linalg.norm(flown - (start + self.trajectory.displacement(times)), axis=1)


def test_two_crazyflies_fly_the_uploaded_circle_and_the_log_replays_bit_for_bit(tmp_path, toc_cache):
    cfg = circle_config()
    log = tmp_path / "circle.mcap"
    sampler = PathSampler(cfg)
    summary, _ = fly_virtual(cfg, toc_cache, log, on_tick=sampler, lab_options={"start_positions": STARTS})
    assert summary.ok, summary.events
    assert summary.final_modes == {"cf1": "landed", "cf2": "landed"}
    for agent in (0, 1):
        errors = sampler.errors(agent)
        assert len(errors) > 50, len(errors)  # sampled over the whole circle
        assert np.mean(errors > TRACKING_M) <= 0.05, (agent, float(np.max(errors)))
        assert np.ptp([p[0] for _, p in sampler.samples[agent]]) > 0.3  # it did fly the circle (0.4 m across)
    events = events_of(log)
    uploads = [e for e in events if " uploaded " in e]
    assert len(uploads) == 2 and all("4 pieces, 4.00 s, sha256" in e and "pieces [[1.0," in e for e in uploads)
    with FlightLog.open(log) as flight:
        setpoints = [m.data["agents"] for m in flight.messages([topics.SETPOINT])]
    modes = {name: [s[name]["mode"] for s in setpoints if name in s] for name in ("cf1", "cf2")}
    for name, sent in modes.items():  # takeoff, then the trajectory start once, no velocity, then the landing
        assert sent.count("trajectory") == 1 and "velocity" not in sent, (name, sent)
        assert sent.index("takeoff") < sent.index("trajectory") < sent.index("land")
    report = replay(log)
    assert report.identical, report.divergence


def test_a_critical_battery_lands_its_vehicle_out_of_the_trajectory(tmp_path, toc_cache):
    cfg = circle_config()
    log = tmp_path / "circle_battery.mcap"
    sampler = PathSampler(cfg)

    def inject(lab, output) -> None:
        sampler(lab, output)
        if 0 in sampler.started and output.t_ns - sampler.started[0] > 1_000_000_000 and "sagged" not in lab.__dict__:
            lab.sagged = True
            lab.swarm.set_faults(FaultConfig(battery_sag_v=1.2), index=0)

    heights: dict[str, list[float]] = {"cf1": [], "cf2": []}
    summary, _ = fly_virtual(
        cfg,
        toc_cache,
        log,
        on_tick=inject,
        lab_options={"start_positions": STARTS},
        after=lambda lab: heights.update(
            {name: [cf.true_position[2]] for name, cf in zip(("cf1", "cf2"), lab.swarm.crazyflies)}
        ),
    )
    events = events_of(log)
    assert "cf1: mission -> landing (battery critical)" in events, events
    assert "cf2: mission -> landing (mission complete)" in events, events
    assert summary.final_modes == {"cf1": "landed", "cf2": "landed"}
    # cf1 left its circle when it landed: during the rest of the 4 s it came down, cf2 flew on at its height
    late = [p for t, p in sampler.samples[0] if t > 3.0]
    assert late and max(p[2] for p in late) < 0.6 * cfg.takeoff_height_m(cfg.vehicles[0])
    assert np.mean(sampler.errors(1) > TRACKING_M) <= 0.05
    assert replay(log).identical
