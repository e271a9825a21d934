"""Replay: feed a flight log's recorded inputs through the same Station and compare what comes out.

The inputs are the tick clock (`/tracker`, one per tick), the frames the ticks consumed (`/mocap/frame`),
the vehicles' status (`/telemetry`, written whenever it changed), the operator's requests (`/events`
from "operator") and, for a script's flight, the commands each step flew (`/script/commands`, which a
ScriptPolicy flies again in the script's place, docs/script-api.md §3); the configuration and seeds come
from the log's run metadata. The outputs compared
are the GP states, the actions and the setpoints, in their logged JSON form (floats by repr, so equal
means bit-identical). The first difference is reported by topic, time, step, agent and field.
"""

from __future__ import annotations

import math
import re
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cfswarm import __version__
from cfswarm.deploy.station.script_policy import RecordedCommands, ScriptPolicy, script_policy
from cfswarm.deploy.config import ConfigError, FlightConfig, parse_config
from cfswarm.deploy.radio.base import VehicleStatus
from cfswarm.deploy.recording import topics
from cfswarm.deploy.recording.reader import FlightLog, FlightLogError, decode_json
from cfswarm.deploy.recording.recorder import encode_json
from cfswarm.deploy.station.flight_log import (
    OPERATOR_SOURCE,
    POLICY_SOURCE,
    action_message,
    gp_state_message,
    operator_source,
    read_distributed_records,
    setpoint_message,
)
from cfswarm.deploy.station.inputs import Operator, TickInput
from cfswarm.deploy.station.loop import Seeds, Station, TickOutput
from cfswarm.deploy.station.planner import StepTiming
from cfswarm.deploy.station.runner import make_policy, policy_fingerprint
from cfswarm.mocap.frame import frame_from_dict

INPUT_TOPICS = (
    topics.TRACKER,
    topics.MOCAP_FRAME,
    topics.TELEMETRY,
    topics.EVENTS,
    topics.SCRIPT_COMMANDS,
    topics.GP_LATE,
)
CHECKED_TOPICS = (topics.GP_STATE, topics.ACTION, topics.SETPOINT)


class ReplayError(RuntimeError):
    """The log cannot be replayed; the message says why and what to do."""


@dataclass(frozen=True)
class Divergence:
    topic: str
    t_s: float  # since the first tick
    step: int | None
    agent: str | None
    path: str  # where inside the message, e.g. "matrix_upper[17]"
    recorded: object
    replayed: object

    def __str__(self) -> str:
        where = f"{self.topic} at t = {self.t_s:.3f} s" + (f", step {self.step}" if self.step is not None else "")
        who = f", agent {self.agent}" if self.agent else ""
        return f"first divergence: {where}{who}, {self.path}: recorded {self.recorded!r}, replayed {self.replayed!r}"


@dataclass
class ReplayReport:
    path: Path
    ticks: int = 0
    steps: int = 0
    compared: dict[str, int] = field(default_factory=lambda: {topic: 0 for topic in CHECKED_TOPICS})
    divergence: Divergence | None = None
    log_span_s: float = 0.0
    wall_s: float = 0.0
    truncated_tail: bool = False  # the log's last tick was cut short (a recovered log): not compared
    policy_changed: str | None = None  # "flown: X, now: Y" when the policy's code differs from the flight's
    software_changed: str | None = None  # "recorded by cfswarm X, replayed by Y" when the versions differ

    @property
    def speed(self) -> float:
        return self.log_span_s / self.wall_s if self.wall_s > 0 else math.inf

    @property
    def identical(self) -> bool:
        """No divergence, and every checked topic the flight produced was compared. A flight that ended before
        its first policy step (landed in takeoff) has setpoints but no GP states or actions, in the log and in
        the replay alike (one without the other is a divergence), and is identical on its setpoints."""
        expected = CHECKED_TOPICS if self.steps else (topics.SETPOINT,)
        return self.divergence is None and all(self.compared[topic] for topic in expected)


def _plain(message: object) -> Any:
    """A message as the log gives it back: through the recorder's JSON encoding and the reader's decoding."""
    return decode_json(encode_json(message))


def _first_difference(recorded, replayed, path: str = "") -> tuple[str, object, object] | None:
    if isinstance(recorded, dict) and isinstance(replayed, dict):
        for key in sorted(set(recorded) | set(replayed)):
            if key == "t_ns":
                continue
            if key not in recorded or key not in replayed:
                return f"{path}{key}", recorded.get(key, "<absent>"), replayed.get(key, "<absent>")
            found = _first_difference(recorded[key], replayed[key], f"{path}{key}.")
            if found:
                return found
        return None
    if isinstance(recorded, list) and isinstance(replayed, list):
        if len(recorded) != len(replayed):
            return f"{path.rstrip('.')} length", len(recorded), len(replayed)
        for k, (a, b) in enumerate(zip(recorded, replayed)):
            found = _first_difference(a, b, f"{path.rstrip('.')}[{k}].")
            if found:
                return found
        return None
    if isinstance(recorded, np.ndarray) or isinstance(replayed, np.ndarray):
        a, b = np.asarray(recorded), np.asarray(replayed)
        if a.dtype != b.dtype or a.shape != b.shape:
            return f"{path.rstrip('.')} dtype/shape", f"{a.dtype}{a.shape}", f"{b.dtype}{b.shape}"
        if a.tobytes() != b.tobytes():  # bits, so that NaN equals NaN and -0.0 differs from 0.0
            k = (
                int(
                    np.flatnonzero(a.view(np.uint8).reshape(a.size, -1) != b.view(np.uint8).reshape(b.size, -1))[0]
                    // a.itemsize
                )
                if a.size
                else 0
            )
            return f"{path.rstrip('.')}[{k}]", a.flat[k].item(), b.flat[k].item()
        return None
    # JSON keeps the type of a number: 1.0 and 1 differ, as their bits do.
    if type(recorded) is not type(replayed) or recorded != replayed:
        return path.rstrip("."), recorded, replayed
    return None


def _outputs(station: Station, output: TickOutput) -> dict[str, dict]:
    """The checked topics' messages of one replayed tick, built as the recorder builds them."""
    names, t = station.names, output.t_ns
    produced: dict[str, dict] = {}
    step = output.policy_step
    if step is not None:
        produced[topics.GP_STATE] = gp_state_message(t, names, step)
        produced[topics.ACTION] = action_message(t, names, step)
    if output.setpoints:
        produced[topics.SETPOINT] = setpoint_message(t, names, output.setpoints)
    return {topic: _plain(message) for topic, message in produced.items()}


def _step_timings(path: Path, by_time) -> dict[int, StepTiming]:
    """When each policy step started and was applied in the flight (replay starts and applies it then)."""
    timings = {}
    for t, messages in by_time.items():
        for state in messages.get(topics.GP_STATE, ()):
            if "started_t_ns" not in state:
                raise ReplayError(
                    f"{path}: its {topics.GP_STATE} messages do not say when each step started "
                    f"(a log of an older cfswarm); it cannot be replayed by this version"
                )
            timings[int(state["step"])] = StepTiming(int(state["started_t_ns"]), t)
    return timings


def _policy(path: Path, cfg: FlightConfig, seeds: Seeds, fingerprint: str, by_time):
    """The policy that flew: the configured one, or for a script's flight a ScriptPolicy fed by its records."""
    if fingerprint.split(" ")[0] != ScriptPolicy.name:
        return make_policy(cfg, seeds.policy)
    records = [m for messages in by_time.values() for m in messages.get(topics.SCRIPT_COMMANDS, ())]
    if not records and any(topics.GP_STATE in messages for messages in by_time.values()):
        raise ReplayError(
            f"{path}: a script's flight without {topics.SCRIPT_COMMANDS} (written by an older cfswarm): "
            "what the script asked is not in the log, so it cannot be flown again"
        )
    try:
        commands = RecordedCommands.from_messages(records, [v.name for v in cfg.vehicles])
    except (KeyError, ValueError, TypeError, IndexError) as error:
        raise ReplayError(
            f"{path}: a {topics.SCRIPT_COMMANDS} record is damaged ({type(error).__name__}: {error}): "
            f"the script's flight cannot be flown again"
        ) from None
    return script_policy(cfg, commands)


def _load(path: Path):
    try:
        log = FlightLog.open(path)
    except FlightLogError as error:
        raise ReplayError(str(error)) from None
    try:
        run = log.run_info()
        cfg = parse_config(run.config, f"{path} (recorded configuration)")
        seeds = Seeds(sensor=run.seeds["sensor"], policy=run.seeds["policy"])
    except (FlightLogError, KeyError) as error:
        log.close()
        raise ReplayError(
            f"{path}: no replayable run metadata ({error}); was it written by `cfswarm fly`/`dry-run`?"
        ) from None
    except ConfigError as error:
        log.close()
        raise ReplayError(f"{path}: the recorded configuration no longer validates:\n{error}") from None
    return log, cfg, seeds, run.software_version


def replay(path: str | Path, verify: bool = True) -> ReplayReport:
    """Re-run the pipeline on a log's inputs; with `verify`, stop at the first output that differs."""
    path = Path(path)
    log, cfg, seeds, recorded_by = _load(path)
    report = ReplayReport(path)
    if recorded_by != __version__:
        # bit-exactness holds within one version: a release may change the numerics (docs/architecture.md §6)
        report.software_changed = f"recorded by cfswarm {recorded_by}, replayed by {__version__}"
    started = time.perf_counter()  # replay speed: reading the log and running the ticks
    with log:
        by_time: dict[int, dict[str, list]] = defaultdict(lambda: defaultdict(list))
        try:
            for message in log.messages(INPUT_TOPICS + CHECKED_TOPICS):
                by_time[message.log_time_ns][message.topic].append(message.data)
        except FlightLogError as error:
            raise ReplayError(str(error)) from None
    flown = [
        e.message for messages in by_time.values() for e in messages.get(topics.EVENTS, ()) if e.name == POLICY_SOURCE
    ]
    policy, environment = _policy(path, cfg, seeds, flown[0] if flown else "", by_time)
    station = Station(cfg, policy, seeds, environment, step_timings=_step_timings(path, by_time))
    # a distributed flight: what each agent heard, who did not answer, and what the late answers heard
    # (docs/distribution.md §4-5)
    read_distributed_records(
        station.planner.pipeline,
        station.names,
        [state for messages in by_time.values() for state in messages.get(topics.GP_STATE, ())],
        [late for messages in by_time.values() for late in messages.get(topics.GP_LATE, ())],
    )
    if flown and flown[0] != policy_fingerprint(policy):
        report.policy_changed = f"flown: {flown[0]}, now: {policy_fingerprint(policy)}"
    names = station.names
    vehicles = [VehicleStatus(link_up=False) for _ in names]
    operator = Operator.NONE
    requests = [Operator.NONE] * len(names)
    sources = {operator_source(name): i for i, name in enumerate(names)}
    first = None
    last_t = max(by_time, default=None)
    for t in sorted(by_time):
        messages = by_time[t]
        for item in messages.get(topics.TELEMETRY, ()):
            vehicles[names.index(item["agent"])] = VehicleStatus.from_dict(item["status"])
        for event in messages.get(topics.EVENTS, ()):
            if event.name == OPERATOR_SOURCE:
                operator = Operator(event.message)
            elif event.name in sources:
                requests[sources[event.name]] = Operator(event.message)
        if topics.TRACKER not in messages:
            continue
        first = t if first is None else first
        frames = messages.get(topics.MOCAP_FRAME, ())
        frame = frame_from_dict(frames[0]) if frames else None
        output = station.tick(TickInput(t, frame, tuple(vehicles), operator, requests=tuple(requests)))
        report.ticks += 1
        report.steps += output.policy_step is not None
        if not verify:
            continue
        produced = _outputs(station, output)
        for topic in CHECKED_TOPICS:
            recorded = messages.get(topic, [None])[0]
            replayed = produced.get(topic)
            if recorded is None and replayed is None:
                continue
            if recorded is None and t == last_t:  # the writer died mid-tick: nothing recorded to compare
                report.truncated_tail = True
                continue
            report.compared[topic] += 1
            difference = _first_difference(recorded or {}, replayed or {})
            if difference is not None:
                named = re.match(r"agents\.([^.\[]+)", difference[0])
                agent = named.group(1) if named else None
                step = (recorded if recorded is not None else replayed or {}).get("step")
                report.divergence = Divergence(topic, (t - first) / 1e9, step, agent, *difference)
                report.wall_s = time.perf_counter() - started
                report.log_span_s = (t - first) / 1e9
                return report
    report.wall_s = time.perf_counter() - started
    report.log_span_s = 0.0 if first is None or last_t is None else (last_t - first) / 1e9
    if report.ticks == 0:
        raise ReplayError(f"{path} holds no ticks (no {topics.TRACKER} messages): nothing to replay")
    return report
