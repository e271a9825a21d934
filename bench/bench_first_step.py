"""The first policy step of a flight, as the station planned it before and as it does now.

A flight's first mission step is its process's first step: it builds the process-level caches (the grid projector,
the classical controller's explore kernel) and is the first to call into BLAS and LAPACK, whose helper threads
start then; and every flight's first step wakes those helpers. The station now flies with BLAS on one thread and
runs one throwaway step before the go/no-go (`runner.one_blas_thread`, `runner.warm_up_policy`:
docs/flight-operations.md §8). Four sides (neither, each alone, both), each in a fresh process, alternating
`--repeats` times; each prints, for the station's pipeline at `--agents` (bench_loop's config, the configured
policy), step 0 and the median of the next steps: wall time, the planning thread's CPU, and the whole process's CPU
(the difference is the BLAS helper threads'). The machine is shared: note `uptime` beside the figures. Usage:
  python bench/bench_first_step.py [--agents 49] [--steps 6] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

SIDES = {  # name: (one BLAS thread, warm-up)
    "before": (False, False),
    "warm-up": (False, True),
    "1 BLAS": (True, False),
    "now": (True, True),
}


def measure(agents: int, steps: int, one_thread: bool, warm: bool) -> dict:
    """Per step: wall, thread CPU and process CPU in ms, of the pipeline the station builds; BLAS on one thread when
    `one_thread`, after the warm-up when `warm`."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from threadpoolctl import threadpool_limits

    from bench_loop import swarm_config
    from cfswarm.deploy.station import planner
    from cfswarm.deploy.station.loop import Seeds
    from cfswarm.deploy.station.runner import make_policy, warm_up_policy

    if one_thread:
        threadpool_limits(limits=1, user_api="blas")
    cfg = swarm_config(agents, 4.0)
    seeds = Seeds.from_mission_seed(cfg.mission.seed)
    warm_up_ms = None
    if warm:
        started = time.perf_counter()
        warm_up_policy(cfg, seeds)
        warm_up_ms = 1e3 * (time.perf_counter() - started)
    policy, environment = make_policy(cfg, seeds.policy)
    pipeline = planner.PolicyPipeline(cfg, policy, environment, seeds.sensor)
    rng = np.random.default_rng(0)
    positions = rng.uniform(-0.9, 0.9, (agents, 2))
    velocities = np.zeros((agents, 2))
    measured = np.ones(agents, dtype=bool)
    rows = []
    for step in range(steps):
        wall, thread, process = time.perf_counter(), time.thread_time(), time.process_time()
        plan = pipeline.plan(planner.StepInputs(step, step * 200_000_000, positions.copy(), measured, velocities))
        rows.append(
            (
                1e3 * (time.perf_counter() - wall),
                1e3 * (time.thread_time() - thread),
                1e3 * (time.process_time() - process),
            )
        )
        velocities = 0.05 * np.nan_to_num(plan.actions)
        positions = np.clip(positions + velocities, -0.95, 0.95)
    return {"rows": rows, "warm_up_ms": warm_up_ms}


def run_side(args: argparse.Namespace, side: str) -> dict:
    command = [sys.executable, str(Path(__file__).resolve()), "--agents", str(args.agents), "--steps", str(args.steps)]
    done = subprocess.run([*command, "--side", side], capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"a side failed:\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=49)
    parser.add_argument("--steps", type=int, default=6)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--side", choices=SIDES, help=argparse.SUPPRESS)  # one side, in this process, as JSON
    args = parser.parse_args()
    if args.side:
        print(json.dumps(measure(args.agents, args.steps, *SIDES[args.side])))
        return
    print(
        f"load {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} (1, 5 min), {os.cpu_count()} CPUs; {args.agents} agents; "
        f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}; fresh process per side, "
        f"{args.repeats} alternations"
    )
    results: dict[str, list[dict]] = {name: [] for name in SIDES}
    for _ in range(args.repeats):
        for name in SIDES:
            results[name].append(run_side(args, name))
    print(f"{'side':>9} | {'step 0 wall / thread / process CPU ms':>37} | {'later steps (median)':>22} | warm-up ms")
    medians = {}
    for name in SIDES:
        first = [[r["rows"][0][k] for r in results[name]] for k in range(3)]
        later = [[statistics.median(row[k] for row in r["rows"][1:]) for r in results[name]] for k in range(3)]
        medians[name] = [statistics.median(v) for v in first]
        warm_ups = [r["warm_up_ms"] for r in results[name] if r["warm_up_ms"] is not None]
        print(
            f"{name:>9} | {' / '.join(f'{statistics.median(v):7.1f}' for v in first):>37} | "
            f"{' / '.join(f'{statistics.median(v):5.1f}' for v in later):>22} | "
            + (f"{statistics.median(warm_ups):.0f}" if warm_ups else "-")
        )
    before = medians["before"]
    for name in list(SIDES)[1:]:
        print(
            f"step 0, before / {name}: "
            + ", ".join(
                f"{label} {b / n:.2f}x"
                for label, b, n in zip(("wall", "thread CPU", "process CPU"), before, medians[name])
            )
        )


if __name__ == "__main__":
    main()
