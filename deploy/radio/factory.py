"""Vehicle links from the flight configuration, whatever backend each vehicle flies.

Backends are imported only when a vehicle needs them (cflib for "crazyflie", pymavlink for "mavlink").
Vehicles of one backend connect together through that backend's swarm (which connects in parallel);
a mixed swarm connects each group in turn and keeps the links in the configuration's order.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

from cfswarm.deploy.config import RadioConfig, VehicleConfig
from cfswarm.deploy.radio.base import LinkError, SwarmLinks, VehicleLink


def _cflib_group(
    vehicles: Sequence[VehicleConfig], toc_cache_dir, estop_watchdog: bool, telemetry_hz: float | None, workers: str
):
    from cfswarm.deploy.radio.cflib_link import CflibLinkConfig, CflibSwarm

    config = CflibLinkConfig(estop_watchdog=estop_watchdog)
    if telemetry_hz is not None:  # [radio] telemetry_hz: what each pose log block costs the radio's downlink
        config = dataclasses.replace(config, pose_log_period_ms=max(10, round(1000.0 / telemetry_hz)))
    if toc_cache_dir is not None:
        config = dataclasses.replace(config, toc_cache_dir=toc_cache_dir)
    # each its own firmware parameters (docs/lab-config.md §2)
    configs = [dataclasses.replace(config, params=tuple(v.firmware_params.items())) for v in vehicles]
    if workers == "per-radio":  # one worker process per dongle (docs/radio-model.md §9)
        return _DongleWorkers(vehicles, configs)
    swarm = CflibSwarm([v.uri for v in vehicles], names=[v.name for v in vehicles], config=config)
    for link, link_config in zip(swarm.links, configs):
        link.config = link_config
    return swarm


class _DongleWorkers:
    """SwarmLinks over one RadioWorker per dongle, its links in the configuration's order."""

    def __init__(self, vehicles: Sequence[VehicleConfig], configs: Sequence):
        from cfswarm.deploy.radio.crazyradio import radio_of
        from cfswarm.deploy.radio.radio_worker import RadioWorker, WorkerSpec, dongle_of

        members: dict[str, list[int]] = {}
        for k, vehicle in enumerate(vehicles):
            members.setdefault(dongle_of(radio_of(vehicle)), []).append(k)
        self.workers = [
            RadioWorker(
                WorkerSpec(
                    dongle,
                    tuple(vehicles[k].uri for k in ks),
                    tuple(vehicles[k].name for k in ks),
                    tuple(configs[k] for k in ks),
                )
            )
            for dongle, ks in members.items()
        ]
        by_name = {link.name: link for worker in self.workers for link in worker.links}
        self.links = [by_name[v.name] for v in vehicles]

    def _each(self, method: str, *args) -> None:
        """The workers in parallel (each dongle connects, resets or arms its own), one LinkError for all."""
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=len(self.workers), thread_name_prefix="radio-workers") as pool:
            outcomes = list(pool.map(lambda w: _attempt(getattr(w, method), *args), self.workers))
        errors = [error for error in outcomes if error is not None]
        if errors:
            raise LinkError("\n".join(errors))

    def connect_all(self, timeout_s: float) -> None:
        try:
            self._each("connect_all", timeout_s)
        except LinkError:
            self.close_all()
            raise

    def reset_estimators(self, timeout_s: float) -> None:
        self._each("reset_estimators", timeout_s)

    def arm_all(self, timeout_s: float) -> None:
        self._each("arm_all", timeout_s)

    def reboot(self, names: Sequence[str], timeout_s: float) -> None:
        for worker in self.workers:
            mine = [link.name for link in worker.links if link.name in set(names)]
            if mine:
                worker.reboot(mine, timeout_s)

    def close_all(self) -> None:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=len(self.workers), thread_name_prefix="radio-workers") as pool:
            list(pool.map(lambda worker: worker.close_all(), self.workers))  # each waits for its links to close


def _attempt(method, *args) -> str | None:
    try:
        method(*args)
    except LinkError as error:
        return str(error)
    return None


def _mavlink_group(vehicles: Sequence[VehicleConfig], _toc_cache_dir, _estop_watchdog: bool, _telemetry_hz, _workers):
    from cfswarm.deploy.radio.mavlink_link import MavlinkLink, MavlinkSwarm
    from cfswarm.deploy.radio.mavlink_signing import load_signing_key

    return MavlinkSwarm(
        [
            MavlinkLink(
                v.name,
                v.uri,
                v.mavlink_system_id,
                signing_key=load_signing_key(v.signing_key_file) if v.signing_key_file else None,
            )
            for v in vehicles
        ]
    )


_GROUPS = {"crazyflie": _cflib_group, "mavlink": _mavlink_group}


class VehicleSwarm:
    """All the flight's links (SwarmLinks), in the configuration's vehicle order."""

    def __init__(
        self,
        vehicles: Sequence[VehicleConfig],
        toc_cache_dir=None,
        estop_watchdog: bool = False,
        telemetry_hz: float | None = None,
        workers: str = RadioConfig.workers,
    ):
        """`estop_watchdog`: arm the Crazyflies' e-stop watchdog (safety.estop_watchdog, docs/lab-path.md §3).
        `telemetry_hz`: the Crazyflies' pose log rate ([radio] telemetry_hz); None: the link's default.
        `workers`: [radio] workers, "per-radio" (its default) runs each dongle's links in a process of their own,
        "in-process" all in this one (docs/radio-model.md §9)."""
        self.groups: list[SwarmLinks] = []
        by_name: dict[str, VehicleLink] = {}
        for backend, build in _GROUPS.items():
            members = [v for v in vehicles if v.backend == backend]
            if members:
                group = build(members, toc_cache_dir, estop_watchdog, telemetry_hz, workers)
                self.groups.append(group)
                by_name.update({link.name: link for link in group.links})
        self.links: list[VehicleLink] = [by_name[v.name] for v in vehicles]

    def connect_all(self, timeout_s: float) -> None:
        connected = []
        try:
            for group in self.groups:
                group.connect_all(timeout_s)
                connected.append(group)
        except LinkError:
            for group in connected:
                group.close_all()
            raise

    def reset_estimators(self, timeout_s: float) -> None:
        """Reset every onboard estimator that has a reset (Crazyflie's Kalman); needs poses flowing meanwhile."""
        for group in self.groups:
            group.reset_estimators(timeout_s)

    def arm(self, timeout_s: float) -> list[str]:
        """Sends every Crazyflie the arming request and waits for its armed bit (docs/lab-path.md §4); returns
        one line per vehicle that did not arm (the takeoff check lands it). MAVLink vehicles arm in takeoff."""
        problems: list[str] = []
        for group in self.groups:
            try:
                group.arm_all(timeout_s)
            except LinkError as error:
                problems += str(error).splitlines()
        return problems

    def reboot(self, names: Sequence[str], timeout_s: float) -> None:
        """Power-cycles the named vehicles and connects them again (Crazyflies only: docs/lab-path.md §2)."""
        for group in self.groups:
            members = [link.name for link in group.links if link.name in set(names)]
            if not members:
                continue
            group.reboot(members, timeout_s)

    def close_all(self) -> None:
        for group in self.groups:
            group.close_all()

    def __enter__(self) -> "VehicleSwarm":
        return self

    def __exit__(self, *exc) -> None:
        self.close_all()
