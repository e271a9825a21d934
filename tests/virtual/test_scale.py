"""Ten virtual Crazyflies under the issue's load through unmodified cflib, one client process.

Per Crazyflie: extpose at 100 Hz, velocity setpoints at 50 Hz (hovering in place), one 100 Hz log
block, plus cflib's own 10 Hz ping. Nothing may stall, every request must get its reply, and the
swarm's loop thread must stay well under one core. (The 60 s version: bench/bench_virtual.py.)
"""

from __future__ import annotations

import threading
import time

import pytest
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.log import LogConfig
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

from cfswarm.deploy.virtual import VirtualSwarm

COUNT = 10
SECONDS = 8.0


def _thread_cpu_seconds(native_id: int) -> float:
    import os

    with open(f"/proc/self/task/{native_id}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@pytest.mark.slow
def test_ten_crazyflies_streaming_in_parallel(tmp_path):
    with VirtualSwarm(count=COUNT, base_port=0) as swarm:
        links = [SyncCrazyflie(uri, cf=Crazyflie(rw_cache=str(tmp_path))) for uri in swarm.uris]
        openers = [threading.Thread(target=lambda s=s: (s.open_link(), s.wait_for_params())) for s in links]
        for t in openers:
            t.start()
        for t in openers:
            t.join(60)
        assert all(s.is_params_updated() for s in links), "a connection stalled"
        counts = [0] * COUNT
        for i, scf in enumerate(links):
            config = LogConfig(f"pose{i}", 10)
            for name in ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "pm.vbat", "supervisor.info"):
                config.add_variable(name)
            config.data_received_cb.add_callback(lambda ts, data, conf, i=i: counts.__setitem__(i, counts[i] + 1))
            scf.cf.log.add_config(config)
            config.start()
        stop = threading.Event()

        def stream():
            tick = 0
            next_t = time.perf_counter()
            while not stop.is_set():
                for vcf, scf in zip(swarm.crazyflies, links):
                    scf.cf.extpos.send_extpose(*vcf.true_position, *vcf.true_quaternion)
                    if tick % 2 == 0:
                        scf.cf.commander.send_velocity_world_setpoint(0.0, 0.0, 0.0, 0.0)
                tick += 1
                next_t += 0.01
                time.sleep(max(0.0, next_t - time.perf_counter()))

        streamer = threading.Thread(target=stream, daemon=True)
        streamer.start()
        time.sleep(1.0)
        loop_id = swarm._thread.native_id
        cpu0, wall0, counts0 = _thread_cpu_seconds(loop_id), time.monotonic(), list(counts)
        time.sleep(SECONDS)
        cpu1, wall1, counts1 = _thread_cpu_seconds(loop_id), time.monotonic(), list(counts)
        # Request/reply still flows on every link after the load.
        for i, scf in enumerate(links):
            scf.cf.param.set_value("led.bitmask", i)
        assert swarm.wait_until(lambda: all(v.params.get("led.bitmask") == i
                                            for i, v in enumerate(swarm.crazyflies)), 5.0)
        stop.set()
        streamer.join(2)
        for scf in links:
            scf.close_link()
    rates = [(b - a) / (wall1 - wall0) for a, b in zip(counts0, counts1)]
    # 100 Hz nominal (bench/bench_virtual.py: 95-99 Hz); here the client, the swarm and the other test
    # worker share two cores and one GIL, so only a stall (not a slowdown) fails this.
    assert min(rates) > 40, rates
    assert (cpu1 - cpu0) / (wall1 - wall0) < 0.8
    assert swarm.loop_errors == 0
    assert all(v.stats.garbled == 0 and v.stats.dropped == 0 for v in swarm.crazyflies)
