"""`cfswarm virtual-swarm` as a user runs it."""

from __future__ import annotations

import signal
import socket
import struct
import subprocess
import sys
import time

import pytest

from cfswarm.mocap.emulator import free_udp_port_range


def _ping(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.settimeout(1.0)
    s.connect(("127.0.0.1", port))
    try:
        s.send(struct.pack("<BBd", 0xFC, 0, 1.5))
        return s.recv(64) == struct.pack("<BBd", 0xF0, 0, 1.5)
    except OSError:
        return False
    finally:
        s.close()


def test_serves_count_crazyflies_prints_uris_and_stops_on_interrupt(as_a_background_job):
    base = free_udp_port_range(3)
    proc = subprocess.Popen(
        as_a_background_job(
            "virtual-swarm",
            "--count",
            "3",
            "--base-port",
            str(base),
            "--latency-ms",
            "5",
            "--faulty",
            "2",
            "--at",
            "0.5:1:outage=1",
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        lines = [proc.stdout.readline().strip() for _ in range(3)]
        assert lines == [f"cf{i + 1} udp://127.0.0.1:{base + i}" for i in range(3)]
        assert _ping(base) and _ping(base + 2)
        time.sleep(0.8)
        assert not _ping(base + 1)  # the scheduled outage
        assert _ping(base)
    finally:
        proc.send_signal(signal.SIGINT)  # inherited ignored: the command's own handler must still stop it
        out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert "cf2: " in err and "Traceback" not in err  # it closed the swarm and printed its counters


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP], ids=lambda s: s.name)
def test_a_service_manager_or_a_closed_terminal_stops_it_too(signum):
    proc = subprocess.Popen(
        [sys.executable, "-m", "cfswarm", "virtual-swarm", "--count", "1", "--base-port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout.readline().startswith("cf1 udp://127.0.0.1:")
    finally:
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert "cf1: " in err and "Traceback" not in err


def test_bad_fault_option_names_the_problem():
    proc = subprocess.run(
        [sys.executable, "-m", "cfswarm", "virtual-swarm", "--count", "1", "--base-port", "0", "--fault", "latency=5"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 2
    assert "key one of" in proc.stderr and "uplink_latency_ms" in proc.stderr
