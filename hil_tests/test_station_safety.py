"""Every safety behaviour of the ground station, through the real stack.

Virtual Crazyflies over real cflib (udp://), a NatNet emulator read by the real libmotioncapture client,
the real recorder; faults come from the virtual swarm (link outage, battery sag, a gust) and the emulator
(occlusion). Each flight is a few seconds and checks several behaviours.
"""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from cfswarm.deploy.recording import topics
from cfswarm.deploy.recording.reader import FlightLog
from cfswarm.deploy.station.replay import replay
from cfswarm.deploy.station.runner import make_policy
from cfswarm.deploy.virtual import FaultConfig
from hil_tests.virtual_flight import events_of, fly_virtual, short_config

pytestmark = pytest.mark.slow


def at_step(output, step: int) -> bool:
    return output.policy_step is not None and output.policy_step.step == step


def test_stale_mocap_lands_and_leaves_the_graph_lost_link_is_dropped_and_its_watchdog_stops_it(tmp_path, toc_cache):
    # The e-stop watchdog armed (safety.estop_watchdog) and a link that never comes back.
    log_path = tmp_path / "faults.mcap"
    outage = {}

    def inject(lab, output):
        if at_step(output, 3):
            lab.emulator.occlude("cf1", 10.0)
            lab.swarm.set_faults(FaultConfig(outage=True), index=1)
            outage["t"] = time.monotonic()
        if "t" in outage and "locked_after_s" not in outage and lab.swarm.crazyflies[1].is_locked:
            outage["locked_after_s"] = time.monotonic() - outage["t"]

    summary, _ = fly_virtual(
        short_config(3.0, estop_watchdog=True, link_give_up_s=1.0), toc_cache, log_path, on_tick=inject
    )
    assert summary.final_modes == {"cf1": "landed", "cf2": "dropped", "cf3": "landed"}, summary.events
    events = events_of(log_path)
    assert "cf1: mission -> landing (mocap stale)" in events
    assert "cf2: mission -> link lost (link lost)" in events
    assert "cf2: link lost -> dropped (link lost for 1.0 s: given up)" in events
    assert "cf3: mission -> landing (mission complete)" in events
    # No keep-alive reaches cf2 during its outage: its e-stop watchdog (1 s) stops it, well before the
    # 2 s setpoint watchdog would.
    assert 0.6 <= outage["locked_after_s"] <= 1.8, outage  # keep-alives go out every 0.25 s
    with FlightLog.open(log_path) as log:
        consensus = [m.data for m in log.messages([topics.CONSENSUS_MESSAGES])]
        actions = [m.data for m in log.messages([topics.ACTION])]
    late = [c for c in consensus if c["step"] >= 6]
    assert late and all({"cf1", "cf2"}.isdisjoint({m["sender"], m["receiver"]}) for c in late for m in c["messages"])
    assert actions[-1]["step"] == summary.policy_steps - 1 and list(actions[-1]["agents"]) == ["cf3"]
    assert replay(log_path).identical


class NaNOnce:
    """The classical policy, except that one agent's action is NaN at one step (a broken exported policy)."""

    name = "classical-with-a-nan"

    def __init__(self, base, agent: int, step: int):
        self.base, self.agent, self.step, self.calls = base, agent, step, 0

    def reset(self, seed=None) -> None:
        self.base.reset(seed)

    def act(self, observation):
        actions = np.array(self.base.act(observation), dtype=np.float64)
        if self.calls == self.step:
            actions[self.agent] = (np.nan, np.inf)
        self.calls += 1
        return actions


def test_critical_battery_and_geofence_breach_land_and_a_nan_action_hovers(tmp_path, toc_cache):
    cfg = short_config(3.0, geofence_min_m=(-2.0, -2.0, 0.0), geofence_max_m=(2.0, 2.0, 1.8))
    policy, environment = make_policy(cfg, 0)
    log_path = tmp_path / "battery_fence_nan.mcap"
    starts = [(-1.0, -1.0, 0.0), (1.85, 0.0, 0.0), (-1.0, 1.0, 0.0)]

    def inject(lab, output):
        if at_step(output, 2):
            lab.swarm.set_faults(FaultConfig(battery_sag_v=1.2), index=0)
            lab.swarm.physics.velocity[1, 0] += 3.0  # a gust towards the fence at x = 2 m

    summary, _ = fly_virtual(
        cfg,
        toc_cache,
        log_path,
        on_tick=inject,
        lab_options={"start_positions": starts},
        policy=(NaNOnce(policy, 2, 4), environment),
    )
    assert summary.final_modes == {"cf1": "landed", "cf2": "landed", "cf3": "landed"}, summary.events
    events = events_of(log_path)
    assert "cf1: mission -> landing (battery critical)" in events
    assert "cf2: mission -> landing (outside geofence)" in events
    assert "cf3: non-finite action [nan, inf]: hovering" in events
    assert "cf3: mission -> landing (mission complete)" in events
    with FlightLog.open(log_path) as log:
        actions = {m.data["step"]: m.data["agents"] for m in log.messages([topics.ACTION])}
        setpoints = [m.data for m in log.messages([topics.SETPOINT])]
    assert actions[4]["cf3"] == [None, None]  # logged as JSON null
    cf3 = [s["agents"]["cf3"] for s in setpoints if s["agents"].get("cf3", {}).get("mode") == "velocity"]
    assert cf3 and all(np.all(np.isfinite(s["velocity"])) for s in cf3)


def test_ctrl_c_lands_everyone_and_a_second_stops_the_motors_and_replay_reproduces_it(tmp_path, toc_cache):
    log_path = tmp_path / "ctrl_c.mcap"
    pressed = {}

    def press(lab, output):
        if at_step(output, 2) and "first" not in pressed:
            pressed["first"] = output.t_ns
            os.kill(os.getpid(), signal.SIGINT)
        if "first" in pressed and "second" not in pressed and output.t_ns - pressed["first"] > 200_000_000:
            pressed["second"] = output.t_ns
            pressed["z_before_stop"] = [cf.true_position[2] for cf in lab.swarm.crazyflies]
            os.kill(os.getpid(), signal.SIGINT)

    def motors_off(lab):
        # The motors, not the flying state: F holds that 2 s after them, then locks a vehicle stopped in the air
        # (docs/lab-path.md §11).
        deadline = time.monotonic() + 2.0
        while lab.swarm.physics.thrust_over_idle.any() and time.monotonic() < deadline:
            time.sleep(0.05)
        pressed["motors"] = lab.swarm.physics.thrust_over_idle.tolist()

    # A slow landing, so that the second Ctrl-C surely comes while they are still well up in the air.
    summary, _ = fly_virtual(
        short_config(duration_s=4.0, land_duration_s=3.0), toc_cache, log_path, on_tick=press, after=motors_off
    )
    assert summary.final_modes == {"cf1": "stopped", "cf2": "stopped", "cf3": "stopped"}, summary.events
    events = events_of(log_path)
    assert all(f"cf{i}: mission -> landing (operator: land all)" in events for i in (1, 2, 3))
    assert all(f"cf{i}: landing -> stopped (stop all)" in events for i in (1, 2, 3))
    assert min(pressed["z_before_stop"]) > 0.1  # still in the air when the motors were stopped
    assert pressed.get("motors") == [False, False, False]
    report = replay(log_path)
    assert report.identical, report.divergence
    assert summary.policy_steps == 3 == report.steps  # steps 0, 1, 2, then everyone landed


class Collide:
    """A policy that drives the first two agents straight at each other, full throttle, every step."""

    name = "collide"

    def reset(self, seed=None) -> None:
        """Stateless."""

    def act(self, observation):
        actions = np.zeros(observation.positions.shape)
        towards = observation.positions[1] - observation.positions[0]
        actions[0] = towards / np.linalg.norm(towards)
        actions[1] = -actions[0]
        return actions


def test_the_separation_filter_keeps_two_agents_driven_at_each_other_apart(tmp_path, toc_cache):
    from cfswarm.policy.env import EnvConfig

    cfg = short_config(duration_s=3.0, min_separation_m=0.6)
    log_path = tmp_path / "separation.mcap"
    starts = [(-0.5, 0.0, 0.0), (0.5, 0.0, 0.0), (0.0, 1.5, 0.0)]
    summary, _ = fly_virtual(
        cfg, toc_cache, log_path, lab_options={"start_positions": starts}, policy=(Collide(), EnvConfig())
    )
    assert summary.final_modes == {"cf1": "landed", "cf2": "landed", "cf3": "landed"}, summary.events
    with FlightLog.open(log_path) as log:
        tracker = [m.data["agents"] for m in log.messages([topics.TRACKER])]
        setpoints = [m.data["agents"] for m in log.messages([topics.SETPOINT])]
    gaps = [
        np.hypot(*np.subtract(a["cf1"]["position"][:2], a["cf2"]["position"][:2]))
        for a in tracker
        if a["cf1"]["mode"] == "mission"
    ]
    assert gaps[0] > 0.9 and min(gaps) > 0.6 - 0.05, min(gaps)
    limited = [s["cf1"].get("limited_by", []) for s in setpoints if s.get("cf1", {}).get("mode") == "velocity"]
    assert any("separation" in reasons for reasons in limited)
