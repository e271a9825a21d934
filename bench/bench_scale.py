"""The whole stack at swarm scale: N Crazyflies on K radios, broadcast and unicast positions in the same run.

Each row is one short dry-run flight through everything a lab flight uses: virtual Crazyflies sharing virtual
radios with a dongle's budget (docs/radio-model.md), the NatNet emulator read by the real libmotioncapture
client, unmodified cflib links, the station, the recorder on. Per row:

- per radio: transactions/s against the budget (mean and worst radio), the share of its time busy, stream
  packets dropped and late;
- pose age at each Crazyflie: from the mocap frame's receipt at the station (the worker's stamp) to the virtual
  Crazyflie applying the pose to its estimator, p50 and p99, and the rate each Crazyflie receives (the lowest);
- policy steps run of those scheduled, start -> apply p50 / p99;
- tick latency (frame receipt -> the tick's last setpoint handed to its link) p50 / p99;
- CPU per process: the station process (station, cflib, virtual lab in one), the NatNet emulator and, with
  `--workers per-radio`, the radio workers together (docs/radio-model.md §9).

`--collector frozen as-before` flies each row twice in the same run: as the station flies (its set-up frozen out of
the garbage collector for the loop, and the lab process's likewise) and as before that (the first tick unfreezes
the station's, the lab process freezes nothing): the pose-age tail of a full collection (docs/radio-model.md §12).
The radio workers freeze their own either way (their process is the product's, out of the bench's reach).

The machine is shared: note `uptime` beside the figures. Usage:
  python bench/bench_scale.py [--rows 3x1 10x1 30x2 49x3] [--positions broadcast unicast] [--mission-s 4]
                              [--dongle crazyradio-pa] [--orientation] [--lab-process]
                              [--workers in-process per-radio] [--collector frozen as-before]
(The rows build their configurations in code; a config file holds at most 64 vehicles, docs/limits.md §1.)
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import gc
import multiprocessing as mp
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from cfswarm.deploy.config import RadioConfig, VehicleConfig, default_dry_run_config_path, load_config
from cfswarm.deploy.pose_forwarding import BroadcastPoseForwarder, PoseForwarder
from cfswarm.deploy.radio.base import LinkError
from cfswarm.deploy.radio.factory import VehicleSwarm
from cfswarm.deploy.station.phases import TOUCHDOWN_WAIT_S
from cfswarm.deploy.station.runner import fly, mocap_source
from cfswarm.deploy.station.streaming import SetpointKind
from cfswarm.deploy.station.virtual_lab import VirtualLab
from cfswarm.mocap.truth import TruthBoard


def scale_config(agents: int, radios: int, positions: str, mission_s: float, dongle: str, orientation: bool = False):
    """The dry-run mission with `agents` Crazyflies spread over `radios` dongles (radio://K/80/2M), addressed
    E7E7E7E7xx with xx unique on each radio, on a workspace large enough to place them. `orientation`: extpose
    (2 per packed broadcast) rather than extpos (4 per packet, as Crazyswarm flies 49)."""
    cfg = load_config(default_dry_run_config_path())
    half = max(cfg.workspace.half_size_m, 0.6 * np.sqrt(agents))
    vehicles = tuple(
        VehicleConfig(
            f"cf{i + 1}",
            f"radio://{i % radios}/80/2M/E7E7E7E7{i // radios + 1:02X}",
            f"cf{i + 1}",
            send_orientation=orientation,
        )
        for i in range(agents)
    )
    scale = half / cfg.workspace.half_size_m
    mission = dataclasses.replace(
        cfg.mission,
        duration_s=mission_s,
        takeoff_duration_s=2.5,
        land_duration_s=2.5,  # the shipped configs' gentle landing (docs/lab-path.md §6.1, §6.2)
        d_comm_m=scale * cfg.mission.d_comm_m,
        targets=tuple(
            dataclasses.replace(t, position_m=tuple(scale * v for v in t.position_m)) for t in cfg.mission.targets
        ),
        obstacles=tuple(
            dataclasses.replace(o, position_m=tuple(scale * v for v in o.position_m), radius_m=scale * o.radius_m)
            for o in cfg.mission.obstacles
        ),
    )  # the same mission, scaled: what the policy was trained for
    safety = dataclasses.replace(
        cfg.safety, geofence_min_m=(-half - 0.3, -half - 0.3, 0.0), geofence_max_m=(half + 0.3, half + 0.3, 1.8)
    )
    workspace = dataclasses.replace(cfg.workspace, half_size_m=half)
    radio = dataclasses.replace(cfg.radio, positions=positions, dongle=dongle)
    return dataclasses.replace(cfg, vehicles=vehicles, mission=mission, safety=safety, workspace=workspace, radio=radio)


POSE_SLOTS = 1 << 18  # PoseStamps' table: a 4 s mission of 49 Crazyflies forwards about 20,000 poses


class PoseStamps:
    """The frame each forwarded pose came from: its receipt time keyed by (vehicle index, position in mm), in shared
    memory, so that the virtual swarm (in another process too) tells how old the very pose it applies is. A slot keeps
    the newest pose that hashed to it; an applied pose whose slot another has taken since is counted unmatched."""

    def __init__(self, context=None):
        context = context or mp.get_context("spawn")
        self.keys = context.RawArray("q", POSE_SLOTS)
        self.stamps = context.RawArray("q", POSE_SLOTS)
        self.forwarded = context.RawArray("q", POSE_SLOTS)  # when the forwarder handed it on (the station's hop)

    @staticmethod
    def key(index: int, position) -> int:
        return hash((index, *(round(v * 1000.0) for v in position)))  # a tuple of ints hashes alike in every process

    def note(self, index: int, position, t_ns: int, forwarded_ns: int) -> None:
        key = self.key(index, position)
        self.stamps[key % POSE_SLOTS] = t_ns  # the stamps first: a reader that sees the key sees its stamps
        self.forwarded[key % POSE_SLOTS] = forwarded_ns
        self.keys[key % POSE_SLOTS] = key

    def stamp_of(self, index: int, position) -> tuple[int, int] | None:
        """(its frame's receipt, its forwarding) in ns, or None."""
        key = self.key(index, position)
        slot = key % POSE_SLOTS
        return (self.stamps[slot], self.forwarded[slot]) if self.keys[slot] == key else None


class FrameClock:
    """The receipt time of the newest frame the pose forwarder has taken (off the tick, docs/radio-model.md §10):
    each forwarder's `forward_frame` is wrapped to note it, just before it forwards the frame's poses, and its
    `forward` to note each pose it is about to send in `stamps` (PoseStamps). `value` may be a multiprocessing.Value,
    so that a virtual swarm in another process reads it (CLOCK_MONOTONIC is system-wide)."""

    FORWARDERS = (PoseForwarder, BroadcastPoseForwarder)

    def __init__(self, value=None, stamps: PoseStamps | None = None):
        self.value = value if value is not None else _Box()
        self.stamps = stamps or PoseStamps()
        self._restore = [(kind.forward_frame, kind.forward) for kind in self.FORWARDERS]
        for kind, (forward_frame, forward) in zip(self.FORWARDERS, self._restore):

            def noting(forwarder, frame, _forward_frame=forward_frame):
                self.value.value = frame.t_ns
                return _forward_frame(forwarder, frame)

            def stamping(forwarder, updated_agents, _forward=forward):
                updated = list(updated_agents)
                index = {agent: k for k, agent in enumerate(forwarder.tracker.agents)}  # the config's order
                forwarded_ns = time.monotonic_ns()
                for agent in updated:
                    position = forwarder.tracker.latest_pose(agent)[0]
                    self.stamps.note(index[agent], position, self.value.value, forwarded_ns)
                return _forward(forwarder, updated)

            kind.forward_frame, kind.forward = noting, stamping

    def close(self) -> None:
        for kind, (forward_frame, forward) in zip(self.FORWARDERS, self._restore):
            kind.forward_frame, kind.forward = forward_frame, forward


class _Box:
    value = 0


HOPS = ("station", "to radio", "socket", "radio budget", "loop late", "fan-out")


class PoseAges:
    """Wraps the virtual swarm's estimator: when a Crazyflie applies its own pose, how old the newest frame the station
    tracked was (`frame_ns`, a FrameClock's value), and how old the pose's own frame was (`stamps`, a FrameClock's
    PoseStamps; None where it was not found). For a broadcast pose also where that time went (HOPS, ms): the frame's
    receipt to the forwarder handing the pose on (station), to the kernel's arrival stamp at the virtual radio's
    socket (the radio worker, its pipe and loopback: to radio), to the swarm's loop reading it (socket), to the start
    of its transaction as the radio's budget schedules it (radio budget: the packets before it; 0 when it could start
    on arrival), to the radio's service that delivered it (how late the loop came to it: loop late), to this
    Crazyflie applying it (the Crazyflies served before it in that delivery: fan-out). Each Crazyflie's broadcast
    handler is wrapped only to note which packet it is handling: the wrappers decode nothing, so the measurement adds
    little to the loop it measures (an earlier version decoded every broadcast a second time for each Crazyflie)."""

    def __init__(self, swarm, frame_ns, stamps: PoseStamps):
        self.frame_ns, self.stamps = frame_ns, stamps
        self._pending: list[tuple] = []  # the loop's raw notes since the last take
        self.counts = [0] * len(swarm.crazyflies)
        self._lock = threading.Lock()
        self._arrivals: dict[bytes, tuple[float, float]] = {}  # broadcast payload -> (kernel arrival, read), s
        self._serving_s = 0.0  # when the radio service now delivering began
        self._started_s = 0.0  # when the radio's budget let the transaction now delivered start
        self._payload: bytes | None = None  # the localization packet being handled now
        for cf in swarm.crazyflies:
            original = cf.on_broadcast

            def noting(broadcast, now, _original=original):
                self._payload = broadcast.data[1:]
                try:
                    _original(broadcast, now)
                finally:
                    self._payload = None

            cf.on_broadcast = noting
        for radio in swarm.radios:
            broadcast, service, account = radio.broadcast, radio.service, radio._account

            def arrived(data, now, _broadcast=broadcast):
                self._arrivals[bytes(data[1:])] = (now, time.monotonic())
                if len(self._arrivals) > 4096:
                    del self._arrivals[next(iter(self._arrivals))]
                _broadcast(data, now)

            def serving(now, _service=service):
                self._serving_s = time.monotonic()
                _service(now)

            def accounting(arrival, now, cost, stream, _account=account, _radio=radio):
                self._started_s = max(_radio._busy_until, arrival)  # as _account schedules it
                _account(arrival, now, cost, stream)

            radio.broadcast, radio.service, radio._account = arrived, serving, accounting
        measure = swarm.estimator.measure_position

        def applied(index, position, std_dev):
            measure(index, position, std_dev)
            self._applied(index, position)

        swarm.estimator.measure_position = applied

    def _applied(self, index: int, position) -> None:
        """On the loop's thread: only what must be read now, appended; `take` does the rest, off the loop's path."""
        now_ns, frame_ns = time.monotonic_ns(), self.frame_ns.value
        if frame_ns:
            received = self._arrivals.get(self._payload) if self._payload is not None else None
            note = (now_ns, frame_ns, index, tuple(position), received, self._started_s, self._serving_s)
            with self._lock:
                self._pending.append(note)

    def take(self) -> tuple[list[int], list[float], list[float | None], list[tuple[float, ...]]]:
        """Counts so far, and since the last take: the ages against the newest frame and against its own, and the
        hops of those broadcast poses whose packet was found."""
        with self._lock:
            pending, self._pending = self._pending, []
        ages, own_ages, hops = [], [], []
        for now_ns, frame_ns, index, position, received, started_s, serving_s in pending:
            own = self.stamps.stamp_of(index, position)
            ages.append((now_ns - frame_ns) / 1e6)
            own_ages.append(None if own is None else (now_ns - own[0]) / 1e6)
            self.counts[index] += 1
            if own is not None and received is not None:
                (own_ns, forwarded_ns), (arrival_s, read_s) = own, received
                marks_s = (own_ns / 1e9, forwarded_ns / 1e9, arrival_s, read_s, max(started_s, read_s), serving_s)
                marks_s += (now_ns / 1e9,)
                hops.append(tuple(1e3 * (b - a) for a, b in zip(marks_s, marks_s[1:])))
        return list(self.counts), ages, own_ages, hops


class InProcessLab:
    """The dry-run's own VirtualLab: the virtual swarm shares the station's process (and its GIL)."""

    def __init__(self, cfg):
        self._lab = VirtualLab(cfg)

    def __enter__(self) -> "InProcessLab":
        lab = self._lab.__enter__()
        self.cfg, self.emulator_pid = lab.cfg, lab.emulator._process.pid
        self.clock = FrameClock()
        self._ages = PoseAges(lab.swarm, self.clock.value, self.clock.stamps)
        self.radio_stats = lab.swarm.radio_stats
        self.lab_pid = None  # the station's own process
        return self

    def poses(self) -> tuple[list[int], list[float], list[float | None], list[tuple[float, ...]]]:
        return self._ages.take()

    def __exit__(self, *exc) -> None:
        self.clock.close()
        self._lab.__exit__(*exc)


def _serve_swarm(spec: dict, truth_block: str, frame_ns, stamps: PoseStamps, conn) -> None:
    """A row's virtual swarm in a process of its own, as real Crazyflies are not in the station's process.
    Answers "radios" (each radio's snapshot), "poses" (PoseAges.take), "heard" (the broadcasts each Crazyflie
    received) and "layout" (radio name -> its Crazyflies' count) until "stop"."""
    from cfswarm.deploy.virtual import VirtualSwarm

    if spec["lab_nice"]:
        os.setpriority(os.PRIO_PROCESS, 0, spec["lab_nice"])  # the process and the loop thread it starts
    board = TruthBoard.attach(truth_block)
    swarm = VirtualSwarm(
        count=len(spec["names"]),
        base_port=0,
        body_names=spec["names"],
        truth_board=board,
        start_positions=spec["positions"],
        seed=spec["seed"],
        radios=spec["radios"],
        radio_profile=spec["profile"],
        radio_ids=spec["ids"],
    )
    if spec["loop_profile"]:
        _profile_loop(swarm, spec["loop_profile"])
    swarm.start()
    if spec["freeze"]:  # as the station freezes its own (docs/radio-model.md §12): no full collection stops the swarm
        gc.freeze()
    ages = PoseAges(swarm, frame_ns, stamps)
    conn.send((swarm.uris, swarm.broadcast_uris))
    try:
        answers = {
            "radios": swarm.radio_stats,
            "poses": ages.take,
            "heard": lambda: [cf.stats.broadcasts for cf in swarm.crazyflies],
            "layout": lambda: {radio.name: len(radio.crazyflies) for radio in swarm.radios},
        }
        while (request := conn.recv()) != "stop":
            conn.send(answers[request]())
    finally:
        swarm.stop()
        board.close()


def _profile_loop(swarm, path: str) -> None:
    """Runs the swarm's event loop under cProfile and writes its statistics to `path` when it ends (pstats format;
    `python -m pstats PATH`). cProfile slows the loop it profiles: its figures say where the time goes, not how much."""
    import cProfile

    run = swarm._run

    def profiled() -> None:
        profiler = cProfile.Profile()
        profiler.enable()
        try:
            run()
        finally:
            profiler.disable()
            profiler.dump_stats(path)

    swarm._run = profiled


class ProcessLab:
    """The same lab with the virtual swarm in a child process (the NatNet emulator is one already): only the
    station, its cflib links and the recorder share the station's process. Addresses as VirtualLab gives them.
    `pose_ages`: time each pose applied against the newest forwarded frame (wraps forward_frame while open; the
    swarm test flies without it). The queries may come from the station's threads: one at a time on the pipe."""

    def __init__(
        self, cfg, pose_ages: bool = True, freeze: bool = True, loop_profile: str | None = None, lab_nice: int = 0
    ):
        self.source_cfg = cfg
        self._pose_ages = pose_ages
        self._freeze = freeze
        self._loop_profile = loop_profile
        self._lab_nice = lab_nice
        self._pipe_lock = threading.Lock()

    def __enter__(self) -> "ProcessLab":
        from cfswarm.deploy.config import MocapConfig
        from cfswarm.deploy.radio.crazyradio import address_byte, profile_for, radio_of
        from cfswarm.deploy.station.virtual_lab import spawn_positions
        from cfswarm.mocap.emulator import EmulatorConfig, EmulatorProcess

        cfg = self.source_cfg
        vehicles = cfg.vehicles
        self._board = TruthBoard.create([v.rigid_body for v in vehicles])
        context = mp.get_context("spawn")
        self._frame_ns = context.Value("q", 0, lock=False)
        self._stamps = PoseStamps(context)
        self.clock = FrameClock(self._frame_ns, self._stamps) if self._pose_ages else None
        self._conn, child = context.Pipe()
        spec = {
            "names": [v.rigid_body for v in vehicles],
            "positions": spawn_positions(cfg, cfg.mission.seed),
            "seed": cfg.mission.seed,
            "radios": [radio_of(v) for v in vehicles],
            "ids": [address_byte(v) for v in vehicles],
            "profile": profile_for(cfg.radio),
            "freeze": self._freeze,
            "loop_profile": self._loop_profile,
            "lab_nice": self._lab_nice,
        }
        self._process = context.Process(
            target=_serve_swarm, args=(spec, self._board.block_name, self._frame_ns, self._stamps, child), daemon=True
        )
        self._process.start()
        self.lab_pid = self._process.pid
        uris, broadcast = self._conn.recv()
        self._emulator = EmulatorProcess(EmulatorConfig.on_free_ports(), self._board).start()
        self.emulator_pid = self._emulator._process.pid
        readdressed = tuple(
            dataclasses.replace(v, uri=uri, radio=radio, radio_id=ident)
            for v, uri, radio, ident in zip(vehicles, uris, spec["radios"], spec["ids"])
        )
        mocap = MocapConfig("optitrack", "127.0.0.1", {"port_command": str(self._emulator.config.command_port)})
        self.cfg = dataclasses.replace(
            cfg, vehicles=readdressed, mocap=mocap, radio=dataclasses.replace(cfg.radio, broadcast=broadcast)
        )
        return self

    def _ask(self, request: str):
        with self._pipe_lock:
            self._conn.send(request)
            return self._conn.recv()

    def radio_stats(self) -> list[dict]:
        return self._ask("radios")

    def poses(self) -> tuple[list[int], list[float], list[float | None], list[tuple[float, ...]]]:
        return self._ask("poses")

    def broadcasts_heard(self) -> list[int]:
        """Per Crazyflie, in the config's order: the packed broadcasts its radio delivered to it."""
        return self._ask("heard")

    def radio_layout(self) -> dict[str, int]:
        """Radio name -> how many Crazyflies share it."""
        return self._ask("layout")

    def __exit__(self, *exc) -> None:
        if self.clock is not None:
            self.clock.close()
        self._emulator.stop()
        with self._pipe_lock:
            self._conn.send("stop")
        self._process.join(10)
        self._board.close()


class CollectorPauses:
    """The station process's full (generation 2) garbage collections while open: (start, seconds) on the monotonic
    clock, from gc.callbacks. Each stops every thread of the process, the mocap pipe's reader included."""

    def __init__(self):
        self.full: list[tuple[float, float]] = []
        self._started = 0.0

    def __enter__(self) -> "CollectorPauses":
        gc.callbacks.append(self._note)
        return self

    def _note(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._started = time.monotonic()
        elif info["generation"] == 2:
            self.full.append((self._started, time.monotonic() - self._started))

    def within(self, start: float, end: float) -> list[float]:
        return [seconds for began, seconds in self.full if start <= began <= end]

    def __exit__(self, *exc) -> None:
        gc.callbacks.remove(self._note)


def full_collection_ms() -> tuple[float, float]:
    """What one full collection of this process costs now (its garbage collected first), and with what it holds
    frozen as the flight freezes its set-up (docs/radio-model.md §12): the pause each would put in a flight."""

    def timed() -> float:
        started = time.perf_counter()
        gc.collect()
        return 1e3 * (time.perf_counter() - started)

    gc.collect()
    whole = timed()
    gc.freeze()
    try:
        return whole, timed()
    finally:
        gc.unfreeze()


def _thread_group(name: str) -> str:
    """Threads by kind: 'Thread-12 (_run)' -> '(_run)', 'UdpReceiveThread' stays."""
    head, _, target = name.partition(" ")
    return target or head.rstrip("-0123456789") or head


def _threads_cpu_s() -> dict[str, float]:
    """CPU seconds of this process's live threads, summed by kind (which part of the station spends the core)."""
    out: dict[str, float] = {}
    for thread in threading.enumerate():
        try:
            with open(f"/proc/self/task/{thread.native_id}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except (OSError, TypeError):
            continue
        group = _thread_group(thread.name)
        out[group] = out.get(group, 0.0) + (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return out


def _cpu_s(pid: int | None = None) -> float:
    with open(f"/proc/{pid or 'self'}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def fly_row(cfg, log_path: Path, toc_cache: Path, lab_type=InProcessLab, frozen: bool = True) -> dict:
    """One flight of `cfg` on `lab_type(cfg)`; `frozen` False: the station's loop runs with its set-up back in the
    garbage collector's reach, as before the flight froze it (the lab's part is lab_type's: ProcessLab's freeze)."""
    tick_ms, plan_ms, mission, mission_ages, own_ages, mission_hops = [], [], {}, [], [], []
    worker_pids: list[int] = []  # [radio] workers = "per-radio": the radio workers' processes

    def workers_cpu() -> float:
        return sum(_cpu_s(pid) for pid in worker_pids)

    with lab_type(cfg) as lab, CollectorPauses() as pauses:

        def measure(output) -> None:
            done_ns = time.monotonic_ns()
            if not frozen and gc.get_freeze_count():  # the first tick: undo what fly() froze
                gc.unfreeze()
            if any(s.kind is SetpointKind.VELOCITY for s in output.setpoints):
                tick_ms.append((done_ns - output.t_ns) / 1e6)
                if "start" not in mission:  # the mission's streaming: from here the rates count
                    counts, _, _, _ = lab.poses()
                    mission.update(
                        start=time.monotonic(),
                        counts=counts,
                        radios=lab.radio_stats(),
                        cpu=_cpu_s(),
                        emulator_cpu=_cpu_s(lab.emulator_pid),
                        lab_cpu=_cpu_s(lab.lab_pid) if lab.lab_pid else np.nan,
                        threads=_threads_cpu_s(),
                        sampled_ns=done_ns,
                        workers_cpu=workers_cpu(),
                    )
                if mission["sampled_ns"] < done_ns - 500_000_000:  # snapshots cost the loop: twice a second
                    counts, ages, own, hops = lab.poses()
                    mission_ages.extend(ages)
                    own_ages.extend(own)
                    mission_hops.extend(hops)
                    mission.update(
                        sampled_ns=done_ns,
                        end=time.monotonic(),
                        end_counts=counts,
                        end_radios=lab.radio_stats(),
                        end_cpu=_cpu_s(),
                        end_emulator_cpu=_cpu_s(lab.emulator_pid),
                        end_lab_cpu=_cpu_s(lab.lab_pid) if lab.lab_pid else np.nan,
                        end_threads=_threads_cpu_s(),
                        end_workers_cpu=workers_cpu(),
                    )
            if output.policy_step is not None:
                plan_ms.append((output.t_ns - output.policy_step.started_ns) / 1e6)

        source = mocap_source(lab.cfg)
        try:
            with VehicleSwarm(
                lab.cfg.vehicles, toc_cache, telemetry_hz=cfg.radio.telemetry_hz, workers=cfg.radio.workers
            ) as swarm:
                worker_pids.extend(w.process.pid for group in swarm.groups for w in getattr(group, "workers", ()))
                summary = fly(
                    lab.cfg,
                    swarm,
                    source,
                    "bench",
                    log_path,
                    show_view=False,
                    on_tick=measure,
                    radio_stats=lab.radio_stats,
                )
                collection_ms = full_collection_ms()  # the links, the lab and the station's modules still alive
        finally:
            source.close()
    if not summary.preflight.passed:
        raise RuntimeError(f"preflight failed: {summary.preflight.failures()}")
    if "end" not in mission:  # nobody reached the mission: say why rather than measure nothing
        reasons = sorted(
            {
                str(getattr(e, "text", e)).split(": ", 1)[-1]
                for e in summary.events
                if "-> landing" in str(getattr(e, "text", e)) or "-> dropped" in str(getattr(e, "text", e))
            }
        )
        return {"failed": f"no mission flown: {'; '.join(reasons)[:300]}"}
    seconds = mission["end"] - mission["start"]
    rates = [(b - a) / seconds for a, b in zip(mission["counts"], mission["end_counts"])]
    radio_rows = []
    for before, after in zip(mission["radios"], mission["end_radios"]):
        packets = (
            after["transactions"] + after["broadcasts"] - before["transactions"] - before["broadcasts"]
        ) / seconds
        radio_rows.append(
            {
                "packets": packets,
                "budget": after["budget_per_s"],
                "busy": (after["busy_s"] - before["busy_s"]) / seconds,
                "dropped": sum(
                    after[k] - before[k] for k in ("dropped_uplink", "dropped_downlink", "dropped_broadcasts")
                ),
                "late": after["late"] - before["late"],
            }
        )
    worst = max(radio_rows, key=lambda r: r["busy"])
    by_thread = {
        name: (mission["end_threads"].get(name, 0.0) - spent) / max(seconds, 1e-9)
        for name, spent in mission["threads"].items()
    }
    return {
        "radio_mean": np.mean([r["packets"] for r in radio_rows]),
        "radio_worst": worst["packets"],
        "budget": worst["budget"],
        "busy": worst["busy"],
        "dropped": sum(r["dropped"] for r in radio_rows),
        "late": sum(r["late"] for r in radio_rows),
        "age_p50": np.percentile(mission_ages, 50),
        "age_p99": np.percentile(mission_ages, 99),
        "rate_min": min(rates),
        "steps": f"{summary.policy_steps}/{cfg.policy_steps}",
        "plan_p50": np.percentile(plan_ms, 50),
        "plan_p99": np.percentile(plan_ms, 99),
        "tick_p50": np.percentile(tick_ms, 50),
        "tick_p99": np.percentile(tick_ms, 99),
        "cpu": (mission["end_cpu"] - mission["cpu"]) / seconds,
        "emulator_cpu": (mission["end_emulator_cpu"] - mission["emulator_cpu"]) / seconds,
        "lab_cpu": (mission["end_lab_cpu"] - mission["lab_cpu"]) / seconds,
        "hops": hop_figures(mission_hops),
        "workers_cpu": (mission["end_workers_cpu"] - mission["workers_cpu"]) / seconds,
        "landed": sum(m == "landed" for m in summary.final_modes.values()),
        "agents": len(cfg.vehicles),
        "threads": dict(sorted(by_thread.items(), key=lambda kv: -kv[1])[:6]),
        "own_age_p50": np.percentile(matched, 50) if (matched := [a for a in own_ages if a is not None]) else np.nan,
        "own_age_p99": np.percentile(matched, 99) if matched else np.nan,
        "own_matched": len(matched) / max(len(own_ages), 1),
        "collection_ms": collection_ms,
        "touchdown_s": touchdown_delays(summary.events),
        "not_landed": not_landed(summary),
        "full_collections_ms": [1e3 * seconds for seconds in pauses.within(mission["start"], mission["end"])],
    }


def touchdown_delays(events) -> list[float]:
    """Per agent that landed, seconds from its landing command to its touchdown's confirmation (the mocap at the floor
    and its own flying state clear, which the firmware holds 2 s after the motors: docs/lab-path.md §9, §11)."""
    landing: dict[str, int] = {}
    delays = []
    for event in events:
        name, _, change = event.text.partition(": ")
        if change.startswith(("mission -> landing", "taking off -> landing")):
            landing[name] = event.t_ns
        elif change.startswith("landing -> landed") and name in landing:
            delays.append((event.t_ns - landing[name]) / 1e9)
    return delays


def not_landed(summary) -> list[str]:
    """Each agent that did not end landed: its last mode change (what ended its flight), most common first."""
    last = {}
    for event in summary.events:
        name, _, change = event.text.partition(": ")
        if name in summary.final_modes and " -> " in change:
            last[name] = change
    reasons = [last.get(name, mode) for name, mode in summary.final_modes.items() if mode != "landed"]
    return [f"{reasons.count(r)}x {r}" for r in sorted(set(reasons), key=lambda r: -reasons.count(r))]


def hop_figures(hops: list[tuple[float, ...]]) -> dict:
    """Per hop (HOPS) p50 and p99 over the broadcast poses, and each hop's mean over the slowest 1 % of them by their
    sum (where the tail's time goes), ms; the share of the poses these cover is the caller's."""
    if not hops:
        return {}
    table = np.array(hops)
    total = table.sum(axis=1)
    tail = table[total >= np.percentile(total, 99)]
    return {
        "count": len(hops),
        "p50": np.percentile(table, 50, axis=0),
        "p99": np.percentile(table, 99, axis=0),
        "tail": tail.mean(axis=0),
        "total_p99": np.percentile(total, 99),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", nargs="+", default=["3x1", "10x1", "30x2", "49x3"], help="AGENTSxRADIOS")
    parser.add_argument("--positions", nargs="+", default=["broadcast", "unicast"], choices=("broadcast", "unicast"))
    parser.add_argument("--mission-s", type=float, default=4.0)
    parser.add_argument(
        "--dongle", default="crazyradio-pa", choices=("crazyradio-pa", "crazyradio2", "crazyradio2-inline")
    )
    parser.add_argument(
        "--lab-process",
        action="store_true",
        help="serve the virtual swarm from a process of its own (the station then shares its "
        "interpreter only with its cflib links and recorder, as in a lab)",
    )
    parser.add_argument(
        "--orientation",
        action="store_true",
        help="extpose with the quaternion (2 per packed broadcast) instead of extpos (4 per packet)",
    )
    parser.add_argument(
        "--collector",
        nargs="+",
        default=["frozen"],
        choices=("frozen", "as-before"),
        help="frozen: the station (and --lab-process's swarm) fly with their set-up frozen out of the garbage "
        "collector, as the station does; as-before: neither is (a full collection can stop them mid-flight); the radio "
        "workers freeze theirs either way",
    )
    parser.add_argument(
        "--lab-nice",
        type=int,
        nargs="+",
        default=[0],
        help="with --lab-process: the swarm process's nice value(s), each flown in turn (negative needs root): 49 real "
        "Crazyflies have a CPU each, the lab shares the station's",
    )
    parser.add_argument(
        "--profile-lab",
        metavar="PATH",
        help="with --lab-process: profile the virtual swarm's event loop (cProfile, slows it) into PATH.N, one per flight",
    )
    parser.add_argument(
        "--workers",
        nargs="+",
        default=[RadioConfig.workers],
        choices=("in-process", "per-radio"),
        help="[radio] workers: the cflib links in the station process, or one worker per dongle (default: the "
        "configuration's default)",
    )
    args = parser.parse_args()
    print(
        f"load: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} (1, 5 min), {os.cpu_count()} CPUs; dongle {args.dongle}; "
        f"virtual swarm {'in its own process' if args.lab_process else 'in the station process'}"
    )
    print(
        f"{'CFs':>4} {'radios':>6} {'positions':>9} {'workers':>10} {'collector':>9} | "
        f"{'radio pkt/s mean/worst':>22} {'of':>5} {'busy':>5} {'dropped':>7} {'late':>6} | "
        f"{'pose age p50/p99 ms':>19} {'min Hz':>6} | {'steps':>6} "
        f"{'step p50/p99 ms':>15} | {'tick p50/p99 ms':>15} | {'CPU station/emu/workers':>23} | landed"
    )
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        for index, row in enumerate(args.rows):  # a row may come twice: each flight its own log
            agents, radios = (int(v) for v in row.split("x"))
            for positions, workers, collector, nice in (
                (p, w, c, n)
                for p in args.positions
                for w in args.workers
                for c in args.collector
                for n in args.lab_nice
            ):
                cfg = scale_config(agents, radios, positions, args.mission_s, args.dongle, args.orientation)
                cfg = dataclasses.replace(cfg, radio=dataclasses.replace(cfg.radio, workers=workers))
                frozen = collector == "frozen"
                try:
                    r = fly_row(
                        cfg,
                        folder / f"scale_{index}_{row}_{positions}_{workers}_{collector}_nice{nice}.mcap",
                        folder / "toc",
                        functools.partial(
                            ProcessLab,
                            freeze=frozen,
                            loop_profile=f"{args.profile_lab}.{index}" if args.profile_lab else None,
                            lab_nice=nice,
                        )
                        if args.lab_process
                        else InProcessLab,
                        frozen,
                    )
                except (LinkError, RuntimeError) as error:  # a connect or preflight that failed: the next rows fly
                    r = {"failed": str(error).replace("\n", "; ")[:300]}
                label = f"{agents:>4} {radios:>6} {positions:>9} {workers:>10} {collector:>9}"
                if "failed" in r:
                    print(f"{label} | {r['failed']}", flush=True)
                    continue
                print(
                    f"{label} | {r['radio_mean']:10.0f} / {r['radio_worst']:9.0f} "
                    f"{r['budget']:5.0f} {r['busy']:5.0%} {r['dropped']:7d} {r['late']:6d} | "
                    f"{r['age_p50']:8.1f} / {r['age_p99']:8.1f} {r['rate_min']:6.0f} | {r['steps']:>6} "
                    f"{r['plan_p50']:6.0f} / {r['plan_p99']:6.0f} | {r['tick_p50']:6.1f} / {r['tick_p99']:6.1f} | "
                    f"{r['cpu']:6.0%} / {r['emulator_cpu']:5.0%} / {r['workers_cpu']:5.0%} | "
                    f"{r['landed']}/{r['agents']}",
                    flush=True,
                )
                print(
                    "       CPU by thread kind: "
                    + ", ".join(f"{name} {share:.0%}" for name, share in r["threads"].items())
                    + f"; pose age from its own frame p50/p99 {r['own_age_p50']:.1f} / {r['own_age_p99']:.1f} ms "
                    f"({r['own_matched']:.0%} matched)"
                    + "; station's full collections in the mission: "
                    + (", ".join(f"{ms:.0f} ms" for ms in r["full_collections_ms"]) or "none")
                    + "; a full collection after it: {:.0f} ms, {:.1f} ms with the set-up frozen".format(
                        *r["collection_ms"]
                    )
                    + (
                        f"; touchdown confirmed {min(r['touchdown_s']):.2f}-{max(r['touchdown_s']):.2f} s after the "
                        f"landing command (land {cfg.mission.land_duration_s:g} s, then at most "
                        f"{TOUCHDOWN_WAIT_S:g} s)"
                        if r["touchdown_s"]
                        else ""
                    ),
                    flush=True,
                )
                if r["not_landed"]:
                    print("       not landed: " + "; ".join(r["not_landed"])[:600], flush=True)
                if hops := r["hops"]:
                    print(
                        f"       lab process (nice {nice}) CPU {r['lab_cpu']:.0%}; own-frame pose age by hop over "
                        f"{hops['count']} broadcast poses, p50 / p99 (mean of the slowest 1 %) ms: "
                        + ", ".join(
                            f"{name} {p50:.1f} / {p99:.1f} ({tail:.1f})"
                            for name, p50, p99, tail in zip(HOPS, hops["p50"], hops["p99"], hops["tail"])
                        )
                        + f"; their sum p99 {hops['total_p99']:.1f}",
                        flush=True,
                    )


if __name__ == "__main__":
    main()
