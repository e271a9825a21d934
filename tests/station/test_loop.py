"""The tick without a network: synthetic mocap frames and vehicle status in, modes, steps and setpoints out."""

import dataclasses
import io

import numpy as np
from rich.console import Console

from cfswarm.deploy.config import default_dry_run_config_path, load_config
from cfswarm.deploy.station.inputs import Operator, TickInput, VehicleStatus
from cfswarm.deploy.station.loop import Seeds, Station
from cfswarm.deploy.station.runner import make_policy
from cfswarm.deploy.station.link_watch import LinkFigures, LinkWarning
from cfswarm.deploy.station.status_view import StatusView
from cfswarm.deploy.station.streaming import SetpointKind
from cfswarm.mocap.frame import BodyPose, MocapFrame

FRAME_NS = 10_000_000
HOVER = {"cf1": (-1.0, -1.0, 1.0), "cf2": (1.0, -1.0, 1.0), "cf3": (0.0, 1.2, 1.0)}


def config(duration_s: float = 1.0, **safety):
    cfg = load_config(default_dry_run_config_path())
    return dataclasses.replace(
        cfg,
        mission=dataclasses.replace(cfg.mission, duration_s=duration_s, takeoff_duration_s=0.5, land_duration_s=0.5),
        safety=dataclasses.replace(cfg.safety, **safety),
    )


def fly_ticks(
    cfg,
    *,
    hidden_from_ns=None,
    link_down_from_ns=None,
    link_back_at_ns=None,
    operator_at_ns=None,
    policy=None,
    seconds=4.0,
    unarmed=None,
    stuck=None,
):
    """cf1's body vanishes from the frames at hidden_from_ns; cf2's link is down from link_down_from_ns
    until link_back_at_ns (for ever without); agent `unarmed` reports not armed, not flying, and stays on the floor.
    A vehicle is at the floor and reports not flying once its landing command's duration has passed, except
    agent `stuck`, which hovers on whatever it is sent."""
    policy_spec = policy or make_policy(cfg, 0)
    station = Station(cfg, *policy_spec[:1], Seeds.from_mission_seed(cfg.mission.seed), policy_spec[1])
    outputs = []
    land_ns = round(cfg.mission.land_duration_s * 1e9)
    landing_sent: dict[int, int] = {}  # agent -> tick time of its last landing command
    for k in range(round(seconds * 1e9 / FRAME_NS)):
        t = 1_000_000_000 + k * FRAME_NS
        floor = {i for i, sent in landing_sent.items() if t >= sent + land_ns and i != stuck} | ({unarmed} - {None})
        bodies = {
            name: BodyPose(p[:2] + (0.0,) if i in floor else p)
            for i, (name, p) in enumerate(HOVER.items())
            if not (name == "cf1" and hidden_from_ns is not None and t >= hidden_from_ns)
        }
        down = (
            link_down_from_ns is not None
            and t >= link_down_from_ns
            and (link_back_at_ns is None or t < link_back_at_ns)
        )
        vehicles = tuple(
            VehicleStatus(
                not (i == 1 and down), 4.0, armed=False if unarmed == i else None, flying=False if i in floor else None
            )
            for i in range(3)
        )
        operator = Operator.LAND_ALL if operator_at_ns is not None and t >= operator_at_ns else Operator.NONE
        outputs.append(station.tick(TickInput(t, MocapFrame(t, bodies, k), vehicles, operator)))
        landing_sent |= {s.agent: t for s in outputs[-1].setpoints if s.kind is SetpointKind.LAND}
        if station.done:
            break
    return station, outputs


def test_a_flight_takes_off_runs_every_step_streams_at_the_rate_and_lands():
    station, outputs = fly_ticks(config())
    assert [m.value for m in station.modes] == ["landed"] * 3
    kinds = [s.kind for o in outputs for s in o.setpoints]
    assert kinds[:3] == [SetpointKind.TAKEOFF] * 3 and kinds.count(SetpointKind.LAND) == 3
    steps = [o.policy_step.step for o in outputs if o.policy_step is not None]
    assert steps == list(range(5))
    stream_ticks = [o.t_ns for o in outputs if any(s.kind is SetpointKind.VELOCITY for s in o.setpoints)]
    assert len(stream_ticks) == 20 and set(np.diff(stream_ticks)) == {50_000_000}  # 20 Hz for 1 s
    keep_alives = [o.t_ns for o in outputs if o.keep_alive]
    assert max(np.diff(keep_alives)) <= 250_000_000


def test_the_same_inputs_give_bit_identical_outputs():
    _, first = fly_ticks(config())
    _, second = fly_ticks(config())
    a = [(o.policy_step.beliefs.matrices.tobytes(), o.policy_step.actions.tobytes()) for o in first if o.policy_step]
    b = [(o.policy_step.beliefs.matrices.tobytes(), o.policy_step.actions.tobytes()) for o in second if o.policy_step]
    assert a == b and [o.setpoints for o in first] == [o.setpoints for o in second]


def test_stale_mocap_lands_that_agent_and_takes_it_out_of_the_graph():
    station, outputs = fly_ticks(config(), hidden_from_ns=1_000_000_000 + 1_200_000_000, seconds=8.0)
    assert [m.value for m in station.modes] == ["landed"] * 3
    events = [e.text for o in outputs for e in o.events]
    assert "cf1: mission -> landing (mocap stale)" in events
    # no mocap height to confirm its touchdown: only its own "not flying", after the touchdown deadline
    assert any(t.startswith("cf1: landing -> landed (landed (") and "not confirmed by the mocap" in t for t in events)
    late = [o.policy_step for o in outputs if o.policy_step is not None and o.policy_step.step >= 3]
    assert late and all(not s.graph.active[0] and not s.graph.adjacency[0].any() for s in late)


def test_a_link_lost_for_good_is_given_up_and_first_operator_request_lands_everyone_else():
    station, outputs = fly_ticks(
        config(link_give_up_s=1.0), link_down_from_ns=2_200_000_000, operator_at_ns=2_500_000_000
    )
    assert [m.value for m in station.modes] == ["landed", "dropped", "landed"]
    events = [e.text for o in outputs for e in o.events]
    assert "cf2: mission -> link lost (link lost)" in events
    assert "cf2: link lost -> dropped (link lost for 1.0 s: given up)" in events
    assert "cf1: mission -> landing (operator: land all)" in events


def test_a_link_back_after_a_1_s_dropout_lands_its_vehicle_while_the_others_fly_on():
    station, outputs = fly_ticks(
        config(duration_s=2.0), link_down_from_ns=2_200_000_000, link_back_at_ns=3_200_000_000, seconds=5.0
    )
    assert [m.value for m in station.modes] == ["landed"] * 3
    events = [e.text for o in outputs for e in o.events]
    assert "cf2: mission -> link lost (link lost)" in events
    assert "cf2: link lost -> landing (link back after 1.0 s: landing)" in events
    assert "cf1: mission -> landing (mission complete)" in events
    lands = [(o.t_ns, s) for o in outputs for s in o.setpoints if s.agent == 1 and s.kind is SetpointKind.LAND]
    assert len(lands) == 1 and lands[0][0] >= 3_200_000_000  # sent once the link is back
    lost = [o for o in outputs if 2_200_000_000 <= o.t_ns < 3_200_000_000]
    assert all(s.agent != 1 for o in lost for s in o.setpoints)  # nothing streamed into the void
    assert any(s.agent == 0 and s.kind is SetpointKind.VELOCITY for o in lost for s in o.setpoints)
    steps = [o.policy_step for o in outputs if o.policy_step is not None]
    assert all(not s.graph.active[1] for s in steps if s.started_ns >= 2_200_000_000)  # out of the graph


def test_with_rejoin_a_recovered_link_flies_the_mission_on():
    station, outputs = fly_ticks(
        config(duration_s=2.0, link_recovery="rejoin"),
        link_down_from_ns=2_200_000_000,
        link_back_at_ns=2_800_000_000,
        seconds=5.0,
    )
    events = [e.text for o in outputs for e in o.events]
    assert "cf2: link lost -> mission (link back after 0.6 s: rejoins)" in events
    assert "cf2: mission -> landing (mission complete)" in events
    assert [m.value for m in station.modes] == ["landed"] * 3


def test_an_agent_that_did_not_lift_off_is_landed_at_the_end_of_the_takeoff_and_the_others_fly():
    station, outputs = fly_ticks(config(), unarmed=2)
    events = [e.text for o in outputs for e in o.events]
    assert (
        "cf3: taking off -> landing (did not lift off: it reports not flying, not armed, mocap height 0.00 m of 1.00 m)"
    ) in events
    assert "cf1: taking off -> mission (mission start)" in events
    assert [m.value for m in station.modes] == ["landed"] * 3
    steps = [o.policy_step for o in outputs if o.policy_step is not None]
    assert steps and all(not s.graph.active[2] for s in steps)


def test_a_vehicle_that_does_not_come_down_is_landed_again_then_stopped_and_the_flight_says_so():
    from cfswarm.deploy.station.exit_codes import ExitCode
    from cfswarm.deploy.station.outcome import FlightOutcome

    station, outputs = fly_ticks(config(), stuck=1, seconds=14.0)
    assert [m.value for m in station.modes] == ["landed", "stopped", "landed"]
    cf2 = [s.kind for o in outputs for s in o.setpoints if s.agent == 1 and s.kind is not SetpointKind.VELOCITY]
    assert cf2 == [SetpointKind.TAKEOFF, SetpointKind.LAND, SetpointKind.LAND, SetpointKind.STOP]
    events = [e.text for o in outputs for e in o.events]
    assert any(
        t.startswith("cf2: landing -> landing (did not touch down: ")
        and "mocap height 1.00 m" in t
        and t.endswith("landing again)")
        for t in events
    ), events
    assert any(t.startswith("cf2: landing -> stopped (did not touch down after a second landing") for t in events)
    outcome = FlightOutcome.for_names(station.names)
    for output in outputs:
        outcome.observe(output, outputs[0].t_ns)
    assert outcome.code is ExitCode.NOT_LANDED
    assert "did not touch down" in outcome.vehicles[1].describe()


def test_a_link_lost_agent_is_stopped_at_once_on_stop_all_and_a_locked_one_when_heard_again():
    from cfswarm.deploy.station.phases import AgentMode, ModeSupervisor, Phase
    from cfswarm.deploy.station.safety import Verdict

    supervisor = ModeSupervisor(2, land_ns=1_000_000_000)
    supervisor.modes = [AgentMode.MISSION, AgentMode.MISSION]
    lost = [Verdict.LINK_LOST, Verdict.LINK_LOST]
    assert {c.new for c in supervisor.update(1, Phase.MISSION, lost, Operator.NONE)} == {AgentMode.LINK_LOST}
    assert supervisor.update(2, Phase.MISSION, lost, Operator.LAND_ALL) == []  # nothing reaches them
    first = supervisor.update(3, Phase.MISSION, [Verdict.LINK_LOST, Verdict.LOCKED], Operator.NONE)
    assert [(c.agent, c.new, c.reason) for c in first] == [
        (1, AgentMode.STOPPED, "link back after 0.0 s, locked by firmware")
    ]
    stopped = supervisor.update(4, Phase.MISSION, lost, Operator.STOP_ALL)
    assert [(c.agent, c.new, c.manoeuvre.value) for c in stopped] == [(0, AgentMode.STOPPED, "stop")]


def test_the_status_view_renders_every_agent():
    cfg = config()
    station, outputs = fly_ticks(cfg, seconds=1.2)
    view = StatusView(cfg, console=Console(file=io.StringIO(), width=160))
    inputs = TickInput(outputs[-1].t_ns, None, (VehicleStatus(True, 4.0),) * 3)
    for output in outputs:
        view.update(station, inputs, output)
    view.link_figures = [
        LinkFigures(50.0, 3.0, 95.0, {LinkWarning.MOCAP_RATE: "mocap rate 50 Hz outside 80-120 Hz"})
    ] * 3
    text = io.StringIO()
    Console(file=text, width=200).print(view.render(station, inputs, outputs[-1]))
    rendered = text.getvalue()
    assert "mocap Hz" in rendered and "quality" in rendered and rendered.count("95 %") == 3
    assert all(name in rendered for name in HOVER) and "mission" in rendered and "phase mission" in rendered
    assert any("-> mission" in event.text for event in view.events)
