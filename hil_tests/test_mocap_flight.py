"""Dry-run flights of 3 virtual Crazyflies that know where they are only through the mocap chain:

    virtual physics -> TruthBoard -> NatNet emulator (its own process) -> real libmotioncapture client
    (its own process) -> the pose forwarding off the tick (runner.forward_poses), the tick's tracker beside it
    -> real cflib extpose over udp:// -> virtual estimator

The rest of the tick (modes, policy, setpoints) is left out: the tests fly with their own commands.

The estimates the Crazyflies log back (cflib log blocks) are compared with the simulator's truth.
The virtual estimator dead-reckons on its IMU between poses, with a drifting accelerometer bias, so
with forwarding switched off its estimate must drift away.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from cfswarm.deploy.pose_forwarding import ForwardingConfig
from cfswarm.deploy.radio.cflib_link import CflibSwarm
from cfswarm.mocap.emulator import EmulatorConfig, EmulatorProcess
from cfswarm.mocap.libmotioncapture_source import LibMotionCaptureSource, MocapConfig
from cfswarm.mocap.source import EventKind
from cfswarm.mocap.truth import TruthBoard
from hil_tests.mocap_stages import TickMocap, mocap_station

pytestmark = pytest.mark.slow

NAMES = ["cf1", "cf2", "cf3"]
HEIGHT_M = 0.5


class MocapRig:
    """The whole chain for one test; `close()` stops everything it started, in reverse order."""

    def __init__(self, link_config, **emulator_options):
        from cfswarm.deploy.virtual import VirtualSwarm

        self.board = TruthBoard.create(NAMES)
        self.virtual = VirtualSwarm(count=len(NAMES), base_port=0, body_names=NAMES, truth_board=self.board).start()
        self.emulator = EmulatorProcess(EmulatorConfig.on_free_ports(**emulator_options), self.board).start()
        self.source = LibMotionCaptureSource(
            MocapConfig(
                "optitrack", "127.0.0.1", {"port_command": str(self.emulator.config.command_port)}, tuple(NAMES)
            )
        )
        self.links = CflibSwarm(self.virtual.uris, names=NAMES, config=link_config)
        self.links.connect_all(15.0)
        station = mocap_station(NAMES, self.virtual.uris, self.links)
        self.mocap = TickMocap(station, self.source).start()
        self.tracker, self.forwarder = station.tracker, self.mocap.forwarder
        self.source_ready()

    def source_ready(self, timeout_s: float = 15.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not all(t.tracked for t in self.tracker.tracks(time.monotonic_ns()).values()):
            assert time.monotonic() < deadline, f"mocap never tracked every body: {self.mocap.events}"
            time.sleep(0.02)

    def take_off(self) -> None:
        self.links.reset_estimators(15.0)  # converges only if the forwarded poses reach the estimators
        self.links.arm_all(5.0)
        for link in self.links:
            start = link.telemetry().position
            link.takeoff(start[2] + HEIGHT_M, 1.5)
        time.sleep(2.5)

    def sample_errors(self, duration_s: float) -> np.ndarray:
        """Logged-back estimate minus the true position at the instant the log sample arrived, for every
        new log sample over `duration_s`: (samples, 3). The truth is sampled alongside and interpolated,
        so that this loop's own polling delay does not count as estimator error."""
        last_t = {link.name: 0 for link in self.links}
        history: list[tuple[int, list]] = []
        pending = []  # (vehicle index, t_ns, logged position)
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            history.append((time.monotonic_ns(), [cf.true_position for cf in self.virtual.crazyflies]))
            for i, link in enumerate(self.links):
                telemetry = link.telemetry()
                if telemetry.position is not None and telemetry.t_ns != last_t[link.name]:
                    last_t[link.name] = telemetry.t_ns
                    pending.append((i, telemetry.t_ns, telemetry.position))
            time.sleep(0.005)
        times = np.array([t for t, _ in history], dtype=float)
        truth = np.array([positions for _, positions in history])  # (samples, vehicles, 3)
        return np.array(
            [
                np.subtract(position, [np.interp(t_ns, times, truth[:, i, axis]) for axis in range(3)])
                for i, t_ns, position in pending
                if times[0] <= t_ns <= times[-1]
            ]
        )

    def close(self) -> None:
        for step in (
            self.mocap.stop,
            self.links.close_all,
            self.source.close,
            self.emulator.stop,
            self.virtual.stop,
            self.board.close,
        ):
            step()


@pytest.fixture
def mocap_rig(link_config):
    rigs = []

    def make(**emulator_options) -> MocapRig:
        rigs.append(MocapRig(link_config, **emulator_options))
        return rigs[-1]

    yield make
    for rig in rigs:
        rig.close()


def _rms(errors: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(errors**2, axis=1))))


def test_estimates_follow_the_truth_through_the_mocap_chain_and_drift_without_it(mocap_rig):
    rig = mocap_rig(rate_hz=100.0)
    rig.take_off()
    for link in rig.links:  # move while measuring: an estimator that only held still would not do
        here = link.telemetry().position
        link.go_to((here[0] + 0.3, here[1] - 0.2, here[2]), 2.0)
    sent_before = dict(rig.forwarder.stats.sent)
    tracked = rig.sample_errors(3.0)
    rms_tracked = _rms(tracked)
    assert len(tracked) > 3 * 100 * 3.0 * 0.6  # the log blocks come back at about 100 Hz each
    assert rms_tracked < 0.01, f"RMS {rms_tracked * 100:.2f} cm between logged estimates and truth"
    health = rig.tracker.health(time.monotonic_ns())
    assert 40 < health.rate_hz < 120  # 100 Hz served; a machine loaded far past its cores receives fewer
    assert all(rig.forwarder.stats.sent[name] - sent_before[name] > 120 for name in NAMES)  # 300 frames served

    rig.forwarder.config = ForwardingConfig(enabled=False)
    time.sleep(3.0)
    drifted = rig.sample_errors(0.5)
    drift = np.linalg.norm(drifted, axis=1).mean()
    assert drift > max(0.03, 5 * rms_tracked), f"estimates stayed within {drift * 100:.1f} cm of the truth"
    print(
        f"estimate - truth: RMS {rms_tracked * 1000:.1f} mm over {len(tracked)} log samples with forwarding, "
        f"mean {drift * 1000:.0f} mm after 3 s without"
    )

    rig.forwarder.config = ForwardingConfig(enabled=True)
    time.sleep(1.5)
    assert _rms(rig.sample_errors(1.0)) < 0.02  # forwarding back on pulls the estimates back
    for link in rig.links:
        link.land(2.0)


def test_an_occluded_body_is_flagged_and_not_forwarded_while_the_others_are(mocap_rig):
    rig = mocap_rig(rate_hz=100.0)
    sent_before = dict(rig.forwarder.stats.sent)
    rig.emulator.occlude("cf2", 0.6)
    flagged = None
    started = time.monotonic_ns()
    while time.monotonic_ns() - started < 1.2e9:
        track = rig.tracker.track("cf2", time.monotonic_ns())
        if flagged is None and not track.tracked:
            flagged = track
            sent_at_flag = rig.forwarder.stats.sent["cf2"]
            withheld_at_flag = rig.forwarder.stats.withheld["cf2"]
        time.sleep(0.002)
    assert flagged is not None, "the occluded body was never flagged"
    assert flagged.age_ms < 100  # flagged within 100 ms of its last valid frame
    stats = rig.forwarder.stats
    assert stats.withheld["cf2"] - withheld_at_flag >= 15  # about 55 frames of occlusion at 100 Hz
    assert stats.sent["cf2"] > sent_at_flag  # and forwarded again once it reappears
    assert stats.sent["cf1"] - sent_before["cf1"] > 40  # the others were forwarded meanwhile (120 frames)
    assert rig.tracker.track("cf2", time.monotonic_ns()).tracked


def test_a_stopped_mocap_is_detected_within_200_ms_and_the_loop_keeps_running(mocap_rig):
    rig = mocap_rig(rate_hz=100.0)
    rig.emulator.pause(1.0)
    paused_at = time.monotonic_ns()
    deadline = paused_at + 3e9
    while not any(e.kind is EventKind.NO_FRAMES for e in rig.mocap.events) and time.monotonic_ns() < deadline:
        time.sleep(0.005)
    no_frames = next(e for e in rig.mocap.events if e.kind is EventKind.NO_FRAMES)
    assert (no_frames.t_ns - paused_at) / 1e6 < 200 + 30  # the pause command itself takes a few ms
    assert not any(t.tracked for t in rig.tracker.tracks(time.monotonic_ns()).values())
    time.sleep(1.2)
    assert rig.mocap.alive
    assert any(e.kind is EventKind.FRAMES_RESUMED for e in rig.mocap.events)
    assert all(t.tracked for t in rig.tracker.tracks(time.monotonic_ns()).values())
