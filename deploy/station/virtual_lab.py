"""The dry-run's lab on loopback: virtual Crazyflies that unmodified cflib talks to over udp://, emulated
PX4 vehicles that pymavlink talks to (for vehicles with backend "mavlink"), and a NatNet emulator (its own
process) that the real libmotioncapture client reads, all fed by one truth board.

`VirtualLab(cfg)` rehearses any flight configuration: only the addresses change (each vehicle gets a
free loopback port, the mocap becomes the emulator on free ports), everything else is the lab's,
MAVLink signing keys included.
Start positions are drawn from the mission seed inside the workspace, clear of obstacles and of each
other, so a dry-run is repeatable.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from cfswarm.deploy.config import FlightConfig, MocapConfig

SPAWN_MARGIN_M = 0.3  # from the workspace edge
SPAWN_CLEARANCE_M = 0.5  # between vehicles, and from an obstacle's rim


def spawn_positions(cfg: FlightConfig, seed: int) -> list[tuple[float, float, float]]:
    """Rejection-sampled floor positions (x, y, 0) for the vehicles of `cfg`."""
    rng = np.random.default_rng([seed, 0x5EED])
    ws = cfg.workspace
    half = ws.half_size_m - SPAWN_MARGIN_M
    placed: list[np.ndarray] = []
    for _ in range(len(cfg.vehicles)):
        for _attempt in range(10_000):
            candidate = np.asarray(ws.centre_m) + rng.uniform(-half, half, 2)
            clear_of_others = all(np.linalg.norm(candidate - p) >= SPAWN_CLEARANCE_M for p in placed)
            clear_of_obstacles = all(np.linalg.norm(candidate - np.asarray(o.position_m)) >= o.radius_m +
                                     SPAWN_CLEARANCE_M for o in cfg.mission.obstacles)
            if clear_of_others and clear_of_obstacles:
                placed.append(candidate)
                break
        else:
            raise ValueError(f"cannot place {len(cfg.vehicles)} vehicles {SPAWN_CLEARANCE_M} m apart in the "
                             f"workspace; enlarge workspace.half_size_m or fly fewer vehicles")
    return [(float(p[0]), float(p[1]), 0.0) for p in placed]


class VirtualLab:
    """Context manager: the truth board, the virtual swarm and the NatNet emulator, and `cfg` re-addressed."""

    def __init__(self, cfg: FlightConfig, faults: Sequence | None = None, emulator_options: dict | None = None,
                 start_positions: Sequence[tuple[float, float, float]] | None = None):
        self.source_cfg = cfg
        self.faults = faults
        self.emulator_options = emulator_options or {}
        self.start_positions = list(start_positions) if start_positions else spawn_positions(cfg, cfg.mission.seed)
        self.board = self.swarm = self.mavlink = self.emulator = None
        self.cfg: FlightConfig | None = None

    def __enter__(self) -> "VirtualLab":
        from cfswarm.mocap.emulator import EmulatorConfig, EmulatorProcess
        from cfswarm.mocap.truth import TruthBoard

        vehicles = self.source_cfg.vehicles
        crazyflies = [i for i, v in enumerate(vehicles) if v.backend == "crazyflie"]
        px4s = [i for i, v in enumerate(vehicles) if v.backend == "mavlink"]
        addresses: dict[int, dict] = {}
        try:
            self.board = TruthBoard.create([v.rigid_body for v in vehicles])
            if crazyflies:
                addresses.update(self._start_crazyflies(crazyflies))
            if px4s:
                addresses.update(self._start_px4s(px4s))
            self.emulator = EmulatorProcess(EmulatorConfig.on_free_ports(**self.emulator_options), self.board).start()
        except BaseException:
            self.close()
            raise
        readdressed = tuple(dataclasses.replace(v, **addresses[i]) for i, v in enumerate(vehicles))
        mocap = MocapConfig("optitrack", "127.0.0.1", {"port_command": str(self.emulator.config.command_port)})
        self.cfg = dataclasses.replace(self.source_cfg, vehicles=readdressed, mocap=mocap)
        return self

    def _start_crazyflies(self, indices: list[int]) -> dict[int, dict]:
        from cfswarm.deploy.virtual import VirtualSwarm

        vehicles = self.source_cfg.vehicles
        faults = None if self.faults is None else [self.faults[i] for i in indices]
        self.swarm = VirtualSwarm(count=len(indices), base_port=0, body_names=[vehicles[i].rigid_body for i in indices],
                                  truth_board=self.board, faults=faults,
                                  start_positions=[self.start_positions[i] for i in indices],
                                  seed=self.source_cfg.mission.seed).start()
        return {i: {"uri": uri} for i, uri in zip(indices, self.swarm.uris)}

    def _start_px4s(self, indices: list[int]) -> dict[int, dict]:
        from cfswarm.deploy.mavlink_emulator.server import MavlinkEmulator
        from cfswarm.deploy.radio.mavlink_link import load_signing_key

        vehicles = [self.source_cfg.vehicles[i] for i in indices]
        keys = [load_signing_key(v.signing_key_file).secret if v.signing_key_file else None for v in vehicles]
        self.mavlink = MavlinkEmulator(len(indices), 0, signing_keys=keys, truth_board=self.board,
                                       body_names=[v.rigid_body for v in vehicles],
                                       start_positions=[self.start_positions[i] for i in indices],
                                       seed=self.source_cfg.mission.seed).start()
        return {i: {"uri": url, "mavlink_system_id": system_id}
                for i, url, system_id in zip(indices, self.mavlink.urls, self.mavlink.system_ids)}

    def close(self) -> None:
        for part, stop in ((self.emulator, "stop"), (self.mavlink, "stop"), (self.swarm, "stop"), (self.board, "close")):
            if part is not None:
                getattr(part, stop)()
        self.board = self.swarm = self.mavlink = self.emulator = None

    def __exit__(self, *exc) -> None:
        self.close()

