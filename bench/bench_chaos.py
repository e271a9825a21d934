"""The fault campaign, long (issue 12): dry-run flights back to back under seeded fault schedules
(deploy/fault_campaign.py) until the flights add up to --minutes of flight, every other one cut by
a real SIGTERM at a random moment; each checked as hil_tests/test_chaos.py checks its two.

Figures printed: per flight its seed, exit status, flight seconds, faults applied and problems found; then
the faults of each kind applied and survived (applied in a flight whose every check held), messages
written and lost (the recorder's drop and error counters), logs complete / recovered / replayed
bit-identically, the exit statuses, and the machine's load before and after (the flights run in real time,
so a loaded machine changes what the faults do, not whether the checks must hold).

Usage: python bench/bench_chaos.py [--minutes 30] [--mission-s 60] [--faults-per-s 0.5] [--first-seed 100]
"""

from __future__ import annotations

import argparse
import collections
import os
import tempfile
import time
from pathlib import Path

from cfswarm.deploy.fault_campaign import run_campaign
from cfswarm.deploy.station.exit_codes import ExitCode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=30.0, help="total flight time to reach (default 30)")
    parser.add_argument("--mission-s", type=float, default=60.0, help="mission length of each flight (default 60)")
    parser.add_argument("--faults-per-s", type=float, default=0.5, help="mean rate of the random faults")
    parser.add_argument("--first-seed", type=int, default=100)
    parser.add_argument("--keep", type=Path, default=None, help="keep the logs and reports in this folder")
    args = parser.parse_args()

    load_before = os.getloadavg()
    applied: collections.Counter = collections.Counter()
    survived: collections.Counter = collections.Counter()
    exits: collections.Counter = collections.Counter()
    totals = collections.Counter()
    flown_s = 0.0
    started = time.monotonic()
    with tempfile.TemporaryDirectory() as scratch:
        folder = args.keep or Path(scratch)
        seed = args.first_seed
        print(f"{'seed':>5} {'sigterm':>8} {'exit':>4} {'flight s':>8} {'faults':>6}  problems")
        while flown_s < args.minutes * 60:
            sigterm = seed % 2 == 1
            run = run_campaign(
                seed,
                args.mission_s,
                folder,
                sigterm=sigterm,
                faults_per_s=args.faults_per_s,
                every_kind=False,
                timeout_s=args.mission_s + 240,
            )
            flown_s += run.flight_s
            applied.update(run.applied)
            if not run.problems:
                survived.update(run.applied)
            exits[run.exit_code] += 1
            totals["flights"] += 1
            totals["ok"] += not run.problems
            totals["written"] += run.recorder.get("written", 0)
            totals["dropped"] += run.recorder.get("dropped", 0)
            totals["errors"] += run.recorder.get("errors", 0)
            totals["complete"] += run.log_complete
            totals["recovered"] += run.recovered
            totals["identical"] += run.replay_identical
            totals["sigterm in flight"] += run.sigterm_in_flight
            totals["worker restarts"] += run.worker_restarts
            term = f"{run.sigterm_at_s:.1f}" if run.sigterm_at_s is not None else "-"
            print(
                f"{seed:>5} {term:>8} {run.exit_code:>4} {run.flight_s:>8.1f} {sum(run.applied.values()):>6}  "
                f"{'; '.join(run.problems) or 'none'}",
                flush=True,
            )
            # what stopped, lost or failed to land a vehicle
            if run.exit_code in (ExitCode.LINK_LOST, ExitCode.MOTORS_STOPPED, ExitCode.NOT_LANDED):
                for line in run.outcome.values():
                    print(f"{'':>30}{line}")
            seed += 1
    load_after = os.getloadavg()
    print(
        f"\n{totals['flights']} flights, {flown_s / 60:.1f} min of flight in {(time.monotonic() - started) / 60:.1f} "
        f"min; every check held in {totals['ok']}"
    )
    print("faults applied / survived:")
    for kind in sorted(applied):
        print(f"  {kind:<18} {applied[kind]:>5} / {survived[kind]}")
    print(
        f"mocap workers killed {applied['mocap worker kill']}, replaced by the station's watcher "
        f"{totals['worker restarts']}"
    )
    print(f"messages: {totals['written']} written, {totals['dropped']} dropped, {totals['errors']} errors")
    print(
        f"logs: {totals['complete']} complete, {totals['recovered']} recovered, {totals['identical']} replayed "
        f"bit-identically; SIGTERM in flight {totals['sigterm in flight']}"
    )
    print(
        "exit statuses: "
        + ", ".join(
            f"{code} {ExitCode(code).name.lower() if code in ExitCode._value2member_map_ else '?'} x{n}"
            for code, n in sorted(exits.items())
        )
    )
    print(
        f"load average (1/5/15 min): before {load_before[0]:.1f}/{load_before[1]:.1f}/{load_before[2]:.1f}, "
        f"after {load_after[0]:.1f}/{load_after[1]:.1f}/{load_after[2]:.1f} on {os.cpu_count()} CPUs"
    )


if __name__ == "__main__":
    main()
