"""Fixtures for tests that fly through cfswarm's cflib backend and the real cflib.

By default every test starts its own virtual Crazyflies in-process on free loopback ports. With
`CFSWARM_URIS=radio://0/80/2M/E7E7E7E701,...` and `CFSWARM_HARDWARE_CONFIRM=yes-fly` the same tests
fly those real Crazyflies instead (the lab's positioning system must be feeding them poses, as in a
flight); tests that need virtual-only fault injection or the true state skip with the reason.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import pytest

from cfswarm.deploy.radio.base import Telemetry
from cfswarm.deploy.radio.cflib_link import CflibLink, CflibLinkConfig, CflibSwarm
from cfswarm.deploy.radio.cflib_streamer import PeriodicSender, PeriodicTask

HARDWARE_URIS_ENV = "CFSWARM_URIS"
HARDWARE_CONFIRM_ENV = "CFSWARM_HARDWARE_CONFIRM"
HARDWARE_CONFIRM_VALUE = "yes-fly"
POSE_RATE_HZ = 100.0


def hardware_uris() -> list[str]:
    """The real Crazyflies to fly, or [] for virtual ones; refuses to fly without the confirmation."""
    raw = os.environ.get(HARDWARE_URIS_ENV, "").strip()
    if not raw:
        return []
    if os.environ.get(HARDWARE_CONFIRM_ENV) != HARDWARE_CONFIRM_VALUE:
        pytest.exit(
            f"{HARDWARE_URIS_ENV} is set, so these tests would fly real Crazyflies. Clear the flight area and "
            f"set {HARDWARE_CONFIRM_ENV}={HARDWARE_CONFIRM_VALUE} to confirm, or unset {HARDWARE_URIS_ENV}.",
            returncode=2,
        )
    return [uri.strip() for uri in raw.split(",") if uri.strip()]


@dataclass
class Rig:
    """The Crazyflies a test flies: virtual (with their truth and faults) or real."""

    uris: list[str]
    virtual: object | None  # cfswarm.deploy.virtual.VirtualSwarm when virtual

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
        uris = hardware_uris()
        if uris:
            if len(uris) < count:
                pytest.skip(f"needs {count} Crazyflies, {HARDWARE_URIS_ENV} lists {len(uris)}")
            return Rig(uris[:count], None)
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


def start_pose_feed(rig: Rig, links: list[CflibLink]) -> PeriodicSender | None:
    """On a virtual rig, plays the mocap: each vehicle's true pose (extpose) to its estimator at 100 Hz,
    from one thread. On hardware the lab's positioning system does this, so nothing is started."""
    if not rig.is_virtual:
        return None
    vehicles = rig.virtual.crazyflies

    def send_all() -> None:
        for link, vehicle in zip(links, vehicles):
            if link.is_connected:
                link.send_pose(vehicle.true_position, vehicle.true_quaternion)

    return PeriodicSender([PeriodicTask("pose", 1.0 / POSE_RATE_HZ, send_all)], thread_name="test-pose-feed").start()


@pytest.fixture
def swarm_factory(link_config) -> Iterator[Callable[..., CflibSwarm]]:
    """swarm_factory(rig, feed_poses=True) -> a connected CflibSwarm; closed after the test."""
    opened: list[tuple[CflibSwarm, PeriodicSender | None]] = []

    def make(rig: Rig, feed_poses: bool = True, timeout_s: float = 15.0, config: CflibLinkConfig | None = None):
        swarm = CflibSwarm(rig.uris, config=config or link_config)
        swarm.connect_all(timeout_s)
        feeder = start_pose_feed(rig, swarm.links) if feed_poses else None
        opened.append((swarm, feeder))
        return swarm

    yield make
    for swarm, feeder in opened:
        if feeder is not None:
            feeder.stop()
        swarm.close_all()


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
