"""`[radio] workers = "per-radio"` (docs/radio-model.md §9): each dongle's cflib links in a worker process of their
own. A dry-run on two radios lands everyone and replays bit for bit, and a station killed with SIGKILL leaves no
worker behind."""

from __future__ import annotations

import dataclasses
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from cfswarm.deploy.config import CommandsConfig, default_dry_run_config_path, load_config
from cfswarm.deploy.radio.factory import VehicleSwarm
from cfswarm.deploy.radio.radio_worker import RadioWorker, dongle_of
from cfswarm.deploy.recording.reader import FlightLog
from cfswarm.deploy.station.replay import replay
from cfswarm.deploy.station.runner import fly, mocap_source
from cfswarm.deploy.station.virtual_lab import VirtualLab

RADIOS = 2


def two_radio_config():
    """The dry-run mission's three Crazyflies split over radio://0 and radio://1, their links in radio workers."""
    cfg = load_config(default_dry_run_config_path())
    vehicles = tuple(
        dataclasses.replace(v, uri=f"radio://{k % RADIOS}/80/2M/E7E7E7E7{k // RADIOS + 1:02X}")
        for k, v in enumerate(cfg.vehicles)
    )
    mission = dataclasses.replace(cfg.mission, duration_s=2.0, takeoff_duration_s=2.0, land_duration_s=1.0)
    return dataclasses.replace(
        cfg, vehicles=vehicles, mission=mission, radio=dataclasses.replace(cfg.radio, workers="per-radio")
    )


def test_a_dongle_is_one_worker_whatever_its_channels():
    assert dongle_of("radio://0/80/2M") == dongle_of("radio://0/20/2M") == "radio://0"
    assert dongle_of("radio://1/80/2M") == "radio://1"
    assert dongle_of("udp://127.0.0.1:19850") == dongle_of("udp://127.0.0.1:19851") == "udp://"  # unnamed: one


def test_a_dry_run_with_per_radio_workers_lands_everyone_and_replays_bit_exact(tmp_path, toc_cache):
    # with the takeoff, the landing and the armed watchdog's keep-alive broadcast per radio (docs/radio-model.md §11)
    cfg = two_radio_config()
    cfg = dataclasses.replace(
        cfg,
        radio=dataclasses.replace(cfg.radio, commands=CommandsConfig(mode="broadcast")),
        safety=dataclasses.replace(cfg.safety, estop_watchdog=True),
    )
    path = tmp_path / "workers.mcap"
    with VirtualLab(cfg) as lab:
        assert len(lab.swarm.radios) == RADIOS
        source = mocap_source(lab.cfg)
        try:
            with VehicleSwarm(
                lab.cfg.vehicles, toc_cache, telemetry_hz=cfg.radio.telemetry_hz, workers=cfg.radio.workers
            ) as swarm:
                workers = [w for group in swarm.groups for w in group.workers]
                assert sorted(w.spec.dongle for w in workers) == ["radio://0", "radio://1"]
                assert all(w.process.pid != os.getpid() and w.process.is_alive() for w in workers)
                summary = fly(lab.cfg, swarm, source, "test", path, show_view=False, radio_stats=lab.swarm.radio_stats)
                flying = [cf.is_flying for cf in lab.swarm.crazyflies]
                commands = [s["command_broadcasts"] for s in lab.swarm.radio_stats()]
            assert not any(w.process.is_alive() for w in workers)  # closed with the swarm, reaped by its close
        finally:
            source.close()
    assert summary.ok, [str(e) for e in summary.events][-20:]
    assert flying == [False] * len(cfg.vehicles)
    assert all(count >= 2 * 2 * 15 for count in commands), commands  # a takeoff and a landing, 15 times each
    with FlightLog.open(path) as log:
        assert sum(1 for _ in log.messages(["/radio/stats"])) > 0
        forwarded = [m.data.message for m in log.messages(["/events"]) if m.data.name == "poses"]
    # what went to the Crazyflies off the tick (docs/radio-model.md §10): a pose from (nearly) every frame, to each
    # (a frame now and then may lack a body on a machine loaded far past its cores: that one is withheld)
    assert len(forwarded) == 1 and forwarded[0].startswith("poses forwarded from "), forwarded
    frames = int(forwarded[0].split()[3])
    sent = {name: int(count) for name, count in re.findall(r"(cf\d+) (\d+)", forwarded[0])}
    assert frames > 100 and sorted(sent) == sorted(v.name for v in cfg.vehicles), forwarded
    assert all(0.9 * frames <= count <= frames for count in sent.values()), forwarded
    report = replay(path)
    assert report.identical, (report.divergence, report.compared)


STATION = """
import sys, time
from cfswarm.deploy.radio.base import LinkError
from cfswarm.deploy.radio.radio_worker import RadioWorker, WorkerSpec
from cfswarm.deploy.radio.cflib_link import CflibLinkConfig
worker = RadioWorker(WorkerSpec("radio://0", ("udp://127.0.0.1:9",), ("cf1",), (CflibLinkConfig(toc_cache_dir=None),)))
try:
    worker.arm_all(0.1)  # any answer: the worker runs, its stop signals ignored
except LinkError:
    pass
print(worker.process.pid, flush=True)
time.sleep(60)
"""


@pytest.mark.parametrize("station_signal", [signal.SIGKILL, signal.SIGTERM])
def test_a_killed_station_leaves_no_worker_behind(station_signal):
    station = subprocess.Popen([sys.executable, "-c", STATION], stdout=subprocess.PIPE, text=True)
    try:
        worker_pid = int(station.stdout.readline())
        os.kill(worker_pid, signal.SIGINT)  # the worker ignores the group's stop signals: the station lands first
        time.sleep(0.5)
        assert _alive(worker_pid)
        station.send_signal(station_signal)
        station.wait(10)
        deadline = time.monotonic() + 10
        while _alive(worker_pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(worker_pid)
    finally:
        station.kill()
        station.wait()


def _alive(pid: int) -> bool:
    """Running and not a zombie (an orphan is reaped by init, a child of ours would be a zombie until then)."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_a_worker_that_dies_takes_its_links_down_with_a_clear_error():
    from cfswarm.deploy.radio.base import LinkError
    from cfswarm.deploy.radio.cflib_link import CflibLinkConfig
    from cfswarm.deploy.radio.radio_worker import WorkerSpec

    worker = RadioWorker(
        WorkerSpec("radio://0", ("udp://127.0.0.1:9",), ("cf1",), (CflibLinkConfig(toc_cache_dir=None),))
    )
    try:
        worker.process.kill()
        worker.process.join(5)
        deadline = time.monotonic() + 5
        while worker.ended is None and time.monotonic() < deadline:
            time.sleep(0.02)
        with pytest.raises(LinkError, match="radio worker radio://0 ended.*cf1"):
            worker.connect_all(1.0)
        assert not worker.links[0].telemetry().connected
    finally:
        worker.close_all()


def test_hardware_broadcast_goes_through_the_worker_that_holds_the_dongle():
    """Per-radio workers and broadcast positions on Crazyradios go together: the worker of the dongle opens the
    broadcaster on the radio instance its links share (docs/radio-model.md §9). No Crazyradio is plugged in
    here, so the worker's open fails, and the flight's start says which dongle and what to do."""
    from cfswarm.deploy.pose_forwarding import make_pose_forwarder
    from cfswarm.deploy.radio.base import LinkError
    from cfswarm.deploy.radio.cflib_link import CflibLinkConfig
    from cfswarm.deploy.radio.crazyradio import broadcast_problems
    from cfswarm.deploy.radio.radio_worker import WorkerSpec
    from cfswarm.mocap.tracker import Tracker

    cfg = two_radio_config()
    broadcast = dataclasses.replace(cfg, radio=dataclasses.replace(cfg.radio, positions="broadcast"))
    assert broadcast_problems(broadcast) == [] and broadcast_problems(broadcast, virtual=True) == []
    dongle0 = dataclasses.replace(
        broadcast, vehicles=tuple(v for v in broadcast.vehicles if v.uri.startswith("radio://0/"))
    )
    names = tuple(v.name for v in dongle0.vehicles)
    config = CflibLinkConfig(toc_cache_dir=None)
    worker = RadioWorker(WorkerSpec("radio://0", tuple(v.uri for v in dongle0.vehicles), names, (config,) * len(names)))
    try:
        with pytest.raises(LinkError, match=r"radio://0/80/2M.*Crazyradio 0 for broadcasts.*plugged in"):
            make_pose_forwarder(dongle0, dict(zip(names, worker.links)), Tracker({n: n for n in names}))
        assert worker.ended is None  # the refused open left the worker running
    finally:
        worker.close_all()


def test_the_workers_key_round_trips_through_a_flight_log_and_a_wrong_value_names_the_choices():
    from cfswarm.deploy.config import ConfigError, config_to_dict, parse_config

    cfg = two_radio_config()
    document = config_to_dict(cfg)
    assert parse_config(document).radio.workers == "per-radio"
    assert parse_config({k: v for k, v in document.items() if k != "radio"}).radio.workers == "per-radio"
    with pytest.raises(ConfigError, match="workers.*per-radio"):
        parse_config({**document, "radio": {**document["radio"], "workers": "per-channel"}})


def test_held_casts_go_as_one_message_per_worker_and_a_closed_worker_is_reaped_when_close_all_returns():
    from cfswarm.deploy.radio.cflib_link import CflibLinkConfig
    from cfswarm.deploy.radio.radio_worker import WorkerSpec, held_casts

    config = CflibLinkConfig(toc_cache_dir=None)
    worker = RadioWorker(
        WorkerSpec("radio://0", ("udp://127.0.0.1:9", "udp://127.0.0.1:10"), ("cf1", "cf2"), (config, config))
    )
    try:
        sent, send = [], worker._conn.send  # noqa: SLF001 - what goes down the pipe is what is tested
        worker._conn.send = lambda message: (sent.append(message), send(message))  # noqa: SLF001
        with held_casts(worker.links) as unsent:
            for link in worker.links:
                link.keep_alive()
            assert sent == []  # held until the block ends
        assert unsent == [] and sent == [("casts", [(0, "keep_alive", ()), (1, "keep_alive", ())])]
        worker.links[0].keep_alive()  # outside a block: at once, one message
        assert sent[-1] == ("cast", 0, "keep_alive", ())
    finally:
        worker.close_all()
    # reaped by close_all itself, on one thread: no other thread's waitpid can make it read alive afterwards
    assert worker.process.exitcode is not None and not worker.process.is_alive()
    assert not worker._receiver.is_alive()  # noqa: SLF001
