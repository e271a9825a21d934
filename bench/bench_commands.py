"""What all-vehicle commands cost a radio: unicast against broadcast (docs/radio-model.md §11).

N virtual Crazyflies on K shared virtual radios (Crazyradio 2.0 inline budgets), each flown by a real cflib link in
its radio's worker process (10 Hz pose telemetry, so the links can confirm their manoeuvres; the mocap's positions
as packed broadcasts at 50 Hz); the station's own SetpointStreamer
sends the commands, once per link (unicast) and once with `[radio.commands] mode = "broadcast"` (RadioCommands, the
given repeats and interval), in the same run on the same swarm:

- takeoff of every Crazyflie, then its landing, then a stop of every motor: the packets each command put on the radios
  in its window (the notify-setpoint-stop p7/c1, the high-level command p8, the stop setpoint p7/c0), unicast
  repeats the links sent while confirming included, and the high-level status replies the Crazyflies queued for
  their downlinks (the firmware answers every p8 packet, a broadcast's repeats too);
- the e-stop keep-alive (p9/c1) per second, the watchdog armed, while the station beats every 0.25 s.

Counted at the virtual radios (broadcasts, by port) and at the virtual Crazyflies (unicast packets served, by port),
per radio, and the busy time of the radios in each window (every other traffic included: telemetry, pings). The
machine is shared: note `uptime` beside the figures. Usage:
  python bench/bench_commands.py [--agents 49] [--radios 3] [--repeats 15] [--interval-ms 1]
"""

from __future__ import annotations

import argparse
import collections
import os
import tempfile
import threading
import time
from pathlib import Path

from cfswarm.deploy.config import RadioConfig, VehicleConfig
from cfswarm.deploy.radio.broadcast import CommandRepeat, RadioCommands, UdpBroadcaster, encode_positions
from cfswarm.deploy.radio.factory import VehicleSwarm
from cfswarm.deploy.radio.crazyradio import profile_for
from cfswarm.deploy.station.streaming import Setpoint, SetpointKind, SetpointStreamer
from cfswarm.deploy.virtual import VirtualSwarm

COMMAND_PORTS = {(7, 1): "notify", (8, 0): "high-level", (7, 0): "stop setpoint", (9, 1): "keep-alive"}
HEIGHT_M, TAKEOFF_S, LAND_S = 0.5, 1.5, 2.5  # a gentle landing: a hard one can tumble a virtual Crazyflie


class PortCounts:
    """Broadcasts per radio and (port, channel), and the high-level replies on each radio's downlink, by wrapping the
    virtual radios' entry points (bench-only instrumentation)."""

    def __init__(self, radios):
        self.broadcasts = {radio.name: collections.Counter() for radio in radios}
        self.replies = collections.Counter()
        self._lock = threading.Lock()
        for radio in radios:
            self._wrap(radio)

    def _wrap(self, radio) -> None:
        broadcast, downlink = radio.broadcast, radio.downlink

        def counted_broadcast(data, now, _radio=radio.name):
            with self._lock:
                self.broadcasts[_radio][(data[0] >> 4, data[0] & 3)] += 1
            broadcast(data, now)

        def counted_downlink(crazyflie, data, address, now, _radio=radio.name):
            if data and data[0] >> 4 == 8:
                with self._lock:
                    self.replies[_radio] += 1
            downlink(crazyflie, data, address, now)

        radio.broadcast, radio.downlink = counted_broadcast, counted_downlink


def snapshot(swarm: VirtualSwarm, counts: PortCounts, members: dict[str, list[int]]) -> dict:
    """Per radio: unicast packets served by port, broadcasts by port, high-level replies, busy seconds."""
    busy = {s["radio"]: s["busy_s"] for s in swarm.radio_stats()}
    out = {}
    for radio, ks in members.items():
        unicast = collections.Counter()
        for k in ks:
            for key in COMMAND_PORTS:
                unicast[key] += swarm.crazyflies[k].stats.counts[key]
        out[radio] = {
            "unicast": unicast,
            "broadcast": collections.Counter(counts.broadcasts[radio]),
            "replies": counts.replies[radio],
            "busy_s": busy[radio],
        }
    return out


def delta(after: dict, before: dict, ports) -> dict:
    """Per radio: the window's unicast and broadcast packets on `ports`, replies, busy ms."""
    rows = {}
    for radio in after:
        a, b = after[radio], before[radio]
        rows[radio] = (
            sum(a["unicast"][p] - b["unicast"][p] for p in ports),
            sum(a["broadcast"][p] - b["broadcast"][p] for p in ports),
            a["replies"] - b["replies"],
            1e3 * (a["busy_s"] - b["busy_s"]),
        )
    return rows


class Mocap:
    """Each Crazyflie's true position as packed broadcasts at 50 Hz, as the pose forwarder would send the mocap's:
    without it the onboard estimates drift, and a landing planned from one ends in the air and drops the vehicle."""

    def __init__(self, swarm: VirtualSwarm, broadcasters, members: dict[str, list[int]], ids: list[int]):
        self._swarm, self._broadcasters, self._members, self._ids = swarm, broadcasters, members, ids
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        crazyflies = self._swarm.crazyflies
        while not self._stop.wait(0.02):
            for radio, ks in self._members.items():
                entries = [(self._ids[k], crazyflies[k].true_position) for k in ks]
                self._broadcasters[radio].send(encode_positions(entries))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


class Heartbeat:
    """The station's keep-alive tick: every 0.25 s the streamer says the station is alive (deploy/station/loop.py)."""

    def __init__(self):
        self.streamer: SetpointStreamer | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.25):
            if self.streamer is not None:
                self.streamer.send([], keep_alive=True)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


def run_mode(mode: str, streamer: SetpointStreamer, swarm, counts, members, n: int) -> dict:
    """One pass: keep-alive for 2 s, then takeoff, land, stop of every Crazyflie; the packets of each window."""
    results = {}
    time.sleep(0.5)  # the first heartbeats are out
    before = snapshot(swarm, counts, members)
    time.sleep(2.0)
    after = snapshot(swarm, counts, members)
    results["keep-alive /s"] = {r: tuple(v / 2.0 for v in row) for r, row in delta(after, before, [(9, 1)]).items()}
    manoeuvres = [  # each with its window: the manoeuvre flown, the links' 2 s confirmation window, the repeats
        (
            "takeoff",
            [Setpoint(k, SetpointKind.TAKEOFF, height_m=HEIGHT_M, duration_s=TAKEOFF_S) for k in range(n)],
            3.0,
        ),
        ("land", [Setpoint(k, SetpointKind.LAND, duration_s=LAND_S) for k in range(n)], LAND_S + 1.0),
        ("stop", [Setpoint(k, SetpointKind.STOP) for k in range(n)], 1.0),
    ]
    for name, setpoints, window_s in manoeuvres:
        before = snapshot(swarm, counts, members)
        problems = streamer.send(setpoints, keep_alive=False)
        if problems:
            print(f"  {mode} {name}: {problems[:3]}")
        time.sleep(window_s)
        after = snapshot(swarm, counts, members)
        results[name] = delta(after, before, [(7, 1), (8, 0), (7, 0)])
        heights = [cf.true_position[2] for cf in swarm.crazyflies]
        why = collections.Counter(
            cf.supervisor.lock_reason or "crashed" for cf in swarm.crazyflies if cf.supervisor.crashed or cf.is_locked
        )
        print(f"  {mode} {name}: {sum(h > 0.3 for h in heights)} of {n} in the air; crashed or locked: {dict(why)}")
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--agents", type=int, default=49)
    parser.add_argument("--radios", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--interval-ms", type=float, default=1.0)
    args = parser.parse_args()
    print(f"uptime: {os.getloadavg()[0]:.1f} (1-min load), {os.cpu_count()} CPUs")
    n, k = args.agents, args.radios
    radios = [f"radio://{i % k}/80/2M" for i in range(n)]
    members = {radio: [i for i in range(n) if radios[i] == radio] for radio in dict.fromkeys(radios)}
    ids = [i // k + 1 for i in range(n)]
    profile = profile_for(RadioConfig(dongle="crazyradio2-inline"))
    with (
        tempfile.TemporaryDirectory() as toc,
        VirtualSwarm(count=n, base_port=0, radios=radios, radio_profile=profile, radio_ids=ids) as swarm,
    ):
        counts = PortCounts(swarm.radios)
        vehicles = [
            VehicleConfig(f"cf{i + 1}", uri, f"cf{i + 1}", radio=radios[i], radio_id=ids[i])
            for i, uri in enumerate(swarm.uris)
        ]
        started = time.monotonic()
        # the links in one worker process per radio, as a flight runs them (docs/radio-model.md §9)
        with VehicleSwarm(vehicles, Path(toc), estop_watchdog=True, telemetry_hz=10.0, workers="per-radio") as links:
            links.connect_all(60.0)
            print(f"{n} cflib links connected in {time.monotonic() - started:.1f} s; {k} radios")
            broadcasters = {radio: UdpBroadcaster(radio, uri) for radio, uri in swarm.broadcast_uris.items()}
            commands = RadioCommands(
                members, broadcasters, CommandRepeat(args.repeats, args.interval_ms / 1e3), keep_alive=True
            )
            mocap = Mocap(swarm, broadcasters, members, ids)
            heartbeat = Heartbeat()
            try:
                heartbeat.streamer = SetpointStreamer(links.links)
                unicast = run_mode("unicast", heartbeat.streamer, swarm, counts, members, n)
                heartbeat.streamer = SetpointStreamer(links.links, commands)
                time.sleep(1.5)  # the links' keepers go quiet 1 s after their last heartbeat
                broadcast = run_mode("broadcast", heartbeat.streamer, swarm, counts, members, n)
            finally:
                heartbeat.close()
                mocap.close()
                commands.close()
                for broadcaster in broadcasters.values():
                    broadcaster.close()
    print(
        f"\nall-vehicle commands, {n} Crazyflies on {k} radios ({', '.join(str(len(m)) for m in members.values())}), "
        f"broadcast {args.repeats}x {args.interval_ms:g} ms; per radio, the mean of the radios (worst in brackets)"
    )
    print(f"{'command':<14} {'mode':<10} {'unicast pk':>12} {'broadcast pk':>13} {'radio pk':>13} {'HL replies':>11}")
    for name in ("takeoff", "land", "stop", "keep-alive /s"):
        for mode, results in (("unicast", unicast), ("broadcast", broadcast)):
            rows = list(results[name].values())
            total = [u + b for u, b, _r, _busy in rows]
            unicast_pk, broadcast_pk, replies = (sum(row[i] for row in rows) / len(rows) for i in range(3))
            print(
                f"{name:<14} {mode:<10} {unicast_pk:>12.1f} {broadcast_pk:>13.1f} "
                f"{sum(total) / len(total):>7.1f} ({max(total):.0f}) {replies:>11.1f}"
            )
    ratio = {
        name: sum(u + b for u, b, _r, _x in unicast[name].values())
        / max(1e-9, sum(u + b for u, b, _r, _x in broadcast[name].values()))
        for name in unicast
    }
    print("unicast / broadcast packets: " + ", ".join(f"{name} {value:.1f}x" for name, value in ratio.items()))


if __name__ == "__main__":
    main()
