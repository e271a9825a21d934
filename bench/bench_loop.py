"""The ground-station loop through the real stack: latency and replay speed.

For N virtual Crazyflies (real cflib over udp://, NatNet emulator read by the real libmotioncapture
client), one short mission is flown with the recorder off and one with it on, and for every streaming
tick of the mission the latency is taken from the mocap frame's receipt (stamped in the mocap worker
when libmotioncapture returned it) to the moment the tick's last setpoint datagram was handed to its
link (the tick's streaming stage returned). The policy side (sensor, GP nodes, observation, policy) runs
on a worker: its time from a step's start tick to its apply tick is reported apart, with how many of
the mission's steps ran (a step that overruns its period delays the next).

Replay speed: the recorded 3-agent flight is replayed with --verify's comparisons, log seconds per wall
second (reading the log included, start-up excluded).

Figures are from a shared 2-core machine: noisy; compare the on/off ratios rather than absolute values.
Usage: python bench/bench_loop.py [--agents 3 10 30] [--mission-s 4]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # hil_tests.virtual_flight, from a clone

from cfswarm.deploy.config import VehicleConfig, default_dry_run_config_path, load_config  # noqa: E402
from cfswarm.deploy.station.exit_codes import ExitCode  # noqa: E402
from cfswarm.deploy.station.replay import replay  # noqa: E402
from cfswarm.deploy.station.streaming import SetpointKind  # noqa: E402
from hil_tests.virtual_flight import fly_virtual  # noqa: E402


def swarm_config(agents: int, mission_s: float):
    """The dry-run mission with `agents` vehicles, on a workspace large enough to place them."""
    cfg = load_config(default_dry_run_config_path())
    half = max(cfg.workspace.half_size_m, 0.6 * np.sqrt(agents))
    vehicles = tuple(VehicleConfig(f"cf{i + 1}", f"udp://127.0.0.1:{19850 + i}", f"cf{i + 1}") for i in range(agents))
    scale = half / cfg.workspace.half_size_m
    mission = dataclasses.replace(
        cfg.mission,
        duration_s=mission_s,
        takeoff_duration_s=1.0,
        land_duration_s=2.5,  # the shipped configs' gentle landing (docs/lab-path.md §6.1, §6.2)
        targets=tuple(
            dataclasses.replace(t, position_m=tuple(scale * v for v in t.position_m)) for t in cfg.mission.targets
        ),
        obstacles=tuple(
            dataclasses.replace(o, position_m=tuple(scale * v for v in o.position_m)) for o in cfg.mission.obstacles
        ),
    )
    safety = dataclasses.replace(
        cfg.safety, geofence_min_m=(-half - 0.3, -half - 0.3, 0.0), geofence_max_m=(half + 0.3, half + 0.3, 1.8)
    )
    workspace = dataclasses.replace(cfg.workspace, half_size_m=half)
    return dataclasses.replace(cfg, vehicles=vehicles, mission=mission, safety=safety, workspace=workspace)


def fly_once(cfg, record: bool, log_path: Path | None, toc_cache: Path) -> dict:
    stream_ms, plan_ms = [], []

    def measure(_lab, output) -> None:
        # Called right after the tick's streaming stage. A tick's t_ns is its frame's receipt time.
        done_ns = time.monotonic_ns()
        if any(s.kind is SetpointKind.VELOCITY for s in output.setpoints):
            stream_ms.append((done_ns - output.t_ns) / 1e6)
        if output.policy_step is not None:
            plan_ms.append((output.t_ns - output.policy_step.started_ns) / 1e6)

    summary, _ = fly_virtual(cfg, toc_cache, log_path, on_tick=measure, mode="bench", record=record)
    if not summary.preflight.passed:
        raise RuntimeError(f"preflight failed: {summary.preflight.failures()}")
    return {
        "p50": np.percentile(stream_ms, 50),
        "p99": np.percentile(stream_ms, 99),
        "plan_p50": np.percentile(plan_ms, 50),
        "plan_p99": np.percentile(plan_ms, 99),
        "ticks": len(stream_ms),
        "steps": f"{summary.policy_steps}/{cfg.policy_steps}",
        # On a starved machine the mocap can stall past safety.mocap_stale_s: those agents land early.
        "early": sum(vehicle.code is not ExitCode.COMPLETED for vehicle in summary.outcome.vehicles),
        "dropped": 0 if summary.recorder_stats is None else summary.recorder_stats.dropped,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[3, 10, 30])
    parser.add_argument("--mission-s", type=float, default=4.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        toc_cache = folder / "toc"
        print(
            "loop latency, mocap frame receipt -> last setpoint handed to its link, streaming ticks of the mission (ms)"
        )
        print(
            f"{'agents':>6} {'recorder':>8} {'p50':>7} {'p99':>7} {'ticks':>6} | policy step start->apply "
            f"{'p50':>7} {'p99':>7} {'steps run':>9}"
        )
        logs = {}
        for agents in args.agents:
            cfg = swarm_config(agents, args.mission_s)
            results = {}
            for record in (False, True):
                logs[agents] = folder / f"loop_{agents}.mcap"
                r = results[record] = fly_once(cfg, record, logs[agents] if record else None, toc_cache)
                print(
                    f"{agents:>6} {'on' if record else 'off':>8} {r['p50']:7.2f} {r['p99']:7.2f} {r['ticks']:>6} | "
                    f"{'':>24} {r['plan_p50']:7.1f} {r['plan_p99']:7.1f} {r['steps']:>9}"
                    + (f"  ({r['dropped']} messages dropped)" if record and r["dropped"] else "")
                    + (f"  ({r['early']} agents left the mission early)" if r["early"] else "")
                )
            print(
                f"{agents:>6} {'on/off':>8} {results[True]['p50'] / results[False]['p50']:7.2f} "
                f"{results[True]['p99'] / results[False]['p99']:7.2f}  (goal < 1.1)"
            )
        report = replay(logs[min(args.agents)])
        print(
            f"replay of the {min(args.agents)}-agent flight: {report.log_span_s:.1f} s of log in {report.wall_s:.2f} s "
            f"= {report.speed:.1f}x real time (goal >= 20x), bit-identical: {report.identical}"
        )


if __name__ == "__main__":
    main()
