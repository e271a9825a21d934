"""The [distribution] section: defaults in-process, zenoh needs a key file, endpoints that would expose the
flight are refused naming the key; the agent command refuses what it cannot fly (docs/distribution.md §1, §5)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from cfswarm.deploy.config import ConfigError, default_dry_run_config_path, loads_config


def config(section: str) -> str:
    return default_dry_run_config_path().read_text() + "\n[distribution]\n" + section


def test_the_default_is_in_process():
    cfg = loads_config(default_dry_run_config_path().read_text())
    assert cfg.distribution.mode == "in-process"


def test_zenoh_without_a_key_file_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="distribution.key_file"):
        loads_config(config('mode = "zenoh"\n'), base_dir=tmp_path)


@pytest.mark.parametrize(
    "key, value",
    [
        ("station", "tcp/0.0.0.0:7450"),
        ("listen", "tcp/[::]:0"),
        ("station", "udp/127.0.0.1:7450"),
        ("listen", "tcp/lab-pc:7450"),
    ],
)
def test_unsafe_endpoints_are_refused_naming_the_key(tmp_path, key, value):
    with pytest.raises(ConfigError, match=f"distribution.{key}"):
        loads_config(config(f'mode = "zenoh"\nkey_file = "k"\n{key} = "{value}"\n'), base_dir=tmp_path)


def test_a_relative_key_file_is_beside_the_config(tmp_path):
    cfg = loads_config(config('mode = "zenoh"\nkey_file = "flight.key"\n'), base_dir=tmp_path)
    assert cfg.distribution.key_file == str(tmp_path / "flight.key")


def cfswarm(*args) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cfswarm", *map(str, args)], capture_output=True, text=True, timeout=60
    )


def test_the_agent_command_refuses_an_in_process_config_an_unknown_name_and_a_missing_key(tmp_path):
    plain = tmp_path / "plain.toml"
    plain.write_text(default_dry_run_config_path().read_text())
    refused = cfswarm("agent", plain, "--name", "cf1")
    assert refused.returncode == 2 and "mode = 'zenoh'" in refused.stderr, refused.stderr
    refused = cfswarm("agent", plain, "--name", "cf9")
    assert refused.returncode == 2 and "cf9" in refused.stderr and "cf1, cf2, cf3" in refused.stderr
    refused = cfswarm("agent", plain, "--name", "cf1", "--name", "cf1")
    assert refused.returncode == 2 and "name each vehicle once" in refused.stderr, refused.stderr
    distributed = tmp_path / "distributed.toml"
    distributed.write_text(config('mode = "zenoh"\nkey_file = "missing.key"\n'))
    refused = cfswarm("agent", distributed, "--name", "cf1")
    assert refused.returncode == 2 and "missing.key" in refused.stderr and "Traceback" not in refused.stderr


@pytest.mark.parametrize(
    "body",
    [
        b"not json",
        b"[1, 2]",
        b'{"step": "x", "t_ns": 1}',
        b'{"step": 1, "t_ns": 1, "targets": [1, 2, 3]}',
        b'{"step": 1, "t_ns": 1, "positions": [[0, 0]]}',
    ],
)
def test_a_malformed_step_broadcast_is_a_protocol_error(body):
    from cfswarm.deploy.agent.protocol import ProtocolError, StepBroadcast

    with pytest.raises(ProtocolError):
        StepBroadcast.decode(body, 3)


@pytest.mark.parametrize(
    "body",
    [
        b"{}",
        b'{"step": 1, "agent": 0, "action": [1], "state": "", "rounds": [], "fresh": false}',
        b'{"step": 1, "agent": 0, "action": [1, 2], "state": "!!", "rounds": [], "fresh": false}',
        b'{"step": 1, "agent": 0, "action": [1, 2], "state": "", "rounds": [{"step": 2, '
        b'"round": 0, "agent": 0, "heard": [], "excluded": []}], "fresh": false}',
    ],
)
def test_a_malformed_agent_reply_is_a_protocol_error(body):
    from cfswarm.deploy.agent.protocol import AgentReply, ProtocolError

    with pytest.raises(ProtocolError):
        AgentReply.decode(body)
