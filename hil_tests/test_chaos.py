"""The fault campaign, short (issue 12): a dry-run mission under a seeded schedule of every fault the virtual
lab can inject, once to its end and once cut by a real SIGTERM; after each, every vehicle is down and the
station said how and why, the log is complete and replays bit-exactly, the recorder dropped nothing, and no
process or shared-memory segment of the flight is left. The long version is bench/bench_chaos.py."""

from __future__ import annotations

import sys

import pytest

from cfswarm.deploy.fault_campaign import FaultKind, make_schedule, run_campaign
from cfswarm.deploy.station.exit_codes import ExitCode

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the campaign reads /proc")

# Every way a flight may end under faults, none of them a crash or a station error.
SAFE_ENDS = {
    ExitCode.COMPLETED,
    ExitCode.LANDED_EARLY,
    ExitCode.LINK_LOST,
    ExitCode.MOTORS_STOPPED,
    ExitCode.POLICY_FAILED,
    ExitCode.OPERATOR_ABORT,
    ExitCode.NOT_LANDED,
}


def test_the_schedule_is_seeded_and_holds_every_kind():
    schedule = make_schedule(7, 8.0, ["cf1", "cf2", "cf3"])
    assert schedule == make_schedule(7, 8.0, ["cf1", "cf2", "cf3"])
    assert schedule != make_schedule(8, 8.0, ["cf1", "cf2", "cf3"])
    assert {f.kind for f in schedule} == set(FaultKind)
    assert all(0 <= f.t_s < 8.0 for f in schedule) and [f.t_s for f in schedule] == sorted(f.t_s for f in schedule)
    for a in schedule:  # never two faults of one kind on one vehicle at once
        assert not any(
            b is not a and b.kind is a.kind and b.vehicle == a.vehicle and a.t_s <= b.t_s < a.t_s + a.duration_s
            for b in schedule
        )


@pytest.mark.parametrize("seed, sigterm", [(1, False), (3, True)], ids=["to-the-end", "sigterm"])
def test_a_flight_under_faults_ends_safely_and_its_log_holds_all_of_it(tmp_path, seed, sigterm):
    run = run_campaign(seed, duration_s=8.0, workdir=tmp_path, sigterm=sigterm)
    assert not run.problems, "\n".join(run.problems) + "\n" + run.output[-4000:]
    assert ExitCode(run.exit_code) in SAFE_ENDS
    assert sum(run.applied.values()) >= 3, run.applied
    assert run.log_complete and run.replay_identical
    assert run.recorder["dropped"] == 0 and run.recorder["written"] > 0
    assert set(run.outcome) == {"cf1", "cf2", "cf3"}
