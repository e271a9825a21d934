"""The expected load of a configuration's radios (docs/radio-model.md §7) and `cfswarm check` refusing a
configuration a radio cannot carry, with the fix."""

from __future__ import annotations

import dataclasses
import time
import tomllib
from pathlib import Path

import tomli_w

from cfswarm.deploy.cli import main
from cfswarm.deploy.config import load_config
from cfswarm.deploy.radio.crazyradio import address_byte, broadcast_problems, expected_load, load_report, radio_of

LAB = Path(__file__).parents[2] / "deploy" / "configs" / "lab_a3t3o2.toml"


def _swarm(count: int, radios: int, positions: str, tmp_path: Path) -> Path:
    document = tomllib.loads(LAB.read_text())
    template = document["vehicles"][0]
    document["vehicles"] = [
        {**template, "name": f"cf{k}", "rigid_body": f"cf{k}", "uri": f"radio://{k % radios}/80/2M/E7E7E7E7{k + 1:02X}"}
        for k in range(count)
    ]
    document["radio"] = {"positions": positions}
    path = tmp_path / f"swarm_{count}_{radios}_{positions}.toml"
    path.write_text(tomli_w.dumps(document))
    return path


def test_radio_and_address_byte_come_from_the_uri():
    cfg = load_config(LAB)
    vehicle = cfg.vehicles[0]
    assert radio_of(vehicle) == "radio://0/80/2M" and address_byte(vehicle) == 0x01
    bare = dataclasses.replace(vehicle, uri="radio://1/90")
    assert radio_of(bare) == "radio://1/90/2M" and address_byte(bare) == 0xE7


def test_broadcast_cuts_the_position_load_by_the_packing(tmp_path):
    unicast = expected_load(load_config(_swarm(8, 1, "unicast", tmp_path)))[0]
    broadcast = expected_load(load_config(_swarm(8, 1, "broadcast", tmp_path)))[0]
    assert unicast.positions_per_s == 8 * 100  # one extpose per Crazyflie and frame
    assert broadcast.positions_per_s == 4 * 100  # two poses per packed packet
    assert broadcast.setpoints_per_s == unicast.setpoints_per_s
    assert broadcast.busy_fraction < unicast.busy_fraction


def test_check_refuses_an_overloaded_radio_with_the_fix(tmp_path, capsys):
    code = main(["check", str(_swarm(10, 1, "unicast", tmp_path))])
    out, err = capsys.readouterr()
    assert code == 2
    assert "radio radio://0/80/2M: 10 Crazyflies, expected" in out
    assert "above [radio] max_load" in err and 'positions = "broadcast"' in err and "another radio" in err


def test_two_crazyflies_one_address_byte_cannot_share_a_broadcast(tmp_path):
    cfg = load_config(_swarm(3, 1, "broadcast", tmp_path))
    clash = dataclasses.replace(cfg.vehicles[2], uri="radio://0/80/2M/E7E7E7E701")
    cfg = dataclasses.replace(cfg, vehicles=(*cfg.vehicles[:2], clash))
    problems = broadcast_problems(cfg)
    assert len(problems) == 1 and "0x01" in problems[0]
    lines, refused = load_report(cfg)
    assert len(lines) == 1 and refused == problems


def test_virtual_swarm_shares_its_radios_and_names_them_as_a_config_would():
    import signal
    import socket
    import struct
    import subprocess
    import sys

    proc = subprocess.Popen(
        [sys.executable, "-m", "cfswarm", "virtual-swarm", "--count", "5", "--radios", "2", "--base-port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        lines = [proc.stdout.readline().split() for _ in range(7)]
        vehicles, broadcasts = lines[:5], {name: uri for _, name, uri in lines[5:]}
        assert [v[2:] for v in vehicles] == [["radio=radio0", f"radio_id={k}"] for k in range(3)] + [
            ["radio=radio1", f"radio_id={k}"] for k in range(3, 5)
        ]
        assert sorted(broadcasts) == ["radio0", "radio1"]
        host, port = broadcasts["radio1"].removeprefix("udp://").split(":")
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:  # a packed position for radio_id 4
            sock.sendto(bytes((0x6E,)) + struct.pack("<Bhhh", 4, 100, 200, 300), (host, int(port)))
        time.sleep(0.3)
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    radio1 = next(line for line in err.splitlines() if line.startswith("radio1:"))
    assert "broadcasts 1," in radio1 and "crazyflies 2" in radio1
    cf5 = next(line for line in err.splitlines() if line.startswith("cf5:"))
    assert "broadcasts 1," in cf5


def test_broadcast_without_addresses_is_refused_naming_the_fix():
    import pytest

    from cfswarm.deploy.config import default_dry_run_config_path
    from cfswarm.deploy.pose_forwarding import make_pose_forwarder
    from cfswarm.deploy.radio.base import LinkError
    from cfswarm.mocap.tracker import Tracker

    cfg = load_config(default_dry_run_config_path())  # udp:// vehicles that name no radio or address byte
    cfg = dataclasses.replace(cfg, radio=dataclasses.replace(cfg.radio, positions="broadcast"))
    with pytest.raises(LinkError) as refused:
        make_pose_forwarder(cfg, {}, Tracker({v.name: v.rigid_body for v in cfg.vehicles}))
    assert "radio_id" in str(refused.value) and "[radio.broadcast]" in str(refused.value)


def test_a_rehearsal_needs_no_udp_addresses_for_broadcast():
    from cfswarm.deploy.config import default_dry_run_config_path

    cfg = load_config(default_dry_run_config_path())
    cfg = dataclasses.replace(cfg, radio=dataclasses.replace(cfg.radio, positions="broadcast"))
    assert broadcast_problems(cfg, virtual=True) == []  # the virtual lab gives them
    assert len(broadcast_problems(cfg)) == 2 * len(cfg.vehicles)  # a flight would need radio_id and an address


def test_fly_refuses_an_overloaded_radio_before_connecting(tmp_path, capsys):
    code = main(["fly", str(_swarm(10, 1, "unicast", tmp_path)), "--yes"])
    _, err = capsys.readouterr()
    assert code == 2
    assert "fly: the radios cannot carry this flight" in err and "another radio" in err
