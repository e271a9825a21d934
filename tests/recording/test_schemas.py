"""Every JSON message a flight records validates against its channel's schema, generated from messages.py."""

from __future__ import annotations

import dataclasses
import json

import jsonschema
import pytest
from mcap.reader import make_reader

from cfswarm.deploy.config import RECORD_GROUPS, RadioConfig, config_to_dict, default_dry_run_config_path, load_config
from cfswarm.deploy.radio.base import Telemetry, VehicleStatus
from cfswarm.deploy.radio.crazyradio import profile_for
from cfswarm.deploy.recording import topics
from cfswarm.deploy.recording.messages import MESSAGE_TYPES
from cfswarm.deploy.recording.recorder import Recorder, RunInfo
from cfswarm.deploy.station.flight_log import StationRecorder
from cfswarm.deploy.station.inputs import TickInput
from cfswarm.deploy.station.loop import Seeds, Station
from cfswarm.deploy.station.radio_monitor import RadioMonitor
from cfswarm.deploy.station.runner import make_policy
from cfswarm.deploy.virtual.radio import VirtualRadio
from cfswarm.mocap.frame import BodyPose, MocapFrame

FRAME_NS = 10_000_000
HOVER = {"cf1": (-1.0, -1.0, 1.0), "cf2": (1.0, -1.0, 1.0), "cf3": (0.0, 1.2, 1.0)}


def _validator(topic: str) -> jsonschema.Draft202012Validator:
    schema = json.loads(topics.JSON_TOPICS[topic].schema_json())
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> dict[str, list[dict]]:
    """A short in-process flight through the Station and its recorder, every record group on; then each JSON
    message as the file holds it (raw JSON, packed arrays unpacked by nobody)."""
    cfg = load_config(default_dry_run_config_path())
    cfg = dataclasses.replace(
        cfg,
        mission=dataclasses.replace(cfg.mission, duration_s=1.0, takeoff_duration_s=0.5, land_duration_s=0.5),
        logging=dataclasses.replace(cfg.logging, record=RECORD_GROUPS),
    )
    path = tmp_path_factory.mktemp("schemas") / "flight.mcap"
    policy, environment = make_policy(cfg, 0)
    seeds = Seeds.from_mission_seed(cfg.mission.seed)
    with Recorder(path, RunInfo(config=config_to_dict(cfg), seeds=seeds.as_dict())) as recorder:
        station = Station(cfg, policy, seeds, environment, recorder=StationRecorder(recorder, cfg))
        for k in range(300):
            t = 1_000_000_000 + k * FRAME_NS
            telemetry = tuple(Telemetry(t, True, position=p, battery_v=4.0, battery_level=90) for p in HOVER.values())
            vehicles = tuple(VehicleStatus(True, 4.0) for _ in HOVER)
            station.tick(
                TickInput(
                    t, MocapFrame(t, {n: BodyPose(p) for n, p in HOVER.items()}, k), vehicles, telemetry=telemetry
                )
            )
            if station.done:
                break
        station.close()
    messages: dict[str, list[dict]] = {}
    with open(path, "rb") as file:
        for _, channel, message in make_reader(file).iter_messages():
            if channel.message_encoding == "json":
                messages.setdefault(channel.topic, []).append(json.loads(message.data))
    return messages


def test_every_json_topic_has_a_message_class():
    assert set(MESSAGE_TYPES) == set(topics.JSON_TOPICS)


def test_every_recorded_message_validates_against_its_generated_schema(recorded):
    # radio stats: the next test; a script's commands: tests/api/test_script_replay.py; a late answer of a
    # distributed step: tests/distributed/test_late_answer.py
    assert set(recorded) == set(topics.JSON_TOPICS) - {topics.RADIO_STATS, topics.SCRIPT_COMMANDS, topics.GP_LATE}
    for topic, messages in recorded.items():
        validator = _validator(topic)
        for message in messages:
            errors = sorted(validator.iter_errors(message), key=lambda e: list(e.path))
            assert not errors, f"{topic}: {errors[0].message} at {list(errors[0].path)}"


def test_every_declared_field_is_written(recorded):
    """A field the schema declares that no message of a flight ever carries is drift too (a distributed step's
    fields and the filters' names are left out: this in-process flight never limits or distributes)."""
    optional = {topics.GP_STATE: {"heard", "missing", "fresh"}, topics.SETPOINT: {"limited_by"}}
    for topic, messages in recorded.items():
        schema = topics.JSON_TOPICS[topic].schema
        declared = set(schema["properties"])
        assert declared == set().union(*map(set, messages)), topic
        item = schema["properties"].get("agents", {}).get("additionalProperties", {})
        if "properties" in item:
            written = set().union(*(set(agent) for m in messages for agent in m["agents"].values()))
            assert set(item["properties"]) - optional.get(topic, set()) <= written, topic


def test_a_radio_s_stats_validate_against_their_schema():
    radio = VirtualRadio("udp://127.0.0.1:19851", profile_for(RadioConfig()))
    monitor = RadioMonitor(lambda: [radio.snapshot()], period_ns=1)
    monitor.sample(1)
    messages, _ = monitor.sample(1_000_000_001)
    assert messages
    validator = _validator(topics.RADIO_STATS)
    for message in messages:
        validator.validate(json.loads(json.dumps(message)))


@pytest.mark.parametrize(
    "agent_setpoint",
    [
        {"mode": "hover"},  # a mode nothing produces
        {"mode": "velocity", "velocity": [0.0, 0.0, 0.0], "yaw_deg": 0.0},  # a field nothing declares
        {"velocity": [0.0, 0.0, 0.0]},  # no mode
        {"mode": "takeoff", "height_m": "1"},  # a string for a number
    ],
)
def test_a_setpoint_that_drifted_from_its_declaration_is_refused(agent_setpoint):
    errors = list(_validator(topics.SETPOINT).iter_errors({"t_ns": 1, "agents": {"cf1": agent_setpoint}}))
    assert errors
