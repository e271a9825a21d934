"""Fixtures for tests that fly through cfswarm's cflib backend and the real cflib.

By default every test starts its own virtual Crazyflies in-process on free loopback ports. In hardware
mode (docs/lab-path.md §5) the tests marked `hardware` fly a lab's real Crazyflies instead:
`CFSWARM_HARDWARE_CONFIG=lab.toml` names the lab's flight configuration (its Crazyflies' URIs and rigid
bodies, its mocap, its geofence) and `CFSWARM_HARDWARE_CONFIRM=yes-fly` confirms the area is clear. The
test process then reads the lab's mocap itself and forwards each Crazyflie its pose, as a flight does, and
emergency-stops any Crazyflie that leaves the geofence (the test then fails). Tests marked `destructive`
cut the motors of hovering Crazyflies on purpose; on hardware they also need
`CFSWARM_HARDWARE_DESTRUCTIVE=yes-drop-them`. Tests that need virtual-only fault injection or the true
state skip with the reason.
"""

from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import pytest

from cfswarm.deploy.config import ConfigError, FlightConfig, load_config
from cfswarm.deploy.radio.base import LinkError, Telemetry, Vector3
from cfswarm.deploy.radio.cflib_link import CflibLink, CflibLinkConfig, CflibSwarm

HARDWARE_CONFIG_ENV = "CFSWARM_HARDWARE_CONFIG"
HARDWARE_CONFIRM_ENV = "CFSWARM_HARDWARE_CONFIRM"
HARDWARE_CONFIRM_VALUE = "yes-fly"
DESTRUCTIVE_CONFIRM_ENV = "CFSWARM_HARDWARE_DESTRUCTIVE"
DESTRUCTIVE_CONFIRM_VALUE = "yes-drop-them"
RETIRED_URIS_ENV = "CFSWARM_URIS"  # hardware mode needs the lab's mocap and geofence, so a whole config
POSE_PERIOD_S = 0.01  # virtual: the true pose at 100 Hz; hardware: every mocap frame


def hardware_lab() -> FlightConfig | None:
    """The lab configuration to fly, or None for virtual Crazyflies; ends the run, naming the fix, on a
    missing confirmation or a configuration that cannot fly."""
    if os.environ.get(RETIRED_URIS_ENV, "").strip():
        pytest.exit(
            f"{RETIRED_URIS_ENV} is no longer read: hardware tests need the lab's mocap and geofence too. "
            f"Set {HARDWARE_CONFIG_ENV}=<the lab's flight configuration> instead.",
            returncode=2,
        )
    path = os.environ.get(HARDWARE_CONFIG_ENV, "").strip()
    if not path:
        return None
    if os.environ.get(HARDWARE_CONFIRM_ENV) != HARDWARE_CONFIRM_VALUE:
        pytest.exit(
            f"{HARDWARE_CONFIG_ENV} is set, so these tests would fly real Crazyflies. Clear the flight area and "
            f"set {HARDWARE_CONFIRM_ENV}={HARDWARE_CONFIRM_VALUE} to confirm, or unset {HARDWARE_CONFIG_ENV}.",
            returncode=2,
        )
    try:
        cfg = load_config(path)
    except ConfigError as error:
        pytest.exit(f"{HARDWARE_CONFIG_ENV}={path}: {error}", returncode=2)
    if not any(v.backend == "crazyflie" for v in cfg.vehicles):
        pytest.exit(f"{HARDWARE_CONFIG_ENV}={path} has no Crazyflie to fly", returncode=2)
    return cfg


def pytest_runtest_setup(item) -> None:
    """On hardware a destructive test (it drops hovering Crazyflies) runs only with the second confirmation."""
    if item.get_closest_marker("destructive") is None or os.environ.get(HARDWARE_CONFIG_ENV, "").strip() == "":
        return
    if os.environ.get(DESTRUCTIVE_CONFIRM_ENV) != DESTRUCTIVE_CONFIRM_VALUE:
        pytest.skip(
            f"destructive on hardware (it cuts the motors of hovering Crazyflies): set "
            f"{DESTRUCTIVE_CONFIRM_ENV}={DESTRUCTIVE_CONFIRM_VALUE} to run it"
        )


@dataclass
class Rig:
    """The Crazyflies a test flies: virtual (with their truth and faults) or a lab's real ones."""

    uris: list[str]
    virtual: object | None  # cfswarm.deploy.virtual.VirtualSwarm when virtual
    lab: FlightConfig | None = None  # the lab's configuration when real
    bodies: list[str] = field(default_factory=list)  # each Crazyflie's rigid body, when real

    @property
    def is_virtual(self) -> bool:
        return self.virtual is not None

    def require_virtual(self, why: str):
        """The virtual swarm, or skip: `why` says what the test needs that hardware cannot give."""
        if self.virtual is None:
            pytest.skip(f"needs the virtual Crazyflie: {why}")
        return self.virtual

    def truth(self, index: int):
        return self.require_virtual("reads the true state").crazyflies[index]


def start_virtual(count: int, **kwargs):
    """Virtual Crazyflies on ports the OS picks (base_port 0), so tests can run side by side."""
    from cfswarm.deploy.virtual import VirtualSwarm

    return VirtualSwarm(count=count, base_port=0, host="127.0.0.1", **kwargs).start()


@pytest.fixture
def rig_factory() -> Iterator[Callable[..., Rig]]:
    """rig_factory(count, **VirtualSwarm kwargs) -> Rig; everything started is stopped after the test."""
    started = []

    def make(count: int = 1, **kwargs) -> Rig:
        lab = hardware_lab()
        if lab is not None:
            crazyflies = [v for v in lab.vehicles if v.backend == "crazyflie"]
            if len(crazyflies) < count:
                pytest.skip(f"needs {count} Crazyflies, {HARDWARE_CONFIG_ENV} has {len(crazyflies)}")
            chosen = crazyflies[:count]
            return Rig([v.uri for v in chosen], None, lab, [v.rigid_body for v in chosen])
        swarm = start_virtual(count, **kwargs)
        started.append(swarm)
        return Rig(list(swarm.uris), swarm)

    yield make
    for swarm in started:
        swarm.stop()


@pytest.fixture
def rig(rig_factory) -> Rig:
    return rig_factory(1)


@pytest.fixture(scope="session")
def toc_cache(tmp_path_factory) -> Path:
    """One TOC cache for the session: tests after the first connect from the cache, as a lab's would."""
    return tmp_path_factory.mktemp("toc-cache")


@pytest.fixture
def link_config(toc_cache) -> CflibLinkConfig:
    return CflibLinkConfig(toc_cache_dir=toc_cache)


class PoseFeed:
    """Each Crazyflie's pose to its estimator, as a flight forwards it, from one thread: on a virtual rig its
    true pose at 100 Hz, on hardware every frame of the lab's mocap. With a geofence, a Crazyflie seen
    outside it is emergency-stopped at once and the breach recorded (the fixture then fails the test)."""

    def __init__(self, rig: Rig, links: list[CflibLink], fence: tuple[tuple, tuple] | None = None):
        self._rig, self._links, self._fence = rig, links, fence
        self._source = None
        if not rig.is_virtual:
            from cfswarm.deploy.station.runner import MOCAP_READY_TIMEOUT_S, mocap_source

            lab = rig.lab
            self._source = mocap_source(lab)
            self._source.start()
            self._source.wait_ready(MOCAP_READY_TIMEOUT_S)
            self._fence = fence or (lab.safety.geofence_min_m, lab.safety.geofence_max_m)
        self.breaches: list[str] = []
        self.poses_sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="test-pose-feed", daemon=True)
        self._thread.start()

    def _poses(self) -> list:
        """(link, position, quaternion) for every Crazyflie seen now."""
        if self._source is None:
            time.sleep(POSE_PERIOD_S)
            vehicles = self._rig.virtual.crazyflies
            return [(link, v.true_position, v.true_quaternion) for link, v in zip(self._links, vehicles)]
        frame = self._source.wait(0.05)
        if frame is None:
            return []
        orientation = {v.rigid_body: v.send_orientation for v in self._rig.lab.vehicles}
        poses = ((frame.bodies.get(body), orientation[body]) for body in self._rig.bodies)
        return [
            (link, pose.position, pose.quaternion if oriented else None)
            for link, (pose, oriented) in zip(self._links, poses)
            if pose is not None and pose.tracked
        ]

    def _run(self) -> None:
        while not self._stop.is_set():
            for link, position, quaternion in self._poses():
                if not link.is_connected:
                    continue
                try:
                    if self._fence is not None and not all(lo <= p <= hi for p, lo, hi in zip(position, *self._fence)):
                        link.emergency_stop()
                        self.breaches.append(
                            f"{link.name} at {tuple(round(p, 2) for p in position)}, outside "
                            f"{self._fence[0]} .. {self._fence[1]}: emergency-stopped"
                        )
                        continue
                    link.send_pose(position, quaternion)
                    self.poses_sent += 1
                except LinkError:
                    pass  # the link went down: the test sees it in the telemetry

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        if self._source is not None:
            self._source.close()


@pytest.fixture
def swarm_factory(link_config) -> Iterator[Callable[..., CflibSwarm]]:
    """swarm_factory(rig, feed_poses=True) -> a connected CflibSwarm; closed after the test, which fails if
    a Crazyflie left the geofence (hardware)."""
    opened: list[tuple[CflibSwarm, PoseFeed | None]] = []

    def make(
        rig: Rig,
        feed_poses: bool = True,
        timeout_s: float = 15.0,
        config: CflibLinkConfig | None = None,
        fence: tuple[tuple, tuple] | None = None,
    ):
        """`fence` (min xyz, max xyz) guards a virtual rig too; on hardware the lab's geofence always does."""
        swarm = CflibSwarm(rig.uris, config=config or link_config)
        swarm.connect_all(timeout_s)
        feeder = PoseFeed(rig, swarm.links, fence) if feed_poses else None
        opened.append((swarm, feeder))
        return swarm

    yield make
    breaches = []
    for swarm, feeder in opened:
        if feeder is not None:
            feeder.stop()
            breaches += feeder.breaches
        swarm.close_all()
    if breaches:
        pytest.fail("geofence breached: " + "; ".join(breaches))


@pytest.fixture
def pose_feed_factory() -> Iterator[Callable[..., PoseFeed]]:
    """pose_feed_factory(rig, links, fence=None) -> a running PoseFeed, stopped after the test (its breaches
    are the test's to check)."""
    feeds: list[PoseFeed] = []

    def make(rig: Rig, links: list[CflibLink], fence: tuple[tuple, tuple] | None = None) -> PoseFeed:
        feeds.append(PoseFeed(rig, links, fence))
        return feeds[-1]

    yield make
    for feed in feeds:
        feed.stop()


@pytest.fixture
def link(rig, swarm_factory) -> CflibLink:
    """One connected Crazyflie with poses fed (virtual) and the estimator reset."""
    swarm = swarm_factory(rig)
    swarm.reset_estimators(timeout_s=15.0)
    return swarm[0]


def _wait_until(
    link: CflibLink, condition: Callable[[Telemetry], bool], timeout_s: float, what: str, poll_s: float = 0.02
) -> Telemetry:
    """Polls the link's telemetry (its log blocks) until `condition` holds; fails naming `what` and the last report."""
    deadline = time.monotonic() + timeout_s
    telemetry = link.telemetry()
    while time.monotonic() < deadline:
        telemetry = link.telemetry()
        if telemetry.position is not None and condition(telemetry):
            return telemetry
        time.sleep(poll_s)
    raise AssertionError(f"{link.name}: {what} not reached within {timeout_s} s; last telemetry {telemetry}")


def _hold_for(link: CflibLink, duration_s: float, condition: Callable[[Telemetry], bool], what: str) -> None:
    """Asserts `condition` on every telemetry poll for `duration_s`."""
    deadline = time.monotonic() + duration_s
    while time.monotonic() < deadline:
        telemetry = link.telemetry()
        assert condition(telemetry), f"{link.name}: {what} broken: {telemetry}"
        time.sleep(0.02)


def _take_off(link: CflibLink, height_m: float, duration_s: float = 1.2) -> tuple[Vector3, Vector3]:
    """Arms, takes off `height_m` above where the Crazyflie stands and waits until it hovers there (within
    5 cm, flying); returns where it started and where it hovers."""
    start = _wait_until(link, lambda t: True, 2.0, "a position report").position
    link.arm()
    hover = (start[0], start[1], start[2] + height_m)
    link.takeoff(hover[2], duration_s)
    _wait_until(link, lambda t: math.dist(t.position, hover) < 0.05 and t.flying, 5.0, f"hover at {hover}")
    return start, hover


# Test modules are imported with --import-mode=importlib, so they cannot import this file: the helpers
# reach them as fixtures.
@pytest.fixture
def wait_until():
    """wait_until(link, condition(telemetry), timeout_s, what) -> telemetry"""
    return _wait_until


@pytest.fixture
def hold_for():
    """hold_for(link, duration_s, condition(telemetry), what)"""
    return _hold_for


@pytest.fixture
def take_off():
    """take_off(link, height_m, duration_s=1.2) -> (start, hover)"""
    return _take_off
