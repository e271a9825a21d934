"""Mocap pose forwarding: the latency cfswarm adds from a frame's receipt to the extpose datagrams
leaving for every Crazyflie, and its CPU cost per body, for 3, 10 and 30 bodies at 100 Hz.

The chain is the dry-run's, real parts only: the NatNet emulator (a process) streams the bodies of
a virtual swarm (another process, so that its physics does not compete with the ground station for
the GIL, as in a lab), the real libmotioncapture client reads them in cfswarm's worker process,
and the flight's pose forwarding runs on every frame as it arrives (`runner.forward_poses`: on the mocap
source's pipe reader, a tracker with the station's rule, then extpose through real cflib over udp://); the
tick's tracker runs beside it on a thread, the rest of the tick is left out.

How the two instants are taken:
- receipt: `MocapFrame.t_ns`, time.monotonic_ns() in the worker process the moment libmotioncapture's
  `waitForNextFrame` returned (CLOCK_MONOTONIC is system-wide, so comparable in this process);
- leaving: each cflib link's UDP socket is wrapped so that every localization-port (CRTP port 6)
  datagram is stamped right after `socket.send` returned, i.e. once the kernel has it.
  "all" is the last Crazyflie's extpose of a frame (every Crazyflie has its pose), "first" the first.
Stages: "hand-off" is receipt -> the frame reaching the tracker in this process (pipe + wake-up),
"send" is tracker entry -> last extpose sent (tracker + forwarding + cflib + send).
Baseline in the same run: a bare loop of N `socket.send` of the same 24-byte datagram (the floor of
sending N datagrams from Python); the ratio says how far above that floor the "send" stage is.
CPU: the pipe reader thread's CPU clock and the worker process's (from /proc), per frame per body.
Timings on a shared 2-core machine are noisy: rerun for absolute figures, compare ratios.

Usage: python bench/bench_mocap.py [--bodies 3 10 30] [--seconds 5]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from cflib.crtp.crtpstack import CRTPPort

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # hil_tests.mocap_stages, from a clone

from cfswarm.deploy.radio.cflib_link import CflibLinkConfig, CflibSwarm  # noqa: E402
from cfswarm.mocap.emulator import EmulatorConfig, EmulatorProcess  # noqa: E402
from cfswarm.mocap.libmotioncapture_source import LibMotionCaptureSource, MocapConfig  # noqa: E402
from cfswarm.mocap.tracker import Tracker  # noqa: E402
from cfswarm.mocap.truth import TruthBoard  # noqa: E402
from hil_tests.mocap_stages import TickMocap, mocap_station  # noqa: E402

CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


def _serve_virtual_swarm(count: int, truth_block: str, conn) -> None:
    from cfswarm.deploy.virtual import VirtualSwarm

    board = TruthBoard.attach(truth_block)
    swarm = VirtualSwarm(count=count, base_port=0, body_names=list(board.names), truth_board=board).start()
    conn.send(swarm.uris)
    conn.recv()  # until told to stop
    swarm.stop()
    board.close()


class StampingSocket:
    """Stands in for a cflib UDP driver's socket: sends, then stamps localization datagrams."""

    def __init__(self, inner: socket.socket, stamps: list[int]):
        self._inner = inner
        self._stamps = stamps

    def send(self, data: bytes) -> int:
        sent = self._inner.send(data)
        if data and data[0] >> 4 == CRTPPort.LOCALIZATION:
            self._stamps.append(time.monotonic_ns())
        return sent

    def __getattr__(self, name):
        return getattr(self._inner, name)


class TimedTracker:
    """The real tracker, with the instant each frame reaches it noted."""

    def __init__(self, tracker: Tracker, entries: list[int]):
        self._tracker = tracker
        self._entries = entries
        self.agents = tracker.agents

    def update(self, frame):
        self._entries.append(time.monotonic_ns())
        return self._tracker.update(frame)

    def latest_pose(self, agent):
        return self._tracker.latest_pose(agent)

    def tracks(self, t_ns):
        return self._tracker.tracks(t_ns)


def _process_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS  # utime, stime


def _baseline_send_us(ports: list[int], repeats: int = 500) -> np.ndarray:
    sockets = []
    for port in ports:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.connect(("127.0.0.1", port))
        sockets.append(s)
    datagram = bytes(24)
    durations = []
    for _ in range(repeats):
        started = time.monotonic_ns()
        for s in sockets:
            s.send(datagram)
        durations.append(time.monotonic_ns() - started)
        time.sleep(0.002)
    for s in sockets:
        s.close()
    return np.array(durations) / 1e3


def measure(count: int, seconds: float, toc_cache: Path, telemetry_period_ms: int) -> dict:
    names = [f"cf{i + 1}" for i in range(count)]
    board = TruthBoard.create(names)
    context = mp.get_context("spawn")
    parent_end, child_end = context.Pipe()
    virtual = context.Process(target=_serve_virtual_swarm, args=(count, board.block_name, child_end), daemon=True)
    virtual.start()
    uris = parent_end.recv()
    emulator = EmulatorProcess(EmulatorConfig.on_free_ports(rate_hz=100.0), board).start()
    source = LibMotionCaptureSource(
        MocapConfig("optitrack", "127.0.0.1", {"port_command": str(emulator.config.command_port)}, tuple(names))
    )
    links = CflibSwarm(
        uris, names=names, config=CflibLinkConfig(toc_cache_dir=toc_cache, pose_log_period_ms=telemetry_period_ms)
    )
    try:
        links.connect_all(60.0)
        stamps: list[int] = []
        for link in links:
            driver = link.crazyflie.link
            driver.socket = StampingSocket(driver.socket, stamps)
        entries: list[int] = []
        station = mocap_station(names, uris, links)
        tracker = station.tracker
        rows = []
        recording = threading.Event()

        def on_frame(frame) -> None:
            if recording.is_set() and len(stamps) == count:
                rows.append((frame.t_ns, entries[-1], stamps[0], stamps[-1]))
            stamps.clear()

        thread = TickMocap(station, source, on_frame).start()
        forwarder = thread.forwarder
        forwarder.tracker = TimedTracker(forwarder.tracker, entries)
        deadline = time.monotonic() + 30
        while not all(t.tracked for t in tracker.tracks(time.monotonic_ns()).values()):
            if time.monotonic() > deadline:
                raise RuntimeError(f"mocap never tracked all {count} bodies: {thread.events}")
            time.sleep(0.05)
        time.sleep(0.5)
        clock = time.pthread_getcpuclockid(source._reader.thread.ident)  # noqa: SLF001
        cpu_thread0, cpu_worker0 = time.clock_gettime(clock), _process_cpu_s(source._process.pid)  # noqa: SLF001
        frames0 = forwarder.stats.frames
        recording.set()
        time.sleep(seconds)
        recording.clear()
        frames = forwarder.stats.frames - frames0
        cpu_thread = time.clock_gettime(clock) - cpu_thread0
        cpu_worker = _process_cpu_s(source._process.pid) - cpu_worker0  # noqa: SLF001
        thread.stop()
        baseline = _baseline_send_us([int(uri.rsplit(":", 1)[1]) for uri in uris])
    finally:
        links.close_all()
        source.close()
        emulator.stop()
        parent_end.send("stop")
        virtual.join(10)
        board.close()
    t = np.array(rows, dtype=np.int64)
    all_us = (t[:, 3] - t[:, 0]) / 1e3
    send_us = (t[:, 3] - t[:, 1]) / 1e3
    return {
        "bodies": count,
        "frames": len(rows),
        "rate_hz": frames / seconds,
        "first": np.percentile((t[:, 2] - t[:, 0]) / 1e3, [50, 99]),
        "all": np.percentile(all_us, [50, 99]),
        "handoff": np.percentile((t[:, 1] - t[:, 0]) / 1e3, [50, 99]),
        "send": np.percentile(send_us, [50, 99]),
        "baseline": np.percentile(baseline, [50, 99]),
        "thread_cpu_us_per_body": cpu_thread / max(frames, 1) / count * 1e6,
        "worker_cpu_us_per_body": cpu_worker / max(frames, 1) / count * 1e6,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bodies", type=int, nargs="+", default=[3, 10, 30])
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument(
        "--telemetry-period-ms",
        type=int,
        default=CflibLinkConfig().pose_log_period_ms,
        help="period of each Crazyflie's pose log block, which cflib decodes in this process",
    )
    parser.add_argument(
        "--switch-interval-ms",
        type=float,
        default=None,
        help="sys.setswitchinterval for this process (Python's default: 5 ms)",
    )
    args = parser.parse_args()
    if args.switch_interval_ms is not None:
        sys.setswitchinterval(args.switch_interval_ms / 1000)
    print(
        f"GIL switch interval {sys.getswitchinterval() * 1000:g} ms, pose telemetry every "
        f"{args.telemetry_period_ms} ms per Crazyflie, load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs"
    )
    print("latency in µs from frame receipt; p50 / p99; CPU in µs per body per frame")
    print(
        f"{'bodies':>6} {'frames':>6} {'Hz':>5} | {'first extpose':>13} | {'all extposes':>13} | "
        f"{'hand-off':>11} | {'send stage':>11} | {'bare sends':>11} | {'send/bare p50':>13} | "
        f"{'CPU fwd':>7} {'CPU client':>10}"
    )
    with tempfile.TemporaryDirectory() as cache:
        for count in args.bodies:
            r = measure(count, args.seconds, Path(cache), args.telemetry_period_ms)
            pct = lambda v: f"{v[0]:5.0f} /{v[1]:6.0f}"  # noqa: E731
            print(
                f"{r['bodies']:>6} {r['frames']:>6} {r['rate_hz']:>5.0f} | {pct(r['first']):>13} | "
                f"{pct(r['all']):>13} | {pct(r['handoff']):>11} | {pct(r['send']):>11} | "
                f"{pct(r['baseline']):>11} | {r['send'][0] / r['baseline'][0]:>13.1f} | "
                f"{r['thread_cpu_us_per_body']:>7.1f} {r['worker_cpu_us_per_body']:>10.1f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
