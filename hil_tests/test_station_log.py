"""Flight logs of the real stack: bit-exact replay, a divergence named, a killed ground station (its
Crazyflies stop within about a second, its log is recovered and replays), damaged logs refused."""

from __future__ import annotations

import gc
import hashlib
import json
import logging
import os
import subprocess
import sys
import time
import warnings

import pytest
from mcap.reader import make_reader

from cfswarm.deploy.config import config_to_dict
from cfswarm.deploy.recording.recover import recover_log
from cfswarm.deploy.station import replay as replay_module
from cfswarm.deploy.station.replay import ReplayError, replay
from cfswarm.deploy.station.virtual_lab import VirtualLab
from hil_tests.virtual_flight import events_of, fly_virtual, short_config

pytestmark = pytest.mark.slow

STATION_CHILD = """
import json, sys
from pathlib import Path
from cfswarm.deploy.config import parse_config
from cfswarm.deploy.radio.factory import VehicleSwarm
from cfswarm.deploy.station.runner import fly, mocap_source

cfg = parse_config(json.loads(Path(sys.argv[1]).read_text()))
source = mocap_source(cfg)

def progress(output):
    if output.policy_step is not None:
        print(f"step {output.policy_step.step}", flush=True)

with VehicleSwarm(cfg.vehicles, sys.argv[3], estop_watchdog=cfg.safety.estop_watchdog) as swarm:
    fly(cfg, swarm, source, "test", Path(sys.argv[2]), show_view=False, on_tick=progress)
"""


def digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


MIN_STEPS = 3  # what the replay tests below need to compare and to diverge on


@pytest.fixture(scope="module")
def flight_log(tmp_path_factory, toc_cache):
    """A landed 2 s flight's log with at least MIN_STEPS policy steps. Under `make test` the other worker's flights
    have starved this one to 0-4 of its 10 steps (2 of 3 suite runs on 2026-12-17). Each 0-step flight was landed
    during its takeoff by the safety layer, as it must be, because the virtual lab sharing the loaded cores fell
    behind: 250 ms without a mocap frame, or a world in slow motion at the takeoff check. The mission phase, where
    steps start, never came (BENCHMARKS.md, "a 3-vehicle flight with 0 policy steps"). A clean-clone CI run the same
    day saw the starved lab's other outcome: mocap at 30 Hz, and a vehicle the station stopped as locked by its
    firmware, so the flight did not end ok. Either flight is flown again, up to 3 times, with a warning that names
    what happened: these tests check the replay of a log, the station's outcomes under faults are
    test_station_outcomes' and the fault campaign's, and step timing is bench_loop's and bench_scale's."""
    starved = []
    for attempt in range(3):
        path = tmp_path_factory.mktemp("flight") / "flight.mcap"
        frozen = []  # per tick: the objects the flight froze out of the garbage collector (docs/radio-model.md §12)
        summary, _ = fly_virtual(
            short_config(2.0),
            toc_cache,
            path,
            on_tick=lambda _lab, _output, frozen=frozen: frozen.append(gc.get_freeze_count()),
        )
        assert frozen and min(frozen) > 0, "every tick runs with the set-up frozen out of the collector"
        assert gc.get_freeze_count() == 0, "and the flight gives them back to it when it ends"
        if summary.ok and summary.policy_steps >= MIN_STEPS:
            return path
        starved.append(
            f"attempt {attempt}: ok {summary.ok}, {summary.policy_steps} steps in {summary.ticks} ticks, "
            f"modes {summary.final_modes}: {summary.events}"
        )
        warnings.warn(f"a starved flight, flown again: {starved[-1]}", stacklevel=1)  # visible in the suite's summary
    pytest.fail("no flight ended ok with its policy steps:\n" + "\n".join(starved))


def test_replay_is_bit_identical_and_fast(flight_log):
    report = replay(flight_log)
    assert report.identical, report.divergence
    assert report.compared["/gp/state"] == report.steps >= MIN_STEPS  # every step the flight ran (flight_log)
    assert report.compared["/setpoint"] > 10
    assert report.speed > 2.0  # the benchmark measures it properly; this only catches a collapse


def test_the_log_says_the_policy_was_warmed_up_before_takeoff(flight_log):
    events = events_of(flight_log)  # docs/flight-operations.md §8
    warmed = [i for i, text in enumerate(events) if text.startswith("policy warm-up: one throwaway step of 3 agents")]
    takeoff = next(i for i, text in enumerate(events) if "-> taking off" in text)
    assert len(warmed) == 1 and warmed[0] < takeoff, events


def test_a_changed_pipeline_is_caught_at_its_first_divergence(flight_log, monkeypatch):
    from cfswarm.policy.baselines import RandomPolicy
    from cfswarm.policy.env import EnvConfig

    monkeypatch.setattr(replay_module, "make_policy", lambda cfg, seed: (RandomPolicy(seed), EnvConfig()))
    report = replay(flight_log)
    assert not report.identical
    divergence = report.divergence
    # The GP states of step 0 are computed before the policy acts, so they still agree.
    assert (divergence.topic, divergence.step) == ("/action", 0)
    assert divergence.agent == "cf1" and divergence.path == "agents.cf1[0]"
    assert "first divergence: /action" in str(divergence) and "step 0" in str(divergence)


@pytest.mark.parametrize("damage", ["truncated", "corrupt"])
def test_a_damaged_log_is_refused_clearly_and_left_as_it_was(flight_log, tmp_path, damage):
    bad = tmp_path / f"{damage}.mcap"
    data = bytearray(flight_log.read_bytes())
    if damage == "truncated":
        data = data[: len(data) // 2]
    else:  # zero bytes inside the compressed records of a chunk in the middle of the flight
        with flight_log.open("rb") as stream:
            chunks = sorted(make_reader(stream).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
        chunk = chunks[len(chunks) // 2]
        middle = chunk.chunk_start_offset + chunk.chunk_length // 2
        data[middle : middle + 256] = bytes(256)
    bad.write_bytes(bytes(data))
    before, listing = digest(bad), sorted(os.listdir(tmp_path))
    with pytest.raises(ReplayError) as info:
        replay(bad)
    message = str(info.value)
    assert str(bad) in message
    assert "recover" in message or "corrupt" in message, message
    assert digest(bad) == before and sorted(os.listdir(tmp_path)) == listing


def test_killed_station_stops_every_crazyflie_within_a_second_and_its_log_is_recovered(tmp_path, toc_cache, caplog):
    caplog.set_level(logging.WARNING, logger="cfswarm.deploy.virtual")
    log_path = tmp_path / "killed.mcap"
    cfg = short_config(6.0, estop_watchdog=True)  # opt-in (docs/lab-path.md §3): this flight arms it, as its lab would
    with VirtualLab(cfg) as lab:
        config_file = tmp_path / "config.json"
        config_file.write_text(json.dumps(config_to_dict(lab.cfg)))
        child = subprocess.Popen(
            [sys.executable, "-c", STATION_CHILD, str(config_file), str(log_path), str(toc_cache)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            for line in child.stdout:
                if line.strip() == "step 5":
                    break
            else:
                pytest.fail(f"the station never reached step 5: {child.stderr.read()}")
            assert all(cf.is_flying for cf in lab.swarm.crazyflies)
            child.kill()
            killed = time.monotonic()
            child.wait(5)
            while not all(cf.is_locked for cf in lab.swarm.crazyflies) and time.monotonic() - killed < 3.0:
                time.sleep(0.01)
            stopped_after = time.monotonic() - killed
        finally:
            if child.poll() is None:
                child.kill()
            child.stdout.close()
            child.stderr.close()
        assert all(cf.is_locked for cf in lab.swarm.crazyflies)
    # The e-stop watchdog (1 s after the last keep-alive, sent every 0.25 s) stops them, not the 2 s
    # setpoint watchdog.
    assert 0.6 <= stopped_after <= 1.6, stopped_after
    assert sum("emergency-stop watchdog expired" in r.getMessage() for r in caplog.records) == 3

    with pytest.raises(ReplayError, match="recover"):
        replay(log_path)
    recovered = recover_log(log_path, tmp_path / "recovered.mcap")
    assert recovered.messages > 100
    report = replay(recovered.output)
    assert report.divergence is None, report.divergence
    assert report.steps >= 4  # at most about a second of the flight was lost with the writer
