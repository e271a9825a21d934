"""The tick's mocap stages driven on their own, for the mocap-chain hil tests and bench/bench_mocap.py.

Both fly without the rest of the tick (modes, policy, setpoints): a thread feeds every frame of a real mocap
source through the station's own tracker stage (Station.track), and the poses go out as a flight forwards them,
off the tick from the source's reader (runner.forward_poses, docs/radio-model.md §10).
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
from collections.abc import Callable, Sequence

from cfswarm.deploy.config import VehicleConfig, default_dry_run_config_path, load_config
from cfswarm.deploy.station.inputs import TickInput
from cfswarm.deploy.station.loop import Seeds, Station
from cfswarm.deploy.station.runner import forward_poses, make_policy


class TickMocap:
    """The tick's tracker on every frame of the source, in a thread, and the flight's pose forwarding (`forwarder`);
    `on_frame` after each frame's poses were forwarded (on the source's reader thread)."""

    def __init__(self, station: Station, source, on_frame: Callable[[object], None] | None = None):
        self.station, self.source, self.on_frame = station, source, on_frame
        self.events: list = []
        self._stack = contextlib.ExitStack()
        self.forwarder = forward_poses(station, station.links, source, self._stack)
        if on_frame is not None:
            source.listen(lambda frame: (self.forwarder.forward_frame(frame), on_frame(frame)))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="tick-mocap", daemon=True)

    def start(self) -> TickMocap:
        self.source.start()
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            frame = self.source.wait(0.01)
            if frame is not None:
                self.station.track(TickInput(frame.t_ns, frame, ()))
            self.events.extend(self.source.events())

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self._stack.close()
        self.station.close()


def mocap_station(names: Sequence[str], uris: Sequence[str], links) -> Station:
    """A station for these Crazyflies: the dry-run's mission with their names and addresses."""
    cfg = load_config(default_dry_run_config_path())
    cfg = dataclasses.replace(cfg, vehicles=tuple(VehicleConfig(n, uri, n) for n, uri in zip(names, uris)))
    seeds = Seeds.from_mission_seed(cfg.mission.seed)
    policy, environment = make_policy(cfg, seeds.policy)
    return Station(cfg, policy, seeds, environment, list(links))
