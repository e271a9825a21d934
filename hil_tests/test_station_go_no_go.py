"""The operator's go/no-go and keys, through the real commands: a passed preflight is shown and asked about
on a terminal (a pseudo-terminal here), `fly` without a terminal and without --yes refuses before
connecting, and the live view's keys land or cut one vehicle or all (docs/flight-operations.md §3, §5)."""

from __future__ import annotations

import contextlib
import os
import pty
import select
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from cfswarm.deploy.config import default_dry_run_config_path
from cfswarm.deploy.recording import topics
from cfswarm.deploy.recording.reader import FlightLog
from cfswarm.deploy.station.exit_codes import ExitCode
from cfswarm.deploy.station.replay import replay

pytestmark = pytest.mark.slow


@contextlib.contextmanager
def on_terminal(*args: str, cwd: Path | None = None) -> Iterator[tuple[subprocess.Popen, int]]:
    """`cfswarm ARGS` with a pseudo-terminal as stdin (stdout and stderr piped): it and the master fd; on exit
    the terminal is closed and a command still running is killed."""
    master, slave = pty.openpty()
    process = subprocess.Popen(
        [sys.executable, "-m", "cfswarm", *args],
        stdin=slave,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
    )
    os.close(slave)
    try:
        yield process, master
    finally:
        os.close(master)
        if process.poll() is None:
            process.kill()
            process.communicate()


def read_until(process: subprocess.Popen, marker: str, timeout_s: float = 90) -> str:
    """The command's stdout up to `marker` (read from the descriptor: the prompt ends without a newline)."""
    seen = b""
    deadline = time.monotonic() + timeout_s
    while marker.encode() not in seen:
        assert time.monotonic() < deadline, f"no {marker!r} in {seen.decode()!r}"
        ready, _, _ = select.select([process.stdout], [], [], 0.5)
        if ready:
            chunk = os.read(process.stdout.fileno(), 4096)
            assert chunk, f"the command ended before {marker!r}: {seen.decode()!r}"
            seen += chunk
    return seen.decode()


def test_fly_without_a_terminal_or_yes_refuses_before_connecting(tmp_path):
    refused = subprocess.run(
        [sys.executable, "-m", "cfswarm", "fly", str(default_dry_run_config_path())],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert refused.returncode == ExitCode.USAGE, refused.stdout + refused.stderr
    assert "no terminal on stdin to confirm the takeoff" in refused.stderr and "--yes" in refused.stderr
    assert "preflight" not in refused.stdout


def test_a_dry_run_on_a_terminal_shows_the_preflight_and_a_no_takes_nothing_off(tmp_path):
    log = tmp_path / "declined.mcap"
    with on_terminal("dry-run", "--no-view", "--log", str(log)) as (process, master):
        shown = read_until(process, "take off? [y/N] ")
        os.write(master, b"n\n")
        out, err = process.communicate(timeout=60)
    assert "preflight passed:" in shown and shown.count("[ok  ]") >= 15, shown
    assert process.returncode == ExitCode.PREFLIGHT_REFUSED, shown + out + err
    assert "the operator said no at the go/no-go: nothing took off" in out
    assert not log.exists()


def child_processes(pid: int) -> list[int]:
    """The processes `pid` started that are still its children (Linux's /proc)."""
    tasks = Path(f"/proc/{pid}/task")
    return [int(child) for task in tasks.iterdir() for child in (task / "children").read_text().split()]


def have_ended(pids: list[int], timeout_s: float = 10) -> bool:
    """Whether each of `pids` is gone or a zombie (exited, not yet reaped by whoever adopted it) within
    `timeout_s`: multiprocessing's resource tracker ends only once the command has (its pipe closes)."""

    def ended(pid: int) -> bool:
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except FileNotFoundError:
            return True
        return stat.rpartition(")")[2].split()[0] == "Z"

    deadline = time.monotonic() + timeout_s
    while not all(ended(pid) for pid in pids):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def test_a_stop_signal_at_the_question_takes_nothing_off_and_closes_everything(tmp_path):
    """The signal comes the moment the prompt is out: the race that left the command waiting for a line
    (docs/flight-operations.md §3.1; tests/test_go_no_go_question.py forces it for each stop signal)."""
    log = tmp_path / "interrupted.mcap"
    with on_terminal("dry-run", "--no-view", "--log", str(log)) as (process, master):
        read_until(process, "take off? [y/N] ")
        children = child_processes(process.pid)  # the virtual lab's and the mocap's worker processes
        process.send_signal(signal.SIGINT)
        out, err = process.communicate(timeout=30)  # the teardown takes about a second
    assert process.returncode == ExitCode.OPERATOR_ABORT, out + err
    assert "SIGINT before takeoff: nothing took off; links, mocap and virtual lab closed" in err, err
    assert "Traceback" not in err and "leaked" not in err, err  # the resource tracker names unlinked shared memory
    assert children and have_ended(children), children
    assert not log.exists()


def test_keys_on_the_terminal_land_one_vehicle_and_cut_another_and_the_named_log_replays(tmp_path):
    """The keys, and the flight's --name and --note: in the log's metadata and (the name) its default file name."""
    name, note = "hover test #1", "new props; cf2's arm repaired"
    command = ("dry-run", "--duration", "8", "--no-view", "--name", name, "--note", note)
    with on_terminal(*command, cwd=tmp_path) as (process, master):
        read_until(process, "take off? [y/N] ")
        time.sleep(1.5)  # a slow answer: the preflight runs again before takeoff (runner.PREFLIGHT_STALE_S)
        os.write(master, b"y\n")
        deadline = time.monotonic() + 90
        while not (logs := list((tmp_path / "logs").glob("*-hover-test-1.mcap"))):
            assert time.monotonic() < deadline and process.poll() is None, "the flight never started"
            time.sleep(0.05)
        (log,) = logs
        time.sleep(5.0)  # in the mission
        os.write(master, b"2l")  # land cf2
        time.sleep(0.5)
        os.write(master, b"3x")  # cut cf3's motors
        out, err = process.communicate(timeout=90)
    assert process.returncode == ExitCode.MOTORS_STOPPED, out + err
    assert "  cf1: landed (mission complete at" in out, out
    assert "  cf2: landed (aborted by the operator, every vehicle landed: operator: land at" in out, out
    assert "  cf3: stopped (motors stopped in the air: stop at" in out, out
    with FlightLog.open(log) as flight_log:
        events = [(m.data.name, m.data.message) for m in flight_log.messages([topics.EVENTS])]
        run = flight_log.run_info()
    assert (run.name, run.note) == (name, note)
    for expected in [
        ("keys", "key 2: cf2 selected"),
        ("keys", "key l: land cf2"),
        ("operator/cf2", "land"),
        ("keys", "key x: cut the motors of cf3"),
        ("operator/cf3", "stop"),
    ]:
        assert expected in events, events
    report = replay(log)  # the per-vehicle requests are replay inputs too
    assert report.identical, report.divergence


def test_a_name_of_two_lines_is_refused():
    refused = subprocess.run(
        [sys.executable, "-m", "cfswarm", "dry-run", "--name", "two\nlines"], capture_output=True, text=True, timeout=60
    )
    assert refused.returncode == ExitCode.USAGE and "argument --name" in refused.stderr
