"""A reply that comes after its step's deadline (docs/distribution.md §5): the step flies without it (NaN, `missing`),
the log records it as a /gp/late message, and the in-process replay, given the log's records, runs the late agent's
node through the rounds it did run: GP states, actions and observations bit for bit, the late state included. The
agent, by then a step further behind, skips the next step (its reading fused, answered without rounds, late too)
and acts on the newest. The slow agent is one the test holds back, so nothing rests on timing luck."""

from __future__ import annotations

import json
import threading

import jsonschema
import numpy as np
import pytest

from cfswarm.consensus.zenoh_transport import Sealed
from cfswarm.deploy.agent.process import AgentTeam
from cfswarm.deploy.agent.protocol import AgentReply, StepBroadcast
from cfswarm.deploy.agent.settings import participant_settings
from cfswarm.deploy.agent.station_side import DistributedPipeline
from cfswarm.deploy.config import load_config
from cfswarm.deploy.recording import topics
from cfswarm.deploy.recording.reader import decode_json
from cfswarm.deploy.recording.recorder import encode_json
from cfswarm.deploy.station.flight_log import late_answer_message, read_distributed_records
from cfswarm.deploy.station.loop import Seeds
from cfswarm.deploy.station.planner import PolicyPipeline
from cfswarm.deploy.station.runner import make_policy

SLOW, HELD_STEP, STEPS = 1, 2, 6
SKIPPED_STEP = HELD_STEP + 1


class HeldAgent(AgentTeam):
    """An agent whose reply to HELD_STEP waits until the broadcasts of the next two steps are in: it runs the step's
    rounds on time (its neighbours hear it), but its answer reaches the station after the step's deadline, and it
    is then too far behind for the next step."""

    def __init__(self, *args, **kwargs):
        self.caught_up = threading.Event()
        super().__init__(*args, **kwargs)

    def _on_broadcast(self, sealed: Sealed) -> None:
        super()._on_broadcast(sealed)
        if sealed.step >= SKIPPED_STEP + 1:
            self.caught_up.set()

    def step(self, broadcast: StepBroadcast) -> list[AgentReply]:
        replies = super().step(broadcast)
        if broadcast.step == HELD_STEP:
            assert self.caught_up.wait(30.0), "the station never published the steps after the held one"
        return replies


@pytest.fixture
def cfg(distributed):
    # a loaded machine keeps the rounds; a held step waits 0.7 s
    return load_config(distributed.config("late", 0.6, 0.1))


def replayed(cfg, seeds: Seeds, states, late_answers, inputs) -> tuple[list, tuple[np.ndarray, np.ndarray]]:
    """The in-process pipeline given a log's records: its plans, and the late agent's own row after the held step
    (which the step's record blanks) in the log's form: (matrix_upper, vector)."""
    names = [v.name for v in cfg.vehicles]
    policy, environment = make_policy(cfg, seeds.policy)
    replay = PolicyPipeline(cfg, policy, environment, seeds.sensor)
    read_distributed_records(replay, names, states, late_answers)
    plans, late_row = [], None
    for step, step_inputs in enumerate(inputs):
        plans.append(replay.plan(step_inputs))
        if step == HELD_STEP:
            matrix = replay.consensus.sums.matrix[SLOW]
            late_row = (matrix[np.triu_indices(len(matrix))], replay.consensus.sums.vector[SLOW].copy())
    return plans, late_row


def test_a_late_reply_is_recorded_and_the_flight_replays_bit_for_bit_through_it(cfg, distributed):
    names = [v.name for v in cfg.vehicles]
    n = len(names)
    inputs = [distributed.step_inputs(step, n, seed=200) for step in range(STEPS)]
    seeds = Seeds.from_mission_seed(cfg.mission.seed)
    policy, environment = make_policy(cfg, seeds.policy)
    station = DistributedPipeline(cfg, policy, environment, seeds.sensor, participant_settings(cfg, station=True))
    stop = threading.Event()
    agents: list[AgentTeam] = []
    runners: list[threading.Thread] = []
    plans, late_messages = [], []

    def record_late_answers() -> None:  # what the loop does on every tick: the late answers go to the log as they come
        late_messages.extend(late_answer_message(0, names, late) for late in station.late_answers())

    try:
        agents = distributed.start_teams(
            cfg, seeds, [(i,) for i in range(n)], kind=lambda members: HeldAgent if members == (SLOW,) else AgentTeam
        )
        runners = [threading.Thread(target=agent.run, args=(stop,), daemon=True) for agent in agents]
        for runner in runners:
            runner.start()
        assert station.wait_for_agents(30.0), f"members: {sorted(station.bus.members())}"
        for step in range(STEPS):
            plans.append(station.plan(inputs[step]))
            record_late_answers()
        for _ in range(500):  # the ticks after the last step
            if {HELD_STEP, SKIPPED_STEP} <= {m["step"] for m in late_messages}:
                break
            stop.wait(0.02)
            record_late_answers()
    finally:
        stop.set()
        for runner in runners:
            runner.join(10.0)
        for agent in agents:
            agent.close()
        station.close()
    assert station.missing[HELD_STEP] == station.missing[SKIPPED_STEP] == (SLOW,), station.missing
    assert all(station.missing[s] == () for s in range(HELD_STEP)), station.missing
    assert np.all(np.isnan(plans[HELD_STEP].actions[SLOW])) and np.all(np.isnan(plans[HELD_STEP].beliefs.vectors[SLOW]))
    late_by_step = {m["step"]: m for m in late_messages}
    assert {m["agent"] for m in late_messages} == {names[SLOW]} and len(late_by_step) == len(late_messages)
    assert late_by_step[HELD_STEP]["heard"] != [[]], late_messages  # it merged its neighbours: a replay must know whom
    assert late_by_step[SKIPPED_STEP]["heard"] == [[]], late_messages  # too far behind: fused, no rounds

    # the log's form: encoded as the recorder writes it, valid under the topic's schema, decoded as replay reads it
    schema = json.loads(topics.JSON_TOPICS[topics.GP_LATE].schema_json())
    for message in late_messages:
        jsonschema.validate(json.loads(encode_json(message)), schema)
    late_read = [decode_json(encode_json(message)) for message in late_messages]
    states_read = [
        decode_json(
            encode_json({"step": p.step, "agents": {a: p.exchange.agent_record(i) for i, a in enumerate(names)}})
        )
        for p in plans
    ]
    held_state = next(m for m in late_read if m["step"] == HELD_STEP)

    again, late_row = replayed(cfg, seeds, states_read, late_read, inputs)
    assert np.array_equal(late_row[0], held_state["matrix_upper"]) and np.array_equal(late_row[1], held_state["vector"])
    distributed.assert_replays_bit_for_bit(plans, again)
    for flown, plan in zip(plans, again):
        # and the step's /gp/state record replays as recorded: the late agent missing, its heard sets unknown then
        assert [plan.exchange.agent_record(i) for i in range(n)] == [flown.exchange.agent_record(i) for i in range(n)]
    assert np.all(again[-1].beliefs.samples[[i for i in range(n) if i not in station.missing[STEPS - 1]]] == STEPS)

    # without the late answers (the replies dropped, as before) the late agent's node misses its rounds
    _, dropped_row = replayed(cfg, seeds, states_read, (), inputs)
    assert not np.array_equal(dropped_row[1], held_state["vector"])
