"""`cfswarm replay --verify` on a log whose writer died mid-tick: the last tick's outputs are missing, which is
reported as such and not counted as a divergence."""

from __future__ import annotations

import dataclasses

import cfswarm

from cfswarm.deploy.cli import main
from cfswarm.deploy.config import config_to_dict, default_dry_run_config_path, load_config
from cfswarm.deploy.radio.base import Telemetry, VehicleStatus
from cfswarm.deploy.recording import topics
from cfswarm.deploy.recording.recorder import Recorder, RunInfo
from cfswarm.deploy.station.flight_log import StationRecorder
from cfswarm.deploy.station.inputs import TickInput
from cfswarm.deploy.station.loop import Seeds, Station
from cfswarm.deploy.station.runner import make_policy
from cfswarm.mocap.frame import BodyPose, MocapFrame

FRAME_NS = 10_000_000
HOVER = {"cf1": (-1.0, -1.0, 1.0), "cf2": (1.0, -1.0, 1.0), "cf3": (0.0, 1.2, 1.0)}
CHECKED = (topics.GP_STATE, topics.ACTION, topics.SETPOINT)


class CutLastTick:
    """A recorder whose writer dies during tick `cut_ns`: that tick's checked outputs never reach the file."""

    def __init__(self, recorder: Recorder, cut_ns: int):
        self.recorder, self.cut_ns = recorder, cut_ns

    def write(self, topic: str, t_ns: int, message: object) -> bool:
        if t_ns == self.cut_ns and topic in CHECKED:
            return False
        return self.recorder.write(topic, t_ns, message)


def record_flight(path, ticks: int, cut_ns: int | None = None):
    """`ticks` 100 Hz ticks of the default dry-run config, hovering, recorded to `path` (the checked outputs of tick
    `cut_ns` lost as a dying writer loses them); the last tick's output."""
    cfg = load_config(default_dry_run_config_path())
    cfg = dataclasses.replace(
        cfg, mission=dataclasses.replace(cfg.mission, duration_s=1.0, takeoff_duration_s=0.5, land_duration_s=0.5)
    )
    policy, environment = make_policy(cfg, 0)
    seeds = Seeds.from_mission_seed(cfg.mission.seed)
    with Recorder(path, RunInfo(config=config_to_dict(cfg), seeds=seeds.as_dict())) as recorder:
        sink = recorder if cut_ns is None else CutLastTick(recorder, cut_ns)
        station = Station(cfg, policy, seeds, environment, recorder=StationRecorder(sink, cfg))
        for k in range(ticks):
            t = 1_000_000_000 + k * FRAME_NS
            telemetry = tuple(Telemetry(t, True, position=p, battery_v=4.0) for p in HOVER.values())  # replay's input
            output = station.tick(
                TickInput(
                    t,
                    MocapFrame(t, {n: BodyPose(p) for n, p in HOVER.items()}, k),
                    tuple(VehicleStatus(True, 4.0) for _ in HOVER),
                    telemetry=telemetry,
                )
            )
        station.close()
    return output


def test_a_tick_cut_short_by_the_writer_is_reported_not_compared(tmp_path, capsys):
    path = tmp_path / "cut.mcap"
    ticks = 151  # into the mission; the setpoint stream (20 Hz) goes out on every fifth 100 Hz tick, the last too
    output = record_flight(path, ticks, cut_ns=1_000_000_000 + (ticks - 1) * FRAME_NS)
    assert output.setpoints  # the cut tick had outputs to lose

    assert main(["replay", str(path), "--verify"]) == 0
    printed = capsys.readouterr().out
    assert "bit-identical" in printed
    assert "last tick was cut short" in printed


def test_a_flight_that_ended_before_its_first_policy_step_verifies_on_its_setpoints(tmp_path, capsys):
    """The fault campaign's case: every vehicle landed during takeoff, so the log has setpoints (takeoff, landing)
    and no GP state or action; replay must compare what there is, not call the log empty."""
    path = tmp_path / "takeoff-only.mcap"
    record_flight(path, ticks=60)  # the mission (first policy step) starts at 1.0 s

    assert main(["replay", str(path), "--verify"]) == 0
    printed = capsys.readouterr().out
    assert "0 policy steps" in printed and "bit-identical" in printed and "0 /gp/state" in printed


def test_the_replay_report_names_a_log_recorded_by_another_cfswarm_version(tmp_path, capsys, monkeypatch):
    """Bit-exactness is promised within one version (docs/architecture.md §6): a log recorded by another one that
    diverges says so, so an operator does not chase a bug that is the release's rounding."""
    from cfswarm.deploy.station import replay

    path = tmp_path / "old.mcap"
    record_flight(path, ticks=151)
    monkeypatch.setattr(replay, "__version__", "99.0.0")
    report = replay.replay(path)
    assert (
        report.identical and report.software_changed == f"recorded by cfswarm {cfswarm.__version__}, replayed by 99.0.0"
    )
