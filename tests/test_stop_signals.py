"""The commands that serve until stopped end on every stop signal, exit 0, however they were started
(docs/flight-operations.md §7)."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest

from cfswarm.mocap.emulator import EmulatorConfig


def _mocap_emulator() -> list[str]:
    ports = EmulatorConfig.on_free_ports()
    return [
        "mocap-emulator",
        "--body",
        "cf1=0,0,0",
        "--command-port",
        str(ports.command_port),
        "--data-port",
        str(ports.data_port),
    ]


# a server's command line, and how the line it prints once it serves begins
SERVERS = {
    "mocap-emulator": (_mocap_emulator, "NatNet"),
    "mavlink-emulator": (lambda: ["mavlink-emulator", "--count", "1", "--base-port", "0"], "system 1: "),
}


def _stop(proc: subprocess.Popen, ready: str, signum: int) -> tuple[str, str]:
    try:
        first = proc.stdout.readline()
        assert first.startswith(ready), first
    finally:
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=10)
    return first + out, err


@pytest.mark.parametrize("server", SERVERS)
def test_sigint_stops_a_server_started_as_a_background_job(server, as_a_background_job):
    argv, ready = SERVERS[server]
    proc = subprocess.Popen(as_a_background_job(*argv()), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, err = _stop(proc, ready, signal.SIGINT)  # inherited ignored: the command's own handler must still stop it
    assert proc.returncode == 0, err
    assert "Traceback" not in err


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP], ids=lambda s: s.name)
@pytest.mark.parametrize("server", SERVERS)
def test_a_service_manager_or_a_closed_terminal_stops_a_server(server, signum):
    argv, ready = SERVERS[server]
    proc = subprocess.Popen(
        [sys.executable, "-m", "cfswarm", *argv()], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    _, err = _stop(proc, ready, signum)
    assert proc.returncode == 0, err
    assert "Traceback" not in err
