"""The fault campaign: a dry-run mission under a seeded schedule of every fault the virtual lab can inject,
and the checks that the flight ended safely and its log holds the whole of it (issue 12).

One run is two processes. The flight (`python -m cfswarm.deploy.fault_campaign --seed S ...`) is
`cfswarm dry-run` (the same `run_session` and `fly`, the default A3T3O2 mission) with a `FaultInjector`
that, from the first mission tick on, applies the schedule to its own virtual lab and station: link outages
and recoveries of single Crazyflies, radio packet loss and latency, mocap dropouts and occlusions, battery
sag, a stalled policy step, a SIGKILLed mocap worker (the station's watcher respawns it) and garbage on
every UDP port of the flight's processes. `run_campaign` (the test's and the benchmark's side) starts it,
sends a real SIGTERM at a seeded moment when asked, and checks afterwards: every vehicle ended landed,
stopped or dropped and the station said which and why, the virtual truth has every vehicle on the ground,
the log is complete (or `recover` restores it), replays bit-exactly, and the recorder dropped nothing; no
process of the flight and no shared-memory segment is left behind; the exit status is the one the summary
printed. Linux only (it reads /proc to find the processes and their UDP ports).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import random
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path


class FaultKind(str, Enum):
    LINK_OUTAGE = "link outage"  # one Crazyflie hears and says nothing, then its link comes back
    RADIO_LOSS = "radio loss"  # fire-and-forget packets of one Crazyflie lost both ways
    RADIO_LATENCY = "radio latency"  # one Crazyflie's packets delayed both ways, with jitter
    MOCAP_DROPOUT = "mocap dropout"  # the NatNet server sends no frame at all
    OCCLUSION = "occlusion"  # one rigid body reported untracked
    BATTERY_SAG = "battery sag"  # one Crazyflie's battery voltage drops under load
    POLICY_STALL = "policy stall"  # one policy step takes this much longer
    MOCAP_WORKER_KILL = "mocap worker kill"  # the station's libmotioncapture worker is SIGKILLed
    UDP_GARBAGE = "udp garbage"  # random datagrams to every UDP port of the flight's processes


# Durations (s) and magnitudes drawn for each kind: long enough to matter, short of what makes the
# station give a vehicle up (safety.link_give_up_s is 5 s).
_DURATIONS = {
    FaultKind.LINK_OUTAGE: (0.3, 2.0),
    FaultKind.RADIO_LOSS: (1.0, 4.0),
    FaultKind.RADIO_LATENCY: (1.0, 4.0),
    FaultKind.MOCAP_DROPOUT: (0.03, 0.35),
    FaultKind.OCCLUSION: (0.1, 1.0),
    FaultKind.BATTERY_SAG: (1.0, 3.0),
    FaultKind.POLICY_STALL: (0.2, 1.5),
    FaultKind.MOCAP_WORKER_KILL: (0.0, 0.0),
    FaultKind.UDP_GARBAGE: (0.0, 0.0),
}
_MAGNITUDES = {  # loss probability, latency ms, sag V, garbage datagrams per port
    FaultKind.RADIO_LOSS: (0.05, 0.5),
    FaultKind.RADIO_LATENCY: (10.0, 80.0),
    FaultKind.BATTERY_SAG: (0.1, 0.5),
    FaultKind.UDP_GARBAGE: (5.0, 30.0),
}
# How often each kind comes in the random stream: a killed mocap worker takes the mocap away for its
# respawn (longer than safety.mocap_stale_s), so every vehicle lands: rarely, or the flights get short.
_WEIGHTS = {kind: 1.0 for kind in FaultKind} | {FaultKind.MOCAP_WORKER_KILL: 0.15}
_PER_VEHICLE = {
    FaultKind.LINK_OUTAGE,
    FaultKind.RADIO_LOSS,
    FaultKind.RADIO_LATENCY,
    FaultKind.OCCLUSION,
    FaultKind.BATTERY_SAG,
}


@dataclass(frozen=True)
class ScheduledFault:
    t_s: float  # after the first mission tick
    kind: FaultKind
    vehicle: str | None = None
    duration_s: float = 0.0
    magnitude: float = 0.0

    def describe(self) -> str:
        who = f"{self.vehicle} " if self.vehicle else ""
        size = f" x{self.magnitude:.3g}" if self.magnitude else ""
        return f"{self.t_s:6.2f} s  {who}{self.kind.value}{size}" + (
            f" for {self.duration_s:.2f} s" if self.duration_s else ""
        )


def make_schedule(
    seed: int, duration_s: float, vehicles: list[str], faults_per_s: float = 1.0, every_kind: bool = True
) -> list[ScheduledFault]:
    """A Poisson stream of `faults_per_s` (kinds by `_WEIGHTS`), plus every kind once at a random time when
    `every_kind`; one fault of a kind per vehicle at a time (two overlapping outages of one link would end
    each other)."""
    rng = random.Random(seed)
    kinds = list(FaultKind)
    draws = [(rng.uniform(0.0, duration_s), kind) for kind in kinds] if every_kind else []
    t = rng.expovariate(faults_per_s)
    while t < duration_s:
        draws.append((t, rng.choices(kinds, [_WEIGHTS[k] for k in kinds])[0]))
        t += rng.expovariate(faults_per_s)
    busy: dict[tuple[FaultKind, str | None], float] = {}
    schedule = []
    for t_s, kind in sorted(draws, key=lambda d: d[0]):
        vehicle = rng.choice(vehicles) if kind in _PER_VEHICLE else None
        duration = rng.uniform(*_DURATIONS[kind])
        magnitude = rng.uniform(*_MAGNITUDES[kind]) if kind in _MAGNITUDES else 0.0
        if busy.get((kind, vehicle), -1.0) > t_s:
            continue
        busy[(kind, vehicle)] = t_s + duration
        schedule.append(ScheduledFault(round(t_s, 3), kind, vehicle, round(duration, 3), round(magnitude, 3)))
    return schedule


# -- processes and their UDP ports (Linux /proc) ------------------------------------------------------------


def descendants(pid: int) -> set[int]:
    """The processes below `pid` that run now."""
    found: set[int] = set()
    todo = [pid]
    while todo:
        parent = todo.pop()
        for children in Path(f"/proc/{parent}/task").glob("*/children"):
            try:
                kids = {int(k) for k in children.read_text().split()}
            except OSError:  # the task ended while we looked
                continue
            todo.extend(kids - found)
            found |= kids
    return found


def udp_ports(pids: set[int]) -> set[int]:
    """The local ports of the IPv4 UDP sockets that `pids` hold open."""
    inodes: set[str] = set()
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                target = os.readlink(fd)
                if target.startswith("socket:["):
                    inodes.add(target[8:-1])
        except OSError:  # the process ended while we looked
            continue
    ports = set()
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        fields = line.split()
        if fields[9] in inodes:
            ports.add(int(fields[1].split(":")[1], 16))
    return ports


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


# -- the flight's side -------------------------------------------------------------------------------------


class StallingPolicy:
    """The mission's policy, with a step that takes longer when the injector asks for one (its outputs are
    unchanged, so the flight still replays bit for bit)."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.name = inner.name
        self.metadata = getattr(inner, "metadata", None)
        self.stalls = 0
        self._stall_s = 0.0
        self._lock = threading.Lock()

    def stall_next(self, seconds: float) -> None:
        with self._lock:
            self._stall_s = seconds

    def reset(self, seed: int | None = None) -> None:
        self.inner.reset(seed)

    def act(self, observation):
        with self._lock:
            stall, self._stall_s = self._stall_s, 0.0
        if stall:
            self.stalls += 1
            time.sleep(stall)
        return self.inner.act(observation)


class FaultInjector:
    """Applies a schedule to a virtual lab and its station from the first mission tick on; `stop` ends
    every fault still on. Counts what it applied, by kind."""

    def __init__(self, schedule: list[ScheduledFault], lab, source, policy: StallingPolicy, seed: int):
        self.schedule = schedule
        self.lab = lab
        self.source = source
        self.policy = policy
        self.applied: dict[str, int] = {}
        self.garbage_sent = 0
        self.worker_restarts = 0
        self._killed: list[tuple[float, int]] = []  # (when, pid) of killed workers not yet seen replaced
        self._rng = random.Random(seed ^ 0x6A6B)
        self._body = {v.name: v.rigid_body for v in lab.cfg.vehicles}
        self._started = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fault-injector", daemon=True)
        self._ends: list[tuple[float, str, dict]] = []  # (when, vehicle, FaultConfig fields to restore)
        self.last_tick = 0.0  # time.monotonic() of the loop's last tick (the clock is the system's)
        self._t0 = 0.0  # the first mission tick
        self.stopped_at = 0.0  # seconds after _t0

    def on_tick(self, output) -> None:
        """The loop's tick hook: the schedule's clock starts at the first mission tick."""
        self.last_tick = time.monotonic()
        if not self._started.is_set() and output.phase.value == "mission":
            self._t0 = self.last_tick
            self._started.set()
            self._thread.start()

    def _run(self) -> None:
        t0 = self._t0
        print("campaign: mission started, faults begin", flush=True)
        pending = list(self.schedule)
        while not self._stop.is_set():
            now = time.monotonic() - t0
            while pending and pending[0].t_s <= now:
                fault = pending.pop(0)
                try:
                    self._apply(fault, now)
                except (OSError, ValueError) as error:  # a fault that cannot be applied is reported, not fatal
                    print(f"campaign: {fault.describe()} not applied: {error}", flush=True)
                    continue
                self.applied[fault.kind.value] = self.applied.get(fault.kind.value, 0) + 1
                print(f"campaign: fault {fault.describe()}", flush=True)
            self._restore(now)
            self._watch_restarts()
            self._stop.wait(0.01)

    def _apply(self, fault: ScheduledFault, now: float) -> None:
        kind, lab = fault.kind, self.lab
        if kind is FaultKind.LINK_OUTAGE:
            self._set(fault, now, outage=True)
        elif kind is FaultKind.RADIO_LOSS:
            self._set(fault, now, uplink_loss=fault.magnitude, downlink_loss=fault.magnitude)
        elif kind is FaultKind.RADIO_LATENCY:
            jitter = fault.magnitude / 4
            self._set(
                fault,
                now,
                uplink_latency_ms=fault.magnitude,
                downlink_latency_ms=fault.magnitude,
                uplink_jitter_ms=jitter,
                downlink_jitter_ms=jitter,
            )
        elif kind is FaultKind.BATTERY_SAG:
            self._set(fault, now, battery_sag_v=fault.magnitude)
        elif kind is FaultKind.MOCAP_DROPOUT:
            lab.emulator.pause(fault.duration_s)
        elif kind is FaultKind.OCCLUSION:
            lab.emulator.occlude(self._body[fault.vehicle], fault.duration_s)
        elif kind is FaultKind.POLICY_STALL:
            self.policy.stall_next(fault.duration_s)
        elif kind is FaultKind.MOCAP_WORKER_KILL:
            pid = self.source.worker_pid
            if pid is None:
                raise ValueError("no mocap worker running (the watcher is between two)")
            os.kill(pid, signal.SIGKILL)
            self._killed.append((now, pid))
        elif kind is FaultKind.UDP_GARBAGE:
            self._garbage(int(fault.magnitude))

    def _watch_restarts(self) -> None:
        if self._killed and self.source.worker_pid not in (None, *(pid for _, pid in self._killed)):
            self.worker_restarts += len(self._killed)
            self._killed.clear()

    def unrestarted(self, now: float, grace_s: float = 5.0) -> int:
        """Killed workers that the station's watcher had not replaced `grace_s` after the kill."""
        return sum(now - t > grace_s for t, _ in self._killed)

    def _set(self, fault: ScheduledFault, now: float, **changes) -> None:
        vehicle = fault.vehicle
        assert vehicle is not None  # a fault of one vehicle's link
        cf = self.lab.crazyflie(vehicle)
        restore = {name: getattr(cf.faults, name) for name in changes}
        cf.set_faults(cf.faults.replace(**changes))
        self._ends.append((now + fault.duration_s, vehicle, restore))

    def _restore(self, now: float) -> None:
        for entry in [e for e in self._ends if e[0] <= now]:
            self._ends.remove(entry)
            _, vehicle, restore = entry
            cf = self.lab.crazyflie(vehicle)
            cf.set_faults(cf.faults.replace(**restore))

    def _garbage(self, per_port: int) -> None:
        ports = udp_ports({os.getpid()} | descendants(os.getpid()))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.bind(("127.0.0.1", 0))  # a first sendto would bind it to 0.0.0.0 (lab rule: loopback only)
            for port in sorted(ports):
                for _ in range(per_port):
                    sock.sendto(
                        self._rng.randbytes(self._rng.choice((0, 1, 2, 7, 31, 64, 300, 1400))), ("127.0.0.1", port)
                    )
                    self.garbage_sent += 1

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        self._restore(float("inf"))
        self.stopped_at = time.monotonic() - self._t0 if self._started.is_set() else 0.0


def _truth_at_rest(lab, settle_s: float = 5.0) -> dict:
    """Each virtual Crazyflie's true state once it has come to rest (one whose motors the firmware just
    stopped is still falling when the loop ends): on the floor and not flying. The firmware's flying state is no
    sign of rest: it outlasts the motors by 2 s, a vehicle stopped in the air by stop setpoints is locked about
    2.5 s later, and a locked one is not flying while it falls (docs/lab-path.md §11)."""
    deadline = time.monotonic() + settle_s
    while time.monotonic() < deadline and (
        any(cf.is_flying for cf in lab.swarm.crazyflies) or not lab.swarm.physics.on_ground.all()
    ):
        time.sleep(0.05)
    return {
        cf.name: {
            "flying": cf.is_flying,
            "z_m": round(cf.true_position[2], 3),
            "locked": cf.is_locked,
            "lock_reason": cf.supervisor.lock_reason,
        }
        for cf in lab.swarm.crazyflies
    }


def _fly(seed: int, duration_s: float, faults_per_s: float, every_kind: bool, log_path: Path, report_path: Path) -> int:
    """The flight process: the dry-run with the injector; writes what it did to `report_path` (JSON)."""
    import logging

    from cfswarm.deploy.commands._flight import load_flight_config, print_summary, run_session
    from cfswarm.deploy.config import default_dry_run_config_path
    from cfswarm.deploy.station.exit_codes import ExitCode
    from cfswarm.deploy.station.loop import Seeds
    from cfswarm.deploy.station.runner import fly, make_policy

    path = default_dry_run_config_path()
    cfg = load_flight_config(path, duration_s)
    if cfg is None:
        return ExitCode.USAGE
    schedule = make_schedule(seed, duration_s, [v.name for v in cfg.vehicles], faults_per_s, every_kind)
    report: dict = {"seed": seed, "schedule": [f.describe() for f in schedule]}

    def flight(lab_cfg, source, swarm, signals, lab):
        policy, environment = make_policy(lab_cfg, Seeds.from_mission_seed(lab_cfg.mission.seed).policy)
        stalling = StallingPolicy(policy)
        injector = FaultInjector(schedule, lab, source, stalling, seed)
        report["truth_board"] = lab.board.block_name
        print(f"campaign: truth board {lab.board.block_name}", flush=True)
        try:
            summary = fly(
                lab_cfg,
                swarm,
                source,
                "dry-run",
                log_path,
                config_text=path.read_text(),
                show_view=False,
                signals=signals,
                policy=(stalling, environment),
                on_tick=injector.on_tick,
                radio_stats=lab.swarm.radio_stats if lab.swarm is not None else None,
            )
        finally:
            injector.stop()
            report["applied"] = injector.applied
            report["garbage_datagrams"] = injector.garbage_sent
            report["stalled_steps"] = stalling.stalls
            report["last_tick_monotonic"] = injector.last_tick
            report["worker_restarts"] = injector.worker_restarts
            report["workers_not_restarted"] = injector.unrestarted(injector.stopped_at)
        report["truth"] = _truth_at_rest(lab)
        logging.getLogger("cfswarm.deploy.virtual").setLevel(logging.ERROR)  # as dry-run: closing fires e-stops
        return summary

    summary = run_session("fault-campaign", cfg, flight, virtual=True)
    code = summary if isinstance(summary, ExitCode) else print_summary(summary)
    if not isinstance(summary, ExitCode) and summary.outcome is not None:  # None: nothing took off
        report["outcome"] = {v.name: {"mode": v.mode.value, "describe": v.describe()} for v in summary.outcome.vehicles}
        stats = summary.recorder_stats
        report["recorder"] = dataclasses.asdict(stats) if stats is not None else {}
        report["signals"] = summary.outcome.signals
    report["exit"] = int(code)
    report_path.write_text(json.dumps(report, indent=1, default=str))
    return code


# -- the campaign's side -----------------------------------------------------------------------------------

FINAL_MODES = ("landed", "stopped", "dropped")


@dataclass
class CampaignRun:
    """One flight under faults and what the checks found; `problems` is empty when every check held."""

    seed: int
    exit_code: int
    sigterm_at_s: float | None  # after the mission started; None: no signal
    applied: dict[str, int] = field(default_factory=dict)
    outcome: dict[str, str] = field(default_factory=dict)  # vehicle -> the station's line about it
    recorder: dict = field(default_factory=dict)
    worker_restarts: int = 0  # killed mocap workers the station's watcher replaced
    sigterm_in_flight: bool = False
    log_complete: bool = False
    recovered: bool = False
    replay_identical: bool = False
    problems: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    flight_s: float = 0.0  # takeoff to the last landing, as the summary says
    output: str = ""


def run_campaign(
    seed: int,
    duration_s: float,
    workdir: Path,
    sigterm: bool = False,
    faults_per_s: float = 1.0,
    every_kind: bool = True,
    timeout_s: float = 300.0,
) -> CampaignRun:
    """One campaign flight in its own process, then every check; never raises for a failed check."""
    workdir.mkdir(parents=True, exist_ok=True)
    log_path, report_path = workdir / f"chaos_{seed}.mcap", workdir / f"chaos_{seed}.json"
    rng = random.Random(seed * 7919 + 1)
    sigterm_at = rng.uniform(0.1, 1.0) * duration_s if sigterm else None
    started = time.monotonic()
    child = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cfswarm.deploy.fault_campaign",
            "--seed",
            str(seed),
            "--duration",
            str(duration_s),
            "--faults-per-s",
            str(faults_per_s),
            "--every-kind" if every_kind else "--no-every-kind",
            "--log",
            str(log_path),
            "--report",
            str(report_path),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    mission = threading.Event()

    def read() -> None:
        assert child.stdout is not None  # stdout=PIPE
        for line in child.stdout:
            lines.append(line)
            if line.startswith("campaign: mission started"):
                mission.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    seen: set[int] = set()
    mission_t0 = None
    signalled: float | None = None  # time.monotonic() when the SIGTERM went
    while child.poll() is None and time.monotonic() - started < timeout_s:
        seen |= descendants(child.pid)
        if mission.is_set() and mission_t0 is None:
            mission_t0 = time.monotonic()
        if (
            sigterm_at is not None
            and mission_t0 is not None
            and signalled is None
            and time.monotonic() - mission_t0 >= sigterm_at
        ):
            child.send_signal(signal.SIGTERM)
            signalled = time.monotonic()
        time.sleep(0.05)
    run = CampaignRun(seed, child.returncode if child.returncode is not None else -1, sigterm_at)
    if child.poll() is None:
        child.kill()
        run.problems.append(f"the flight did not end within {timeout_s:.0f} s: killed")
        child.wait()
        run.exit_code = child.returncode
    reader.join(timeout=5)
    run.output = "".join(lines)
    run.wall_s = time.monotonic() - started
    _check(run, log_path, report_path, seen, signalled)
    return run


def _check(run: CampaignRun, log_path: Path, report_path: Path, seen: set[int], signalled: float | None) -> None:
    problems = run.problems
    if "Traceback" in run.output:
        problems.append("a traceback was printed")
    if run.exit_code < 0 or run.exit_code == 1:
        problems.append(f"exit status {run.exit_code}: a crash or a station error")
    try:
        report = json.loads(report_path.read_text())
    except (OSError, ValueError) as error:
        problems.append(f"no report from the flight ({error})")
        return
    run.applied = report.get("applied", {})
    run.recorder = report.get("recorder", {})
    run.worker_restarts = report.get("worker_restarts", 0)
    if report.get("exit") != run.exit_code:
        problems.append(f"exit status {run.exit_code}, but the flight reported {report.get('exit')}")
    flown = re.search(r"flight finished in ([0-9.]+) s", run.output)
    run.flight_s = float(flown.group(1)) if flown else 0.0
    printed = re.search(r"exit (\d+): ", run.output)
    if printed is None or int(printed.group(1)) != run.exit_code:
        problems.append(f"the summary's exit line does not say {run.exit_code}")
    for name, vehicle in report.get("outcome", {}).items():
        line = next((x.strip() for x in run.output.splitlines() if x.startswith(f"  {name}: ")), None)
        run.outcome[name] = line or ""
        if vehicle["mode"] not in FINAL_MODES:
            problems.append(f"{name} ended {vehicle['mode']!r}, not landed, stopped or dropped")
        if line is None or "(" not in line:
            problems.append(f"the station did not say how {name} ended and why")
    if not report.get("outcome"):
        problems.append("the flight printed no outcome per vehicle")
    for name, truth in report.get("truth", {}).items():
        if truth["flying"] or truth["z_m"] > 0.05:
            problems.append(f"{name} is still in the air in the virtual truth ({truth})")
    if report.get("workers_not_restarted"):
        problems.append(f"{report['workers_not_restarted']} killed mocap worker(s) not replaced within 5 s")
    if run.recorder.get("dropped", 1) != 0 or run.recorder.get("errors", 1) != 0:
        problems.append(f"the recorder lost messages: {run.recorder}")
    # A SIGTERM sent while the loop ran must land everyone and be reported; one that came after the loop
    # (every vehicle had landed early) must only not cut the teardown short, which the log's check shows.
    run.sigterm_in_flight = signalled is not None and signalled < report.get("last_tick_monotonic", 0.0)
    if run.sigterm_in_flight and "SIGTERM" not in report.get("signals", []):
        problems.append("the SIGTERM came in flight but the summary does not report it")
    _check_log(run, log_path)
    deadline = time.monotonic() + 10
    while any(alive(pid) for pid in seen) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = sorted(pid for pid in seen if alive(pid))
    if left:
        problems.append(f"processes left behind: {left}")
    board = report.get("truth_board")
    if board and Path("/dev/shm", board.lstrip("/")).exists():
        problems.append(f"shared-memory segment {board} left behind")
    if "leaked shared_memory" in run.output:
        problems.append("the resource tracker reported a leaked shared-memory segment")


def _check_log(run: CampaignRun, log_path: Path) -> None:
    from cfswarm.deploy.recording.reader import FlightLog, FlightLogError
    from cfswarm.deploy.recording.recover import RecoveryError, recover_log

    path = log_path
    try:
        FlightLog.open(path).close()
        run.log_complete = True
    except FlightLogError:
        try:
            report = recover_log(log_path)
        except RecoveryError as error:
            run.problems.append(f"the log is incomplete and recover failed: {error}")
            return
        run.recovered = True
        path = report.output
    replay = subprocess.run(
        [sys.executable, "-m", "cfswarm", "replay", str(path), "--verify"], capture_output=True, text=True, timeout=300
    )
    run.replay_identical = replay.returncode == 0 and "bit-identical" in replay.stdout
    if not run.replay_identical:
        run.problems.append(f"replay --verify: {(replay.stdout + replay.stderr).strip()[-400:]}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cfswarm.deploy.fault_campaign", description=__doc__)
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--duration", type=float, required=True, help="mission seconds")
    parser.add_argument("--faults-per-s", type=float, default=1.0)
    parser.add_argument(
        "--every-kind",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="every kind of fault at least once (default), besides the random stream",
    )
    parser.add_argument("--log", type=Path, required=True)
    parser.add_argument("--report", type=Path, required=True)
    args = parser.parse_args(argv)
    return int(_fly(args.seed, args.duration, args.faults_per_s, args.every_kind, args.log, args.report))


if __name__ == "__main__":
    sys.exit(main())
