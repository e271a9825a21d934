"""The dry-run's lab on loopback: virtual Crazyflies that unmodified cflib talks to over udp://, and a
NatNet emulator (its own process) that the real libmotioncapture client reads, both fed by one truth board.

`VirtualLab(cfg)` rehearses any flight configuration: only the addresses change (each vehicle gets a
free udp:// port, the mocap becomes the emulator on free ports), everything else is the lab's.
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
        self.board = self.swarm = self.emulator = None
        self.cfg: FlightConfig | None = None

    def __enter__(self) -> "VirtualLab":
        from cfswarm.deploy.virtual import VirtualSwarm
        from cfswarm.mocap.emulator import EmulatorConfig, EmulatorProcess
        from cfswarm.mocap.truth import TruthBoard

        bodies = [v.rigid_body for v in self.source_cfg.vehicles]
        try:
            self.board = TruthBoard.create(bodies)
            self.swarm = VirtualSwarm(count=len(bodies), base_port=0, body_names=bodies, truth_board=self.board,
                                      faults=self.faults, start_positions=self.start_positions,
                                      seed=self.source_cfg.mission.seed).start()
            self.emulator = EmulatorProcess(EmulatorConfig.on_free_ports(**self.emulator_options), self.board).start()
        except BaseException:
            self.close()
            raise
        vehicles = tuple(dataclasses.replace(v, uri=uri, backend="crazyflie", mavlink_system_id=None,
                                             signing_key_file=None)
                         for v, uri in zip(self.source_cfg.vehicles, self.swarm.uris))
        mocap = MocapConfig("optitrack", "127.0.0.1", {"port_command": str(self.emulator.config.command_port)})
        self.cfg = dataclasses.replace(self.source_cfg, vehicles=vehicles, mocap=mocap)
        return self

    def close(self) -> None:
        for part, stop in ((self.emulator, "stop"), (self.swarm, "stop"), (self.board, "close")):
            if part is not None:
                getattr(part, stop)()
        self.board = self.swarm = self.emulator = None

    def __exit__(self, *exc) -> None:
        self.close()

