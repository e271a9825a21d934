"""The virtual swarm's own cost at swarm scale, under a fixed synthetic station, against a baseline commit in one run.

bench_scale measures the whole stack, where the station, its radio workers and the NatNet emulator share the two cores
with the virtual lab, so its figures move with everything else on the machine. Here only the lab works for real: N
virtual Crazyflies on K virtual radios (`--radios`, the Crazyradio 2.0 budget) in a process of their own, driven from
this process over loopback with the traffic a 49-vehicle broadcast flight gives them:

- packed external positions, one broadcast per 4 Crazyflies of a radio, at `--mocap-hz` (100), as the station's
  pose forwarder sends them (deploy/radio/broadcast.py encodes them);
- a velocity setpoint to each Crazyflie at 10 Hz through its radio;
- two log blocks on each Crazyflie at 10 Hz (the station's pose and status blocks at 49, docs/radio-model.md).

Per run: the lab process's CPU (per wall second: a fixed workload, so it compares across runs better than any
latency on a shared machine), the physics pace (simulated seconds per wall second), and the pose latency from the
broadcast's send to the Crazyflie's estimator taking it, p50 / p99. `--baseline REF` runs the same lab from the git
commit REF (extracted with `git archive`, imported through PYTHONPATH), alternating with this tree, and prints the
ratios. The machine is shared: note the load printed beside the figures.

    python bench/bench_lab_loop.py [--agents 49] [--radios 3] [--seconds 8] [--rounds 2] [--baseline REF]
"""

from __future__ import annotations

import argparse
import json
import os
import selectors
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SUBPACKAGES = ("deploy", "mocap", "consensus", "policy")  # setup.py's folders under cfswarm
LOG_BLOCKS = {
    1: [("stateEstimate.x", 7), ("stateEstimate.y", 7), ("stateEstimate.z", 7), ("stateEstimate.vx", 7)],
    2: [("pm.vbat", 7), ("supervisor.info", 2)],
}  # block id -> (variable, fetch type: 7 float, 2 uint16)
LOG_PERIOD_MS = 100
SETPOINT_EVERY = 10  # frames (10 Hz at 100 Hz)
FRAME_WRAP = 30_000  # the frame number rides in x, in mm


def serve(agents: int, radios: int) -> None:
    """The lab process: a VirtualSwarm answering on stdout, measuring between 'start' and 'stop' on stdin."""
    import gc

    from cfswarm.deploy.radio.crazyradio import DONGLES
    from cfswarm.deploy.virtual import VirtualSwarm

    swarm = VirtualSwarm(
        count=agents,
        base_port=0,
        radios=[f"radio://{i % radios}/80/2M" for i in range(agents)],
        radio_profile=DONGLES["crazyradio2-inline"],
        radio_ids=[i // radios + 1 for i in range(agents)],
    )
    applied: list[tuple[float, int, float]] = []
    steps = [0, 0.0]
    recording = threading.Event()
    measure = swarm.estimator.measure_position

    def noted(index, position, std_dev):
        measure(index, position, std_dev)
        if recording.is_set():
            applied.append((time.monotonic(), index, float(position[0])))

    swarm.estimator.measure_position = noted
    swarm.start()
    step = swarm._step

    def counted(t, dt):
        step(t, dt)
        steps[0] += 1
        steps[1] += dt

    swarm._step = counted
    gc.freeze()  # as `cfswarm virtual-swarm` does
    toc = swarm.crazyflies[0].log_service.toc
    names = {name for block in LOG_BLOCKS.values() for name, _ in block}
    print(
        json.dumps(
            {
                "uris": swarm.uris,
                "radios": [swarm.radios[k].broadcast_uri for k in range(radios)],
                "ids": [cf.radio_id for cf in swarm.crazyflies],
                "log_ids": {name: toc.ident(name) for name in names},
            }
        ),
        flush=True,
    )
    for line in sys.stdin:
        if line.strip() == "start":
            cpu0, wall0, steps0, simulated0 = time.process_time(), time.monotonic(), *steps
            recording.set()
        elif line.strip() == "stop":
            recording.clear()
            wall = time.monotonic() - wall0
            print(
                json.dumps(
                    {
                        "cpu": (time.process_time() - cpu0) / wall,
                        "steps_per_s": (steps[0] - steps0) / wall,
                        "pace": (steps[1] - simulated0) / wall,
                        "applied": applied,
                        "overruns": swarm.physics_overruns,
                    }
                ),
                flush=True,
            )
            break
    swarm.stop()


class Station:
    """The synthetic station: one socket per Crazyflie (its cflib link), broadcasts to each radio, a reader thread."""

    def __init__(self, lab: dict, radios: int):
        self.lab = lab
        self.socks = []
        for uri in lab["uris"]:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind(("127.0.0.1", 0))
            sock.connect(_address(uri))
            self.socks.append(sock)
        self.broadcast = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.broadcast.bind(("127.0.0.1", 0))
        self.radio_addresses = [_address(uri) for uri in lab["radios"]]
        self.groups = [[i for i in range(len(self.socks)) if i % radios == k] for k in range(radios)]
        self.sent: dict[int, float] = {}  # frame number -> send time of its first broadcast
        self.received = 0
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def start_logs(self) -> None:
        for sock in self.socks:
            for block, variables in LOG_BLOCKS.items():
                items = b"".join(struct.pack("<BH", kind, self.lab["log_ids"][name]) for name, kind in variables)
                sock.send(bytes((0x5D, 6, block)) + items)  # log control: CREATE_BLOCK_V2
                sock.send(bytes((0x5D, 8, block)) + struct.pack("<H", LOG_PERIOD_MS))  # START_BLOCK_V2

    def fly(self, seconds: float, mocap_hz: float) -> None:
        from cfswarm.deploy.radio.broadcast import encode_positions

        period, start = 1.0 / mocap_hz, time.monotonic()
        setpoint = bytes((0x7C,)) + struct.pack("<Bffff", 1, 0.0, 0.0, 0.0, 0.0)  # velocity world, hover in place
        frame = 0
        while (now := time.monotonic()) < start + seconds:
            x = (frame % FRAME_WRAP) / 1000.0
            self.sent[frame % FRAME_WRAP] = now
            for address, group in zip(self.radio_addresses, self.groups):
                entries = [(self.lab["ids"][i], (x, 0.5 * i, 0.0)) for i in group]
                for packet in encode_positions(entries):
                    self.broadcast.sendto(packet, address)
            if frame % SETPOINT_EVERY == 0:
                for sock in self.socks:
                    sock.send(setpoint)
            frame += 1
            time.sleep(max(0.0, start + frame * period - time.monotonic()))

    def _read(self) -> None:
        selector = selectors.DefaultSelector()
        for sock in self.socks:
            sock.setblocking(False)
            selector.register(sock, selectors.EVENT_READ)
        while not self._stop.is_set():
            for key, _ in selector.select(0.1):
                try:
                    while key.fileobj.recv(64):
                        self.received += 1
                except (BlockingIOError, ConnectionRefusedError):
                    pass

    def close(self) -> None:
        self._stop.set()
        self._reader.join(1.0)
        for sock in (*self.socks, self.broadcast):
            sock.close()


def _address(uri: str) -> tuple[str, int]:
    host, port = uri.removeprefix("udp://").rsplit(":", 1)
    return host, int(port)


def run(pythonpath: str | None, args) -> dict:
    """One lab process (from `pythonpath`'s cfswarm, or this tree's), driven for args.seconds after a second's warm-up."""
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    lab_process = subprocess.Popen(
        [sys.executable, __file__, "--serve", str(args.agents), str(args.radios)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=env,
        cwd=tempfile.gettempdir(),  # so that `cfswarm` is not found as ./cfswarm of this tree
    )
    try:
        lab = json.loads(lab_process.stdout.readline())
        station = Station(lab, args.radios)
        try:
            station.start_logs()
            station.fly(1.0, args.mocap_hz)  # warm-up: sessions open, log blocks running
            received0, started = station.received, time.monotonic()
            lab_process.stdin.write("start\n")
            lab_process.stdin.flush()
            station.fly(args.seconds, args.mocap_hz)
            lab_process.stdin.write("stop\n")
            lab_process.stdin.flush()
            result = json.loads(lab_process.stdout.readline())
            result["log_per_s"] = (station.received - received0) / (time.monotonic() - started)
            latencies = [
                1e3 * (t - station.sent[round(x * 1000.0)])
                for t, _index, x in result.pop("applied")
                if round(x * 1000.0) in station.sent
            ]
            result["latency_p50"], result["latency_p99"] = np.percentile(latencies, [50, 99])
            result["poses_per_s"] = len(latencies) / args.seconds / args.agents
        finally:
            station.close()
    finally:
        lab_process.wait(10)
    return result


def baseline_tree(ref: str, folder: Path) -> str:
    """`ref`'s files, laid out as the editable install maps them (setup.py FOLDERS): returns its PYTHONPATH."""
    tree = folder / "tree"
    tree.mkdir()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", ref], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    package = folder / "path" / "cfswarm"
    package.mkdir(parents=True)
    for entry in (tree / "cfswarm").iterdir():
        (package / entry.name).symlink_to(entry)
    for sub in SUBPACKAGES:
        (package / sub).symlink_to(tree / sub, target_is_directory=True)
    return str(folder / "path")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=49)
    parser.add_argument("--radios", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--mocap-hz", type=float, default=100.0)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--baseline", metavar="REF", help="a git commit to measure in the same run, alternating")
    parser.add_argument("--serve", nargs=2, type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve:
        serve(*args.serve)
        return
    print(f"{args.agents} Crazyflies on {args.radios} radios, {args.seconds:g} s per run; {os.cpu_count()} CPUs")
    print(
        f"{'tree':>12} {'load':>5} | {'lab CPU':>7} {'pace':>5} {'steps/s':>7} | {'pose ms p50/p99':>15} {'Hz':>4} | log/s"
    )
    results: dict[str, list[dict]] = {}
    with tempfile.TemporaryDirectory() as folder:
        trees = [("this tree", None)]
        if args.baseline:
            trees.insert(0, (args.baseline, baseline_tree(args.baseline, Path(folder))))
        for _ in range(args.rounds):
            for name, path in trees:
                load = os.getloadavg()[0]
                r = run(path, args)
                results.setdefault(name, []).append(r)
                print(
                    f"{name:>12} {load:5.1f} | {r['cpu']:7.0%} {r['pace']:5.2f} {r['steps_per_s']:7.0f} | "
                    f"{r['latency_p50']:6.1f} / {r['latency_p99']:6.1f} {r['poses_per_s']:4.0f} | {r['log_per_s']:.0f}",
                    flush=True,
                )
    if args.baseline:
        base, new = (float(np.median([r["cpu"] for r in results[name]])) for name in (args.baseline, "this tree"))
        print(f"lab CPU, median of the rounds: {args.baseline} {base:.0%}, this tree {new:.0%} ({base / new:.2f}x)")


if __name__ == "__main__":
    main()
