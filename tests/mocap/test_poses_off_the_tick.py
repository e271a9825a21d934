"""Poses off the tick (docs/radio-model.md §10): the mocap source hands each frame to its listener as the frame
arrives, before the caller's poll returns it, and the forwarder's own tracker applies the station tracker's rule
to every frame, so that a pose the rule rejects is never sent, whichever frames the tick reads."""

from __future__ import annotations

import threading
import time

from cfswarm.deploy.pose_forwarding import PoseForwarder
from cfswarm.mocap.frame import BodyPose, MocapFrame
from cfswarm.mocap.libmotioncapture_source import LibMotionCaptureSource, MocapConfig
from cfswarm.mocap.tracker import Tracker, TrackerLimits

MS = 1_000_000
Q = (0.0, 0.0, 0.6, 0.8)


class Sink:
    def __init__(self):
        self.poses = []

    def send_pose(self, position, quaternion):
        self.poses.append((position, quaternion))


def test_the_listener_gets_every_frame_before_the_caller_and_a_failing_listener_stops_nothing():
    config = MocapConfig("mock", options={"rigid_bodies": "cf1(1,2,3,1,0,0,0)", "frequency": "100"}, bodies=("cf1",))
    heard: list[MocapFrame] = []
    first = threading.Event()

    def listener(frame: MocapFrame) -> None:
        heard.append(frame)
        first.set()
        if len(heard) == 3:
            raise RuntimeError("a listener's bug")

    with LibMotionCaptureSource(config) as source:
        source.listen(listener)
        assert first.wait(15.0), "no frame reached the listener"
        time.sleep(0.2)  # the caller polls nothing meanwhile: the frames reach the listener all the same
        assert len(heard) >= 5 and source.listener_errors == 1
        assert [f.frame_number for f in heard] == list(range(heard[0].frame_number, heard[0].frame_number + len(heard)))
        frame = source.wait(1.0)
        assert frame is not None and frame.bodies["cf1"] == heard[-1].bodies["cf1"]
        assert frame.bodies["cf1"] == BodyPose((1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0), True)
        source.listen(None)
        stopped = len(heard)
        time.sleep(0.1)
        assert len(heard) == stopped  # once listen(None) returned, nothing more
        assert source.wait(1.0) is not None  # and the caller still gets its frames


def test_the_forwarder_applies_the_station_rule_to_every_frame_and_never_sends_what_it_rejects():
    station = Tracker({"a": "cf1", "b": "cf2"}, TrackerLimits(reacquire_frames=3))
    twin = station.twin()
    assert (twin.agents, twin.limits) == (station.agents, station.limits) and twin is not station
    sinks = {"a": Sink(), "b": Sink()}
    forwarder = PoseForwarder(sinks, twin)
    frames = []
    for k in range(12):
        b = (1.0, 0.0, 1.0) if k < 4 else (3.0, 0.0, 1.0)  # cf2 jumps 2 m at frame 4: an outlier, then reacquired
        frames.append(MocapFrame(k * 10 * MS, {"cf1": BodyPose((0.0, 0.001 * k, 1.0), Q), "cf2": BodyPose(b, Q)}))
    frames[6] = MocapFrame(60 * MS, {"cf1": BodyPose((0.0, 0.006, 1.0), (0.0, 0.0, 0.0, 2.0))})  # bad quaternion

    accepted = {"a": [], "b": []}
    for frame in frames:  # the rule itself, on every frame: what must and may be sent
        for agent in station.update(frame):
            accepted[agent].append(station.latest_pose(agent))
    for frame in frames:
        forwarder.forward_frame(frame)
    assert sinks["a"].poses == accepted["a"] and sinks["b"].poses == accepted["b"]
    assert len(sinks["b"].poses) == 4 + (12 - 4 - 1 - 2)  # the jump held back until reacquired (frame 6 lacks cf2)
    assert ((0.0, 0.006, 1.0), None) in sinks["a"].poses  # extpos without the quaternion the rule distrusts
    assert forwarder.stats.withheld == {"a": 0, "b": 3}


def test_a_tick_that_reads_fewer_frames_leaves_the_forwarder_sending_every_one():
    """The tick reads the newest frame at each tick; the forwarder, fed by the source, sends them all."""
    tick = Tracker({"a": "cf1"})
    sink = Sink()
    forwarder = PoseForwarder({"a": sink}, tick.twin())
    for k in range(30):
        frame = MocapFrame(k * 10 * MS, {"cf1": BodyPose((0.01 * k, 0.0, 1.0), Q)})
        forwarder.forward_frame(frame)
        if k % 5 == 4:  # a late tick: four frames overtaken before it read one
            assert tick.update(frame) == ["a"]
    assert len(sink.poses) == 30 and forwarder.stats.sent == {"a": 30}
    assert sink.poses[-1] == tick.latest_pose("a")
